"""``python -m vision_service``: the vision service.

``--camera sim`` (default): frames from the simulator over Zenoh. ``--camera device:N`` or
``--camera file:PATH``: a local camera or recording read by a :class:`CameraPump` in this
process; its exposure times are put in the control PC's time base with the offset measured
against ``--time-server`` (an NTP-style exchange; ``--clock-offset`` adds a known offset,
e.g. to test the estimate).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time

from schemas.camera import RoiRequest
from schemas.errors import ConfigError, MessageError
from schemas.keys import Keys
from services.builder import load_service_config
from services.codec import decode
from services.handler import ServiceHandler
from services.log import log_event
from services.node import ZenohNode
from services.process import base_parser, service_main
from services.timesync import RESYNC_S, ClockOffset, TimeSyncError, estimate_offset
from services.world import world_from
from vision_service import service
from vision_service.cameras import CameraDriver, CameraPump, OpenCvCamera, VideoFileCamera


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the vision handler; in real time only the newest frame is kept."""
    cfg = load_service_config(service.CONFIG, service.base_config(ns.profile),
                              ns.service_config, ns.set)
    return service.build(world_from(ns), cfg, keys, latest_only=ns.clock == "wall")


def open_camera(spec: str, now: object) -> CameraDriver:
    """The driver named by ``--camera``.

    Raises:
        ConfigError: an unknown camera kind.
    """
    kind, _, arg = spec.partition(":")
    if kind == "device":
        return OpenCvCamera(int(arg or 0), now=now)  # type: ignore[arg-type]
    if kind == "file":
        return VideoFileCamera(arg, t0=time.time())
    raise ConfigError(f"--camera {spec!r}: expected sim, device:N or file:PATH")


def setup(node: ZenohNode, handler: ServiceHandler, stop: threading.Event,
          ns: argparse.Namespace) -> None:
    """Start the local camera pump when the camera is not the simulator's."""
    if ns.camera == "sim":
        return
    if not ns.resync_s > 0:
        raise ConfigError(f"--resync-s {ns.resync_s}: expected a period > 0 s")
    clock = ClockOffset(ns.clock_offset)
    if ns.time_server:
        key = node.keys.time_sync(ns.time_server)
        est = estimate_offset(node.session, key)
        clock.update(est)
        log_event(node.log, logging.INFO, "clock offset to the control PC",
                  offset_s=clock.offset_s, round_trip_s=est.round_trip_s)
        threading.Thread(target=resync, args=(node, clock, key, stop, ns.resync_s),
                         daemon=True, name="timesync").start()
    driver = open_camera(ns.camera, clock.now)
    pump = CameraPump(driver, node.keys, node.emitter)

    def on_roi(sample: object) -> None:
        try:
            pump.on_roi(decode(RoiRequest, sample.payload.to_bytes()))  # type: ignore[attr-defined]
        except MessageError:
            node.counters["roi:rejected"] = node.counters.get("roi:rejected", 0) + 1

    node.keep(node.session.declare_subscriber(node.keys.camera_roi, on_roi))
    threading.Thread(target=pump.run, args=(stop,), daemon=True, name="camera").start()


def resync(node: ZenohNode, clock: ClockOffset, key: str, stop: threading.Event,
           period_s: float = RESYNC_S) -> None:
    """Measure the offset again every ``period_s`` until ``stop``; refuse impossible steps.

    A refused step (:meth:`ClockOffset.update`) or a failed exchange (two servers, no
    answer) keeps the offset in use; each is counted in the health report
    (``clock:offset_refused``, ``clock:sync_failed``) and logged, a refusal as an error.
    """
    while not stop.wait(period_s):
        try:
            est = estimate_offset(node.session, key)
        except TimeSyncError as exc:
            node.counters["clock:sync_failed"] = node.counters.get("clock:sync_failed", 0) + 1
            log_event(node.log, logging.WARNING, "clock re-sync failed", error=str(exc))
            continue
        if not clock.update(est):
            node.counters["clock:offset_refused"] = clock.refused
            log_event(node.log, logging.ERROR, "fault: clock offset step refused",
                      offset_in_use_s=clock.offset_s, estimate_s=est.offset_s,
                      max_step_s=clock.max_step_s, round_trip_s=est.round_trip_s)


def main(argv: list[str] | None = None) -> int:
    """Parse flags (plus the camera ones) and serve."""
    p = base_parser(service.NAME)
    p.add_argument("--camera", default="sim", help="sim | device:N | file:PATH")
    p.add_argument("--time-server", default="bridge",
                   help="service whose clock is the time base (local cameras only)")
    p.add_argument("--clock-offset", type=float, default=0.0,
                   help="[s] known offset added to this host's clock (local cameras)")
    p.add_argument("--resync-s", type=float, default=RESYNC_S,
                   help="[s] how often the clock offset is measured again (local cameras)")
    return service_main(service.NAME, make, argv, parser=p, setup=setup)


if __name__ == "__main__":
    sys.exit(main())
