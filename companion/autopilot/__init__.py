"""The autopilot on the vehicle: the MAVSDK adapter behind ``companion.interfaces.Autopilot``."""

from companion.autopilot.adapter import (
    MavsdkAutopilot,
)

__all__ = [
    "MavsdkAutopilot",
]
