"""``ballcatch estimate``: the estimator on recorded observations, offline.

Input: a JSON-lines file, one camera frame a line::

    {"t": 0.0123, "camera_position": [x, y, z], "camera_rotation": [[..], [..], [..]],
     "pixel": [u, v], "radius_px": r}

``t`` [s] the exposure time (strictly increasing), ``camera_position`` [m] the camera origin
in the world frame, ``camera_rotation`` the rotation from the OpenCV camera frame (x right,
y down, z along the optical axis) to the world frame, ``pixel`` the ball's centre [px] on the
undistorted image, or ``null`` for a frame without the ball, ``radius_px`` (optional) the
ball's apparent radius [px] as the vision service measures it (``null`` or absent: not
measured; otherwise a finite number > 0). With the ball's radius (``--ball-radius``, default
the standard world's ball, ``services.world.Ball.radius_m``) the "best" fit takes it as a
depth measurement along the ray; ``paper`` ignores it. Gravity is the standard world's
(``services.world.WorldConfig.gravity``, docs/config.md): world z
up.

The goal plane's normal is taken facing the incoming ball: if ``--goal-normal`` points away
from the ball as first seen (its ray from the camera), its opposite is used. The catch point
is where the ball crosses the plane moving against that normal.

Output: one JSON line per input line, the estimate after that frame as the estimator service
would publish it: ``t``, ``ball_found``, ``valid``, ``reason``, ``method``, ``n_samples``,
``catch_point`` ([x, y, z] or null), ``catch_time`` (s or null), ``catch_point_sigma_m`` (the
largest standard deviation of the catch point, the square root of the largest eigenvalue of
its covariance; null without a catch point), ``catch_time_sigma_s``, ``drag_k``, ``spin``,
``residual_rms_px``, ``stable_paper`` and ``stable_cov`` (the stability flags of paper 4.2
and of the covariance). A frame without the ball repeats the newest estimate (``ball_found``
false). Frames before ``--release-time`` are not fitted (``reason`` "before release").

``--method best`` (default) is the ray fit with the drag constant estimated (prior
``--drag-k`` +- ``--drag-k-std``), the spin term switched on by its F-test and the apparent
radius where given (settings ``BEST_SETTINGS``); ``paper`` is Eq. (8)-(11) exactly. Bad input
stops with a message naming the line and the field (exit status 2), never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

from schemas.errors import BallCatchError

ROTATION_TOL = 1e-3  # [-] largest |R^T R - I| accepted (then re-orthonormalised)
# the "best" fit's settings beyond the flags (issue 27, chosen on the tune half of
# spindoe-dev.json, docs/benchmarks.md): where the apparent radius measures the depth, the
# Magnus term tested at every update from 10 samples on and switched on unless the test says
# it is not needed at 50 % (the F-test at 1e-3 has no power on 0.1-0.2 s windows; the term's
# prior keeps short fits regular; without the radius, on the rays alone, that fits noise: the
# handball flights' catch points at 100 ms 4.4 -> 17 mm, so there the test stays as it was); the
# model's error in the catch point's covariance (35 % of the modelled air forces); valid
# only while the plane is at most twice the samples' span ahead; the detector's measured
# apparent-radius bias taken off
BEST_SETTINGS: dict[str, Any] = {
    "spin_alpha_radius": 0.5, "spin_test_every_radius": 1, "spin_min_samples_radius": 10,
    "model_accel_rel": 0.35, "max_extrapolation_ratio": 2.0,
    "radius_bias_px": -0.42, "radius_bias_rel": 0.035,
}


class OfflineInputError(BallCatchError):
    """A recorded observation or a command-line value that cannot be used."""


def _floats(text: str, n: int, name: str) -> tuple[float, ...]:
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{name} needs {n} finite numbers separated by commas")
    return vals


def _default_drag_k() -> float:
    """[1/m] the standard world's drag constant (its one definition: ``services.world.Ball``)."""
    from services.world import Ball

    return float(Ball().drag_k)


