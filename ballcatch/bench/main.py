"""Benchmarks: each prints figures as JSON (``ballcatch bench WHAT --json``).

Figures are medians and high percentiles of many samples measured in one run; ratios are
between quantities measured side by side in that same run (the machines are shared).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np

from services.world import WorldConfig


def _pct(xs: list[float] | np.ndarray, p: float) -> float:
    return float(np.percentile(np.asarray(xs, dtype=float), p))


# ------------------------------------------------------------------------ transport
def _transport_peer(endpoint: str, n: int) -> None:
    """Subscriber side (a separate process): records receive - send times, prints JSON."""
    import threading

    import zenoh

    from schemas.robot import JointState
    from services.codec import decode
    from services.zenoh_config import ZenohArgs, build_config

    typed: list[float] = []
    raw: list[float] = []
    done = threading.Event()

    def on_typed(s: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        msg = decode(JointState, s.payload.to_bytes())
        typed.append((now - int(msg.stamp * 1e9)) / 1e3)

    def on_raw(s: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        raw.append((now - int.from_bytes(s.payload.to_bytes()[:8], "little")) / 1e3)
        if len(raw) >= n:
            done.set()

    conf = build_config(ZenohArgs(mode="peer", listen=(endpoint,)))
    with zenoh.open(conf) as s:
        s.declare_subscriber("bench/typed", on_typed)
        s.declare_subscriber("bench/raw", on_raw)
        tok = s.liveliness().declare_token("bench/ready")
        done.wait(120)
        time.sleep(0.2)
        tok.undeclare()
    print(json.dumps({"typed": typed, "raw": raw}))


def bench_transport(n: int = 2000) -> dict[str, Any]:
    """One-way latency of typed messages and of raw bytes between two processes."""
    import zenoh

    from schemas.robot import JointState
    from services.codec import encode
    from services.netutil import free_port
    from services.qos import CONTROL
    from services.zenoh_config import ZenohArgs, build_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer = subprocess.Popen(
        [sys.executable, "-c", f"from ballcatch.bench.main import _transport_peer; "
         f"_transport_peer({endpoint!r}, {n})"],
        stdout=subprocess.PIPE, env={**os.environ, "PYTHONPATH": os.getcwd()},
    )
    conf = build_config(ZenohArgs(mode="peer", connect=(endpoint,)))
    q = tuple(float(i) * 0.1 for i in range(7))
    with zenoh.open(conf) as s:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if any(r.ok is not None for r in s.liveliness().get("bench/ready", timeout=0.5)):
                break
            time.sleep(0.1)
        pt, pr = (s.declare_publisher(k, congestion_control=CONTROL.congestion,
                                      priority=CONTROL.priority, express=CONTROL.express)
                  for k in ("bench/typed", "bench/raw"))
        time.sleep(0.5)
        for i in range(n):  # alternate so both see the same load
            msg = JointState(stamp=time.monotonic_ns() / 1e9, seq=i, source="bench", step=i,
                             q=q, qd=q)
            pt.put(encode(msg))
            time.sleep(0.0005)
            pr.put(time.monotonic_ns().to_bytes(8, "little") + bytes(200))
            time.sleep(0.0015)
    out, _ = peer.communicate(timeout=60)
    data = json.loads(out)
    typed, raw = data["typed"][50:], data["raw"][50:]  # drop the warm-up
    res = {
        "samples": len(typed),
        "typed_p50_us": _pct(typed, 50), "typed_p99_us": _pct(typed, 99),
        "raw_p50_us": _pct(raw, 50), "raw_p99_us": _pct(raw, 99),
    }
    res["ratio_p50"] = res["typed_p50_us"] / res["raw_p50_us"]
    return res


# ----------------------------------------------------------------------------- sim
def bench_sim(n: int = 2000, sim: Any = None) -> dict[str, Any]:
    """Physics steps per second of SimCore and render time per frame (full and 150x150).

    ``sim``: the simulator's config (a SimConfig; None: the default); the earlier and the
    plain camera are that config with their camera fields.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim_service.config import SimConfig
    from sim_service.core import SimCore
    from sim_service.throws import ThrowGenerator

    base: SimConfig = sim or SimConfig()

    def camera(**fields: int) -> SimConfig:
        return base.model_copy(update={"camera": base.camera.model_copy(update=fields)})

    def throwing(cfg: SimConfig) -> SimCore:
        """A simulator in the middle of throw 1 (pitcher, ball and glove in the scene)."""
        core = SimCore(cfg, world=WorldConfig())
        core.reset()
        core.start_throw(ThrowGenerator(world=WorldConfig()).sample(1))
        return core

    core = throwing(base)
    q, _ = core.joint_state()
    qd = np.zeros(7)
    t0 = time.perf_counter()
    steps = 0
    while steps < n:
        core.step(q, qd, False)
        steps += 1
    dt = time.perf_counter() - t0
    full, roi = _render_times(core)
    full_n, roi_n = _render_times(core, noise=True)  # as published: with the sensor noise
    # the earlier camera: 2 x 2 supersampled windows with 4x MSAA, no detail pass
    earlier = throwing(camera(supersample=2, msaa=4))
    full_e, roi_e = _render_times(earlier)
    earlier.close()
    plain = throwing(camera(detail_supersample=1, detail_msaa=0))  # one sample a pixel
    full_1, roi_1 = _render_times(plain)
    plain.close()
    c = core.cfg.camera
    from sim_service.camera import rasterizer_threads

    return {
        "control_steps_per_s": steps / dt,
        "steps_per_s": steps * core.cfg.substeps / dt,
        "note": "steps_per_s counts physics substeps (0.5 ms); control_steps_per_s counts "
                "2 ms control steps including rendering of the frames due (112 fps); "
                f"renders with the default camera (supersample {c.supersample}, msaa {c.msaa}, "
                f"detail pass {c.detail_supersample}x{c.detail_supersample} with msaa "
                f"{c.detail_msaa}), *_earlier with the earlier one (supersample 2, msaa 4 "
                "everywhere), *_plain with one sample a pixel (no detail pass); each figure "
                "from 100 renders of one throw's scene, without the sensor noise (*_noisy: "
                "with it, as the simulator publishes them); render_threads: Mesa llvmpipe's "
                f"rasterizer threads in this process (camera.render_threads {c.render_threads}"
                ", 0: the rendering thread rasterizes)",
        "render_threads": rasterizer_threads(),
        "render_full_ms_p50": _pct(full, 50), "render_full_ms_p99": _pct(full, 99),
        "render_roi_ms_p50": _pct(roi, 50), "render_roi_ms_p99": _pct(roi, 99),
        "render_full_noisy_ms_p50": _pct(full_n, 50), "render_roi_noisy_ms_p50": _pct(roi_n, 50),
        "render_full_ms_p50_earlier": _pct(full_e, 50),
        "render_roi_ms_p50_earlier": _pct(roi_e, 50),
        "render_full_ms_p50_plain": _pct(full_1, 50), "render_roi_ms_p50_plain": _pct(roi_1, 50),
        "roi_speedup_vs_earlier": _pct(roi_e, 50) / _pct(roi, 50),
        "full_speedup_vs_earlier": _pct(full_e, 50) / _pct(full, 50),
    }


