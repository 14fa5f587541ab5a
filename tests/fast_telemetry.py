"""The mock autopilot's stream rates in tests: faster than PX4's defaults, so that a state change
reaches MAVSDK within a few tens of milliseconds and every wait on it stays short."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

FAST_RATES_HZ: Mapping[str, float] = MappingProxyType(
    {
        "HEARTBEAT": 10.0,
        "SYS_STATUS": 5.0,
        "GPS_RAW_INT": 5.0,
        "EXTENDED_SYS_STATE": 5.0,
        "HOME_POSITION": 1.0,
        "BATTERY_STATUS": 5.0,
        "GLOBAL_POSITION_INT": 20.0,
        "LOCAL_POSITION_NED": 20.0,
        "ATTITUDE": 20.0,
    }
)
