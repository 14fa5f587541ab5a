"""Classifiers behind the :class:`companion.interfaces.Classifier` protocol.

* :class:`AprilTagClassifier`: the simulated weeds are tag36h11 AprilTags (``sitl.field``);
  pupil-apriltags finds them and each tag becomes a :class:`~companion.interfaces.Detection`.
* A plug-in point for a real weed classifier: :func:`load_classifier` with a spec
  ``"module.path:factory"`` imports ``module.path``, calls ``factory(**options)`` and checks that
  the result implements the protocol. Its ``classify`` returns a ``Classification`` with a
  ``weed_mask``: a 2-D bool array over the whole image at any resolution (True = weed), which
  :class:`companion.mapper.Mapper` samples at each map cell's pixel. Every answer of a plug-in is
  checked, so a plug-in that misbehaves raises ``ClassifierError`` naming its spec instead of
  failing deep inside the mapper.

Pixel convention: detections are in ``mission.camera``'s (OpenCV's) pixel coordinates, pixel
centres at integers, the convention of the pinhole model ``u = fx X / Z + cx`` (Hartley and
Zisserman, Eq. 6.1) as the mapper applies it. pupil-apriltags puts the origin at the first pixel's
top-left *corner*, so its centres and corners are shifted by half a pixel here
(``APRILTAG_TO_PINHOLE_PX``).
"""

from __future__ import annotations

import contextlib
import importlib
import math
import re
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import pupil_apriltags
from numpy.typing import NDArray

from companion.errors import ClassifierError, FlightConfigError
from companion.interfaces import CameraFrame, Classification, Classifier, Detection

__all__ = [
    "APRILTAG_FAMILIES",
    "APRILTAG_TO_PINHOLE_PX",
    "AprilTagClassifier",
    "AprilTagConfig",
    "CheckedClassifier",
    "load_classifier",
    "to_gray",
]

#: pupil-apriltags pixel coordinates (origin at the first pixel's corner) to mission.camera's
#: (origin at its centre).
APRILTAG_TO_PINHOLE_PX = -0.5

#: Tag families pupil-apriltags can decode.
APRILTAG_FAMILIES = frozenset(
    {"tag16h5", "tag25h9", "tag36h11", "tagCircle21h7", "tagCircle49h12", "tagStandard41h12",
     "tagStandard52h13", "tagCustom48h12"}
)


