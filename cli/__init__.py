"""The ``weedscout`` command line: thin argparse front ends over the packages' functions.

The only code that imports ``companion``, ``sitl`` and ``evaluation`` together; nothing imports it.
"""
