"""Eq. (7): camera twist -> joint velocity, with redundancy and limits.

q_dot = J_W^# T_c v_c + N_J K_r q_dot_r, where J is the (6, 7) camera Jacobian in world
axes ([v; w], LOCAL_WORLD_ALIGNED), T_c = blockdiag(R_wc, R_wc), J_W^# a weighted,
damped least-squares pseudo-inverse (the track, index 0, carries a large weight so it
moves only when the arm cannot do the motion) and N_J = I - J_W^# J. The command is then
scaled as a whole (its direction kept) so that joint velocity and acceleration limits
hold; no joint is clipped on its own. A joint that would run into its position limit
(closer than its stopping distance) is taken out of the task at the speed that still
stops in time, and the other joints re-solve the twist (a light version of the
saturation-in-the-null-space scheme); the final scaling also honours the position
bound, so q_ref never leaves [q_min + margin, q_max - margin].
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from controller_service.config import ControllerConfig
from services.robot.limits import JointLimits

Arr = npt.NDArray[np.float64]


@functools.cache
def _jit() -> Any:
    """The compiled solve (:mod:`controller_service.servo_jit`), imported on first use.

    The controller pays for Numba, not every importer of this module.
    """
    from controller_service import servo_jit

    return servo_jit


def warm_up() -> None:
    """Load (or compile) the compiled solve now: a controller's start, not its first step."""
    _jit().warm_up()


@dataclass(frozen=True)
class JointStep:
    """Result of one mapping step.

    Attributes:
        qd: joint velocity reference (n,).
        q: joint position reference, q_prev + qd * dt (n,).
        scale: factor applied to the unconstrained command (1 = not limited).
        manipulability: sqrt(det(J J^T)).
        sigma_min: smallest singular value of the weighted Jacobian.
        damping: lambda^2 used by the DLS inverse.
        saturated: True when any limit changed the command.
    """

    qd: Arr
    q: Arr
    scale: float
    manipulability: float
    sigma_min: float
    damping: float
    saturated: bool


def twist_to_world(v_c: Arr, r_wc: Arr) -> Arr:
    """T_c of (7): [R p_dot; R w], from camera axes to world axes."""
    return np.concatenate([r_wc @ v_c[:3], r_wc @ v_c[3:]])


def weighted_dls_pinv(j: Arr, w_inv: Arr, eps: float, lam_max: float) -> tuple[Arr, float, float]:
    """Weighted damped pseudo-inverse J^# = W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1.

    lambda^2 = lam_max^2 (1 - (sigma_min / eps)^2) when sigma_min < eps, else 0, with
    sigma_min the smallest singular value of J W^-1/2. Returns (J^#, sigma_min, lambda^2).
    """
    sw = np.sqrt(w_inv)
    sig = np.linalg.svd(j * sw[None, :], compute_uv=False)
    s_min = float(sig[-1])
    lam2 = lam_max**2 * (1.0 - (s_min / eps) ** 2) if s_min < eps else 0.0
    a = (j * w_inv[None, :]) @ j.T + lam2 * np.eye(j.shape[0])
    pinv = (w_inv[:, None] * j.T) @ np.linalg.inv(a)
    return np.asarray(pinv, dtype=np.float64), s_min, lam2


def manipulability(j: Arr) -> float:
    """Yoshikawa's measure sqrt(det(J J^T))."""
    return float(np.sqrt(max(np.linalg.det(j @ j.T), 0.0)))


def joint_limit_gradient(q: Arr, lim: JointLimits) -> Arr:
    """Gradient of H = sum(((q - q_mid) / (q_max - q_min))^2) / (2 n)."""
    rng = lim.q_max - lim.q_min
    mid = 0.5 * (lim.q_max + lim.q_min)
    return np.asarray((q - mid) / rng**2 / q.size, dtype=np.float64)


def manipulability_gradient(
    q: Arr, jac: Callable[[Arr], Arr], m0: float, skip: tuple[int, ...] = (0,), h: float = 1e-5
) -> Arr:
    """Forward-difference gradient of the manipulability (the track, index 0, is skipped).

    A translation of the whole arm along the track does not change J in world axes.
    """
    g = np.zeros(q.size)
    for i in range(q.size):
        if i in skip:
            continue
        dq = q.copy()
        dq[i] += h
        g[i] = (manipulability(jac(dq)) - m0) / h
    return g


