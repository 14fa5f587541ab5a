"""Worker processes end with their parent, also when the parent is killed (SIGKILL included).

A planner worker (or a campaign worker) left behind costs a drone's companion computer about
140 MB and a core. :func:`die_with_parent` runs first in every worker: on Linux the kernel sends
SIGTERM when the parent dies (``prctl(PR_SET_PDEATHSIG)``), and everywhere a daemon thread
watches the parent's pid and ends the worker once it has been re-parented.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time

__all__ = ["die_with_parent"]

_PR_SET_PDEATHSIG = 1
_POLL_S = 0.5


def _watch(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)  # the parent is gone: nothing to finish for it
        time.sleep(_POLL_S)


def die_with_parent() -> None:
    """Make this (worker) process end when the process that started it ends."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        name = ctypes.util.find_library("c")
        if name is not None:
            try:
                libc = ctypes.CDLL(name, use_errno=True)
                libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
            except (OSError, AttributeError):
                pass  # the watcher below still ends it
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)
    threading.Thread(target=_watch, args=(parent,), name="parent-watch", daemon=True).start()
