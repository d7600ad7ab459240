"""The live dashboard: subscribes over Zenoh and logs to Rerun (the services stay Rerun-free).

:class:`DashboardRecorder` turns bus messages into Rerun entities; it is used by the
dashboard service (``python -m ballcatch.dashboard``) and, as a tap, by in-process runs.
Timelines: ``sim_time`` (the common time base, one monotonic time over the whole run: in
lockstep each throw's stamps start at 0 again, so every throw is placed after the previous
one instead of on top of it), ``throw`` (the throw's number) and ``step`` (control step).
Camera images are JPEG-compressed and decimated; high-rate series are decimated and the
stream batches rows into chunks of up to a second, so that logging never slows the 2 ms
loop (the dashboard is not a lockstep participant).

Two streams (:class:`Dashboard`): the recording (``--save``, an ``.rrd`` file) gets every
row the recorder makes; the live stream (``--spawn``: the native viewer, ``--serve``: the web
viewer) gets a thinned copy: three entities with rows (the 3D scene, the camera's image, the
catch point's plot), at most :data:`LIVE_HZ` rows a second of wall time each and
:data:`LIVE_IMAGE_HZ` images, in chunks flushed every :data:`LIVE_FLUSH_S`, from a gRPC
server that keeps only the last :data:`LIVE_MEMORY` for a viewer that connects late. Rerun
sends a chunk per entity per flush, and the web viewer on a software rasterizer ingested only
about ten chunks a second here: the complete stream, 39 entities, put it a minute behind the
system (docs/benchmarks.md, "The live dashboard"; docs/architecture.md, "The dashboard: live
and recorded").
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.urdf import UrdfTree

from schemas.base import Message
from schemas.camera import CameraFrameHeader
from schemas.estimate import TrajectoryEstimate
from schemas.health import ControllerStatus
from schemas.keys import Keys
from schemas.robot import JointState
from schemas.throw import ThrowResult
from schemas.truth import GroundTruth
from schemas.vision import BallMeasurement, PitcherHandState
from services.ballistics import estimate_positions
from services.handler import Sub
from services.robot.urdf import build_urdf, matrix_from_rpy, rpy_from_matrix
from services.world import WorldConfig

JOINT_PLOTS = (("track_m", "track_m_s"), *((f"j{i}_rad", f"j{i}_rad_s") for i in range(1, 7)))
"""Entity names of the joints' position and rate series, with their units."""
BATCHING = rr.ChunkBatcherConfig(flush_tick=1.0, flush_num_bytes=4 << 20,
                                 flush_num_rows=4096)
"""Rows are gathered into chunks of up to a second (or 4 MiB): a recording of a few large
chunks instead of thousands of tiny ones."""
LIVE_HZ = 4.0
"""Live stream: rows a second (wall clock) per entity: the 3D scene's (``/world/live``: ball,
glove, camera, arm, estimate) and the catch point's plot."""
LIVE_IMAGE_HZ = 2.0
"""Live stream: palm-camera images a second (wall clock): the image is the heaviest chunk
(raw, 141 kB), and at 4 a second the web viewer fell 2-7 s behind at load 6 here."""
LIVE_IMAGE_STEP = 2
"""Live stream: every this many pixels of the palm camera's image, sent raw (not JPEG: the web
viewer decodes a JPEG in a later frame and showed its loading dots instead, an image arriving
before the last was decoded)."""
LIVE_PLOT_WINDOW_S = 10.0
"""Live blueprint: the plot shows the last this many seconds of sim time (the whole run's
history, redrawn every frame, slowed the web viewer down as the run went on)."""
WEB_VIEWER_CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                            "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
"""Chromium's flags for the web viewer (``--serve``) headless, rendered in software."""
VIEWER_FPS_JS = """() => new Promise(done => { let n = 0; const t0 = performance.now();
    function f() { n++; if (performance.now() - t0 < 1000) requestAnimationFrame(f);
                   else done(n / (performance.now() - t0) * 1000); }
    requestAnimationFrame(f); })"""
"""Frames a second a page draws (the web viewer blocks them while it loads or ingests)."""
VIEWER_CAPTURE_JS = """() => { if (typeof wasm_bindgen === "undefined") return;
    const p = wasm_bindgen.WebHandle.prototype; if (p.__ballcatch) return;
    const has_panicked = p.has_panicked; p.__ballcatch = true;
    p.has_panicked = function() { window.__rerun = this; return has_panicked.call(this); }; }"""
