"""The visual laws of :mod:`controller_service.ibvs`, compiled (Numba).

Eq. (4a)-(4b) (:func:`intercept_kernel`), Eq. (15) (:func:`partitioned_rotation_kernel`) and
Appendix B's relative state (:func:`ball_relative_kernel`), each with its Eq. (3), (5) and (6)
pieces written out on floats. :mod:`controller_service.ibvs`'s numpy functions are the
reference these are tested against (``tests/controller/test_ibvs_jit.py``): the same steps in
the same order, no ``fastmath``; numpy's small dot products and matrix products go through
other code than these loops, so results agree to rounding (~1e-15 relative), not to the bit.
In numpy the laws cost 45-65 us a step, almost all of it call overhead on 2- and 3-vectors
(docs/benchmarks.md, "The 2 ms loop"). Compiled code is cached beside this file
(``__pycache__``); :func:`warm_up` loads or compiles it at the controller's start.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt
from numba import njit

F = npt.NDArray[np.float64]


@njit(cache=True, inline="always")
def _norm3(a0: float, a1: float, a2: float) -> float:
    """``ibvs.norm`` of a 3-vector: the sum of squares in order, then the root."""
    return math.sqrt(0.0 + a0 * a0 + a1 * a1 + a2 * a2)


@njit(cache=True, inline="always")
def _norm2(a0: float, a1: float) -> float:
    """``ibvs.norm`` of a 2-vector."""
    return math.sqrt(0.0 + a0 * a0 + a1 * a1)


@njit(cache=True, inline="always")
def _pinv_apply(l00: float, l01: float, l02: float, l10: float, l11: float, l12: float,
                v0: float, v1: float, out: F) -> None:
    """``ibvs.pinv_apply``: L^T (L L^T)^-1 v of a (2, 3) L of full row rank, into ``out``."""
    a = l00 * l00 + l01 * l01 + l02 * l02
    b = l00 * l10 + l01 * l11 + l02 * l12
    c = l10 * l10 + l11 * l11 + l12 * l12
    det = a * c - b * b
    y0 = (c * v0 - b * v1) / det
    y1 = (a * v1 - b * v0) / det
    out[0] = l00 * y0 + l10 * y1
    out[1] = l01 * y0 + l11 * y1
    out[2] = l02 * y0 + l12 * y1


@njit(cache=True, inline="always")
def _rotation_term(e0: float, e1: float, k_o: float, beta_o: float, e_b1: float, e_b2: float,
                   e_b3: float) -> tuple[float, float, float, float, float]:
    """``ibvs.rotation_term``: K_so(e) tau_eb1(e), Eq. (5)-(6); (r0, r1, |e|, k, |tau|)."""
    n = _norm2(e0, e1)
    k = k_o if n <= e_b2 else k_o * math.exp(beta_o * (min(n, e_b3) / e_b2 - 1.0))
    if n <= e_b1:
        t0 = t1 = 0.0
    else:
        f = 1.0 - e_b1 / n
        t0, t1 = f * e0, f * e1
    return k * t0, k * t1, n, k, _norm2(t0, t1)


@njit(cache=True)
def ball_relative_kernel(p_w: F, v_w: F, r_wc: F, c_w: F,
                         min_depth: float) -> tuple[F, F, F]:
    """``ibvs.ball_relative``: (p_o, pd_o, w_o) of Appendix B in the camera frame."""
    p_o = np.empty(3)
    pd_o = np.empty(3)
    for i in range(3):
        p_o[i] = (r_wc[0, i] * (p_w[0] - c_w[0]) + r_wc[1, i] * (p_w[1] - c_w[1])
                  + r_wc[2, i] * (p_w[2] - c_w[2]))
        pd_o[i] = r_wc[0, i] * v_w[0] + r_wc[1, i] * v_w[1] + r_wc[2, i] * v_w[2]
    n2 = p_o[0] * p_o[0] + p_o[1] * p_o[1] + p_o[2] * p_o[2]
    w_o = np.zeros(3)
    if n2 > min_depth ** 2:
        w_o[0] = (p_o[1] * pd_o[2] - p_o[2] * pd_o[1]) / n2
        w_o[1] = (p_o[2] * pd_o[0] - p_o[0] * pd_o[2]) / n2
        w_o[2] = (p_o[0] * pd_o[1] - p_o[1] * pd_o[0]) / n2
    return p_o, pd_o, w_o


@njit(cache=True)
def intercept_kernel(s: F, p_o: F, pd_o: F, w_o: F, approach: F, has_approach: bool,
                     min_depth: float, radial: bool, k_sp0: float, k_sp1: float, k_o: float,
                     beta_o: float, e_b1: float, e_b2: float, e_b3: float,
                     focal_px: float) -> tuple[F, F, float, float, float]:
    """``ibvs.intercept_law``, Eq. (4a)-(4b): (p_dot_c, w_c, error_px, k_so, |tau|).

    ``k_sp0``, ``k_sp1``: K_sp's diagonal as the law applies it (divided by the focal length
    with ``k_sp_pixel_matrix``); ``radial``: ``cfg.radial_compensation``.
    """
    x, y = s[0], s[1]
    e0, e1 = -x, -y
    iz = 1.0 / max(p_o[2], min_depth)
    # the compensation p_dot_o - S(-p_o) w_o = p_dot_o - (-p_o) x w_o
    m0, m1, m2 = -p_o[0], -p_o[1], -p_o[2]
    c0 = pd_o[0] - (m1 * w_o[2] - m2 * w_o[1])
    c1 = pd_o[1] - (m2 * w_o[0] - m0 * w_o[2])
    c2 = pd_o[2] - (m0 * w_o[1] - m1 * w_o[0])
    if not radial:  # without its component along the ray
        nr = _norm3(x, y, 1.0)
        n0, n1, n2 = x / nr, y / nr, 1.0 / nr
        d = n0 * c0 + n1 * c1 + n2 * c2
        c0, c1, c2 = c0 - n0 * d, c1 - n1 * d, c2 - n2 * d
    p_dot = np.empty(3)
    _pinv_apply(-iz, 0.0, x * iz, 0.0, -iz, y * iz, k_sp0 * e0, k_sp1 * e1, p_dot)
    p_dot[0] += c0
    p_dot[1] += c1
    p_dot[2] += c2
    if has_approach:
        for i in range(3):
            p_dot[i] = p_dot[i] + approach[i]
    r0, r1, n, k, tau = _rotation_term(e0, e1, k_o, beta_o, e_b1, e_b2, e_b3)
    w = np.empty(3)
    _pinv_apply(x * y, -(1.0 + x * x), y, 1.0 + y * y, -x * y, -x, r0, r1, w)
    for i in range(3):
        w[i] += w_o[i]
    return p_dot, w, n * focal_px, k, tau


@njit(cache=True)
def partitioned_rotation_kernel(s: F, p_o: F, pd_o: F, w_o: F, p_dot_c: F, min_depth: float,
                                k_o: float, beta_o: float, e_b1: float, e_b2: float,
                                e_b3: float, focal_px: float) -> tuple[F, float, float, float]:
    """``ibvs.partitioned_rotation``, Eq. (15): (w_c, error_px, k_so, |tau|)."""
    x, y = s[0], s[1]
    iz = 1.0 / max(p_o[2], min_depth)
    r0, r1, n, k, tau = _rotation_term(-x, -y, k_o, beta_o, e_b1, e_b2, e_b3)
    # rel = p_dot_c - p_dot_o + S(-p_o) w_o
    m0, m1, m2 = -p_o[0], -p_o[1], -p_o[2]
    q0 = p_dot_c[0] - pd_o[0] + (m1 * w_o[2] - m2 * w_o[1])
    q1 = p_dot_c[1] - pd_o[1] + (m2 * w_o[0] - m0 * w_o[2])
    q2 = p_dot_c[2] - pd_o[2] + (m0 * w_o[1] - m1 * w_o[0])
    # L_sp_hat rel, Eq. (3)'s first three columns
    u0 = -iz * q0 + 0.0 * q1 + x * iz * q2
    u1 = 0.0 * q0 + -iz * q1 + y * iz * q2
    w = np.empty(3)
    _pinv_apply(x * y, -(1.0 + x * x), y, 1.0 + y * y, -x * y, -x, r0 - u0, r1 - u1, w)
    for i in range(3):
        w[i] += w_o[i]
    return w, n * focal_px, k, tau


@functools.cache
def warm_up() -> None:
    """Load (or compile, the first time on a machine) the kernels; once per process."""
    v, z = np.array([0.1, -0.2, 2.0]), np.zeros(3)
    ball_relative_kernel(v, v, np.eye(3), z, 0.05)
    for flag in (True, False):
        intercept_kernel(v[:2].copy(), v, v, v, v, flag, 0.05, flag, 1.0, 1.0, 1.0, 1.0, 0.01,
                         0.02, 0.05, 500.0)
    partitioned_rotation_kernel(v[:2].copy(), v, v, v, v, 0.05, 1.0, 1.0, 0.01, 0.02, 0.05,
                                500.0)
