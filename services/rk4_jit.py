"""The fit's RK4 and Hermite loops, compiled (Numba): :mod:`services.ballistics` calls these.

Only the estimator integrates batches of trajectories, so only it imports this module (and
Numba, about 140 MiB with LLVM): ``services.ballistics`` loads it on first use. Compiled
code is cached beside this file (``__pycache__``); :func:`warm_up` loads or compiles every
kernel, so a service pays it at start, not at its first update.

The arithmetic is that of the numpy loops these replaced, operation for operation and in the
same order (no ``fastmath``: IEEE semantics, no fused multiply-add), so a batch without spin
gives the same bits; the Magnus term w x v is written out (numpy took it from one matrix
product, summed in another order: ~1e-14 relative).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt
from numba import njit

F = npt.NDArray[np.float64]

# stop modes of rk4_kernel: the signed distance f = n . (p - point) of row 0 at each node
NO_STOP, STOP_BELOW, STOP_ABOVE = 0, 1, -1  # none; at the first f < 0; at the first f >= 0


@njit(cache=True)
def _accel(v: F, nk: F, g: F, W: F, spin: bool, out: F) -> None:
    """The acceleration g - k |v| v (+ w x v) of every row b into out (nk = -k)."""
    for b in range(v.shape[0]):
        vx, vy, vz = v[b, 0], v[b, 1], v[b, 2]
        s = math.sqrt(vx * vx + vy * vy + vz * vz) * nk[b]
        ax = s * vx + g[0]
        ay = s * vy + g[1]
        az = s * vz + g[2]
        if spin:
            wx, wy, wz = W[b, 0], W[b, 1], W[b, 2]
            ax += wy * vz - wz * vy
            ay += wz * vx - wx * vz
            az += wx * vy - wy * vx
        out[b, 0] = ax
        out[b, 1] = ay
        out[b, 2] = az


@njit(cache=True)
def _stage(a: F, c: float, v: F, out: F) -> None:
    """A stage's velocity: out = a c + v."""
    for b in range(v.shape[0]):
        for i in range(3):
            out[b, i] = a[b, i] * c + v[b, i]


@njit(cache=True)
def _plane(P: F, j: int, point: F, normal: F) -> float:
    return ((P[j, 0, 0] - point[0]) * normal[0] + (P[j, 0, 1] - point[1]) * normal[1]
            + (P[j, 0, 2] - point[2]) * normal[2])


@njit(cache=True)
def rk4_kernel(P0: F, V0: F, k: F, g: F, tau_end: float, h: float, W: F, spin: bool,
               point: F, normal: F, stop: int) -> tuple[float, F, F, F]:
    """Classical RK4 of p'' = g - k |v| v (+ w x v) for a batch, node-major (m + 1, B, 3).

    Args: P0, V0 (B, 3); k (B,); g (3,); tau_end [s] (either sign); h the largest step;
    W (B, 3) and ``spin`` (W is read only when spin); point, normal (3,) and ``stop`` (one of
    the stop modes: the grid ends at the first node where row 0 meets it).

    Returns:
        (dt, P, V, f): the signed step, the nodes' positions and velocities, and f at the
        nodes (zeros unless ``stop``).

    p_{j+1} = p + dt v + dt^2 / 6 (a1 + a2 + a3), v_{j+1} = v + dt / 6 (a1 + 2 a2 + 2 a3 + a4)
    (RK4 for p'' = a(p'); the same as integrating p' = v with the stage velocities).
    """
    m = max(1, math.ceil(abs(tau_end) / h - 1e-9))
    dt = tau_end / m
    B = P0.shape[0]
    P = np.empty((m + 1, B, 3))
    V = np.empty((m + 1, B, 3))
    f = np.zeros(m + 1)
    P[0] = P0
    V[0] = V0
    half, sixth, c2 = 0.5 * dt, dt / 6.0, dt * dt / 6.0
    nk = np.empty(B)
    for b in range(B):
        nk[b] = -k[b]
    a1 = np.empty((B, 3))
    a2 = np.empty((B, 3))
    a3 = np.empty((B, 3))
    a4 = np.empty((B, 3))
    vs = np.empty((B, 3))
    if stop != 0:
        f[0] = _plane(P, 0, point, normal)
    for j in range(1, m + 1):
        p = P[j - 1]
        v = V[j - 1]
        _accel(v, nk, g, W, spin, a1)
        _stage(a1, half, v, vs)
        _accel(vs, nk, g, W, spin, a2)
        _stage(a2, half, v, vs)
        _accel(vs, nk, g, W, spin, a3)
        _stage(a3, dt, v, vs)
        _accel(vs, nk, g, W, spin, a4)
        for b in range(B):
            for i in range(3):
                s = (a1[b, i] + a2[b, i]) + a3[b, i]
                P[j, b, i] = (v[b, i] * dt + p[b, i]) + s * c2
                V[j, b, i] = (((s + a2[b, i]) + a3[b, i]) + a4[b, i]) * sixth + v[b, i]
        if stop != 0:
            f[j] = _plane(P, j, point, normal)
            if (f[j] < 0.0) == (stop > 0):
                return dt, P[: j + 1], V[: j + 1], f[: j + 1]
    return dt, P, V, f


