"""PX4's flight modes and custom-mode numbers, and the types the mock's commander answers with.

``main << 16 | sub << 24`` custom modes (PX4's ``px4_custom_mode.h``), the MAVLink command
results, the landed states, the health switches, a command's outcome, and PX4's rule for the
take-off altitude. The state machine that uses them is :mod:`sitl.autopilot.commander`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum

__all__ = [
    "ACCEPTED",
    "FORCE_MAGIC",
    "PREVENTS_ARMING",
    "CommandOutcome",
    "FlightMode",
    "Health",
    "LandedState",
    "MavResult",
    "Px4AutoSubMode",
    "Px4MainMode",
    "custom_mode_of",
    "mode_from_custom",
    "takeoff_altitude_m",
]

FORCE_MAGIC = 21196.0


class MavResult(IntEnum):
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Px4MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class FlightMode(Enum):
    """The modes the mock flies. Descend is PX4's position-less landing (reported as Land)."""

    HOLD = "Hold"
    TAKEOFF = "Takeoff"
    LAND = "Land"
    RTL = "Return"
    OFFBOARD = "Offboard"
    DESCEND = "Descend"


_CUSTOM: dict[FlightMode, tuple[int, int]] = {
    FlightMode.HOLD: (Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    FlightMode.TAKEOFF: (Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF),
    FlightMode.LAND: (Px4MainMode.AUTO, Px4AutoSubMode.LAND),
    FlightMode.RTL: (Px4MainMode.AUTO, Px4AutoSubMode.RTL),
    FlightMode.OFFBOARD: (Px4MainMode.OFFBOARD, 0),
    FlightMode.DESCEND: (Px4MainMode.AUTO, Px4AutoSubMode.LAND),
}

PREVENTS_ARMING = frozenset({FlightMode.LAND, FlightMode.RTL, FlightMode.DESCEND})


_AUTO_SUBMODES: dict[int, FlightMode] = {
    Px4AutoSubMode.LOITER: FlightMode.HOLD,
    Px4AutoSubMode.TAKEOFF: FlightMode.TAKEOFF,
    Px4AutoSubMode.LAND: FlightMode.LAND,
    Px4AutoSubMode.RTL: FlightMode.RTL,
}


def custom_mode_of(mode: FlightMode) -> int:
    """HEARTBEAT.custom_mode for ``mode``: ``main << 16 | sub << 24``."""
    main, sub = _CUSTOM[mode]
    return (int(main) << 16) | (int(sub) << 24)


def mode_from_custom(main: int, sub: int) -> FlightMode | None:
    """The mode a DO_SET_MODE asks for; None if the mock cannot fly it."""
    if main == Px4MainMode.OFFBOARD:
        return FlightMode.OFFBOARD
    if main == Px4MainMode.AUTO:
        return _AUTO_SUBMODES.get(sub)
    return None


@dataclass(frozen=True, slots=True)
class Health:
    """What the sensors and the fault switches say, for checks and failsafes."""

    position_ok: bool = True
    home_ok: bool = True
    arming_refused_reason: str | None = None
    offboard_refused: bool = False


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    result: MavResult
    text: str | None = None

    @property
    def accepted(self) -> bool:
        return self.result is MavResult.ACCEPTED


ACCEPTED = CommandOutcome(MavResult.ACCEPTED)


def takeoff_altitude_m(
    requested_m: float | None, minimum_m: float, current_m: float
) -> tuple[float, list[tuple[int, str]]]:
    """The take-off altitude above home and the STATUSTEXTs (severity, text) that go with it.

    PX4's navigator (``src/modules/navigator/takeoff.cpp``): no altitude (NaN) means the minimum
    ``MIS_TAKEOFF_ALT``, said at info level; a lower one is raised to it with a critical message
    (unless within 10 cm); a take-off never descends below the vehicle's altitude.
    """
    texts: list[tuple[int, str]] = []
    alt = requested_m
    if alt is None or not math.isfinite(alt):
        alt = minimum_m
        texts.append((6, f"Using minimum takeoff altitude: {minimum_m:.2f} m"))
    elif alt < minimum_m:
        if alt < minimum_m - 0.1:
            texts.append((2, f"Using minimum takeoff altitude: {minimum_m:.2f} m"))
        alt = minimum_m
    if alt < current_m:
        alt = current_m
        texts.append((2, "Already higher than takeoff altitude"))
    return alt, texts
