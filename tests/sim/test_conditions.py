"""Campaign conditions: the model, the draws per seed, and what each does in the simulator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.errors import ConfigError
from services.world import WorldConfig
from sim_service.conditions import ConditionedThrows, Conditions, load_conditions
from sim_service.config import SimConfig
from sim_service.core import SimCore
from sim_service.throws import ThrowGenerator, ThrowSpec

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "conditions"
SEEDS = range(1000, 1012)


def _conditions(text: str, tmp_path: Path) -> Conditions:
    f = tmp_path / "c.json5"
    f.write_text(text)
    return load_conditions(f)


# ------------------------------------------------------------------------------ the model
def test_default_conditions_draw_the_standard_campaigns_throws() -> None:
    """No file, or the standard preset: the throws of the standard campaign, bit for bit."""
    default = ConditionedThrows(world=WorldConfig())
    preset = ConditionedThrows(load_conditions(DEPLOY / "standard.json5"), world=WorldConfig())
    for seed in SEEDS:
        plain = ThrowGenerator(world=WorldConfig()).sample(seed)
        a, b = default.sample(seed), preset.sample(seed)
        assert a.model_copy(update={"conditions": None}) == plain
        assert a == b
        c = a.conditions
        assert c is not None
        assert (c.light_scale, c.blur_px, c.frame_drop_prob) == (1.0, 0.0, 0.0)
        assert (c.pixel_noise, c.ball_radius_m) == (2.0, 0.06)
        assert c.distance_m == pytest.approx(a.release_pos[0] - 0.9, abs=1e-12)
        assert c.release_height_m == a.release_pos[2]
        assert (c.arrival_y_m, c.arrival_z_m) == a.arrival_point[1:]


def test_a_number_is_every_throws_a_range_is_drawn_per_seed(tmp_path: Path) -> None:
    """``blur_px: 1.5`` gives 1.5 to every throw; ``[0.3, 2.0]`` a spread inside it."""
    c = _conditions("{ blur_px: 1.5, light_scale: [0.3, 2.0], distance_m: [5.0, 7.5] }",
                    tmp_path)
    draws = [ConditionedThrows(c, world=WorldConfig()).sample(s) for s in SEEDS]
    conds = [d.conditions for d in draws if d.conditions is not None]
    assert {x.blur_px for x in conds} == {1.5}
    light = np.array([x.light_scale for x in conds])
    assert np.all((light >= 0.3) & (light <= 2.0)) and np.ptp(light) > 0.5
    dist = np.array([d.release_pos[0] - 0.9 for d in draws])
    assert np.all((dist >= 5.0) & (dist <= 7.5)) and np.ptp(dist) > 1.0
    # the same per seed
    assert [ConditionedThrows(c, world=WorldConfig()).sample(s) for s in SEEDS] == draws


def test_the_scene_draws_leave_the_throw_as_it_was(tmp_path: Path) -> None:
    """The scene comes from its own stream of the seed: light or blur ranges change no throw."""
    c = _conditions("{ light_scale: [0.3, 2.0], blur_px: [0, 2], frame_drop_prob: 0.2 }",
                    tmp_path)
    for seed in SEEDS:
        a = ConditionedThrows(c, world=WorldConfig()).sample(seed)
        assert a.model_copy(update={"conditions": None}) == ThrowGenerator(
            world=WorldConfig()).sample(seed)


@pytest.mark.parametrize(("text", "says"), [
    ("{ blur: 1 }", "blur: Extra inputs are not permitted"),
    ("{ light_scale: [2.0, 0.3] }", "light_scale: Value error, range [2, 0.3]: lo must not"),
    ("{ distance_m: [3, 12] }", "distance_m: Value error, [3.0, 12.0]: expected values from "
     "2 to 9.5"),
    ("{ frame_drop_prob: 1.0 }", "frame_drop_prob: Value error, 1.0: expected values from 0 "
     "to 0.9"),
    ('{ blur_px: "x" }', "blur_px"),
    ("{ distance_m: 9.5, flight_time_s: [0.3, 1.0] }", "distance_m, flight_time_s: the fastest "
     "throw (9.5 m in 0.3 s) leaves the hand at 31.5 m/s"),
    ("{ broken", "cannot read"),
])
def test_bad_conditions_are_named(text: str, says: str, tmp_path: Path) -> None:
    """A typo, a reversed range, a value out of its limits: one error naming the field."""
    with pytest.raises(ConfigError) as info:
        _conditions(text, tmp_path)
    assert str(info.value).startswith("Conditions: ") and says in str(info.value), info.value


def test_every_preset_loads() -> None:
    """The presets of deploy/conditions/ are valid and say what their names say."""
    stress = load_conditions(DEPLOY / "stress.json5")
    assert stress.light_scale == (0.3, 2.0) and stress.distance_m == (5.0, 7.5)
    assert stress.pixel_noise == 6.0 and stress.ball_radius_m == (0.054, 0.066)
    assert load_conditions(DEPLOY / "light.json5").light_scale == (0.3, 2.0)
    assert load_conditions(DEPLOY / "blur.json5").blur_px == (0.0, 2.0)
    assert load_conditions(DEPLOY / "distance.json5").distance_m == (5.0, 7.5)
    lab = load_conditions(DEPLOY / "lab.json5")
    assert lab.camera_latency_ms == (3.0, 7.0) and lab.link_latency_ms == (0.4, 1.0)
    assert lab.latency_jitter_ms == (0.0, 2.0) and lab.light_scale == 1.0


# -------------------------------------------------------------------------- the simulator
def _spec(seed: int = 7, **fields: object) -> ThrowSpec:
    return ConditionedThrows(Conditions(**fields), world=WorldConfig()).sample(seed)  # type: ignore[arg-type]


@pytest.mark.parametrize("distance", [5.0, 5.5, 7.5])
def test_the_pitcher_stands_where_one_throwing_from_there_would(distance: float) -> None:
    """The wind-up starts as far behind the release as a standard throw's, not 1 m away.

    A standard throw's release lies 0.4-0.9 m in front of the pitcher's stance (7.8 m):
    the stance stays there. A 5 m throw released at x = 5.9 m moves the stance to 6.8 m;
    the glove then starts 0.5 m behind the release (it used to start at 7.4 m, 1.5 m
    behind it, and lunged forwards through the wind-up).
    """
    cfg = SimConfig()
    core = SimCore(cfg, render=False, world=WorldConfig())
    for seed in SEEDS:  # the standard releases: the stance of every one is pitcher_x
        x = ThrowGenerator(world=WorldConfig()).sample(seed).release_pos[0]
        assert core.stance_shift(x) == 0.0
    spec = _spec(distance_m=distance)
    x_rel = spec.release_pos[0]
    core.start_throw(spec)
    start = core.truth().glove_pos
    ahead = cfg.pitcher_x - x_rel
    reach = min(max(ahead, cfg.pitcher_reach_min), cfg.pitcher_reach_max)
    assert start[0] - x_rel == pytest.approx(reach - 0.4, abs=1e-9)  # hold 0.4 m ahead
    q, _ = core.joint_state()
    xs = []
    while core.truth().release_time is None:
        core.step(q, np.zeros(7), False)
        xs.append(core.truth().glove_pos[0])
    assert min(xs) >= x_rel - 1e-6  # no lunge towards the robot before the release
    assert max(xs) - x_rel < 1.2  # the swing's start: |v0| x 0.1 s behind the release


def _first_frames(spec: ThrowSpec, n: int = 3, **cfg: object) -> list[np.ndarray]:
    core = SimCore(SimConfig(**cfg), world=WorldConfig())  # type: ignore[arg-type]
    core.reset(seed=5)
    core.start_throw(spec)
    q, _ = core.joint_state()
    frames: list[np.ndarray] = []
    while len(frames) < n:
        frames += [f.image for f in core.step(q, np.zeros(7), False)]
    core.close()
    return frames[:n]


def test_light_scale_brightens_and_dims_the_rendered_pixels() -> None:
    """The same frame at x0.3, x1 and x2 light: the mean grey level rises with the light."""
    means = [float(np.mean(_first_frames(_spec(light_scale=s, pixel_noise=0.0), 1)[0]))
             for s in (0.3, 1.0, 2.0)]
    assert means[0] < 0.8 * means[1] and means[2] > 1.2 * means[1], means


def test_blur_smooths_the_rendered_pixels() -> None:
    """A 2 px blur: the same frame with its edges spread (gradient energy much smaller)."""
    def roughness(img: np.ndarray) -> float:  # a step edge's: 1 / (2 sqrt(pi) sigma) of it
        f = img.astype(float)
        return float(np.mean(np.diff(f, axis=0) ** 2) + np.mean(np.diff(f, axis=1) ** 2))

    sharp = _first_frames(_spec(pixel_noise=0.0), 1)[0]
    blurred = _first_frames(_spec(blur_px=2.0, pixel_noise=0.0), 1)[0]
    assert blurred.shape == sharp.shape
    assert roughness(blurred) < 0.5 * roughness(sharp)
    assert abs(float(np.mean(blurred)) - float(np.mean(sharp))) < 1.0  # light kept


def test_pixel_noise_is_the_conditions_sigma() -> None:
    """``pixel_noise: 6`` puts three times the standard noise on the same frame."""
    clean = _first_frames(_spec(pixel_noise=0.0), 1)[0].astype(float)
    noisy = _first_frames(_spec(pixel_noise=6.0), 1)[0].astype(float)
    assert np.std(noisy - clean) == pytest.approx(6.0, rel=0.15)


def test_dropped_frames_leave_gaps_in_the_frame_numbers() -> None:
    """``frame_drop_prob: 0.3``: about 30 % of the exposures never come, numbered gaps."""
    core = SimCore(world=WorldConfig())
    core.reset(seed=3)
    core.start_throw(_spec(frame_drop_prob=0.3))
    q, _ = core.joint_state()
    numbers = []
    while core.time < 0.5:
        numbers += [f.number for f in core.step(q, np.zeros(7), False)]
    core.close()
    expected = set(range(numbers[-1] + 1))
    missing = expected - set(numbers)
    assert numbers == sorted(numbers)
    assert core.frames_dropped == len(missing) >= 1
    assert 0.15 < len(missing) / len(expected) < 0.45


def test_ball_radius_is_the_conditions(tmp_path: Path) -> None:
    """A 10 % bigger ball: the MuJoCo sphere and the judge's radius, for that throw only."""
    core = SimCore(render=False, world=WorldConfig())
    gid = core.model.geom("ball_geom").id
    core.start_throw(_spec(ball_radius_m=0.066))
    assert core.model.geom_size[gid][0] == 0.066 and core.judge.ball_radius == 0.066
    core.reset()
    # no conditions: the config's ball
    core.start_throw(ThrowGenerator(world=WorldConfig()).sample(3))
    assert core.model.geom_size[gid][0] == 0.06 and core.judge.ball_radius == 0.06