def stopping_speeds(q: Arr, qd: Arr, lim: JointLimits, margin: float, dt: float) -> Arr:
    """Per joint, the largest speed in the direction of qd that can still stop in time.

    For a joint moving towards a limit at distance d (minus ``margin``) the speed v may
    not exceed the root of v dt + v^2 / (2 a) = d (one more step at v, then a full stop),
    which also covers the discrete deceleration. Joints moving away: no bound (inf).
    """
    d = np.where(qd > 0.0, lim.q_max - margin - q, q - (lim.q_min + margin))
    d = np.maximum(d, 0.0)
    a = lim.qdd_max
    v_ok = a * (np.sqrt(dt * dt + 2.0 * d / a) - dt)
    return np.asarray(np.where(qd == 0.0, np.inf, v_ok), dtype=np.float64)


def position_speed_bound(q: Arr, qd: Arr, lim: JointLimits, margin: float, dt: float) -> float:
    """Largest factor k <= 1 such that k * qd can still stop before each position limit."""
    v_ok = stopping_speeds(q, qd, lim, margin, dt)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(qd != 0.0, v_ok / np.abs(qd), np.inf)
    return float(min(1.0, np.min(ratios)))


def limit_command(
    qd_cmd: Arr, qd_prev: Arr, q: Arr, lim: JointLimits, cfg: ControllerConfig
) -> tuple[Arr, float]:
    """Scale the whole command so that velocity, acceleration and position limits hold.

    First the largest k in [0, k_v] (k_v from velocity and position limits) with
    |k qd_cmd - qd_prev| <= qdd_max dt for every joint: the direction of qd_cmd is kept.
    If no such k exists (the previous velocity points elsewhere), the command moves from
    qd_prev towards k_v qd_cmd by the largest common fraction the acceleration allows.
    Returns (qd, k) where k is the factor applied (the fraction in the fallback case).
    """
    dt = cfg.dt
    with np.errstate(divide="ignore", invalid="ignore"):
        k_vel = float(np.min(np.where(qd_cmd != 0.0, lim.qd_max / np.abs(qd_cmd), np.inf)))
    k_v = min(1.0, k_vel, position_speed_bound(q, qd_cmd, lim, cfg.limit_margin, dt))
    lo, hi = 0.0, k_v
    dv = lim.qdd_max * dt
    for i in range(qd_cmd.size):
        if qd_cmd[i] == 0.0:
            if abs(qd_prev[i]) > dv[i]:
                lo, hi = 1.0, 0.0  # this joint cannot stop in one step: infeasible
            continue
        a = (qd_prev[i] - dv[i]) / qd_cmd[i]
        b = (qd_prev[i] + dv[i]) / qd_cmd[i]
        lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
    if lo <= hi:
        return np.asarray(hi * qd_cmd, dtype=np.float64), hi
    target = k_v * qd_cmd
    delta = target - qd_prev
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = float(np.min(np.where(delta != 0.0, dv / np.abs(delta), np.inf)))
    frac = min(1.0, frac)
    return np.asarray(qd_prev + frac * delta, dtype=np.float64), frac


