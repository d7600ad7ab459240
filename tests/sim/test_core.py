"""The simulation core: ball flight with drag, determinism, servos, frames, catching."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from services.world import WorldConfig
from sim_service.config import CameraConfig, SimConfig
from sim_service.core import SimCore
from sim_service.throws import ThrowSpec

G = np.array([0.0, 0.0, -9.81])
K = 0.0213


def _fly(p0: np.ndarray, v0: np.ndarray, t: float, k: float = K) -> np.ndarray:
    """Reference flight a = g - k |v| v (RK, tight tolerances): the state after t."""
    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        return np.concatenate([y[3:], G - k * np.linalg.norm(y[3:]) * y[3:]])
    sol = solve_ivp(rhs, (0.0, t), np.concatenate([p0, v0]), rtol=1e-11, atol=1e-11)
    return np.asarray(sol.y[:, -1])


def _spec_to(
    core: SimCore, target: np.ndarray, flight: float = 0.8, windup: float = 0.4
) -> ThrowSpec:
    """A throw from 6.3 m that puts the ball's centre at ``target`` after ``flight`` s."""
    p0 = np.array([7.2, 0.1, 1.8])
    v_guess = (target - p0) / flight - 0.5 * G * flight
    v0 = fsolve(lambda v: _fly(p0, v, flight)[:3] - target, v_guess, xtol=1e-12)
    return ThrowSpec(seed=None, release_pos=tuple(p0), release_vel=tuple(v0),
                     arrival_point=tuple(target), flight_time=flight, drag_k=K, windup_s=windup)


def _run_throw(core: SimCore, spec: ThrowSpec, close_at: float | None) -> None:
    core.start_throw(spec)
    q, _ = core.joint_state()
    while core.outcome() is None and core.time < 4.0:
        close = close_at is not None and core.time >= close_at
        core.step(q, np.zeros(7), close)


def test_drag_shortens_the_flight_as_computed() -> None:
    """A 0.8 s, ~8.5 m/s throw lands ~0.37 m short of vacuum; the flight obeys a = g - k|v|v."""
    core = SimCore(render=False, world=WorldConfig())
    p0 = np.array([7.2, 0.1, 1.8])
    v0 = (np.array([1.0, 0.0, 1.3]) - p0) / 0.8 - 0.5 * G * 0.8  # vacuum solution, 8.4 m/s
    spec = ThrowSpec(seed=None, release_pos=tuple(p0), release_vel=tuple(v0),
                     arrival_point=(1.0, 0.0, 1.3), flight_time=0.8, drag_k=K, windup_s=0.2)
    core.start_throw(spec)
    q, _ = core.joint_state()
    while core.time < 0.2 + 0.8 - 1e-9:
        core.step(q, np.zeros(7), False)
    p = core.truth().ball_pos
    vacuum = p0 + v0 * 0.8 + 0.5 * G * 0.8**2
    assert core.truth().release_time == pytest.approx(0.2)
    assert 0.33 < p[0] - vacuum[0] < 0.43  # short along the throw (thrown towards -x)
    np.testing.assert_allclose(p, _fly(p0, v0, 0.8)[:3], atol=2e-3)


def test_same_seed_same_references_same_truth() -> None:
    """Two cores with one seed and the same inputs give bit-identical truth and images."""
    cfg = SimConfig(seed=3)
    runs = []
    for _ in range(2):
        core = SimCore(cfg, world=WorldConfig())
        core.start_throw(_spec_to(core, np.array([1.0, 0.2, 1.4])))
        q0, _ = core.joint_state()
        images, truths = [], []
        for i in range(300):
            q_ref = q0 + 0.05 * np.sin(0.02 * i)
            for f in core.step(q_ref, np.zeros(7), i > 200):
                images.append(f.image)
            tr = core.truth()
            truths.append(np.concatenate([tr.ball_pos, tr.ball_vel, tr.camera_pos,
                                          core.joint_state()[0]]))
        runs.append((np.array(truths), images))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert len(runs[0][1]) == len(runs[1][1]) > 0
    for a, b in zip(runs[0][1], runs[1][1], strict=True):
        np.testing.assert_array_equal(a, b)


def test_servo_respects_velocity_acceleration_and_position_limits() -> None:
    """A far step reference: |qd| <= qd_max, |qdd| <= qdd_max, q stays inside the limits."""
    core = SimCore(render=False, world=WorldConfig())
    q_ref = np.where(np.arange(7) % 2 == 0, core.q_max + 0.5, core.q_min - 0.5)
    qs, qds = [], []
    for _ in range(1500):
        core.step(q_ref, np.zeros(7), False)
        q, qd = core.joint_state()
        qs.append(q)
        qds.append(qd)
    assert core.limit_violation()
    q_arr, qd_arr = np.array(qs), np.array(qds)
    assert np.all(np.abs(qd_arr) <= core.qd_max * (1 + 1e-12))
    acc = np.diff(qd_arr, axis=0) / core.cfg.control_period
    moving = np.all(np.abs(qd_arr[1:]) > 0, axis=1)  # stops at a limit are instantaneous
    assert np.all(np.abs(acc[moving[: len(acc)]]) <= core.qdd_max * (1 + 1e-9))
    assert np.all(q_arr >= core.q_min) and np.all(q_arr <= core.q_max)
    assert np.max(np.abs(qd_arr[:, :2]), axis=0) == pytest.approx(core.qd_max[:2], rel=1e-6)


