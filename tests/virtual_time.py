"""An asyncio event loop on a virtual clock, for flights that take minutes and run in milliseconds.

The idea is trio's ``MockClock(autojump_threshold=0)`` and aiotools' ``VirtualClock``: the loop's
``time()`` is a virtual clock that only moves when nothing is ready to run, and then jumps straight
to the next timer. ``asyncio.sleep``, ``call_later``, ``asyncio.timeout`` and everything built on
them (the flight's tasks, the setpoint streamer's deadlines) therefore see exactly the delays they
asked for, and a simulated minute costs only the CPU time of its callbacks.

Work handed to threads (``run_in_executor``, ``asyncio.to_thread``: the flight classifies, writes
checkpoints and encodes map images there) takes no virtual time: while any such job is in flight
the clock stands still and the loop waits for real on its selector, which the job's completion
wakes. aiotools' clock does not do this (it jumps while a thread is still working, so a thread's
result would arrive at a random virtual time), which is why this small loop is written here rather
than taken from a library. Real sockets still work, but their traffic takes no virtual time
either; the virtual-time tests use none.

``run_virtual(main())`` runs a coroutine on a fresh loop, like ``asyncio.run``.
"""

from __future__ import annotations

import asyncio
import selectors
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from collections.abc import Callable, Coroutine
    from concurrent.futures import Executor

__all__ = ["VirtualTimeLoop", "run_virtual"]

T = TypeVar("T")

#: Where the virtual clock starts (any value; not 0, so that "time 0" bugs show).
START_S = 1000.0


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop whose clock jumps to the next timer when nothing else can run."""

    def __init__(self, start_s: float = START_S) -> None:
        super().__init__(selectors.DefaultSelector())
        self._virtual_s = float(start_s)
        self._threads_in_flight = 0
        real_select: Callable[[float | None], list[tuple[selectors.SelectorKey, int]]] = (
            self._selector.select  # type: ignore[attr-defined]
        )

        def select(timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
            if timeout is not None and timeout <= 0:
                return real_select(0)  # callbacks are ready: just poll
            if self._threads_in_flight:
                # A thread is working: wait for it for real (its completion writes to the
                # self-pipe) without moving the clock; a timer due meanwhile waits too.
                return real_select(timeout)
            if timeout is None:
                # No timer at all: only real I/O could make progress, so wait for it.
                return real_select(None)
            self._virtual_s += timeout  # nothing to do until the next timer: jump to it
            return real_select(0)

        self._selector.select = select  # type: ignore[attr-defined]

    def time(self) -> float:
        return self._virtual_s

    def advance(self, seconds: float) -> None:
        """Move the clock forward by hand (timers that become due run on the next iteration)."""
        if seconds < 0:
            raise ValueError(f"the virtual clock cannot go back ({seconds} s)")
        self._virtual_s += seconds

    def run_in_executor(  # type: ignore[override]  # the same signature, written simply
        self, executor: Executor | None, func: Callable[..., T], *args: Any
    ) -> asyncio.Future[T]:
        future = super().run_in_executor(executor, func, *args)
        self._threads_in_flight += 1
        future.add_done_callback(self._thread_done)
        return future

    def _thread_done(self, _: asyncio.Future[Any]) -> None:
        self._threads_in_flight -= 1


def run_virtual(main: Coroutine[Any, Any, T], *, start_s: float = START_S) -> T:
    """Run ``main`` to completion on a fresh :class:`VirtualTimeLoop` (like ``asyncio.run``)."""
    with asyncio.Runner(loop_factory=lambda: VirtualTimeLoop(start_s)) as runner:
        return runner.run(main)
