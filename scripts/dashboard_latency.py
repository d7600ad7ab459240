"""The dashboard's live latency as Rerun's viewers show it (a developer's tool).

The system in lockstep, in process, throws ``--throws`` times while a viewer follows:

- ``--viewer web``: the web viewer served by the dashboard, in headless Chromium (the
  system's, SwiftShader) driven by Playwright, opened ``--open-after`` seconds after the
  first throw, or before it (and loaded) with ``--open-after -1``;
- ``--viewer native``: the spawned native viewer on the X display ``$DISPLAY`` (Xvfb with
  Mesa's Vulkan: docs/inspection.md), its window grabbed with Pillow.

``--stream live`` is the dashboard's live stream (:class:`ballcatch.dashboard.Dashboard`);
``--stream full`` is the stream before it had one: every row of the recording, one
entity per joint and series, chunks of a second, a gRPC server keeping 1 GiB. Every
``--every`` seconds a screenshot goes to ``OUT/shotNN_<s>.png``, and ``OUT/strip.png`` puts
their top bars (Rerun's "N s latency") beside their time cursors (the sim time shown),
to read. For the web viewer each shot's line also gives its frames a second since the last
shot and its time cursor (read from the viewer's state) against the system's clock: how long
ago the system was at the sim time shown. ``--module FILE`` measures another version's
``ballcatch/dashboard.py`` (``git show COMMIT:ballcatch/dashboard.py > FILE``: a before and
after); ``--views``, ``--plot-window``, ``--flush``, ``--hz`` and ``--image-hz`` change the
live blueprint and stream for experiments (docs/benchmarks.md, "The live dashboard"). Usage::

    PYTHONPATH=. MUJOCO_GL=egl .venv/bin/python scripts/dashboard_latency.py --viewer web
        --stream live --throws 12 --open-after -1 --every 4 --out runs/dash_live
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import rerun as rr
from PIL import Image, ImageGrab

import ballcatch.dashboard as d
import ballcatch.dashboard as viewer_api  # the viewer's state, read the same way for any --module
from ballcatch.inprocess import InProcessBus
from ballcatch.workers import build_handlers
from schemas.keys import Keys
from services.netutil import free_port
from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.throws import ThrowGenerator

CHROMIUM_ARGS, FPS_JS = d.WEB_VIEWER_CHROMIUM_ARGS, d.VIEWER_FPS_JS
FRAMES_JS = """window.__frames = 0;
    (function f() { window.__frames++; requestAnimationFrame(f); })();"""
"""Counts the page's frames (``window.__frames``): read at each screenshot."""
READY_JS = "() => !!document.querySelector('#the_canvas_id.visible')"
"""Whether the viewer's canvas is up (the page draws freely while it loads too)."""
VIEWS = ("world", "camera", "image", "catch", "joints", "events")


def experiment_blueprint(views: list[str], plot_window_s: float | None) -> Any:
    """The live blueprint with only ``views``; plots showing the last ``plot_window_s``."""
    import rerun.blueprint as rrb

    rng = None if plot_window_s is None else rrb.VisibleTimeRange(
        "sim_time", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-plot_window_s),
        end=rrb.TimeRangeBoundary.cursor_relative())
    top = [v for k, v in (("world", rrb.Spatial3DView(name="world", origin="world")),
                          ("camera", rrb.Spatial2DView(name="palm camera", origin="camera")))
           if k in views]
    bottom: list[Any] = [rrb.TimeSeriesView(name=name, origin=origin, time_ranges=rng)
                         for k, name, origin in (("image", "image error [px]", "plots/image"),
                                                 ("catch", "catch point [m]", "plots/catch"),
                                                 ("joints", "joints [m, rad]", "plots/joint_q"))
                         if k in views]
    if "events" in views:
        bottom.append(rrb.TextLogView(name="events", origin="events"))
    rows = [rrb.Horizontal(*r) for r in (top, bottom) if r]
    return rrb.Blueprint(rrb.Vertical(*rows), rrb.TimePanel(state="collapsed",
                                                             timeline="sim_time"),
                         collapse_panels=True)


