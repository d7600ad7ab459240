"""Held or thrown? The detector tuned to the pitcher's green glove (paper 3.1).

While the ball is near the glove, or not visible at all (fully hidden by the glove), it is
HELD. It is THROWN once, for `throw_confirm_frames` consecutive frames, it has been seen either
separated from the glove's silhouette by more than a margin, or displaced from its held offset
to the glove's centroid by more than `throw_disp_radii` ball radii and still moving away (the
ball may leave the hand in front of the glove, where no silhouette gap opens at first). The
release time is estimated by fitting a line to that displacement (or, when the ball was never
seen held, to the gap) over the moving frames and extrapolating it back to zero. THROWN is
latched: after the throw the ROI follows the ball and the glove may leave the window, which
must not flip the state back; `reset()` starts a new throw.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from vision_service.config import VisionConfig
from vision_service.detector import ColourSegmenter, Detection, hue_weights


class ThrowState(enum.Enum):
    """Whether the ball is still in the pitcher's hand."""

    HELD = "held"
    THROWN = "thrown"


@dataclass(frozen=True)
class PitcherState:
    """Output of one `PitcherHandTracker.update`."""

    state: ThrowState
    glove: tuple[float, float] | None  # [px] full-frame glove centroid (None: not seen/looked)
    release_time: float | None  # [s] estimated release (set once THROWN)
    release_frame: int | None = None  # frame at which THROWN was decided
    gap_px: float | None = None  # [px] ball-to-glove surface gap in this frame, if measured


