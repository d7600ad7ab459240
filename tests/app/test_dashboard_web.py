"""The web viewer in a real browser: Chromium (the system's package), driven by Playwright.

The dashboard serves its live stream and the web viewer (``Dashboard(serve=True)``, as
``python -m ballcatch.dashboard --serve`` does); the live source is the system in lockstep,
in process (the handlers of every service and the simulator, ``InProcessBus``), throwing
while headless Chromium shows the viewer with software rendering (SwiftShader). The test
asserts behaviour, not speed: the viewer loads (a canvas filling the page, no panic in the
console), then the throws' data arrive and are drawn (the palm camera's view goes from
empty to the camera's image, and the page changes while the system throws), and the viewer
keeps up: its time cursor, read from the viewer's state, reaches the last throw within
:data:`KEEP_UP_S` of the system's stopping (a generous margin: 1.0 and 2.7 s here, counted
from before the test's last screenshot of the throws; the stream of commit 44ca6df, 13-28 s
behind in one run at load 5-7, got there 6-10 s after the stop, at the margin, and kept up
in runs at lower load: the test catches a viewer minutes behind, not one a few seconds
behind). Waits are generous: on this 2-core machine the viewer alone takes 15-45 s to start.

Skips where Chromium (``/usr/bin/chromium``, ``chromium`` on ``PATH`` or
``BALLCATCH_CHROMIUM``) or the ``playwright`` package (the ``dev`` extra) is missing.
``BALLCATCH_DASHBOARD_SHOT=FILE.png`` saves the last screenshot there (docs/img/
dashboard_web.png was made so).
"""

from __future__ import annotations

import io
import os
import shutil
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ballcatch.dashboard import VIEWER_CAPTURE_JS as CAPTURE_JS
from ballcatch.dashboard import VIEWER_FPS_JS as FPS_JS
from ballcatch.dashboard import VIEWER_STATE_JS as STATE_JS
from ballcatch.dashboard import WEB_VIEWER_CHROMIUM_ARGS as CHROMIUM_ARGS
from ballcatch.dashboard import Dashboard, shown_sim_time, subscriptions
from ballcatch.inprocess import InProcessBus
from ballcatch.workers import build_handlers
from schemas.keys import Keys
from services.netutil import free_port
from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.throws import ThrowGenerator

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

VIEWPORT = {"width": 1280, "height": 720}
MAX_THROWS = 6  # thrown at most while the viewer has not drawn two different images
KEEP_UP_S = 10.0
"""The viewer shows the last throw's data at most this long after the system stopped [s]."""


