"""Configuration of the simulated world: physics, camera, ball, hand, servos, lighting."""

from __future__ import annotations

import math

from pydantic import Field, model_validator

from schemas.base import FrozenModel, Vec3, Vec4


class CameraConfig(FrozenModel):
    """Palm camera: pinhole intrinsics, frame rate, ROI and sensor noise."""

    width: int = Field(500, ge=16, le=4096)  # [px] full-frame width
    height: int = Field(375, ge=16, le=4096)  # [px] full-frame height
    fps: float = Field(112.0, gt=0.0, le=2000.0)  # [1/s] exposure rate (hardware sync)
    fx: float = Field(500.0, gt=0.0, le=1e5)  # [px] focal length along u
    fy: float = Field(500.0, gt=0.0, le=1e5)  # [px] focal length along v
    cx: float = Field(250.0, ge=-1e4, le=1e4)  # [px] principal point u (OpenCV, pixel centres)
    cy: float = Field(187.5, ge=-1e4, le=1e4)  # [px] principal point v
    roi_size: int = Field(150, ge=8, le=4096)  # [px] default side of the square ROI
    pixel_noise_sigma: float = Field(2.0, ge=0.0, le=100.0)  # [grey levels] Gaussian noise, 0: off
    znear: float = Field(0.01, gt=0.0, le=1.0)  # [m] near clipping distance
    # [-] each pixel of a window is rendered as k x k sub-pixels and box-averaged, as a
    # sensor integrates the light over each pixel's area (1: one sample per pixel; the
    # detail pass below does this where the vision measures: sim_service.camera)
    supersample: int = Field(1, ge=1, le=4)
    # [-] the renderer's multisample anti-aliasing (samples per pixel; 0: off). On a CPU
    # renderer 4x MSAA doubles a window's cost; it gives an edge's coverage in quarters
    msaa: int = Field(0, ge=0, le=16)
    # [-] the boxes around the ball's and the glove's projections (+2 px) are drawn again at
    # k x k sub-pixels of detail_msaa samples each and box-averaged into the window: their
    # edges, which the vision measures to a tenth of a pixel, as a sensor integrates them
    # (the defaults, 2 x 2 with 4x MSAA, are the earlier camera's pixels there); the pass is
    # drawn when it has more samples a pixel than the window
    detail_supersample: int = Field(2, ge=1, le=8)
    # [-] the detail pass's multisample anti-aliasing (its own GL context when it differs
    # from msaa)
    detail_msaa: int = Field(4, ge=0, le=16)
    # [px] windows with a side longer than this are rendered without supersampling: the
    # vision service's searches for a lost ball (growing windows, the full frame), where a
    # blob is found, not measured to a tenth of a pixel; the tracking and the pitcher's
    # windows (roi_size) keep it. 0: supersample every window
    supersample_max_side: int = Field(150, ge=0, le=4096)
    # [-] threads Mesa's CPU renderer (llvmpipe) rasterizes with (LP_NUM_THREADS, set while
    # the process opens its first GL context: Mesa reads it then, once a process, and the
    # later cameras of the process share it). 0: in the rendering thread itself, no
    # hand-off to helper threads (the fastest on a 2-core machine shared with the other
    # services: docs/benchmarks.md); -1: the environment's LP_NUM_THREADS or Mesa's default
    # (a thread a core). The images are the same; a GPU's driver ignores it
    render_threads: int = Field(0, ge=-1, le=64)
    # frames exposed while the controller holds a caught ball or returns home (its phases
    # hold and return, from its status) are rendered only when true: in those phases the
    # controller reads nothing of the vision (controller_service.phases), so no outcome
    # depends on them, and a throw's last 0.5 s (the judge's hold) then costs no rendering
    # (docs/benchmarks.md); true: rendered as in every other phase, e.g. for the dashboard
    render_while_holding: bool = False


class BallConfig(FrozenModel):
    """The thrown ball's look and contact (its radius, mass and drag are the world's)."""

    rgba: Vec4 = (1.0, 0.45, 0.0, 1.0)  # ball colour (orange)
    friction: float = Field(1.2, ge=0.0, le=5.0)  # [-] sliding friction with palm and fingers
    contact_timeconst: float = Field(0.01, gt=0.0, le=0.1)  # [s] soft padded contact
    contact_dampratio: float = Field(3.0, gt=0.0, le=10.0)  # [-] > 1: absorbs, no bounce