"""Keeps the page's viewer handle as ``window.__rerun`` (the page asks it every second whether
it has panicked)."""
VIEWER_STATE_JS = "() => window.__rerun ? Array.from(window.__rerun.viewer_state()) : null"
"""The viewer's state, the encoded ``GetStateResponse`` of its Viewer Control API."""


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return value, i


def _fields(buf: bytes) -> list[tuple[int, int | bytes]]:
    """A protobuf message's fields: (number, varint or bytes); ValueError if it is not one."""
    out: list[tuple[int, int | bytes]] = []
    i = 0
    try:
        while i < len(buf):
            key, i = _varint(buf, i)
            wire = key & 7
            if wire == 0:
                v, i = _varint(buf, i)
                out.append((key >> 3, v))
            elif wire == 2:
                n, i = _varint(buf, i)
                if i + n > len(buf):
                    raise ValueError("truncated")
                out.append((key >> 3, buf[i:i + n]))
                i += n
            elif wire in (1, 5):
                i += 8 if wire == 1 else 4
            else:
                raise ValueError(f"wire type {wire}")
    except IndexError as e:
        raise ValueError("truncated") from e
    return out


def shown_sim_time(state: bytes) -> float | None:
    """The ``sim_time`` the viewer's time cursor is at [s], from its encoded state.

    Its timelines are messages of (1: the timeline, 1: its name), (3: the range of its data)
    and (4: the cursor, 1: its time [ns]); found wherever they are nested.
    """
    try:
        fields = _fields(state)
    except ValueError:
        return None
    subs = dict((n, v) for n, v in fields if isinstance(v, bytes))
    try:
        name = dict(_fields(subs[1])).get(1) if 1 in subs else None
        if name == b"sim_time" and 4 in subs:
            cursor = dict(_fields(subs[4])).get(1)
            if isinstance(cursor, int):
                return cursor / 1e9
    except ValueError:
        pass
    for _, v in fields:
        if isinstance(v, bytes):
            t = shown_sim_time(v)
            if t is not None:
                return t
    return None


LIVE_FLUSH_S = 0.25
"""Live stream: the batcher's flush period [s], the most it adds to the viewer's latency (and
to Rerun's figure, which counts from a chunk's first row). Each flush sends a chunk per
entity with new rows, and the web viewer (one thread, WebAssembly) ingests for 10 ms a
frame: on a software rasterizer here it managed about eight chunks a second, so the live
stream has three entities with rows (docs/benchmarks.md, "The live dashboard")."""


def live_batching(flush_s: float) -> rr.ChunkBatcherConfig:
    """The live stream's batching: chunks of ``flush_s`` (or 1 MiB, or 4096 rows)."""
    return rr.ChunkBatcherConfig(flush_tick=flush_s, flush_num_bytes=1 << 20,
                                 flush_num_rows=4096)


LIVE_CATCH_SERIES = ("estimate_y", "estimate_z", "true_y", "true_z")
"""Live stream: the series of ``/plots/catch`` [m] (true: from the last ground truth)."""
LIVE_BODY_COLOURS = [[255, 115, 0], [25, 150, 50], [40, 40, 40], [255, 0, 0]]
"""Live stream: the points of ``/world/live`` are the ball, the glove, the palm camera and the
latest estimated catch point."""
LIVE_STRIP_COLOURS = [[240, 150, 60], [90, 80, 255]]
"""Live stream: the lines of ``/world/live`` are the arm (through its links' origins) and
the latest estimated trajectory."""
LIVE_MEMORY = "256KiB"
"""What the live gRPC server keeps for a viewer that connects late: about the last 10 s of the
live stream here (it keeps chunks compressed; the oldest is dropped; static data, the
blueprint among it, is always kept). A viewer that joined late replayed all it was given at
a frame or two a second: with 32 MiB, the whole run, it did not catch up while the system
threw; with 2 MiB it began 35 s back."""
ARM_JOINTS = ("track", "j1", "j2", "j3", "j4", "j5", "j6")
"""The URDF joints posed by :class:`~schemas.robot.JointState` ``q``, in its order."""
ROBOT_PREFIX = "world"
"""Entity prefix of the URDF model: its geometry is under ``/world/<robot name>/``."""
ROBOT_FRAMES = "smartsix/"
"""Prefix of the URDF's transform frames (``smartsix/link_1``, ...)."""
JOINT_TF = "tf"
"""Entity folder of the joints' time-varying transforms, one entity per joint."""
_GREY = "0.78 0.78 0.82 1"
_ORANGE = "0.95 0.45 0.1 1"
_DARK = "0.25 0.25 0.28 1"