# --------------------------------------------------------------------------- early close
def _throw_closing(core: SimCore, spec: ThrowSpec, close_from: float,
                   close_until: float) -> bool:
    core.reset()
    core.start_throw(spec)
    q, _ = core.joint_state()
    while core.outcome() is None and core.time < 4.0:
        core.step(q, np.zeros(7), close_from <= core.time < close_until)
    outcome = core.outcome()
    assert outcome is not None
    return outcome.early_close


def test_the_judge_counts_a_hand_closed_before_the_release() -> None:
    """A close commanded while the ball is in the glove is an early close; after, it is not.

    The command applies from the start of its control period: one that starts 2 ms before
    the release is early, one that starts at the release is not.
    """
    core = SimCore(render=False, world=WorldConfig())
    spec = ThrowGenerator(world=WorldConfig()).sample(11)
    release = spec.windup_s  # from t = 0 after a reset
    period = core.cfg.control_period
    assert _throw_closing(core, spec, 0.1, 0.2)  # mid wind-up, opened again
    assert _throw_closing(core, spec, release - period - 1e-9, release + 0.3)
    assert not _throw_closing(core, spec, release - 1e-9, release + 0.3)
    assert not _throw_closing(core, spec, release + 0.5, 9.0)
    assert not _throw_closing(core, spec, 9.0, 9.0)  # never closed
