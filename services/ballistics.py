"""Flight models of the estimator: Eq. (9), quadratic drag and an optional Magnus (spin) term.

The models, for the ball's state [p; v] (world frame):

- Eq. (9), drag-free: p(tau) = p0 + v0 tau + g tau^2 / 2 (closed form);
- drag and spin: a = g - k |v| v + w x v, with k [1/m] the drag constant and w [1/s] the
  spin vector scaled by the Magnus coefficient (w = k_m omega). w = 0 is the drag model of
  today's fit, and k = 0, w = 0 is Eq. (9) exactly (the closed form is used then).

Integration is fixed-step RK4 on a uniform grid (the drag time scale 1 / (k |v|) is about 5 s
for the handball, 0.3 s for a table-tennis ball; callers pick the step), interpolated at the
sample times by cubic Hermite. Sensitivities are by finite differences of a batch of
trajectories integrated together (dp/dp0 = I exactly: the ODE does not depend on p).

At tau = 0 every propagator returns the starting state exactly.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

EPS_V = 1e-5  # [m/s] finite-difference step on v0
EPS_K = 1e-6  # [1/m] finite-difference step on k
EPS_W = 1e-5  # [1/s] finite-difference step on w
PREDICT_STEP_S = 0.01  # [s] RK4 step of `ballistic_state` (what an estimate's predict uses)


def vacuum_positions(x: FloatArray, g: FloatArray, tau: FloatArray) -> FloatArray:
    """Eq. (9): p(tau) = p0 + v0 tau + g tau^2 / 2 for x = [p0; v0], tau (n,) -> (n, 3)."""
    return np.asarray(x[:3] + tau[:, None] * x[3:] + (0.5 * tau * tau)[:, None] * g, np.float64)


@functools.cache
def _jit() -> Any:
    """The compiled loops (:mod:`services.rk4_jit`), imported on first use.

    Only the estimator integrates batches, and only it should pay for Numba.
    """
    from services import rk4_jit

    return rk4_jit


_NO_SPIN = np.zeros(3)


def warm_up() -> None:
    """Load the compiled loops now (a service's start), not at its first update."""
    _jit().warm_up()


def _batch_args(
    P0: FloatArray, V0: FloatArray, k: FloatArray | float, W: FloatArray | None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, bool]:
    B = P0.shape[0]
    f64 = np.float64
    ks = np.array(np.broadcast_to(np.asarray(k, f64).reshape(-1), (B,)), f64)  # writable: one
    # type for Numba (a read-only view would be a second signature, loaded at first use)
    Wb = np.zeros((B, 3)) if W is None else np.ascontiguousarray(W, f64)
    return np.ascontiguousarray(P0, f64), np.ascontiguousarray(V0, f64), ks, Wb, W is not None


_NO_PLANE = np.zeros(3)


def rk4_nodes(
    P0: FloatArray,
    V0: FloatArray,
    k: FloatArray,
    g: FloatArray,
    tau_end: float,
    h: float,
    W: FloatArray | None = None,
) -> tuple[float, FloatArray, FloatArray]:
    """:func:`rk4_grid` with node-major arrays: P, V (m + 1, B, 3), P[j] the batch at node j.

    The hot path of the fit (the nominal trajectory and its perturbations, 4-8 rows): the
    loops are compiled (:func:`services.rk4_jit.rk4_kernel`); p_{j+1} = p + dt v + dt^2 / 6
    (a1 + a2 + a3), the classical RK4 for p'' = a(p') (the same as integrating p' = v with the
    stage velocities).
    """
    dt, P, V, _ = _rk4(P0, V0, k, g, tau_end, h, W, _NO_PLANE, _NO_PLANE, _jit().NO_STOP)
    return dt, P, V


def rk4_to_plane(
    P0: FloatArray,
    V0: FloatArray,
    k: FloatArray,
    g: FloatArray,
    tau_end: float,
    h: float,
    W: FloatArray | None,
    point: FloatArray,
    normal: FloatArray,
) -> tuple[float, FloatArray, FloatArray, FloatArray]:
    """:func:`rk4_nodes` up to the first node where row 0 has crossed the plane.

    Forwards (tau_end > 0) the grid ends at the first node with n . (p - point) < 0,
    backwards at the first with n . (p - point) >= 0 (its nodes are those of the whole grid).

    Returns:
        (dt, P, V, f): as :func:`rk4_nodes`, and f (nodes,) the signed distance of row 0.
    """
    J = _jit()
    return _rk4(P0, V0, k, g, tau_end, h, W, point, normal,
                J.STOP_BELOW if tau_end >= 0.0 else J.STOP_ABOVE)


def _rk4(P0: FloatArray, V0: FloatArray, k: FloatArray, g: FloatArray, tau_end: float, h: float,
         W: FloatArray | None, point: FloatArray, normal: FloatArray,
         mode: int) -> tuple[float, FloatArray, FloatArray, FloatArray]:
    """One call of :func:`services.rk4_jit.rk4_kernel` (``mode``: its stop mode)."""
    P0c, V0c, ks, Wb, spin = _batch_args(P0, V0, k, W)
    f64 = np.float64
    dt, P, V, f = _jit().rk4_kernel(P0c, V0c, ks, np.asarray(g, f64), float(tau_end), float(h),
                                    Wb, spin, np.asarray(point, f64), np.asarray(normal, f64),
                                    mode)
    return float(dt), P, V, f


def rk4_grid(
    P0: FloatArray,
    V0: FloatArray,
    k: FloatArray,
    g: FloatArray,
    tau_end: float,
    h: float,
    W: FloatArray | None = None,
) -> tuple[float, FloatArray, FloatArray]:
    """Integrate a batch of drag (and spin) trajectories on a uniform grid from 0 to tau_end.

    Args:
        P0: initial positions (B, 3) [m].
        V0: initial velocities (B, 3) [m/s].
        k: drag constants (B, 1) [1/m].
        g: gravity (3,) [m/s^2].
        tau_end: end of the grid [s] (either sign; 0 gives a zero step, both nodes the start).
        h: largest step [s].
        W: spin vectors (B, 3) [1/s], or None for no Magnus term.

    Returns:
        (step, P, V): the signed step [s] and positions, velocities at the m + 1 nodes,
        each (B, m + 1, 3) (views of :func:`rk4_nodes`' arrays).
    """
    dt, P, V = rk4_nodes(P0, V0, k, g, tau_end, h, W)
    return dt, P.transpose(1, 0, 2), V.transpose(1, 0, 2)


def hermite(
    dt: float, P: FloatArray, V: FloatArray, tau: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Cubic Hermite interpolation of grid trajectories at times ``tau`` (within the grid).

    Args:
        dt: signed grid step [s] (0: a grid of the start only, every query gets node 0).
        P: node positions (B, m + 1, 3).
        V: node velocities (B, m + 1, 3).
        tau: query times [s] (n,).

    Returns:
        Positions and velocities (B, n, 3).
    """
    if dt == 0.0:
        idx = np.zeros(tau.size, dtype=np.int64)
        return np.asarray(P[:, idx], np.float64), np.asarray(V[:, idx], np.float64)
    m = P.shape[1] - 1
    s = tau / dt
    j = np.clip(np.floor(s).astype(np.int64), 0, m - 1)
    u = (s - j)[None, :, None]
    u2, u3 = u * u, u * u * u
    p = (
        (2 * u3 - 3 * u2 + 1) * P[:, j]
        + (u3 - 2 * u2 + u) * dt * V[:, j]
        + (-2 * u3 + 3 * u2) * P[:, j + 1]
        + (u3 - u2) * dt * V[:, j + 1]
    )
    v = (
        (6 * u2 - 6 * u) * P[:, j] / dt
        + (3 * u2 - 4 * u + 1) * V[:, j]
        + (-6 * u2 + 6 * u) * P[:, j + 1] / dt
        + (3 * u2 - 2 * u) * V[:, j + 1]
    )
    return np.asarray(p, np.float64), np.asarray(v, np.float64)


def hermite_nodes(dt: float, P: FloatArray, V: FloatArray, tau: FloatArray) -> FloatArray:
    """Positions (n, B, 3) at ``tau`` (n,) of node-major grids P, V (m + 1, B, 3) (Hermite).

    :func:`hermite`'s positions, compiled (:func:`services.rk4_jit.hermite_kernel`).
    """
    f64 = np.float64
    out = _jit().hermite_kernel(float(dt), np.ascontiguousarray(P, f64),
                                np.ascontiguousarray(V, f64), np.ascontiguousarray(tau, f64))
    return np.asarray(out, f64)


def hermite_positions(dt: float, P: FloatArray, V: FloatArray, tau: FloatArray) -> FloatArray:
    """The positions of :func:`hermite` alone (B, n, 3): the fit needs no velocities."""
    Pn = np.transpose(P, (1, 0, 2))
    Vn = np.transpose(V, (1, 0, 2))
    return np.asarray(np.transpose(hermite_nodes(dt, Pn, Vn, tau), (1, 0, 2)), np.float64)


@functools.cache
def _offsets(with_k: bool, with_w: bool) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The perturbations of :func:`perturbed_batch` (read-only): on v0, on k, on w."""
    B = 4 + int(with_k) + 3 * int(with_w)
    dv, dk, dw = np.zeros((B, 3)), np.zeros((B, 1)), np.zeros((B, 3))
    dv[1:4] = EPS_V * np.eye(3)
    if with_k:
        dk[4, 0] = EPS_K
    if with_w:
        dw[B - 3 :] = EPS_W * np.eye(3)
    for a in (dv, dk, dw):
        a.flags.writeable = False
    return dv, dk, dw


def perturbed_batch(
    x: FloatArray, k: float, w: FloatArray | None, with_k: bool, with_w: bool
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray | None]:
    """Nominal trajectory plus v0 (, k) (, w) perturbations, as one batch.

    Rows: 0 nominal, 1-3 v0 + EPS_V e_j, then k + EPS_K (with_k), then w + EPS_W e_j (with_w).
    """
    dv, dk, dw = _offsets(with_k, with_w)
    B = dv.shape[0]
    P0 = np.repeat(x[None, :3], B, axis=0)
    V0 = x[3:6] + dv
    ks = k + dk
    W = None
    if w is not None or with_w:
        W = dw.copy() if w is None else w + dw
    return P0, V0, ks, W


@functools.cache
def inverse_steps(with_k: bool, with_w: bool) -> FloatArray:
    """1 / step of each perturbed row of :func:`perturbed_batch` after the nominal (read-only)."""
    steps = [EPS_V] * 3 + [EPS_K] * int(with_k) + [EPS_W] * 3 * int(with_w)
    out = 1.0 / np.array(steps)
    out.flags.writeable = False
    return out


def model_positions(
    x: FloatArray,
    k: float,
    w: FloatArray | None,
    g: FloatArray,
    tau: FloatArray,
    h: float,
    with_k: bool,
    with_w: bool,
) -> tuple[FloatArray, FloatArray]:
    """Positions at ``tau`` (n,) of the flight with state x at tau = 0, and d p / d parameters.

    Args:
        x: [p0; v0] at tau = 0.
        k: drag constant [1/m].
        w: spin vector [1/s] (3,) or None (no Magnus term).
        g: gravity (3,).
        tau: sample times relative to the state's time [s], all <= 0 or all >= 0.
        h: RK4 step [s].
        with_k: also return dp/dk.
        with_w: also return dp/dw.

    Returns:
        P (n, 3) and J (n, 3, 6 + with_k + 3 with_w) = d p_i / d [p0, v0 (, k) (, w)].
    """
    P0c, V0c, ks, Wb, spin = _batch_args(*perturbed_batch(x, k, w, with_k, with_w))
    P, J = _jit().model_kernel(P0c, V0c, ks, Wb, spin, np.asarray(g, np.float64),
                               np.ascontiguousarray(tau, np.float64), float(h),
                               inverse_steps(with_k, with_w))
    return P, J


def drag_positions(
    x: FloatArray, k: float, g: FloatArray, tau: FloatArray, h: float, with_k: bool
) -> tuple[FloatArray, FloatArray]:
    """The drag model (no spin) of :func:`model_positions`: P (n, 3), J (n, 3, 6 or 7)."""
    return model_positions(x, k, None, g, tau, h, with_k, False)


def rk4_single(
    x: FloatArray, k: float, g: FloatArray, tau: float, h: float, w: FloatArray | None = None
) -> list[float]:
    """One trajectory of :func:`rk4_nodes` (the same steps and formulas) in float arithmetic.

    A batch of one costs numpy's call overhead for every operation on a 3-vector; this is
    the same RK4 on Python floats. Returns the state [p; v] at tau (x's at tau = 0: no step).
    """
    px, py, pz, vx, vy, vz = (float(c) for c in x[:6])
    if tau == 0.0:
        return [px, py, pz, vx, vy, vz]
    gx, gy, gz = (float(c) for c in g)
    wx, wy, wz = (0.0, 0.0, 0.0) if w is None else (float(c) for c in w)
    spin = w is not None
    nk = -float(k)
    m = max(1, math.ceil(abs(tau) / h - 1e-9))
    dt = tau / m
    half, sixth, c2 = 0.5 * dt, dt / 6.0, dt * dt / 6.0
    sqrt = math.sqrt

    def accel(ux: float, uy: float, uz: float) -> tuple[float, float, float]:
        f = nk * sqrt(ux * ux + uy * uy + uz * uz)
        ax, ay, az = f * ux + gx, f * uy + gy, f * uz + gz
        if spin:
            ax += wy * uz - wz * uy
            ay += wz * ux - wx * uz
            az += wx * uy - wy * ux
        return ax, ay, az

    for _ in range(m):
        a1x, a1y, a1z = accel(vx, vy, vz)
        a2x, a2y, a2z = accel(vx + half * a1x, vy + half * a1y, vz + half * a1z)
        a3x, a3y, a3z = accel(vx + half * a2x, vy + half * a2y, vz + half * a2z)
        a4x, a4y, a4z = accel(vx + dt * a3x, vy + dt * a3y, vz + dt * a3z)
        sx, sy, sz = a1x + a2x + a3x, a1y + a2y + a3y, a1z + a2z + a3z
        px, py, pz = px + dt * vx + c2 * sx, py + dt * vy + c2 * sy, pz + dt * vz + c2 * sz
        vx += sixth * (sx + a2x + a3x + a4x)
        vy += sixth * (sy + a2y + a3y + a4y)
        vz += sixth * (sz + a2z + a3z + a4z)
    return [px, py, pz, vx, vy, vz]


def drag_state_at(
    x: FloatArray, k: float, g: FloatArray, tau: float, h: float, w: FloatArray | None = None,
    compiled: bool = False,
) -> FloatArray:
    """The state [p; v] at tau of the flight with state x at 0 (RK4, steps <= h); x at tau = 0.

    ``compiled``: :func:`services.rk4_jit.single_kernel`, the same bits as :func:`rk4_single`
    in a few microseconds instead of ~5 us a step (for the controller's 2 ms loop; it loads
    Numba).
    """
    if compiled:
        f64 = np.float64
        spin = w is not None
        return np.asarray(_jit().single_kernel(
            np.ascontiguousarray(x[:6], f64), float(k), np.ascontiguousarray(g, f64),
            float(tau), float(h), np.ascontiguousarray(w if spin else _NO_SPIN, f64), spin))
    return np.array(rk4_single(x, k, g, tau, h, w), np.float64)


def ballistic_state(
    p0: FloatArray,
    v0: FloatArray,
    k: float,
    g: FloatArray,
    tau: float,
    h: float = PREDICT_STEP_S,
    w: FloatArray | None = None,
    compiled: bool = False,
) -> tuple[FloatArray, FloatArray]:
    """Ball position [m] and velocity [m/s] at tau [s] of the flight with (p0, v0) at 0.

    Eq. (9) when the drag constant k [1/m] is 0 and there is no spin, else the model
    a = g - k |v| v (+ w x v) (RK4, steps <= h): the model of a published estimate (``p0``,
    ``v0`` at ``t_ref``, ``drag_k``). At tau = 0 it returns (p0, v0) exactly. ``compiled``:
    see :func:`drag_state_at` (the same bits).
    """
    no_spin = w is None or not np.any(w)
    if k == 0.0 and no_spin:
        return p0 + v0 * tau + 0.5 * g * tau * tau, v0 + g * tau
    x = drag_state_at(np.concatenate((p0, v0)), k, g, tau, h, None if no_spin else w,
                      compiled=compiled)
    return x[:3], x[3:]


# --- the reference propagator (adaptive DOP853, rtol = atol = 1e-12) ------------------------
# The throw generator's shooting method, the report, the dashboard and the tests' truth use
# this one: it is exact to ~1e-12 m, where the fixed-step RK4 above is tuned for the fit's speed.


def ballistic_accel(v: FloatArray, k: float, g: FloatArray) -> FloatArray:
    """Acceleration of the ball with quadratic drag: a = g - k |v| v.

    Args:
        v: velocity [m/s], shape (..., 3).
        k: drag constant rho Cd A / (2 m) [1/m].
        g: gravity vector [m/s^2], shape (3,).

    Returns:
        The acceleration [m/s^2], same shape as ``v``.
    """
    speed = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))  # [m/s]
    return np.asarray(np.asarray(g, dtype=np.float64) - k * speed * v, np.float64)


