"""The vision handler on bad frames: counted, skipped, and the service keeps working."""

from __future__ import annotations

import numpy as np

from ballcatch.inprocess import _Emitter
from schemas.camera import CameraFrameHeader, Roi
from schemas.keys import Keys
from schemas.vision import BallMeasurement
from services.world import WorldConfig
from vision_service.config import VisionConfig
from vision_service.handler import VisionHandler
from vision_service.roi import TrackState

KEYS = Keys("vis")


class _Collect:
    def __init__(self):
        self.items = []

    def post(self, key, msg, payload):
        self.items.append((key, msg, payload))


def _frame(n: int, full=(500, 375), roi=(0, 0, 500, 375), ball=True):
    x0, y0, w, h = roi
    img = np.full((h, w, 3), 90, np.uint8)
    if ball:
        import cv2

        cv2.circle(img, (w // 2, h // 2), 10, (255, 115, 0), -1)
    hdr = CameraFrameHeader(stamp=1.0 + n / 112, seq=n, source="sim", frame_number=n,
                            full_width=full[0], full_height=full[1],
                            roi=Roi(x0=x0, y0=y0, w=w, h=h))
    return hdr, img.tobytes()


def _run(frames):
    h = VisionHandler(VisionConfig(), KEYS, world=WorldConfig())
    out = _Collect()
    for hdr, payload in frames:
        h.on_message(KEYS.camera_frame, hdr, payload)
    h.on_tick(0, 0.0, 0, _Emitter("vision", out))
    return h, [m for _, m, _ in out.items if isinstance(m, BallMeasurement)]


def test_every_good_frame_yields_a_measurement_found_or_not():
    """Each processed frame gives one measurement stamped with its exposure time."""
    _, meas = _run([_frame(0), _frame(1, ball=False), _frame(2)])
    assert [m.frame_number for m in meas] == [0, 1, 2]
    assert [m.found for m in meas] == [True, False, True]
    assert meas[2].stamp == 1.0 + 2 / 112


def test_bad_frames_are_counted_and_skipped():
    """Wrong sensor size, out-of-order and repeated frames are counted; gaps are drops."""
    frames = [_frame(0), _frame(1, full=(640, 480)), _frame(3), _frame(2), _frame(3),
              _frame(6)]
    h, meas = _run(frames)
    assert [m.frame_number for m in meas] == [0, 3, 6]
    c = h.counters()
    assert c["bad_frames"] == 1
    assert c["out_of_order"] == 2  # 2 after 3, and 3 again
    assert c["dropped_frames"] == 2 + 2  # 1-2 and 4-5 never processed


# --- the estimate's projection steers the window ------------------------------------------
T0, DT = 1.0, 1.0 / 112.0
P0, V0 = np.array([0.0, -0.3, 3.0]), np.array([0.8, 0.2, -1.5])  # [m], [m/s] at T0
GRAV = np.array([0.0, 9.81, 0.0])  # [m/s^2] world y = image down
CAM_SPEED = 0.5  # [m/s] the camera slides along world x (joint 0)


class _SlidingCamera:
    """Camera axes = world axes, origin (q[0], 0, 0)."""

    def camera_pose(self, q):
        return np.eye(3), np.array([q[0], 0.0, 0.0])


def _truth_px(t: float) -> tuple[float, float, float]:
    tau = t - T0
    p = P0 + V0 * tau + 0.5 * GRAV * tau * tau - np.array([CAM_SPEED * tau, 0.0, 0.0])
    return 250.0 + 500.0 * p[0] / p[2], 187.5 + 500.0 * p[1] / p[2], 500.0 * 0.06 / p[2]


def _fly(cfg: VisionConfig, hidden: range, n_frames: int):
    """Frames of a ball on a known parabola, cropped to the requested window.

    The ball is hidden in the frames of ``hidden``; one exact estimate, one joint state per
    frame. Returns the handler, the window of each frame and the measurements.
    """
    import cv2

    from schemas.camera import RoiRequest
    from schemas.estimate import TrajectoryEstimate
    from schemas.robot import JointState

    h = VisionHandler(cfg, KEYS, kin=_SlidingCamera(), world=WorldConfig())
    out = _Collect()
    em = _Emitter("vision", out)
    h.on_message(KEYS.estimate, TrajectoryEstimate(
        stamp=T0, seq=0, source="estimator", valid=True, n_samples=30, t_ref=T0,
        p0=tuple(P0), v0=tuple(V0), gravity=tuple(GRAV)), None)
    roi, windows, seen = (0, 0, 500, 375), [], 0
    for n in range(n_frames):
        t = T0 + n * DT
        q = (CAM_SPEED * (t - 0.002 - T0),) + (0.0,) * 6
        h.on_message(KEYS.joint_state, JointState(stamp=t - 0.002, seq=n, source="bridge",
                                                  step=n, q=q, qd=(CAM_SPEED,) + (0.0,) * 6),
                     None)
        full = np.full((375, 500, 3), 90, np.uint8)
        if n not in hidden:
            u, v, r = _truth_px(t)
            cv2.circle(full, (round(u), round(v)), round(r), (255, 115, 0), -1)
        x0, y0, w, hh = roi
        windows.append(roi)
        hdr = CameraFrameHeader(stamp=t, seq=n, source="sim", frame_number=n, full_width=500,
                                full_height=375, roi=Roi(x0=x0, y0=y0, w=w, h=hh))
        h.on_message(KEYS.camera_frame, hdr, full[y0:y0 + hh, x0:x0 + w].tobytes())
        h.on_tick(n, t, 0, em)
        for _, m, _ in out.items[seen:]:
            if isinstance(m, RoiRequest):
                roi = (m.roi.x0, m.roi.y0, m.roi.w, m.roi.h)
        seen = len(out.items)
    meas = [m for _, m, _ in out.items if isinstance(m, BallMeasurement)]
    return h, windows, meas


def test_lost_track_is_reacquired_in_the_window_of_the_estimate():
    """Ball unseen for 6 frames (LOST after 3): the window follows the projected estimate.

    The camera moves meanwhile; every 4th miss in a row searches the full frame; the ball is
    found again in the estimate's window.
    """
    cfg = VisionConfig(lost_after_frames=3)
    h, windows, meas = _fly(cfg, range(4, 10), 13)
    assert [m.found for m in meas] == [True] * 4 + [False] * 6 + [True] * 3
    assert windows[8] == (0, 0, 500, 375)  # after the 4th miss in a row
    for n in (5, 6, 7, 9, 10):  # the windows asked for after the other misses
        x0, y0, w, hh = windows[n]
        u, v, _ = _truth_px(T0 + n * DT)
        assert (w, hh) == (150, 150)
        assert abs(x0 + (w - 1) / 2 - u) <= 1.0 and abs(y0 + (hh - 1) / 2 - v) <= 1.0
    assert h.tracker.state is TrackState.TRACKING
    u, v, _ = _truth_px(T0 + 10 * DT)
    assert abs(meas[10].u - u) < 1.0 and abs(meas[10].v - v) < 1.0
    c = h.counters()
    assert c["roi_from_estimate"] >= 6 and c["found_in_estimate_window"] >= 1
    assert c["estimate_predictions"] == 13


def test_without_the_estimate_a_miss_searches_the_full_frame():
    """use_estimate=False: no estimate or joint-state subscription, full frame after a miss."""
    cfg = VisionConfig(lost_after_frames=3, use_estimate=False)
    h, windows, meas = _fly(cfg, range(4, 10), 13)
    assert all(windows[n] == (0, 0, 500, 375) for n in range(5, 11))
    assert meas[10].found
    assert h.counters()["roi_from_estimate"] == 0
    # the estimates still come: a release the estimator withdraws re-arms the pitcher tracker
    assert [s.key for s in h.subscriptions()] == [KEYS.camera_frame, KEYS.estimate]


def test_estimate_and_joint_state_sources_are_restricted():
    """Estimates only from the estimator, joint states only from the bridge."""
    handler = VisionHandler(VisionConfig(), KEYS, kin=_SlidingCamera(), world=WorldConfig())
    subs = {s.key: s for s in handler.subscriptions()}
    assert subs[KEYS.estimate].sources == ("estimator",)
    assert subs[KEYS.joint_state].sources == ("bridge",)