class PitcherHandTracker:
    """Decides HELD / THROWN from the glove's blobs and the ball's detection (pure)."""

    def __init__(self, cfg: VisionConfig | None = None) -> None:
        """Build the glove's colour test from `cfg` (glove_* fields)."""
        self.cfg = cfg if cfg is not None else VisionConfig()
        c = self.cfg
        self.segmenter = ColourSegmenter(
            hue_weights(c.glove_hue_deg, c.glove_hue_halfwidth_deg),
            0.5,
            (c.glove_s_min, c.glove_s_max),
            (c.l_min, c.l_max),
            c.morph_kernel_px,
            (c.glove_min_area_px, c.max_blob_area_px),
        )
        self.reset()

    def reset(self) -> None:
        """Back to HELD, forgetting any throw."""
        self._state = ThrowState.HELD
        self._run: list[tuple[float, float]] = []  # (t [s], gap [px]) of consecutive separations
        self._held: list[tuple[float, float]] = []  # ball - glove offsets [px] seen while held
        self._moving: list[tuple[float, float]] = []  # (t, displacement [px]) moving away
        self._t_contact: float | None = None  # [s] last frame seen held
        self._release_time: float | None = None
        self._release_frame: int | None = None
        self._moving_frame = -1  # frame of the last sample added to the moving-away run

    @property
    def state(self) -> ThrowState:
        """The current (latched) decision."""
        return self._state

    def update(
        self,
        frame_number: int,
        t: float,
        image: npt.NDArray[np.uint8],
        origin: tuple[int, int],
        ball: Detection,
    ) -> PitcherState:
        """Fold in one frame: the window `image` at `origin` and the ball found in it.

        Args:
            frame_number: camera frame counter.
            t: exposure time [s].
            image: HxWx3 RGB window (the same one the ball detector saw).
            origin: (x0, y0) of the window in the full frame.
            ball: the ball detector's result on this window (full-frame coordinates).
        """
        if self._state is ThrowState.THROWN:
            return self._out(None, None)
        glove, gap = self._measure(image, origin, ball)
        r_ball = _radius(ball)
        margin = max(self.cfg.throw_margin_px, self.cfg.throw_margin_radii * r_ball)
        if gap is None or glove is None:
            if not ball.found:  # hidden (by the glove) or out of view: held, runs broken
                self._run, self._moving = [], []
            return self._out(glove, gap)
        offset = (ball.u - glove[0], ball.v - glove[1])
        disp = self._displacement(offset)
        if gap > margin:
            self._run.append((t, gap))
        else:
            self._run = []
            self._t_contact = t
        disp_min = max(self.cfg.throw_margin_px, self.cfg.throw_disp_radii * r_ball)
        if (
            disp is not None
            and disp > disp_min
            and (not self._moving or disp > self._moving[-1][1])
        ):
            self._moving.append((t, disp))
            self._moving_frame = frame_number
        elif (disp is not None and disp > 0.5 * disp_min and self._moving
              and frame_number - self._moving_frame <= 1):
            pass  # one frame of noise while moving away: neither confirms nor breaks the run
        else:
            self._moving = []
            if gap <= margin:
                self._held = ([*self._held, offset])[-self._held_window :]
        k = self.cfg.throw_confirm_frames
        if len(self._run) >= k or len(self._moving) >= k:
            self._state = ThrowState.THROWN
            self._release_frame = frame_number
            self._release_time = self._estimate_release()
        return self._out(glove, gap)

    _held_window = 8  # held offsets kept (the reference is their median)

    def _displacement(self, offset: tuple[float, float]) -> float | None:
        """Distance [px] of the ball-glove offset from its median while held."""
        if len(self._held) < 2:
            return None
        ref = np.median(np.asarray(self._held), axis=0)
        return math.hypot(offset[0] - float(ref[0]), offset[1] - float(ref[1]))

    def _out(self, glove: tuple[float, float] | None, gap: float | None) -> PitcherState:
        return PitcherState(self._state, glove, self._release_time, self._release_frame, gap)

    def _measure(
        self, image: npt.NDArray[np.uint8], origin: tuple[int, int], ball: Detection
    ) -> tuple[tuple[float, float] | None, float | None]:
        """Glove centroid (full frame) and the ball-glove surface gap [px] (None if unseen)."""
        mask = self.segmenter.mask(image)
        labels, (ox, oy), blobs = self.segmenter.label_window(mask)
        if not blobs:
            return None, None
        x0, y0 = origin
        area = float(sum(b.area_px for b in blobs))
        gu = sum(b.centroid[0] * b.area_px for b in blobs) / area + x0
        gv = sum(b.centroid[1] * b.area_px for b in blobs) / area + y0
        if not ball.found:
            return (gu, gv), None
        ys, xs = np.nonzero(np.isin(labels, [b.label for b in blobs]))
        bx = ball.u - x0 - ox  # ball centre in label-window index coordinates
        by = ball.v - y0 - oy
        d_min = math.sqrt(float(np.min((xs - bx) ** 2 + (ys - by) ** 2)))  # [px]
        # glove pixel centres lie half a pixel inside the glove's edge
        return (gu, gv), d_min - 0.5 - _radius(ball)

    def _estimate_release(self) -> float:
        """Time the ball started to move away: a line through the moving samples, backwards."""
        samples = self._moving if len(self._moving) >= 2 or not self._run else self._run
        if not self._held and self._run:
            samples = self._run
        if not samples:  # pragma: no cover - THROWN is only decided on a non-empty run
            return self._t_contact if self._t_contact is not None else 0.0
        ts = np.array([s[0] for s in samples])
        ys = np.array([s[1] for s in samples])
        lo = self._t_contact if self._t_contact is not None else float(ts[0]) - 1.0
        if samples is self._moving:
            lo = -math.inf  # held-looking frames may already be after the release
        if len(ts) >= 2 and ts[-1] > ts[0]:
            slope, icpt = np.polyfit(ts, ys, 1)
            if slope > 0.0:
                return float(np.clip(-icpt / slope, lo, ts[0]))
        if self._t_contact is not None and self._t_contact < ts[0]:
            return 0.5 * (self._t_contact + float(ts[0]))
        return float(ts[0])


def _radius(ball: Detection) -> float:
    return ball.radius_px if ball.found and math.isfinite(ball.radius_px) else 0.0
