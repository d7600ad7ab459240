"""Synthetic test scenes drawn with OpenCV (shared by the vision tests)."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from ballcatch.bench.vision_core import GLOVE_RGB, cluttered_background, draw_ball, finish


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
    rng = np.random.default_rng(seed)
    img = cluttered_background(rng, size, n_distractors=10)
    if centre is not None:
        if clear:  # keep distractors from touching the ball
            cv2.circle(
                img, (int(centre[0]), int(centre[1])), int(radius * 1.5 + 3), (0.45, 0.45, 0.47), -1
            )
        draw_ball(img, centre, radius, rgb=rgb)
    return finish(img, rng, gain, noise)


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
    rng = np.random.default_rng(seed)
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
    return finish(img, rng, 1.0, 2.0)