def chromium() -> str | None:
    """The system's Chromium, if any."""
    env = os.environ.get("BALLCATCH_CHROMIUM")
    if env:
        return env if Path(env).exists() else None
    for name in ("/usr/bin/chromium", "chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


def camera_view(png: bytes) -> np.ndarray:
    """The palm camera's view (top right quarter of the page), grey levels 0-255.

    Empty, it is the viewer's light background and "No data available"; with the camera's
    image, mostly the black outside the ROI.
    """
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    h, w = img.shape
    return img[int(0.1 * h):int(0.55 * h), int(0.55 * w):int(0.95 * w)]


def drawn(png: bytes, empty: np.ndarray) -> bool:
    """Whether the camera's view shows an image: far from the empty view."""
    return float(np.mean(np.abs(camera_view(png) - empty))) > 25.0


def wait_ready(page: Any, timeout_s: float) -> None:
    """Until the viewer has loaded: the page draws frames freely again."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if page.evaluate(FPS_JS) > 10:
            return
    raise AssertionError(f"the web viewer did not finish loading in {timeout_s:.0f} s")


@pytest.fixture()
def browser() -> Iterator[Any]:
    """Headless Chromium with software rendering, or a skip saying what is missing."""
    exe = chromium()
    if exe is None:
        pytest.skip("no Chromium: apt-get install chromium (scripts/bootstrap.sh does)")
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="playwright not installed (the dev extra)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def test_web_viewer_shows_the_live_system(browser: Any, tmp_path: Path) -> None:
    """The served web viewer loads in Chromium and draws the throws as they happen."""
    keys = Keys("smartsix")
    dash = Dashboard(keys, save=tmp_path / "all.rrd", serve=True, grpc_port=free_port(),
                     web_port=free_port())
    assert dash.url is not None
    wanted = {s.key for s in subscriptions(keys)}
    bus = InProcessBus(SimDriver(SimConfig(), keys, WorldConfig()), build_handlers(keys, "best"))
    bus.taps.append(lambda k, m, p: dash.on_message(k, m, p) if k in wanted else None)
    page = browser.new_page(viewport=VIEWPORT)
    console: list[str] = []
    page.on("console", lambda m: console.append(m.text))
    page.on("pageerror", lambda e: console.append(f"pageerror: {e}"))
    try:
        page.goto(dash.url.replace("localhost", "127.0.0.1"))
        wait_ready(page, 300.0)
        box = page.locator("canvas").first.bounding_box()
        assert box is not None and box["width"] >= 0.9 * VIEWPORT["width"], box
        empty = camera_view(page.screenshot())  # no data yet (the warm-up's grey image)
        page.evaluate(CAPTURE_JS)

        done, enough = threading.Event(), threading.Event()
        stopped = [0.0]

        def throws() -> None:
            # two throws, and more while the viewer (behind on a loaded machine) has not
            # yet drawn two different images of them: live data keeps coming meanwhile
            gen = ThrowGenerator(world=WorldConfig())
            for i, seed in enumerate(range(7, 7 + MAX_THROWS)):
                if i >= 2 and enough.is_set():
                    break
                bus.run_episode(gen.sample(seed))
            stopped[0] = time.monotonic()
            done.set()

        threading.Thread(target=throws, daemon=True).start()
        shots: list[bytes] = []
        end = time.monotonic() + 400.0
        while time.monotonic() < end:  # live data drawn while the system throws
            time.sleep(2.0)
            shots.append(page.screenshot())
            if len({camera_view(s).tobytes() for s in shots if drawn(s, empty)}) >= 2:
                enough.set()
            if done.is_set() and drawn(shots[-1], empty):
                break
        enough.set()
        assert done.wait(120.0), "the throws did not finish"
        last_throw = dash.recorders[-1]._run_base  # the sim time the last throw began at
        shown: float | None = None
        while time.monotonic() < stopped[0] + 3 * KEEP_UP_S:  # the viewer catches up
            raw = page.evaluate(STATE_JS)
            assert raw is not None, "no viewer handle to read the viewer's state from"
            shown = shown_sim_time(bytes(raw))
            assert shown is not None, "the viewer's state has no sim_time cursor"
            if shown >= last_throw:
                break
            time.sleep(0.5)
        caught_up = time.monotonic() - stopped[0]
        print(f"the viewer showed the last throw (sim {last_throw:.2f} s) "
              f"{caught_up:.1f} s after the system stopped")
        time.sleep(2.0)  # the last chunk drawn
        shots.append(page.screenshot())
    finally:
        page.close()
        dash.close()
    shot = os.environ.get("BALLCATCH_DASHBOARD_SHOT")
    if shot:
        Path(shot).write_bytes(shots[-1])
    panics = [c for c in console if "panicked" in c or c.startswith("pageerror")]
    assert not panics, panics[:3]
    assert drawn(shots[-1], empty), "the camera's image was never drawn"
    views = {camera_view(s).tobytes() for s in shots if drawn(s, empty)}
    assert len(views) >= 2, "the camera's image did not change: no live data"
    assert (tmp_path / "all.rrd").stat().st_size > 100_000  # the recording has everything
    assert shown is not None and shown >= last_throw, (
        f"the viewer was still at sim time {shown} s {caught_up:.0f} s after the system "
        f"stopped, the last throw began at {last_throw:.2f} s")
    assert caught_up <= KEEP_UP_S, f"the viewer showed the last throw {caught_up:.1f} s late"
