"""The MuJoCo world: floor, cluttered background, lights, robot, ball, pitcher's glove."""

from __future__ import annotations

import numpy as np

from services.robot.description import FINGER_NAMES
from services.robot.mjcf import robot_mjcf_body
from services.world import WorldConfig
from sim_service.config import SimConfig

BALL_BODY = "ball"
BALL_JOINT = "ball_free"
BALL_GEOM = "ball_geom"
GLOVE_BODY = "pitcher_hand"
GLOVE_GEOM = "glove_geom"
LIGHT_PREFIX = "light_"
FINGER_ACTUATORS = tuple(f"{n}_act" for n in FINGER_NAMES)

DISTRACTOR_RGB: tuple[tuple[float, float, float], ...] = (
    (0.8, 0.1, 0.1),  # red
    (0.9, 0.8, 0.1),  # yellow
    (0.5, 0.3, 0.15),  # brown
)
"""Orange-ish distractors of docs/conventions.md; none is the ball's colour."""

CLUTTER_RGB: tuple[tuple[float, float, float], ...] = (
    (0.2, 0.3, 0.7),
    (0.8, 0.8, 0.8),
    (0.4, 0.4, 0.45),
    (0.3, 0.5, 0.6),
    (0.5, 0.2, 0.5),
    (0.15, 0.15, 0.2),
    (0.6, 0.65, 0.5),
)
"""Neutral background colours (no orange, no glove green)."""


FLOOR_GRID_M = 2.0
"""[m] the floor plane's rendering grid: MuJoCo draws a plane as cells of this side (at
most 200 a side). The pixels do not depend on it (lighting is per pixel: every frame of
a throw is byte for byte the same at 0.1 m), the cost does: at 0.1 m the 40 m floor was
40,000 cells in every frame, a third of a 150 px window's rendering time."""


def _f(values: object) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)  # type: ignore[attr-defined]


def _box(name: str, pos: tuple[float, ...], size: tuple[float, ...], rgb: tuple[float, ...]) -> str:
    return (
        f'    <geom name="{name}" type="box" pos="{_f(pos)}" size="{_f(size)}"'
        f' rgba="{_f(rgb)} 1" contype="0" conaffinity="1"/>\n'
    )


def _background(cfg: SimConfig) -> str:
    """Walls, panels and boxes behind the pitcher and around the scene (seeded layout)."""
    rng = np.random.default_rng(cfg.seed + 1000)
    far = cfg.pitcher_x + 3.5
    parts = [
        _box("back_wall", (far, 0.0, 3.0), (0.1, 8.0, 3.0), (0.55, 0.55, 0.6)),
        _box("left_wall", (4.0, 6.0, 3.0), (9.0, 0.1, 3.0), (0.5, 0.52, 0.5)),
        _box("right_wall", (4.0, -6.0, 3.0), (9.0, 0.1, 3.0), (0.5, 0.5, 0.55)),
    ]
    for i in range(14):  # posters / panels on the back wall
        y, z = rng.uniform(-7.0, 7.0), rng.uniform(0.4, 5.0)
        size = (0.02, rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.7))
        rgb = CLUTTER_RGB[int(rng.integers(len(CLUTTER_RGB)))]
        parts.append(_box(f"panel_{i}", (far - 0.11, y, z), size, rgb))
    for i in range(12):  # boxes on the floor around the pitcher and on the sides
        x, y = rng.uniform(3.0, far - 0.5), rng.choice([-1.0, 1.0]) * rng.uniform(1.2, 5.5)
        s = rng.uniform(0.15, 0.6, size=3)
        rgb = CLUTTER_RGB[int(rng.integers(len(CLUTTER_RGB)))]
        parts.append(_box(f"clutter_{i}", (x, y, s[2]), tuple(s), rgb))
    if cfg.distractors:
        for i in range(9):
            rgb = DISTRACTOR_RGB[i % len(DISTRACTOR_RGB)]
            if i < 6:  # panels on the back wall
                y, z = rng.uniform(-5.0, 5.0), rng.uniform(0.5, 4.0)
                size = (0.02, rng.uniform(0.1, 0.4), rng.uniform(0.1, 0.4))
                parts.append(_box(f"distractor_{i}", (far - 0.13, y, z), size, rgb))
            else:  # objects standing in the scene
                x, y = rng.uniform(3.0, far - 1.0), rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 3.0)
                s = rng.uniform(0.1, 0.3, size=3)
                parts.append(_box(f"distractor_{i}", (x, y, s[2]), tuple(s), rgb))
    return "".join(parts)


def _pitcher(cfg: SimConfig, world: WorldConfig) -> str:
    """A static pitcher figure (torso, head, legs) and the mocap glove that holds the ball."""
    x = cfg.pitcher_x
    r = world.ball.radius_m
    # A mocap body placed by the core behind the glove's hold point at each throw.
    body = (
        f'    <body name="pitcher" mocap="true" pos="{x} 0.45 0">\n'
        f'      <geom name="pitcher_torso" type="capsule" fromto="0 0 1.0 0 0 1.5" size="0.18"'
        f' rgba="0.2 0.25 0.45 1" contype="0" conaffinity="0"/>\n'
        f'      <geom name="pitcher_head" type="sphere" pos="0 0 1.78" size="0.11"'
        f' rgba="0.85 0.7 0.6 1" contype="0" conaffinity="0"/>\n'
        f'      <geom name="pitcher_legs" type="capsule" fromto="0 0 0.1 0 0 0.9" size="0.14"'
        f' rgba="0.15 0.15 0.2 1" contype="0" conaffinity="0"/>\n'
        f"    </body>\n"
    )
    glove = (
        f'    <body name="{GLOVE_BODY}" mocap="true" pos="{x - 0.5} 0.2 1.7">\n'
        # the glove holds the ball from behind and below, so that a solid patch of it shows
        # under the ball from the robot's side (not just a thin ring around it)
        f'      <geom name="{GLOVE_GEOM}" type="ellipsoid" size="{1.0 * r} {1.6 * r} {1.3 * r}"'
        f' pos="{1.1 * r} 0 {-1.1 * r}" rgba="{_f(cfg.glove_rgba)}" contype="0"'
        f' conaffinity="0"/>\n'
        f"    </body>\n"
    )
    return body + glove