@njit(cache=True)
def hermite_kernel(dt: float, P: F, V: F, tau: F) -> F:
    """Cubic Hermite positions (n, B, 3) at ``tau`` (n,) of node-major grids P, V (m + 1, B, 3).

    p = P_j + h01 (P_{j+1} - P_j) + h10 V_j + h11 V_{j+1}, u = tau / dt - j in the bracketing
    interval j (clipped to the grid), h01 = 3u^2 - 2u^3, h10 = dt (u^3 - 2u^2 + u),
    h11 = dt (u^3 - u^2); dt = 0 (a grid of the start only) gives node 0 for every query.
    """
    n = tau.shape[0]
    B = P.shape[1]
    m = P.shape[0] - 1
    out = np.empty((n, B, 3))
    for q in range(n):
        if dt == 0.0:
            out[q] = P[0]
            continue
        s = tau[q] / dt
        j = min(max(math.floor(s), 0), m - 1)
        u = s - j
        u2 = u * u
        u3 = u2 * u
        h01 = 3.0 * u2 - 2.0 * u3
        h10 = dt * ((u3 - 2.0 * u2) + u)
        h11 = dt * (u3 - u2)
        for b in range(B):
            for i in range(3):
                pj = P[j, b, i]
                out[q, b, i] = (((pj + h01 * (P[j + 1, b, i] - pj)) + h10 * V[j, b, i])
                                + h11 * V[j + 1, b, i])
    return out


@njit(cache=True)
def model_kernel(P0: F, V0: F, k: F, W: F, spin: bool, g: F, tau: F, h: float,
                 inv_steps: F) -> tuple[F, F]:
    """Positions (n, 3) at ``tau`` of the batch's row 0, and d p / d theta from the others.

    The batch is :func:`services.ballistics.perturbed_batch`'s (row 0 the nominal flight,
    then the perturbations of v0 (, k) (, w), whose steps' inverses are ``inv_steps``),
    integrated by :func:`rk4_kernel` to the farthest |tau| and interpolated by
    :func:`hermite_kernel`; theta = [p0, v0 (, k) (, w)], the columns after p0 the rows'
    forward differences (d p / d p0 = I: the ODE does not depend on p).
    """
    n = tau.shape[0]
    tau_end = 0.0
    for q in range(n):
        if abs(tau[q]) > abs(tau_end):
            tau_end = tau[q]
    dt, PP, VV, _ = rk4_kernel(P0, V0, k, g, tau_end, h, W, spin, g, g, NO_STOP)
    Pq = hermite_kernel(dt, PP, VV, tau)
    nd = inv_steps.shape[0]
    P = np.empty((n, 3))
    J = np.zeros((n, 3, 3 + nd))
    for q in range(n):
        for i in range(3):
            P[q, i] = Pq[q, 0, i]
            J[q, i, i] = 1.0
            for c in range(nd):
                J[q, i, 3 + c] = (Pq[q, 1 + c, i] - Pq[q, 0, i]) * inv_steps[c]
    return P, J


