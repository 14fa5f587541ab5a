"""JSON for payloads and records: numpy-safe, strict about non-finite floats, UTC timestamps.

Used by the MQTT telemetry and command payloads and by the mission records, so that what goes
over the air and what is written to disk are encoded the same way.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from datetime import UTC, datetime
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["encode_json", "jsonable", "utc_iso"]


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON types: numpy arrays to lists, numpy scalars to numbers, tuples to
    lists, dataclasses to objects, enums to their values, paths to strings, datetimes to ISO 8601,
    non-finite floats to ``None``.

    Raises ``TypeError`` for anything else (a payload is data, not objects).
    """
    if value is None or isinstance(value, (str, bool, int)):
        return value
    if isinstance(value, float):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Enum):
        return jsonable(value.value)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, datetime):
        return utc_iso(value)
    raise TypeError(f"cannot encode a {type(value).__name__} as JSON")


def encode_json(payload: Mapping[str, Any]) -> bytes:
    """Compact UTF-8 JSON of ``payload`` through :func:`jsonable` (strict: no NaN in the output)."""
    return json.dumps(jsonable(payload), separators=(",", ":"), allow_nan=False).encode("utf-8")


def utc_iso(moment: datetime | None = None) -> str:
    """ISO 8601 UTC with milliseconds and a ``Z``: ``2025-06-01T09:30:00.125Z`` (now if None)."""
    moment = datetime.now(UTC) if moment is None else moment.astimezone(UTC)
    return moment.strftime("%Y-%m-%dT%H:%M:%S.") + f"{moment.microsecond // 1000:03d}Z"