def to_gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A contiguous grayscale view of a grayscale or BGR frame (``cv2.COLOR_BGR2GRAY``)."""
    if image.ndim == 3:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
    return np.ascontiguousarray(image)


# --- AprilTags --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AprilTagConfig:
    """The AprilTag detector (the ``[classifier]`` options for ``spec = "apriltag"``).

    ``quad_decimate`` detects quads on an image decimated by this factor (faster, but small tags
    are lost: with the default 640 x 480, 60 degree camera and 0.35 m tags, 2 loses most tags
    above 10 m; 1 keeps them to about 15 m). ``threads`` is the detector's thread count.
    Detections with a ``decision_margin`` below ``min_decision_margin`` or more than
    ``max_hamming`` corrected bits are dropped as likely false.
    """

    family: str = "tag36h11"
    quad_decimate: float = 1.0
    threads: int = 1
    min_decision_margin: float = 10.0
    max_hamming: int = 1
    decode_sharpening: float = 0.25

    def __post_init__(self) -> None:
        if self.family not in APRILTAG_FAMILIES:
            raise FlightConfigError(
                f"classifier.family must be one of {', '.join(sorted(APRILTAG_FAMILIES))}, "
                f"got {self.family!r}"
            )
        if not (_is_real(self.quad_decimate) and 1.0 <= self.quad_decimate <= 8.0):
            raise FlightConfigError(
                f"classifier.quad_decimate must lie in [1, 8], got {self.quad_decimate!r}"
            )
        if not (_is_int(self.threads) and 1 <= self.threads <= 64):
            raise FlightConfigError(f"classifier.threads must be in 1..64, got {self.threads!r}")
        if not (_is_real(self.min_decision_margin) and self.min_decision_margin >= 0.0):
            raise FlightConfigError(
                "classifier.min_decision_margin must be a number >= 0, got "
                f"{self.min_decision_margin!r}"
            )
        if not (_is_int(self.max_hamming) and 0 <= self.max_hamming <= 2):
            raise FlightConfigError(
                f"classifier.max_hamming must be in 0..2, got {self.max_hamming!r}"
            )
        if not (_is_real(self.decode_sharpening) and 0.0 <= self.decode_sharpening <= 1.0):
            raise FlightConfigError(
                "classifier.decode_sharpening must lie in [0, 1], got "
                f"{self.decode_sharpening!r}"
            )


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    return _is_int(value) or (isinstance(value, float) and math.isfinite(value))


class AprilTagClassifier:
    """AprilTag detection with pupil-apriltags: each tag is a weed.

    ``classify`` converts a BGR frame to grayscale, detects, drops detections below the
    configured decision margin or above the Hamming limit, and returns one ``Detection`` per tag:
    centre and corners (pinhole pixel convention, see the module doc), the tag id, and the
    decision margin as the confidence. One frame at a time per instance (a lock serialises
    calls); call ``close`` when done.
    """

    name = "apriltag"

    def __init__(self, config: AprilTagConfig | None = None) -> None:
        self.config = config or AprilTagConfig()
        c = self.config
        self._detector: pupil_apriltags.Detector | None = pupil_apriltags.Detector(
            families=c.family,
            nthreads=c.threads,
            quad_decimate=float(c.quad_decimate),
            decode_sharpening=float(c.decode_sharpening),
        )
        self._lock = threading.Lock()

    def classify(self, frame: CameraFrame) -> Classification:
        t0 = time.perf_counter()
        gray = to_gray(frame.image)
        with self._lock:
            if self._detector is None:
                raise ClassifierError("classifier 'apriltag' is closed")
            found = self._detector.detect(gray)
        c = self.config
        shift = APRILTAG_TO_PINHOLE_PX
        detections = tuple(
            Detection(
                centre_px=(float(d.center[0]) + shift, float(d.center[1]) + shift),
                corners_px=tuple((float(u) + shift, float(v) + shift) for u, v in d.corners),
                tag_id=int(d.tag_id),
                confidence=float(d.decision_margin),
            )
            for d in found
            if d.decision_margin >= c.min_decision_margin and d.hamming <= c.max_hamming
        )
        return Classification(detections, None, time.perf_counter() - t0)

    def close(self) -> None:
        """Free the detector.

        pupil-apriltags 1.0.4's ``Detector.__del__`` destroys the tag families before the
        detector that still refers to them (a use-after-free that can abort the process at
        exit); the families are detached first, the order the AprilTag library expects.
        """
        with self._lock:
            det, self._detector = self._detector, None
        if det is not None:
            det.libc.apriltag_detector_clear_families(det.tag_detector_ptr)

    def __del__(self) -> None:
        det = getattr(self, "_detector", None)
        if det is not None:
            with contextlib.suppress(Exception):  # at interpreter exit the library may be gone
                det.libc.apriltag_detector_clear_families(det.tag_detector_ptr)


# --- plug-ins ---------------------------------------------------------------------------------

_SPEC = re.compile(r"^(?P<module>[A-Za-z_]\w*(\.[A-Za-z_]\w*)*):(?P<attr>[A-Za-z_]\w*)$")


class CheckedClassifier:
    """A plug-in classifier whose every answer is checked.

    ``classify`` calls the plug-in and raises ``ClassifierError`` naming the spec if it raises
    or returns anything but a ``Classification`` whose ``detections`` are ``Detection``s and whose
    ``weed_mask`` is ``None`` or a non-empty 2-D bool array; ``duration_s`` is measured here when
    the plug-in leaves it at 0.
    """

    def __init__(self, spec: str, inner: Classifier) -> None:
        self.spec = spec
        self.inner = inner
        self.name = str(getattr(inner, "name", spec))

    def classify(self, frame: CameraFrame) -> Classification:
        t0 = time.perf_counter()
        try:
            result = self.inner.classify(frame)
        except ClassifierError:
            raise
        except Exception as exc:
            raise ClassifierError(
                f"classifier {self.spec!r} failed on frame {frame.index}: {exc!r}"
            ) from exc
        duration_s = time.perf_counter() - t0
        if not isinstance(result, Classification):
            raise ClassifierError(
                f"classifier {self.spec!r} returned {type(result).__name__}, expected "
                "companion.interfaces.Classification"
            )
        bad = [d for d in result.detections if not isinstance(d, Detection)]
        if bad:
            raise ClassifierError(
                f"classifier {self.spec!r} returned detections of type "
                f"{type(bad[0]).__name__}, expected companion.interfaces.Detection"
            )
        mask = result.weed_mask
        if mask is not None and not (
            isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.ndim == 2
            and mask.size > 0
        ):
            shape = getattr(mask, "shape", None)
            dtype = getattr(mask, "dtype", type(mask).__name__)
            raise ClassifierError(
                f"classifier {self.spec!r} returned a weed_mask of dtype {dtype} and shape "
                f"{shape}, expected a non-empty 2-D bool array"
            )
        if result.duration_s <= 0.0:
            result = Classification(result.detections, mask, duration_s)
        return result

    def close(self) -> None:
        close = getattr(self.inner, "close", None)
        if callable(close):
            close()


def load_classifier(spec: str, options: Mapping[str, Any] | None = None) -> Classifier:
    """The classifier ``spec`` names, built with ``options`` as keyword arguments.

    ``"apriltag"``: an :class:`AprilTagClassifier` (``options`` are :class:`AprilTagConfig`'s
    fields). ``"module.path:factory"``: ``importlib.import_module("module.path").factory(
    **options)``, which must return an object with a ``name`` and a ``classify(frame) ->
    Classification`` method; it is wrapped in a :class:`CheckedClassifier`. A spec that is
    malformed, a module that cannot be imported, a missing or failing factory or a result that is
    not a classifier raises ``ClassifierError`` naming the spec (the original error as cause).
    """
    opts = dict(options or {})
    if spec == "apriltag":
        try:
            config = AprilTagConfig(**opts)
        except TypeError as exc:
            raise ClassifierError(f"classifier 'apriltag': bad options {opts}: {exc}") from exc
        return AprilTagClassifier(config)
    if not isinstance(spec, str) or not (match := _SPEC.match(spec)):
        raise ClassifierError(
            f"classifier spec {spec!r} must be 'apriltag' or 'module.path:factory'"
        )
    module_name, attr = match["module"], match["attr"]
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise ClassifierError(
            f"classifier {spec!r}: module {module_name!r} cannot be imported: {exc!r}"
        ) from exc
    factory = getattr(module, attr, None)
    if factory is None:
        raise ClassifierError(f"classifier {spec!r}: module {module_name!r} has no {attr!r}")
    if not callable(factory):
        raise ClassifierError(
            f"classifier {spec!r}: {attr!r} is a {type(factory).__name__}, not a factory"
        )
    try:
        inner = factory(**opts)
    except Exception as exc:
        raise ClassifierError(f"classifier {spec!r}: {attr}(**{opts}) raised {exc!r}") from exc
    if not isinstance(inner, Classifier):
        raise ClassifierError(
            f"classifier {spec!r}: {attr}() returned {type(inner).__name__}, which lacks the "
            "Classifier protocol (a name and a classify(frame) -> Classification method)"
        )
    return CheckedClassifier(spec, inner)
