"""Dynamic windowing (paper 3.1): where to look in the next frame.

`RoiTracker` keeps an alpha-beta (constant-velocity) track of the ball's image position and
apparent radius (u, v, r), predicts them at the next exposure time and returns the next window,
centred on the prediction and clamped inside the image. An external prediction (the
trajectory estimate projected into the next exposure, which knows the camera's own motion:
`vision_service.feedback`) is used when it is fresh (for a time within `external_max_age_s`
of the next exposure) and inside the image, and the image track is not established: no
track, a track younger than `track_min_hits` detections in a row, or a miss in this frame.
An established track is never overridden. After a miss the window is centred on a usable
external prediction, except on every `full_search_every`-th miss in a row (a wrong estimate
cannot hide the ball for long); without one it is the full frame. After `lost_after_frames`
frames without a detection the track is LOST (the external prediction still steers).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from vision_service.config import VisionConfig
from vision_service.detector import Detection, Prediction


class TrackState(enum.Enum):
    """State of the image-plane track."""

    SEARCHING = "searching"  # no track yet, or a recent miss: full-frame search
    TRACKING = "tracking"  # the ball was seen in the last frame: small window
    LOST = "lost"  # `lost_after_frames` frames without the ball: track dropped


@dataclass(frozen=True)
class Window:
    """A window of the frame: top-left pixel index and size [px]."""

    x0: int
    y0: int
    width: int
    height: int

    @staticmethod
    def full(size: tuple[int, int]) -> Window:
        """The whole frame of (width, height)."""
        return Window(0, 0, size[0], size[1])

    @property
    def origin(self) -> tuple[int, int]:
        """(x0, y0), the detector's `origin` argument."""
        return (self.x0, self.y0)

    def crop(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """A view of this window in a full frame."""
        return image[self.y0 : self.y0 + self.height, self.x0 : self.x0 + self.width]

    def contains(self, u: float, v: float) -> bool:
        """True when pixel (u, v) (OpenCV convention) lies inside the window."""
        return (
            self.x0 - 0.5 <= u < self.x0 + self.width - 0.5
            and self.y0 - 0.5 <= v < self.y0 + self.height - 0.5
        )


@dataclass(frozen=True)
class RoiDecision:
    """What to grab and where to expect the ball in the next frame."""

    roi: Window
    predicted: tuple[float, float, float] | None  # (u, v, r) [px] at t_next, None if unknown
    state: TrackState
    t_next: float  # [s] exposure time the prediction is for
    from_external: bool = False  # `predicted` is the external prediction

    @property
    def prediction(self) -> Prediction | None:
        """The prediction in the detector's type."""
        if self.predicted is None:
            return None
        u, v, r = self.predicted
        return Prediction(u, v, r if math.isfinite(r) else None)


@dataclass(frozen=True)
class _External:
    t: float  # [s] time the prediction is for
    u: float  # [px]
    v: float  # [px]
    r: float | None  # [px]


class RoiTracker:
    """Alpha-beta image-plane track of (u, v, r) and the next ROI window (pure, no clock)."""

    def __init__(self, cfg: VisionConfig | None = None) -> None:
        """Start with no track (SEARCHING, full frame)."""
        self.cfg = cfg if cfg is not None else VisionConfig()
        self._external: _External | None = None
        self._misses = 0  # processed frames without the ball since the last detection
        self.reset()

    def reset(self) -> None:
        """Drop the track (the external prediction and the miss count are kept)."""
        self._pos: npt.NDArray[np.float64] | None = None  # (u, v, r) [px]
        self._vel = np.zeros(3)  # [px/s]
        self._t_last = 0.0  # [s] time of the last detection
        self._frame_last = 0  # frame number of the last detection
        self._n_hits = 0
        self._streak = 0  # detections in a row
        self._lost = False
        self._state = TrackState.SEARCHING

    def restart(self) -> None:
        """A new throw: drop the track, the external prediction and the miss count."""
        self.reset()
        self._external = None
        self._misses = 0

    @property
    def state(self) -> TrackState:
        """State after the last `update` (SEARCHING before the first)."""
        return self._state

    def set_external_prediction(
        self, t: float, u: float, v: float, radius_px: float | None = None
    ) -> None:
        """Record the estimator's predicted ball pixel (u, v) [and radius] at time t [s]."""
        self._external = _External(t, u, v, radius_px)

    def clear_external_prediction(self) -> None:
        """Forget the external prediction (none for the coming frame)."""
        self._external = None

    def next_exposure(self, t: float) -> float:
        """Exposure time [s] of the frame after the one exposed at t."""
        return t + self.cfg.frame_period_s

    def predict(self, t: float) -> tuple[float, float, float] | None:
        """Image-plane track extrapolated to time t: (u, v, r) [px], or None without a track."""
        if self._pos is None:
            return None
        p = self._pos + self._vel * (t - self._t_last)
        return (float(p[0]), float(p[1]), float(max(p[2], 0.5)))

    def update(self, frame_number: int, t: float, detection: Detection) -> RoiDecision:
        """Fold in the detection of frame `frame_number` (exposed at t [s]); plan the next.

        Misses are counted in frames (frame-number differences), so dropped frames count.
        """
        t_next = self.next_exposure(t)
        if detection.found:
            self._measure(frame_number, t, detection)
            self._misses = 0
        else:
            self._misses += 1
            self._streak = 0
            if (
                self._pos is not None
                and frame_number - self._frame_last >= self.cfg.lost_after_frames
            ):
                self.reset()
                self._lost = True
        predicted, from_ext = self._combined_prediction(t_next, detection.found)
        if detection.found and predicted is not None:
            self._state = TrackState.TRACKING
            return RoiDecision(self._window(predicted), predicted, self._state, t_next, from_ext)
        self._state = TrackState.LOST if self._lost else TrackState.SEARCHING
        if predicted is not None and from_ext and self._misses % self.cfg.full_search_every:
            return RoiDecision(self._window(predicted), predicted, self._state, t_next, True)
        full = Window.full(self.cfg.image_size)
        return RoiDecision(full, predicted, self._state, t_next, from_ext)

    def _measure(self, frame_number: int, t: float, d: Detection) -> None:
        z = np.array([d.u, d.v, d.radius_px], dtype=np.float64)
        if self._pos is None:
            self._pos, self._vel = z, np.zeros(3)
        else:
            dt = t - self._t_last  # [s]
            if dt <= 1e-6:  # same exposure again: just average in the measurement
                self._pos = self._pos + self.cfg.track_alpha * (z - self._pos)
            elif self._n_hits == 1:  # two-point initialisation of the velocity
                self._vel = (z - self._pos) / dt
                self._pos = z
            else:
                pred = self._pos + self._vel * dt
                res = z - pred  # [px]
                self._pos = pred + self.cfg.track_alpha * res
                self._vel = self._vel + (self.cfg.track_beta / dt) * res
        self._t_last = t
        self._frame_last = frame_number
        self._n_hits += 1
        self._streak += 1
        self._lost = False

    def _combined_prediction(
        self, t_next: float, found: bool
    ) -> tuple[tuple[float, float, float] | None, bool]:
        """(u, v, r) at t_next and whether it is the external prediction.

        The external prediction is used when it is fresh and inside the image, unless the
        image track is established (found in this frame, `track_min_hits` hits in a row).
        """
        own = self.predict(t_next)
        ext = self._external
        if ext is None or abs(ext.t - t_next) > self.cfg.external_max_age_s:
            return own, False
        if own is not None and found and self._streak >= self.cfg.track_min_hits:
            return own, False  # an established track is not overridden
        if own is not None:  # move the external prediction to t_next with the track's velocity
            du, dv = self._vel[0] * (t_next - ext.t), self._vel[1] * (t_next - ext.t)
        else:
            du = dv = 0.0
        u, v = ext.u + float(du), ext.v + float(dv)
        if not Window.full(self.cfg.image_size).contains(u, v):
            return own, False  # off the image: nothing to window there
        r = ext.r if ext.r is not None else (own[2] if own is not None else math.nan)
        return (u, v, float(r)), True

    def _window(self, predicted: tuple[float, float, float]) -> Window:
        """Window of side max(roi_size, roi_radius_factor * r) centred on the prediction."""
        w_img, h_img = self.cfg.image_size
        u, v, r = predicted
        side = self.cfg.roi_size_px
        if math.isfinite(r):
            grown = math.ceil(self.cfg.roi_radius_factor * r)
            if grown > side:  # grow in steps of 25 px: a camera keeps few window sizes
                side += 25 * math.ceil((grown - side) / 25)
        w, h = min(side, w_img), min(side, h_img)
        # pixels x0 .. x0 + w - 1 are centred on x0 + (w - 1) / 2 (OpenCV convention)
        x0 = _clamped_start(u, w, w_img)
        y0 = _clamped_start(v, h, h_img)
        return Window(x0, y0, w, h)


def _clamped_start(c: float, n: int, n_img: int) -> int:
    """First pixel of an n-pixel span centred on c, clamped to [0, n_img - n] (0 if c is NaN)."""
    if not math.isfinite(c):
        return 0
    return int(np.clip(math.floor(c - (n - 1) / 2.0 + 0.5), 0, n_img - n))