def _ball(cfg: SimConfig, world: WorldConfig) -> str:
    b = cfg.ball
    mass, radius = world.ball.mass_kg, world.ball.radius_m
    i = 2.0 / 3.0 * mass * radius**2  # thin-shell sphere
    return (
        f'    <body name="{BALL_BODY}" pos="{cfg.pitcher_x - 0.5} 0.2 1.7">\n'
        f'      <freejoint name="{BALL_JOINT}"/>\n'
        f'      <inertial pos="0 0 0" mass="{mass!r}" diaginertia="{i!r} {i!r} {i!r}"/>\n'
        f'      <geom name="{BALL_GEOM}" type="sphere" size="{radius!r}"'
        f' rgba="{_f(b.rgba)}" contype="1" conaffinity="1" condim="4" mass="0"'
        f' {_contact_attrs(cfg)}/>\n'
        f"    </body>\n"
    )


def _contact_attrs(cfg: SimConfig) -> str:
    b = cfg.ball
    return (
        f'friction="{b.friction!r} 0.01 0.001" solref="{b.contact_timeconst!r}'
        f' {b.contact_dampratio!r}" solimp="0.95 0.99 0.002 0.5 2"'
    )


def _lights(cfg: SimConfig) -> str:
    spots = [(-2.0, -2.0, 4.0), (-2.0, 2.5, 4.5), (3.0, 0.0, 6.0), (6.0, 3.0, 5.0)]
    parts = []
    for i in range(cfg.lighting.n_lights):
        x, y, z = spots[i % len(spots)]
        parts.append(
            f'    <light name="{LIGHT_PREFIX}{i}" pos="{x} {y} {z}"'
            f' dir="{_f((5.0 - x, -y, 1.0 - z))}"'
            f' directional="true" castshadow="false" diffuse="0.45 0.45 0.45"'
            f' specular="0.05 0.05 0.05"/>\n'
        )
    return "".join(parts)


def _actuators(cfg: SimConfig, world: WorldConfig) -> str:
    h, r = cfg.hand, world.robot
    parts = ["  <actuator>\n"]
    for name, act in zip(FINGER_NAMES, FINGER_ACTUATORS, strict=True):
        parts.append(
            f'    <position name="{act}" joint="{name}" kp="{h.kp!r}"'
            f' ctrlrange="{r.finger_open!r} {r.finger_closed!r}"'
            f' forcerange="{-h.stall_torque!r} {h.stall_torque!r}"/>\n'
        )
    parts.append("  </actuator>\n")
    return "".join(parts)


def build_world_mjcf(cfg: SimConfig | None, world: WorldConfig) -> str:
    """Generate the MJCF of the whole world.

    Args:
        cfg: simulation configuration (defaults if None).
        world: gravity and the ball's radius and mass (no default: the run's world).

    Returns:
        An MJCF document: world, robot (from :mod:`services.robot.mjcf`), ball with free
        joint ``ball_free``, mocap glove ``pitcher_hand``, finger position actuators.
    """
    cfg = cfg or SimConfig()
    c = cfg.camera
    k = c.supersample  # the offscreen buffer holds a supersampled full frame
    cam_attrs = (
        f'resolution="{c.width} {c.height}" sensorsize="{c.width * 1e-3!r} {c.height * 1e-3!r}"'
        f' focal="{c.fx * 1e-3!r} {c.fy * 1e-3!r}" principal="0 0"'
    )
    robot = robot_mjcf_body(
        world.robot,
        camera_attrs=cam_attrs,
        finger_damping=cfg.hand.stall_torque / cfg.hand.noload_speed,
        finger_armature=cfg.hand.armature,
        contact_attrs=_contact_attrs(cfg),
    )
    tx = world.robot.track_x
    half = world.robot.track_half_length
    return f"""<mujoco model="ball_catcher">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep!r}" gravity="{_f(world.gravity)}" integrator="implicitfast"
          density="0" viscosity="0"/>
  <statistic extent="10" center="3 0 1"/>
  <visual>
    <global offwidth="{max(c.width * k, 640)}" offheight="{max(c.height * k, 480)}"/>
    <headlight active="1" ambient="0.15 0.15 0.15" diffuse="0 0 0" specular="0 0 0"/>
    <map znear="{c.znear / 10.0!r}" zfar="10"/>
    <quality shadowsize="0"/>
  </visual>
  <worldbody>
    <geom name="floor" type="plane" size="20 20 {FLOOR_GRID_M}" rgba="0.42 0.42 0.4 1" contype="0"
          conaffinity="1"/>
    <geom name="track_rail" type="box" pos="{tx} 0 0.03" size="0.12 {half + 0.3} 0.03"
          rgba="0.3 0.3 0.32 1" contype="0" conaffinity="0"/>
{_lights(cfg)}{_background(cfg)}{_pitcher(cfg, world)}{robot}{_ball(cfg, world)}  </worldbody>
{_actuators(cfg, world)}</mujoco>
"""
