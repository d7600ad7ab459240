"""The vision service: every camera frame becomes a timestamped ball measurement.

For each frame (in arrival order): the ball detector runs on the window the camera sent,
with the tracker's prediction; the pitcher-hand tracker decides held / thrown; the ROI
tracker plans the next window, which is requested from the camera. The newest trajectory
estimate and measured joint state (from the estimator and the robot bridge) give the
tracker its external prediction: the ball projected into the next exposure
(:class:`~vision_service.feedback.EstimateProjector`). Each processed frame yields a
:class:`~schemas.vision.BallMeasurement` stamped with the frame's exposure time, "not found"
included. Frames of the wrong size, out of order or repeated are counted and skipped; the
service keeps running.

In lockstep the estimate and joint state used for a frame are those published before the
current tick (the previous control step's at the latest), the same in one process or many.

While the pitcher holds the ball the detector's prior is the glove (last frame's centroid):
the held ball is there, not at an orange blob elsewhere. The pitcher state is published on
every change (a withdrawn release is "held" again with ``withdrawn_release``; the ball seen
leaving the glove sets ``separated``) and every 10th frame; an estimate with
``release_withdrawn`` for the current release re-arms the pitcher tracker.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from schemas.base import Message
from schemas.camera import CameraFrameHeader, Roi
from schemas.estimate import TrajectoryEstimate
from schemas.keys import Keys
from schemas.robot import JointState
from schemas.vision import BallMeasurement, PitcherHandState
from services.handler import Emitter, ServiceHandler, Sub
from services.robot.kinematics import CameraPoseModel
from services.world import WorldConfig
from vision_service.config import VisionConfig
from vision_service.detector import BallDetector, Detection, Prediction
from vision_service.feedback import EstimateProjector
from vision_service.intrinsics import normalise
from vision_service.pitcher import PitcherHandTracker, ThrowState
from vision_service.roi import RoiTracker, Window


class VisionHandler(ServiceHandler):
    """Vision logic, transport-free."""

    name = "vision"
    rounds = (0,)

    def __init__(self, cfg: VisionConfig, keys: Keys, latest_only: bool = False,
                 kin: CameraPoseModel | None = None, *, world: WorldConfig) -> None:
        """Build the detector, the trackers and the estimate projector.

        ``kin``: the camera pose model (default: a fresh
        :class:`~services.robot.kinematics.RobotKinematics`, the estimator's).
        """
        self.cfg = cfg
        self.keys = keys
        self.latest_only = latest_only
        self.detector = BallDetector(cfg)
        self.tracker = RoiTracker(cfg)
        self.pitcher = PitcherHandTracker(cfg)
        if kin is None:
            from services.robot.kinematics import RobotKinematics

            kin = RobotKinematics(world.robot)
        self.projector = EstimateProjector(cfg, kin, world)
        self._ext_window = False  # the window of the current frame is at the estimate
        self._frames: list[tuple[CameraFrameHeader, bytes]] = []
        self._last_frame = -1
        self._prediction: Prediction | None = None
        self._requested: tuple[int, int, int, int] | None = None
        self._pitcher_state = "unknown"
        self._pitcher_sep = False
        self._glove: tuple[float, float] | None = None  # [px] while HELD, last frame's
        self.counts = {"releases_withdrawn_by_estimator": 0, "releases_withdrawn": 0,
                       "frames": 0, "found": 0, "bad_frames": 0, "out_of_order": 0,
                       "dropped_frames": 0, "roi_requests": 0, "estimate_predictions": 0,
                       "roi_from_estimate": 0, "found_in_estimate_window": 0}

    def subscriptions(self) -> list[Sub]:
        """Camera frames (pixels as payload), joint states, trajectory estimates."""
        k = self.keys
        subs = [Sub(k.camera_frame, CameraFrameHeader, frames=True,
                    latest_only=self.latest_only, sources=("sim", "vision"))]
        if self.cfg.use_estimate:
            subs.append(Sub(k.joint_state, JointState, latest_only=self.latest_only,
                            sources=("bridge",)))
        # estimates: the ROI's prediction, and a release the estimator withdrew
        subs.append(Sub(k.estimate, TrajectoryEstimate, latest_only=self.latest_only,
                        sources=("estimator",)))
        return subs

    def reset(self, episode: int) -> None:
        """A new throw: forget the track, the estimate, the throw decision, the numbering."""
        self.tracker.restart()
        self.projector.reset()
        self._ext_window = False
        self.pitcher.reset()
        self._frames = []
        self._last_frame = -1
        self._prediction = None
        self._requested = None
        self._pitcher_state = "unknown"
        self._pitcher_sep = False
        self._glove = None

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Queue frames for processing; keep the newest estimate and joint state."""
        if isinstance(msg, CameraFrameHeader) and payload is not None:
            self._frames.append((msg, payload))
        elif isinstance(msg, JointState):
            self.projector.set_joint_state(msg)
        elif isinstance(msg, TrajectoryEstimate):
            if msg.release_withdrawn:
                self._withdrawn_by_estimator(msg)
            elif self.cfg.use_estimate:
                self.projector.set_estimate(msg)

    def _withdrawn_by_estimator(self, msg: TrajectoryEstimate) -> None:
        """The estimator found no ballistic flight after our release: re-arm the tracker."""
        rel = self.pitcher.release_time
        if rel is not None and msg.release_time is not None and (
                abs(max(rel, 0.0) - msg.release_time) < 1e-9):
            self.pitcher.withdraw()
            self.projector.reset()
            self.counts["releases_withdrawn_by_estimator"] += 1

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
        det = self.detector.detect(img, (r.x0, r.y0), self._held_prediction())
        pstate = self.pitcher.update(h.frame_number, h.stamp, img, (r.x0, r.y0), det)
        self._glove = pstate.glove if pstate.state is ThrowState.HELD else None
        self._set_external(self.tracker.next_exposure(h.stamp))
        decision = self.tracker.update(h.frame_number, h.stamp, det)
        self._prediction = decision.prediction
        self.counts["frames"] += 1
        if det.found and self._ext_window:
            self.counts["found_in_estimate_window"] += 1
        if decision.from_external:
            self.counts["roi_from_estimate"] += 1
        self._ext_window = decision.from_external and decision.roi != Window.full(
            self.cfg.image_size)
        fields = self._ball_fields(det)
        out.emit(self.keys.ball, BallMeasurement, stamp=h.stamp, frame_number=h.frame_number,
                 roi=r, processing_s=min(time.perf_counter() - t0, 10.0), **fields)
        state = pstate.state.value if pstate.state is ThrowState.THROWN else "held"
        if (state != self._pitcher_state or pstate.separated != self._pitcher_sep
                or h.frame_number % 10 == 0):
            if state == "held" and self._pitcher_state == "thrown":
                self.counts["releases_withdrawn"] += 1
            self._pitcher_state = state
            self._pitcher_sep = pstate.separated
            glove = pstate.glove
            wr = pstate.withdrawn_release if state == "held" else None
            out.emit(self.keys.pitcher, PitcherHandState, stamp=h.stamp,
                     frame_number=h.frame_number, state=state,
                     glove_u=None if glove is None else float(glove[0]),
                     glove_v=None if glove is None else float(glove[1]),
                     release_time=None if pstate.release_time is None
                     else max(pstate.release_time, 0.0),
                     separated=pstate.separated,
                     withdrawn_release=None if wr is None else max(wr, 0.0))
        roi = decision.roi
        want = (roi.x0, roi.y0, roi.width, roi.height)
        if want != self._requested:
            self._requested = want
            self.counts["roi_requests"] += 1
            out.emit(self.keys.camera_roi, _roi_request(), stamp=h.stamp,
                     roi=Roi(x0=roi.x0, y0=roi.y0, w=roi.width, h=roi.height),
                     from_frame=h.frame_number + 1)

    def _held_prediction(self) -> Prediction | None:
        """The detector's prior: while the pitcher holds the ball, the glove (last frame's).

        Until the throw the ball is in the glove, wherever the track was, and of the size it
        had there: an orange blob elsewhere and bigger (a distractor under bright light) is
        not the ball. Otherwise the ROI tracker's prediction.
        """
        if self._glove is not None:
            return Prediction(self._glove[0], self._glove[1], self.pitcher.held_radius)
        return self._prediction

    def _set_external(self, t_next: float) -> None:
        """Give the tracker the estimate's projection at ``t_next`` (or none)."""
        pred = self.projector.predict(t_next) if self.cfg.use_estimate else None
        if pred is None:
            self.tracker.clear_external_prediction()
            return
        self.counts["estimate_predictions"] += 1
        self.tracker.set_external_prediction(t_next, *pred)

    def _ball_fields(self, det: Detection) -> dict[str, Any]:
        if not det.found or not (math.isfinite(det.u) and math.isfinite(det.v)):
            return {"found": False}
        self.counts["found"] += 1
        x, y = normalise(det.u, det.v, self.cfg.intrinsics)
        return {"found": True, "u": det.u, "v": det.v, "x_n": x, "y_n": y,
                "radius_px": det.radius_px if math.isfinite(det.radius_px) else 0.0,
                "confidence": float(min(max(det.confidence, 0.0), 1.0))}

    def counters(self) -> dict[str, int]:
        """Frames processed, found, bad, out of order, dropped; ROI requests; estimate use.

        ``estimate_predictions``: frames with the estimate's projection at hand;
        ``roi_from_estimate``: next-frame predictions taken from it (the window, or the
        detector's prior in a full-frame search); ``found_in_estimate_window``: detections
        in a window centred on it.
        """
        return dict(self.counts)


def _roi_request() -> type[Message]:
    from schemas.camera import RoiRequest

    return RoiRequest