class HandConfig(FrozenModel):
    """Finger servos (Dynamixel AX-12): torque-limited position servos with back-EMF damping.

    Saturated, a finger obeys tau = stall_torque - damping * omega, so its top speed is
    ``noload_speed``; a 90 deg sweep then takes about 0.3 s (the AX-12 figure).
    """

    stall_torque: float = Field(1.5, gt=0.0, le=50.0)  # [N m] AX-12A at 12 V
    noload_speed: float = Field(math.radians(330.0), gt=0.0, le=50.0)  # [rad/s] top speed
    kp: float = Field(40.0, gt=0.0, le=1e4)  # [N m/rad] servo position gain
    armature: float = Field(1.0e-3, gt=0.0, le=1.0)  # [kg m^2] reflected rotor inertia
    closed_tolerance: float = Field(math.radians(3.0), gt=0.0, le=0.5)  # [rad] "closed" within


class LightingConfig(FrozenModel):
    """Scene lighting and its seeded, smooth variation."""

    variation: float = Field(0.4, ge=0.0, le=0.9)  # [-] diffuse scaled within 1 +- this
    period: float = Field(2.0, gt=0.05, le=100.0)  # [s] typical time scale of the variation
    n_lights: int = Field(3, ge=1, le=8)  # number of scene lights that vary


class SimConfig(FrozenModel):
    """The whole simulated world (frozen, validated)."""

    timestep: float = Field(0.0005, gt=0.0, le=0.01)  # [s] physics substep
    control_period: float = Field(0.002, gt=0.0, le=0.1)  # [s] one SimCore.step
    servo_bandwidth_hz: float = Field(25.0, gt=0.0, le=500.0)  # [Hz] joint servo natural freq.
    servo_damping: float = Field(1.0, gt=0.0, le=5.0)  # [-] servo damping ratio (1: critical)
    hold_time: float = Field(0.5, gt=0.0, le=10.0)  # [s] caught = still held this long after
    release_accel_time: float = Field(0.2, gt=0.0, le=5.0)  # [s] pitcher's final arm swing
    # Follow-through of the pitcher's hand after release (sim_service.core.GlovePath): it goes
    # on round an arc of radius glove_arc_radius, turning towards glove_turn_dir, while its
    # speed decays as |v0| (1 + s / tau) exp(-s / tau), tau = glove_stop_time.
    glove_stop_time: float = Field(0.06, gt=0.005, le=5.0)  # [s] tau, speed decay constant
    glove_arc_radius: float = Field(0.65, ge=0.1, le=100.0)  # [m] shoulder-to-hand arc radius
    glove_turn_dir: Vec3 = (0.0, 0.0, -1.0)  # [-] world direction the hand turns towards
    glove_rgba: Vec4 = (0.1, 0.6, 0.2, 1.0)  # pitcher's glove colour (green)
    pitcher_x: float = Field(7.8, gt=0.0, le=50.0)  # [m] where the pitcher's body stands
    # [m] the release lies this far in front of (-x) the pitcher's stance, from
    # pitcher_reach_min to pitcher_reach_max: a release outside that band moves the stance
    # (and the glove's wind-up start) with it (SimCore.stance_shift)
    pitcher_reach_min: float = Field(0.4, ge=-2.0, le=5.0)
    pitcher_reach_max: float = Field(0.9, ge=-2.0, le=5.0)  # [m] see pitcher_reach_min
    distractors: bool = True  # orange-ish distractor objects in the background
    seed: int = Field(0, ge=0)  # seeds lighting, noise and the background layout
    camera: CameraConfig = CameraConfig()
    ball: BallConfig = BallConfig()
    hand: HandConfig = HandConfig()
    lighting: LightingConfig = LightingConfig()
    # (the robot is the world's: services.world.WorldConfig.robot, --world-set robot.FIELD=...)

    @model_validator(mode="after")
    def _check_turn_dir(self) -> SimConfig:
        if math.hypot(*self.glove_turn_dir) < 1e-6:
            raise ValueError(f"glove_turn_dir {self.glove_turn_dir} must be a non-zero vector")
        return self

    @model_validator(mode="after")
    def _check_reach(self) -> SimConfig:
        if self.pitcher_reach_min > self.pitcher_reach_max:
            raise ValueError(f"pitcher_reach_min ({self.pitcher_reach_min}) must not exceed "
                             f"pitcher_reach_max ({self.pitcher_reach_max})")
        return self

    @model_validator(mode="after")
    def _check_periods(self) -> SimConfig:
        n = self.control_period / self.timestep
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ValueError(
                f"control_period ({self.control_period}) must be a multiple of timestep "
                f"({self.timestep})"
            )
        return self

    @property
    def substeps(self) -> int:
        """Physics substeps per control period."""
        return round(self.control_period / self.timestep)
