"""Palm camera: ROI rendering, pinhole projection, noise."""

from __future__ import annotations

import cv2
import mujoco
import numpy as np
import pytest

from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig
from sim_service.camera import PalmCamera, clamp_roi
from sim_service.config import CameraConfig, SimConfig
from sim_service.world import build_world_mjcf


def _world(cfg: SimConfig) -> tuple[mujoco.MjModel, mujoco.MjData, PalmCamera, SimConfig]:
    """The world of ``cfg`` with the robot at home, and its palm camera."""
    m = mujoco.MjModel.from_xml_string(build_world_mjcf(cfg, WorldConfig()))
    d = mujoco.MjData(m)
    d.qpos[:7] = WorldConfig().robot.home_q
    mujoco.mj_forward(m, d)
    return m, d, PalmCamera(m, d, cfg), cfg


@pytest.fixture(scope="module")
def scene() -> tuple[mujoco.MjModel, mujoco.MjData, PalmCamera, SimConfig]:
    """The world at home, noise-free camera."""
    return _world(SimConfig(camera=CameraConfig(pixel_noise_sigma=0.0)))


def _place_ball(m: mujoco.MjModel, d: mujoco.MjData, p_cam: np.ndarray) -> None:
    r, c = RobotKinematics().camera_pose(RobotKinematics().home_q)
    adr = m.jnt_qposadr[m.joint("ball_free").id]
    d.qpos[adr:adr + 3] = c + r @ p_cam
    mujoco.mj_forward(m, d)


def _orange_centroid(img: np.ndarray) -> tuple[float, float]:
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    mask = (hsv[..., 0] >= 8) & (hsv[..., 0] <= 22) & (hsv[..., 1] > 200) & (hsv[..., 2] > 30)
    ys, xs = np.nonzero(mask)
    assert xs.size > 100
    return float(xs.mean()), float(ys.mean())


@pytest.mark.parametrize("p_cam", [(0.05, -0.03, 2.0), (0.4, 0.2, 2.0), (-0.3, -0.25, 2.0)])
def test_ball_appears_at_its_pinhole_projection(scene, p_cam) -> None:  # type: ignore[no-untyped-def]
    """The orange blob's centroid is within 0.5 px of f X/Z + c at 2 m (u right, v down)."""
    m, d, cam, cfg = scene
    p = np.array(p_cam)
    _place_ball(m, d, p)
    c = cfg.camera
    u, v = c.fx * p[0] / p[2] + c.cx, c.fy * p[1] / p[2] + c.cy
    cu, cv = _orange_centroid(cam.render())
    assert abs(cu - u) < 0.5 and abs(cv - v) < 0.5


def test_window_equals_crop_of_full_frame(scene) -> None:  # type: ignore[no-untyped-def]
    """A 150 x 150 window rendered by itself equals the same window of the full frame.

    Both supersampled alike (``supersample_max_side = 0``: by default the full frame, a
    search window, is rendered without supersampling).
    """
    m, d, _, cfg = scene
    cam = PalmCamera(m, d, cfg.camera.model_copy(update={"supersample_max_side": 0}))
    _place_ball(m, d, np.array([0.3, 0.1, 2.0]))
    full = cam.render()
    for x0, y0 in [(250, 150), (0, 0), (350, 225), (101, 37)]:
        win = cam.render((x0, y0, 150, 150))
        assert win.shape == (150, 150, 3)
        diff = np.abs(win.astype(int) - full[y0:y0 + 150, x0:x0 + 150].astype(int))
        assert np.mean(diff > 8) < 0.002  # a few rasterisation differences on edges at most
        assert np.mean(diff) < 0.5


def test_noise_is_seeded(scene) -> None:  # type: ignore[no-untyped-def]
    """Sensor noise: same seed, same image; its standard deviation is the configured sigma."""
    m, d, _, _ = scene
    cam = PalmCamera(m, d, CameraConfig(pixel_noise_sigma=3.0))
    roi = (100, 100, 150, 150)
    a = cam.render(roi, np.random.default_rng(5))
    b = cam.render(roi, np.random.default_rng(5))
    clean = cam.render(roi)
    np.testing.assert_array_equal(a, b)
    assert 2.0 < float(np.std(a.astype(float) - clean)) < 3.5


