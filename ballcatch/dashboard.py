"""The live dashboard: subscribes over Zenoh and logs to Rerun (the services stay Rerun-free).

:class:`DashboardRecorder` turns bus messages into Rerun entities; it is used by the
dashboard service (``python -m ballcatch.dashboard``) and, as a tap, by in-process runs.
Timelines: ``sim_time`` (the common time base, one monotonic time over the whole run: in
lockstep each throw's stamps start at 0 again, so every throw is placed after the previous
one instead of on top of it), ``throw`` (the throw's number) and ``step`` (control step).
Camera images are JPEG-compressed and decimated; high-rate series are decimated and the
stream batches rows into chunks of up to a second, so that logging never slows the 2 ms
loop (the dashboard is not a lockstep participant).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from schemas.base import Message
from schemas.camera import CameraFrameHeader
from schemas.estimate import TrajectoryEstimate
from schemas.health import ControllerStatus
from schemas.keys import Keys
from schemas.robot import JointState
from schemas.throw import ThrowResult
from schemas.truth import GroundTruth
from schemas.vision import BallMeasurement, PitcherHandState
from services.handler import Sub

GRAVITY = np.array([0.0, 0.0, -9.81])
JOINT_PLOTS = (("track_m", "track_m_s"), *((f"j{i}_rad", f"j{i}_rad_s") for i in range(1, 7)))
"""Entity names of the joints' position and rate series, with their units."""
BATCHING = rr.ChunkBatcherConfig(flush_tick=1.0, flush_num_bytes=4 << 20,
                                 flush_num_rows=4096)
"""Rows are gathered into chunks of up to a second (or 4 MiB): a recording of a few large
chunks instead of thousands of tiny ones."""


