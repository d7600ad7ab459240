"""The vision service: every camera frame becomes a timestamped ball measurement.

For each frame (in arrival order): the ball detector runs on the window the camera sent,
with the tracker's prediction; the pitcher-hand tracker decides held / thrown; the ROI
tracker plans the next window, which is requested from the camera. Each processed frame
yields a :class:`~schemas.vision.BallMeasurement` stamped with the frame's exposure time,
"not found" included. Frames of the wrong size, out of order or repeated are counted and
skipped; the service keeps running.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from schemas.base import Message
from schemas.camera import CameraFrameHeader, Roi
from schemas.keys import Keys
from schemas.vision import BallMeasurement, PitcherHandState
from services.handler import Emitter, ServiceHandler, Sub
from vision_service.config import VisionConfig
from vision_service.detector import BallDetector, Detection, Prediction
from vision_service.intrinsics import normalise
from vision_service.pitcher import PitcherHandTracker, ThrowState
from vision_service.roi import RoiTracker


class VisionHandler(ServiceHandler):
    """Vision logic, transport-free."""

    name = "vision"
    rounds = (0,)

    def __init__(self, cfg: VisionConfig, keys: Keys, latest_only: bool = False) -> None:
        """Build the detector, the ROI tracker and the pitcher-hand tracker."""
        self.cfg = cfg
        self.keys = keys
        self.latest_only = latest_only
        self.detector = BallDetector(cfg)
        self.tracker = RoiTracker(cfg)
        self.pitcher = PitcherHandTracker(cfg)
        self._frames: list[tuple[CameraFrameHeader, bytes]] = []
        self._last_frame = -1
        self._prediction: Prediction | None = None
        self._requested: tuple[int, int, int, int] | None = None
        self._pitcher_state = "unknown"
        self.counts = {"frames": 0, "found": 0, "bad_frames": 0, "out_of_order": 0,
                       "dropped_frames": 0, "roi_requests": 0}

    def subscriptions(self) -> list[Sub]:
        """Camera frames (pixels as payload)."""
        return [Sub(self.keys.camera_frame, CameraFrameHeader, frames=True,
                    latest_only=self.latest_only, sources=("sim", "vision"))]

    def reset(self, episode: int) -> None:
        """A new throw: forget the track, the throw decision and the frame numbering."""
        self.tracker.reset()
        self.pitcher.reset()
        self._frames = []
        self._last_frame = -1
        self._prediction = None
        self._requested = None
        self._pitcher_state = "unknown"

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Queue frames for processing."""
        if isinstance(msg, CameraFrameHeader) and payload is not None:
            self._frames.append((msg, payload))

    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        """Process the queued frames in order."""
        frames, self._frames = self._frames, []
        for header, payload in frames:
            self._process(header, payload, out)

    def _process(self, h: CameraFrameHeader, payload: bytes, out: Emitter) -> None:
        if h.frame_number <= self._last_frame:
            self.counts["out_of_order"] += 1
            return
        if h.full_width != self.cfg.image_size[0] or h.full_height != self.cfg.image_size[1]:
            self.counts["bad_frames"] += 1
            return
        if self._last_frame >= 0 and h.frame_number > self._last_frame + 1:
            self.counts["dropped_frames"] += h.frame_number - self._last_frame - 1
        self._last_frame = h.frame_number
        t0 = time.perf_counter()
        r = h.roi
        img = np.frombuffer(payload, np.uint8).reshape(r.h, r.w, 3)
        det = self.detector.detect(img, (r.x0, r.y0), self._prediction)
        pstate = self.pitcher.update(h.frame_number, h.stamp, img, (r.x0, r.y0), det)
        decision = self.tracker.update(h.frame_number, h.stamp, det)
        self._prediction = decision.prediction
        self.counts["frames"] += 1
        fields = self._ball_fields(det)
        out.emit(self.keys.ball, BallMeasurement, stamp=h.stamp, frame_number=h.frame_number,
                 roi=r, processing_s=min(time.perf_counter() - t0, 10.0), **fields)
        state = pstate.state.value if pstate.state is ThrowState.THROWN else "held"
        if state != self._pitcher_state or h.frame_number % 10 == 0:
            self._pitcher_state = state
            glove = pstate.glove
            out.emit(self.keys.pitcher, PitcherHandState, stamp=h.stamp,
                     frame_number=h.frame_number, state=state,
                     glove_u=None if glove is None else float(glove[0]),
                     glove_v=None if glove is None else float(glove[1]),
                     release_time=None if pstate.release_time is None
                     else max(pstate.release_time, 0.0))
        roi = decision.roi
        want = (roi.x0, roi.y0, roi.width, roi.height)
        if want != self._requested:
            self._requested = want
            self.counts["roi_requests"] += 1
            out.emit(self.keys.camera_roi, _roi_request(), stamp=h.stamp,
                     roi=Roi(x0=roi.x0, y0=roi.y0, w=roi.width, h=roi.height),
                     from_frame=h.frame_number + 1)

    def _ball_fields(self, det: Detection) -> dict[str, Any]:
        if not det.found or not (math.isfinite(det.u) and math.isfinite(det.v)):
            return {"found": False}
        self.counts["found"] += 1
        x, y = normalise(det.u, det.v, self.cfg.intrinsics)
        return {"found": True, "u": det.u, "v": det.v, "x_n": x, "y_n": y,
                "radius_px": det.radius_px if math.isfinite(det.radius_px) else 0.0,
                "confidence": float(min(max(det.confidence, 0.0), 1.0))}

    def counters(self) -> dict[str, int]:
        """Frames processed, found, bad, out of order, dropped; ROI requests."""
        return dict(self.counts)


def _roi_request() -> type[Message]:
    from schemas.camera import RoiRequest

    return RoiRequest
