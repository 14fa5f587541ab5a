"""Argument types shared by the commands (light: importing them loads nothing else)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable

__all__ = ["parse_field", "positive"]


def parse_field(text: str) -> tuple[float, float]:
    """``"50"`` or ``"60x40"`` (metres, east by north)."""
    parts = text.lower().split("x")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected W or WxH in metres, got {text!r}") from None
    if len(values) not in (1, 2) or not all(v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected W or WxH with positive sizes, got {text!r}")
    return (values[0], values[-1])


def positive(kind: type[float] | type[int]) -> Callable[[str], float]:
    """An argparse type: ``kind(text)``, which must be > 0."""

    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {kind.__name__}, got {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
        return value

    return parse
