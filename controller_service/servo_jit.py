"""Eq. (7)'s solve and the command's limit scaling, compiled (Numba).

:func:`controller_service.joint_map.map_twist` calls these; the pure numpy functions of
that module (``weighted_dls_pinv``, ``stopping_speeds``, ``limit_command``) are the
reference they are tested against (``tests/controller/test_servo_jit.py``). The loop that
takes joints out of the task at their position limits redoes the damped pseudo-inverse for
each joint it takes out (up to seven); in numpy each pass cost ~60 us of call overhead on
6 x 7 arrays, which set the 2 ms loop's p99 (docs/benchmarks.md, issue 26 item 3).

The arithmetic follows the numpy functions step for step (no ``fastmath``), but LAPACK's
SVD and inverse and BLAS's products are reached through other bindings than numpy's, so
results agree to rounding (~1e-15 relative), not to the bit (sigma_min, taken from an
eigenvalue, to ~1e-16 / sigma_min absolute: 1e-14 at the damping's threshold, 1e-8 at a
sigma_min of zero). Compiled code is cached beside
this file (``__pycache__``); :func:`warm_up` loads or compiles it at a service's start.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt
from numba import njit

F = npt.NDArray[np.float64]


@njit(cache=True)
def stopping_speeds(q: F, qd: F, q_min: F, q_max: F, qdd_max: F, margin: float, dt: float,
                    out: F) -> None:
    """``joint_map.stopping_speeds`` into ``out``.

    Per joint, the largest speed towards its limit (in qd's direction) that still stops in
    time (inf where qd is 0).
    """
    for i in range(q.size):
        if qd[i] == 0.0:
            out[i] = np.inf
            continue
        d = q_max[i] - margin - q[i] if qd[i] > 0.0 else q[i] - (q_min[i] + margin)
        d = max(d, 0.0)
        a = qdd_max[i]
        out[i] = a * (math.sqrt(dt * dt + 2.0 * d / a) - dt)


@njit(cache=True)
def solve_twist(j: F, v_w: F, w_inv: F, qd_r: F, q_ref_prev: F, q_min: F, q_max: F,
                qdd_max: F, margin: float, dt: float, eps: float, lam_max: float,
                limits: bool) -> tuple[F, float, float]:
    """Eq. (7) with joints taken out of the task at their position limits.

    q_dot = J_W^# (v_w - J q_fixed) + (I - J_W^# J) q_dot_r over the joints still in the
    task, J_W^# = W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1 (``joint_map.weighted_dls_pinv``; its
    sigma_min, of J W^-1/2, here the root of the smallest eigenvalue of J W^-1 J^T, a 6 x 6
    symmetric problem instead of a 6 x 7 SVD);
    while a joint in the task would pass the speed that still stops before its limit, the
    worst one is fixed at that speed and the rest solve again. Returns (q_dot, sigma_min,
    lambda^2) of the last solve.
    """
    m, n = j.shape
    fixed = np.zeros(n)
    locked = np.zeros(n, dtype=np.bool_)
    w_act = np.empty(n)
    wj = np.empty((m, n))
    v_ok = np.empty(n)
    qd = np.zeros(n)
    s_min, lam2 = 0.0, 0.0
    passes = n if limits else 1
    for _ in range(passes):
        for c in range(n):
            w_act[c] = 0.0 if locked[c] else w_inv[c]
            for r in range(m):
                wj[r, c] = j[r, c] * w_act[c]
        a = wj @ j.T  # J W^-1 J^T = (J W^-1/2)(J W^-1/2)^T: its eigenvalues are sigma^2
        s_min = math.sqrt(max(np.linalg.eigvalsh(a)[0], 0.0))
        lam2 = lam_max * lam_max * (1.0 - (s_min / eps) ** 2) if s_min < eps else 0.0
        for r in range(m):
            a[r, r] += lam2
        pinv = np.ascontiguousarray(wj.T) @ np.linalg.inv(a)
        rhs = v_w - j @ fixed
        qr = np.empty(n)
        for c in range(n):
            qr[c] = 0.0 if locked[c] else qd_r[c]
        null = qr - pinv @ (j @ qr)
        qd = pinv @ rhs + null
        for c in range(n):
            if locked[c]:
                qd[c] = fixed[c]
        if not limits:
            break
        stopping_speeds(q_ref_prev, qd, q_min, q_max, qdd_max, margin, dt, v_ok)
        worst, excess = -1, -np.inf
        for c in range(n):
            if not locked[c] and abs(qd[c]) > v_ok[c]:
                e = abs(qd[c]) - v_ok[c]
                if e > excess:
                    worst, excess = c, e
        if worst < 0:
            break
        locked[worst] = True
        fixed[worst] = math.copysign(v_ok[worst], qd[worst]) if qd[worst] != 0.0 else 0.0
    return qd, s_min, lam2


@njit(cache=True)
def limit_command(qd_cmd: F, qd_prev: F, q: F, q_min: F, q_max: F, qd_max: F, qdd_max: F,
                  margin: float, dt: float) -> tuple[F, float]:
    """``joint_map.limit_command``: (qd, k).

    The whole command scaled so that the velocity, acceleration and position limits hold,
    its direction kept.
    """
    n = qd_cmd.size
    k_v = 1.0
    v_ok = np.empty(n)
    stopping_speeds(q, qd_cmd, q_min, q_max, qdd_max, margin, dt, v_ok)
    for i in range(n):
        if qd_cmd[i] != 0.0:
            k_v = min(k_v, qd_max[i] / abs(qd_cmd[i]), v_ok[i] / abs(qd_cmd[i]))
    lo, hi = 0.0, k_v
    for i in range(n):
        dv = qdd_max[i] * dt
        if qd_cmd[i] == 0.0:
            if abs(qd_prev[i]) > dv:
                lo, hi = 1.0, 0.0  # this joint cannot stop in one step: infeasible
            continue
        a = (qd_prev[i] - dv) / qd_cmd[i]
        b = (qd_prev[i] + dv) / qd_cmd[i]
        lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
    if lo <= hi:
        return hi * qd_cmd, hi
    frac = np.inf
    delta = k_v * qd_cmd - qd_prev
    for i in range(n):
        if delta[i] != 0.0:
            frac = min(frac, qdd_max[i] * dt / abs(delta[i]))
    frac = min(1.0, frac)
    return qd_prev + frac * delta, frac


@njit(cache=True)
def map_twist_kernel(j: F, v_c: F, r_wc: F, q: F, q_ref_prev: F, qd_prev: F, q_min: F,
                     q_max: F, qd_max: F, qdd_max: F, grad_extra: F, track_weight: float,
                     joint_limit_gain: float, secondary: bool, margin: float, dt: float,
                     eps: float, lam_max: float,
                     limits: bool) -> tuple[F, F, float, float, float, float]:
    """``joint_map.map_twist`` after the Jacobian.

    T_c, the secondary task, the solve, the limit scaling and the integration; returns (qd,
    q, scale, manipulability, sigma_min, lambda^2).

    ``grad_extra`` is added to K_r times the joint-limit gradient (the manipulability
    gradient, which needs the kinematics, is taken outside: zeros when not used).
    """
    n = q.size
    v_w = np.empty(6)
    for r in range(3):
        v_w[r] = r_wc[r, 0] * v_c[0] + r_wc[r, 1] * v_c[1] + r_wc[r, 2] * v_c[2]
        v_w[3 + r] = r_wc[r, 0] * v_c[3] + r_wc[r, 1] * v_c[4] + r_wc[r, 2] * v_c[5]
    w_inv = np.ones(n)
    w_inv[0] = 1.0 / track_weight
    manip = math.sqrt(max(np.linalg.det(j @ j.T), 0.0))
    qd_r = np.zeros(n)
    if secondary:
        for i in range(n):
            rng = q_max[i] - q_min[i]
            mid = 0.5 * (q_max[i] + q_min[i])
            grad = joint_limit_gain * ((q[i] - mid) / rng**2 / n) + grad_extra[i]
            qd_r[i] = -w_inv[i] * grad
    qd, s_min, lam2 = solve_twist(j, v_w, w_inv, qd_r, q_ref_prev, q_min, q_max, qdd_max,
                                  margin, dt, eps, lam_max, limits)
    scale = 1.0
    if limits:
        qd, scale = limit_command(qd, qd_prev, q_ref_prev, q_min, q_max, qd_max, qdd_max,
                                  margin, dt)
    q_new = np.empty(n)
    for i in range(n):
        q_new[i] = min(max(q_ref_prev[i] + qd[i] * dt, q_min[i]), q_max[i])
    return qd, q_new, scale, manip, s_min, lam2


@functools.cache
def warm_up() -> None:
    """Load (or compile, the first time on a machine) the kernels; once per process.

    For the limits both as writable arrays and as read-only ones (``JointLimits`` of the
    robot's kinematics holds read-only arrays: another type for Numba, which would
    otherwise compile it in the first step).
    """
    n = 7
    j = np.ones((6, n)) + np.eye(6, n)
    z = np.zeros(n)
    for writeable in (True, False):
        one, lo = np.ones(n), -np.ones(n)
        one.flags.writeable = lo.flags.writeable = writeable
        solve_twist(j, np.zeros(6), np.ones(n), z, z, lo, one, one, 0.01, 0.002, 0.04, 0.04,
                    True)
        limit_command(np.ones(n), z, z, lo, one, one, one, 0.01, 0.002)
        for limits in (True, False):
            map_twist_kernel(j, np.ones(6), np.eye(3), z, z, z, lo, one, one, one, z, 25.0,
                             2.0, limits, 0.01, 0.002, 0.04, 0.04, limits)
