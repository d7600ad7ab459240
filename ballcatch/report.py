"""The campaign report: ``report.md`` with the success table and figures (matplotlib, Agg).

:func:`write_report` reads a campaign folder (``results.jsonl``, ``summary.json`` and, when
present, ``traces/*.json`` from :mod:`ballcatch.traces`) and writes ``report.md`` and
``figures/*.png`` beside them:

- ``estimates_3d.png``, ``estimates_planes.png`` (x-z, y-z), ``estimates_fig4.png`` (the
  three in one panel): the successive estimated trajectories of one traced throw, coloured by
  estimate index, and the true trajectory (the paper's Fig. 4);
- ``catch_error.png``: |estimated catch point - true arrival point| against the time left
  until arrival, a colour per traced throw, a line style per estimator method;
- ``outcomes.png``: the arrival points on the goal plane (y, z) coloured by outcome.

:class:`ProgressBar` and :func:`success_table` are what ``ballcatch campaign`` prints.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.figure import Figure

from ballcatch.traces import EstimateSample, ThrowTrace, load_traces
from schemas.errors import BallCatchError
from schemas.throw import ThrowResult
from services.ballistics import estimate_positions

PAPER_INTERCEPTION_RATE = 0.80
"""Interception rate reported by the paper (50 throws, 2 pitchers)."""
PAPER_CATCH_RATE = 0.50
"""Catch rate reported by the paper (limited by the hand's closing time)."""
OUTCOME_COLOURS = {"caught": "tab:green", "intercepted": "tab:orange", "missed": "tab:red",
                   "aborted": "tab:gray"}
METHOD_COLOURS = {"paper": "tab:blue", "best": "tab:purple", "prior": "tab:gray"}
ARRIVAL_WINDOW = (-0.5, 0.5, 0.9, 1.7)  # [m] y_min, y_max, z_min, z_max (docs/design.md section 7)


class ReportError(BallCatchError):
    """The campaign folder lacks what the report needs."""


# ---------------------------------------------------------------------------------------------
# reading


def read_results(out_dir: Path) -> list[dict[str, Any]]:
    """The lines of ``results.jsonl`` (one dict per throw)."""
    path = out_dir / "results.jsonl"
    if not path.is_file():
        raise ReportError(f"{path} not found: is {out_dir} a campaign folder?")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def read_summary(out_dir: Path) -> dict[str, Any]:
    """``summary.json`` of a campaign folder."""
    path = out_dir / "summary.json"
    if not path.is_file():
        raise ReportError(f"{path} not found: is {out_dir} a campaign folder?")
    summary: dict[str, Any] = json.loads(path.read_text())
    return summary


# ---------------------------------------------------------------------------------------------
# trajectories


def estimate_curve(e: EstimateSample, t_start: float, n: int = 60) -> npt.NDArray[np.float64]:
    """The estimated trajectory from ``t_start`` (e.g. release) to its catch time, (n, 3) [m]."""
    t_end = max(e.catch_time, e.t_ref + 0.02)
    return estimate_positions(e, np.linspace(min(t_start, e.t_ref), t_end, n))


def flight_truth(trace: ThrowTrace) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Times [s] and positions [m] of the true flight up to the arrival time."""
    arrival = trace.result.arrival_time
    rows = [(s.t, *s.pos) for s in trace.truth if s.phase == "flight" and s.t <= arrival + 0.02]
    if not rows:
        return np.zeros(0), np.zeros((0, 3))
    a = np.array(rows)
    return a[:, 0], a[:, 1:]


def catch_errors(trace: ThrowTrace) -> dict[str, tuple[list[float], list[float]]]:
    """Per method: (time to arrival [s], |catch point - true arrival point| [m]) per estimate."""
    arrival_p = np.array(trace.result.arrival_point)
    out: dict[str, tuple[list[float], list[float]]] = {}
    for e in trace.estimates:
        tt, err = out.setdefault(e.method, ([], []))
        tt.append(trace.result.arrival_time - e.stamp)
        err.append(float(np.linalg.norm(np.array(e.catch_point) - arrival_p)))
    return out


# ---------------------------------------------------------------------------------------------
# figures


def _estimate_colours(n: int) -> list[Any]:
    cmap = plt.get_cmap("viridis")
    return [cmap(i / max(n - 1, 1)) for i in range(n)]


def _pick_trace(traces: list[ThrowTrace]) -> ThrowTrace | None:
    """The traced throw with the most valid estimates (None when no trace has any)."""
    with_estimates = [t for t in traces if t.estimates]
    return max(with_estimates, key=lambda t: len(t.estimates)) if with_estimates else None


def fig_estimates(trace: ThrowTrace, max_curves: int = 40) -> tuple[Figure, Figure]:
    """Fig. 4 style: successive estimated trajectories and the truth, in 3D and in x-z / x-y."""
    t_true, p_true = flight_truth(trace)
    t_start = float(t_true[0]) if len(t_true) else trace.estimates[0].t_ref
    step = max(1, int(np.ceil(len(trace.estimates) / max_curves)))
    shown = list(enumerate(trace.estimates))[::step]
    colours = _estimate_colours(len(trace.estimates))
    curves = [(i, estimate_curve(e, t_start)) for i, e in shown]
    title = (f"throw {trace.throw_id} ({trace.result.outcome}): {len(trace.estimates)} estimates"
             f"{f', 1 in {step} shown' if step > 1 else ''}")

    f3 = plt.figure(figsize=(9, 6), layout="constrained")
    ax = f3.add_subplot(projection="3d")
    ax.set_box_aspect((3.0, 1.2, 1.0))
    ax.view_init(elev=18.0, azim=-65.0)
    for i, c in curves:
        ax.plot(c[:, 0], c[:, 1], c[:, 2], color=colours[i], lw=0.8)
    if len(p_true):
        ax.plot(p_true[:, 0], p_true[:, 1], p_true[:, 2], "k--", lw=2, label="true")
    ax.scatter(*np.array(trace.result.arrival_point), color="red", s=30, label="true arrival")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")  # type: ignore[attr-defined]
    ax.set_title(title)
    ax.legend(loc="upper left")
    _colourbar(f3, ax, len(trace.estimates))

    f2, axes = plt.subplots(1, 2, figsize=(12, 5), layout="constrained")
    _plane_panels(axes[0], axes[1], curves, colours, p_true, trace)
    axes[0].set_title(f"{title}: x-z")
    axes[1].set_title("y-z (the goal plane's view)")
    _colourbar(f2, list(axes), len(trace.estimates))
    return f3, f2


def _plane_panels(xz: Any, yz: Any, curves: list[tuple[int, npt.NDArray[np.float64]]],
                  colours: list[Any], p_true: npt.NDArray[np.float64], trace: ThrowTrace) -> None:
    """The estimates and the truth projected on x-z and on y-z (the paper's Fig. 4 views)."""
    arrival = trace.result.arrival_point
    for a, (h, v), (hl, vl) in ((xz, (0, 2), ("x [m]", "z [m]")),
                                (yz, (1, 2), ("y [m]", "z [m]"))):
        for i, c in curves:
            a.plot(c[:, h], c[:, v], color=colours[i], lw=0.8)
        if len(p_true):
            a.plot(p_true[:, h], p_true[:, v], "k--", lw=2, label="true")
        a.plot(arrival[h], arrival[v], "r*", ms=10, label="true arrival")
        a.set_xlabel(hl)
        a.set_ylabel(vl)
        a.grid(alpha=0.3)
    xz.axvline(arrival[0], color="gray", lw=0.5)
    xz.invert_xaxis()
    xz.legend(loc="best")


def fig_fig4(trace: ThrowTrace, max_curves: int = 40) -> Figure:
    """The paper's Fig. 4 as one panel: 3D, x-z and y-z side by side."""
    t_true, p_true = flight_truth(trace)
    t_start = float(t_true[0]) if len(t_true) else trace.estimates[0].t_ref
    step = max(1, int(np.ceil(len(trace.estimates) / max_curves)))
    colours = _estimate_colours(len(trace.estimates))
    curves = [(i, estimate_curve(e, t_start)) for i, e in list(enumerate(trace.estimates))[::step]]
    fig = plt.figure(figsize=(15, 4.8), layout="constrained")
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax3.view_init(elev=18.0, azim=-65.0)
    for i, c in curves:
        ax3.plot(c[:, 0], c[:, 1], c[:, 2], color=colours[i], lw=0.8)
    if len(p_true):
        ax3.plot(p_true[:, 0], p_true[:, 1], p_true[:, 2], "k--", lw=2)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")  # type: ignore[attr-defined]
    xz, yz = fig.add_subplot(1, 3, 2), fig.add_subplot(1, 3, 3)
    _plane_panels(xz, yz, curves, colours, p_true, trace)
    fig.suptitle(f"throw {trace.throw_id} ({trace.result.outcome}): successive estimates "
                 f"(colour: estimate index) and the true flight (dashed)")
    _colourbar(fig, [ax3, xz, yz], len(trace.estimates))
    return fig


def _colourbar(fig: Figure, ax: Any, n: int) -> None:
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(1, max(n, 2)))
    fig.colorbar(sm, ax=ax, label="estimate index", shrink=0.8)


METHOD_STYLES = {"best": "-", "paper": "--", "prior": ":"}


def fig_catch_error(traces: list[ThrowTrace]) -> Figure:
    """Catch-point error against time to arrival, a colour per throw, a style per method."""
    fig, ax = plt.subplots(figsize=(8, 5), layout="constrained")
    colours = plt.get_cmap("tab10")
    methods: set[str] = set()
    for k, trace in enumerate(traces):
        colour = colours(k % 10)
        first = True
        for method, (tt, err) in catch_errors(trace).items():
            methods.add(method)
            ax.plot(tt, err, METHOD_STYLES.get(method, "-."), marker="o", ms=2, lw=0.9,
                    color=colour, label=f"throw {trace.throw_id}" if first else None)
            first = False
    for method in sorted(methods):
        ax.plot([], [], METHOD_STYLES.get(method, "-."), color="k", label=f"method {method}")
    ax.axhline(0.055, color="gray", ls=":", label="half palm (5.5 cm)")
    ax.invert_xaxis()
    ax.set_yscale("log")
    ax.set_xlabel("time to arrival [s]")
    ax.set_ylabel("|catch point - true arrival point| [m]")
    ax.set_title(f"catch-point error, {len(traces)} traced throw(s)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return fig


def fig_outcomes(results: list[dict[str, Any]]) -> Figure:
    """Arrival points on the goal plane (y, z) coloured by outcome."""
    fig, ax = plt.subplots(figsize=(8, 5.5), layout="constrained")
    y0, y1, z0, z1 = ARRIVAL_WINDOW
    ax.add_patch(plt.Rectangle((y0, z0), y1 - y0, z1 - z0, fill=False, ls="--", color="gray",
                               label="arrival window"))
    for outcome, colour in OUTCOME_COLOURS.items():
        pts = np.array([r["arrival_point"] for r in results if r["outcome"] == outcome])
        if len(pts):
            ax.scatter(pts[:, 1], pts[:, 2], color=colour, s=40, edgecolor="k", lw=0.5,
                       label=f"{outcome} ({len(pts)})")
    ax.set_xlabel("y [m] (goal plane)")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal")
    ax.set_title(f"outcomes of {len(results)} throws")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    return fig


# ---------------------------------------------------------------------------------------------
# text


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100.0 * x:.0f}%"


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a rate of ``k`` successes in ``n`` trials (95 %).

    Unlike ``k/n +- z sqrt(p(1-p)/n)`` it stays inside [0, 1] and is sound for rates near
    0 or 1 and for small ``n`` (E. B. Wilson, JASA 1927).
    """
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * np.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, float(centre - half)), min(1.0, float(centre + half)))


def _interval(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{100 * lo:.0f}-{100 * hi:.0f}%"


def _num(x: float | None, scale: float, unit: str) -> str:
    return "n/a" if x is None else f"{x * scale:.1f} {unit}"


PAPER_THROWS = 50


def success_table(summary: dict[str, Any]) -> str:
    """The success table (markdown) of this campaign beside the paper's numbers.

    Each rate has its 95 % Wilson interval: with 5 throws "100 %" means 57-100 %, and the
    paper's 80 % of 50 throws means 67-89 %.
    """
    n = summary["throws"]
    pi = round(PAPER_INTERCEPTION_RATE * PAPER_THROWS)
    pc = round(PAPER_CATCH_RATE * PAPER_THROWS)
    return "\n".join([
        "| | this campaign | 95 % interval | paper | paper's 95 % interval |",
        "| --- | --- | --- | --- | --- |",
        f"| throws | {n} | | {PAPER_THROWS} | |",
        f"| intercepted | {summary['intercepted']} | | {pi} | |",
        f"| caught | {summary['caught']} | | {pc} | |",
        f"| interception rate | {_pct(summary['interception_rate'])} "
        f"| {_interval(summary['intercepted'], n)} | {_pct(PAPER_INTERCEPTION_RATE)} "
        f"| {_interval(pi, PAPER_THROWS)} |",
        f"| catch rate | {_pct(summary['catch_rate'])} | {_interval(summary['caught'], n)} "
        f"| {_pct(PAPER_CATCH_RATE)} | {_interval(pc, PAPER_THROWS)} |",
    ])


def medians_table(summary: dict[str, Any]) -> str:
    """The medians of the summary (markdown)."""
    return "\n".join([
        "| median | value |",
        "| --- | --- |",
        f"| miss distance | {_num(summary.get('median_miss_distance_m'), 100, 'cm')} |",
        f"| abs catch-time error | "
        f"{_num(summary.get('median_abs_catch_time_error_s'), 1000, 'ms')} |",
        f"| catch-point error | {_num(summary.get('median_catch_point_error_m'), 1000, 'mm')} |",
    ])


def conditions_table(summary: dict[str, Any], results: list[dict[str, Any]]) -> str:
    """Which conditions ran (markdown): each field as the file set it, and as drawn.

    ``summary["conditions"]``: the file and its values (:mod:`sim_service.conditions`);
    each result's ``conditions``: the values its throw drew. A campaign from before the
    conditions were recorded says so.
    """
    cond = summary.get("conditions")
    if not isinstance(cond, dict):
        return "Not recorded (a campaign from before conditions were recorded)."
    drawn: dict[str, list[float]] = {}
    for r in results:
        for k, v in (r.get("conditions") or {}).items():
            drawn.setdefault(k, []).append(float(v))
    where = f"`{cond['file']}`" if cond.get("file") else "none (the standard campaign)"
    rows = [f"Conditions file: {where}.", "",
            "| field | set to | drawn over the throws (min .. max) |", "| --- | --- | --- |"]
    for k, v in (cond.get("values") or {}).items():
        got = drawn.get(k)
        span = "n/a" if not got else f"{min(got):.4g} .. {max(got):.4g}"
        shown = "the simulator's config" if v is None else json.dumps(v)
        rows.append(f"| `{k}` | {shown} | {span} |")
    return "\n".join(rows)


def throws_table(results: list[dict[str, Any]], limit: int = 50) -> str:
    """One row per throw (at most ``limit``), markdown."""
    rows = ["| throw | seed | outcome | miss [cm] | catch-point err [mm] | catch-time err [ms] "
            "| estimates | arrival (y, z) [m] |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results[:limit]:
        cpe, cte = r.get("catch_point_error_m"), r.get("catch_time_error_s")
        rows.append(
            f"| {r['throw_id']} | {r['seed']} | {r['outcome']} | {r['miss_distance_m'] * 100:.1f} "
            f"| {'n/a' if cpe is None else f'{cpe * 1000:.1f}'} "
            f"| {'n/a' if cte is None else f'{cte * 1000:+.1f}'} | {r['estimates']} "
            f"| ({r['arrival_point'][1]:+.2f}, {r['arrival_point'][2]:.2f}) |")
    if len(results) > limit:
        rows.append(f"\n({len(results) - limit} more in results.jsonl)")
    return "\n".join(rows)


def _count(summary: dict[str, Any], key: str) -> str:
    v = summary.get(key)
    return "not recorded" if v is None else str(v)


def _save(fig: Figure, path: Path) -> str:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return f"figures/{path.name}"


def write_report(out_dir: Path) -> Path:
    """Write ``report.md`` and ``figures/*.png`` into the campaign folder; returns report.md.

    Raises:
        ReportError: ``results.jsonl`` or ``summary.json`` is missing.
    """
    summary, results, traces = read_summary(out_dir), read_results(out_dir), load_traces(out_dir)
    figs = out_dir / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    md = [f"# Campaign report: {out_dir.name}", "",
          f"Profile `{summary.get('profile')}`, seeds {summary.get('seed')}.."
          f"{summary.get('seed', 0) + summary['throws'] - 1}, mode {summary.get('mode', '?')}, "
          f"wall time {summary.get('wall_s', 0.0):.0f} s.", "", "## Success", "",
          success_table(summary), "",
          "Paper: 80% interception and 50% catch over 50 throws (the hand's closing time "
          "limits catching).", "", "## Medians", "", medians_table(summary), "",
          f"Joint-limit violations: {summary.get('joint_limit_violations', 0)}.", "",
          "Early closes (the hand commanded closed before the ball had left the pitcher's "
          f"glove): {_count(summary, 'early_closes')} of {summary['throws']} throws; frames "
          f"never delivered: {_count(summary, 'frames_dropped')}.", "",
          "## Conditions", "", conditions_table(summary, results), "",
          "## Outcome map", "",
          f"![outcomes]({_save(fig_outcomes(results), figs / 'outcomes.png')})", ""]
    best = _pick_trace(traces)
    if best is None:
        md += ["## Estimates", "", "No traced throw with a valid estimate"
               f" ({len(traces)} trace(s) in traces/); figures of the estimates skipped.", ""]
    else:
        f3, f2 = fig_estimates(best)
        md += ["## Successive estimates (Fig. 4 style)", "",
               f"Throw {best.throw_id}: {len(best.estimates)} valid estimates, "
               f"{best.invalid_estimates} invalid updates.", "",
               f"![estimates 3D]({_save(f3, figs / 'estimates_3d.png')})", "",
               f"![estimates x-z, y-z]({_save(f2, figs / 'estimates_planes.png')})", "",
               f"![Fig. 4 panel]({_save(fig_fig4(best), figs / 'estimates_fig4.png')})", "",
               "## Catch-point error against time to arrival", "",
               f"![catch error]({_save(fig_catch_error(traces), figs / 'catch_error.png')})", ""]
    md += ["## Throws", "", throws_table(results), ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(md))
    return path


# ---------------------------------------------------------------------------------------------
# console


class ProgressBar:
    """A text progress bar on stderr, with the per-throw lines printed above it."""

    def __init__(self, total: int, stream: TextIO | None = None, width: int = 30) -> None:
        """Draw an empty bar for ``total`` throws."""
        self.total = total
        self.stream = stream or sys.stderr
        self.width = width
        self.done = 0
        self.counts = {"caught": 0, "intercepted": 0, "missed": 0, "aborted": 0}
        self._t0 = time.monotonic()
        self._tty = self.stream.isatty()
        self._draw()

    def render(self) -> str:
        """The bar as one line of text."""
        n = self.width * self.done // max(self.total, 1)
        elapsed = time.monotonic() - self._t0  # [s]
        eta = elapsed / self.done * (self.total - self.done) if self.done else 0.0  # [s]
        c = self.counts
        return (f"[{'#' * n}{'.' * (self.width - n)}] {self.done}/{self.total} "
                f"caught {c['caught']} intercepted {c['intercepted']} missed {c['missed']}"
                f" | {elapsed:.0f} s, eta {eta:.0f} s")

    def _draw(self) -> None:
        if self._tty:
            self.stream.write("\r\033[K" + self.render())
        else:
            self.stream.write(self.render() + "\n")
        self.stream.flush()

    def line(self, text: str) -> None:
        """Print one line above the bar."""
        self.stream.write(("\r\033[K" if self._tty else "") + text + "\n")

    def update(self, result: ThrowResult) -> None:
        """Count one finished throw and redraw."""
        self.done += 1
        self.counts[result.outcome] = self.counts.get(result.outcome, 0) + 1
        self._draw()

    def close(self) -> None:
        """End the bar's line."""
        if self._tty:
            self.stream.write("\n")
        self.stream.flush()