def test_servo_tracks_a_smooth_reference() -> None:
    """With velocity feed-forward a smooth 0.5 Hz motion from rest is followed within 0.5 mrad."""
    core = SimCore(render=False, world=WorldConfig())
    q0 = core.home_q.copy()
    errs = []
    for i in range(1000):
        t = i * 0.002
        q_ref = q0 + 0.2 * (1.0 - np.cos(np.pi * t))
        qd_ref = np.full(7, 0.2 * np.pi * np.sin(np.pi * t))
        core.step(q_ref, qd_ref, False)
        errs.append(core.joint_state()[0] - (q0 + 0.2 * (1.0 - np.cos(np.pi * core.time))))
    assert np.max(np.abs(errs)) < 5e-4
    assert not core.limit_violation()


def test_frames_at_112_fps_with_the_roi() -> None:
    """About 112 frames per second, exposed within half a substep of n / 112 s, ROI applied."""
    core = SimCore(SimConfig(camera=CameraConfig(pixel_noise_sigma=0.0)), world=WorldConfig())
    core.set_roi((300, 100, 150, 150))
    frames = []
    q, _ = core.joint_state()
    for _ in range(250):
        frames.extend(core.step(q, np.zeros(7), False))
    assert [f.number for f in frames] == list(range(len(frames)))
    assert len(frames) == 57  # exposures 0 .. 56 at n / 112 s, up to t = 0.5 s
    for f in frames:
        assert abs(f.exposure_time - f.number / 112.0) <= 0.25e-3 + 1e-12
        assert f.roi == (300, 100, 150, 150) and f.image.shape == (150, 150, 3)


def test_a_stopped_camera_exposes_nothing_and_resumes_on_its_clock() -> None:
    """set_acquiring(False): no frames; on again: frames numbered by exposure time; reset: on."""
    core = SimCore(SimConfig(camera=CameraConfig(pixel_noise_sigma=0.0)), world=WorldConfig())
    q, _ = core.joint_state()

    def run(n: int) -> list[int]:
        return [f.number for _ in range(n) for f in core.step(q, np.zeros(7), False)]

    first = run(50)  # 0.1 s
    core.set_acquiring(False)
    assert run(100) == []  # 0.2 s without an exposure
    core.set_acquiring(True)
    resumed = run(50)
    assert first == list(range(len(first))) and first[-1] == 11
    assert resumed[0] == 34 and resumed == list(range(34, 34 + len(resumed)))  # 0.3 s * 112
    assert core.frames_dropped == 0  # not a dropped frame: nothing was exposed
    core.set_acquiring(False)
    core.reset()
    assert core.acquiring and run(5) == [0, 1]


def test_closing_time_is_the_ax12_figure() -> None:
    """Open -> closed takes about 0.3 s (90 deg sweep at the AX-12's speed)."""
    assert 0.22 < SimCore(render=False, world=WorldConfig()).measure_closing_time() < 0.35


def test_ball_into_a_closing_hand_is_caught() -> None:
    """Aimed at the palm, fingers closing 0.05 s before arrival: caught (held 0.5 s)."""
    core = SimCore(render=False, world=WorldConfig())
    r, c = core.camera_pose()
    spec = _spec_to(core, c + 0.07 * r[:, 2])
    t_close = 0.4 + 0.8 - 0.05
    _run_throw(core, spec, t_close)
    oc = core.outcome()
    assert oc is not None and oc.outcome == "caught", oc
    assert oc.arrival_time == pytest.approx(1.2, abs=0.02)
    assert core.truth().release_time == pytest.approx(0.4)


def test_ball_beside_the_palm_is_missed_with_its_distance() -> None:
    """Aimed 0.25 m beside the palm centre: missed, miss distance = closest approach."""
    core = SimCore(render=False, world=WorldConfig())
    r, c = core.camera_pose()
    target = c + 0.25 * r[:, 0]
    spec = _spec_to(core, target)
    _run_throw(core, spec, 1.0)
    oc = core.outcome()
    assert oc is not None and oc.outcome == "missed"
    # closest approach of the reference trajectory to the palm centre
    p0, v0 = np.array(spec.release_pos), np.array(spec.release_vel)
    ts = np.linspace(0.7, 0.9, 401)
    d = [np.linalg.norm(_fly(p0, v0, t)[:3] - c) for t in ts]
    assert oc.miss_distance == pytest.approx(min(d), abs=5e-3)


def test_glove_releases_the_ball_at_the_spec_state() -> None:
    """During wind-up the ball is held; just after release it has the release velocity."""
    core = SimCore(render=False, world=WorldConfig())
    spec = _spec_to(core, np.array([1.0, 0.0, 1.3]), windup=0.3)
    core.start_throw(spec)
    q, _ = core.joint_state()
    core.step(q, np.zeros(7), False)
    assert core.truth().ball_held_by_pitcher and core.truth().phase == "windup"
    np.testing.assert_allclose(core.truth().ball_pos, core.truth().glove_pos, atol=1e-12)
    while core.time < 0.3 - 1e-9:
        core.step(q, np.zeros(7), False)
    tr = core.truth()
    assert not tr.ball_held_by_pitcher and tr.phase == "flight"
    np.testing.assert_allclose(tr.ball_pos, spec.release_pos, atol=1e-6)
    np.testing.assert_allclose(tr.ball_vel, spec.release_vel, atol=5e-3)  # half-step velocity


def test_lighting_varies_smoothly_within_bounds() -> None:
    """Light diffuse factors stay within 1 +- 40 %, change over a throw, and change smoothly."""
    core = SimCore(render=False, world=WorldConfig())
    ts = np.arange(0.0, 5.0, 0.002)
    f = np.array([core.light_factors(t) for t in ts])
    assert np.all(f >= 0.6) and np.all(f <= 1.4)
    assert np.ptp(f, axis=0).min() > 0.05
    assert np.max(np.abs(np.diff(f, axis=0))) < 0.01  # per 2 ms