def full_stream(keys: Keys, spawn: bool, grpc_port: int) -> tuple[d.DashboardRecorder, str]:
    """The dashboard's one stream as it was: everything, to the viewer (recorder, gRPC url)."""
    rec = rr.RecordingStream("ballcatch", batcher_config=d.BATCHING)
    if spawn:
        rec.spawn(connect=False, port=grpc_port)
        url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        rec.set_sinks(rr.GrpcSink(url))
    else:
        url = rec.serve_grpc(grpc_port=grpc_port)
    rec.send_blueprint(d.blueprint())
    return d.DashboardRecorder(keys, rec), url


def strip(out: Path) -> None:
    """``strip.png``: each shot's top bar (left half) beside its time cursor (right half)."""
    shots = sorted(out.glob("shot*.png"))
    if not shots:
        return
    w, h = Image.open(shots[0]).size
    img = Image.new("RGB", (w, 34 * len(shots)), "white")
    for i, f in enumerate(shots):
        im = Image.open(f).convert("RGB")
        img.paste(im.crop((0, 0, w // 2, 34)), (0, 34 * i))
        img.paste(im.crop((w // 2, h - 34, w, h)), (w // 2, 34 * i))
    img.save(out / "strip.png")


def main(argv: list[str] | None = None) -> int:
    """Run the throws, watch, write the shots."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--viewer", choices=("web", "native"), default="web")
    p.add_argument("--stream", choices=("live", "full"), default="live")
    p.add_argument("--throws", type=int, default=8)
    p.add_argument("--open-after", type=float, default=-1.0,
                   help="web: open the page this long after the first throw (-1: before)")
    p.add_argument("--every", type=float, default=1.0, help="seconds between screenshots")
    p.add_argument("--size", default="1280x720", help="the page's or window's size")
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--views", default=None,
                   help=f"experiment: only these live views, of {','.join(VIEWS)}")
    p.add_argument("--plot-window", type=float, default=None,
                   help="experiment: the plots show the last this many seconds of sim time")
    p.add_argument("--flush", type=float, default=None,
                   help="experiment: the live stream's flush period [s]")
    p.add_argument("--hz", type=float, default=None, help="experiment: live rows a second")
    p.add_argument("--image-hz", type=float, default=None,
                   help="experiment: live images a second")
    p.add_argument("--module", type=Path, default=None,
                   help="measure this file's dashboard instead of ballcatch.dashboard (e.g. "
                        "an earlier commit's, from git show, for a before and after)")
    ns = p.parse_args(argv)
    global d
    if ns.module is not None:
        import importlib.util

        spec = importlib.util.spec_from_file_location("dashboard_measured", ns.module)
        assert spec is not None and spec.loader is not None
        d = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = d  # its dataclasses look their module up
        spec.loader.exec_module(d)
        print(f"the dashboard of {ns.module}", flush=True)
    if ns.flush is not None:
        d.LIVE_FLUSH_S = ns.flush
    rate = d.LiveRate(hz=ns.hz or d.LIVE_HZ, image_hz=ns.image_hz or d.LIVE_IMAGE_HZ)
    if ns.views is not None or ns.plot_window is not None:
        views = ns.views.split(",") if ns.views else list(VIEWS)
        bp = experiment_blueprint(views, ns.plot_window)
        d.blueprint = lambda live=False: bp  # type: ignore[assignment]
    ns.out.mkdir(parents=True, exist_ok=True)
    width, height = (int(v) for v in ns.size.split("x"))
    keys = Keys("smartsix")
    native = ns.viewer == "native"
    if native:  # the viewer is found beside this interpreter
        os.environ["PATH"] = str(Path(sys.executable).parent) + os.pathsep + os.environ["PATH"]
    grpc_port, web_port = (9876 if native else free_port()), free_port()
    sink: Any
    if ns.stream == "full":
        sink, url = full_stream(keys, native, grpc_port)
        if not native:
            rr.serve_web_viewer(web_port=web_port, connect_to=url, open_browser=False)
    else:
        sink = d.Dashboard(keys, spawn=native, serve=not native, grpc_port=grpc_port,
                           web_port=web_port, live_rate=rate)
        url = sink.url.split("url=", 1)[1] if sink.url else ""
    wanted = {s.key for s in d.subscriptions(keys)}
    bus = InProcessBus(SimDriver(SimConfig(), keys, WorldConfig()), build_handlers(keys, "best"))
    done = threading.Event()
    t0 = [time.time()]
    clock: list[tuple[float, float]] = []  # (wall s since t0, the system's sim time s)
    recorder = sink.recorders[-1] if isinstance(sink, d.Dashboard) else sink

    def tap(k: str, m: Any, b: Any) -> None:
        if k in wanted:
            sink.on_message(k, m, b)
            sim = recorder._run_base + recorder._last_stamp
            if not clock or sim > clock[-1][1] + 0.02:
                clock.append((time.time() - t0[0], sim))

    bus.taps.append(tap)

    def throws() -> None:
        gen = ThrowGenerator(world=WorldConfig())
        for i in range(ns.throws):
            start = time.time() - t0[0]
            bus.run_episode(gen.sample(100 + i))
            print(f"throw {i}: {start:.1f}-{time.time() - t0[0]:.1f} s", flush=True)
        done.set()

    def watch(shot: Any, frames: Any = None, state: Any = None) -> None:
        k = after = 0
        last = (time.monotonic(), frames() if frames else 0)
        while after < 4 and k < 60:
            time.sleep(ns.every)
            t = time.time() - t0[0]
            shot(ns.out / f"shot{k:02d}_{t:05.1f}s.png")
            fps = ""
            if frames is not None:
                now = (time.monotonic(), frames())
                fps = f", {(now[1] - last[1]) / (now[0] - last[0]):.1f} frames/s"
                last = now
            seen = ""
            shown = state() if state is not None else None
            read, sim = time.time() - t0[0], recorder._run_base + recorder._last_stamp
            if shown is not None:  # the viewer's time cursor, and how old that moment is
                then = next((w for w, s in clock if s >= shown), read)
                seen = f", viewer at sim {shown:.2f} s, the system's {read - then:.1f} s ago"
            print(f"shot {k} at {t:.1f} s (taken by {time.time() - t0[0]:.1f} s{fps}), "
                  f"system at sim {sim:.2f} s{seen}", flush=True)
            k, after = k + 1, after + done.is_set()

    print(f"load before: {Path('/proc/loadavg').read_text().strip()}", flush=True)
    if native:
        time.sleep(20.0)  # the viewer starts
        subprocess.run(["xdotool", "search", "--name", "Rerun", "windowmove", "0", "0",
                        "windowsize", str(width), str(height)], check=False)
        time.sleep(3.0)
        t0[0] = time.time()
        threading.Thread(target=throws, daemon=True).start()
        display = os.environ.get("DISPLAY", ":0")
        watch(lambda f: ImageGrab.grab(xdisplay=display).crop((0, 0, width, height)).save(f))
    else:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=ns.chromium, headless=True,
                                         args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.add_init_script(FRAMES_JS)
            if ns.open_after >= 0:
                threading.Thread(target=throws, daemon=True).start()
                time.sleep(ns.open_after)
            page.goto(f"http://127.0.0.1:{web_port}/?url={url}")
            print(f"page opened at {time.time() - t0[0]:.1f} s", flush=True)
            if ns.open_after < 0:  # the viewer loads, then the system throws
                end = time.monotonic() + 300.0
                while time.monotonic() < end and not (page.evaluate(READY_JS)
                                                       and page.evaluate(FPS_JS) > 10):
                    pass
                print(f"viewer ready at {time.time() - t0[0]:.1f} s", flush=True)
                t0[0] = time.time()
                threading.Thread(target=throws, daemon=True).start()
            def shown() -> float | None:
                page.evaluate(viewer_api.VIEWER_CAPTURE_JS)  # until the viewer has started
                raw = page.evaluate(viewer_api.VIEWER_STATE_JS)
                return viewer_api.shown_sim_time(bytes(raw)) if raw is not None else None

            watch(lambda f: page.screenshot(path=str(f)),
                  lambda: page.evaluate("window.__frames"), shown)
            browser.close()
    if isinstance(sink, d.Dashboard):
        sink.close()
    print(f"load after: {Path('/proc/loadavg').read_text().strip()}", flush=True)
    (ns.out / "clock.json").write_text(json.dumps(clock))  # (wall s, the system's sim s)
    strip(ns.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
