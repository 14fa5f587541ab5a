"""Camera sources behind the :class:`companion.interfaces.Camera` protocol.

Three sources, chosen by :class:`CameraConfig` and built by :func:`open_camera`:

* :class:`OpenCvCamera`: a V4L2/USB device by index, or a GStreamer pipeline string
  (``cv2.CAP_GSTREAMER``), through ``cv2.VideoCapture``;
* :class:`FolderCamera`: a folder of images replayed in name order (optionally looping);
* :class:`RenderedCamera`: a :class:`~companion.interfaces.FrameRenderer` (the simulated world's
  camera, which ``sitl`` provides) rendering the frame seen from the pose passed to ``capture``.

Every blocking call (opening a device, grabbing a frame, decoding a file, rendering) runs on the
camera's own worker thread under a deadline (``asyncio.timeout``), so a stalled device costs the
event loop nothing and the caller gets a :class:`~companion.errors.CameraError` naming the device
after ``timeout_s``. The worker is a daemon thread that runs one call at a time, in order:
``cv2.VideoCapture`` and renderers are not thread-safe, and a read that never returns keeps
only that thread (calls queued behind it time out and are cancelled) and cannot hold up the
interpreter's exit, which a thread of ``asyncio.to_thread``'s shared executor would.

Every frame is checked before it is returned (:func:`validate_frame`): 8-bit, grayscale or
3-channel BGR, the configured size, and not one uniform value (a covered lens, a dead stream).

Geometry: each source exposes the pinhole intrinsics of the frames it returns (Hartley and
Zisserman, *Multiple View Geometry*, Eq. 6.1-6.4, as ``mission.camera`` uses them). With a
calibration file (:func:`load_calibration`) whose lens distortion is not zero, frames are
undistorted (``cv2.initUndistortRectifyMap`` and ``cv2.remap``) onto the ideal pinhole camera
``cv2.getOptimalNewCameraMatrix`` chooses with ``alpha = 0`` (every output pixel valid), and
``intrinsics`` is that camera, so that ``mission.camera.pixels_to_ground`` holds for every pixel.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import functools
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.errors import CameraError, FlightConfigError
from companion.interfaces import Camera, CameraFrame, FrameRenderer, VehiclePose
from mission.camera import CameraIntrinsics, CameraMount
from mission.errors import ConfigError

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

_log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
ImageU8 = NDArray[np.uint8]
T = TypeVar("T")

CameraSource = Literal["sim", "device", "gstreamer", "folder"]
_SOURCES: tuple[str, ...] = get_args(CameraSource)

#: File name endings :class:`FolderCamera` replays (case-insensitive).
IMAGE_SUFFIXES = frozenset(
    {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"}
)


class ReplayFinishedError(CameraError):
    """A folder replay without ``loop`` has returned its last image."""


# --- configuration ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """Which camera to use and how to read it (the ``[camera]`` section).

    ``source``: ``"sim"`` (a renderer's frames: the simulated world's), ``"device"`` (``device``,
    a V4L2 index),
    ``"gstreamer"`` (``pipeline``, ending in an ``appsink``) or ``"folder"`` (``folder``, replayed
    in name order, from the start again when ``loop``). ``width_px`` x ``height_px`` is the frame
    size every frame must have; ``hfov_deg`` gives the pinhole intrinsics (square pixels, centred
    principal point) unless ``intrinsics_file`` names an OpenCV calibration (YAML, XML or JSON with
    ``camera_matrix`` and ``distortion``, see :func:`load_calibration`). ``timeout_s`` is the
    deadline of one frame, ``open_timeout_s`` that of opening a device or pipeline. ``mount`` is
    how the camera sits on the body (``mission.camera.CameraMount``; nadir by default).
    """

    source: CameraSource = "sim"
    device: int = 0
    pipeline: str = ""
    folder: str = ""
    width_px: int = 640
    height_px: int = 480
    hfov_deg: float = 60.0
    intrinsics_file: str | None = None
    timeout_s: float = 1.0
    loop: bool = False
    open_timeout_s: float = 5.0
    mount: CameraMount = field(default_factory=CameraMount)

    def __post_init__(self) -> None:
        if self.source not in _SOURCES:
            raise FlightConfigError(
                f"camera.source must be one of {', '.join(map(repr, _SOURCES))}, "
                f"got {self.source!r}"
            )
        if not (_is_int(self.device) and 0 <= self.device <= 1023):
            raise FlightConfigError(
                f"camera.device must be a device index in 0..1023, got {self.device!r}"
            )
        for key in ("pipeline", "folder"):
            value = getattr(self, key)
            if not isinstance(value, str):
                raise FlightConfigError(f"camera.{key} must be a string, got {value!r}")
        if self.source == "gstreamer" and not self.pipeline.strip():
            raise FlightConfigError(
                "camera.pipeline must be a GStreamer pipeline ending in an appsink when "
                "camera.source = 'gstreamer', got an empty string"
            )
        if self.source == "folder" and not self.folder.strip():
            raise FlightConfigError(
                "camera.folder must name a folder of images when camera.source = 'folder', "
                "got an empty string"
            )
        for key in ("width_px", "height_px"):
            value = getattr(self, key)
            if not (_is_int(value) and 16 <= value <= 16384):
                raise FlightConfigError(
                    f"camera.{key} must be an integer number of pixels in 16..16384, got {value!r}"
                )
        if not (_is_real(self.hfov_deg) and 0.0 < self.hfov_deg < 180.0):
            raise FlightConfigError(
                f"camera.hfov_deg must lie in (0, 180) degrees, got {self.hfov_deg!r}"
            )
        if self.intrinsics_file is not None and not (
            isinstance(self.intrinsics_file, str) and self.intrinsics_file.strip()
        ):
            raise FlightConfigError(
                "camera.intrinsics_file must be the path of a calibration file or absent (None), "
                f"got {self.intrinsics_file!r}"
            )
        for key, hi in (("timeout_s", 60.0), ("open_timeout_s", 120.0)):
            value = getattr(self, key)
            if not (_is_real(value) and 0.0 < value <= hi):
                raise FlightConfigError(f"camera.{key} must lie in (0, {hi}] s, got {value!r}")
        if not isinstance(self.loop, bool):
            raise FlightConfigError(f"camera.loop must be true or false, got {self.loop!r}")
        if not isinstance(self.mount, CameraMount):
            raise FlightConfigError(
                f"camera.mount must be a mission.camera.CameraMount, got {self.mount!r}"
            )

    def calibration(self) -> Calibration:
        """The lens: from ``intrinsics_file`` if set, else the ideal pinhole of ``hfov_deg``."""
        if self.intrinsics_file is not None:
            return load_calibration(Path(self.intrinsics_file), self.width_px, self.height_px)
        k = CameraIntrinsics.from_fov(self.width_px, self.height_px, self.hfov_deg)
        return Calibration(k.matrix, np.zeros(5), self.width_px, self.height_px)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    return _is_int(value) or (isinstance(value, float) and math.isfinite(value))


# --- calibration ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Calibration:
    """A calibrated lens: the 3 x 3 camera matrix ``K`` (H&Z Eq. 6.4), OpenCV's distortion
    coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]])`` and the image size
    the calibration was made at."""

    camera_matrix: FloatArray
    distortion: FloatArray
    width_px: int
    height_px: int

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.distortion != 0.0))

    def pinhole(self) -> CameraIntrinsics:
        """The intrinsics of ``K`` itself (valid for the frames only if not ``distorted``)."""
        return _intrinsics_of(self.camera_matrix, self.width_px, self.height_px)


_DISTORTION_KEYS = ("distortion", "distortion_coefficients", "dist_coeffs")
_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)


def load_calibration(path: Path, width_px: int, height_px: int) -> Calibration:
    """Read an OpenCV calibration file for frames of ``width_px`` x ``height_px``.

    ``.yaml``, ``.yml`` and ``.xml`` files are read with ``cv2.FileStorage`` (the format OpenCV's
    calibration tools write: ``camera_matrix`` and ``distortion_coefficients`` as
    ``!!opencv-matrix``); ``.json`` files with :mod:`json`, the matrices either as OpenCV's
    ``{"type_id": "opencv-matrix", "rows", "cols", "data"}`` or as plain nested lists. The
    distortion may be called ``distortion``, ``distortion_coefficients`` or ``dist_coeffs``
    (absent means none). ``image_width`` and ``image_height``, if present, must equal the
    configured frame size. Any problem raises ``FlightConfigError`` naming
    ``camera.intrinsics_file`` and the file.
    """
    where = f"camera.intrinsics_file {str(path)!r}"
    if not path.is_file():
        raise FlightConfigError(f"{where} does not exist or is not a file")
    suffix = path.suffix.lower()
    if suffix == ".json":
        values = _read_json_calibration(path, where)
    elif suffix in (".yaml", ".yml", ".xml"):
        values = _read_filestorage_calibration(path, where)
    else:
        raise FlightConfigError(f"{where} must end in .yaml, .yml, .xml or .json")

    if values.get("camera_matrix") is None:
        raise FlightConfigError(f"{where} has no camera_matrix")
    K = np.asarray(values["camera_matrix"], dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise FlightConfigError(f"{where}: camera_matrix must be a finite 3 x 3 matrix, got {K}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FlightConfigError(f"{where}: camera_matrix focal lengths must be > 0, got {K}")
    if abs(K[0, 1]) > 1e-6 * K[0, 0] or np.any(K[1, 0] != 0) or not np.allclose(K[2], (0, 0, 1)):
        raise FlightConfigError(
            f"{where}: camera_matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), "
            f"got {K.tolist()}"
        )
    dist_raw = next((values[k] for k in _DISTORTION_KEYS if values.get(k) is not None), None)
    dist = np.zeros(5) if dist_raw is None else np.asarray(dist_raw, dtype=np.float64).ravel()
    if len(dist) not in _DISTORTION_LENGTHS or not np.all(np.isfinite(dist)):
        raise FlightConfigError(
            f"{where}: distortion must hold 4, 5, 8, 12 or 14 finite coefficients, got {dist}"
        )
    for key, expected in (("image_width", width_px), ("image_height", height_px)):
        value = values.get(key)
        if value is not None and round(float(value)) != expected:
            config_key = "width_px" if key == "image_width" else "height_px"
            raise FlightConfigError(
                f"{where} was calibrated at {key} = {value:g}, but camera.{config_key} = "
                f"{expected}: recalibrate, or set the camera to the calibrated size"
            )
    try:
        _intrinsics_of(K, width_px, height_px)
    except ConfigError as exc:
        raise FlightConfigError(f"{where}: {exc}") from exc
    return Calibration(K, dist, width_px, height_px)


def _read_json_calibration(path: Path, where: str) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FlightConfigError(f"{where} cannot be read as JSON: {exc}") from exc
    if not isinstance(doc, dict):
        raise FlightConfigError(f"{where} must hold a JSON object, got {type(doc).__name__}")
    out: dict[str, Any] = {}
    for key in ("camera_matrix", *_DISTORTION_KEYS):
        value = doc.get(key)
        if isinstance(value, dict):  # cv2.FileStorage's JSON form of a matrix
            try:
                data = np.asarray(value["data"], dtype=np.float64)
                value = data.reshape(int(value["rows"]), int(value["cols"]))
            except (KeyError, TypeError, ValueError) as exc:
                raise FlightConfigError(
                    f"{where}: {key} must hold rows, cols and data, got {value!r}"
                ) from exc
        out[key] = value
    for key in ("image_width", "image_height"):
        if isinstance(doc.get(key), (int, float)):
            out[key] = doc[key]
    return out


def _read_filestorage_calibration(path: Path, where: str) -> dict[str, Any]:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # a parse error surfaces as SystemError
        cause = exc.__cause__ or exc
        raise FlightConfigError(f"{where} cannot be parsed: {cause}") from exc
    try:
        if not fs.isOpened():
            raise FlightConfigError(f"{where} cannot be opened")
        out: dict[str, Any] = {}
        for key in ("camera_matrix", *_DISTORTION_KEYS):
            node = fs.getNode(key)
            if not node.empty():
                out[key] = node.mat()
        for key in ("image_width", "image_height"):
            node = fs.getNode(key)
            if not node.empty() and (node.isInt() or node.isReal()):
                out[key] = node.real()
        return out
    finally:
        fs.release()


def _intrinsics_of(K: FloatArray, width_px: int, height_px: int) -> CameraIntrinsics:
    return CameraIntrinsics(
        width_px, height_px, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    )


class _Undistorter:
    """Remaps frames of a distorted lens onto an ideal pinhole camera (identity without
    distortion); ``intrinsics`` is the camera of the returned frames."""

    def __init__(self, calibration: Calibration) -> None:
        self.calibration = calibration
        size = (calibration.width_px, calibration.height_px)
        self._maps: tuple[NDArray[Any], NDArray[Any]] | None = None
        if not calibration.distorted:
            self.intrinsics = calibration.pinhole()
            return
        K, dist = calibration.camera_matrix, calibration.distortion
        new_K, _ = cv2.getOptimalNewCameraMatrix(K, dist, size, 0.0, size)
        new_K = np.asarray(new_K, dtype=np.float64).reshape(3, 3)
        map1, map2 = cv2.initUndistortRectifyMap(K, dist, None, new_K, size, cv2.CV_16SC2)
        self._maps = (map1, map2)
        self.intrinsics = _intrinsics_of(np.asarray(new_K, dtype=np.float64), *size)

    def __call__(self, image: ImageU8) -> ImageU8:
        if self._maps is None:
            return image
        out = cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
        return np.asarray(out, dtype=np.uint8)


# --- frame checks -----------------------------------------------------------------------------


def validate_frame(image: object, width_px: int, height_px: int, source: str) -> ImageU8:
    """``image`` as a contiguous ``uint8`` array if it is a usable frame, else ``CameraError``.

    Usable: a numpy array of dtype ``uint8``, ``(height_px, width_px)`` grayscale or
    ``(height_px, width_px, 3)`` BGR, whose pixels are not all one value (a covered lens, a
    stream sending blank frames, a failed decode). ``source`` starts the error message.
    """
    if not isinstance(image, np.ndarray):
        raise CameraError(f"{source}: no image (got {type(image).__name__})")
    if image.dtype != np.uint8:
        raise CameraError(f"{source}: frame has dtype {image.dtype}, expected uint8")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise CameraError(
            f"{source}: frame has shape {image.shape}, expected ({height_px}, {width_px}) "
            f"grayscale or ({height_px}, {width_px}, 3) BGR"
        )
    if image.shape[:2] != (height_px, width_px):
        raise CameraError(
            f"{source}: frame is {image.shape[1]} x {image.shape[0]} px, expected "
            f"{width_px} x {height_px} px (camera.width_px x camera.height_px)"
        )
    lo, hi = int(image.min()), int(image.max())
    if lo == hi:
        raise CameraError(
            f"{source}: every pixel of the frame is {lo} (a blank frame: lens covered, "
            "no signal or a failed read)"
        )
    return np.ascontiguousarray(image)


# --- the worker thread ------------------------------------------------------------------------


class _Worker:
    """A daemon thread that runs one camera's blocking calls one at a time, in order.

    ``run`` waits for a call under a deadline; on timeout the caller's wait is cancelled (a call
    still queued is dropped; one already running finishes on the thread, its result discarded)
    and ``CameraError`` says what did not return in time.
    """

    def __init__(self, name: str) -> None:
        self._name = name
        self._jobs: queue.SimpleQueue[
            tuple[Callable[[], Any], concurrent.futures.Future[Any]] | None
        ] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._closed = False

    def _loop(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, fut = job
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                result = fn()
            except BaseException as exc:
                fut.set_exception(exc)
            else:
                fut.set_result(result)

    async def run(self, fn: Callable[[], T], timeout_s: float, what: str) -> T:
        if self._closed:
            raise CameraError(f"{what}: the camera is closed")
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name=self._name, daemon=True)
            self._thread.start()
        cfut: concurrent.futures.Future[T] = concurrent.futures.Future()
        self._jobs.put((fn, cfut))
        deadline = asyncio.timeout(timeout_s)
        try:
            async with deadline:
                return await asyncio.wrap_future(cfut)
        except TimeoutError:
            if not deadline.expired():  # the call itself raised TimeoutError
                raise
            cfut.cancel()
            raise CameraError(
                f"{what} did not return within {timeout_s:g} s (device stalled?)"
            ) from None

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._jobs.put(None)


# --- the sources ------------------------------------------------------------------------------


class OpenCvCamera:
    """A camera read through ``cv2.VideoCapture``: a device index, or a GStreamer pipeline.

    Opened on the worker thread at the first ``capture`` (or an explicit ``open``) within
    ``open_timeout_s``; each frame is grabbed within ``timeout_s`` and stamped with ``clock()``
    when the grab returns. The device's own buffer is asked to hold one frame, so a frame is at
    most one period old. ``pose`` is ignored.
    """

    def __init__(
        self,
        target: int | str,
        *,
        gstreamer: bool = False,
        calibration: Calibration,
        mount: CameraMount | None = None,
        timeout_s: float = 1.0,
        open_timeout_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._target = target
        self._gstreamer = gstreamer
        self.name = (
            f"camera.pipeline {target!r}" if gstreamer else f"camera.device {target}"
        )
        self._undistort = _Undistorter(calibration)
        self.intrinsics: CameraIntrinsics = self._undistort.intrinsics
        self.mount: CameraMount = mount if mount is not None else CameraMount()
        self._timeout_s = timeout_s
        self._open_timeout_s = open_timeout_s
        self._clock = clock
        self._cap: cv2.VideoCapture | None = None
        self._worker = _Worker(f"camera-{'gst' if gstreamer else target}")
        self._index = 0

    def _open_blocking(self) -> None:
        if self._cap is not None:
            return
        if self._gstreamer:
            cap = cv2.VideoCapture(str(self._target), cv2.CAP_GSTREAMER)
        else:
            cap = cv2.VideoCapture(int(self._target))
        if not cap.isOpened():
            cap.release()
            if self._gstreamer:
                hint = (
                    "this OpenCV was built without GStreamer"
                    if not _opencv_has_gstreamer()
                    else "check the pipeline (it must end in an appsink)"
                )
            else:
                hint = f"no such device (/dev/video{self._target}?) or it is in use"
            raise CameraError(f"{self.name} cannot be opened: {hint}")
        if not self._gstreamer:
            k = self._undistort.calibration
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, float(k.width_px))
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, float(k.height_px))
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1.0)
        self._cap = cap

    def _read_blocking(self) -> tuple[object, float]:
        self._open_blocking()
        cap = self._cap
        assert cap is not None
        if not cap.grab():
            raise CameraError(f"{self.name}: no frame (device unplugged or stream ended)")
        t = self._clock()
        ok, image = cap.retrieve()
        if not ok:
            raise CameraError(f"{self.name}: the grabbed frame could not be decoded")
        return image, t

    async def open(self) -> None:
        """Open the device now (idempotent), within ``open_timeout_s``."""
        await self._worker.run(self._open_blocking, self._open_timeout_s, f"opening {self.name}")

    async def capture(self, pose: VehiclePose | None = None) -> CameraFrame:
        """The next frame from the device; ``pose`` is ignored."""
        deadline = self._timeout_s + (0.0 if self._cap is not None else self._open_timeout_s)
        try:
            image, t = await self._worker.run(
                self._read_blocking, deadline, f"reading a frame from {self.name}"
            )
        except CameraError:
            raise
        except Exception as exc:  # cv2.error and the like, from the library
            raise CameraError(f"{self.name}: {exc}") from exc
        k = self.intrinsics
        img = validate_frame(image, k.width_px, k.height_px, f"{self.name}, frame {self._index}")
        frame = CameraFrame(self._undistort(img), t, self._index)
        self._index += 1
        return frame

    async def close(self) -> None:
        """Release the device (on the worker thread, after any read in progress)."""

        def release() -> None:
            if self._cap is not None:
                self._cap.release()
                self._cap = None

        try:
            await self._worker.run(release, self._timeout_s, f"releasing {self.name}")
        except CameraError as exc:
            _log.warning("%s; leaving it to the operating system", exc)
        finally:
            self._worker.close()


@functools.cache
def _opencv_has_gstreamer() -> bool:
    return any(
        line.strip().startswith("GStreamer:") and "YES" in line
        for line in cv2.getBuildInformation().splitlines()
    )


class FolderCamera:
    """Replays the images of a folder in name order (``IMAGE_SUFFIXES``), one per ``capture``.

    Without ``loop`` the capture after the last image raises :class:`ReplayFinishedError`; with it
    the replay starts over. An image that cannot be decoded raises ``CameraError`` naming the
    file (and the replay moves on past it). Frames are stamped with ``clock()`` when read;
    ``pose`` is ignored.
    """

    def __init__(
        self,
        folder: Path,
        *,
        calibration: Calibration,
        loop: bool = False,
        mount: CameraMount | None = None,
        timeout_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.folder = folder
        if not folder.is_dir():
            raise CameraError(f"camera.folder {str(folder)!r} does not exist or is not a folder")
        self.files: tuple[Path, ...] = tuple(
            sorted(
                (p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
                key=lambda p: p.name,
            )
        )
        if not self.files:
            raise CameraError(
                f"camera.folder {str(folder)!r} holds no images "
                f"({', '.join(sorted(IMAGE_SUFFIXES))})"
            )
        self.loop = loop
        self._undistort = _Undistorter(calibration)
        self.intrinsics: CameraIntrinsics = self._undistort.intrinsics
        self.mount: CameraMount = mount if mount is not None else CameraMount()
        self._timeout_s = timeout_s
        self._clock = clock
        self._worker = _Worker("camera-folder")
        self._next = 0
        self._index = 0

    def _read_blocking(self, path: Path) -> tuple[NDArray[Any], float]:
        try:
            data = np.frombuffer(path.read_bytes(), dtype=np.uint8)
        except OSError as exc:
            raise CameraError(f"camera.folder: {str(path)!r} cannot be read: {exc}") from exc
        t = self._clock()
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if image is None:
            raise CameraError(
                f"camera.folder: {str(path)!r} is not a readable image (corrupt or unsupported)"
            )
        out: NDArray[Any] = np.asarray(image)
        if out.ndim == 3 and out.shape[2] == 4:  # BGRA: drop the alpha channel
            out = np.asarray(cv2.cvtColor(out, cv2.COLOR_BGRA2BGR))
        return out, t

    async def capture(self, pose: VehiclePose | None = None) -> CameraFrame:
        """The next image of the folder; ``pose`` is ignored."""
        if self._next >= len(self.files):
            if not self.loop:
                raise ReplayFinishedError(
                    f"camera.folder {str(self.folder)!r}: all {len(self.files)} images replayed "
                    "(set camera.loop = true to start over)"
                )
            self._next = 0
        path = self.files[self._next]
        self._next += 1
        image, t = await self._worker.run(
            lambda: self._read_blocking(path), self._timeout_s, f"reading {str(path)!r}"
        )
        k = self.intrinsics
        img = validate_frame(image, k.width_px, k.height_px, f"camera.folder: {str(path)!r}")
        frame = CameraFrame(self._undistort(img), t, self._index)
        self._index += 1
        return frame

    async def close(self) -> None:
        self._worker.close()


class RenderedCamera:
    """A :class:`~companion.interfaces.FrameRenderer` behind the ``Camera`` protocol.

    ``capture(pose)`` renders what the renderer sees from ``pose`` on the worker thread, and
    stamps the frame with ``pose.time_s``: the frame is exposed at the pose it shows.
    """

    def __init__(self, renderer: FrameRenderer, *, timeout_s: float = 1.0) -> None:
        self.renderer = renderer
        self.intrinsics: CameraIntrinsics = renderer.intrinsics
        self.mount: CameraMount = renderer.mount
        self._timeout_s = timeout_s
        self._worker = _Worker("camera-sim")
        self._index = 0

    async def capture(self, pose: VehiclePose | None = None) -> CameraFrame:
        """The frame seen from ``pose`` (required: a rendered camera renders from it)."""
        if pose is None:
            raise CameraError("camera.source 'sim': capture needs the vehicle pose to render from")

        def render() -> ImageU8:
            return self.renderer.render(pose)

        image = await self._worker.run(render, self._timeout_s, "rendering the simulated frame")
        k = self.intrinsics
        img = validate_frame(
            image, k.width_px, k.height_px, f"camera.source 'sim', frame {self._index}"
        )
        frame = CameraFrame(img, pose.time_s, self._index)
        self._index += 1
        return frame

    async def close(self) -> None:
        self._worker.close()


def open_camera(
    config: CameraConfig,
    renderer: FrameRenderer | None = None,
    *,
    clock: Callable[[], float] = time.monotonic,
) -> Camera:
    """The camera ``config`` describes (not yet reading: devices open at the first capture).

    ``renderer`` renders the frames for ``source = "sim"`` (the simulated world's camera, built
    by the command line from ``sitl``). ``clock`` stamps the frames of real sources (the
    companion's monotonic clock). Configuration problems (a missing folder, a bad calibration
    file) raise here.
    """
    if config.source == "sim":
        if renderer is None:
            raise CameraError(
                "camera.source = 'sim' needs the simulated field or camera (sitl) to render from"
            )
        return RenderedCamera(renderer, timeout_s=config.timeout_s)
    calibration = config.calibration()
    if config.source == "folder":
        return FolderCamera(
            Path(config.folder),
            calibration=calibration,
            loop=config.loop,
            mount=config.mount,
            timeout_s=config.timeout_s,
            clock=clock,
        )
    target: int | str = config.pipeline if config.source == "gstreamer" else config.device
    return OpenCvCamera(
        target,
        gstreamer=config.source == "gstreamer",
        calibration=calibration,
        mount=config.mount,
        timeout_s=config.timeout_s,
        open_timeout_s=config.open_timeout_s,
        clock=clock,
    )