def _render_times(core: Any, noise: bool = False) -> tuple[list[float], list[float]]:
    """[ms] 100 full-frame renders, then 100 renders of a 150x150 window, of ``core``.

    ``noise``: with the camera's sensor noise (the simulator's frames), else without.
    """
    full: list[float] = []
    roi: list[float] = []
    # one window size after the other, as in a throw (switching GL contexts every frame
    # would measure the switch, not the render)
    for window, out in ((None, full), ((175, 112, 150, 150), roi)):
        core.render_window(window, noise=noise)  # warm-up: creates the renderer
        for _ in range(100):
            t = time.perf_counter()
            core.render_window(window, noise=noise)
            out.append((time.perf_counter() - t) * 1e3)
    return full, roi


def _workers(ns: argparse.Namespace) -> int:
    """``--workers``, or the machine's cores when not given."""
    from ballcatch.workers import default_workers

    return int(ns.workers) if ns.workers is not None else default_workers()


def _sim_config(ns: argparse.Namespace) -> Any:
    """The simulator's config with ``--sim-set`` applied, or None when none is given."""
    sets = list(getattr(ns, "sim_set", None) or [])
    if not sets:
        return None
    from services.config_io import load_config
    from sim_service.config import SimConfig

    return load_config(SimConfig, None, sets)


def run(what: str, ns: argparse.Namespace) -> dict[str, Any]:
    """Dispatch ``ballcatch bench WHAT``."""
    n = int(ns.n)
    if what == "transport":
        return bench_transport(n or 2000)
    if what == "sim":
        return bench_sim(n or 2000, _sim_config(ns))
    if what == "vision":
        from ballcatch.bench.vision import bench_vision

        return bench_vision(n or 0, workers=_workers(ns), sim=_sim_config(ns))
    if what == "release":
        from ballcatch.bench.vision import release_figures

        return release_figures(n or 100, int(getattr(ns, "first_seed", 0)), _workers(ns),
                               sim=_sim_config(ns))
    if what == "estimator" and getattr(ns, "flights", None) is not None:
        from ballcatch.bench.real_flights import run_real_flight_bench

        return run_real_flight_bench(ns.flights)
    if what == "estimator":
        from ballcatch.bench.estimator import run_estimator_bench

        return run_estimator_bench(n_throws=n or 200, seed=0)
    if what == "loop":
        from ballcatch.bench.loop import bench_loop

        return bench_loop(ns.seconds)
    if what == "c4g":
        from ballcatch.bench.rt import bench_c4g

        return bench_c4g(ns.seconds)
    if what == "shutdown":
        from ballcatch.bench.shutdown import bench_shutdown

        return bench_shutdown(n or 3)
    if what == "realtime":
        from ballcatch.bench.realtime import bench_realtime

        return bench_realtime(ns.throws or n or 10, int(ns.seed), ns.time_scale, ns.profile,
                              _workers(ns), say=lambda m: print(m, file=sys.stderr,
                                                                flush=True))
    if what == "campaign":
        from ballcatch.bench.campaign import bench_campaign

        return bench_campaign(ns.throws or n or 20, _workers(ns), int(ns.first_seed or 1000))
    raise ValueError(what)
