"""``ballcatch endurance``: a long multi-process campaign watched for leaks and backlogs.

The services run as processes over Zenoh in lockstep (as ``ballcatch campaign`` without
``--in-process``). After every throw the monitor samples:

- each process's resident memory (``VmRSS`` of ``/proc/<pid>/status``; Linux);
- each service's message backlog: the ``queued`` counter of its health reports (messages
  received and not yet handled, over all its subscriptions), the largest seen since the
  previous throw;
- the throw's wall time (a backlog that grows shows as throws that get slower).

Memory growth is judged after a warm-up (allocator pools, JIT caches of MuJoCo's renderer
and of the Zenoh buffers fill during the first throws): the median RSS of the ``window``
throws after ``warmup`` against the median of the last ``window`` throws. Writes
``endurance.json`` (the summary) and ``endurance.jsonl`` (one sample per throw) beside the
campaign's own ``results.jsonl`` and ``summary.json``.
"""

from __future__ import annotations

import contextlib
import json
import statistics
import threading
import time
from pathlib import Path
from typing import Any

from schemas.errors import MessageError
from schemas.health import ServiceHealth
from schemas.throw import ThrowResult
from services.codec import decode


def rss_kib(pid: int) -> int | None:
    """Resident set size of process ``pid`` [KiB], or None when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (FileNotFoundError, PermissionError):
        return None
    return None


class EnduranceMonitor:
    """Samples memory, backlog and wall time of a multi-process campaign after each throw."""

    def __init__(self, out: Path) -> None:
        """Samples go to ``out/endurance.jsonl`` as they come."""
        self.out = out
        self.samples: list[dict[str, Any]] = []
        self._launch: Any = None
        self._sub: Any = None
        self._lock = threading.Lock()
        self._queued: dict[str, int] = {}  # service -> max queued since the last throw
        self._t_last = time.monotonic()
        self._file = open(out / "endurance.jsonl", "w")  # noqa: SIM115 - closed by close()

    def attach(self, launch: Any, session: Any) -> None:
        """Called by the campaign once the services are alive: watch their health."""
        from schemas.keys import Keys

        self._launch = launch
        self._sub = session.declare_subscriber(Keys("smartsix").health_all, self._on_health)
        self._t_last = time.monotonic()

    def _on_health(self, sample: Any) -> None:
        try:
            h = decode(ServiceHealth, sample.payload.to_bytes())
        except MessageError:
            return
        with self._lock:
            q = h.counters.get("queued", 0)
            self._queued[h.source] = max(self._queued.get(h.source, 0), q)

    def on_result(self, result: ThrowResult) -> None:
        """One throw ended: take a sample."""
        now = time.monotonic()
        rss = {}
        if self._launch is not None:
            for name, proc in self._launch.procs.items():
                kib = rss_kib(proc.pid)
                if kib is not None:
                    rss[name] = kib
        with self._lock:
            queued, self._queued = self._queued, {}
        s = {"throw": len(self.samples), "seed": result.seed, "outcome": result.outcome,
             "wall_s": now - self._t_last, "rss_kib": rss, "queued_max": queued}
        self._t_last = now
        self.samples.append(s)
        self._file.write(json.dumps(s) + "\n")
        self._file.flush()

    def close(self) -> None:
        """Stop watching; close the sample file."""
        if self._sub is not None:
            with contextlib.suppress(Exception):  # the session may be closed already
                self._sub.undeclare()
            self._sub = None
        self._file.close()

    def summary(self, warmup: int, window: int) -> dict[str, Any]:
        """Memory growth per process after warm-up, backlog, wall-time trend."""
        return summarise_samples(self.samples, warmup, window)


def summarise_samples(samples: list[dict[str, Any]], warmup: int, window: int
                      ) -> dict[str, Any]:
    """The endurance figures of per-throw ``samples`` (see the module docstring)."""
    n = len(samples)
    out: dict[str, Any] = {"throws": n, "warmup": warmup, "window": window}
    if n < warmup + 2 * window:
        out["error"] = f"{n} throws: need at least warmup + 2 x window = {warmup + 2 * window}"
        return out
    early = samples[warmup:warmup + window]
    late = samples[-window:]
    names = sorted({k for s in samples for k in s["rss_kib"]})
    mem: dict[str, dict[str, float]] = {}
    for name in names:
        a = [s["rss_kib"][name] for s in early if name in s["rss_kib"]]
        b = [s["rss_kib"][name] for s in late if name in s["rss_kib"]]
        if not a or not b:
            continue
        ma, mb = statistics.median(a), statistics.median(b)
        mem[name] = {"after_warmup_mib": ma / 1024.0, "end_mib": mb / 1024.0,
                     "growth_pct": 100.0 * (mb - ma) / ma,
                     "peak_mib": max(s["rss_kib"].get(name, 0) for s in samples) / 1024.0}
    total_a = sum(m["after_warmup_mib"] for m in mem.values())
    total_b = sum(m["end_mib"] for m in mem.values())
    out["memory"] = mem
    out["memory_total_growth_pct"] = 100.0 * (total_b - total_a) / total_a if total_a else None
    out["memory_max_growth_pct"] = max((m["growth_pct"] for m in mem.values()), default=None)
    services = sorted({k for s in samples for k in s["queued_max"]})
    out["queued_max"] = {
        name: {"early": max((s["queued_max"].get(name, 0) for s in early), default=0),
               "late": max((s["queued_max"].get(name, 0) for s in late), default=0),
               "all": max(s["queued_max"].get(name, 0) for s in samples)}
        for name in services}
    wa = statistics.median(s["wall_s"] for s in early)
    wb = statistics.median(s["wall_s"] for s in late)
    out["wall_s_median_early"] = wa
    out["wall_s_median_late"] = wb
    out["wall_ratio_late_early"] = wb / wa if wa > 0 else None
    outcomes: dict[str, int] = {}
    for s in samples:
        outcomes[s["outcome"]] = outcomes.get(s["outcome"], 0) + 1
    out["outcomes"] = outcomes
    return out


def run_endurance(throws: int, seed: int, out: Path, profile: str = "best",
                  warmup: int = 50, window: int = 25) -> dict[str, Any]:
    """The campaign of ``throws`` throws in one multi-process run, monitored.

    Returns the endurance summary (also written to ``out/endurance.json``); ``crashed``
    names the services that exited before the end (the campaign stops there).
    """
    from ballcatch.campaign import CampaignSpec, run_campaign

    out.mkdir(parents=True, exist_ok=True)
    mon = EnduranceMonitor(out)
    crashed: str | None = None
    t0 = time.monotonic()

    last_line: list[str] = [""]

    def progress(line: str) -> None:
        last_line[0] = line

    def on_result(result: ThrowResult) -> None:
        mon.on_result(result)
        n = len(mon.samples)
        if n % 10 == 0 or n <= 3:
            rss = sum(mon.samples[-1]["rss_kib"].values()) / 1024.0
            print(f"{last_line[0]}  rss total {rss:.0f} MiB", flush=True)

    try:
        campaign = run_campaign(CampaignSpec(throws, seed, out, profile, in_process=False),
                                progress=progress, on_result=on_result,
                                on_start=mon.attach)
    except RuntimeError as exc:  # a service exited: that is the finding
        crashed = str(exc)
        campaign = {}
    finally:
        mon.close()
    summary = mon.summary(warmup, window)
    summary["crashed"] = crashed
    summary["campaign"] = campaign
    summary["wall_s"] = time.monotonic() - t0
    (out / "endurance.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main_endurance(ns: Any) -> int:
    """CLI glue: run, print the summary as JSON; exit 1 on a crash or a failed bound."""
    s = run_endurance(ns.throws, ns.seed, Path(ns.out), ns.profile, ns.warmup, ns.window)
    print(json.dumps({k: v for k, v in s.items() if k != "campaign"}, indent=2))
    growth = s.get("memory_max_growth_pct")
    ok = s["crashed"] is None and "error" not in s and growth is not None \
        and growth <= ns.max_growth_pct
    within = growth is not None and growth <= ns.max_growth_pct
    print(f"endurance: {'OK' if ok else 'FAILED'} (crash: {s['crashed']}, "
          f"max memory growth {growth if growth is None else round(growth, 2)} % "
          f"{'<=' if within else '>'} {ns.max_growth_pct} % allowed)")
    return 0 if ok else 1