def _visual(link: ET.Element, geometry: ET.Element, xyz: np.ndarray,
            rot: np.ndarray, rgba: str) -> None:
    vis = ET.SubElement(link, "visual")
    ET.SubElement(vis, "origin", xyz=" ".join(repr(float(v)) for v in xyz),
                  rpy=" ".join(repr(v) for v in rpy_from_matrix(rot)))
    ET.SubElement(ET.SubElement(vis, "geometry"), geometry.tag, geometry.attrib)
    ET.SubElement(ET.SubElement(vis, "material", name=f"c{rgba}"), "color", rgba=rgba)


def _z_to(d: np.ndarray) -> np.ndarray:
    """A rotation taking the z axis onto the direction of ``d``."""
    z = d / np.linalg.norm(d)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _vec(text: str | None) -> np.ndarray:
    return np.array([float(v) for v in (text or "0 0 0").split()])


def urdf_with_visuals(urdf: str | None = None) -> str:
    """The robot's URDF (:func:`services.robot.urdf.build_urdf`) with visual geometry added.

    The generated URDF has kinematics and inertia but nothing to draw; for the dashboard
    each link gets a cylinder from its frame to each child joint's origin (the links'
    offsets), a sphere at each arm joint, the track's rail, the palm as a disc, the fingers
    as rods and the camera as a box. Kinematics are left exactly as generated.
    """
    root = ET.fromstring(urdf or build_urdf())
    links = {ln.get("name"): ln for ln in root.iter("link")}
    eye = np.eye(3)
    for joint in root.iter("joint"):
        parent = links[joint.find("parent").get("link")]  # type: ignore[union-attr]
        child_name = joint.find("child").get("link")  # type: ignore[union-attr]
        child = links[child_name]
        origin = joint.find("origin")
        d = _vec(origin.get("xyz") if origin is not None else None)
        kind = joint.get("type")
        finger = str(child_name).startswith("finger")
        if np.linalg.norm(d) > 1e-3 and not finger:
            r = 0.06 if np.linalg.norm(d) > 0.3 else 0.045
            _visual(parent, ET.Element("cylinder", radius=f"{r}",
                                       length=repr(float(np.linalg.norm(d)))),
                    d / 2, _z_to(d), _GREY)
        if kind == "prismatic":  # the rail under the carriage, along the travel
            lim = joint.find("limit")
            lo, hi = float(lim.get("lower")), float(lim.get("upper"))  # type: ignore[union-attr,arg-type]
            rpy = _vec(origin.get("rpy") if origin is not None else None)
            rot = matrix_from_rpy((float(rpy[0]), float(rpy[1]), float(rpy[2])))
            axis = rot @ _vec(joint.find("axis").get("xyz"))  # type: ignore[union-attr]
            centre = d + axis * (lo + hi) / 2 + np.array([0.0, 0.0, -0.05])
            _visual(parent, ET.Element("box", size=f"0.4 0.4 {hi - lo + 0.6!r}"),
                    centre, rot, _DARK)
            _visual(child, ET.Element("box", size="0.7 0.7 0.1"), np.zeros(3), eye, _ORANGE)
        elif kind == "revolute" and not finger:
            _visual(child, ET.Element("sphere", radius="0.08"), np.zeros(3), eye, _ORANGE)
        elif finger:
            _visual(child, ET.Element("cylinder", radius="0.01", length="0.09"),
                    np.array([0.0, 0.0, 0.045]), eye, _DARK)
    if "palm" in links:
        _visual(links["palm"], ET.Element("cylinder", radius="0.065", length="0.015"),
                np.array([0.0, 0.0, -0.01]), eye, _DARK)
    if "palm_camera" in links:
        _visual(links["palm_camera"], ET.Element("box", size="0.025 0.025 0.02"),
                np.zeros(3), eye, _ORANGE)
    return ET.tostring(root, encoding="unicode")


