"""Safety: the geofence every setpoint passes through, and the conditions that end a flight.

Pure logic, no I/O and no clock: :class:`Geofence` clamps setpoints, :class:`SafetyMonitor` turns
the vehicle's status and pose into at most one :class:`SafetyEvent` with its :class:`Reaction`.
The flight executes the reaction (stop streaming, then hold, return, land, or simply let go); the
monitor never asks for anything that arms the vehicle, and it never fights the pilot: a mode the
companion did not choose, or a disarmed vehicle, is always answered by ``RELEASE``.

The fence is the field polygon grown by a margin (the Minkowski sum with a disc of radius
``margin_m``: the set of points within ``margin_m`` of the polygon, so its corners are rounded)
between two altitudes. It is exact for any simple polygon, convex or not.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import FlightConfigError
from companion.interfaces import Setpoint, VehiclePose, VehicleStatus
from mission.field import Field
from mission.validate import finite_number

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = [
    "DEFAULT_FIELD_POLYGON_XY_M",
    "FENCE_TOLERANCE_M",
    "Geofence",
    "Reaction",
    "SafetyCondition",
    "SafetyConfig",
    "SafetyEvent",
    "SafetyMonitor",
]

FloatArray = NDArray[np.float64]

#: A position within this distance of the fence counts as inside (rounding of the projection).
FENCE_TOLERANCE_M = 1e-6


def _rectangle(width_m: float, height_m: float) -> tuple[tuple[float, float], ...]:
    return ((0.0, 0.0), (width_m, 0.0), (width_m, height_m), (0.0, height_m))


#: The default field's rectangle in the field frame (x east, y north), counter-clockwise.
DEFAULT_FIELD_POLYGON_XY_M = _rectangle(Field().width_m, Field().height_m)


def _finite(key: str, value: object, unit: str) -> float:
    return finite_number(key, value, unit, error=FlightConfigError)


def _segments_cross(p: FloatArray, q: FloatArray, r: FloatArray, s: FloatArray) -> bool:
    """Whether the closed segments pq and rs share a point."""

    def orient(a: FloatArray, b: FloatArray, c: FloatArray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    def on(a: FloatArray, b: FloatArray, c: FloatArray) -> bool:  # c on segment ab, collinear
        within_x = min(a[0], b[0]) <= c[0] <= max(a[0], b[0])
        return bool(within_x and min(a[1], b[1]) <= c[1] <= max(a[1], b[1]))

    d1, d2 = orient(r, s, p), orient(r, s, q)
    d3, d4 = orient(p, q, r), orient(p, q, s)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True
    return (
        (d1 == 0 and on(r, s, p))
        or (d2 == 0 and on(r, s, q))
        or (d3 == 0 and on(p, q, r))
        or (d4 == 0 and on(p, q, s))
    )


@dataclass(frozen=True, slots=True)
class Geofence:
    """The field polygon (field frame, x east and y north, metres) grown by ``margin_m``, between
    ``min_altitude_m`` and ``max_altitude_m`` (field-frame z, the altitude above the ground).

    ``polygon_xy_m`` is a simple polygon (at least 3 vertices, either orientation, no repeated
    closing vertex); the default is the default field's rectangle (:class:`mission.field.Field`,
    50 x 50 m); :meth:`for_field` makes the rectangle of another field. Validation errors name
    ``safety.<key>``.
    """

    polygon_xy_m: tuple[tuple[float, float], ...] = DEFAULT_FIELD_POLYGON_XY_M
    margin_m: float = 5.0
    min_altitude_m: float = 2.0
    max_altitude_m: float = 50.0
    _vertices: FloatArray = field(init=False, repr=False, compare=False)
    _edge_start: FloatArray = field(init=False, repr=False, compare=False)
    _edge_vector: FloatArray = field(init=False, repr=False, compare=False)
    _edge_length_sq: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            vertices = np.array(self.polygon_xy_m, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise FlightConfigError(
                f"safety.fence_polygon_xy_m must be a list of [x, y] points in metres, got "
                f"{self.polygon_xy_m!r}"
            ) from exc
        if vertices.ndim != 2 or vertices.shape[1] != 2 or vertices.shape[0] < 3:
            raise FlightConfigError(
                "safety.fence_polygon_xy_m must have at least 3 [x, y] points, got "
                f"{self.polygon_xy_m!r}"
            )
        if not np.all(np.isfinite(vertices)):
            raise FlightConfigError("safety.fence_polygon_xy_m must be finite numbers of metres")
        nxt = np.roll(vertices, -1, axis=0)
        area = 0.5 * float(np.sum(vertices[:, 0] * nxt[:, 1] - nxt[:, 0] * vertices[:, 1]))
        if abs(area) < 1e-6:
            raise FlightConfigError("safety.fence_polygon_xy_m must enclose a non-zero area")
        n = vertices.shape[0]
        for i in range(n):
            for j in range(i + 1, n):
                if j == i + 1 or (i == 0 and j == n - 1):
                    continue  # neighbouring edges share a vertex
                if _segments_cross(vertices[i], nxt[i], vertices[j], nxt[j]):
                    raise FlightConfigError(
                        f"safety.fence_polygon_xy_m must be a simple polygon: edge {i} crosses "
                        f"edge {j}"
                    )
        margin = _finite("safety.fence_margin_m", self.margin_m, "m")
        if margin < 0:
            raise FlightConfigError(f"safety.fence_margin_m must be >= 0 m, got {margin}")
        low = _finite("safety.min_altitude_m", self.min_altitude_m, "m")
        high = _finite("safety.max_altitude_m", self.max_altitude_m, "m")
        if low < 0:
            raise FlightConfigError(f"safety.min_altitude_m must be >= 0 m, got {low}")
        if high <= low:
            raise FlightConfigError(
                f"safety.max_altitude_m ({high}) must be above safety.min_altitude_m ({low})"
            )
        vertices.flags.writeable = False
        vectors = nxt - vertices
        vectors.flags.writeable = False
        length_sq = np.einsum("ij,ij->i", vectors, vectors)
        length_sq.flags.writeable = False
        object.__setattr__(self, "polygon_xy_m", tuple((float(x), float(y)) for x, y in vertices))
        object.__setattr__(self, "_vertices", vertices)
        object.__setattr__(self, "_edge_start", vertices)
        object.__setattr__(self, "_edge_vector", vectors)
        object.__setattr__(self, "_edge_length_sq", length_sq)

    @classmethod
    def for_field(
        cls,
        field_: Field,
        margin_m: float = 5.0,
        min_altitude_m: float = 2.0,
        max_altitude_m: float = 50.0,
    ) -> Geofence:
        """The rectangle of ``field_`` (origin at its south-west corner) grown by ``margin_m``."""
        return cls(
            _rectangle(field_.width_m, field_.height_m), margin_m, min_altitude_m, max_altitude_m
        )

    # --- geometry -----------------------------------------------------------------------------

    def _inside_polygon(self, x: float, y: float) -> bool:
        """Even-odd rule (crossing number) against the polygon itself."""
        a = self._vertices
        b = np.roll(a, -1, axis=0)
        straddles = (a[:, 1] > y) != (b[:, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
        return bool(np.count_nonzero(straddles & (x < x_cross)) % 2)

    def _nearest_on_boundary(self, x: float, y: float) -> tuple[float, float, float]:
        """The nearest point of the polygon's boundary to ``(x, y)`` and its distance."""
        px = x - self._edge_start[:, 0]
        py = y - self._edge_start[:, 1]
        vx = self._edge_vector[:, 0]
        vy = self._edge_vector[:, 1]
        t = np.clip((px * vx + py * vy) / self._edge_length_sq, 0.0, 1.0)
        dx = px - t * vx
        dy = py - t * vy
        d2 = dx * dx + dy * dy
        k = int(np.argmin(d2))
        return (
            float(self._edge_start[k, 0] + t[k] * vx[k]),
            float(self._edge_start[k, 1] + t[k] * vy[k]),
            math.sqrt(float(d2[k])),
        )

    def horizontal_distance_outside_m(self, position_m: ArrayLike) -> float:
        """How far (m) the point is horizontally outside the fence; 0 inside."""
        p = np.asarray(position_m, dtype=np.float64)
        x, y = float(p[0]), float(p[1])
        if self._inside_polygon(x, y):
            return 0.0
        return max(0.0, self._nearest_on_boundary(x, y)[2] - self.margin_m)

    def distance_outside_m(self, position_m: ArrayLike) -> float:
        """How far (m) the field-frame point is outside the fence (horizontally or in altitude,
        whichever is larger); 0 inside."""
        p = np.asarray(position_m, dtype=np.float64)
        z = float(p[2])
        vertical = max(0.0, self.min_altitude_m - z, z - self.max_altitude_m)
        return max(vertical, self.horizontal_distance_outside_m(p))

    def contains(self, position_m: ArrayLike, tolerance_m: float = FENCE_TOLERANCE_M) -> bool:
        """Whether the field-frame point ``[x, y, z]`` is inside the fence (within
        ``tolerance_m``; points on the boundary are inside)."""
        p = np.asarray(position_m, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return False
        return self.distance_outside_m(p) <= tolerance_m

    def clamp(self, setpoint: Setpoint) -> tuple[Setpoint, bool]:
        """The setpoint moved into the fence, and whether it had to be moved.

        A setpoint inside (as :meth:`contains` says, within ``FENCE_TOLERANCE_M``) is returned
        unchanged (the same object). Otherwise its position goes
        to the nearest point of the fence, and the velocity and acceleration components that
        point out of the fence there are zeroed (along the outward normal horizontally, up at
        the ceiling, down at the floor); components along the fence are kept. With a margin the
        fence's outline is smooth at the polygon's convex corners (arcs); with ``margin_m = 0``
        a sharp corner has no single outward direction, and the direction from the corner to
        the setpoint is used, so the kept component may run along the outside of the next edge
        (the next setpoint is clamped again). A setpoint with a non-finite position cannot be
        clamped and raises ``ValueError``.
        """
        p = np.asarray(setpoint.position_m, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"setpoint position must be 3 finite numbers, got {p!r}")
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        normal: tuple[float, float] | None = None
        if not self._inside_polygon(x, y):
            qx, qy, distance = self._nearest_on_boundary(x, y)
            if distance > self.margin_m + FENCE_TOLERANCE_M:
                nx, ny = (x - qx) / distance, (y - qy) / distance
                reach = max(0.0, self.margin_m - FENCE_TOLERANCE_M / 2)
                x, y = qx + reach * nx, qy + reach * ny
                normal = (nx, ny)
        vertical = 0
        if z > self.max_altitude_m + FENCE_TOLERANCE_M:
            z, vertical = self.max_altitude_m, 1
        elif z < self.min_altitude_m - FENCE_TOLERANCE_M:
            z, vertical = self.min_altitude_m, -1
        if normal is None and vertical == 0:
            return setpoint, False
        velocity = np.array(setpoint.velocity_m_s, dtype=np.float64)
        acceleration = np.array(setpoint.acceleration_m_s2, dtype=np.float64)
        for vector in (velocity, acceleration):
            if normal is not None:
                outward = vector[0] * normal[0] + vector[1] * normal[1]
                if outward > 0:
                    vector[0] -= outward * normal[0]
                    vector[1] -= outward * normal[1]
            if vertical * vector[2] > 0:
                vector[2] = 0.0
        clamped = Setpoint(
            np.array([x, y, z], dtype=np.float64), velocity, acceleration, setpoint.yaw_rad
        )
        return clamped, True


# --- reactions --------------------------------------------------------------------------------


class Reaction(enum.Enum):
    """What the flight does about a safety event. None of them arms the vehicle."""

    HOLD = "hold"  # stop streaming, switch to Hold (hover in place)
    RETURN = "return"  # stop streaming, return to launch (the autopilot lands there)
    LAND = "land"  # stop streaming, land where it is
    RELEASE = "release"  # stop streaming and hand control back; send no command at all


class SafetyCondition(enum.Enum):
    """Why a :class:`SafetyEvent` fired, in the order :meth:`SafetyMonitor.assess` checks."""

    DISARMED = "disarmed"
    MODE_CHANGED = "mode_changed"
    LINK_LOST = "link_lost"
    BATTERY_CRITICAL = "battery_critical"
    FENCE_BREACH = "fence_breach"
    BATTERY_LOW = "battery_low"


def _reaction(key: str, value: object) -> Reaction:
    if isinstance(value, Reaction):
        return value
    allowed = ", ".join(r.value for r in Reaction)
    if isinstance(value, str):
        try:
            return Reaction(value.lower())
        except ValueError:
            pass
    raise FlightConfigError(f"safety.{key} must be one of {allowed}, got {value!r}")


def _optional_fraction(key: str, value: object) -> float | None:
    if value is None:
        return None
    fraction = _finite(f"safety.{key}", value, "(a fraction 0..1)")
    if not 0.0 < fraction < 1.0:
        raise FlightConfigError(f"safety.{key} must be in (0, 1) or none (off), got {fraction}")
    return fraction


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """The safety settings; keys are ``safety.<field>`` in the TOML file and in errors.

    - ``fence_polygon_xy_m``: the fence polygon in the field frame, ``None`` for the field's
      rectangle (the flight supplies it, see :meth:`fence`);
    - ``fence_margin_m`` (>= 0): how far beyond the polygon setpoints may go;
    - ``min_altitude_m``, ``max_altitude_m``: the altitude band of setpoints (field-frame z);
    - ``fence_breach_tolerance_m`` (>= 0): how far the *vehicle* may stray outside the fence
      (tracking error, wind) before ``fence_breach_reaction`` (default HOLD);
    - ``low_battery_fraction`` -> ``low_battery_reaction`` (default 0.25 -> RETURN), and
      ``critical_battery_fraction`` -> ``critical_battery_reaction`` (0.12 -> LAND); ``None``
      switches a check off; critical must be below low;
    - ``link_loss_timeout_s`` -> ``link_loss_reaction`` (3 s -> RETURN): no telemetry for that
      long, or MAVSDK reports the system disconnected; ``None`` switches it off;
    - ``max_field_distance_m`` (> 0): before arming, every corner of the field must be this close
      to the vehicle and to its home (``companion.preflight``).

    A mode change by the pilot (or by the autopilot's own failsafe) and a disarmed vehicle are
    always answered by RELEASE: that is not configurable, because any other answer would fight
    the pilot.
    """

    fence_polygon_xy_m: tuple[tuple[float, float], ...] | None = None
    fence_margin_m: float = 5.0
    min_altitude_m: float = 2.0
    max_altitude_m: float = 50.0
    fence_breach_tolerance_m: float = 2.0
    fence_breach_reaction: Reaction = Reaction.HOLD
    low_battery_fraction: float | None = 0.25
    low_battery_reaction: Reaction = Reaction.RETURN
    critical_battery_fraction: float | None = 0.12
    critical_battery_reaction: Reaction = Reaction.LAND
    link_loss_timeout_s: float | None = 3.0
    link_loss_reaction: Reaction = Reaction.RETURN
    max_field_distance_m: float = 500.0

    def __post_init__(self) -> None:
        distance = _finite("safety.max_field_distance_m", self.max_field_distance_m, "m")
        if not 0 < distance <= 100_000:
            raise FlightConfigError(
                f"safety.max_field_distance_m must be in (0, 100000] m, got {distance}")
        margin = _finite("safety.fence_margin_m", self.fence_margin_m, "m")
        if margin < 0:
            raise FlightConfigError(f"safety.fence_margin_m must be >= 0 m, got {margin}")
        tolerance = _finite("safety.fence_breach_tolerance_m", self.fence_breach_tolerance_m, "m")
        if tolerance < 0:
            raise FlightConfigError(
                f"safety.fence_breach_tolerance_m must be >= 0 m, got {tolerance}"
            )
        low_alt = _finite("safety.min_altitude_m", self.min_altitude_m, "m")
        high_alt = _finite("safety.max_altitude_m", self.max_altitude_m, "m")
        if low_alt < 0:
            raise FlightConfigError(f"safety.min_altitude_m must be >= 0 m, got {low_alt}")
        if high_alt <= low_alt:
            raise FlightConfigError(
                f"safety.max_altitude_m ({high_alt}) must be above safety.min_altitude_m "
                f"({low_alt})"
            )
        for key in (
            "fence_breach_reaction",
            "low_battery_reaction",
            "critical_battery_reaction",
            "link_loss_reaction",
        ):
            object.__setattr__(self, key, _reaction(key, getattr(self, key)))
        low = _optional_fraction("low_battery_fraction", self.low_battery_fraction)
        critical = _optional_fraction("critical_battery_fraction", self.critical_battery_fraction)
        if low is not None and critical is not None and critical >= low:
            raise FlightConfigError(
                f"safety.critical_battery_fraction ({critical}) must be below "
                f"safety.low_battery_fraction ({low})"
            )
        if self.link_loss_timeout_s is not None:
            timeout = _finite("safety.link_loss_timeout_s", self.link_loss_timeout_s, "s")
            if timeout <= 0:
                raise FlightConfigError(
                    f"safety.link_loss_timeout_s must be > 0 s or none (off), got {timeout}"
                )
        if self.fence_polygon_xy_m is not None:
            Geofence(self.fence_polygon_xy_m, margin, low_alt, high_alt)  # validates the polygon
            object.__setattr__(
                self,
                "fence_polygon_xy_m",
                tuple((float(x), float(y)) for x, y in self.fence_polygon_xy_m),
            )

    def fence(self, field_polygon_xy_m: Sequence[tuple[float, float]] | None = None) -> Geofence:
        """The geofence: ``fence_polygon_xy_m`` if set, else ``field_polygon_xy_m`` (the
        field's outline), else the default field's rectangle."""
        polygon = self.fence_polygon_xy_m or field_polygon_xy_m or DEFAULT_FIELD_POLYGON_XY_M
        return Geofence(
            tuple((float(x), float(y)) for x, y in polygon),
            self.fence_margin_m,
            self.min_altitude_m,
            self.max_altitude_m,
        )


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    """A triggered condition, the reaction the configuration asks for, and why (for the log)."""

    condition: SafetyCondition
    reaction: Reaction
    message: str
    time_s: float


class SafetyMonitor:
    """Decides, from the vehicle's status and pose, whether the flight must stop and how.

    Pure logic (no I/O, no clock: ``now_s`` comes in); the only state it keeps is when it last
    saw the link alive. Call :meth:`assess` regularly (every telemetry update or every few
    setpoint ticks) while the companion is flying the vehicle; the flight executes the returned
    reaction, and should stop assessing afterwards (or keep going and ignore repeats).
    """

    def __init__(self, config: SafetyConfig, fence: Geofence) -> None:
        self.config = config
        self.fence = fence
        self._link_seen_s: float | None = None

    def assess(
        self,
        status: VehicleStatus,
        pose: VehiclePose | None,
        now_s: float,
        expected_mode: str | None = "OFFBOARD",
    ) -> SafetyEvent | None:
        """The first triggered condition, or ``None`` when all is well.

        Checked in this order (the first that holds wins):

        1. the vehicle is disarmed -> RELEASE (the companion never re-arms it);
        2. ``status.flight_mode`` is not ``expected_mode`` (someone else, the pilot or the
           autopilot's failsafe, chose another mode) -> RELEASE; ``None`` skips the check
           (e.g. while the autopilot takes off);
        3. no telemetry for ``link_loss_timeout_s`` (``now_s - status.time_s``), or the
           system reported disconnected for that long -> ``link_loss_reaction``;
        4. battery at or below ``critical_battery_fraction`` -> ``critical_battery_reaction``;
        5. the pose is outside the fence by more than ``fence_breach_tolerance_m``, checked only
           in OFFBOARD (in the other modes the autopilot, not the companion, steers; a take-off
           below the fence floor is no breach) -> ``fence_breach_reaction``;
        6. battery at or below ``low_battery_fraction`` -> ``low_battery_reaction``.

        An unknown battery level (``None``) triggers nothing.
        """
        cfg = self.config
        if status.connected:
            seen = status.time_s
            if self._link_seen_s is None or seen > self._link_seen_s:
                self._link_seen_s = seen
        elif self._link_seen_s is None:
            self._link_seen_s = now_s  # first look and already disconnected: count from now

        if not status.armed:
            return SafetyEvent(
                SafetyCondition.DISARMED,
                Reaction.RELEASE,
                "the vehicle is disarmed: stop streaming (the companion never re-arms)",
                now_s,
            )
        if expected_mode is not None and status.flight_mode != expected_mode:
            return SafetyEvent(
                SafetyCondition.MODE_CHANGED,
                Reaction.RELEASE,
                f"flight mode is {status.flight_mode}, not {expected_mode}: someone else has "
                "control; stop streaming and hand it back",
                now_s,
            )
        if cfg.link_loss_timeout_s is not None:
            silent_s = now_s - self._link_seen_s
            if silent_s > cfg.link_loss_timeout_s:
                state = "disconnected" if not status.connected else "connected but silent"
                return SafetyEvent(
                    SafetyCondition.LINK_LOST,
                    cfg.link_loss_reaction,
                    f"no telemetry for {silent_s:.1f} s (limit {cfg.link_loss_timeout_s} s, "
                    f"{state})",
                    now_s,
                )
        battery = status.battery_remaining
        if (
            battery is not None
            and cfg.critical_battery_fraction is not None
            and battery <= cfg.critical_battery_fraction
        ):
            return SafetyEvent(
                SafetyCondition.BATTERY_CRITICAL,
                cfg.critical_battery_reaction,
                f"battery at {battery:.0%}, critical at {cfg.critical_battery_fraction:.0%}",
                now_s,
            )
        if pose is not None and status.flight_mode == "OFFBOARD":
            outside_m = self.fence.distance_outside_m(pose.position_m)
            if outside_m > cfg.fence_breach_tolerance_m:
                x, y, z = (float(v) for v in pose.position_m)
                return SafetyEvent(
                    SafetyCondition.FENCE_BREACH,
                    cfg.fence_breach_reaction,
                    f"vehicle at ({x:.1f}, {y:.1f}, {z:.1f}) m is {outside_m:.1f} m outside the "
                    f"fence (tolerance {cfg.fence_breach_tolerance_m} m)",
                    now_s,
                )
        if (
            battery is not None
            and cfg.low_battery_fraction is not None
            and battery <= cfg.low_battery_fraction
        ):
            return SafetyEvent(
                SafetyCondition.BATTERY_LOW,
                cfg.low_battery_reaction,
                f"battery at {battery:.0%}, low at {cfg.low_battery_fraction:.0%}",
                now_s,
            )
        return None
