"""Detector accuracy on MuJoCo renders of the project's world (sim_service camera)."""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
mujoco = pytest.importorskip("mujoco")
world = pytest.importorskip("sim_service.world")
camera = pytest.importorskip("sim_service.camera")
from services.robot.description import CAMERA_FRAME  # noqa: E402
from services.world import WorldConfig  # noqa: E402
from sim_service.config import SimConfig  # noqa: E402
from vision_service.config import VisionConfig  # noqa: E402
from vision_service.detector import BallDetector  # noqa: E402
from vision_service.intrinsics import project_point_camera  # noqa: E402


@pytest.fixture(scope="module")
def rig() -> tuple[Any, Any, Any]:
    cfg = SimConfig()
    try:
        model = mujoco.MjModel.from_xml_string(world.build_world_mjcf(cfg, WorldConfig()))
    except Exception as exc:
        pytest.skip(f"world does not compile yet: {exc}")
    data = mujoco.MjData(model)
    names = ["track"] + [f"j{i}" for i in range(1, 7)]
    for name, q in zip(names, WorldConfig().robot.home_q, strict=True):
        data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = q
    try:
        cam = camera.PalmCamera(model, data, cfg)
        mujoco.mj_forward(model, data)
        cam.render()
    except Exception as exc:
        pytest.skip(f"cannot render: {exc}")
    return model, data, cam


def _place_ball(model: Any, data: Any, p_w: np.ndarray) -> None:
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, world.BALL_JOINT)
    adr = model.jnt_qposadr[j]
    data.qpos[adr : adr + 3] = p_w
    data.qpos[adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
    mujoco.mj_forward(model, data)


def test_centroid_matches_projection_1_to_7_m(rig: tuple[Any, Any, Any]) -> None:
    """Ball rendered at 1-7 m: centroid within 0.5 px of the projected centre (1 px at 1 m)."""
    model, data, cam = rig
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_FRAME)
    intr = VisionConfig().intrinsics
    det = BallDetector()
    rng = np.random.default_rng(0)
    errs = []
    for dist in (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0):
        for _ in range(2):
            x_c = np.array([rng.uniform(-0.25, 0.25), rng.uniform(-0.2, 0.2), 1.0]) * dist
            r_wc = data.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # OpenCV axes
            _place_ball(model, data, data.cam_xpos[cid] + r_wc @ x_c)
            img = cam.render(rng=rng)
            d = det.detect(img)
            u, v = project_point_camera(x_c, intr)
            assert d.found, (dist, x_c)
            err = math.hypot(d.u - u, d.v - v)
            errs.append(err)
            # a sphere's image is an ellipse whose centre lies outward of the projected centre
            # by about f tan(theta) (R/d)^2: up to ~0.6 px at 1 m
            assert err < (1.0 if dist < 1.5 else 0.5), (dist, x_c, (u, v), d)
            assert abs(d.radius_px - 500.0 * 0.06 / dist) < max(1.0, 0.06 * 500 * 0.06 / dist)
    print("mujoco centroid errors [px]:", np.round(errs, 3).tolist())
    assert float(np.median(errs)) < 0.3