class UrdfRobot:
    """The robot drawn from its URDF with Rerun's URDF support, posed by joint values.

    The model (geometry under ``/world/<robot>/`` and every joint's transform at zero on
    ``/tf_static``) is logged once, static; its root frame is tied to the ``world``
    entity, and each pose logs one :class:`rerun.Transform3D` per arm joint, computed by
    Rerun's :meth:`rerun.urdf.UrdfJoint.compute_transform`, on ``/tf/<joint>`` (temporal,
    over the static one). The fingers stay at zero, open: the hand's state is not among
    the streams the dashboard may read.
    """

    def __init__(self, rec: rr.RecordingStream, urdf: str | None = None) -> None:
        """Log the model to ``rec`` (static)."""
        self.rec = rec
        with tempfile.TemporaryDirectory() as tmp:  # the loader reads a file
            path = Path(tmp) / "smart_six_track.urdf"
            path.write_text(urdf_with_visuals(urdf))
            self.tree = UrdfTree.from_file_path(path, ROBOT_PREFIX, frame_prefix=ROBOT_FRAMES)
            self.tree.log_urdf_to_recording(rec)
        root = self.tree.root_link().name
        rec.log(f"{JOINT_TF}/{root}", rr.Transform3D(
            parent_frame=f"tf#/{ROBOT_PREFIX}", child_frame=f"{ROBOT_FRAMES}{root}"),
            static=True)  # the URDF's root is the world entity's frame
        joints = {j.name: j for j in self.tree.joints()}
        missing = [n for n in ARM_JOINTS if n not in joints]
        if missing:
            raise ValueError(f"the robot's URDF has no joints {missing}")
        self.arm = [joints[n] for n in ARM_JOINTS]

    def pose(self, q: tuple[float, ...] | list[float]) -> None:
        """Log the arm's joint transforms for joint values ``q`` [m, rad] (track, j1..j6)."""
        for joint, value in zip(self.arm, q, strict=True):
            self.rec.log(f"{JOINT_TF}/{joint.name}",
                         joint.compute_transform(float(value), clamp=False))


def blueprint(live: bool = False) -> rrb.Blueprint:
    """3D world and camera image on top, time series and events below.

    ``live``: the live stream's views only (the 3D scene, the camera, the catch point's plot
    over the last :data:`LIVE_PLOT_WINDOW_S` of sim time, the events): each view costs the
    web viewer on a software rasterizer a part of every frame.
    """
    catch = "catch point: estimate vs true [m]"
    if live:
        window = rrb.VisibleTimeRange(
            "sim_time", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-LIVE_PLOT_WINDOW_S),
            end=rrb.TimeRangeBoundary.cursor_relative())
        plots = [rrb.TimeSeriesView(name=catch, origin="plots/catch", time_ranges=window)]
    else:
        plots = [rrb.TimeSeriesView(name="image error [px]", origin="plots/image"),
                 rrb.TimeSeriesView(name=catch, origin="plots/catch"),
                 rrb.TimeSeriesView(name="joints [m, rad]", origin="plots/joint_q"),
                 rrb.TimeSeriesView(name="joint rates [m/s, rad/s]", origin="plots/joint_qd"),
                 rrb.TimeSeriesView(name="estimator", origin="plots/estimator"),
                 rrb.TimeSeriesView(name="loop [us]", origin="plots/loop")]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(name="world", origin="world"),
                rrb.Spatial2DView(name="palm camera", origin="camera"),
            ),
            rrb.Horizontal(*plots, rrb.TextLogView(name="events", origin="events")),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(state="collapsed", timeline="sim_time"),  # one time over all throws
        collapse_panels=True,
    )


def subscriptions(k: Keys) -> list[Sub]:
    """Everything worth seeing: the dashboard's streams."""
    return [
        Sub(k.truth, GroundTruth), Sub(k.joint_state, JointState),
        Sub(k.camera_frame, CameraFrameHeader, frames=True, latest_only=True),
        Sub(k.ball, BallMeasurement), Sub(k.pitcher, PitcherHandState),
        Sub(k.estimate, TrajectoryEstimate), Sub(k.controller_status, ControllerStatus),
        Sub(k.throw_result, ThrowResult),
    ]


def _full_frame(msg: CameraFrameHeader, payload: bytes) -> np.ndarray:
    """The camera's full frame, black outside the ROI whose pixels ``payload`` holds."""
    r = msg.roi
    full = np.zeros((msg.full_height, msg.full_width, 3), np.uint8)
    full[r.y0:r.y0 + r.h, r.x0:r.x0 + r.w] = np.frombuffer(payload, np.uint8).reshape(
        r.h, r.w, 3)
    return full


@dataclass(frozen=True)
class LiveRate:
    """At most ``hz`` rows a second of wall clock per group of entities (live stream)."""

    hz: float = LIVE_HZ
    image_hz: float = LIVE_IMAGE_HZ
    clock: Callable[[], float] = time.monotonic


