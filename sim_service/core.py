"""The simulation core: MuJoCo world, C4G-like joint servos, finger servos, ball, pitcher.

Pure: no I/O, no clock reads, nothing blocks; time is the count of physics substeps. Given the
same config (seed) and the same calls, two cores produce identical states and images.

Per physics substep (``timestep``, 0.5 ms; ``control_period`` = 4 substeps):

1. the arm and track follow their references through a second-order servo per joint
   (natural frequency ``servo_bandwidth_hz``, damping ``servo_damping``, velocity feed-forward),
   acceleration, velocity and position clamped to the joint limits; their qpos/qvel are written
   into MuJoCo (kinematic drive: the C4G compensates the dynamics). The reference of a control
   period is (q_ref, qd_ref) at its start, extrapolated linearly: q_ref + qd_ref * tau;
2. the fingers are MuJoCo position actuators, torque-limited, with back-EMF damping;
3. the held ball follows the pitcher's glove (mocap); once released it is free and feels the
   drag force F = -m k |v| v (``xfrc_applied``), so a = g - k |v| v;
4. a camera frame is rendered at the substep nearest each exposure time n / fps, with the
   current ROI and the current (smoothly varied) lighting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import mujoco
import numpy as np
import numpy.typing as npt

from schemas.errors import SafetyError
from services.quintic import Quintic
from services.robot.description import FINGER_NAMES, JOINT_NAMES, limits
from services.robot.mjcf import CV_TO_MJ_CAMERA
from services.world import WorldConfig
from sim_service.camera import PalmCamera, Roi, clamp_roi
from sim_service.config import SimConfig
from sim_service.judge import Judge, ThrowOutcome
from sim_service.world import (
    BALL_BODY,
    BALL_GEOM,
    BALL_JOINT,
    FINGER_ACTUATORS,
    GLOVE_BODY,
    LIGHT_PREFIX,
    build_world_mjcf,
)

if TYPE_CHECKING:
    from sim_service.throws import ThrowSpec

NDArrayF = npt.NDArray[np.float64]
Phase = Literal["idle", "windup", "flight", "settling"]


@dataclass(frozen=True)
class Frame:
    """One camera image: ``exposure_time`` is the simulated time of the rendered state [s]."""

    number: int  # frame n, exposed at about n / fps after reset
    exposure_time: float  # [s]
    roi: Roi  # (x0, y0, w, h) [px] window of the full frame
    image: npt.NDArray[np.uint8]  # (h, w, 3) RGB, u right, v down


@dataclass(frozen=True)
class SimHand:
    """Finger angles [rad] (0 = straight, open < 0 < closed) and how closed the hand is."""

    finger_angles: NDArrayF  # (4,) [rad]
    closed_fraction: float  # [-] 0 open .. 1 fully closed (mean over the fingers)
    commanded_close: bool


@dataclass(frozen=True)
class Truth:
    """Ground truth at the current time (for judging and the dashboard only)."""

    time: float  # [s]
    ball_pos: NDArrayF  # [m] world
    ball_vel: NDArrayF  # [m/s] world
    camera_pos: NDArrayF  # [m] world
    camera_rot: NDArrayF  # (3, 3) world <- camera (OpenCV axes)
    glove_pos: NDArrayF  # [m] world
    ball_held_by_pitcher: bool
    release_time: float | None  # [s] None before release
    phase: Phase


def quintic(p0: NDArrayF, v0: NDArrayF, a0: NDArrayF, p1: NDArrayF, v1: NDArrayF,
            a1: NDArrayF, duration: float) -> NDArrayF:
    """Coefficients (6, 3) c_0..c_5 of p(s) = sum c_i s^i meeting the boundary states at 0, T.

    The controller's Eq. (12)-(13) (:class:`services.quintic.Quintic`), in local time.
    """
    return Quintic.plan(0.0, duration, p0, v0, a0, p1, v1, a1, min_duration=1e-9).coeffs


def _poly(c: NDArrayF, s: float) -> tuple[NDArrayF, NDArrayF]:
    powers = s ** np.arange(6)
    dpowers = np.array([0.0, 1.0, 2 * s, 3 * s**2, 4 * s**3, 5 * s**4])
    return powers @ c, dpowers @ c


class GlovePath:
    """The pitcher's glove (hand) path: wind-up, swing on the arm's arc, follow-through.

    1. Wind-up: a quintic from rest at ``start`` to rest at the hold point.
    2. Swing (``accel_time``): a quintic from rest at the hold point to the release state:
       position and velocity exactly the throw's release state, and acceleration the
       centripetal one of a hand moving on the arm's arc, ``a_c = |v0|^2 / R n``, where R is
       ``arc_radius`` and n the unit vector of ``turn_dir`` made perpendicular to v0 (down,
       for an overhand throw: the shoulder is below and behind the hand). The ball, held,
       shares this acceleration; at release the hand stops pushing it and the ball's
       acceleration jumps to g - k |v| v, while the hand's stays continuous.
    3. Follow-through (s = t - release_time >= 0): the hand keeps going round the arc (a
       circle of radius R in the plane of v0 and n, constant curvature 1 / R, so its velocity
       turns towards n at the angular rate |v| / R) while it slows to rest with the speed
       profile ``|v|(s) = |v0| (1 + s / tau) exp(-s / tau)``, tau = ``stop_time``. The speed
       and its first derivative are continuous at release (|v| = |v0|, d|v|/ds = 0), so the
       velocity and the acceleration of the hand are continuous there. The arc length
       travelled is ``L(s) = |v0| tau (2 - (2 + s / tau) exp(-s / tau))`` (2 |v0| tau in
       all), the angle turned ``L / R``.

    Accelerations this implies (|v0| = 8.1-10.1 m/s for the standard throws, R = 0.65 m,
    tau = 0.06 s): normal |v|^2 / R = 101-157 m/s^2 at release (the largest of the whole
    path, swing included), decreasing as the hand slows; tangential (braking)
    |v0| / tau x exp(-x), x = s / tau, at most |v0| / (e tau) = 50-62 m/s^2 at s = tau. The
    follow-through takes about 0.2 s (|v| < 0.16 |v0|) over 2 |v0| tau = 1.0-1.2 m of arc
    (an 86-107 deg turn). (The straight-line stop it replaces braked at |v0| / tau =
    135-168 m/s^2 from the release on, along the ball's own line, so the ball left the
    glove almost straight along the camera's axis.) A wrist flick, which would move the
    hand faster still relative to the ball, is not modelled: the conservative choice for
    the vision's held / thrown test.
    """

    def __init__(self, start: NDArrayF, t0: float, release_time: float, release_pos: NDArrayF,
                 release_vel: NDArrayF, accel_time: float, stop_time: float,
                 arc_radius: float = 0.65,
                 turn_dir: tuple[float, float, float] = (0.0, 0.0, -1.0)) -> None:
        """Plan the path from ``start`` (at rest at t0) to the release state at release_time.

        Args:
            start: glove position at t0 [m], at rest.
            t0: start of the wind-up [s].
            release_time: [s].
            release_pos: ball (= glove) position at release [m].
            release_vel: ball (= glove) velocity at release [m/s].
            accel_time: duration of the final swing [s].
            stop_time: time constant tau of the follow-through's speed decay [s].
            arc_radius: radius R of the hand's arc at and after release [m].
            turn_dir: direction the hand's velocity turns towards after release (world; only
                its part perpendicular to the release velocity counts).
        """
        z = np.zeros(3)
        self.t0 = t0
        self.release_time = release_time
        self.release_pos = release_pos
        self.release_vel = release_vel
        self.stop_time = stop_time
        self.arc_radius = arc_radius
        self.speed0 = float(np.linalg.norm(release_vel))  # [m/s]
        self.tangent, self.normal = _arc_frame(release_vel, np.asarray(turn_dir, dtype=float))
        self.release_acc = self.speed0**2 / arc_radius * self.normal  # [m/s^2] centripetal
        self.accel_time = min(accel_time, release_time - t0)
        self.swing_start = release_time - self.accel_time
        hold = release_pos - release_vel * self.accel_time / 2.0
        self.hold = hold if self.accel_time > 0 else release_pos
        self._windup = (quintic(start, z, z, self.hold, z, z, self.swing_start - t0)
                        if self.swing_start - t0 > 1e-9 else None)
        self._swing = (quintic(self.hold, z, z, release_pos, release_vel, self.release_acc,
                               self.accel_time)
                       if self.accel_time > 1e-9 else None)

    def state(self, t: float) -> tuple[NDArrayF, NDArrayF]:
        """Glove position [m] and velocity [m/s] at time t."""
        if t <= self.swing_start:
            if self._windup is None:
                return self.hold.copy(), np.zeros(3)
            return _poly(self._windup, max(t - self.t0, 0.0))
        if t <= self.release_time and self._swing is not None:
            return _poly(self._swing, t - self.swing_start)
        x = (t - self.release_time) / self.stop_time
        e = math.exp(-x)
        speed = self.speed0 * (1.0 + x) * e  # [m/s]
        length = self.speed0 * self.stop_time * (2.0 - (2.0 + x) * e)  # [m] arc travelled
        r = self.arc_radius
        th = length / r  # [rad] angle turned
        pos = self.release_pos + r * (math.sin(th) * self.tangent
                                      + (1.0 - math.cos(th)) * self.normal)
        return pos, speed * (math.cos(th) * self.tangent + math.sin(th) * self.normal)

    def acceleration(self, t: float) -> NDArrayF:
        """Glove acceleration [m/s^2] at time t (analytic; for checks and tests)."""
        if t <= self.swing_start:
            if self._windup is None:
                return np.zeros(3)
            return _poly_acc(self._windup, max(t - self.t0, 0.0))
        if t <= self.release_time and self._swing is not None:
            return _poly_acc(self._swing, t - self.swing_start)
        x = (t - self.release_time) / self.stop_time
        e = math.exp(-x)
        speed = self.speed0 * (1.0 + x) * e
        length = self.speed0 * self.stop_time * (2.0 - (2.0 + x) * e)
        th = length / self.arc_radius
        u_t = math.cos(th) * self.tangent + math.sin(th) * self.normal  # along the velocity
        u_n = -math.sin(th) * self.tangent + math.cos(th) * self.normal  # towards the centre
        a_t = -self.speed0 / self.stop_time * x * e  # [m/s^2] d|v|/dt
        return np.asarray(a_t * u_t + speed**2 / self.arc_radius * u_n, dtype=np.float64)


def _arc_frame(v: NDArrayF, turn_dir: NDArrayF) -> tuple[NDArrayF, NDArrayF]:
    """Unit tangent (along v) and unit normal (turn_dir made perpendicular to it)."""
    speed = float(np.linalg.norm(v))
    t = v / speed if speed > 1e-12 else np.array([1.0, 0.0, 0.0])
    n = turn_dir - float(turn_dir @ t) * t
    if float(np.linalg.norm(n)) < 1e-6:  # turn_dir along v: any perpendicular will do
        axis = np.eye(3)[int(np.argmin(np.abs(t)))]
        n = axis - float(axis @ t) * t
    return t, n / float(np.linalg.norm(n))


def _poly_acc(c: NDArrayF, s: float) -> NDArrayF:
    ddpowers = np.array([0.0, 0.0, 2.0, 6 * s, 12 * s**2, 20 * s**3])
    return np.asarray(ddpowers @ c, dtype=np.float64)


class SimCore:
    """The simulated world, stepped one control period at a time."""

    def __init__(self, cfg: SimConfig | None = None, render: bool = True, *,
                 world: WorldConfig) -> None:
        """Build the MuJoCo model.

        Args:
            cfg: simulation config (defaults if None).
            render: produce camera frames in :meth:`step` (False for fast physics-only runs).
            world: gravity, the ball (radius, mass, drag) and the goal plane: the truth the
                ball obeys (no default: the run's world, ``services.world.world_from``).
        """
        self.cfg = cfg or SimConfig()
        self.world = world
        self.render_enabled = render
        self.model = mujoco.MjModel.from_xml_string(build_world_mjcf(self.cfg, self.world))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._arm_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in JOINT_NAMES])
        self._arm_vadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in JOINT_NAMES])
        self._fing_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in FINGER_NAMES])
        self._fing_act = np.array([m.actuator(n).id for n in FINGER_ACTUATORS])
        jb = m.joint(BALL_JOINT).id
        self._ball_q = int(m.jnt_qposadr[jb])
        self._ball_v = int(m.jnt_dofadr[jb])
        self._ball_body = m.body(BALL_BODY).id
        self._ball_geom = m.geom(BALL_GEOM).id
        self._glove_mocap = int(m.body_mocapid[m.body(GLOVE_BODY).id])
        self._pitcher_mocap = int(m.body_mocapid[m.body("pitcher").id])
        self._lights = [m.light(f"{LIGHT_PREFIX}{i}").id for i in range(self.cfg.lighting.n_lights)]
        self._light_base = m.light_diffuse[self._lights].copy()
        self.q_min, self.q_max, self.qd_max, self.qdd_max = limits(self.world.robot)
        self.home_q = np.array(self.world.robot.home_q)
        self.dt = self.cfg.timestep
        self._wn = 2.0 * math.pi * self.cfg.servo_bandwidth_hz  # [rad/s]
        self._zeta = self.cfg.servo_damping
        self._camera: PalmCamera | None = None
        self._rng = np.random.default_rng(self.cfg.seed)
        self._scene_defaults()
        self.judge = Judge(
            palm_side=self.world.robot.palm_side, ball_radius=self.world.ball.radius_m,
            hold_time=self.cfg.hold_time,
            hand_depth=self.world.robot.finger_length + self.world.ball.radius_m,
            goal=self.world.goal,
        )
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, q0: npt.ArrayLike | None = None, seed: int | None = None) -> None:
        """Robot at ``q0`` (home if None) at rest, fingers open, ball in the glove, time 0.

        Args:
            q0: initial joint vector (7) inside the limits.
            seed: re-seed lighting and noise (None: continue the current random stream).

        Raises:
            SafetyError: q0 has the wrong shape or lies outside the joint limits.
        """
        q = self.home_q.copy() if q0 is None else np.asarray(q0, dtype=np.float64).copy()
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise SafetyError(f"q0 must be 7 finite values, got {q}")
        if np.any(q < self.q_min) or np.any(q > self.q_max):
            raise SafetyError(f"q0 {q} outside the joint limits")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._k = 0  # substeps since reset
        self._q = q
        self._qd = np.zeros(7)
        self._q_ref = q.copy()
        self._qd_ref = np.zeros(7)
        self._violation = False
        self._hand_close = False
        open_angle = self.world.robot.finger_open
        d.qpos[self._fing_qadr] = open_angle
        d.ctrl[self._fing_act] = open_angle
        self._glove: GlovePath | None = None
        self._released = False
        self._release_time: float | None = None
        self._hold_pos = np.array([self.cfg.pitcher_x - 0.4, 0.2, 1.3])
        self._set_glove(self._hold_pos, np.zeros(3))
        d.mocap_pos[self._pitcher_mocap] = (self.cfg.pitcher_x, 0.45, 0.0)
        self._write_arm()
        self._hold_ball()
        self._roi: Roi = self._default_roi()
        self._next_frame = 0
        self.frames_dropped = 0
        self.acquiring = True  # the camera exposes frames (set_acquiring)
        self._new_lighting()
        self.judge.reset(None)
        mujoco.mj_forward(m, d)

    def _default_roi(self) -> Roi:
        c = self.cfg.camera
        s = c.roi_size
        return clamp_roi((round(c.cx - s / 2), round(c.cy - s / 2), s, s),
                         c.width, c.height)

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return self._k * self.dt

    def joint_state(self) -> tuple[NDArrayF, NDArrayF]:
        """Measured joint positions [m, rad] and velocities (7 each), copies."""
        return self._q.copy(), self._qd.copy()

    def hand_state(self) -> SimHand:
        """Finger angles and closed fraction."""
        r = self.world.robot
        a = np.array(self.data.qpos[self._fing_qadr])
        frac = np.clip((a - r.finger_open) / (r.finger_closed - r.finger_open), 0.0, 1.0)
        return SimHand(a, float(np.mean(frac)), self._hand_close)

    def camera_pose(self) -> tuple[NDArrayF, NDArrayF]:
        """World <- camera rotation (OpenCV axes) and camera origin [m], from MuJoCo."""
        cam = self._cam_id
        r = self.data.cam_xmat[cam].reshape(3, 3) @ CV_TO_MJ_CAMERA
        return np.array(r), np.array(self.data.cam_xpos[cam])

    @property
    def _cam_id(self) -> int:
        return int(self.model.camera("palm_camera").id)

    def truth(self) -> Truth:
        """Ball, camera and glove state; held or released; release time; phase."""
        d = self.data
        r, c = self.camera_pose()
        if self._glove is None:
            phase: Phase = "idle"
        elif not self._released:
            phase = "windup"
        elif not self.judge.arrived:
            phase = "flight"
        else:
            phase = "settling"
        return Truth(
            time=self.time,
            ball_pos=np.array(d.qpos[self._ball_q:self._ball_q + 3]),
            ball_vel=np.array(d.qvel[self._ball_v:self._ball_v + 3]),
            camera_pos=c, camera_rot=r,
            glove_pos=np.array(d.mocap_pos[self._glove_mocap]),
            ball_held_by_pitcher=not self._released,
            release_time=self._release_time,
            phase=phase,
        )

    def outcome(self) -> ThrowOutcome | None:
        """The judge's decision for the current throw, None until decided."""
        return self.judge.outcome()

    def limit_violation(self) -> bool:
        """Whether the last step's reference left the position or velocity limits."""
        return self._violation

    def set_acquiring(self, on: bool) -> None:
        """Start or stop the camera's exposures (until :meth:`reset`, which starts them).

        Stopped, the exposure times pass without a frame (and without a frame number: the
        next frame is numbered by its exposure time, as if dropped).
        """
        self.acquiring = bool(on)

    def set_roi(self, roi: Roi | None) -> None:
        """Window of the following frames (clamped into the frame); None: the full frame."""
        c = self.cfg.camera
        self._roi = (0, 0, c.width, c.height) if roi is None else clamp_roi(roi, c.width, c.height)

    # ------------------------------------------------------------------ throw
    def stance_shift(self, release_x: float) -> float:
        """How far [m] along x the pitcher stands from ``pitcher_x`` for a release at x.

        The release lies ``pitcher_reach_min`` to ``pitcher_reach_max`` in front of the
        pitcher's stance (the hand's reach, leaning forward or back): a release inside
        that band is thrown from ``pitcher_x`` (0: the standard campaign's releases all
        are), one outside moves the stance with it, so that a shorter or longer throw is
        thrown from nearer or further and the glove's wind-up starts as far from the
        release as a standard throw's does (not a lunge of a metre towards the robot).
        """
        c = self.cfg
        ahead = c.pitcher_x - release_x  # [m] release in front of the standard stance
        if ahead > c.pitcher_reach_max:
            return release_x + c.pitcher_reach_max - c.pitcher_x
        if ahead < c.pitcher_reach_min:
            return release_x + c.pitcher_reach_min - c.pitcher_x
        return 0.0

    def start_throw(self, spec: ThrowSpec) -> None:
        """The pitcher winds up for ``spec.windup_s`` and releases at the spec's state.

        The world's drag constant (``world.ball.drag_k``) is the one the ball feels. The
        wind-up starts from the glove's place moved along x by :meth:`stance_shift`; the
        scene of ``spec.conditions`` (light, blur, noise, frame drops, ball radius) holds
        for the whole throw (none: the config's).
        """
        t0 = self.time
        rel_pos = np.array(spec.release_pos, dtype=np.float64)
        rel_vel = np.array(spec.release_vel, dtype=np.float64)
        start = np.array(self.data.mocap_pos[self._glove_mocap])
        shift = self.stance_shift(float(rel_pos[0]))
        if shift != 0.0:
            start[0] += shift
        self._apply_scene(spec)
        c = self.cfg
        self._glove = GlovePath(start, t0, t0 + float(spec.windup_s), rel_pos, rel_vel,
                                c.release_accel_time, c.glove_stop_time, c.glove_arc_radius,
                                c.glove_turn_dir)
        self._released = False
        self._release_time = None
        hold = self._glove.hold
        self.data.mocap_pos[self._pitcher_mocap] = (hold[0] + 0.45, hold[1] + 0.3, 0.0)
        self._new_lighting()
        self.judge.reset(self._glove.release_time)
        if float(spec.windup_s) <= 0.0:
            self._release(t0)
        else:
            self._set_glove(*self._glove.state(t0))
            self._hold_ball()
        mujoco.mj_forward(self.model, self.data)

    def _scene_defaults(self) -> None:
        """The scene of the config: no light scale, no blur, the camera's noise, no drops."""
        self.light_scale = 1.0
        self.blur_px = 0.0
        self.pixel_noise = self.cfg.camera.pixel_noise_sigma
        self.frame_drop_prob = 0.0
        self.ball_radius = self.world.ball.radius_m

    def _apply_scene(self, spec: ThrowSpec) -> None:
        """Take the scene of a throw's conditions (every value set: none carries over)."""
        self._scene_defaults()
        cond = spec.conditions
        if cond is not None:
            self.light_scale = cond.light_scale
            self.blur_px = cond.blur_px
            self.pixel_noise = cond.pixel_noise
            self.frame_drop_prob = cond.frame_drop_prob
            self.ball_radius = cond.ball_radius_m
        m, g = self.model, self._ball_geom
        r = self.ball_radius
        if float(m.geom_size[g][0]) != r:  # collision, broad phase and rendering alike
            m.geom_size[g][0] = r
            m.geom_rbound[g] = r
            m.geom_aabb[g][3:] = r
        self.judge.ball_radius = r
        self.judge.hand_depth = self.world.robot.finger_length + r

    def _set_glove(self, p: NDArrayF, v: NDArrayF) -> None:
        self.data.mocap_pos[self._glove_mocap] = p
        self._glove_vel = v

    def _hold_ball(self) -> None:
        d = self.data
        d.qpos[self._ball_q:self._ball_q + 3] = d.mocap_pos[self._glove_mocap]
        d.qpos[self._ball_q + 3:self._ball_q + 7] = (1.0, 0.0, 0.0, 0.0)
        d.qvel[self._ball_v:self._ball_v + 3] = self._glove_vel
        d.qvel[self._ball_v + 3:self._ball_v + 6] = 0.0

    def _release(self, t: float) -> None:
        """Free the ball at time t >= release time, propagating the release state to t."""
        g = self._glove
        if g is None:
            return
        s = t - g.release_time  # [s] 0 <= s < dt
        v = g.release_vel
        a = self.world.g - self.world.ball.drag_k * np.linalg.norm(v) * v
        d = self.data
        d.qpos[self._ball_q:self._ball_q + 3] = g.release_pos + v * s + 0.5 * a * s * s
        d.qpos[self._ball_q + 3:self._ball_q + 7] = (1.0, 0.0, 0.0, 0.0)
        # Semi-implicit Euler adds a dt t / 2 to positions under an acceleration a; starting
        # from the half-step velocity v - a dt / 2 makes the sampled positions exact to O(dt^2).
        d.qvel[self._ball_v:self._ball_v + 3] = v + a * (s - 0.5 * self.dt)
        d.qvel[self._ball_v + 3:self._ball_v + 6] = 0.0
        self._released = True
        self._release_time = g.release_time
        self._set_glove(*g.state(t))

    # ------------------------------------------------------------------ step
    def step(self, q_ref: npt.ArrayLike, qd_ref: npt.ArrayLike, hand_close: bool,
             brake: bool = False) -> list[Frame]:
        """Advance one control period.

        Args:
            q_ref: joint position reference (7) at the start of the period [m, rad].
            qd_ref: joint velocity reference (7) [m/s, rad/s] (feed-forward, extrapolation).
            hand_close: True closes the fingers, False opens them.
            brake: the servo watchdog's defined stop (no fresh reference): the references
                are ignored and every joint decelerates to rest at its own acceleration
                limit (what the C4G does on missing cycles).

        Returns:
            The camera frames exposed during the period (usually 0 or 1).

        Raises:
            SafetyError: a reference has the wrong shape or is not finite.
        """
        qr = np.asarray(q_ref, dtype=np.float64)
        qdr = np.asarray(qd_ref, dtype=np.float64)
        if qr.shape != (7,) or qdr.shape != (7,):
            raise SafetyError(f"references must have shape (7,), got {qr.shape}, {qdr.shape}")
        if not (np.all(np.isfinite(qr)) and np.all(np.isfinite(qdr))):
            raise SafetyError("references must be finite")
        self._violation = not brake and bool(np.any(qr < self.q_min) or np.any(qr > self.q_max)
                                             or np.any(np.abs(qdr) > self.qd_max))
        self._hand_close = bool(hand_close)
        self.judge.hand_command(self.time, self._hand_close)
        r = self.world.robot
        self.data.ctrl[self._fing_act] = r.finger_closed if hand_close else r.finger_open
        frames: list[Frame] = []
        self._maybe_render(frames)
        for j in range(self.cfg.substeps):
            self._substep(qr + qdr * (j * self.dt), qdr, brake)
            self._maybe_render(frames)
        self._sync_kinematics()
        r_wc, c_w = self.camera_pose()
        self.judge.update(self.time, self.data.qpos[self._ball_q:self._ball_q + 3],
                          r_wc, c_w, self._hand_close)
        return frames

    def _servo(self, q_target: NDArrayF, qd_target: NDArrayF) -> None:
        """One substep of the joint servos (second order, velocity feed-forward, limited).

        Unsaturated this is q'' = wn^2 e + 2 zeta wn (qd_ref - qd), written in cascade form
        qd_des = qd_ref + wn / (2 zeta) e, q'' = 2 zeta wn (qd_des - qd); the position
        correction is capped at the braking speed sqrt(2 qdd_max |e|) so that a saturated
        joint does not overshoot (no limit cycle), then qd_des, q'' and q are clamped.
        """
        dt = self.dt
        e = q_target - self._q
        corr = self._wn / (2.0 * self._zeta) * e  # [rad/s] linear correction
        brake = np.sqrt(2.0 * 0.8 * self.qdd_max * np.abs(e))  # [rad/s] braking speed
        qd_des = np.clip(qd_target + np.clip(corr, -brake, brake), -self.qd_max, self.qd_max)
        acc = np.clip(2.0 * self._zeta * self._wn * (qd_des - self._qd),
                      -self.qdd_max, self.qdd_max)
        qd = np.clip(self._qd + acc * dt, -self.qd_max, self.qd_max)
        q = self._q + qd * dt
        low, high = q < self.q_min, q > self.q_max
        q = np.clip(q, self.q_min, self.q_max)
        qd[low | high] = 0.0
        self._q, self._qd = q, qd

    def _brake(self) -> None:
        """One substep of the defined stop: each joint slows at its acceleration limit."""
        dt = self.dt
        speed = np.maximum(np.abs(self._qd) - self.qdd_max * dt, 0.0)
        qd = np.sign(self._qd) * speed
        q = self._q + 0.5 * (self._qd + qd) * dt
        low, high = q < self.q_min, q > self.q_max
        q = np.clip(q, self.q_min, self.q_max)
        qd[low | high] = 0.0
        self._q, self._qd = q, qd

    def _write_arm(self) -> None:
        self.data.qpos[self._arm_qadr] = self._q
        self.data.qvel[self._arm_vadr] = self._qd

    def _substep(self, q_target: NDArrayF, qd_target: NDArrayF, brake: bool = False) -> None:
        d = self.data
        self._write_arm()
        if self._released:
            v = d.qvel[self._ball_v:self._ball_v + 3]
            f = -self.world.ball.mass_kg * self.world.ball.drag_k * np.linalg.norm(v) * v
            d.xfrc_applied[self._ball_body, :3] = f
        else:
            d.xfrc_applied[self._ball_body, :3] = 0.0
        mujoco.mj_step(self.model, d)
        self._k += 1
        if brake:
            self._brake()
        else:
            self._servo(q_target, qd_target)
        t = self.time
        if self._glove is not None:
            if not self._released and t >= self._glove.release_time - 1e-12:
                self._release(t)
            else:
                self._set_glove(*self._glove.state(t))
                if not self._released:
                    self._hold_ball()

    def _sync_kinematics(self) -> None:
        """Make positions of bodies, geoms and cameras consistent with qpos at this time."""
        self._write_arm()
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    # ------------------------------------------------------------------ camera
    def _maybe_render(self, frames: list[Frame]) -> None:
        if not (self.render_enabled and self.acquiring):
            return
        fps_dt = self.cfg.camera.fps * self.dt
        while math.floor(self._next_frame / fps_dt + 0.5) == self._k:
            if self.frame_drop_prob > 0.0 and self._rng.random() < self.frame_drop_prob:
                self.frames_dropped += 1  # never delivered: a gap in the frame numbers
                self._next_frame += 1
                continue
            self._sync_kinematics()
            self._update_lights(self.time)
            if self._camera is None:
                self._camera = PalmCamera(self.model, self.data, self.cfg)
            img = self._camera.render(self._roi, self._rng, blur_px=self.blur_px,
                                      noise_sigma=self.pixel_noise)
            frames.append(Frame(self._next_frame, self.time, self._roi, img))
            self._next_frame += 1
        while math.floor(self._next_frame / fps_dt + 0.5) < self._k:
            self._next_frame += 1  # exposures skipped (e.g. rendering turned on late)

    def render_full(self) -> npt.NDArray[np.uint8]:
        """Render the full frame at the current state (no noise), e.g. for a dashboard."""
        self._sync_kinematics()
        self._update_lights(self.time)
        if self._camera is None:
            self._camera = PalmCamera(self.model, self.data, self.cfg)
        return self._camera.render(None)

    def place_ball(self, p: npt.ArrayLike) -> None:
        """Put the ball at rest at ``p`` (world) and free it from the glove (benches, tests)."""
        d = self.data
        d.qpos[self._ball_q:self._ball_q + 3] = np.asarray(p, dtype=float)
        d.qvel[self._ball_v:self._ball_v + 6] = 0.0
        self._released = True
        self._sync_kinematics()

    def place_glove(self, p: npt.ArrayLike) -> None:
        """Put the pitcher's glove (its hold point) at ``p`` (world; benches, tests)."""
        self._set_glove(np.asarray(p, dtype=float), np.zeros(3))
        self._sync_kinematics()

    def render_window(self, roi: Roi | None, light_scale: float = 1.0,
                      noise: bool = True) -> npt.NDArray[np.uint8]:
        """Render one frame now with all varying lights scaled by ``light_scale``."""
        self._sync_kinematics()
        self.model.light_diffuse[self._lights] = self._light_base * light_scale
        if self._camera is None:
            self._camera = PalmCamera(self.model, self.data, self.cfg)
        return self._camera.render(roi, self._rng if noise else None)

    def _new_lighting(self) -> None:
        """Draw new smooth lighting variations (between throws)."""
        n = len(self._lights)
        lc = self.cfg.lighting
        self._light_freq = self._rng.uniform(0.5, 1.5, size=(n, 3)) / lc.period  # [1/s]
        self._light_phase = self._rng.uniform(0.0, 2 * math.pi, size=(n, 3))
        w = self._rng.uniform(0.2, 1.0, size=(n, 3))
        self._light_weight = w / w.sum(axis=1, keepdims=True)
        self._light_t0 = self._rng.uniform(0.0, 100.0)

    def light_factors(self, t: float) -> NDArrayF:
        """Diffuse scale of each varying light at time t (1 +- variation, x light_scale)."""
        s = np.sin(2 * math.pi * self._light_freq * (t + self._light_t0) + self._light_phase)
        var = self.cfg.lighting.variation
        f = 1.0 + var * np.sum(self._light_weight * s, axis=1)
        return np.asarray(f * self.light_scale if self.light_scale != 1.0 else f)

    def _update_lights(self, t: float) -> None:
        f = self.light_factors(t)
        self.model.light_diffuse[self._lights] = self._light_base * f[:, None]

    # ------------------------------------------------------------------ hand
    def measure_closing_time(self, timeout: float = 2.0) -> float:
        """Time [s] for the fingers to go from open (at rest) to closed, nothing in the hand.

        Runs the finger dynamics alone on a scratch copy of the state (the core's state is
        untouched); closed = every finger within ``hand.closed_tolerance`` of its closed angle.
        """
        m = self.model
        d = mujoco.MjData(m)
        d.qpos[self._arm_qadr] = self.home_q
        d.qpos[self._fing_qadr] = self.world.robot.finger_open
        d.qpos[self._ball_q:self._ball_q + 3] = (50.0, 50.0, 1.0)  # far away
        d.ctrl[self._fing_act] = self.world.robot.finger_closed
        goal = self.world.robot.finger_closed - self.cfg.hand.closed_tolerance
        n = int(timeout / self.dt)
        for k in range(n):
            d.qpos[self._arm_qadr] = self.home_q
            d.qvel[self._arm_vadr] = 0.0
            mujoco.mj_step(m, d)
            if np.all(d.qpos[self._fing_qadr] >= goal):
                return (k + 1) * self.dt
        return float("inf")

    def close(self) -> None:
        """Release the renderers."""
        if self._camera is not None:
            self._camera.close()
            self._camera = None
