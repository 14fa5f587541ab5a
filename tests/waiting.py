"""Waiting on a condition with a deadline, instead of sleeping a fixed time and hoping.

``wait_until`` polls a predicate from synchronous code, ``await_until`` from a coroutine (on the
running loop's clock, so it also works in virtual time). Both return the predicate's first truthy
value and fail the test with ``what`` (and the last value seen) after ``timeout_s``.
"""

from __future__ import annotations

import asyncio
import time
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    from collections.abc import Callable

__all__ = ["await_until", "wait_until"]

T = TypeVar("T")


def wait_until(predicate: Callable[[], T], timeout_s: float, what: str = "the condition",
               period_s: float = 0.05) -> T:
    """Poll ``predicate`` until it returns something truthy; AssertionError after the deadline."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s (last: {value!r})")
        time.sleep(period_s)


async def await_until(predicate: Callable[[], T], timeout_s: float, what: str = "the condition",
                      period_s: float = 0.05) -> T:
    """``wait_until`` for coroutines, on the running loop's clock (virtual time included)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if loop.time() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s (last: {value!r})")
        await asyncio.sleep(period_s)