def test_clamp_roi_keeps_windows_inside() -> None:
    """ROIs are moved inside the frame, keeping their size."""
    assert clamp_roi((-20, 300, 150, 150), 500, 375) == (0, 225, 150, 150)
    assert clamp_roi((480, -5, 150, 150), 500, 375) == (350, 0, 150, 150)
    assert clamp_roi((0, 0, 900, 900), 500, 375) == (0, 0, 500, 375)


def test_every_window_size_is_a_viewport_of_one_context() -> None:
    """Many distinct window sizes render from one GL context (no context per size)."""
    from sim_service.config import SimConfig
    from sim_service.core import SimCore

    core = SimCore(SimConfig(), world=WorldConfig())
    core.reset()
    window = None
    for i in range(24):
        side = 40 + 12 * i  # up to 316 px: inside the 500 x 375 frame
        img = core.render_window((0, 0, side, side), noise=False)
        assert img.shape == (side, side, 3)
        assert core._camera is not None
        now = core._camera._contexts
        window = window or now[False]
        assert now[False] is window and len(now) <= 2  # the window's, the detail pass's
    core.close()


CULL_WINDOWS = [(250, 150, 150, 150), (0, 0, 150, 150), (350, 225, 150, 150), (101, 37, 150, 150),
                (0, 0, 500, 375), (300, 160, 40, 40), (200, 100, 64, 48)]


@pytest.mark.parametrize("dq", [None, (0.25, -0.15, 0.2, 0.3, -0.25, 0.4, 0.0),
                                (-0.3, 0.1, -0.2, -0.4, 0.3, -0.3, 0.0)])
def test_culling_leaves_the_pixels_as_they_are(scene, dq) -> None:  # type: ignore[no-untyped-def]
    """A window drawn with the geoms outside its frustum culled equals the whole scene's.

    Byte for byte, for windows all over the frame, with the ball in some of them, the arm at
    home and turned two ways; the culling (bounding spheres and boxes outside the side
    planes or nearer than the near plane; the wrist's capsule, which holds the camera)
    leaves geoms out of most windows (else it would test nothing).
    """
    m, d, _, cfg = scene
    if dq is not None:
        m, d, _, cfg = _world(cfg)
        d.qpos[:7] += np.array(dq)
        mujoco.mj_forward(m, d)
    _place_ball(m, d, np.array([0.3, 0.1, 2.0]))
    culled = PalmCamera(m, d, cfg)
    whole = PalmCamera(m, d, cfg)
    whole.visible_in = lambda rois: np.ones((len(rois), m.ngeom), bool)  # type: ignore[method-assign]
    left_out = []
    for roi in CULL_WINDOWS:
        np.testing.assert_array_equal(culled.render(roi), whole.render(roi))
        left_out.append(culled.culled)
    assert whole.culled <= 2 and max(left_out) > m.ngeom // 3, left_out  # (ball, glove)
    wrist = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "link_6_geom")
    assert culled._enclosing() == [wrist]
    assert not culled.visible_geoms((0, 0, 500, 375))[wrist]
    culled.close()
    whole.close()


def test_detail_objects_are_left_out_of_the_window_pass_unchanged(scene) -> None:  # type: ignore[no-untyped-def]
    """The ball and the glove, drawn over by their boxes, are left out of the window's pass.

    Byte for byte the image with them drawn in the window's pass too, for windows with the
    ball and the glove (apart and together), partly outside the window, and without.
    """
    m, d, _, cfg = scene
    left_out = PalmCamera(m, d, cfg)
    drawn = PalmCamera(m, d, cfg)
    drawn._detail_boxes = lambda roi: (PalmCamera._detail_boxes(drawn, roi)[0], [])  # type: ignore[method-assign]
    glove = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "glove_geom")
    held = 0
    for p_cam in [(0.3, 0.1, 2.0), (0.05, -0.03, 4.0)]:
        _place_ball(m, d, np.array(p_cam))
        for roi in [*CULL_WINDOWS, (210, 170, 30, 30)]:
            np.testing.assert_array_equal(left_out.render(roi), drawn.render(roi))
            held += len(left_out._detail_boxes(roi)[1])
    assert held >= 6 and glove in left_out._detail_boxes(left_out.full_roi)[1]
    left_out.close()
    drawn.close()