class DashboardRecorder:
    """Logs bus messages to a Rerun recording stream.

    ``live`` (for the live stream) logs its own few entities (:meth:`_log_live`): the 3D
    scene and the catch point's plot get at most one row per ``1 / hz`` of wall clock, the
    image one per ``1 / image_hz``; events and throw results are all kept.
    Without it (the recording) every ``image_every``-th frame and ``joints_every``-th joint
    state, and every other message, is logged.
    """

    def __init__(self, keys: Keys, rec: rr.RecordingStream, image_every: int = 2,
                 joints_every: int = 5, world: WorldConfig | None = None,
                 live: LiveRate | None = None) -> None:
        """Log the static scene (goal plane) and remember the decimation factors."""
        self.keys = keys
        self.rec = rec
        self.image_every = image_every
        self.joints_every = joints_every
        self.live = live
        self._due: dict[str, float] = {}  # live: the group's next wall-clock time
        self._status_row = True
        self._frames = 0
        self._estimates = 0
        self._last_truth: GroundTruth | None = None
        self._release_logged: float | None = None
        self._last_stamp = 0.0
        self._run_base = 0.0
        self._throw = 0
        self.world = world if world is not None else WorldConfig()  # truth: the true crossing
        self._truth_n = 0
        self._catch_point: tuple[float, float, float] | None = None
        self._ring: tuple[float, float, float] | None = None  # the latest detection
        self._arm_q: tuple[float, ...] | None = None  # live: the latest joint positions
        self._trajectory: np.ndarray | None = None  # live: the latest estimate's, (30, 3)
        if live is None:
            self.robot: UrdfRobot | None = UrdfRobot(rec)  # fingers open: the URDF's zero
        else:  # live: the arm as a line through its links' origins (one entity)
            from services.robot.kinematics import RobotKinematics

            self.robot, self.kinematics = None, RobotKinematics(self.world.robot)
        goal = self.world.goal  # a thin box in the plane, around its point, facing its normal
        n = goal.unit_normal
        axis = np.cross([1.0, 0.0, 0.0], n)
        angle = float(np.arctan2(np.linalg.norm(axis), n[0]))
        turn = ([rr.RotationAxisAngle(axis=axis / np.linalg.norm(axis), radians=angle)]
                if np.linalg.norm(axis) > 1e-9 else None)
        rec.log("world/goal_plane", rr.Boxes3D(centers=[goal.origin],
                                              half_sizes=[[0.002, 0.5, 0.4]],
                                              rotation_axis_angles=turn,
                                              colors=[[80, 80, 200]]), static=True)
        if live is not None:  # the live stream's batched series, named once
            rec.log("plots/catch", rr.SeriesLines(names=list(LIVE_CATCH_SERIES)), static=True)
            self._warm_up()

    def _warm_up(self) -> None:
        """Live: a first row of each view's kind at sim time 0, drawn while the viewer loads.

        A viewer compiles what draws points, lines and images the first time it has some:
        on a software rasterizer that took seconds, and the first data after it had loaded
        stalled it for 5-20 s. Hence a dot and a stroke of a millimetre at the goal's point
        and a grey image before the first camera frame; the system's rows replace them.
        """
        o = np.asarray(self.world.goal.origin, dtype=float)
        self.rec.set_time("sim_time", duration=0.0)
        self.rec.log("world/live", rr.Points3D([o], radii=[0.001], colors=[[128, 128, 128]]),
                     rr.LineStrips3D([[o, o + np.array([0.0, 0.0, 0.001])]], radii=[0.0005],
                                     colors=[[128, 128, 128]]))
        self.rec.log("camera/image", rr.Image(np.full((4, 4, 3), 128, np.uint8)))

    def subscriptions(self) -> list[Sub]:
        """Everything worth seeing."""
        return subscriptions(self.keys)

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

    def _take(self, group: str) -> bool:
        """Whether the live stream takes a row of ``group`` now (always without ``live``)."""
        if self.live is None:
            return True
        now = self.live.clock()
        if now < self._due.get(group, -np.inf):
            return False
        hz = self.live.image_hz if group == "image" else self.live.hz
        self._due[group] = now + 1.0 / hz
        return True

    def _wanted(self, msg: Message, payload: bytes | None) -> bool:
        """Whether ``msg`` is logged at all.

        The decimation; live: the image's rate (the 3D scene's and the plot's rates are
        :meth:`_log_live`'s).
        """
        if isinstance(msg, GroundTruth):
            self._truth_n += 1
            return True
        if isinstance(msg, JointState):
            return msg.step % self.joints_every == 0
        if isinstance(msg, CameraFrameHeader):
            if payload is None:
                return False
            self._frames += 1
            return self._frames % self.image_every == 0 and self._take("image")
        if isinstance(msg, BallMeasurement):  # live: only its ring, drawn into the image
            return msg.found and self.live is None
        if isinstance(msg, TrajectoryEstimate):
            return msg.valid
        if isinstance(msg, ControllerStatus):  # live: only its events
            self._status_row = self.live is None
            return self._status_row or bool(msg.detail)
        return True

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Log one message."""
        if isinstance(msg, BallMeasurement):  # live: drawn into the next image
            self._ring = (msg.u, msg.v, msg.radius_px) if msg.found else None
        if not self._wanted(msg, payload):
            self._time(msg.stamp)  # a new throw is still noticed
            return
        self._time(msg.stamp, getattr(msg, "step", None))
        if self.live is not None and self._log_live(msg, payload):
            return
        rec = self.rec
        if isinstance(msg, GroundTruth):
            self._last_truth = msg
            rec.log("world/ball_truth", rr.Points3D([msg.ball_pos],
                                                    radii=[self.world.ball.radius_m],
                                                    colors=[[255, 115, 0]]))
            rec.log("world/camera", rr.Transform3D(translation=msg.camera_pos,
                                                   mat3x3=np.array(msg.camera_rot)))
            rec.log("world/camera", rr.Pinhole(focal_length=500.0, width=500, height=375,
                                               image_plane_distance=0.3), static=False)
            rec.log("world/glove", rr.Points3D([msg.glove_pos], radii=[0.05],
                                               colors=[[25, 150, 50]]))
            if msg.phase == "flight" and self._truth_n % 2 == 0:
                self._log_true_crossing(msg)
        elif isinstance(msg, JointState) and self.robot is not None:
            self.robot.pose(msg.q)  # the URDF model, posed by the measured joints
            for name, q, qd in zip(JOINT_PLOTS, msg.q, msg.qd, strict=True):
                rec.log(f"plots/joint_q/{name[0]}", rr.Scalars(q))
                rec.log(f"plots/joint_qd/{name[1]}", rr.Scalars(qd))
        elif isinstance(msg, CameraFrameHeader) and payload is not None:
            r = msg.roi
            rec.log("camera/image", rr.Image(_full_frame(msg, payload)).compress(jpeg_quality=80))
            rec.log("camera/roi", rr.Boxes2D(mins=[[r.x0, r.y0]], sizes=[[r.w, r.h]],
                                             colors=[[255, 255, 0]]))
        elif isinstance(msg, BallMeasurement):
            # a ring on the ball's outline, the ball itself stays visible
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
            if self._status_row:
                rec.log("plots/image/controller_error_px", rr.Scalars(msg.image_error_px))
                rec.log("plots/loop/compute_us", rr.Scalars(msg.compute_s * 1e6))
            if msg.detail:
                rec.log("events", rr.TextLog(f"phase {msg.phase}: {msg.detail}", level="INFO"))
        elif isinstance(msg, ThrowResult):
            rec.log("events", rr.TextLog(
                f"throw {msg.throw_id}: {msg.outcome}, miss {msg.miss_distance * 100:.1f} cm",
                level="WARN" if msg.outcome == "missed" else "INFO"))

    def _log_live(self, msg: Message, payload: bytes | None) -> bool:
        """The live stream's own rows for ``msg``; False: it logs them as the recording does.

        Few entities, since each is a chunk per flush and the web viewer on a software
        rasterizer ingests a few a frame: the 3D scene is one entity, ``/world/live``, its
        points the ball, the glove, the camera and the latest catch point, its lines the arm
        through its links' origins (:meth:`RobotKinematics.fk_frames`; not the URDF model,
        which takes an entity per joint) and the latest estimated trajectory, logged at most
        :data:`LIVE_HZ` times a second with the latest of each; the ROI and the detection's
        ring are drawn into the image; the catch point's four series are one entity. No
        joint plots, image error, estimator diagnostics or loop time: the recording has them.
        """
        rec = self.rec
        if isinstance(msg, GroundTruth):
            self._last_truth = msg
            self._log_scene()
        elif isinstance(msg, JointState):
            self._arm_q = tuple(msg.q)
            self._log_scene()
        elif isinstance(msg, CameraFrameHeader) and payload is not None:
            img = _full_frame(msg, payload)
            r = msg.roi  # the ROI's outline drawn in, 2 px
            x1, y1 = r.x0 + r.w - 1, r.y0 + r.h - 1
            for rows, cols in ((slice(r.y0, r.y0 + 2), slice(r.x0, x1 + 1)),
                               (slice(y1 - 1, y1 + 1), slice(r.x0, x1 + 1)),
                               (slice(r.y0, y1 + 1), slice(r.x0, r.x0 + 2)),
                               (slice(r.y0, y1 + 1), slice(x1 - 1, x1 + 1))):
                img[rows, cols] = (255, 255, 0)
            if self._ring is not None:  # the latest detection's ring, 2 px
                u, v, radius = self._ring
                a = np.linspace(0.0, 2 * np.pi, max(int(2 * np.pi * radius * 2), 16))
                for rr_ in (radius, radius + 1.0):
                    x = np.round(u + rr_ * np.cos(a)).astype(int)
                    y = np.round(v + rr_ * np.sin(a)).astype(int)
                    ok = (x >= 0) & (x < img.shape[1]) & (y >= 0) & (y < img.shape[0])
                    img[y[ok], x[ok]] = (0, 255, 255)
            rec.log("camera/image", rr.Image(img[::LIVE_IMAGE_STEP, ::LIVE_IMAGE_STEP]))
        elif isinstance(msg, TrajectoryEstimate):
            self._catch_point = msg.catch_point
            ts = msg.t_ref + np.linspace(0.0, max(msg.catch_time - msg.t_ref, 0.05), 30)
            self._trajectory = estimate_positions(msg, ts)
            if self._take("catch"):
                true = [np.nan, np.nan]
                t = self._last_truth
                if t is not None and t.phase == "flight":
                    hit = self.world.goal.flight_crossing(
                        np.array(t.ball_pos), np.array(t.ball_vel), self.world.ball.drag_k,
                        self.world.g, t_max=2.0)
                    if hit is not None:
                        true = [float(hit[1][1]), float(hit[1][2])]
                rec.log("plots/catch", rr.Scalars([msg.catch_point[1], msg.catch_point[2],
                                                   *true]))
            self._log_scene()
        else:
            return False
        return True

    def _log_scene(self) -> None:
        """Live: ``/world/live``, the latest of everything in the 3D scene.

        At most :data:`LIVE_HZ` rows a second.
        """
        if not self._take("scene"):
            return
        pts: list[tuple[float, float, float]] = []
        t = self._last_truth
        if t is not None:
            pts = [t.ball_pos, t.glove_pos, t.camera_pos]
            if self._catch_point is not None:
                pts.append(self._catch_point)
        strips: list[np.ndarray] = []
        colours: list[list[int]] = []
        radii: list[float] = []
        if self._arm_q is not None:
            strips.append(np.array([pos for _, _, pos in self.kinematics.fk_frames(self._arm_q)]))
            colours.append(LIVE_STRIP_COLOURS[0])
            radii.append(0.04)
        if self._trajectory is not None:
            strips.append(self._trajectory)
            colours.append(LIVE_STRIP_COLOURS[1])
            radii.append(0.004)
        self.rec.log("world/live",
                     rr.Points3D(pts, radii=[self.world.ball.radius_m, 0.05, 0.04, 0.03][
                         :len(pts)], colors=LIVE_BODY_COLOURS[:len(pts)]),
                     rr.LineStrips3D(strips, radii=radii, colors=colours))

    def _log_true_crossing(self, msg: GroundTruth) -> None:
        """Where the true ball will cross the goal plane (drag, from ground truth)."""
        hit = self.world.goal.flight_crossing(np.array(msg.ball_pos), np.array(msg.ball_vel),
                                              self.world.ball.drag_k, self.world.g, t_max=2.0)
        if hit is not None:
            self.rec.log("plots/catch/true_y", rr.Scalars(float(hit[1][1])))
            self.rec.log("plots/catch/true_z", rr.Scalars(float(hit[1][2])))

    def _log_estimate(self, msg: TrajectoryEstimate) -> None:
        self._estimates += 1
        ts = msg.t_ref + np.linspace(0.0, max(msg.catch_time - msg.t_ref, 0.05), 30)
        pts = estimate_positions(msg, ts)  # its own model: gravity, drag, spin
        hue = (self._estimates * 37) % 255
        self.rec.log("world/estimates", rr.LineStrips3D([pts], colors=[[hue, 80, 255 - hue]],
                                                        radii=[0.004]))
        self.rec.log("world/catch_point", rr.Points3D([msg.catch_point], radii=[0.03],
                                                      colors=[[255, 0, 0]]))
        self.rec.log("plots/catch/estimate_y", rr.Scalars(msg.catch_point[1]))
        self.rec.log("plots/catch/estimate_z", rr.Scalars(msg.catch_point[2]))
        self.rec.log("plots/estimator/residual", rr.Scalars(msg.residual_rms))
        self.rec.log("plots/estimator/update_ms", rr.Scalars(msg.update_s * 1e3))


def open_recording(save: Path) -> rr.RecordingStream:
    """The complete recording: a stream to the ``.rrd`` file ``save``, in chunks of a second."""
    rec = rr.RecordingStream("ballcatch", batcher_config=BATCHING)
    save.parent.mkdir(parents=True, exist_ok=True)
    rec.set_sinks(rr.FileSink(str(save)))
    rec.send_blueprint(blueprint())
    return rec


@dataclass
class LiveStream:
    """The live stream and, with the web viewer served, the address to open."""

    rec: rr.RecordingStream
    url: str | None = None  # the web viewer's page, fed by this stream (--serve)


def open_live(spawn: bool, serve: bool, grpc_port: int | None = None,
              web_port: int | None = None) -> LiveStream | None:
    """The live stream to the native viewer (``spawn``) and/or the web viewer (``serve``).

    Flushed every :data:`LIVE_FLUSH_S`; the web viewer's gRPC server keeps the last
    :data:`LIVE_MEMORY` (a viewer that connects late starts near the present, not at the
    system's start). None when there is neither, or ``spawn`` has no display (the caller
    records to a file instead).
    """
    import os

    display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    spawn = spawn and display
    if not (spawn or serve):
        return None
    rec = rr.RecordingStream("ballcatch", batcher_config=live_batching(LIVE_FLUSH_S))
    sinks: list[rr.GrpcSink | rr.GrpcServerSink] = []
    live = LiveStream(rec)
    if serve:
        server = rr.GrpcServerSink(port=grpc_port or 9876, server_memory_limit=LIVE_MEMORY)
        sinks.append(server)
        port = web_port or 9090
        rr.serve_web_viewer(web_port=port, connect_to=server.uri, open_browser=False)
        live.url = f"http://localhost:{port}/?url={server.uri}"
    if spawn:
        import shutil

        venv_bin = str(Path(sys.executable).parent)  # the viewer installed beside us
        if shutil.which("rerun") is None and (Path(venv_bin) / "rerun").exists():
            os.environ["PATH"] = venv_bin + os.pathsep + os.environ.get("PATH", "")
        rec.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    rec.set_sinks(*sinks)
    rec.send_blueprint(blueprint(live=True))
    return live


class Dashboard:
    """The dashboard's streams: every row to the recording, a thinned copy live.

    ``save``: the ``.rrd`` recording (everything the recorder logs, as before);
    ``spawn`` / ``serve``: the live stream to the native / the web viewer, the 3D scene,
    the image and the catch point's plot with at most :data:`LIVE_HZ` rows a second each
    (:class:`LiveRate`), without the joint plots, the image error, the estimator's
    diagnostics and the loop time (the recording has them). ``spawn`` without a
    display records to ``save`` or, without one, to ``runs/dashboard.rrd``. The two are
    separate recordings (their entities differ).
    """

    def __init__(self, keys: Keys, save: Path | None = None, spawn: bool = False,
                 serve: bool = False, world: WorldConfig | None = None,
                 grpc_port: int | None = None, web_port: int | None = None,
                 live_rate: LiveRate | None = None) -> None:
        """Open the streams and log their static scene."""
        import os

        self.keys = keys
        self.live = open_live(spawn, serve, grpc_port, web_port)
        self.url = self.live.url if self.live is not None else None
        if spawn and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            save = save or Path("runs/dashboard.rrd")
            print(f"no display to spawn a viewer on; saving to {save} instead "
                  f"(open it with: rerun {save})", flush=True)
        self.recording = open_recording(save) if save is not None else None
        self.recorders: list[DashboardRecorder] = []
        if self.recording is not None:
            self.recorders.append(DashboardRecorder(keys, self.recording, world=world))
        if self.live is not None:
            self.recorders.append(DashboardRecorder(keys, self.live.rec, world=world,
                                                    live=live_rate or LiveRate()))

    def subscriptions(self) -> list[Sub]:
        """What the recorders read (the same for both)."""
        return subscriptions(self.keys)

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Log one message to each stream."""
        for r in self.recorders:
            r.on_message(key, msg, payload)

    def close(self) -> None:
        """Flush and close the streams (the recording's file is complete after this)."""
        for r in self.recorders:
            r.rec.flush()
            r.rec.disconnect()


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
    from services.world import world_from

    recorder = Dashboard(keys, ns.save, ns.spawn, ns.serve, world=world_from(ns))
    if recorder.url is not None:
        print(f"web viewer: {recorder.url}", flush=True)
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
        recorder.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
