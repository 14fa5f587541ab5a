"""Camera sources behind ``companion.interfaces.Camera``."""

from companion.camera.sources import (
    IMAGE_SUFFIXES,
    Calibration,
    CameraConfig,
    CameraSource,
    FolderCamera,
    OpenCvCamera,
    RenderedCamera,
    ReplayFinishedError,
    load_calibration,
    open_camera,
    validate_frame,
)

__all__ = [
    "IMAGE_SUFFIXES",
    "Calibration",
    "CameraConfig",
    "CameraSource",
    "FolderCamera",
    "OpenCvCamera",
    "RenderedCamera",
    "ReplayFinishedError",
    "load_calibration",
    "open_camera",
    "validate_frame",
]
