"""``ballcatch bench vision``: the detector on MuJoCo-rendered frames of the real world.

Frames come from the simulator's palm camera at the home pose (500x375, sensor noise on,
the cluttered scene with orange-ish distractors and the pitcher's green glove in view): the
ball is placed at 1-7 m across the image, the scene lighting scaled by 0.6-1.4 (+-40 %).
Labels are the pinhole projection of the ball's centre. Frames where the ball is only partly
in view or hidden behind part of the scene (checked by ray casts to its rim) are not used;
frames with no ball at all (label None) measure false detections. Speed and
accuracy come from :func:`ballcatch.bench.vision_core.bench_vision`, which also times a plain
OpenCV HSV threshold + contours baseline on the same frames. Frame-to-measurement latency
is measured through Zenoh: frames published by one session, processed by the vision
handler on another, measurements received back.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from typing import Any

import numpy as np

from ballcatch.bench.vision_core import LabelledFrame
from ballcatch.bench.vision_core import bench_vision as bench_frames
from services.world import WorldConfig


def mujoco_frames(n: int = 300, seed: int = 0, n_empty: int = 1000,
                  sim: Any = None) -> list[LabelledFrame]:
    """Labelled frames rendered by MuJoCo (see the module docstring); ``sim``: a SimConfig."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim_service.config import SimConfig
    from sim_service.core import SimCore

    cfg = sim or SimConfig()
    core = SimCore(cfg, world=WorldConfig())
    core.reset()
    cam = cfg.camera
    rng = np.random.default_rng(seed)
    r_wc, c_w = core.camera_pose()
    out: list[LabelledFrame] = []
    for _ in range(n_empty):  # no ball in view: only distractors, glove and clutter
        core.place_ball(c_w - 2.0 * r_wc[:, 2])
        out.append(LabelledFrame(core.render_window(None, float(rng.uniform(0.6, 1.4))), None))
    while len(out) < n + n_empty:
        light = float(rng.uniform(0.6, 1.4))
        depth = float(rng.uniform(1.0, 7.0))  # [m] along the optical axis
        u = float(rng.uniform(-10.0, cam.width + 10.0))
        v = float(rng.uniform(-10.0, cam.height + 10.0))
        p_c = np.array([(u - cam.cx) / cam.fx * depth, (v - cam.cy) / cam.fy * depth, depth])
        core.place_ball(c_w + r_wc @ p_c)
        r_px = cam.fx * WorldConfig().ball.radius_m / depth
        inside = r_px + 1 <= u <= cam.width - 1 - r_px and r_px + 1 <= v <= cam.height - 1 - r_px
        p_w = c_w + r_wc @ p_c
        if not inside or not fully_visible(core, c_w, r_wc, p_w, WorldConfig().ball.radius_m):
            continue  # partly in view or hidden behind the scene: neither hit nor false alarm
        img = core.render_window(None, light)
        out.append(LabelledFrame(img, (u, v), r_px))
    core.close()
    return out


