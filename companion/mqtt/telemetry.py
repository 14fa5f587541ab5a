"""Telemetry over MQTT: the flight's state, progress, detections, plan and map for a ground station.

The flight publishes through the :class:`~companion.interfaces.TelemetrySink` protocol; three sinks
implement it:

- :class:`MqttTelemetry` -- the real one, on ``aiomqtt``. An async context manager whose background
  task connects, publishes from a bounded queue and reconnects forever while the broker is down or
  after it dies. ``publish`` never blocks and never raises: it encodes the payload and enqueues it;
  when the queue is full the oldest message is dropped and counted (the overflow policy of the
  house: telemetry drops and counts).
- :class:`NullTelemetry` -- telemetry off: discards everything, counts what it was offered.
- :class:`RecordingTelemetry` -- keeps every message in memory, for tests.

Topics are relative (``"state"``, ``"map/png"``); a sink puts them under
``{prefix}/{vehicle_id}/``. The topics, their quality of service and which are retained are listed
in :data:`TOPICS`, and the payloads are built by the helper functions below (``state_payload``,
``progress_payload``, ``detections_payload``, ``plan_payload``, ``event_payload``,
``status_payload``, ``map_png``), so that the flight never assembles a dictionary by hand. The
schemas are documented, field by field with units, in ``docs/telemetry.md``.

JSON encoding is numpy-safe (arrays become lists, numpy scalars numbers) and strict: non-finite
floats (a footprint corner whose ray misses the ground) are sent as ``null``, never as ``NaN``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import secrets
import ssl
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from enum import Enum
from io import BytesIO
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Self

import aiomqtt
import numpy as np
from numpy.typing import ArrayLike

from companion.errors import FlightConfigError
from companion.interfaces import Detection, TelemetrySink, VehiclePose, VehicleStatus
from mission.frames import FieldFrame
from mission.map import WeedMap

__all__ = [
    "RETAINED_TOPICS",
    "TOPICS",
    "TOPIC_DETECTIONS",
    "TOPIC_EVENTS",
    "TOPIC_MAP_PNG",
    "TOPIC_PLAN",
    "TOPIC_PROGRESS",
    "TOPIC_STATE",
    "TOPIC_STATUS",
    "MapImagePublisher",
    "MqttTelemetry",
    "NullTelemetry",
    "RecordedMessage",
    "RecordingTelemetry",
    "TelemetryConfig",
    "detections_payload",
    "encode_json",
    "event_payload",
    "jsonable",
    "map_png",
    "mqtt_password",
    "plan_payload",
    "progress_payload",
    "state_payload",
    "status_payload",
    "telemetry_config_from_dict",
    "tls_context",
    "utc_iso",
]

_log = logging.getLogger(__name__)
_mqtt_log = logging.getLogger(__name__ + ".mqtt")  # aiomqtt's and paho's packet-level messages

TOPIC_STATE: Final = "state"
TOPIC_PROGRESS: Final = "progress"
TOPIC_DETECTIONS: Final = "detections"
TOPIC_PLAN: Final = "plan"
TOPIC_MAP_PNG: Final = "map/png"
TOPIC_EVENTS: Final = "events"
TOPIC_STATUS: Final = "status"


@dataclass(frozen=True, slots=True)
class TopicSpec:
    """How a topic is sent: MQTT quality of service and whether the broker retains it."""

    qos: int
    retained: bool


#: The documented topics. High-rate topics go at QoS 0 (a lost state message is replaced by the
#: next one); events and the status at QoS 1. Retained topics are what a ground station joining
#: late needs at once: the status, the current plan and the latest map image.
TOPICS: Final[Mapping[str, TopicSpec]] = {
    TOPIC_STATE: TopicSpec(qos=0, retained=False),
    TOPIC_PROGRESS: TopicSpec(qos=0, retained=False),
    TOPIC_DETECTIONS: TopicSpec(qos=0, retained=False),
    TOPIC_PLAN: TopicSpec(qos=0, retained=True),
    TOPIC_MAP_PNG: TopicSpec(qos=0, retained=True),
    TOPIC_EVENTS: TopicSpec(qos=1, retained=False),
    TOPIC_STATUS: TopicSpec(qos=1, retained=True),
}
RETAINED_TOPICS: Final = frozenset(t for t, spec in TOPICS.items() if spec.retained)
_DEFAULT_SPEC: Final = TopicSpec(qos=0, retained=False)


# --- configuration ----------------------------------------------------------------------------


def _check_topic_levels(value: str, key: str, *, single_level: bool) -> None:
    levels = value.split("/")
    if (
        not value
        or any(not level for level in levels)
        or any(c in value for c in "+#\x00")
        or value.startswith("$")
        or (single_level and len(levels) > 1)
    ):
        what = "one topic level" if single_level else "topic levels separated by '/'"
        raise FlightConfigError(
            f"{key} must be {what}, non-empty, without '+', '#' or a leading '$', got {value!r}"
        )


@dataclass(frozen=True, slots=True)
class TelemetryConfig:
    """Where and how to publish telemetry (the ``[telemetry]`` section of the flight's TOML).

    ``map_image_period_s`` is how often the flight sends the map image (``None``: never).
    ``tls_ca_file`` turns TLS on with that CA bundle (``None``: plain TCP); the broker's
    certificate must name ``host``. ``password_file`` is the alternative to ``password`` that keeps
    the secret out of the flight's TOML: the file's first line is the password, read when a sink
    or a command listener is entered. ``queue_size`` bounds the messages held while the broker is
    slow or away; the oldest are dropped beyond it.
    """

    host: str = "127.0.0.1"
    port: int = 1883
    prefix: str = "weedscout"
    vehicle_id: str = "uav1"
    username: str | None = None
    password: str | None = None
    tls_ca_file: str | None = None
    keepalive_s: int = 10
    queue_size: int = 1000
    reconnect_interval_s: float = 1.0
    map_image_period_s: float | None = 5.0
    password_file: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip():
            raise FlightConfigError(
                f"telemetry.host must be a host name or address, got {self.host!r}"
            )
        if not _is_int(self.port) or not 1 <= self.port <= 65535:
            raise FlightConfigError(
                f"telemetry.port must be an integer in [1, 65535], got {self.port!r}"
            )
        if not isinstance(self.prefix, str):
            raise FlightConfigError(f"telemetry.prefix must be a string, got {self.prefix!r}")
        _check_topic_levels(self.prefix, "telemetry.prefix", single_level=False)
        if not isinstance(self.vehicle_id, str):
            raise FlightConfigError(
                f"telemetry.vehicle_id must be a string, got {self.vehicle_id!r}"
            )
        _check_topic_levels(self.vehicle_id, "telemetry.vehicle_id", single_level=True)
        for key in ("username", "password", "tls_ca_file", "password_file"):
            value = getattr(self, key)
            if value is not None and (not isinstance(value, str) or not value):
                raise FlightConfigError(
                    f"telemetry.{key} must be a non-empty string or absent, got {value!r}"
                )
        if self.password is not None and self.username is None:
            raise FlightConfigError("telemetry.password needs telemetry.username (MQTT 3.1.1)")
        if self.password_file is not None:
            if self.password is not None:
                raise FlightConfigError(
                    "telemetry.password and telemetry.password_file exclude each other; give one"
                )
            if self.username is None:
                raise FlightConfigError("telemetry.password_file needs telemetry.username")
        if not _is_int(self.keepalive_s) or not 1 <= self.keepalive_s <= 65535:
            raise FlightConfigError(
                "telemetry.keepalive_s must be an integer number of seconds in [1, 65535], got "
                f"{self.keepalive_s!r}"
            )
        if not _is_int(self.queue_size) or not 1 <= self.queue_size <= 1_000_000:
            raise FlightConfigError(
                f"telemetry.queue_size must be an integer in [1, 1000000], got {self.queue_size!r}"
            )
        if not _is_positive(self.reconnect_interval_s) or self.reconnect_interval_s > 3600:
            raise FlightConfigError(
                "telemetry.reconnect_interval_s must be a number of seconds in (0, 3600], got "
                f"{self.reconnect_interval_s!r}"
            )
        if self.map_image_period_s is not None and not _is_positive(self.map_image_period_s):
            raise FlightConfigError(
                "telemetry.map_image_period_s must be a positive number of seconds or absent "
                f"(no map images), got {self.map_image_period_s!r}"
            )

    @property
    def base_topic(self) -> str:
        """``{prefix}/{vehicle_id}``, the root of every topic of this vehicle."""
        return f"{self.prefix}/{self.vehicle_id}"

    def topic(self, relative: str) -> str:
        """The full topic of a relative one: ``topic("state") == "weedscout/uav1/state"``."""
        return f"{self.base_topic}/{relative}"


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_positive(value: object) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value > 0
    )


_CONFIG_KEYS: Final = tuple(TelemetryConfig.__dataclass_fields__)


def mqtt_password(config: TelemetryConfig) -> str | None:
    """The MQTT password of ``config``: ``password``, or the first line of ``password_file``
    (read now, without its line ending), or ``None``.

    Raises :class:`~companion.errors.FlightConfigError` naming ``telemetry.password_file`` when
    the file cannot be read or its first line is empty.
    """
    if config.password_file is None:
        return config.password
    try:
        lines = Path(config.password_file).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise FlightConfigError(
            f"telemetry.password_file {config.password_file!r} cannot be read: {exc}"
        ) from exc
    if not lines or not lines[0]:
        raise FlightConfigError(
            f"telemetry.password_file {config.password_file!r}: the first line is empty"
        )
    return lines[0]


def tls_context(config: TelemetryConfig) -> ssl.SSLContext | None:
    """A client TLS context trusting ``tls_ca_file`` (host name checked, TLS 1.2 at least), or
    ``None`` for plain TCP.

    Raises :class:`~companion.errors.FlightConfigError` naming ``telemetry.tls_ca_file`` when the
    file cannot be loaded.
    """
    if config.tls_ca_file is None:
        return None
    try:
        context = ssl.create_default_context(cafile=config.tls_ca_file)
    except (OSError, ssl.SSLError) as exc:
        raise FlightConfigError(
            f"telemetry.tls_ca_file {config.tls_ca_file!r} cannot be loaded: {exc}"
        ) from exc
    context.minimum_version = max(context.minimum_version, ssl.TLSVersion.TLSv1_2)
    return context


def telemetry_config_from_dict(section: Mapping[str, Any]) -> TelemetryConfig:
    """A :class:`TelemetryConfig` from a parsed ``[telemetry]`` TOML table.

    Unknown keys are errors naming ``telemetry.<key>`` and the allowed keys; a TOML integer is
    accepted where seconds are a float.
    """
    unknown = sorted(set(section) - set(_CONFIG_KEYS))
    if unknown:
        raise FlightConfigError(
            f"telemetry.{unknown[0]} is not a telemetry setting; allowed: {', '.join(_CONFIG_KEYS)}"
        )
    return TelemetryConfig(**dict(section))


# --- JSON -------------------------------------------------------------------------------------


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


# --- payload helpers --------------------------------------------------------------------------


def _rounded(values: ArrayLike, decimals: int) -> Any:
    """Nested lists of ``values`` rounded to ``decimals``; NaN and infinities become ``None``."""
    arr = np.round(np.asarray(values, dtype=np.float64), decimals)
    return jsonable(arr)


def _geodetic_rows(frame: FieldFrame | None, xyz: ArrayLike) -> Any:
    """``[[lat_deg, lon_deg, alt_amsl_m], ...]`` of field points (rows with NaN give nulls)."""
    if frame is None:
        return None
    arr = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if arr.shape[0] == 0:
        return []
    llh = frame.to_geodetic_array(arr)
    out = np.column_stack([np.round(llh[:, :2], 9), np.round(llh[:, 2], 3)])
    return jsonable(out)


def _ground_xyz(points_m: ArrayLike) -> np.ndarray:
    arr = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
    return np.column_stack([arr, np.zeros(arr.shape[0])])


def state_payload(
    status: VehicleStatus,
    pose: VehiclePose | None,
    *,
    time_s: float,
    frame: FieldFrame | None = None,
    now_utc: datetime | None = None,
) -> dict[str, Any]:
    """Topic ``state``: the vehicle's status and pose (field frame, and geodetic with ``frame``).

    Fields without a pose (before the first position estimate) are ``None``.
    """
    position = velocity = geodetic = None
    roll = pitch = yaw = pose_time = None
    if pose is not None:
        position = _rounded(pose.position_m, 3)
        velocity = _rounded(pose.velocity_m_s, 3)
        roll, pitch, yaw = (round(v, 5) for v in pose.attitude.as_tuple())
        pose_time = pose.time_s
        rows = _geodetic_rows(frame, pose.position_m)
        geodetic = rows[0] if rows else None
    return {
        "time_s": time_s,
        "time_utc": utc_iso(now_utc),
        "connected": status.connected,
        "armed": status.armed,
        "in_air": status.in_air,
        "mode": status.flight_mode,
        "battery_remaining": status.battery_remaining,
        "pose_time_s": pose_time,
        "position_m": position,
        "lat_deg": None if geodetic is None else geodetic[0],
        "lon_deg": None if geodetic is None else geodetic[1],
        "alt_amsl_m": None if geodetic is None else geodetic[2],
        "velocity_m_s": velocity,
        "roll_rad": roll,
        "pitch_rad": pitch,
        "yaw_rad": yaw,
    }


def progress_payload(
    *,
    time_s: float,
    mission_time_s: float,
    budget_s: float,
    weed_map: WeedMap,
    measurements: int,
    replans: int,
    phase: str = "survey",
    initial_entropy_nats: float | None = None,
    late_plans: int = 0,
    now_utc: datetime | None = None,
) -> dict[str, Any]:
    """Topic ``progress``: mission time and budget, and the map's entropy and classification.

    ``mission_time_s`` counts from the start of the survey (the budget's clock, planning included).
    With ``initial_entropy_nats`` (the prior map's), ``entropy_reduction`` is the fraction gone.
    """
    entropy = weed_map.entropy()
    reduction = None
    if initial_entropy_nats is not None and initial_entropy_nats > 0:
        reduction = round(1.0 - entropy / initial_entropy_nats, 6)
    return {
        "time_s": time_s,
        "time_utc": utc_iso(now_utc),
        "phase": phase,
        "mission_time_s": round(mission_time_s, 3),
        "budget_s": budget_s,
        "time_left_s": round(max(0.0, budget_s - mission_time_s), 3),
        "entropy_nats": round(entropy, 4),
        "entropy_reduction": reduction,
        "classification_rate": round(weed_map.classification_rate(), 6),
        "weed_cells": int(np.count_nonzero(weed_map.weeds())),
        "measurements": measurements,
        "replans": replans,
        "late_plans": late_plans,
    }


def detections_payload(
    *,
    time_s: float,
    measurement: int,
    pose: VehiclePose,
    footprint_m: ArrayLike,
    detections: Sequence[Detection],
    ground_m: ArrayLike | None = None,
    frame: FieldFrame | None = None,
    frame_index: int | None = None,
    classifier: str | None = None,
    classifier_duration_s: float | None = None,
    now_utc: datetime | None = None,
) -> dict[str, Any]:
    """Topic ``detections``: one measurement -- the pose it was taken from, the image's footprint
    on the ground (4 corners, image order, field frame) and every detection, in pixels and on the
    ground. ``ground_m`` is ``(n, 2)``, one row per detection (NaN where the ray misses)."""
    footprint = np.asarray(footprint_m, dtype=np.float64).reshape(-1, 2)
    n = len(detections)
    ground = (
        np.full((n, 2), np.nan) if ground_m is None
        else np.asarray(ground_m, dtype=np.float64).reshape(-1, 2)
    )
    if ground.shape[0] != n:
        raise ValueError(f"ground_m has {ground.shape[0]} rows for {n} detections")
    ground_geo = _geodetic_rows(frame, _ground_xyz(ground)) if frame is not None else None
    items = []
    for i, det in enumerate(detections):
        lat = lon = None
        if ground_geo is not None and ground_geo[i][0] is not None:
            lat, lon = ground_geo[i][0], ground_geo[i][1]
        items.append(
            {
                "centre_px": _rounded(det.centre_px, 2),
                "corners_px": _rounded(np.reshape(det.corners_px, (-1, 2)), 2),
                "tag_id": det.tag_id,
                "confidence": round(float(det.confidence), 4),
                "ground_m": _rounded(ground[i], 3),
                "lat_deg": lat,
                "lon_deg": lon,
            }
        )
    footprint_geo = None
    if frame is not None:
        rows = _geodetic_rows(frame, _ground_xyz(footprint))
        footprint_geo = [None if r[0] is None else [r[0], r[1]] for r in rows]
    return {
        "time_s": time_s,
        "time_utc": utc_iso(now_utc),
        "measurement": measurement,
        "frame_index": frame_index,
        "pose_time_s": pose.time_s,
        "position_m": _rounded(pose.position_m, 3),
        "roll_rad": round(pose.attitude.roll_rad, 5),
        "pitch_rad": round(pose.attitude.pitch_rad, 5),
        "yaw_rad": round(pose.attitude.yaw_rad, 5),
        "footprint_m": _rounded(footprint, 3),
        "footprint_latlon_deg": footprint_geo,
        "classifier": classifier,
        "classifier_duration_s": classifier_duration_s,
        "n_detections": n,
        "detections": items,
    }


def plan_payload(
    *,
    time_s: float,
    plan_index: int,
    start_time_s: float,
    duration_s: float,
    viewpoints_m: ArrayLike,
    path_m: ArrayLike,
    path_times_s: ArrayLike,
    planning_time_s: float | None,
    evaluations: int,
    measurement_times_s: ArrayLike | None = None,
    objective_before: float | None = None,
    objective_after: float | None = None,
    frame: FieldFrame | None = None,
    now_utc: datetime | None = None,
) -> dict[str, Any]:
    """Topic ``plan``: the trajectory the vehicle flies next -- its viewpoints (the polynomial's
    vertices), the path sampled at ``path_times_s`` (seconds from the plan's start), when it takes
    over (``start_time_s``, companion clock) and how it was found."""
    viewpoints = np.asarray(viewpoints_m, dtype=np.float64).reshape(-1, 3)
    path = np.asarray(path_m, dtype=np.float64).reshape(-1, 3)
    times = np.asarray(path_times_s, dtype=np.float64).reshape(-1)
    if times.shape[0] != path.shape[0]:
        raise ValueError(f"path_times_s has {times.shape[0]} entries for {path.shape[0]} points")
    return {
        "time_s": time_s,
        "time_utc": utc_iso(now_utc),
        "plan": plan_index,
        "start_time_s": start_time_s,
        "duration_s": round(duration_s, 3),
        "planning_time_s": planning_time_s,
        "evaluations": evaluations,
        "objective_before": objective_before,
        "objective_after": objective_after,
        "viewpoints_m": _rounded(viewpoints, 3),
        "viewpoints_geodetic": _geodetic_rows(frame, viewpoints),
        "path_times_s": _rounded(times, 3),
        "path_m": _rounded(path, 3),
        "path_geodetic": _geodetic_rows(frame, path),
        "measurement_times_s": (
            None if measurement_times_s is None else _rounded(measurement_times_s, 3)
        ),
    }


def event_payload(
    event_type: str,
    *,
    time_s: float,
    fields: Mapping[str, Any] | None = None,
    seq: int | None = None,
    now_utc: datetime | None = None,
) -> dict[str, Any]:
    """Topic ``events`` (and a line of the records' event log): something that happened.

    ``seq`` is the event's number in the mission's event log (``MissionRecords.event`` sets it).
    """
    return {
        "seq": seq,
        "time_s": time_s,
        "time_utc": utc_iso(now_utc),
        "type": event_type,
        "fields": dict(fields or {}),
    }


def status_payload(
    state: str,
    *,
    client_id: str,
    reason: str | None = None,
    now_utc: datetime | None = None,
) -> dict[str, Any]:
    """Topic ``status`` (retained): ``online`` when the sink connects, ``offline`` when it closes
    (with ``reason``), and the MQTT last will ``offline`` / ``connection lost`` when it dies."""
    return {"state": state, "time_utc": utc_iso(now_utc), "client_id": client_id, "reason": reason}


def map_png(
    weed_map: WeedMap,
    *,
    scale_px: int = 4,
    frame: FieldFrame | None = None,
    time_s: float | None = None,
) -> bytes:
    """Topic ``map/png`` (and the records' ``final.png``): the weed probabilities as a PNG.

    One cell is ``scale_px`` by ``scale_px`` pixels, north up, east right; colour from green
    (p = 0) through yellow (0.5) to red (1) (matplotlib's ``RdYlGn_r``). The PNG's text chunks
    carry the geometry: field size and resolution, the south-west corner if ``frame`` is given,
    the weed threshold and ``time_s``.
    """
    import matplotlib.image

    if not _is_int(scale_px) or scale_px < 1:
        raise ValueError(f"scale_px must be a positive integer, got {scale_px!r}")
    image = weed_map.probabilities()
    if scale_px > 1:
        image = np.repeat(np.repeat(image, scale_px, axis=0), scale_px, axis=1)
    field = weed_map.field
    metadata = {
        "Software": "weedscout",
        "width_m": repr(field.width_m),
        "height_m": repr(field.height_m),
        "resolution_m": repr(field.resolution_m),
        "scale_px": str(scale_px),
        "weed_threshold": repr(weed_map.config.weed_threshold),
    }
    if frame is not None:
        metadata["origin_lat_deg"] = repr(frame.origin.lat_deg)
        metadata["origin_lon_deg"] = repr(frame.origin.lon_deg)
    if time_s is not None:
        metadata["time_s"] = repr(time_s)
    buffer = BytesIO()
    matplotlib.image.imsave(
        buffer, image, vmin=0.0, vmax=1.0, cmap="RdYlGn_r", origin="lower", format="png",
        metadata=metadata,
    )
    return buffer.getvalue()


# --- the sinks --------------------------------------------------------------------------------


def _check_relative_topic(topic: str) -> None:
    if (
        not isinstance(topic, str)
        or not topic
        or topic.startswith("/")
        or topic.endswith("/")
        or "//" in topic
        or any(c in topic for c in "+#\x00")
    ):
        raise ValueError(
            f"telemetry topic must be relative, non-empty, without '+' or '#', got {topic!r}"
        )


def _spec(topic: str, retain: bool, qos: int | None) -> TopicSpec:
    base = TOPICS.get(topic, _DEFAULT_SPEC)
    chosen = base.qos if qos is None else qos
    if chosen not in (0, 1, 2):
        raise ValueError(f"MQTT QoS must be 0, 1 or 2, got {qos!r}")
    return TopicSpec(qos=chosen, retained=retain or base.retained)


@dataclass(frozen=True, slots=True)
class _Outgoing:
    topic: str  # full topic
    payload: bytes
    qos: int
    retain: bool


class MqttTelemetry:
    """A :class:`~companion.interfaces.TelemetrySink` publishing to an MQTT broker.

    ``async with MqttTelemetry(config) as sink:`` starts a background task (``telemetry-mqtt``)
    that connects to the broker, publishes queued messages in order, and on any failure (refused,
    TLS, the broker dying, a publish timing out) waits ``reconnect_interval_s`` and connects again,
    forever; nothing it does raises into the flight. On each connection it sets the MQTT last will
    (``status`` = ``offline`` / ``connection lost``, retained, QoS 1) and publishes ``status`` =
    ``online``. Leaving the context drains the queue for up to ``close_timeout_s``, publishes
    ``status`` = ``offline`` / ``closed`` and disconnects; messages still queued then are counted
    as dropped.

    ``publish`` and ``publish_bytes`` are synchronous and non-blocking, callable from the event
    loop's thread or any other. Messages published while the broker is away wait in the queue
    (``queue_size``; the oldest are dropped beyond it) and go out when it is back. A payload
    that cannot be encoded or an invalid topic is logged and counted as ``invalid``.

    ``stats()`` counts: ``offered`` (calls), ``published`` (handed to the broker connection),
    ``dropped`` (queue overflow, or still queued at close), ``invalid``, ``queued`` (now),
    ``connected`` (0/1), ``connections``, ``reconnects`` (connections after the first) and
    ``connect_failures``.
    """

    def __init__(
        self,
        config: TelemetryConfig,
        *,
        close_timeout_s: float = 2.0,
        client_id: str | None = None,
    ) -> None:
        self.config = config
        self.close_timeout_s = close_timeout_s
        self.client_id = client_id or (
            f"{config.prefix.replace('/', '-')}-{config.vehicle_id}-{secrets.token_hex(4)}"
        )
        self.status_topic = config.topic(TOPIC_STATUS)
        self._queue: deque[_Outgoing] = deque()
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(
            ("offered", "published", "dropped", "invalid", "connections", "reconnects",
             "connect_failures"),
            0,
        )
        self._connected = False
        self._in_flight = False
        self._closing = False
        self._failures_in_a_row = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._task: asyncio.Task[None] | None = None
        self._wakeup = asyncio.Event()
        self._connected_event = asyncio.Event()
        self._drained = asyncio.Event()
        self._drained.set()
        self._tls: ssl.SSLContext | None = None
        self._password: str | None = None
        self._invalid_topics: set[str] = set()

    # --- TelemetrySink ------------------------------------------------------------------------

    def publish(
        self,
        topic: str,
        payload: Mapping[str, Any],
        *,
        retain: bool = False,
        qos: int | None = None,
    ) -> None:
        """Enqueue ``payload`` as JSON on ``{prefix}/{vehicle_id}/{topic}``; never raises.

        ``qos`` defaults to the topic's (:data:`TOPICS`; 0 for others); ``retain`` is or-ed with
        the topic's.
        """
        try:
            data = encode_json(payload)
        except (TypeError, ValueError) as exc:
            self._invalid(topic, exc)
            return
        self._enqueue(topic, data, retain, qos)

    def publish_bytes(
        self,
        topic: str,
        payload: bytes,
        *,
        retain: bool = False,
        qos: int | None = None,
    ) -> None:
        """Enqueue raw bytes (the map PNG) on ``{prefix}/{vehicle_id}/{topic}``; never raises."""
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            self._invalid(topic, TypeError(f"payload must be bytes, got {type(payload).__name__}"))
            return
        self._enqueue(topic, bytes(payload), retain, qos)

    def stats(self) -> dict[str, int]:
        with self._lock:
            out = dict(self._counts)
            out["queued"] = len(self._queue)
        out["connected"] = int(self._connected)
        return out

    # --- waiting ------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._connected

    async def wait_connected(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a broker connection; whether there is one."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._connected_event.wait()
        return self._connected

    async def flush(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until everything queued so far has been handed to the broker;
        whether the queue is empty."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._drained.wait()
        return self._drained.is_set()

    # --- lifecycle ----------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        if self._task is not None:
            raise RuntimeError("MqttTelemetry can be entered once")
        self._tls = tls_context(self.config)
        self._password = mqtt_password(self.config)
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self._task = asyncio.create_task(self._run(), name="telemetry-mqtt")
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Drain (up to ``close_timeout_s``), say ``offline``, disconnect, stop the task."""
        task = self._task
        self._closing = True
        self._wakeup.set()
        if task is None:
            return
        try:
            await asyncio.wait({task}, timeout=self.close_timeout_s)
        finally:
            # A cancelled session still disconnects politely, which waits for the broker; cancel
            # again if that wait runs past the deadline too.
            for _ in range(3):
                if task.done():
                    break
                task.cancel()
                await asyncio.wait({task}, timeout=self.close_timeout_s)
            if not task.done():
                _log.warning("telemetry: the MQTT task did not stop; leaving it")
            elif not task.cancelled():
                task.exception()  # retrieved: _run never raises, but do not leave it unread
            with self._lock:
                self._counts["dropped"] += len(self._queue)
                self._queue.clear()
            self._drained.set()

    # --- internals ----------------------------------------------------------------------------

    def _invalid(self, topic: str, exc: Exception) -> None:
        with self._lock:
            self._counts["offered"] += 1
            self._counts["invalid"] += 1
            first = str(topic) not in self._invalid_topics
            self._invalid_topics.add(str(topic))
        level = logging.WARNING if first else logging.DEBUG  # once per topic, not at 10 Hz
        _log.log(level, "telemetry: message on %r not sent: %s", topic, exc)

    def _enqueue(self, topic: str, data: bytes, retain: bool, qos: int | None) -> None:
        try:
            _check_relative_topic(topic)
            spec = _spec(topic, retain, qos)
        except ValueError as exc:
            self._invalid(topic, exc)
            return
        item = _Outgoing(self.config.topic(topic), data, spec.qos, spec.retained)
        with self._lock:
            self._counts["offered"] += 1
            self._queue.append(item)
            if len(self._queue) > self.config.queue_size:
                self._queue.popleft()
                self._counts["dropped"] += 1
        self._poke()

    def _poke(self) -> None:
        loop = self._loop
        if loop is None:
            self._drained.clear()
            return
        if threading.get_ident() == self._loop_thread:
            self._on_enqueued()
        else:
            with contextlib.suppress(RuntimeError):  # the loop has closed
                loop.call_soon_threadsafe(self._on_enqueued)

    def _on_enqueued(self) -> None:
        with self._lock:
            busy = bool(self._queue) or self._in_flight
        if busy:
            self._drained.clear()
        self._wakeup.set()

    def _take(self) -> _Outgoing | None:
        with self._lock:
            if not self._queue:
                return None
            self._in_flight = True
            return self._queue.popleft()

    def _requeue(self, item: _Outgoing) -> None:
        """Put back a message whose publish failed, unless newer ones have filled the queue."""
        with self._lock:
            self._in_flight = False
            if len(self._queue) < self.config.queue_size:
                self._queue.appendleft(item)
            else:
                self._counts["dropped"] += 1

    def _sent(self) -> None:
        with self._lock:
            self._in_flight = False
            self._counts["published"] += 1
            empty = not self._queue
        if empty:
            self._drained.set()

    async def _run(self) -> None:
        """Connect, publish, and on any failure wait and connect again, until closed."""
        while not self._closing:
            try:
                await self._session()
            except Exception as exc:  # every failure of a session means: reconnect
                self._session_failed(exc)
            finally:
                self._connected = False
                self._connected_event.clear()
            if self._closing:
                return
            self._wakeup.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.config.reconnect_interval_s):
                    while not self._closing:  # publishes also set the wakeup: wait on
                        await self._wakeup.wait()
                        self._wakeup.clear()

    def _session_failed(self, exc: BaseException) -> None:
        while isinstance(exc, BaseExceptionGroup) and len(exc.exceptions) == 1:
            exc = exc.exceptions[0]
        self._failures_in_a_row += 1
        level = logging.WARNING if self._failures_in_a_row == 1 else logging.DEBUG
        what = "lost the broker" if self._connected else "cannot reach the broker"
        cfg = self.config
        _log.log(
            level, "telemetry: %s at %s:%d (%s); retrying every %.1f s",
            what, cfg.host, cfg.port, exc, cfg.reconnect_interval_s,
        )

    def _client(self) -> aiomqtt.Client:
        cfg = self.config
        will = aiomqtt.Will(
            self.status_topic,
            encode_json(status_payload("offline", client_id=self.client_id,
                                       reason="connection lost")),
            qos=1,
            retain=True,
        )
        return aiomqtt.Client(
            cfg.host,
            cfg.port,
            username=cfg.username,
            password=self._password,
            identifier=self.client_id,
            will=will,
            keepalive=cfg.keepalive_s,
            timeout=float(cfg.keepalive_s),
            tls_context=self._tls,
            clean_session=True,
            logger=_mqtt_log,
        )

    async def _session(self) -> None:
        """One connection: say ``online``, then publish until it drops (raises) or we close."""
        entered = False
        client = self._client()
        try:
            async with client:
                entered = True
                with self._lock:
                    self._counts["connections"] += 1
                    if self._counts["connections"] > 1:
                        self._counts["reconnects"] += 1
                self._connected = True
                self._failures_in_a_row = 0
                self._connected_event.set()
                _log.info("telemetry: connected to %s:%d as %s", self.config.host,
                          self.config.port, self.client_id)
                await client.publish(
                    self.status_topic,
                    encode_json(status_payload("online", client_id=self.client_id)),
                    qos=1,
                    retain=True,
                )
                async with asyncio.TaskGroup() as group:
                    watcher = group.create_task(self._watch(client), name="telemetry-mqtt-watch")
                    group.create_task(self._pump(client, watcher), name="telemetry-mqtt-pump")
        except aiomqtt.MqttError:
            if not entered:
                with self._lock:
                    self._counts["connect_failures"] += 1
            raise
        except asyncio.CancelledError:
            if not entered:
                _abandon_connect(client)
            raise

    @staticmethod
    async def _watch(client: aiomqtt.Client) -> None:
        """Raise ``MqttError`` when the connection drops (even while nothing is published)."""
        async for _message in client.messages:  # nothing is subscribed: this only waits
            pass

    async def _pump(self, client: aiomqtt.Client, watcher: asyncio.Task[None]) -> None:
        """Publish queued messages in order; at close, drain, then say ``offline``."""
        try:
            while True:
                item = self._take()
                if item is None:
                    if self._closing:
                        break
                    self._wakeup.clear()
                    await self._wakeup.wait()
                    continue
                try:
                    await client.publish(item.topic, item.payload, qos=item.qos,
                                         retain=item.retain)
                except BaseException:
                    self._requeue(item)
                    raise
                self._sent()
            await client.publish(
                self.status_topic,
                encode_json(status_payload("offline", client_id=self.client_id,
                                           reason="closed")),
                qos=1,
                retain=True,
            )
        finally:
            watcher.cancel()


def _abandon_connect(client: aiomqtt.Client) -> None:
    """Close the socket of a connect cancelled before the broker's CONNACK.

    aiomqtt leaves the half-open socket registered with the event loop in that case, and a later
    read on it fails inside aiomqtt's callback. paho's socket close runs aiomqtt's own clean-up
    (the loop's reader and the keep-alive task). Best effort through private names: when a
    version of either library does not have them, nothing is done.
    """
    paho = getattr(client, "_client", None)
    close = getattr(paho, "_sock_close", None)
    if callable(close):
        with contextlib.suppress(Exception):
            close()


class NullTelemetry:
    """Telemetry off: a sink that discards every message and counts them as ``offered``."""

    def __init__(self) -> None:
        self._offered = 0

    def publish(
        self, topic: str, payload: Mapping[str, Any], *, retain: bool = False,
        qos: int | None = None,
    ) -> None:
        self._offered += 1

    def publish_bytes(
        self, topic: str, payload: bytes, *, retain: bool = False, qos: int | None = None
    ) -> None:
        self._offered += 1

    def stats(self) -> dict[str, int]:
        return {"offered": self._offered, "published": 0, "dropped": 0, "invalid": 0,
                "queued": 0, "connected": 0, "reconnects": 0}

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        return None


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One message a :class:`RecordingTelemetry` received: the relative topic, the bytes the
    broker would carry, the decoded JSON payload (``None`` for bytes), QoS and retain flag."""

    topic: str
    data: bytes
    payload: Any | None
    qos: int
    retained: bool


class RecordingTelemetry:
    """A sink that keeps every message in memory (for tests), encoded exactly as MQTT would be.

    With ``strict`` (the default) an invalid topic or a payload that cannot be encoded raises,
    so a test finds the bug; otherwise it is counted as ``invalid`` like :class:`MqttTelemetry`.
    """

    def __init__(self, *, strict: bool = True, max_messages: int | None = None) -> None:
        self.strict = strict
        self.messages: deque[RecordedMessage] = deque(maxlen=max_messages)
        self._counts = {"offered": 0, "published": 0, "dropped": 0, "invalid": 0}
        self._lock = threading.Lock()

    def publish(
        self, topic: str, payload: Mapping[str, Any], *, retain: bool = False,
        qos: int | None = None,
    ) -> None:
        try:
            data = encode_json(payload)
        except (TypeError, ValueError):
            self._count_invalid()
            if self.strict:
                raise
            return
        self._record(topic, data, json.loads(data), retain, qos)

    def publish_bytes(
        self, topic: str, payload: bytes, *, retain: bool = False, qos: int | None = None
    ) -> None:
        self._record(topic, bytes(payload), None, retain, qos)

    def stats(self) -> dict[str, int]:
        with self._lock:
            out = dict(self._counts)
            out["queued"] = 0
            out["connected"] = 1
            out["reconnects"] = 0
            return out

    def on(self, topic: str) -> list[RecordedMessage]:
        """The messages on ``topic``, oldest first."""
        with self._lock:
            return [m for m in self.messages if m.topic == topic]

    def last(self, topic: str) -> RecordedMessage | None:
        """The latest message on ``topic``, if any."""
        found = self.on(topic)
        return found[-1] if found else None

    def topics(self) -> set[str]:
        with self._lock:
            return {m.topic for m in self.messages}

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        return None

    def _count_invalid(self) -> None:
        with self._lock:
            self._counts["offered"] += 1
            self._counts["invalid"] += 1

    def _record(
        self, topic: str, data: bytes, payload: Any | None, retain: bool, qos: int | None
    ) -> None:
        try:
            _check_relative_topic(topic)
            spec = _spec(topic, retain, qos)
        except ValueError:
            self._count_invalid()
            if self.strict:
                raise
            return
        with self._lock:
            self._counts["offered"] += 1
            if self.messages.maxlen is not None and len(self.messages) == self.messages.maxlen:
                self._counts["dropped"] += 1
            self._counts["published"] += 1
            self.messages.append(RecordedMessage(topic, data, payload, spec.qos, spec.retained))


class MapImagePublisher:
    """Sends the map image at most every ``period_s`` (``None``: never, unless forced).

    ``maybe_publish(weed_map, time_s)`` after each map update renders and publishes the PNG on
    ``map/png`` (retained) when the period has passed since the last one; ``force=True`` sends it
    regardless (the final map).
    """

    def __init__(
        self,
        sink: TelemetrySink,
        period_s: float | None,
        *,
        frame: FieldFrame | None = None,
        scale_px: int = 4,
    ) -> None:
        self.sink = sink
        self.period_s = period_s
        self.frame = frame
        self.scale_px = scale_px
        self._last_s: float | None = None
        self.sent = 0

    def due(self, time_s: float) -> bool:
        if self.period_s is None:
            return False
        return self._last_s is None or time_s - self._last_s >= self.period_s

    def maybe_publish(self, weed_map: WeedMap, time_s: float, *, force: bool = False) -> bool:
        """Publish the map if due (or forced); whether it did."""
        if not (force or self.due(time_s)):
            return False
        data = map_png(weed_map, scale_px=self.scale_px, frame=self.frame, time_s=time_s)
        self.sink.publish_bytes(TOPIC_MAP_PNG, data, retain=True)
        self._last_s = time_s
        self.sent += 1
        return True