def _rhs(_t: float, y: FloatArray, k: float, g: FloatArray,
         w: FloatArray | None = None) -> FloatArray:
    """d/dt (p, v) = (v, g - k |v| v [+ w x v]): ``ballistic_accel`` and the Magnus term.

    Written on Python floats, in ``ballistic_accel``'s order of operations (bit-identical to
    it: |v|^2 summed x, y, z, then (k |v|) v): DOP853 calls this about 100 times a flight,
    and numpy's per-call overhead on 3-vectors was most of a throw's shooting method.
    """
    vx, vy, vz = float(y[3]), float(y[4]), float(y[5])
    ks = k * math.sqrt(vx * vx + vy * vy + vz * vz)
    ax = float(g[0]) - ks * vx
    ay = float(g[1]) - ks * vy
    az = float(g[2]) - ks * vz
    if w is not None:  # the Magnus term w x v
        wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
        ax += wy * vz - wz * vy
        ay += wz * vx - wx * vz
        az += wx * vy - wy * vx
    return np.array((vx, vy, vz, ax, ay, az))


def propagate(
    p0: FloatArray, v0: FloatArray, k: float, g: FloatArray, t: float
) -> tuple[FloatArray, FloatArray]:
    """Position and velocity after ``t`` seconds (negative: backwards) under drag and gravity.

    Integrated with DOP853 at rtol = atol = 1e-12.

    Args:
        p0: initial position [m] (3,).
        v0: initial velocity [m/s] (3,).
        k: drag constant [1/m].
        g: gravity [m/s^2] (3,).
        t: elapsed time [s].

    Returns:
        (p, v) at time t.
    """
    y0 = np.concatenate((np.asarray(p0, np.float64), np.asarray(v0, np.float64)))
    if t == 0.0:
        return y0[:3].copy(), y0[3:].copy()
    g_arr = np.asarray(g, np.float64)
    from scipy.integrate import solve_ivp  # on first use: 0.7 s to import
    sol = solve_ivp(_rhs, (0.0, t), y0, method="DOP853", rtol=1e-12, atol=1e-12,
                    args=(k, g_arr, None))
    y = sol.y[:, -1]
    return np.array(y[:3]), np.array(y[3:])