def _default_ball_radius() -> float:
    """[m] the standard world's ball radius (its one definition: ``services.world.Ball``)."""
    from services.world import Ball

    return float(Ball().radius_m)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``ballcatch estimate``.

    Values such as ``--goal-normal -1,0,0`` start with a minus: argparse would take them for
    an option unless its negative-number pattern also matches comma-separated lists.
    """
    p._negative_number_matcher = re.compile(r"^-\.?\d[\d.,eE+-]*$")
    p.add_argument("--observations", type=Path, required=True, metavar="FILE.jsonl",
                   help="one frame a line: t [s], camera_position [m], camera_rotation (OpenCV "
                   "camera to world), pixel [px] or null")
    p.add_argument("--goal-point", required=True, metavar="X,Y,Z",
                   type=lambda s: _floats(s, 3, "--goal-point"),
                   help="[m] a point of the goal plane, world frame")
    p.add_argument("--goal-normal", required=True, metavar="X,Y,Z",
                   type=lambda s: _floats(s, 3, "--goal-normal"),
                   help="the goal plane's normal (either sign: it is turned to face the "
                   "incoming ball)")
    p.add_argument("--focal-px", required=True, type=float, metavar="F",
                   help="[px] focal length of the undistorted image")
    p.add_argument("--principal-point", required=True, metavar="CX,CY",
                   type=lambda s: _floats(s, 2, "--principal-point"),
                   help="[px] principal point of the undistorted image")
    p.add_argument("--method", choices=("paper", "best"), default="best",
                   help="best: the ray fit with drag and spin (default); paper: Eq. (8)-(11)")
    p.add_argument("--release-time", type=float, default=None, metavar="T",
                   help="[s] frames before it are the wind-up, not fitted (default: none)")
    p.add_argument("--pixel-sigma", type=float, default=0.3, metavar="PX",
                   help="[px] image noise, the floor of the fit's noise estimate (default 0.3)")
    p.add_argument("--drag-k", type=float, default=_default_drag_k(), metavar="K",
                   help="[1/m] prior mean of the drag constant (default: the standard "
                   f"world's ball, {_default_drag_k():g}, a handball)")
    p.add_argument("--drag-k-std", type=float, default=0.2, metavar="STD",
                   help="[1/m] prior standard deviation of the drag constant (default 0.2)")
    p.add_argument("--ball-radius", type=float, default=None, metavar="M",
                   help="[m] the ball's radius, for radius_px (default: the standard world's "
                   f"ball, {_default_ball_radius():g} m)")
    p.add_argument("--spin", choices=("auto", "off"), default="auto",
                   help="auto: a Magnus term when an F-test on the fit asks for it (default)")
    p.add_argument("--json", action="store_true",
                   help="one JSON line per observation (default: a readable line)")


# ---------------------------------------------------------------------------------------------
# input
# ---------------------------------------------------------------------------------------------
def _field(obj: dict[str, Any], name: str, where: str) -> Any:
    if name not in obj:
        raise OfflineInputError(f"{where}: field {name!r} is missing")
    return obj[name]


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise OfflineInputError(f"{where}: expected a finite number, got {v!r}"[:300])
    return float(v)


def _vector(v: Any, n: int, where: str) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        raise OfflineInputError(f"{where}: expected a list of {n} numbers, got {v!r}"[:300])
    return [_number(x, f"{where}[{i}]") for i, x in enumerate(v)]


def parse_line(text: str, where: str) -> tuple[float, list[float], list[list[float]], Any]:
    """(t, camera_position, camera_rotation, pixel or None) of one input line."""
    t, c, R, uv, _ = parse_line_radius(text, where)
    return t, c, R, uv


def _radius(obj: dict[str, Any], where: str) -> float | None:
    """The optional ``radius_px`` [px]: None when null or absent, else a finite number > 0."""
    v = obj.get("radius_px")
    if v is None:
        return None
    ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(float(v))
    if not ok or float(v) <= 0.0:
        raise OfflineInputError(
            f"{where}: field 'radius_px': expected a finite number > 0 or null, got {v!r}"[:300]
        )
    return float(v)


def parse_line_radius(
    text: str, where: str
) -> tuple[float, list[float], list[list[float]], Any, float | None]:
    """(t, camera_position, camera_rotation, pixel or None, radius_px or None) of one line."""
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise OfflineInputError(f"{where}: not JSON ({exc.msg} at column {exc.colno})") from None
    if not isinstance(obj, dict):
        raise OfflineInputError(f"{where}: expected a JSON object")
    t = _number(_field(obj, "t", where), f"{where}: field 't'")
    c = _vector(_field(obj, "camera_position", where), 3, f"{where}: field 'camera_position'")
    rot = _field(obj, "camera_rotation", where)
    rw = f"{where}: field 'camera_rotation'"
    if not isinstance(rot, list) or len(rot) != 3:
        raise OfflineInputError(f"{rw}: expected 3 rows of 3 numbers")
    R = [_vector(row, 3, f"{rw}[{i}]") for i, row in enumerate(rot)]
    pix = _field(obj, "pixel", where)
    uv = None if pix is None else _vector(pix, 2, f"{where}: field 'pixel'")
    return t, c, R, uv, _radius(obj, where)


def read_observations(path: Path) -> Iterator[tuple[int, str]]:
    """(line number, text) of the non-blank lines of the file."""
    try:
        fh = path.open(encoding="utf-8")
    except OSError as exc:
        raise OfflineInputError(f"{path}: cannot read ({exc.strerror})") from None
    with fh:
        try:
            for i, line in enumerate(fh, start=1):
                if line.strip():
                    yield i, line
        except UnicodeDecodeError:
            raise OfflineInputError(f"{path}: not UTF-8 text") from None


# ---------------------------------------------------------------------------------------------
# estimation
# ---------------------------------------------------------------------------------------------
def _json_vec(a: Any) -> list[float] | None:
    vals = [float(x) for x in a]
    return vals if all(math.isfinite(x) for x in vals) else None


def _fin(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def result_record(t: float, found: bool, res: Any, focal_px: float) -> dict[str, Any]:
    """The output line of one frame for an ``EstimateResult`` (or None before any)."""
    import numpy as np

    if res is None:
        return {"t": t, "ball_found": found, "valid": False, "reason": "no estimate yet",
                "method": None, "n_samples": 0, "catch_point": None, "catch_time": None,
                "catch_point_sigma_m": None, "catch_time_sigma_s": None, "drag_k": None,
                "spin": None, "residual_rms_px": None, "stable_paper": False,
                "stable_cov": False}
    cp = _json_vec(res.catch_point)
    sigma = None
    if cp is not None and np.all(np.isfinite(res.catch_cov)):
        sigma = math.sqrt(max(float(np.linalg.eigvalsh(res.catch_cov)[-1]), 0.0))
    return {
        "t": t, "ball_found": found, "valid": bool(res.valid), "reason": res.reason,
        "method": res.method, "n_samples": int(res.n_samples), "catch_point": cp,
        "catch_time": _fin(res.catch_time) if cp is not None else None,
        "catch_point_sigma_m": sigma,
        "catch_time_sigma_s": _fin(res.catch_time_std) if cp is not None else None,
        "drag_k": _fin(res.drag_k), "spin": _json_vec(res.spin),
        "residual_rms_px": _fin(res.residual_rms * focal_px),
        "stable_paper": bool(res.stable_paper), "stable_cov": bool(res.stable_cov),
    }


def estimate_file(
    ns: argparse.Namespace, update_cpu_ms: list[float] | None = None
) -> Iterator[dict[str, Any]]:
    """One output record per input line (raises OfflineInputError on bad input).

    ``update_cpu_ms``: when given, the thread CPU time [ms] of each estimator update
    (``TrajectoryEstimator.add``) is appended to it (benches).
    """
    import time

    import numpy as np
    from pydantic import ValidationError

    from estimator_service.config import EstimatorConfig
    from estimator_service.core import TrajectoryEstimator
    from estimator_service.rays import Observation
    from services.world import Ball, GoalPlane, WorldConfig

    if not (math.isfinite(ns.focal_px) and ns.focal_px > 1.0):
        raise OfflineInputError("--focal-px must be a finite number > 1")
    if math.sqrt(sum(x * x for x in ns.goal_normal)) < 1e-9:
        raise OfflineInputError("--goal-normal must not be zero")
    ball_radius = getattr(ns, "ball_radius", None)
    if ball_radius is None:
        ball_radius = _default_ball_radius()
    if not (math.isfinite(ball_radius) and 0.0 < ball_radius <= 0.5):
        raise OfflineInputError("--ball-radius must be a finite number in (0, 0.5] m")
    try:
        cfg = EstimatorConfig(
            method=ns.method, focal_px=ns.focal_px, pixel_sigma_px=ns.pixel_sigma,
            drag="estimate", drag_k_prior_std=ns.drag_k_std, spin=ns.spin, **BEST_SETTINGS,
        )
        world = WorldConfig(goal=GoalPlane(point=ns.goal_point, normal=ns.goal_normal),
                            ball=Ball(drag_k=ns.drag_k, radius_m=ball_radius))
    except ValidationError as exc:
        err = exc.errors()[0]
        raise OfflineInputError(f"bad option ({err['loc'][0]}): {err['msg']}") from None
    est: TrajectoryEstimator | None = None
    cu, cv = ns.principal_point
    last = None
    t_prev = -math.inf
    for lineno, text in read_observations(ns.observations):
        where = f"{ns.observations} line {lineno}"
        t, c, R_list, uv, r_px = parse_line_radius(text, where)
        if not t > t_prev:
            raise OfflineInputError(f"{where}: field 't': {t} is not after the previous {t_prev}")
        t_prev = t
        R = np.array(R_list, np.float64)
        if float(np.max(np.abs(R.T @ R - np.eye(3)))) > ROTATION_TOL or np.linalg.det(R) <= 0:
            raise OfflineInputError(
                f"{where}: field 'camera_rotation': not a rotation (R^T R != I or det <= 0)"
            )
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt  # the nearest rotation
        if ns.release_time is not None and t < ns.release_time:
            yield result_record(t, uv is not None, None, ns.focal_px) | {
                "reason": "before release"}
            continue
        if uv is None:
            yield result_record(t, False, last, ns.focal_px)
            continue
        s = ((uv[0] - cu) / ns.focal_px, (uv[1] - cv) / ns.focal_px)
        rad = math.nan if r_px is None else r_px / ns.focal_px
        obs = Observation(t=t, c=np.array(c, np.float64), R=R, s=s, radius=rad)
        if est is None:  # at the first sighting: the normal must face the incoming ball
            if float(np.dot(world.goal.normal, obs.direction())) < 0.0:
                flipped = GoalPlane(point=world.goal.point,
                                    normal=tuple(-x for x in world.goal.normal))
                world = world.model_copy(update={"goal": flipped})
            est = TrajectoryEstimator(cfg, world=world)
            if ns.release_time is not None:
                est.set_release_time(float(ns.release_time))
        c0 = time.thread_time()
        last = est.add(obs)
        if update_cpu_ms is not None:
            update_cpu_ms.append(1e3 * (time.thread_time() - c0))
        yield result_record(t, True, last, ns.focal_px)


def _text_line(rec: dict[str, Any]) -> str:
    cp = rec["catch_point"]
    where = "-" if cp is None else "(" + ", ".join(f"{x:.3f}" for x in cp) + ") m"
    tc = "-" if rec["catch_time"] is None else f"{rec['catch_time']:.4f} s"
    sig = rec["catch_point_sigma_m"]
    sig_s = "-" if sig is None else f"{100 * sig:.1f} cm"
    state = "valid" if rec["valid"] else f"invalid ({rec['reason']})"
    return f"t={rec['t']:.4f} s  {state:40s} catch {where} at {tc}, sigma {sig_s}"


def main_estimate(ns: argparse.Namespace, out: IO[str] | None = None) -> int:
    """Run ``ballcatch estimate``; 0 on success, 2 with a message on bad input."""
    stream = out if out is not None else sys.stdout
    try:
        for rec in estimate_file(ns):
            stream.write((json.dumps(rec) if ns.json else _text_line(rec)) + "\n")
    except OfflineInputError as exc:
        print(f"ballcatch estimate: {exc}", file=sys.stderr)
        return 2
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m estimator_service.offline``: the same as ``ballcatch estimate``."""
    p = argparse.ArgumentParser(prog="ballcatch estimate", description=__doc__.split("\n")[0])
    add_arguments(p)
    return main_estimate(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
