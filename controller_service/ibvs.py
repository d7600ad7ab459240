"""Resolved-velocity IBVS of the paper: Eq. (3)-(6), (14), (15) and Appendix B.

All vectors are in the camera frame (OpenCV: z optical axis, x right, y down) unless
their name ends in ``_w`` (world). Image quantities are normalised coordinates
s = [X, Y] = [x_c / z_c, y_c / z_c]; the error is e_s = -s.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from controller_service.config import ControllerConfig

Arr = npt.NDArray[np.float64]


@functools.cache
def _jit() -> Any:
    """The compiled laws (:mod:`controller_service.ibvs_jit`), imported on first use.

    The controller pays for Numba, not every importer of this module.
    """
    from controller_service import ibvs_jit

    return ibvs_jit


def warm_up() -> None:
    """Load (or compile) the compiled laws now: a controller's start, not its first step."""
    _jit().warm_up()


def skew(a: Arr) -> Arr:
    """S(a): the skew-symmetric matrix with S(a) b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def norm(v: Arr) -> float:
    """|v| of a short vector (``np.linalg.norm``'s sqrt of the dot, without its overhead)."""
    return math.sqrt(sum(float(c) * float(c) for c in v))


def cross(a: Arr, b: Arr) -> Arr:
    """A x b of two 3-vectors (``np.cross``'s formula, without its overhead of ~10 us)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def pinv_apply(lm: Arr, v: Arr) -> Arr:
    """L^+ v for a (2, 3) matrix L of full row rank: L^T (L L^T)^-1 v.

    Both interaction blocks of (3) have full row rank (L_sp for any finite depth, L_so
    everywhere: det(L_so L_so^T) >= 1), where this is the Moore-Penrose inverse that
    ``np.linalg.pinv`` takes by an SVD (to rounding), at a tenth of the cost.
    """
    a = float(lm[0] @ lm[0])
    b = float(lm[0] @ lm[1])
    c = float(lm[1] @ lm[1])
    v0, v1 = float(v[0]), float(v[1])
    det = a * c - b * b
    y0, y1 = (c * v0 - b * v1) / det, (a * v1 - b * v0) / det
    return np.asarray(lm[0] * y0 + lm[1] * y1, dtype=np.float64)


def interaction_matrix(s: Arr, z: float) -> Arr:
    """Eq. (3): the (2, 6) interaction matrix L_s of a point feature at depth z [m].

    s_dot = L_s [p_dot_c; w_c] for a fixed point and a camera twist in the camera frame.
    """
    x, y = float(s[0]), float(s[1])
    iz = 1.0 / z
    return np.array(
        [
            [-iz, 0.0, x * iz, x * y, -(1.0 + x * x), y],
            [0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x],
        ]
    )


def l_sp(s: Arr, z: float) -> Arr:
    """L_sp: the first three columns of (3) (translation part, needs the depth)."""
    return interaction_matrix(s, z)[:, :3]


def l_so(s: Arr) -> Arr:
    """L_so: the last three columns of (3) (rotation part, independent of depth)."""
    return interaction_matrix(s, 1.0)[:, 3:]


def ray_direction(s: Arr) -> Arr:
    """Unit vector along s~ = [X, Y, 1]: the null space of L_sp (motion along the ray)."""
    v = np.array([float(s[0]), float(s[1]), 1.0])
    return np.asarray(v / norm(v), dtype=np.float64)


def tau_eb1(e: Arr, e_b1: float) -> Arr:
    """Eq. (5): dead zone of radius e_b1, continuous at |e| = e_b1."""
    n = norm(e)
    if n <= e_b1:
        return np.zeros(2)
    return np.asarray((1.0 - e_b1 / n) * e, dtype=np.float64)


def k_so_gain(e: Arr, k_o: float, beta_o: float, e_b2: float, e_b3: float) -> float:
    """Eq. (6): the scalar of K_so(e) = k I2; grows exponentially between e_b2 and e_b3."""
    n = norm(e)
    if n <= e_b2:
        return k_o
    return k_o * math.exp(beta_o * (min(n, e_b3) / e_b2 - 1.0))


@dataclass(frozen=True)
class BallRelative:
    """Appendix B estimates in the camera frame.

    Attributes:
        p_o: ball centre relative to the camera origin [m] (p_o_hat).
        pd_o: absolute ball velocity in camera axes [m/s] (p_dot_o_hat).
        w_o: (p_o x pd_o) / |p_o|^2 [rad/s] (w_o_hat).
    """

    p_o: Arr
    pd_o: Arr
    w_o: Arr

    @property
    def z(self) -> float:
        """z_hat: third component of p_o [m]."""
        return float(self.p_o[2])


def ball_relative(p_w: Arr, v_w: Arr, r_wc: Arr, c_w: Arr, min_depth: float,
                  compiled: bool = False) -> BallRelative:
    """Appendix B: p_o_hat = R^T (p - c), p_dot_o_hat = R^T v, w_o_hat = p x p_dot / |p|^2.

    The paper's text omits the camera origin c; the relative position is meant. When the
    ball is closer than ``min_depth`` the angular term is set to zero (it diverges).
    ``compiled``: :func:`controller_service.ibvs_jit.ball_relative_kernel` (the same steps;
    to rounding); False: this numpy code, its reference.
    """
    if compiled:
        c = np.ascontiguousarray  # one array layout for the kernels (compiled once)
        p_o, pd_o, w_o = _jit().ball_relative_kernel(
            c(p_w, dtype=np.float64), c(v_w, dtype=np.float64), c(r_wc, dtype=np.float64),
            c(c_w, dtype=np.float64), float(min_depth))
        return BallRelative(p_o=p_o, pd_o=pd_o, w_o=w_o)
    p_o = r_wc.T @ (p_w - c_w)
    pd_o = r_wc.T @ v_w
    n2 = float(p_o @ p_o)
    w_o = cross(p_o, pd_o) / n2 if n2 > min_depth**2 else np.zeros(3)
    return BallRelative(p_o=p_o, pd_o=pd_o, w_o=np.asarray(w_o, dtype=np.float64))


def zero_ball(z: float) -> BallRelative:
    """A ball at depth z on the optical axis with no motion (no compensation)."""
    return BallRelative(p_o=np.array([0.0, 0.0, z]), pd_o=np.zeros(3), w_o=np.zeros(3))


def compensation_translation(ball: BallRelative) -> Arr:
    """The ball-motion term of (4a): p_dot_o_hat - S(-p_o_hat) w_o_hat [m/s]."""
    return np.asarray(ball.pd_o - cross(-ball.p_o, ball.w_o), dtype=np.float64)


_ZERO3 = np.zeros(3)  # no approach term (the kernels only read it)


@functools.lru_cache(maxsize=8)
def _rotation_params(cfg: ControllerConfig) -> tuple[float, ...]:
    """The gains of Eq. (5)-(6) as the compiled laws take them (k_o ... e_b3, focal).

    Read once per configuration (a frozen model: its properties cost microseconds a step).
    """
    return (float(cfg.k_o), float(cfg.beta_o), float(cfg.e_b1_norm), float(cfg.e_b2_norm),
            float(cfg.e_b3_norm), float(cfg.focal_px))


@functools.lru_cache(maxsize=8)
def _intercept_params(cfg: ControllerConfig) -> tuple[float | bool, ...]:
    """The compiled Eq. (4)'s settings after the approach: min_depth ... focal, read once.

    K_sp's diagonal as (4a) applies it: divided by the focal length with
    ``k_sp_pixel_matrix``.
    """
    div = cfg.focal_px if cfg.k_sp_pixel_matrix else 1.0
    return (float(cfg.min_depth), bool(cfg.radial_compensation), cfg.k_sp[0] / div,
            cfg.k_sp[1] / div, *_rotation_params(cfg))


@dataclass(frozen=True)
class VisualGains:
    """Diagnostics of (5)-(6) for one step."""

    error_px: float  # [px] |e_s| * f
    k_so: float  # [1/s] scalar of K_so(e_s)
    tau_norm: float  # [-] |tau_eb1(e_s)|, normalised units


def rotation_term(e: Arr, cfg: ControllerConfig) -> tuple[Arr, VisualGains]:
    """K_so(e_s) tau_eb1(e_s) of (4b)/(15), a 2-vector in normalised units per second."""
    k = k_so_gain(e, cfg.k_o, cfg.beta_o, cfg.e_b2_norm, cfg.e_b3_norm)
    tau = tau_eb1(e, cfg.e_b1_norm)
    gains = VisualGains(
        error_px=norm(e) * cfg.focal_px,
        k_so=k,
        tau_norm=norm(tau),
    )
    return k * tau, gains


def approach_velocity(target_w: Arr, c_w: Arr, r_wc: Arr, s: Arr, cfg: ControllerConfig) -> Arr:
    """Interception term added to (4a) [m/s, camera frame].

    (4a)'s L_sp^+ leaves translation along the optical ray free (its null space). The
    paper asks the hand to move "in a direction feasible with the interception"; this
    term fills that freedom: K_app (target - c), expressed in the camera frame and, with
    ``approach_along_ray_only``, projected on the ray s~/|s~| so that it does not move the
    image (with a centred ball and the optical axis towards the pitcher this moves the
    palm to the goal plane). The magnitude is capped at ``approach_max_speed``.
    """
    v = r_wc.T @ (cfg.approach_gain * (target_w - c_w))
    if cfg.approach_along_ray_only:
        n = ray_direction(s)
        v = n * float(n @ v)
    speed = norm(v)
    if speed > cfg.approach_max_speed > 0.0:
        v = v * (cfg.approach_max_speed / speed)
    return np.asarray(v, dtype=np.float64)


def intercept_law(
    s: Arr, ball: BallRelative, cfg: ControllerConfig, approach: Arr | None = None,
    compiled: bool = False,
) -> tuple[Arr, Arr, VisualGains]:
    """Eq. (4a) and (4b): the camera twist (p_dot_c, w_c) in the camera frame.

    (4a) p_dot_c = L_sp_hat^+ K_sp e_s + p_dot_o_hat - S(-p_o_hat) w_o_hat  (+ approach)
    (4b) w_c = L_so^+ K_so(e_s) tau_eb1(e_s) + w_o_hat
    L_sp_hat uses z_hat = ball.z (clamped to ``min_depth``). With ``cfg.k_sp_pixel_matrix``
    the pseudo-inverse is that of the pixel-unit L_sp (f L_sp), so K_sp acts as K_sp / f. With
    ``cfg.radial_compensation`` False the compensation's component along the ray (which
    cannot move the image) is removed. ``approach`` is added as is (see
    :func:`approach_velocity`). ``compiled``:
    :func:`controller_service.ibvs_jit.intercept_kernel` (the same steps; to rounding);
    False: this numpy code, its reference.
    """
    if compiled:
        p_dot, w, err, k, tau = _jit().intercept_kernel(
            np.ascontiguousarray(s, dtype=np.float64), ball.p_o, ball.pd_o, ball.w_o,
            _ZERO3 if approach is None else np.ascontiguousarray(approach, dtype=np.float64),
            approach is not None, *_intercept_params(cfg))
        return p_dot, w, VisualGains(error_px=err, k_so=k, tau_norm=tau)
    e = -np.asarray(s, dtype=np.float64)
    z = max(ball.z, cfg.min_depth)
    lsp = l_sp(s, z)
    comp = compensation_translation(ball)
    if not cfg.radial_compensation:
        n = ray_direction(s)
        comp = comp - n * float(n @ comp)
    k_sp = np.asarray(cfg.k_sp) / (cfg.focal_px if cfg.k_sp_pixel_matrix else 1.0)
    p_dot = pinv_apply(lsp, k_sp * e) + comp
    if approach is not None:
        p_dot = p_dot + approach
    rot, gains = rotation_term(e, cfg)
    w = pinv_apply(l_so(s), rot) + ball.w_o
    return np.asarray(p_dot, dtype=np.float64), np.asarray(w, dtype=np.float64), gains


def partitioned_translation(
    pd_d_w: Arr, p_d_w: Arr, c_w: Arr, r_wc: Arr, cfg: ControllerConfig
) -> Arr:
    """Eq. (14): p_dot_c = R_c^T (p_dot_d + K_p e_p), e_p = p_d - c in the world frame."""
    e_p = p_d_w - c_w
    return np.asarray(r_wc.T @ (pd_d_w + np.asarray(cfg.k_p) * e_p), dtype=np.float64)


def partitioned_rotation(
    s: Arr, ball: BallRelative, p_dot_c: Arr, cfg: ControllerConfig, compiled: bool = False
) -> tuple[Arr, VisualGains]:
    """Eq. (15): w_c = L_so^+ [K_so tau_eb1 - L_sp_hat (p_dot_c - p_dot_o + S(-p_o) w_o)] + w_o.

    The rotation also cancels the image motion that the commanded translation (14)
    causes, so the ball stays in view while the hand heads for the catch point.
    ``compiled``: :func:`controller_service.ibvs_jit.partitioned_rotation_kernel` (the same
    steps; to rounding); False: this numpy code, its reference.
    """
    if compiled:
        w, err, k, tau = _jit().partitioned_rotation_kernel(
            np.ascontiguousarray(s, dtype=np.float64), ball.p_o, ball.pd_o, ball.w_o,
            np.ascontiguousarray(p_dot_c, dtype=np.float64), float(cfg.min_depth),
            *_rotation_params(cfg))
        return w, VisualGains(error_px=err, k_so=k, tau_norm=tau)
    e = -np.asarray(s, dtype=np.float64)
    z = max(ball.z, cfg.min_depth)
    rot, gains = rotation_term(e, cfg)
    rel = p_dot_c - ball.pd_o + cross(-ball.p_o, ball.w_o)
    w = pinv_apply(l_so(s), rot - l_sp(s, z) @ rel) + ball.w_o
    return np.asarray(w, dtype=np.float64), gains