def sample_trajectory(
    p0: FloatArray, v0: FloatArray, k: float, g: FloatArray, times: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Positions and velocities at the sorted, non-negative ``times`` after release.

    Args:
        p0: initial position [m] (3,).
        v0: initial velocity [m/s] (3,).
        k: drag constant [1/m].
        g: gravity [m/s^2] (3,).
        times: sample times after release [s], sorted ascending, (n,).

    Returns:
        (P, V), each (n, 3).
    """
    times = np.asarray(times, np.float64)
    y0 = np.concatenate((np.asarray(p0, np.float64), np.asarray(v0, np.float64)))
    y = _reference_solve(y0, k, g, times)
    return np.array(y[:3].T), np.array(y[3:].T)


def _reference_solve(y0: FloatArray, k: float, g: FloatArray, t_eval: FloatArray,
                     w: FloatArray | None = None) -> FloatArray:
    """States (6, n) at ``t_eval`` (from 0, one sign, by |t| ascending), DOP853 at 1e-12.

    Raises:
        ValueError: the integration stopped before the last time (e.g. a flight that blows
            up under strong drag integrated backwards).
    """
    t_end = float(t_eval[-1]) if t_eval[-1] != 0.0 else 1e-9
    from scipy.integrate import solve_ivp  # on first use: 0.7 s to import
    sol = solve_ivp(_rhs, (0.0, t_end), y0, method="DOP853", rtol=1e-12, atol=1e-12,
                    args=(k, np.asarray(g, np.float64), w), t_eval=t_eval)
    y = np.asarray(sol.y, np.float64)
    if not sol.success or y.shape[1] != len(t_eval):
        raise ValueError(f"reference flight (k={k} 1/m) failed before t={t_end:.3f} s "
                         f"({len(sol.t)} of {len(t_eval)} times reached): {sol.message}")
    return y


def plane_distance(p: npt.ArrayLike, point: FloatArray, normal: FloatArray) -> float:
    """Signed distance [m] of ``p`` from the plane through ``point`` with unit ``normal``.

    Positive on the side the normal points to (the pitcher's, for the goal plane). Every
    goal-plane crossing of the project is where this changes sign from + to - (the ball moving
    towards -normal): the judge's (:func:`segment_crossing`), the throws' and the dashboard's
    (:func:`plane_crossing`) and the estimator's (``estimator_service.core``).
    """
    return float(normal @ (np.asarray(p, np.float64) - point))


def segment_crossing(
    t0: float, p0: FloatArray, t1: float, p1: FloatArray, point: FloatArray, normal: FloatArray
) -> tuple[float, FloatArray] | None:
    """Where the straight segment from (t0, p0) to (t1, p1) crosses the plane towards -normal.

    The crossing of two samples of a flight, interpolated linearly between them: (t, p), or
    None when the segment does not go from in front of the plane (distance > 0) to on or
    behind it (<= 0).
    """
    d0 = plane_distance(p0, point, normal)
    d1 = plane_distance(p1, point, normal)
    if not d0 > 0.0 >= d1:
        return None
    s = d0 / (d0 - d1)
    return t0 + s * (t1 - t0), p0 + s * (p1 - p0)


def plane_crossing(
    p0: FloatArray,
    v0: FloatArray,
    k: float,
    g: FloatArray,
    point: FloatArray,
    normal: FloatArray,
    t_max: float = 5.0,
) -> tuple[float, FloatArray] | None:
    """First time and point where the ball's centre crosses a plane moving towards -normal.

    The flight a = g - k |v| v by the reference propagator (DOP853, tolerances 1e-12).

    Args:
        p0: release position [m] (3,).
        v0: release velocity [m/s] (3,).
        k: drag constant [1/m].
        g: gravity [m/s^2] (3,).
        point: a point of the plane [m] (3,).
        normal: the plane's unit normal (3,), towards the side the ball comes from.
        t_max: longest flight considered [s].

    Returns:
        (t, p) of the crossing, or None if the ball does not cross within ``t_max``.
    """
    point = np.asarray(point, np.float64)
    normal = np.asarray(normal, np.float64)

    def event(_t: float, y: FloatArray, _k: float, _g: FloatArray, _w: None) -> float:
        return plane_distance(y[:3], point, normal)

    event.terminal = True  # type: ignore[attr-defined]
    event.direction = -1.0  # type: ignore[attr-defined]
    y0 = np.concatenate((np.asarray(p0, np.float64), np.asarray(v0, np.float64)))
    from scipy.integrate import solve_ivp  # on first use: 0.7 s to import
    sol = solve_ivp(
        _rhs,
        (0.0, t_max),
        y0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        args=(k, np.asarray(g, np.float64), None),
        events=event,
    )
    if len(sol.t_events[0]) == 0:
        return None
    return float(sol.t_events[0][0]), np.array(sol.y_events[0][0][:3])


def goal_plane_crossing(
    p0: FloatArray,
    v0: FloatArray,
    k: float,
    g: FloatArray,
    plane_x: float,
    t_max: float = 5.0,
) -> tuple[float, FloatArray] | None:
    """:func:`plane_crossing` of the plane x = ``plane_x`` (normal +x), moving towards -x.

    Kept for callers that know only an x; a world's goal plane, tilted or not, is
    :meth:`services.world.GoalPlane.flight_crossing`.
    """
    return plane_crossing(p0, v0, k, g, np.array([plane_x, 0.0, 0.0]),
                          np.array([1.0, 0.0, 0.0]), t_max)


def positions_at(p0: FloatArray, v0: FloatArray, k: float, g: FloatArray,
                 ts: npt.ArrayLike, w: FloatArray | None = None) -> FloatArray:
    """Positions [m] (n, 3) at the times ``ts`` [s] (any order, either sign) after (p0, v0).

    The flight a = g - k |v| v (+ w x v, w [1/s]) by the reference propagator, forwards and
    backwards from 0.
    """
    ts = np.asarray(ts, np.float64)
    out = np.zeros((ts.size, 3))
    y0 = np.concatenate((np.asarray(p0, np.float64), np.asarray(v0, np.float64)))
    w_arr = None if w is None or not np.any(w) else np.asarray(w, np.float64)
    for side in (ts >= 0.0, ts < 0.0):
        idx = np.flatnonzero(side)
        if idx.size == 0:
            continue
        order = idx[np.argsort(np.abs(ts[idx]))]
        out[order] = _reference_solve(y0, k, g, ts[order], w_arr)[:3].T
    return out


# --- a published estimate's flight -----------------------------------------------------------
# Every consumer of an estimate (the controller, the vision's ROI feedback, the report, the
# dashboard, the estimator's own EstimateResult.predict) propagates it here, with its whole
# model: gravity, drag and spin.


class FlightEstimate(Protocol):
    """What an estimate carries of its flight: its state and its model.

    ``schemas.estimate.TrajectoryEstimate``, the estimator's ``EstimateResult`` and the
    report's ``EstimateSample`` are such: the state (p0, v0) at t_ref and the model
    a = gravity - drag_k |v| v + spin x v.
    """

    @property
    def t_ref(self) -> float:
        """[s] time of the state."""

    @property
    def p0(self) -> npt.ArrayLike:
        """[m] (3,) position at t_ref."""

    @property
    def v0(self) -> npt.ArrayLike:
        """[m/s] (3,) velocity at t_ref."""

    @property
    def drag_k(self) -> float:
        """[1/m] drag constant."""

    @property
    def gravity(self) -> npt.ArrayLike:
        """[m/s^2] (3,) gravity."""

    @property
    def spin(self) -> npt.ArrayLike:
        """[1/s] (3,) w of the Magnus term w x v (zeros: none)."""


def _estimate_model(e: FlightEstimate) -> tuple[FloatArray, FloatArray, float, FloatArray,
                                                 FloatArray | None]:
    w = np.asarray(e.spin, np.float64)
    spin = w if w.shape == (3,) and np.all(np.isfinite(w)) and np.any(w) else None
    return (np.asarray(e.p0, np.float64), np.asarray(e.v0, np.float64), float(e.drag_k),
            np.asarray(e.gravity, np.float64), spin)


class EstimateModel:
    """An estimate's flight model read once, for many :meth:`state` calls.

    The controller's 2 ms loop asks one estimate for several times each step: the same
    results as :func:`estimate_state`, without reading the estimate's fields again each time.
    """

    def __init__(self, e: FlightEstimate, h: float = PREDICT_STEP_S,
                 compiled: bool = False) -> None:
        """Read ``e``'s state, drag, gravity and spin; ``compiled``: see :func:`drag_state_at`."""
        self.p0, self.v0, self.k, self.g, self.w = _estimate_model(e)
        self.t_ref = float(e.t_ref)
        self.h = h
        self.compiled = compiled
        self._vacuum = self.k == 0.0 and self.w is None  # Eq. (9) (w: None when no spin)
        self._x0 = np.concatenate((self.p0, self.v0))

    def state(self, t: float) -> tuple[FloatArray, FloatArray]:
        """:func:`estimate_state` of the estimate at ``t`` (:func:`ballistic_state`'s steps)."""
        tau = t - self.t_ref
        if self._vacuum:
            return self.p0 + self.v0 * tau + 0.5 * self.g * tau * tau, self.v0 + self.g * tau
        x = drag_state_at(self._x0, self.k, self.g, tau, self.h, self.w, compiled=self.compiled)
        return x[:3], x[3:]


def estimate_state(e: FlightEstimate, t: float, h: float = PREDICT_STEP_S,
                   compiled: bool = False) -> tuple[FloatArray, FloatArray]:
    """Ball position [m] and velocity [m/s] at time ``t`` [s] from the estimate ``e``.

    :func:`ballistic_state` over t - t_ref with the estimate's gravity, drag and spin (Eq. (9)
    when both are zero); (p0, v0) exactly at t = t_ref. ``compiled``: see
    :func:`drag_state_at` (the same bits).
    """
    return EstimateModel(e, h, compiled).state(t)


def estimate_positions(e: FlightEstimate, ts: npt.ArrayLike) -> FloatArray:
    """Positions [m] (n, 3) at the times ``ts`` [s] (any order) from the estimate ``e``.

    The reference propagator (:func:`positions_at`) with the estimate's gravity, drag and
    spin: a curve to draw, the same flight as :func:`estimate_state` to ~1e-7 m.
    """
    p0, v0, k, g, w = _estimate_model(e)
    return positions_at(p0, v0, k, g, np.asarray(ts, np.float64) - float(e.t_ref), w)
