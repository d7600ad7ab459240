"""The compiled Eq. (7) (``controller_service.servo_jit``) against the numpy reference.

``map_twist(..., compiled=False)`` is the numpy code the kernel replaced; every case runs
both and compares every output. The cases are drawn to reach each branch: joints taken out
of the task at their position limits (one and several), the damped inverse near a
singularity, the acceleration-limited fallback of the limit scaling, the manipulability
gradient computed outside the kernel, and no limits at all.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller_service import joint_map
from controller_service.config import ControllerConfig
from controller_service.joint_map import JointLimits, JointStep, map_twist
from services.robot.kinematics import RobotKinematics

RNG = np.random.default_rng(2026)


@pytest.fixture(scope="module")
def kin() -> RobotKinematics:
    """The project's Pinocchio model."""
    return RobotKinematics()


def _case(kin: RobotKinematics, lim: JointLimits, near_limit: bool) -> tuple[np.ndarray, ...]:
    q = kin.home_q + RNG.normal(scale=0.4, size=7)
    q = np.clip(q, lim.q_min + 0.05, lim.q_max - 0.05)
    q_ref = q + RNG.normal(scale=1e-3, size=7)
    if near_limit:  # a few joints a hair from a limit, so the solve takes them out
        for i in RNG.choice(7, size=int(RNG.integers(1, 4)), replace=False):
            side = lim.q_max[i] if RNG.random() < 0.5 else lim.q_min[i]
            q_ref[i] = side - np.sign(side - q_ref[i]) * RNG.uniform(0.0, 0.02)
    qd_prev = RNG.normal(scale=0.3, size=7) * lim.qd_max
    v_c = RNG.normal(size=6) * np.array([1.5, 1.5, 1.5, 3.0, 3.0, 3.0])
    return q, q_ref, qd_prev, v_c


def _compare(kin: RobotKinematics, cfg: ControllerConfig, q: np.ndarray, q_ref: np.ndarray,
             qd_prev: np.ndarray, v_c: np.ndarray,
             limits: bool = True) -> tuple[JointStep, JointStep]:
    lim = JointLimits.of(kin)
    r, _ = kin.camera_pose(q)
    args = (v_c, r, kin.camera_jacobian, q, q_ref, qd_prev, lim, cfg)
    ref = map_twist(*args, limits=limits, compiled=False)
    got = map_twist(*args, limits=limits, compiled=True)
    scale = max(1.0, float(np.max(np.abs(ref.qd))))
    np.testing.assert_allclose(got.qd, ref.qd, rtol=1e-9, atol=1e-11 * scale)
    np.testing.assert_allclose(got.q, ref.q, rtol=1e-12, atol=1e-12)
    assert got.scale == pytest.approx(ref.scale, rel=1e-9, abs=1e-12)
    assert got.saturated == ref.saturated
    assert got.manipulability == pytest.approx(ref.manipulability, rel=1e-9)
    # from an eigenvalue of J W^-1 J^T: its rounding (~1e-16 of the largest) is ~1e-8 in a
    # sigma_min of zero (two joints out of the task), against the damping's threshold of 0.04
    assert got.sigma_min == pytest.approx(ref.sigma_min, rel=1e-7, abs=1e-7)
    assert got.damping == pytest.approx(ref.damping, rel=1e-7, abs=1e-12)
    return ref, got


def test_compiled_solve_matches_numpy_everywhere(kin: RobotKinematics,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """200 drawn cases, half with joints at their limits: the same command within rounding."""
    cfg = ControllerConfig()
    lim = JointLimits.of(kin)
    passes: list[int] = []
    inverse = joint_map.weighted_dls_pinv

    def counted(*a: object, **k: object) -> object:
        passes[-1] += 1  # one solve of the numpy reference: more than one, joints taken out
        return inverse(*a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(joint_map, "weighted_dls_pinv", counted)
    limited = 0
    for n in range(200):
        passes.append(0)
        ref, _ = _compare(kin, cfg, *_case(kin, lim, near_limit=n % 2 == 0))
        limited += int(ref.saturated)
    # the draw reaches the branches it is meant to (else this test would prove little)
    assert sum(p > 1 for p in passes) >= 20, passes
    assert sum(p > 2 for p in passes) >= 5, passes
    assert limited >= 50, limited


def test_compiled_solve_near_a_singularity_and_without_limits(kin: RobotKinematics) -> None:
    """The damped inverse (sigma_min below epsilon), and ``limits=False``."""
    cfg = ControllerConfig(dls_epsilon=0.5, dls_lambda_max=0.2)  # damping on almost everywhere
    lim = JointLimits.of(kin)
    damped = 0
    for _ in range(40):
        q, q_ref, qd_prev, v_c = _case(kin, lim, near_limit=False)
        ref, _ = _compare(kin, cfg, q, q_ref, qd_prev, v_c)
        damped += int(ref.damping > 0.0)
        _compare(kin, cfg, q, q_ref, qd_prev, v_c, limits=False)
    assert damped >= 20, damped


def test_compiled_solve_with_the_manipulability_gradient(kin: RobotKinematics) -> None:
    """The gradient the kernel takes from outside (it needs the kinematics)."""
    cfg = ControllerConfig(manipulability_gain=0.5, joint_limit_gain=5.0)
    lim = JointLimits.of(kin)
    for n in range(20):
        _compare(kin, cfg, *_case(kin, lim, near_limit=n % 2 == 0))


def test_the_acceleration_fallback_of_the_limit_scaling(kin: RobotKinematics) -> None:
    """A previous velocity that points elsewhere than the command.

    No common factor keeps the direction within the acceleration limit; the command moves
    towards it instead.
    """
    cfg = ControllerConfig()
    lim = JointLimits.of(kin)
    q = np.asarray(kin.home_q, np.float64)
    qd_prev = 0.8 * lim.qd_max * np.array([1, -1, 1, -1, 1, -1, 1])
    ref, got = _compare(kin, cfg, q, q.copy(), qd_prev, np.array([-1.0, 1, -1, 2, -2, 2]))
    # each joint moved by at most its acceleration limit from the previous velocity
    dv = np.abs(got.qd - qd_prev) / (lim.qdd_max * cfg.dt)
    assert np.all(dv <= 1.0 + 1e-9)
    assert ref.scale < 1.0
