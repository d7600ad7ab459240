"""Camera drivers behind one interface, and the pump that puts their frames on the bus.

- the simulated palm camera is ``sim_service``: its frames arrive over Zenoh on
  ``camera/frame`` and it honours ``camera/roi`` requests by rendering only the window;
- :class:`OpenCvCamera`: a real camera through OpenCV / V4L2 (a USB camera in the lab);
  a window is cut from the full frame (no portable hardware-ROI control in OpenCV);
- :class:`VideoFileCamera`: a recorded video, for offline tuning and regression.

:class:`CameraPump` reads a local driver and publishes each frame exactly as the simulator
does (header as attachment, pixels as payload, exposure time in the control PC's time base
via the clock offset), so the vision handler has one input path whatever the camera.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from schemas.camera import CameraFrameHeader, Roi, RoiRequest
from schemas.errors import BallCatchError
from schemas.keys import Keys
from services.handler import Emitter

Window = tuple[int, int, int, int]  # x0, y0, w, h [px]


class CameraError(BallCatchError):
    """A camera could not be opened or stopped delivering frames."""


@dataclass(frozen=True)
class CapturedFrame:
    """One frame from a driver: number, exposure time [s], window and RGB pixels."""

    number: int
    exposure_time: float
    roi: Window
    image: npt.NDArray[np.uint8]


class CameraDriver(ABC):
    """A camera that delivers numbered, time-stamped RGB frames of a requested window."""

    width: int
    height: int

    @abstractmethod
    def set_roi(self, roi: Window | None) -> None:
        """Window of the following frames (None: the full frame)."""

    @abstractmethod
    def read(self) -> CapturedFrame | None:
        """The next frame, or None at the end of a recording."""

    @abstractmethod
    def close(self) -> None:
        """Release the device."""


def _clamp(roi: Window | None, width: int, height: int) -> Window:
    if roi is None:
        return (0, 0, width, height)
    x0, y0, w, h = roi
    w, h = min(w, width), min(h, height)
    return (min(max(x0, 0), width - w), min(max(y0, 0), height - h), w, h)


class OpenCvCamera(CameraDriver):
    """A V4L2 / USB camera (or any OpenCV source) with a software window.

    Exposure time = the time the frame was grabbed minus half a frame period (OpenCV gives
    no hardware timestamp portably); ``now`` is the clock already corrected by the offset
    to the control PC.
    """

    def __init__(self, source: int | str, now: Callable[[], float], fps: float = 112.0,
                 size: tuple[int, int] = (500, 375)) -> None:
        """Open ``source`` (device index or path/URL) and ask for the size and rate."""
        self.cap = cv2.VideoCapture(source)
        if not self.cap.isOpened():
            raise CameraError(f"cannot open camera {source!r}")
        self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, size[0])
        self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, size[1])
        self.cap.set(cv2.CAP_PROP_FPS, fps)
        self.width, self.height = size
        self.period = 1.0 / fps
        self.now = now
        self._roi: Window = (0, 0, *size)
        self._n = 0

    def set_roi(self, roi: Window | None) -> None:
        """Cut this window from the following frames."""
        self._roi = _clamp(roi, self.width, self.height)

    def _grab(self) -> tuple[npt.NDArray[np.uint8] | None, float]:
        ok, bgr = self.cap.read()
        img = np.asarray(bgr, dtype=np.uint8) if ok else None
        return img, self.now() - 0.5 * self.period

    def read(self) -> CapturedFrame | None:
        """Grab, convert to RGB, resize to the configured size, cut the window."""
        bgr, t = self._grab()
        if bgr is None:
            return None
        if bgr.shape[1] != self.width or bgr.shape[0] != self.height:
            bgr = np.asarray(cv2.resize(bgr, (self.width, self.height),
                                        interpolation=cv2.INTER_AREA), dtype=np.uint8)
        rgb = np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)
        x0, y0, w, h = self._roi
        frame = CapturedFrame(self._n, t, self._roi,
                              np.ascontiguousarray(rgb[y0:y0 + h, x0:x0 + w]))
        self._n += 1
        return frame

    def close(self) -> None:
        """Release the capture."""
        self.cap.release()


class VideoFileCamera(OpenCvCamera):
    """A recorded video: exposure times from the file's frame positions plus ``t0``."""

    def __init__(self, path: str, t0: float = 0.0, size: tuple[int, int] = (500, 375)) -> None:
        """Open the file; its own frame rate gives the period."""
        super().__init__(path, now=lambda: 0.0, fps=112.0, size=size)
        fps = self.cap.get(cv2.CAP_PROP_FPS)
        self.period = 1.0 / fps if fps and fps > 0 else 1.0 / 112.0
        self.t0 = t0

    def _grab(self) -> tuple[npt.NDArray[np.uint8] | None, float]:
        ok, bgr = self.cap.read()
        img = np.asarray(bgr, dtype=np.uint8) if ok else None
        return img, self.t0 + self._n * self.period


class CameraPump:
    """Publishes a local driver's frames on the bus and applies the ROI requests."""

    def __init__(self, driver: CameraDriver, keys: Keys, out: Emitter) -> None:
        """Bind a driver to an emitter."""
        self.driver = driver
        self.keys = keys
        self.out = out
        self.frames = 0
        self._lock = threading.Lock()

    def on_roi(self, req: RoiRequest) -> None:
        """Apply a window request from the vision handler."""
        r = req.roi
        with self._lock:
            self.driver.set_roi((r.x0, r.y0, r.w, r.h))

    def pump_one(self) -> bool:
        """Read and publish one frame; False at the end of a recording."""
        with self._lock:
            f = self.driver.read()
        if f is None:
            return False
        x0, y0, w, h = f.roi
        self.out.emit(self.keys.camera_frame, CameraFrameHeader, payload=f.image.tobytes(),
                      stamp=max(f.exposure_time, 0.0), frame_number=f.number,
                      full_width=self.driver.width, full_height=self.driver.height,
                      roi=Roi(x0=x0, y0=y0, w=w, h=h))
        self.frames += 1
        return True

    def run(self, stop: threading.Event) -> None:
        """Pump until stopped or the recording ends."""
        while not stop.is_set() and self.pump_one():
            pass
