"""The held / thrown test on MuJoCo renders: a sub-pixel release seen at the second frame.

The pitcher's glove and the ball are placed in the simulator's world (the real renderer, sensor
noise on, 2x2 supersampled pixels) and moved on a held path in front of the pitcher; then the
ball departs upwards from its held place quadratically in time, as it does from a hand that
goes on round its arc, 0.43 px off its held place at the second frame after the release.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.core import SimCore
from vision_service.config import VisionConfig
from vision_service.detector import BallDetector
from vision_service.pitcher import PitcherHandTracker, ThrowState

DT = 1.0 / 112.0
N_HELD = 30  # held frames; the release is 0.2 frame before the next exposure, as in the sim
K_REL = N_HELD - 0.2
ACC_PX = 0.6  # [px/frame^2] the ball's departure 0.5 a s^2 (the standard throws: 0.5-0.9)


@pytest.fixture(scope="module")
def core() -> SimCore:
    return SimCore(SimConfig(), world=WorldConfig())


def _throw(core: SimCore, seed: int) -> tuple[list[ThrowState], float | None, float,
                                              float | None]:
    """States frame by frame; departure measured at the deciding frame, the true one; release."""
    core.reset(seed=seed)
    cam = core.cfg.camera
    rot, c = core.camera_pose()
    rng = np.random.default_rng(seed)
    # in front of the pitcher's body, coming towards the robot (world x), as in a wind-up
    start = np.array([7.2, rng.uniform(0.0, 0.4), rng.uniform(1.5, 1.8)])  # [m] world
    vel = np.array([-0.03, rng.uniform(-0.005, 0.005), rng.uniform(-0.004, 0.004)])  # [m/frame]
    up = rot @ np.array([0.0, -1.0, 0.0])  # image up, in the world
    det, tracker = BallDetector(VisionConfig()), PitcherHandTracker(VisionConfig())
    states: list[ThrowState] = []
    measured: float | None = None
    true_dep = 0.0
    release: float | None = None
    for k in range(N_HELD + 3):
        glove = start + k * vel
        p_cam = rot.T @ (glove - c)
        s = max(k - K_REL, 0.0)  # [frames] since the release
        dep_px = 0.5 * ACC_PX * s * s
        core.place_glove(glove)
        core.place_ball(glove + up * dep_px * p_cam[2] / cam.fy)
        u = cam.fx * p_cam[0] / p_cam[2] + cam.cx
        v = cam.fy * p_cam[1] / p_cam[2] + cam.cy
        x0 = int(np.clip(round(u) - 75, 0, cam.width - 150))
        y0 = int(np.clip(round(v) - 75, 0, cam.height - 150))
        win = core.render_window((x0, y0, 150, 150))
        st = tracker.update(k, k * DT, win, (x0, y0), det.detect(win, (x0, y0)))
        if st.state is ThrowState.THROWN and ThrowState.THROWN not in states:
            measured, true_dep, release = st.departure_px, dep_px, st.release_time
        states.append(st.state)
    return states, measured, true_dep, release


def test_rendered_release_is_seen_at_the_second_frame(core: SimCore) -> None:
    """HELD on the held path; THROWN at the second frame after the release, never before.

    The release time is found within 0.75 frame, and the departure measured at the deciding
    frame is the ball's: 0.75 to 1.2 times the real one on average (0.88 measured). The
    glove's centroid follows a leaving ball only a little (it did by about 0.3 of the
    departure when the disc left out of the glove was placed on the ball, not on the glove).
    """
    ratios = []
    for seed in range(4):
        states, measured, true_dep, release = _throw(core, seed)
        assert all(s is ThrowState.HELD for s in states[:N_HELD]), seed
        assert states[N_HELD + 1] is ThrowState.THROWN, (seed, states[N_HELD:])
        assert measured is not None and true_dep > 0.0 and release is not None
        assert abs(release / DT - K_REL) < 0.75, (seed, release / DT - K_REL)
        ratios.append(measured / true_dep)
    assert 0.75 < float(np.mean(ratios)) < 1.2, ratios
