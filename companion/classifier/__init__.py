"""Weed classifiers behind ``companion.interfaces.Classifier``."""

from companion.classifier.apriltag import (
    APRILTAG_FAMILIES,
    APRILTAG_TO_PINHOLE_PX,
    AprilTagClassifier,
    AprilTagConfig,
    CheckedClassifier,
    load_classifier,
    to_gray,
)

__all__ = [
    "APRILTAG_FAMILIES",
    "APRILTAG_TO_PINHOLE_PX",
    "AprilTagClassifier",
    "AprilTagConfig",
    "CheckedClassifier",
    "load_classifier",
    "to_gray",
]