def fully_visible(core: Any, c_w: np.ndarray, r_wc: np.ndarray, p_w: np.ndarray,
                  radius: float) -> bool:
    """True when rays from the camera to the ball's centre and rim all hit the ball first."""
    import mujoco

    m, d = core.model, core.data
    ball = m.geom("ball_geom").id
    start = c_w + 0.03 * r_wc[:, 2]  # just in front of the palm
    axis = (p_w - start) / np.linalg.norm(p_w - start)
    e1 = np.cross(axis, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    targets = [p_w] + [p_w + 0.9 * radius * (np.cos(a) * e1 + np.sin(a) * e2)
                       for a in np.linspace(0.0, 2 * np.pi, 8, endpoint=False)]
    gid = np.zeros(1, dtype=np.int32)
    for tgt in targets:
        vec = tgt - start
        mujoco.mj_ray(m, d, start, vec / np.linalg.norm(vec), None, 1, -1, gid)
        if int(gid[0]) != ball:
            return False
    return True


def zenoh_latency(frames: list[LabelledFrame], n: int = 200) -> dict[str, float]:
    """Frame published -> measurement received, through a router on loopback [ms]."""
    import zenoh

    from schemas.camera import CameraFrameHeader, Roi
    from schemas.keys import Keys
    from schemas.vision import BallMeasurement
    from services.handler import Sub
    from services.netutil import free_port
    from services.node import ZenohNode
    from services.process import run_event_loop
    from services.zenoh_config import ZenohArgs, build_config
    from vision_service.config import VisionConfig
    from vision_service.handler import VisionHandler

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(build_config(ZenohArgs(mode="router", listen=(endpoint,))))
    keys = Keys("bench")
    args = ZenohArgs(mode="client", connect=(endpoint,))
    log = logging.getLogger("bench")
    # the frames come from the simulated camera: its node is "sim" (a source vision accepts)
    cam, vis = ZenohNode("sim", args, keys, log), ZenohNode("vision", args, keys, log)
    stop = threading.Event()
    handler = VisionHandler(VisionConfig(), keys, world=WorldConfig())
    th = threading.Thread(target=run_event_loop, args=(vis, handler, stop, time.time),
                          daemon=True)
    th.start()
    inbox = cam.subscribe(Sub(keys.ball, BallMeasurement))
    sent: dict[int, float] = {}
    lat: list[float] = []
    try:
        time.sleep(1.0)  # discovery
        for i in range(n):
            f = frames[i % len(frames)]
            img = np.ascontiguousarray(f.image)
            sent[i] = time.perf_counter()
            cam.emitter.emit(keys.camera_frame, CameraFrameHeader, payload=img.tobytes(),
                             stamp=1.0 + i / 112.0, frame_number=i, full_width=img.shape[1],
                             full_height=img.shape[0],
                             roi=Roi(x0=0, y0=0, w=img.shape[1], h=img.shape[0]))
            deadline = time.perf_counter() + 1.0
            while time.perf_counter() < deadline:
                if cam.wait_any(0.05):
                    for _, m, _ in cam.drain():
                        if isinstance(m, BallMeasurement) and m.frame_number in sent:
                            lat.append((time.perf_counter() - sent[m.frame_number]) * 1e3)
                    break
            time.sleep(1 / 112.0)
    finally:
        stop.set()
        th.join(timeout=2)
        cam.close()
        vis.close()
        router.close()
    arr = np.asarray(lat[10:] or lat)
    return {"latency_ms_p50": float(np.percentile(arr, 50)),
            "latency_ms_p99": float(np.percentile(arr, 99)), "latency_samples": len(lat),
            "received": inbox.received}


def bench_vision(n: int = 0, n_throws: int = 100, workers: int = 1,
                 sim: Any = None) -> dict[str, Any]:
    """All figures of ``ballcatch bench vision`` (keys fixed by the issue).

    Args:
        n: labelled frames with a ball (0: 300).
        n_throws: simulated throws for the held / thrown figures (:func:`release_delays`),
            once with the standard release phase, once (``release_jitter_*``) at random
            phases.
        workers: processes for those throws (after the timings, which run alone).
        sim: the simulator's config (a SimConfig; None: the default), e.g. another camera.
    """
    from ballcatch.bench.vision_core import accuracy

    frames = mujoco_frames(n or 300, sim=sim)
    with_ball = [f for f in frames if f.centre is not None]
    out: dict[str, Any] = dict(bench_frames(with_ball))  # speed on frames with a ball
    out.update(accuracy(frames))  # detections and false alarms over all frames
    out.update(zenoh_latency(frames))
    out.update(release_figures(n_throws, workers=workers, sim=sim))
    out["frames"] = len(frames)
    out["source"] = "MuJoCo-rendered frames, home pose, ball 1-7 m, lighting 0.6-1.4"
    return out


def release_figures(n_throws: int = 100, first_seed: int = 0,
                    workers: int = 1, sim: Any = None) -> dict[str, float]:
    """The held / thrown figures (``ballcatch bench release``) on seeds ``first_seed`` ....

    :func:`release_delays` at the standard release phase (``release_*`` keys) and at random
    phases (``release_jitter_*``), each over ``workers`` processes.
    """
    out = release_delays(n_throws, first_seed=first_seed, workers=workers, sim=sim)
    jitter = release_delays(n_throws, phase_jitter=True, first_seed=first_seed,
                            workers=workers, sim=sim)
    out.update({k.replace("release_", "release_jitter_", 1): v for k, v in jitter.items()})
    out["release_first_seed"] = first_seed
    return out


def release_delays(n_throws: int = 100, cfg: Any = None, phase_jitter: bool = False,
                   first_seed: int = 0, workers: int = 1, sim: Any = None) -> dict[str, float]:
    """How many frames after the real release the pitcher tracker declares the throw.

    Each seeded standard throw (seeds ``first_seed`` ...) is simulated with the robot still
    at home, frames through the vision handler (ROI tracking included); the delay is
    (exposure of the deciding frame - true release time) in frame periods, the release error
    (published release time - true release time) likewise. The standard wind-up (0.4 s)
    puts every release 0.2 frame periods before an exposure; ``phase_jitter`` adds a seeded
    uniform 0-1 frame period to each wind-up, so releases fall anywhere between exposures.
    A throw's figures depend on its seed alone: ``workers`` processes (each its own
    simulator, seeds dealt out in turn) give the figures of one. ``cfg``: the vision's
    config, ``sim``: the simulator's (None: the defaults).
    """
    seeds = list(range(first_seed, first_seed + n_throws))
    if workers <= 1 or n_throws < 2:
        per_seed = _release_runs(seeds, cfg, phase_jitter, sim)
    else:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no GL context forked
        parts = [seeds[i::workers] for i in range(workers)]
        with ctx.Pool(workers) as pool:
            runs = pool.starmap(_release_runs, [(p, cfg, phase_jitter, sim) for p in parts])
        by_seed = {s: r for part, run in zip(parts, runs, strict=True)
                   for s, r in zip(part, run, strict=True)}
        per_seed = [by_seed[s] for s in seeds]
    delays = [d for d, _ in per_seed]
    errors = [e for d, e in per_seed if e is not None and math.isfinite(d)]
    early = sum(int(d < 0) for d in delays)
    arr = np.asarray(delays)
    err = np.abs(np.asarray(errors)) if errors else np.asarray([np.nan])
    return {"release_throws": n_throws,
            "release_delay_frames_p50": float(np.percentile(arr, 50)),
            "release_delay_frames_p95": float(np.percentile(arr, 95)),
            "release_within_2_frames_rate": float(np.mean((arr >= 0) & (arr <= 2.0))),
            "release_within_3_frames_rate": float(np.mean((arr >= 0) & (arr <= 3.0))),
            "release_early": early,
            "release_time_err_frames_p50": float(np.percentile(err, 50)),
            "release_time_err_frames_p95": float(np.percentile(err, 95))}


def _release_runs(seeds: list[int], cfg: Any, phase_jitter: bool, sim: Any = None
                  ) -> list[tuple[float, float | None]]:
    """(delay, release error) in frame periods of each seed's throw (:func:`release_delays`).

    The delay is inf when the tracker never declared the throw; the error None when the
    decision published no release time.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    from ballcatch.inprocess import InProcessBus
    from schemas.keys import Keys
    from schemas.vision import PitcherHandState
    from sim_service.config import SimConfig
    from sim_service.driver import SimDriver
    from sim_service.throws import ThrowGenerator
    from vision_service.config import VisionConfig
    from vision_service.handler import VisionHandler

    keys = Keys("bench")
    driver = SimDriver(sim or SimConfig(), keys, WorldConfig())
    gen = ThrowGenerator(world=WorldConfig())
    period = 1.0 / driver.cfg.camera.fps
    out: list[tuple[float, float | None]] = []
    for seed in seeds:
        decided: list[tuple[float, float | None]] = []

        def tap(key: str, msg: object, payload: bytes | None,
                got: list[tuple[float, float | None]] = decided) -> None:
            if isinstance(msg, PitcherHandState) and msg.state == "thrown" and not got:
                got.append((msg.stamp, msg.release_time))

        bus = InProcessBus(driver, [VisionHandler(cfg or VisionConfig(), keys,
                                                  world=WorldConfig())])
        bus.taps.append(tap)
        spec = gen.sample(seed)
        if phase_jitter:
            jitter = float(np.random.default_rng([seed, 7]).uniform(0.0, period))
            spec = spec.model_copy(update={"windup_s": spec.windup_s + jitter})
        driver.begin(spec)
        bus.handlers[0].reset(driver.episode)
        while driver.core.time < spec.windup_s + 0.15:  # release + 0.15 s
            driver.publish(bus.emitters["sim"])
            for i in range(1, 2):
                bus.deliver(i)
            bus.handlers[0].on_tick(driver.step, driver.core.time, 0, bus.emitters["vision"])
            bus.deliver(0)
            driver.advance()
        release = driver.core.truth().release_time
        if not decided or release is None:
            out.append((float("inf"), None))
            continue
        err = None if decided[0][1] is None else (decided[0][1] - release) / period
        out.append(((decided[0][0] - release) / period, err))
    driver.core.close()
    return out