@njit(cache=True)
def _accel1(ux: float, uy: float, uz: float, nk: float, gx: float, gy: float, gz: float,
            wx: float, wy: float, wz: float, spin: bool) -> tuple[float, float, float]:
    """G - k |u| u (+ w x u) of one velocity, as ``rk4_single``'s ``accel`` (nk = -k)."""
    f = nk * math.sqrt(ux * ux + uy * uy + uz * uz)
    ax, ay, az = f * ux + gx, f * uy + gy, f * uz + gz
    if spin:
        ax += wy * uz - wz * uy
        ay += wz * ux - wx * uz
        az += wx * uy - wy * ux
    return ax, ay, az


@njit(cache=True)
def single_kernel(x: F, k: float, g: F, tau: float, h: float, w: F, spin: bool) -> F:
    """:func:`services.ballistics.rk4_single` compiled: the state [p; v] at tau (6,).

    The same steps, formulas and order of operations on floats (so the same bits); x's at
    tau = 0.
    """
    out = np.empty(6)
    px, py, pz, vx, vy, vz = x[0], x[1], x[2], x[3], x[4], x[5]
    if tau == 0.0:
        out[0], out[1], out[2], out[3], out[4], out[5] = px, py, pz, vx, vy, vz
        return out
    gx, gy, gz = g[0], g[1], g[2]
    wx, wy, wz = (w[0], w[1], w[2]) if spin else (0.0, 0.0, 0.0)
    nk = -k
    m = max(1, math.ceil(abs(tau) / h - 1e-9))
    dt = tau / m
    half, sixth, c2 = 0.5 * dt, dt / 6.0, dt * dt / 6.0
    for _ in range(m):
        a1x, a1y, a1z = _accel1(vx, vy, vz, nk, gx, gy, gz, wx, wy, wz, spin)
        a2x, a2y, a2z = _accel1(vx + half * a1x, vy + half * a1y, vz + half * a1z,
                                nk, gx, gy, gz, wx, wy, wz, spin)
        a3x, a3y, a3z = _accel1(vx + half * a2x, vy + half * a2y, vz + half * a2z,
                                nk, gx, gy, gz, wx, wy, wz, spin)
        a4x, a4y, a4z = _accel1(vx + dt * a3x, vy + dt * a3y, vz + dt * a3z,
                                nk, gx, gy, gz, wx, wy, wz, spin)
        sx, sy, sz = a1x + a2x + a3x, a1y + a2y + a3y, a1z + a2z + a3z
        px, py, pz = px + dt * vx + c2 * sx, py + dt * vy + c2 * sy, pz + dt * vz + c2 * sz
        vx += sixth * (sx + a2x + a3x + a4x)
        vy += sixth * (sy + a2y + a3y + a4y)
        vz += sixth * (sz + a2z + a3z + a4z)
    out[0], out[1], out[2], out[3], out[4], out[5] = px, py, pz, vx, vy, vz
    return out


@functools.cache
def warm_up() -> None:
    """Load (or compile, the first time on a machine) every kernel for the types it is given.

    Once per process; a few milliseconds when the cache is there, seconds when not.
    """
    B = 8
    P0, V0, W = np.zeros((B, 3)), np.ones((B, 3)), np.zeros((B, 3))
    k, g, pt, nrm = np.zeros(B), np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0])
    inv = np.ones(B - 1)
    inv.flags.writeable = False  # as ballistics.inverse_steps' (another type for Numba)
    for spin in (False, True):
        dt, P, V, _ = rk4_kernel(P0, V0, k, g, 0.25, 0.1, W, spin, pt, nrm, STOP_BELOW)
        hermite_kernel(dt, P, V, np.array([0.05, 0.2]))
        model_kernel(P0, V0, k, W, spin, g, np.array([-0.1, 0.0]), 0.1, inv)
        single_kernel(np.ones(6), 0.1, g, 0.25, 0.1, np.zeros(3), spin)