def decelerate(qd_prev: Arr, lim: JointLimits, dt: float) -> Arr:
    """One step of a defined stop: all joints slow down together at the allowed rate.

    The common factor makes every joint reach zero at the same time, the slowest joint
    (relative to its acceleration limit) using its full acceleration.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        t_stop = float(np.max(np.where(qd_prev != 0.0, np.abs(qd_prev) / lim.qdd_max, 0.0)))
    if t_stop <= dt:
        return np.zeros_like(qd_prev)
    return np.asarray(qd_prev * (1.0 - dt / t_stop), dtype=np.float64)


def _solve_numpy(j: Arr, v_w: Arr, w_inv: Arr, qd_r: Arr, q_ref_prev: Arr, qd_prev: Arr,
                 lim: JointLimits, cfg: ControllerConfig,
                 limits: bool) -> tuple[Arr, float, float, float]:
    """The solve of :func:`map_twist` in numpy (the reference of :mod:`servo_jit`)."""
    n = w_inv.size
    fixed = np.zeros(n)  # velocities of joints taken out of the task (position limits)
    locked = np.zeros(n, dtype=bool)
    for _ in range(n if limits else 1):
        w_act = np.where(locked, 0.0, w_inv)
        pinv, s_min, lam2 = weighted_dls_pinv(j, w_act, cfg.dls_epsilon, cfg.dls_lambda_max)
        qd = pinv @ (v_w - j @ fixed) + (np.eye(n) - pinv @ j) @ np.where(locked, 0.0, qd_r)
        qd = np.where(locked, fixed, qd)
        if not limits:
            break
        v_ok = stopping_speeds(q_ref_prev, qd, lim, cfg.limit_margin, cfg.dt)
        over = ~locked & (np.abs(qd) > v_ok)
        if not np.any(over):
            break
        worst = int(np.argmax(np.where(over, np.abs(qd) - v_ok, -np.inf)))
        locked[worst] = True
        fixed[worst] = np.sign(qd[worst]) * v_ok[worst]
    scale = 1.0
    if limits:
        qd, scale = limit_command(qd, qd_prev, q_ref_prev, lim, cfg)
    return qd, s_min, lam2, scale


def map_twist(
    v_c: Arr,
    r_wc: Arr,
    jac: Callable[[Arr], Arr],
    q: Arr,
    q_ref_prev: Arr,
    qd_prev: Arr,
    lim: JointLimits,
    cfg: ControllerConfig,
    limits: bool = True,
    secondary: bool = True,
    j: Arr | None = None,
    compiled: bool = True,
) -> JointStep:
    """Eq. (7): the joint velocity and position references for a camera twist v_c.

    Args:
        v_c: camera twist [p_dot; w] in the camera frame (6,).
        r_wc: camera orientation, world <- camera (3, 3).
        jac: q -> (6, n) camera Jacobian in world axes.
        q: joint state at which J is evaluated (measured).
        q_ref_prev: previous position reference; the new one is q_ref_prev + qd dt.
        qd_prev: previous velocity reference (acceleration limits are relative to it).
        lim: joint limits.
        cfg: controller configuration (weights, damping, gains, dt).
        limits: False skips all limit scaling (tests).
        secondary: False drops the null-space term N_J K_r q_dot_r.
        j: ``jac(q)`` when the caller has it already.
        compiled: False computes it in numpy (the reference) instead of the compiled
            :func:`controller_service.servo_jit.map_twist_kernel` (the same steps; results
            agree to rounding).
    """
    if j is None:
        j = jac(q)
    if compiled:
        grad_extra = np.zeros(q.size)
        use_secondary = secondary and (cfg.joint_limit_gain > 0.0
                                       or cfg.manipulability_gain > 0.0)
        if use_secondary and cfg.manipulability_gain > 0.0:
            grad_extra = -cfg.manipulability_gain * manipulability_gradient(
                q, jac, manipulability(j))
        qd, q_new, scale, m, s_min, lam2 = _jit().map_twist_kernel(
            np.ascontiguousarray(j, np.float64), np.asarray(v_c, np.float64),
            np.ascontiguousarray(r_wc, np.float64), np.asarray(q, np.float64),
            np.asarray(q_ref_prev, np.float64), np.asarray(qd_prev, np.float64), lim.q_min,
            lim.q_max, lim.qd_max, lim.qdd_max, grad_extra, cfg.track_weight,
            cfg.joint_limit_gain, use_secondary, cfg.limit_margin, cfg.dt, cfg.dls_epsilon,
            cfg.dls_lambda_max, limits)
    else:
        n = q.size
        v_w = twist_to_world(v_c, r_wc)
        w_inv = np.ones(n)
        w_inv[0] = 1.0 / cfg.track_weight
        m = manipulability(j)
        qd_r = np.zeros(n)
        if secondary and (cfg.joint_limit_gain > 0.0 or cfg.manipulability_gain > 0.0):
            grad = cfg.joint_limit_gain * joint_limit_gradient(q, lim)
            if cfg.manipulability_gain > 0.0:
                grad = grad - cfg.manipulability_gain * manipulability_gradient(q, jac, m)
            qd_r = -w_inv * grad  # descent in the weighted metric; the track hardly moves
        qd, s_min, lam2, scale = _solve_numpy(j, v_w, w_inv, qd_r, q_ref_prev, qd_prev, lim,
                                              cfg, limits)
        q_new = np.clip(q_ref_prev + qd * cfg.dt, lim.q_min, lim.q_max)
    return JointStep(
        qd=np.asarray(qd, dtype=np.float64),
        q=np.asarray(q_new, dtype=np.float64),
        scale=scale,
        manipulability=m,
        sigma_min=s_min,
        damping=lam2,
        saturated=scale < 1.0 - 1e-12,
    )
