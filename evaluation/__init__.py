"""Offline evaluation: simulated missions, the paper's campaign, its report and figures.

Not part of the onboard install (``pip install weedscout[eval]``).
"""
