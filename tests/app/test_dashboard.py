"""DashboardRecorder: a recorded in-process lockstep throw read back with Rerun's own readers.

The recording is read with ``rerun.chunk.RrdReader`` (chunks as Arrow record batches, part of
rerun-sdk); the dataframe view (``ChunkStore.reader(index="sim_time", contents=...)``) needs
the optional ``datafusion`` package and is checked only where it is installed.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rerun.chunk import ChunkStore, RrdReader

from ballcatch.dashboard import LIVE_HZ, LIVE_IMAGE_HZ, DashboardRecorder, LiveRate, open_recording
from ballcatch.inprocess import InProcessBus
from ballcatch.workers import build_handlers
from schemas.base import Message
from schemas.camera import CameraFrameHeader
from schemas.estimate import TrajectoryEstimate
from schemas.keys import Keys
from schemas.robot import JointState
from schemas.truth import GroundTruth
from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.throws import ThrowGenerator

SEED = 0


@dataclass
class Seen:
    """What the bus carried, as a tap saw it."""

    truth: list[GroundTruth] = field(default_factory=list)
    estimates: list[TrajectoryEstimate] = field(default_factory=list)
    frames: int = 0  # camera frames with pixels
    joints: list[JointState] = field(default_factory=list)  # the ones the robot is posed by


@dataclass
class Run:
    """A recorded throw and what the tap saw."""

    store: ChunkStore
    seen: Seen
    path: Path
    live: ChunkStore  # the live stream's rows, thinned on a clock that is the bus's time
    duration: float  # of the throw [s]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """One throw in process, recorded to an .rrd by the DashboardRecorder tap."""
    path = tmp_path_factory.mktemp("dash") / "run.rrd"
    keys = Keys("smartsix")
    bus = InProcessBus(SimDriver(SimConfig(), keys, WorldConfig()), build_handlers(keys, "best"))
    rec = open_recording(path)
    recorder = DashboardRecorder(keys, rec)
    live_path = path.with_name("live.rrd")
    live_rec = open_recording(live_path)
    now = [0.0]
    live = DashboardRecorder(keys, live_rec, live=LiveRate(clock=lambda: now[0]))
    wanted = {s.key for s in recorder.subscriptions()}
    seen = Seen()

    def tap(key: str, msg: Message, payload: bytes | None) -> None:
        if key in wanted:
            recorder.on_message(key, msg, payload)
            now[0] = max(now[0], msg.stamp)
            live.on_message(key, msg, payload)
        if isinstance(msg, GroundTruth) and key == keys.truth:
            seen.truth.append(msg)
        elif isinstance(msg, TrajectoryEstimate) and key == keys.estimate and msg.valid:
            seen.estimates.append(msg)
        elif isinstance(msg, CameraFrameHeader) and key == keys.camera_frame and payload:
            seen.frames += 1
        elif (isinstance(msg, JointState) and key == keys.joint_state
              and msg.step % recorder.joints_every == 0):
            seen.joints.append(msg)

    bus.taps.append(tap)
    bus.run_episode(ThrowGenerator(world=WorldConfig()).sample(SEED))
    for r in (rec, live_rec):
        r.flush()
        r.disconnect()
    return Run(RrdReader(path).stream().collect(), seen, path,
               RrdReader(live_path).stream().collect(), now[0])


def rows(store: ChunkStore, entity: str, column: str) -> list[tuple[int, Any]]:
    """(sim_time [ns], value) of every logged row of ``entity``, in sim-time order."""
    out: list[tuple[int, Any]] = []
    for chunk in store.stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        times = batch.column("sim_time").cast("int64").to_pylist()
        out += list(zip(times, batch.column(column).to_pylist(), strict=True))
    return sorted(out, key=lambda r: r[0])  # stable: logging order kept at equal times


def entities(store: ChunkStore) -> dict[str, int]:
    """Number of rows per entity path."""
    n: dict[str, int] = defaultdict(int)
    for chunk in store.stream():
        n[chunk.entity_path] += chunk.num_rows
    return dict(n)


def test_expected_entities_present(run: Run) -> None:
    """The recording holds the world, camera, plot and event entities the blueprint shows."""
    got = entities(run.store)
    for entity in ("/world/ball_truth", "/world/estimates", "/world/catch_point",
                   "/world/goal_plane", "/world/camera", "/camera/image", "/camera/roi",
                   "/camera/detection", "/plots/estimator/residual", "/events"):
        assert got.get(entity, 0) > 0, f"{entity} missing; have {sorted(got)}"


def test_ball_positions_equal_ground_truth(run: Run) -> None:
    """/world/ball_truth has one row per GroundTruth, at its stamp, with its ball position."""
    logged = rows(run.store, "/world/ball_truth", "Points3D:positions")
    assert len(logged) == len(run.seen.truth) > 0
    t_ns = np.array([t for t, _ in logged])
    pos = np.array([p[0] for _, p in logged])
    np.testing.assert_array_equal(t_ns, [round(m.stamp * 1e9) for m in run.seen.truth])
    np.testing.assert_allclose(pos, [m.ball_pos for m in run.seen.truth], atol=1e-5)


def test_one_estimate_row_per_valid_update(run: Run) -> None:
    """/world/estimates and /world/catch_point get one row per valid estimator update."""
    assert run.seen.estimates, "the throw produced no valid estimate"
    strips = rows(run.store, "/world/estimates", "LineStrips3D:strips")
    points = rows(run.store, "/world/catch_point", "Points3D:positions")
    assert len(strips) == len(points) == len(run.seen.estimates)
    np.testing.assert_allclose([p[0] for _, p in points],
                               [e.catch_point for e in run.seen.estimates], atol=1e-5)
    first = np.array(strips[0][1][0])  # the first strip's points, starting at p0
    np.testing.assert_allclose(first[0], run.seen.estimates[0].p0, atol=1e-5)


def test_image_frames_present(run: Run) -> None:
    """Every image_every-th camera frame is logged as a JPEG on /camera/image."""
    images = rows(run.store, "/camera/image", "EncodedImage:blob")
    assert len(images) == run.seen.frames // 2 > 0
    blob = bytes(images[0][1][0])
    assert blob[:2] == b"\xff\xd8"  # JPEG start-of-image marker
    types = rows(run.store, "/camera/image", "EncodedImage:media_type")
    assert types[0][1] == ["image/jpeg"]


def test_dataframe_view_matches(run: Run) -> None:
    """The dataframe view on sim_time returns the same ball positions (needs datafusion)."""
    pytest.importorskip("datafusion")
    df = run.store.reader(index="sim_time", contents=["/world/ball_truth"])
    table = df.select("sim_time", "/world/ball_truth:Points3D:positions").to_arrow_table()
    pos = np.array([p[0] for p in table.column(1).to_pylist()])
    assert table.num_rows == len(run.seen.truth)
    np.testing.assert_allclose(pos, [m.ball_pos for m in run.seen.truth], atol=1e-5)


def test_joints_with_units_truth_crossing_and_a_ring(run: Run) -> None:
    """Joints with units, the true crossing beside the estimate, the detection a ring.

    Joint positions and rates are logged under names with their units, the true goal-plane
    crossing beside the estimated one, the detection as an ellipse around the ball.
    """
    got = entities(run.store)
    for entity in ("/plots/joint_q/track_m", "/plots/joint_q/j3_rad",
                   "/plots/joint_qd/track_m_s", "/plots/joint_qd/j6_rad_s",
                   "/plots/catch/true_y", "/plots/catch/true_z", "/plots/catch/estimate_y"):
        assert got.get(entity, 0) > 0, f"{entity} missing"
    rings = rows(run.store, "/camera/detection", "Ellipses2D:half_sizes")
    assert rings and rings[0][1][0][0] == rings[0][1][0][1] > 0  # a circle of the ball's radius
    true_y = [v[0] for _, v in rows(run.store, "/plots/catch/true_y", "Scalars:scalars")]
    est_y = [v[0] for _, v in rows(run.store, "/plots/catch/estimate_y", "Scalars:scalars")]
    assert abs(est_y[-1] - true_y[-1]) < 0.05  # the last estimate is near the truth


def test_recording_is_a_few_large_chunks(run: Run) -> None:
    """Rows are batched: far fewer chunks than rows (it was ~10 000 tiny chunks a run)."""
    chunks = [c for c in run.store.stream() if not c.is_static]
    n_rows = sum(c.num_rows for c in chunks)
    assert n_rows > 1000 and len(chunks) < n_rows / 20


def test_sim_time_is_monotonic_over_throws(tmp_path: Path) -> None:
    """Two throws whose stamps both start at 0: the second is placed after the first."""
    path = tmp_path / "two.rrd"
    rec = open_recording(path)
    recorder = DashboardRecorder(Keys("smartsix"), rec)
    keys = Keys("smartsix")
    for throw in range(2):
        for i in range(100):
            recorder.on_message(keys.truth, GroundTruth(
                stamp=0.01 * i, seq=i, source="sim", ball_pos=(5.0, 0.0, 1.5),
                ball_vel=(-8.0, 0.0, 1.0), camera_pos=(0.9, 0.0, 1.3),
                camera_rot=((1, 0, 0), (0, 1, 0), (0, 0, 1)), glove_pos=(7.0, 0.0, 1.8),
                q=(0.0,) * 7, phase="flight", throw_id=throw + 1), None)
    rec.flush()
    rec.disconnect()
    store = RrdReader(path).stream().collect()
    times = []
    for chunk in store.stream():
        if chunk.entity_path == "/world/ball_truth" and not chunk.is_static:
            times += chunk.to_record_batch().column("sim_time").cast("int64").to_pylist()
    assert len(times) == 200 and len(set(times)) == 200
    assert sorted(times)[100] > sorted(times)[99] >= 0.99e9


def _matrix(translation: list[float] | None, quat_xyzw: list[float] | None) -> np.ndarray:
    """4x4 homogeneous transform of a logged Transform3D row (absent parts: identity)."""
    m = np.eye(4)
    if quat_xyzw is not None:
        x, y, z, w = quat_xyzw
        m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    if translation is not None:
        m[:3, 3] = translation
    return m


def _transforms(store: ChunkStore, entity: str, static: bool) -> list[tuple[int, str, str, Any]]:
    """(sim_time [ns] or -1, parent frame, child frame, 4x4) of the Transform3D rows."""
    out: list[tuple[int, str, str, Any]] = []
    for chunk in store.stream():
        if chunk.entity_path != entity or chunk.is_static != static:
            continue
        b = chunk.to_record_batch()
        names = b.schema.names
        n = b.num_rows
        times = (b.column("sim_time").cast("int64").to_pylist() if "sim_time" in names
                 else [-1] * n)
        col: dict[str, list[Any]] = {
            c: (b.column(f"Transform3D:{c}").to_pylist() if f"Transform3D:{c}" in names
                else [None] * n)
               for c in ("parent_frame", "child_frame", "translation", "quaternion")}
        for i in range(n):
            for k in range(len(col["child_frame"][i])):  # one row may hold several frames
                tr, q = col["translation"][i], col["quaternion"][i]
                out.append((times[i], col["parent_frame"][i][k], col["child_frame"][i][k],
                            _matrix(tr[k] if tr else None, q[k] if q else None)))
    return sorted(out, key=lambda r: r[0])


def test_robot_drawn_from_its_urdf_follows_the_joint_states(run: Run) -> None:
    """The URDF's links are drawn, and their transforms put the palm where the kinematics do.

    Rerun's URDF loader wrote the links' geometry and the fixed joint origins (static); for
    every joint state the dashboard was given (every ``joints_every``-th step) there is one
    transform per arm joint at its stamp. Chaining the logged transforms from the world
    entity's frame to the palm gives the pose that the project's own forward kinematics
    (:class:`services.robot.kinematics.RobotKinematics`) computes for that state's ``q``.
    """
    got = entities(run.store)
    for link in ("world", "carriage", "link_1", "link_2", "link_4", "link_6", "palm",
                 "palm_camera", "finger_link_0"):
        prefix = f"/world/smart_six_track/visual_geometries/{link}/"
        assert any(e.startswith(prefix) for e in got), f"no geometry for {link}"
    assert len(run.seen.joints) > 50
    fixed: dict[str, tuple[str, Any]] = {}
    for entity in ["/tf_static", *(e for e in got if e.startswith("/tf/"))]:
        for _, parent, child, m in _transforms(run.store, entity, static=True):
            fixed[child] = (parent, m)
    arm = ("track", "j1", "j2", "j3", "j4", "j5", "j6")
    moving = {j: _transforms(run.store, f"/tf/{j}", static=False) for j in arm}
    stamps = [round(m.stamp * 1e9) for m in run.seen.joints]
    for j in arm:
        assert [t for t, *_ in moving[j]] == stamps, f"/tf/{j}: not one row per joint state"
    kin = RobotKinematics()
    palms = []
    for i in range(0, len(run.seen.joints), 25):
        frames = dict(fixed)
        for j in arm:
            _, parent, child, m = moving[j][i]
            frames[child] = (parent, m)
        pose, frame = np.eye(4), "smartsix/palm"
        while frame != "tf#/world":
            parent, m = frames[frame]
            pose, frame = m @ pose, parent
        palm = {name: (rot, pos) for name, rot, pos in kin.fk_frames(run.seen.joints[i].q)}
        rot, pos = palm["palm"]
        np.testing.assert_allclose(pose[:3, 3], pos, atol=1e-5)
        np.testing.assert_allclose(pose[:3, :3], rot, atol=1e-5)
        palms.append(pos)
    travel = np.ptp(np.array(palms), axis=0)
    assert np.linalg.norm(travel) > 0.05  # the hand moved during the throw: a pose per state


def test_live_stream_is_thinned_to_few_entities(run: Run) -> None:
    """The live stream: three entities with rows (and the events), at most LIVE_HZ a second.

    Each entity costs the viewer a chunk per flush (a viewer on a software rasterizer
    ingests a few a frame), so the live stream's 3D scene is one entity, the catch point's
    plot another, the image the third, each at most ``LIVE_HZ`` rows a second of its clock
    (``LIVE_IMAGE_HZ`` images).
    """
    got = entities(run.live)
    temporal = {c.entity_path for c in run.live.stream() if not c.is_static}
    assert temporal == {"/world/live", "/camera/image", "/plots/catch", "/events"}, temporal
    bound = run.duration * LIVE_HZ + 2
    for entity in ("/world/live", "/plots/catch"):
        assert 0 < got[entity] <= bound, (entity, got[entity], bound)
    assert 0 < got["/camera/image"] <= run.duration * LIVE_IMAGE_HZ + 2
    full = entities(run.store)
    assert got["/world/live"] < full["/world/ball_truth"] / 3  # thinned, the file is not
    catch = [v for _, v in rows(run.live, "/plots/catch", "Scalars:scalars")]
    assert catch and all(len(v) == 4 for v in catch)  # estimate y, z and true y, z
    points = [v for _, v in rows(run.live, "/world/live", "Points3D:positions")]
    strips = [v for _, v in rows(run.live, "/world/live", "LineStrips3D:strips")]
    assert sum(len(v) == 1 for v in points) == 1  # the warm-up's dot (at sim time 0)
    points = [v for v in points if len(v) > 1]
    assert points and all(3 <= len(v) <= 4 for v in points)  # ball, glove, camera (catch)
    assert max(len(v) for v in points) == 4  # the latest catch point, once estimated
    assert strips and max(len(v) for v in strips) == 2  # the arm and the estimate