_THREADS_PROBE = """
import hashlib, json, os
os.environ["MUJOCO_GL"] = "egl"
from OpenGL import GL
from services.world import WorldConfig
from sim_service.camera import rasterizer_threads
from sim_service.config import CameraConfig, SimConfig
from sim_service.core import SimCore
from sim_service.throws import ThrowGenerator
core = SimCore(SimConfig(camera=CameraConfig(render_threads={n})), world=WorldConfig())
core.reset()
core.start_throw(ThrowGenerator(world=WorldConfig()).sample(1))
images = [core.render_window(w, noise=False) for w in ((175, 112, 150, 150), None)]
print(json.dumps({{"threads": rasterizer_threads(), "env": os.environ.get("LP_NUM_THREADS"),
                  "renderer": GL.glGetString(GL.GL_RENDERER).decode(),
                  "md5": [hashlib.md5(i.tobytes()).hexdigest() for i in images]}}))
"""


def test_render_threads_sets_the_rasterizer_threads_and_keeps_the_images() -> None:
    """``render_threads`` is llvmpipe's thread count in the process; the images stay the same.

    Each setting in a process of its own (Mesa reads it once a process); the environment
    is as it was afterwards (no LP_NUM_THREADS left for processes started later).
    """
    import json
    import os
    import subprocess
    import sys

    from tests.levels import ROOT

    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    env["PYTHONPATH"] = str(ROOT)
    got = {}
    for n in (0, 2):
        out = subprocess.run([sys.executable, "-c", _THREADS_PROBE.format(n=n)], env=env,
                             capture_output=True, text=True, timeout=120, check=True)
        got[n] = json.loads(out.stdout.strip().splitlines()[-1])
    if "llvmpipe" not in got[0]["renderer"]:
        pytest.skip(f"renderer {got[0]['renderer']!r}, not Mesa's llvmpipe")
    assert (got[0]["threads"], got[2]["threads"]) == (0, 2)
    assert got[0]["env"] is None and got[2]["env"] is None
    assert got[0]["md5"] == got[2]["md5"]


def _subpixel_track_error(**camera: int) -> float:
    """Mean over four places of the largest error of a small ball's chroma centroid [px].

    The ball slides by tenths of a pixel, 6 m away (radius about 5 px), noise off.
    """
    m, d, cam, cfg = _world(SimConfig(camera=CameraConfig(pixel_noise_sigma=0.0, **camera)))
    c = cfg.camera
    orange = np.array([0.75, 0.0, -0.75], np.float32)  # chroma direction, grey removed
    ys, xs = np.mgrid[0:40, 0:40]
    worst = []
    z = 6.0
    for x, y in [(0.3, 0.1), (-0.5, 0.2), (0.0, -0.3), (0.7, 0.4)]:
        u0 = int(c.fx * x / z + c.cx) - 20
        v0 = int(c.fy * y / z + c.cy) - 20
        track = []
        for i in range(11):
            px = x + 0.1 * i * z / c.fx  # 0.1 px steps along u
            _place_ball(m, d, np.array([px, y, z]))
            img = cam.render((u0, v0, 40, 40)).astype(np.float32)
            w = np.clip((img - img.mean(axis=2, keepdims=True)) @ orange - 8.0, 0.0, None)
            uc, vc = c.fx * px / z + c.cx - u0, c.fy * y / z + c.cy - v0
            w = w * (np.hypot(xs - uc, ys - vc) < 9.0)
            track.append(float((w * xs).sum() / w.sum()))
        moved = np.array(track) - track[0]
        worst.append(float(np.max(np.abs(moved - 0.1 * np.arange(11)))))
    cam.close()
    return float(np.mean(worst))


