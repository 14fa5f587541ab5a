"""The onboard companion app of a weed-mapping multirotor: everything the drone runs.

It flies an informative survey on a PX4 vehicle through MAVSDK (:func:`fly`, :class:`Flight`),
runs as a service (:class:`Service`), and meets the outside world through the protocols of
``companion.interfaces``: the autopilot, the camera, the classifier and the telemetry sink. The
names below are its public surface; they load on first use, so that importing one piece (the
interfaces, say) does not import MAVSDK, OpenCV and MQTT.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from companion.app import field_on_ground, fly
    from companion.autopilot import MavsdkAutopilot
    from companion.camera import CameraConfig, open_camera
    from companion.classifier import load_classifier
    from companion.config import FlightConfig, flight_config_from_dict, load_flight_config
    from companion.errors import (
        CameraError,
        ClassifierError,
        CompanionError,
        FlightConfigError,
        RecordsError,
        VehicleError,
        VehicleTimeout,
    )
    from companion.flight import Flight
    from companion.interfaces import (
        Autopilot,
        Camera,
        CameraFrame,
        Classification,
        Classifier,
        Detection,
        FrameRenderer,
        Setpoint,
        TelemetrySink,
        VehiclePose,
        VehicleStatus,
    )
    from companion.mqtt import MqttCommandListener, MqttTelemetry, TelemetryConfig
    from companion.records import MissionRecords
    from companion.safety import Geofence, Reaction, SafetyConfig, SafetyMonitor
    from companion.service import Service
    from companion.summary import FlightSummary

_EXPORTS: dict[str, str] = {
    "Autopilot": "companion.interfaces",
    "Camera": "companion.interfaces",
    "CameraConfig": "companion.camera",
    "CameraError": "companion.errors",
    "CameraFrame": "companion.interfaces",
    "Classification": "companion.interfaces",
    "Classifier": "companion.interfaces",
    "ClassifierError": "companion.errors",
    "CompanionError": "companion.errors",
    "Detection": "companion.interfaces",
    "Flight": "companion.flight",
    "FlightConfig": "companion.config",
    "FlightConfigError": "companion.errors",
    "FlightSummary": "companion.summary",
    "FrameRenderer": "companion.interfaces",
    "Geofence": "companion.safety",
    "MavsdkAutopilot": "companion.autopilot",
    "MissionRecords": "companion.records",
    "MqttCommandListener": "companion.mqtt",
    "MqttTelemetry": "companion.mqtt",
    "Reaction": "companion.safety",
    "RecordsError": "companion.errors",
    "SafetyConfig": "companion.safety",
    "SafetyMonitor": "companion.safety",
    "Service": "companion.service",
    "Setpoint": "companion.interfaces",
    "TelemetryConfig": "companion.mqtt",
    "TelemetrySink": "companion.interfaces",
    "VehicleError": "companion.errors",
    "VehiclePose": "companion.interfaces",
    "VehicleStatus": "companion.interfaces",
    "VehicleTimeout": "companion.errors",
    "field_on_ground": "companion.app",
    "flight_config_from_dict": "companion.config",
    "fly": "companion.app",
    "load_classifier": "companion.classifier",
    "load_flight_config": "companion.config",
    "open_camera": "companion.camera",
}

__all__ = [
    "Autopilot",
    "Camera",
    "CameraConfig",
    "CameraError",
    "CameraFrame",
    "Classification",
    "Classifier",
    "ClassifierError",
    "CompanionError",
    "Detection",
    "Flight",
    "FlightConfig",
    "FlightConfigError",
    "FlightSummary",
    "FrameRenderer",
    "Geofence",
    "MavsdkAutopilot",
    "MissionRecords",
    "MqttCommandListener",
    "MqttTelemetry",
    "Reaction",
    "RecordsError",
    "SafetyConfig",
    "SafetyMonitor",
    "Service",
    "Setpoint",
    "TelemetryConfig",
    "TelemetrySink",
    "VehicleError",
    "VehiclePose",
    "VehicleStatus",
    "VehicleTimeout",
    "field_on_ground",
    "flight_config_from_dict",
    "fly",
    "load_classifier",
    "load_flight_config",
    "open_camera",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'companion' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
