"""Estimator bench on recorded real flights: ``ballcatch bench estimator --flights FILE.json``.

The file holds free-flight segments of real balls (the format of
``../shared/data/flights/spindoe-dev.json``: ``segments``, each with ``name``, ``t`` [s],
``p`` [m] (table frame, z up) and ``spin_rad_s``). Each segment is seen through a simulated
palm camera as the catching task would see it, and the frames go through the code of
``ballcatch estimate`` (:func:`estimator_service.offline.estimate_file`, with the command
line's own parser), one observation line per sample.

The camera (seeded per segment index, so the figures are deterministic): pinhole, 600 px focal
length, principal point (320, 240); at the segment's end it is 1-2 m beyond the last sample
along the ball's horizontal velocity there and 0.1-0.4 m above it; it moves in a straight line
across the flight (horizontally, perpendicular to that velocity, either side) at 0.3-0.6 m/s
and is aimed where the ball was 30 ms before (the recorded positions, linearly interpolated;
the first one before that). Pixel noise 0.2 px per axis. The apparent radius ``radius_px`` is
r = f R / |p - c| for a table-tennis ball (R = 0.02 m) plus the error the vision service's
detector makes on the simulator's frames (measured on 200 MuJoCo frames of ``bench vision``'s
scene, docs/benchmarks.md): a bias of ``RADIUS_BIAS_PX`` + ``RADIUS_BIAS_SLOPE`` r (-0.28 px
at 4 px, +0.1 px at 15 px) and Gaussian noise of standard deviation ``RADIUS_SIGMA_PX`` +
``RADIUS_REL_SIGMA`` r; the command is given ``--ball-radius 0.02``. The goal plane goes
through the segment's last sample, its normal against the horizontal velocity there: the true
catch point and time are the last sample and its time.

The flags given to ``ballcatch estimate``: ``--focal-px 600 --principal-point 320,240
--goal-point ... --goal-normal ... --pixel-sigma`` ``PIXEL_SIGMA_PX`` and those of
``ESTIMATE_FLAGS`` (the ball's: its radius, the drag prior of a table-tennis ball).

Tuning and evaluation are kept apart inside the file: the segments at even indices (0, 2, ...)
are the "tune" half, those at odd indices the "eval" half. Every choice made on these flights
(the flags above, the estimator's settings for the radius and the drag) was measured on the
"tune" half only; the "eval" half is reported as held out, "all" is both.

Output keys (one flat JSON object), per split ``S`` in ``tune``, ``eval``, ``all`` and horizon
``H`` in 100, 200 (ms before the plane; the newest estimate of a frame exposed at least H ms
before the last sample):

- ``S_segments``: the number of segments;
- ``S_hH_valid``: the fraction of segments with a valid estimate at the horizon;
- ``S_hH_catch_point_err_m_p50``, ``..._p90``: |catch_point - truth| [m] of the valid ones;
- ``S_hH_catch_time_err_s_p50``, ``..._p90``: |catch_time - truth| [s] of the valid ones;
- ``S_hH_cover2``: the fraction of the valid ones whose catch-point error is within twice
  their ``catch_point_sigma_m`` (the largest standard deviation of the catch point);
- ``S_violation3_rate``: over every valid update of every frame (not only the horizons), the
  fraction whose catch-point error exceeds three times its ``catch_point_sigma_m`` (the
  validity rule: at most 0.01);
- ``S_cover2_updates``: over the same valid updates, the fraction within twice their
  ``catch_point_sigma_m`` (``cover2`` over hundreds of estimates, every time to the plane
  the validity allows, instead of one per segment and horizon);
- ``S_valid_updates``: the number of those valid updates;
- ``S_update_cpu_ms_p50``, ``S_update_cpu_ms_p95``: thread CPU time [ms] of each estimator
  update (``TrajectoryEstimator.add`` inside ``estimate_file``), the smaller of ``REPLAYS``
  (2) runs of the segment (the estimator is deterministic: a shared machine's interference is
  what differs); ``S_frame_cpu_ms_p50``, ``S_frame_cpu_ms_p95``: the same for each frame
  through ``estimate_file`` (the line's parse, the update, the output record).

And ``segments_tune``, ``segments_eval`` (the segments' names), ``segments_skipped`` (each
unusable segment's name and why: fewer than 8 samples with finite, increasing times, or no
horizontal motion at the end; a segment keeps its index, so its half, either way),
``tuned_on`` ("tune"), ``flights_file``.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from estimator_service.offline import OfflineInputError

FloatArray = npt.NDArray[np.float64]

FOCAL_PX = 600.0  # [px]
PRINCIPAL = (320.0, 240.0)  # [px]
SIGMA_PX = 0.2  # [px] pixel noise per axis
PIXEL_SIGMA_PX = 0.3  # [px] the noise floor the estimator is told (its default)
LOOK_LAG_S = 0.03  # [s] the camera is aimed where the ball was this long before
BALL_RADIUS_M = 0.02  # [m] a table-tennis ball
RADIUS_BIAS_PX = -0.42  # [px] the detector's apparent-radius bias, constant part
RADIUS_BIAS_SLOPE = 0.035  # [-] ... and its part proportional to the radius
RADIUS_SIGMA_PX = 0.12  # [px] the detector's apparent-radius noise, constant part
RADIUS_REL_SIGMA = 0.014  # [-] ... and relative part
HORIZONS_MS = (100, 200)
REPLAYS = 2  # each segment's frames run this often; a frame's CPU time is the smallest
# the ball's flags for ``ballcatch estimate`` (chosen on the tune half)
# (the drag prior: k about 0.1 1/m, the flights file's README; +-0.05 measured against +-0.1,
# +-0.2 and a 0.15 mean)
ESTIMATE_FLAGS: tuple[str, ...] = (
    "--ball-radius", f"{BALL_RADIUS_M:g}", "--drag-k", "0.1", "--drag-k-std", "0.05",
)


@dataclass(frozen=True)
class Segment:
    """One recorded free flight: sample times [s] and positions [m]."""

    name: str
    t: FloatArray  # (n,)
    p: FloatArray  # (n, 3)


@dataclass(frozen=True)
class ViewedSegment:
    """A segment as the palm camera saw it: observation lines and the truth at the plane."""

    name: str
    lines: list[dict[str, Any]]
    goal_point: FloatArray  # [m] (3,) = the last sample
    goal_normal: FloatArray  # (3,) against the horizontal velocity at the end
    catch_time: float  # [s] the last sample's time


MIN_SAMPLES = 8  # a segment with fewer usable samples is skipped


def _segment(i: int, s: Any) -> Segment | str:
    """Segment ``i`` of the file, or why it cannot be used.

    Samples with a non-finite time or position, and those not after every earlier one
    (repeated time stamps), are left out; what remains must be MIN_SAMPLES samples with a
    horizontal motion at the end (the goal plane's normal).
    """
    name = str(s.get("name", i)) if isinstance(s, dict) else str(i)
    try:
        t = np.asarray(s["t"], np.float64)
        p = np.asarray(s["p"], np.float64)
    except (KeyError, TypeError, ValueError):
        return f"{name}: no numeric 't' and 'p'"
    if t.ndim != 1 or p.shape != (t.size, 3):
        return f"{name}: 't' is not (n,) or 'p' not (n, 3)"
    keep = np.isfinite(t) & np.all(np.isfinite(p), axis=1)
    t, p = t[keep], p[keep]
    if t.size:
        later = np.concatenate(([True], t[1:] > np.maximum.accumulate(t)[:-1]))
        t, p = t[later], p[later]
    if t.size < MIN_SAMPLES:
        return f"{name}: fewer than {MIN_SAMPLES} usable samples"
    seg = Segment(name, t, p)
    m = min(5, t.size)
    v = np.polyfit(t[-m:], p[-m:, :2], 1)[0]
    if not float(np.hypot(*v)) > 1e-3:
        return f"{name}: no horizontal motion at the end"
    return seg


def load_segments(path: Path) -> list[Segment | str]:
    """Every segment of a flights file in its order: a Segment, or why it cannot be used.

    Raises ValueError when the file is not an object with a list ``segments``.
    """
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(data, dict) or not isinstance(data.get("segments"), list):
        raise ValueError(f"{path}: expected an object with a list 'segments'")
    return [_segment(i, s) for i, s in enumerate(data["segments"])]


def _look_at(c: FloatArray, target: FloatArray) -> FloatArray:
    """World <- OpenCV camera rotation with the optical axis from c to target."""
    z = (target - c) / np.linalg.norm(target - c)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def _end_heading(seg: Segment) -> FloatArray:
    """Unit horizontal velocity at the segment's end (a line through its last 5 samples)."""
    m = min(5, seg.t.size)
    v = np.polyfit(seg.t[-m:], seg.p[-m:], 1)[0]
    v[2] = 0.0
    return np.asarray(v / np.linalg.norm(v), np.float64)


def view_segment(seg: Segment, index: int) -> ViewedSegment:
    """The segment through the bench's camera (module doc), seeded by ``index``."""
    rng = np.random.default_rng([index, 27])
    uh = _end_heading(seg)
    side = np.cross(np.array([0.0, 0.0, 1.0]), uh)
    t_end = float(seg.t[-1])
    c_end = seg.p[-1] + rng.uniform(1.0, 2.0) * uh + np.array([0, 0, rng.uniform(0.1, 0.4)])
    v_cam = rng.uniform(0.3, 0.6) * rng.choice([-1.0, 1.0]) * side  # [m/s]
    look = np.column_stack([np.interp(seg.t - LOOK_LAG_S, seg.t, seg.p[:, j]) for j in range(3)])
    noise_uv = rng.normal(0.0, SIGMA_PX, (seg.t.size, 2))
    noise_r = rng.normal(0.0, 1.0, seg.t.size)
    lines = []
    for i, (t, p) in enumerate(zip(seg.t, seg.p, strict=True)):
        c = c_end + v_cam * (float(t) - t_end)
        R = _look_at(c, look[i])
        q = R.T @ (p - c)
        uv = FOCAL_PX * q[:2] / q[2] + np.asarray(PRINCIPAL) + noise_uv[i]
        r_px = FOCAL_PX * BALL_RADIUS_M / float(np.linalg.norm(p - c))
        r_px += (RADIUS_BIAS_PX + RADIUS_BIAS_SLOPE * r_px
                 + (RADIUS_SIGMA_PX + RADIUS_REL_SIGMA * r_px) * noise_r[i])
        lines.append({"t": float(t), "camera_position": c.tolist(),
                      "camera_rotation": R.tolist(), "pixel": [float(uv[0]), float(uv[1])],
                      "radius_px": float(r_px)})
    return ViewedSegment(seg.name, lines, seg.p[-1].copy(), -uh, t_end)


def _estimate_argv(v: ViewedSegment, path: Path) -> list[str]:
    return [
        "--observations", str(path),
        "--goal-point", ",".join(f"{x:.17g}" for x in v.goal_point),
        "--goal-normal", ",".join(f"{x:.17g}" for x in v.goal_normal),
        "--focal-px", f"{FOCAL_PX:g}",
        "--principal-point", f"{PRINCIPAL[0]:g},{PRINCIPAL[1]:g}",
        "--pixel-sigma", f"{PIXEL_SIGMA_PX:g}", "--json", *ESTIMATE_FLAGS,
    ]


def run_segment(
    v: ViewedSegment, workdir: Path, extra: Sequence[str] = ()
) -> tuple[list[dict[str, Any]], list[float], list[float]]:
    """``ballcatch estimate``'s records of the segment, each frame's and each update's CPU [ms]."""
    from estimator_service.offline import add_arguments, estimate_file

    path = workdir / f"{v.name}.jsonl"
    path.write_text("".join(json.dumps(line) + "\n" for line in v.lines), encoding="utf-8")
    parser = argparse.ArgumentParser(prog="ballcatch estimate")
    add_arguments(parser)
    ns = parser.parse_args([*_estimate_argv(v, path), *extra])
    records: list[dict[str, Any]] = []
    cpu: list[float] = []
    updates: list[float] = []
    gen = estimate_file(ns, updates)
    while True:
        c0 = time.thread_time()
        rec = next(gen, None)
        if rec is None:
            break
        cpu.append(1e3 * (time.thread_time() - c0))
        records.append(rec)
    return records, cpu, updates


def _per_horizon() -> dict[int, list[Any]]:
    return {h: [] for h in HORIZONS_MS}


@dataclass
class _Tally:
    """The figures of one split, collected segment by segment."""

    segments: int = 0
    valid: dict[int, list[bool]] = field(default_factory=_per_horizon)
    pos: dict[int, list[float]] = field(default_factory=_per_horizon)  # [m]
    tim: dict[int, list[float]] = field(default_factory=_per_horizon)  # [s]
    cov2: dict[int, list[bool]] = field(default_factory=_per_horizon)
    viol3: list[bool] = field(default_factory=list)  # every valid update
    cov2_upd: list[bool] = field(default_factory=list)  # every valid update
    cpu: list[float] = field(default_factory=list)  # [ms] every update
    frame_cpu: list[float] = field(default_factory=list)  # [ms] every frame


def _tally(t: _Tally, v: ViewedSegment, recs: list[dict[str, Any]], cpu: list[float],
           frame_cpu: list[float]) -> None:
    t.segments += 1
    t.cpu += cpu
    t.frame_cpu += frame_cpu
    for r in recs:
        if r["valid"] and r["catch_point"] is not None and r["catch_point_sigma_m"] is not None:
            err = float(np.linalg.norm(np.asarray(r["catch_point"]) - v.goal_point))
            t.viol3.append(err > 3.0 * float(r["catch_point_sigma_m"]))
            t.cov2_upd.append(err <= 2.0 * float(r["catch_point_sigma_m"]))
    for h in HORIZONS_MS:
        t_cut = v.catch_time - h / 1000.0 + 1e-9
        avail = [r for r in recs if r["t"] <= t_cut]
        last = avail[-1] if avail else None
        ok = last is not None and bool(last["valid"]) and last["catch_point"] is not None
        t.valid[h].append(ok)
        if ok and last is not None:
            err = float(np.linalg.norm(np.asarray(last["catch_point"]) - v.goal_point))
            t.pos[h].append(err)
            t.tim[h].append(abs(float(last["catch_time"]) - v.catch_time))
            sig = last["catch_point_sigma_m"]
            t.cov2[h].append(sig is not None and err <= 2.0 * float(sig))


def _pct(vals: list[float], q: float) -> float:
    return float(np.percentile(vals, q)) if vals else math.nan


def _figures(split: str, t: _Tally) -> dict[str, Any]:
    out: dict[str, Any] = {f"{split}_segments": t.segments}
    for h in HORIZONS_MS:
        p = f"{split}_h{h}_"
        out[p + "valid"] = float(np.mean(t.valid[h])) if t.valid[h] else math.nan
        out[p + "catch_point_err_m_p50"] = _pct(t.pos[h], 50)
        out[p + "catch_point_err_m_p90"] = _pct(t.pos[h], 90)
        out[p + "catch_time_err_s_p50"] = _pct(t.tim[h], 50)
        out[p + "catch_time_err_s_p90"] = _pct(t.tim[h], 90)
        out[p + "cover2"] = float(np.mean(t.cov2[h])) if t.cov2[h] else math.nan
    out[f"{split}_violation3_rate"] = float(np.mean(t.viol3)) if t.viol3 else math.nan
    out[f"{split}_cover2_updates"] = float(np.mean(t.cov2_upd)) if t.cov2_upd else math.nan
    out[f"{split}_valid_updates"] = len(t.viol3)
    out[f"{split}_update_cpu_ms_p50"] = _pct(t.cpu, 50)
    out[f"{split}_update_cpu_ms_p95"] = _pct(t.cpu, 95)
    out[f"{split}_frame_cpu_ms_p50"] = _pct(t.frame_cpu, 50)
    out[f"{split}_frame_cpu_ms_p95"] = _pct(t.frame_cpu, 95)
    return out


def split_of(index: int) -> str:
    """"tune" for even segment indices, "eval" for odd ones."""
    return "tune" if index % 2 == 0 else "eval"


def run_real_flight_bench(path: Path, extra: Sequence[str] = (), only: str | None = None,
                          replays: int = REPLAYS) -> dict[str, Any]:
    """The figures of the module doc for the flights file at ``path``.

    ``extra``: more ``ballcatch estimate`` flags (for tuning experiments); ``only``: run only
    that split ("tune" or "eval"; the "all" keys then hold that split alone); ``replays``:
    runs of each segment for the CPU times (the figures do not depend on it).
    """
    segs = load_segments(path)
    tallies = {s: _Tally() for s in ("tune", "eval", "all")}
    names: dict[str, list[str]] = {"tune": [], "eval": []}
    skipped = [s for s in segs if isinstance(s, str)]
    with tempfile.TemporaryDirectory(prefix="bench-flights-") as tmp:
        for i, seg in enumerate(segs):
            if isinstance(seg, str):
                continue
            split = split_of(i)
            if only is not None and split != only:
                names[split].append(seg.name)
                continue
            v = view_segment(seg, i)
            try:
                recs, frames, cpu = run_segment(v, Path(tmp), extra)
                for _ in range(replays - 1):  # the same frames again: the smaller CPU times
                    _, f2, c2 = run_segment(v, Path(tmp), extra)
                    frames = np.minimum(frames, f2).tolist()
                    cpu = np.minimum(cpu, c2).tolist()
            except OfflineInputError as exc:  # the camera's lines (not the estimator) failed
                skipped.append(f"{seg.name}: {exc}")
                continue
            names[split].append(seg.name)
            _tally(tallies[split], v, recs, cpu, frames)
            _tally(tallies["all"], v, recs, cpu, frames)
    out: dict[str, Any] = {"flights_file": str(path), "tuned_on": "tune",
                           "segments_tune": names["tune"], "segments_eval": names["eval"],
                           "segments_skipped": skipped}
    for s, t in tallies.items():
        out.update(_figures(s, t))
    return out