def blueprint() -> rrb.Blueprint:
    """3D world and camera image on top, time series and events below."""
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(name="world", origin="world"),
                rrb.Spatial2DView(name="palm camera", origin="camera"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="image error [px]", origin="plots/image"),
                rrb.TimeSeriesView(name="catch point: estimate vs true [m]",
                                   origin="plots/catch"),
                rrb.TimeSeriesView(name="joints [m, rad]", origin="plots/joint_q"),
                rrb.TimeSeriesView(name="joint rates [m/s, rad/s]", origin="plots/joint_qd"),
                rrb.TimeSeriesView(name="estimator", origin="plots/estimator"),
                rrb.TimeSeriesView(name="loop [us]", origin="plots/loop"),
                rrb.TextLogView(name="events", origin="events"),
            ),
            row_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class DashboardRecorder:
    """Logs bus messages to a Rerun recording stream."""

    def __init__(self, keys: Keys, rec: rr.RecordingStream, image_every: int = 2,
                 joints_every: int = 5, goal_x: float = 1.0) -> None:
        """Log the static scene (goal plane) and remember the decimation factors."""
        self.keys = keys
        self.rec = rec
        self.image_every = image_every
        self.joints_every = joints_every
        self._frames = 0
        self._estimates = 0
        self._last_truth: GroundTruth | None = None
        self._release_logged: float | None = None
        self._last_stamp = 0.0
        self._run_base = 0.0
        self._throw = 0
        self.goal_x = goal_x
        self._truth_n = 0
        from sim_service.config import SimConfig

        self._drag_k = SimConfig().ball.drag_k  # [1/m] the world's: truth for the dashboard
        from services.robot.kinematics import RobotKinematics

        self._kin = RobotKinematics()
        rec.log("world/goal_plane", rr.Boxes3D(centers=[[goal_x, 0.0, 1.3]],
                                              half_sizes=[[0.002, 0.5, 0.4]],
                                              colors=[[80, 80, 200]]), static=True)

    def subscriptions(self) -> list[Sub]:
        """Everything worth seeing."""
        k = self.keys
        return [
            Sub(k.truth, GroundTruth), Sub(k.joint_state, JointState),
            Sub(k.camera_frame, CameraFrameHeader, frames=True, latest_only=True),
            Sub(k.ball, BallMeasurement), Sub(k.pitcher, PitcherHandState),
            Sub(k.estimate, TrajectoryEstimate), Sub(k.controller_status, ControllerStatus),
            Sub(k.throw_result, ThrowResult),
        ]

    def _time(self, stamp: float, step: int | None = None) -> None:
        # each throw's simulated time starts at 0 again: the next throw goes after this one
        if stamp < self._last_stamp - 0.25:  # back in time: the next throw began
            self._run_base += self._last_stamp + 0.5
            self._throw += 1
        self._last_stamp = stamp
        self.rec.set_time("sim_time", duration=self._run_base + stamp)
        self.rec.set_time("throw", sequence=self._throw)
        if step is not None:
            self.rec.set_time("step", sequence=step)

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Log one message."""
        self._time(msg.stamp, getattr(msg, "step", None))
        rec = self.rec
        if isinstance(msg, GroundTruth):
            self._last_truth = msg
            rec.log("world/ball_truth", rr.Points3D([msg.ball_pos], radii=[0.06],
                                                    colors=[[255, 115, 0]]))
            rec.log("world/camera", rr.Transform3D(translation=msg.camera_pos,
                                                   mat3x3=np.array(msg.camera_rot)))
            rec.log("world/camera", rr.Pinhole(focal_length=500.0, width=500, height=375,
                                               image_plane_distance=0.3), static=False)
            rec.log("world/glove", rr.Points3D([msg.glove_pos], radii=[0.05],
                                               colors=[[25, 150, 50]]))
            self._truth_n += 1
            if msg.phase == "flight" and self._truth_n % 2 == 0:
                self._log_true_crossing(msg)
            frames = self._kin.fk_frames(np.array(msg.q))
            rec.log("world/robot", rr.LineStrips3D([np.array([p for _, _, p in frames])],
                                                   radii=[0.03], colors=[[200, 200, 210]]))
        elif isinstance(msg, JointState):
            if msg.step % self.joints_every == 0:
                for name, q, qd in zip(JOINT_PLOTS, msg.q, msg.qd, strict=True):
                    rec.log(f"plots/joint_q/{name[0]}", rr.Scalars(q))
                    rec.log(f"plots/joint_qd/{name[1]}", rr.Scalars(qd))
        elif isinstance(msg, CameraFrameHeader) and payload is not None:
            self._frames += 1
            if self._frames % self.image_every == 0:
                r = msg.roi
                img = np.frombuffer(payload, np.uint8).reshape(r.h, r.w, 3)
                full = np.zeros((msg.full_height, msg.full_width, 3), np.uint8)
                full[r.y0:r.y0 + r.h, r.x0:r.x0 + r.w] = img
                rec.log("camera/image", rr.Image(full).compress(jpeg_quality=80))
                rec.log("camera/roi", rr.Boxes2D(mins=[[r.x0, r.y0]], sizes=[[r.w, r.h]],
                                                 colors=[[255, 255, 0]]))
        elif isinstance(msg, BallMeasurement):
            if msg.found:  # a ring on the ball's outline, the ball itself stays visible
                rec.log("camera/detection", rr.Ellipses2D(
                    centers=[[msg.u, msg.v]], half_sizes=[[msg.radius_px, msg.radius_px]],
                    line_radii=[1.0], colors=[[0, 255, 255]]))
                rec.log("plots/image/error_px", rr.Scalars(float(np.hypot(
                    msg.u - 250.0, msg.v - 187.5))))
        elif isinstance(msg, PitcherHandState):
            if msg.state == "thrown" and msg.release_time != self._release_logged:
                self._release_logged = msg.release_time  # one event per throw
                rec.log("events", rr.TextLog(f"throw detected (release {msg.release_time:.3f}s)",
                                             level="INFO"))
        elif isinstance(msg, TrajectoryEstimate):
            self._log_estimate(msg)
        elif isinstance(msg, ControllerStatus):
            rec.log("plots/image/controller_error_px", rr.Scalars(msg.image_error_px))
            rec.log("plots/loop/compute_us", rr.Scalars(msg.compute_s * 1e6))
            if msg.detail:
                rec.log("events", rr.TextLog(f"phase {msg.phase}: {msg.detail}", level="INFO"))
        elif isinstance(msg, ThrowResult):
            rec.log("events", rr.TextLog(
                f"throw {msg.throw_id}: {msg.outcome}, miss {msg.miss_distance * 100:.1f} cm",
                level="WARN" if msg.outcome == "missed" else "INFO"))

    def _log_true_crossing(self, msg: GroundTruth) -> None:
        """Where the true ball will cross the goal plane (drag, from ground truth)."""
        from sim_service.throws import goal_plane_crossing

        hit = goal_plane_crossing(np.array(msg.ball_pos), np.array(msg.ball_vel), self._drag_k,
                                  GRAVITY, self.goal_x, t_max=2.0)
        if hit is not None:
            self.rec.log("plots/catch/true_y", rr.Scalars(float(hit[1][1])))
            self.rec.log("plots/catch/true_z", rr.Scalars(float(hit[1][2])))

    def _log_estimate(self, msg: TrajectoryEstimate) -> None:
        if not msg.valid:
            return
        self._estimates += 1
        p0, v0 = np.array(msg.p0), np.array(msg.v0)
        ts = np.linspace(0.0, max(msg.catch_time - msg.t_ref, 0.05), 30)
        pts = p0 + np.outer(ts, v0) + 0.5 * np.outer(ts * ts, GRAVITY)
        hue = (self._estimates * 37) % 255
        self.rec.log("world/estimates", rr.LineStrips3D([pts], colors=[[hue, 80, 255 - hue]],
                                                        radii=[0.004]))
        self.rec.log("world/catch_point", rr.Points3D([msg.catch_point], radii=[0.03],
                                                      colors=[[255, 0, 0]]))
        self.rec.log("plots/catch/estimate_y", rr.Scalars(msg.catch_point[1]))
        self.rec.log("plots/catch/estimate_z", rr.Scalars(msg.catch_point[2]))
        self.rec.log("plots/estimator/residual", rr.Scalars(msg.residual_rms))
        self.rec.log("plots/estimator/update_ms", rr.Scalars(msg.update_s * 1e3))


def open_recording(save: Path | None, spawn: bool, serve: bool,
                   log: logging.Logger | None = None) -> rr.RecordingStream:
    """A recording stream with the requested sinks; no display -> falls back to a file."""
    rec = rr.RecordingStream("ballcatch", batcher_config=BATCHING)
    sinks: list[object] = []
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(save)))  # type: ignore[attr-defined]
    if serve:
        url = rec.serve_grpc()
        rr.serve_web_viewer(connect_to=url, open_browser=False)
        print(f"web viewer: http://localhost:9090/?url={url}", flush=True)
    if spawn:
        import os

        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            fallback = save or Path("runs/dashboard.rrd")
            print(f"no display to spawn a viewer on; saving to {fallback} instead "
                  f"(open it with: rerun {fallback})", flush=True)
            if save is None:
                fallback.parent.mkdir(parents=True, exist_ok=True)
                sinks.append(rr.FileSink(str(fallback)))  # type: ignore[attr-defined]
        else:
            rec.spawn(connect=False)
            sinks.append(rr.GrpcSink())  # type: ignore[attr-defined]
    if sinks:
        rec.set_sinks(*sinks)  # type: ignore[arg-type]
    rec.send_blueprint(blueprint())
    return rec


def main(argv: list[str] | None = None) -> int:
    """``python -m ballcatch.dashboard [--save F.rrd] [--spawn] [--serve]``."""
    from services.lockstep import deliver
    from services.log import setup_logging
    from services.node import ZenohNode
    from services.process import base_parser, install_stop
    from services.zenoh_config import zenoh_args_from

    p: argparse.ArgumentParser = base_parser("dashboard")
    p.add_argument("--save", type=Path, default=None, help="write an .rrd recording")
    p.add_argument("--spawn", action="store_true", help="spawn the native viewer")
    p.add_argument("--serve", action="store_true", help="serve the web viewer")
    ns = p.parse_args(argv)
    log = setup_logging("dashboard", ns.log_level)
    stop = install_stop()
    keys = Keys(ns.robot)
    rec = open_recording(ns.save, ns.spawn, ns.serve, log)
    recorder = DashboardRecorder(keys, rec)
    node = ZenohNode("dashboard", zenoh_args_from(ns), keys, log, table_sources=True)
    for s in recorder.subscriptions():
        node.subscribe(s)
    node.announce()
    lock = threading.Lock()
    try:
        while not stop.is_set():
            if node.wait_any(0.2):
                with lock:
                    deliver(node, recorder)  # type: ignore[arg-type]
    finally:
        node.close()
        rec.flush()
        rec.disconnect()
    return 0


if __name__ == "__main__":
    sys.exit(main())
