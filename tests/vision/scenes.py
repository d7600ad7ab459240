"""Synthetic test scenes drawn with OpenCV (shared by the vision tests)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from functools import cache, lru_cache
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from ballcatch.bench.vision_core import GLOVE_RGB, cluttered_background, draw_ball


@cache
def _background(seed: int, size: tuple[int, int],
                n_distractors: int) -> tuple[npt.NDArray[np.float64], Mapping[str, Any]]:
    """The cluttered background of a seed and the generator's state after drawing it."""
    rng = np.random.default_rng(seed)
    img = cluttered_background(rng, size, n_distractors=n_distractors)
    img.flags.writeable = False
    return img, rng.bit_generator.state


@lru_cache(maxsize=48)  # 4.5 MB each
def _noise(state: str, shape: tuple[int, ...], sigma: float) -> npt.NDArray[np.float64]:
    """``finish``'s noise drawn from a generator in `state` (its state dict as JSON).

    Drawing 0.56 M normals is most of a scene's cost (9 ms); the vision tests draw the same
    seeds again and again, so each is drawn once. Bit-identical to ``finish``'s own draw.
    """
    rng = np.random.default_rng()
    rng.bit_generator.state = json.loads(state)
    out = rng.normal(0.0, sigma, shape)
    out.flags.writeable = False
    return out


def _finish(img: npt.NDArray[np.float64], state: Mapping[str, Any], gain: float,
            sigma: float) -> npt.NDArray[np.uint8]:
    """``finish(img, generator in state, gain, sigma)``, with the noise cached."""
    out = img * gain * 255.0 + _noise(json.dumps(state, sort_keys=True), img.shape, sigma)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def scene(
    seed: int,
    centre: tuple[float, float] | None,
    radius: float = 12.0,
    gain: float = 1.0,
    noise: float = 3.0,
    size: tuple[int, int] = (500, 375),
    rgb: tuple[float, float, float] = (1.0, 0.45, 0.0),
    clear: bool = True,
) -> npt.NDArray[np.uint8]:
    """A cluttered frame with (optionally) the ball at a sub-pixel centre."""
    bg, state = _background(seed, size, 10)
    img = bg.copy()
    if centre is not None:
        if clear:  # keep distractors from touching the ball
            cv2.circle(
                img, (int(centre[0]), int(centre[1])), int(radius * 1.5 + 3), (0.45, 0.45, 0.47), -1
            )
        draw_ball(img, centre, radius, rgb=rgb)
    return _finish(img, state, gain, noise)


def glove_scene(
    glove: tuple[float, float],
    ball: tuple[float, float] | None,
    ball_r: float = 6.0,
    seed: int = 0,
    ball_in_front: bool = True,
    glove_scale: float = 1.0,
) -> npt.NDArray[np.uint8]:
    """A plain grey frame with the green glove and optionally the ball.

    The glove is an ellipse of 16x11 px semi-axes times `glove_scale`; positions have 1/16 px
    precision.
    """
    img = np.full((375, 500, 3), 0.45)
    g = (round(glove[0] * 16), round(glove[1] * 16))
    axes = (round(16 * 16 * glove_scale), round(11 * 16 * glove_scale))
    draw_glove = lambda: cv2.ellipse(  # noqa: E731
        img, g, axes, 15.0, 0, 360, GLOVE_RGB, -1, cv2.LINE_AA, 4
    )
    if not ball_in_front:
        if ball is not None:
            draw_ball(img, ball, ball_r)
        draw_glove()
    else:
        draw_glove()
        if ball is not None:
            draw_ball(img, ball, ball_r)
    return _finish(img, np.random.default_rng(seed).bit_generator.state, 1.0, 2.0)
