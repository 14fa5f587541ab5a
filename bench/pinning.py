"""Run a benchmark on one core, so that its per-frame figures are those of one core's work."""

from __future__ import annotations

import os

import cv2


def one_core() -> str:
    """Pin this process (and OpenCV's threads) to one CPU; says what was done."""
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    return "not pinned (no sched_setaffinity)"