def test_detail_supersampled_pixels_track_sub_pixel_motion_linearly() -> None:
    """With the ball's box drawn again (the default) a centroid follows 0.1 px steps.

    The detail pass draws the earlier camera's pixels there (2 x 2 sub-pixels with 4x
    MSAA; a sub-window's frustum rounds a few edge samples otherwise), so the track is the
    earlier camera's (the whole window at 2 x 2 with 4x MSAA) within 5 %, and under 0.6
    times one sample per pixel's error (0.030 against 0.065 px, measured).
    """
    c = SimConfig().camera
    assert (c.supersample, c.msaa, c.detail_supersample, c.detail_msaa) == (1, 0, 2, 4)
    plain = _subpixel_track_error(detail_supersample=1, detail_msaa=0)
    earlier = _subpixel_track_error(supersample=2, msaa=4)
    fine = _subpixel_track_error()
    assert fine <= 1.05 * earlier and fine < 0.6 * plain and fine < 0.05, (fine, earlier, plain)


@pytest.mark.parametrize("k", [2, 3, 4])
def test_block_mean_equals_the_float_mean_rounded_half_up(k):
    """The integer k x k average gives exactly the float32 mean + 1/2, truncated."""
    from sim_service.camera import block_mean

    rng = np.random.default_rng(k)
    for trial in range(30):
        h, w = (int(v) for v in rng.integers(1, 60, 2))
        img = rng.integers(0, 256, (h * k, w * k, 3), dtype=np.uint8)
        if trial % 3 == 0:  # flat patches: sums exactly on the rounding boundary
            img[:] = rng.choice([0, 1, 2, 127, 128, 254, 255])
        want = (img.reshape(h, k, w, k, 3).mean(axis=(1, 3), dtype=np.float32)
                + np.float32(0.5)).astype(np.uint8)
        assert np.array_equal(block_mean(img, k), want)


def test_search_windows_are_not_supersampled(scene) -> None:  # type: ignore[no-untyped-def]
    """Windows wider than ``supersample_max_side`` render at 1x, the ROI at ``supersample``."""
    m, d, _, cfg = scene
    c = cfg.camera.model_copy(update={"supersample": 2})
    cam = PalmCamera(m, d, c)
    assert cam.supersample_of(c.roi_size, c.roi_size) == c.supersample == 2
    assert cam.supersample_of(c.roi_size + 1, c.roi_size) == 1
    assert cam.supersample_of(c.width, c.height) == 1


def test_cameras_collected_unclosed_leave_the_others_frames_intact() -> None:
    """Cameras dropped without ``close`` and collected: another camera's frames stay as they were.

    Simulators are dropped at random and collected at random points. A render context
    freed while another camera's GL context was current freed that one's framebuffers (GL
    names are per context): its windows came out blank or stale, and a long test process
    lost its throws' decisions (``bench release`` in one process: nan).
    """
    import gc
    import random

    from sim_service.core import SimCore
    from sim_service.throws import ThrowGenerator

    def throwing(seed: int) -> SimCore:
        c = SimCore(SimConfig(), world=WorldConfig())
        c.reset()
        c.start_throw(ThrowGenerator(world=WorldConfig()).sample(seed))
        return c

    kept = throwing(1)
    windows = [(175, 112, 150, 150), None, (100, 50, 300, 300)]
    first = [kept.render_window(w, noise=False).copy() for w in windows]
    rng = random.Random(0)
    others: list[SimCore] = []
    for i in range(12):
        other = throwing(i % 5)
        for w in windows:
            other.render_window(w, noise=False)
        others.append(other)
        if rng.random() < 0.5:
            others.pop(rng.randrange(len(others)))  # dropped, not closed
        if rng.random() < 0.3:
            gc.collect()
        for w, img in zip(windows, first, strict=True):
            np.testing.assert_array_equal(kept.render_window(w, noise=False), img)
    kept.close()
