"""Learn the ball's colour test (hue histogram, S and L bounds) from labelled frames.

Given a few frames and, for each, the ball's position (u, v, r) in full-frame pixels (OpenCV
convention) or a boolean mask, `calibrate` collects the pixels well inside the ball (0.8 r) and
outside it (beyond 1.5 r), and returns a VisionConfig with:

- `s_min` / `l_min` / `l_max` from robust percentiles of the ball pixels, widened so that the
  light may be 40 % dimmer or brighter (never beyond the base config's L bounds);
- `hue_hist`: the equalised hue histogram of the ball pixels re-lit at 0.6 ... 1.4 (brightening
  clips the red channel and moves the hue, which the histogram must cover), flattened so that
  every well-populated bin weighs 1, and suppressed (by the squared ratio of ball to all
  pixel counts) in the bins where background pixels that pass the S/L bounds are not rare;
- `ball_hue_deg` / `hue_halfwidth_deg`: the circular mean of the un-relit ball hues and the
  half-width of the histogram's support.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

from schemas.errors import ConfigError
from vision_service.config import VisionConfig
from vision_service.detector import chroma_saturation

BallLabel = tuple[float, float, float] | npt.NDArray[np.bool_]
_GAINS = (0.6, 0.8, 1.0, 1.2, 1.4)  # lighting changes the test must survive


def _regions(
    shape: tuple[int, int], label: BallLabel
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """(inner ball mask, background mask) for one frame."""
    h, w = shape
    if isinstance(label, np.ndarray):
        if label.shape != (h, w):
            raise ConfigError(f"calibration mask shape {label.shape} != image shape {(h, w)}")
        m = label.astype(np.uint8)
        inner = cv2.erode(m, np.ones((3, 3), np.uint8), iterations=1).astype(bool)
        outer = cv2.dilate(m, np.ones((3, 3), np.uint8), iterations=3).astype(bool)
        return inner, ~outer
    u, v, r = label
    ys, xs = np.mgrid[0:h, 0:w]
    d2 = (xs - u) ** 2 + (ys - v) ** 2
    return d2 <= (0.8 * r) ** 2, d2 > (1.5 * r) ** 2


def _hls(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
    """(N, 3) pixels as (hue [deg], L [0-1], S [0-1]), S the detector's exposure-invariant one.

    S is `chroma_saturation` ((max - min) / (max + min)), which the detector tests, not HLS's.
    """
    px = rgb.reshape(-1, 1, 3)
    hls = cv2.cvtColor(px, cv2.COLOR_RGB2HLS_FULL).reshape(-1, 3)
    return np.column_stack([hls[:, 0] * (360.0 / 256.0), hls[:, 1] / 255.0,
                            chroma_saturation(px).reshape(-1)])


def _relit(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """The pixels (N, 3) under each lighting gain, stacked."""
    f = rgb.astype(np.float64)
    return np.concatenate([np.clip(np.rint(f * g), 0, 255) for g in _GAINS]).astype(np.uint8)


def _circ_hist(hue_deg: npt.NDArray[np.float64], n_bins: int) -> npt.NDArray[np.float64]:
    idx = np.minimum((hue_deg / 360.0 * n_bins).astype(np.int64), n_bins - 1)
    h = np.bincount(idx, minlength=n_bins).astype(np.float64)
    return 0.25 * np.roll(h, 1) + 0.5 * h + 0.25 * np.roll(h, -1)  # circular [1 2 1] smoothing


def calibrate(
    frames: Sequence[npt.NDArray[np.uint8]],
    labels: Sequence[BallLabel],
    base: VisionConfig | None = None,
    n_bins: int = 72,
) -> VisionConfig:
    """Fit the ball's hue histogram and S/L bounds; return `base` updated with them.

    Args:
        frames: full RGB frames (HxWx3 uint8).
        labels: per frame, the ball's (u, v, r) [px] (OpenCV convention) or a bool mask.
        base: the configuration to update (defaults: VisionConfig()).
        n_bins: hue histogram bins over [0, 360) deg.

    Raises:
        ConfigError: inconsistent inputs or too few ball pixels (< 30).
    """
    cfg = base if base is not None else VisionConfig()
    if len(frames) != len(labels) or not frames:
        raise ConfigError(f"need as many labels as frames (got {len(frames)}, {len(labels)})")
    ball_px, bg_px = [], []
    for img, lab in zip(frames, labels, strict=True):
        inner, bg = _regions(img.shape[:2], lab)
        ball_px.append(img[inner])
        bg_px.append(img[bg][::7])  # a subsample of the background is plenty
    ball = np.concatenate(ball_px)
    if len(ball) < 30:
        raise ConfigError(f"only {len(ball)} ball pixels in the calibration frames (need >= 30)")
    hls = _hls(ball)
    s_min = float(np.clip(np.percentile(hls[:, 2], 5) - 0.1, 0.2, 0.95))
    # the limb (outside 0.8 r) is darker than the sampled core, and the light may dim by 40 %
    l_min = float(np.clip(min(cfg.l_min, 0.36 * np.percentile(hls[:, 1], 1)), 0.02, 0.5))
    # brightening a saturated colour clips rather than lightens it; pale tints have a high S,
    # so the ceiling never rises above the base config's
    l_max = float(min(cfg.l_max, max(1.2 * np.percentile(hls[:, 1], 99), l_min + 0.1)))

    def passes(p: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        return (p[:, 2] >= s_min) & (p[:, 1] >= l_min) & (p[:, 1] <= l_max)

    base_hue = hls[passes(hls), 0]
    relit = _hls(_relit(ball))
    h_ball = _circ_hist(relit[passes(relit), 0], n_bins) / len(_GAINS)
    bg_hls = _hls(np.concatenate(bg_px))
    h_bg = _circ_hist(bg_hls[passes(bg_hls), 0], n_bins) * 7.0  # undo the subsampling
    peak = float(h_ball.max())
    equalised = np.clip(h_ball / (0.1 * peak), 0.0, 1.0)
    # raw counts: a bin where the background has as many passing pixels as the ball is unsafe
    ratio = h_ball / np.maximum(h_ball + h_bg, 1e-12)
    weights = np.where(ratio >= 0.8, equalised, equalised * ratio**2)
    ang = np.deg2rad(base_hue)
    centre = float(np.rad2deg(np.arctan2(np.sin(ang).mean(), np.cos(ang).mean())) % 360.0)
    bin_deg = (np.arange(n_bins) + 0.5) * (360.0 / n_bins)
    dist = np.abs((bin_deg - centre + 180.0) % 360.0 - 180.0)
    support = dist[weights >= cfg.hue_weight_min]
    half = float(np.clip(support.max() + 360.0 / n_bins if support.size else 10.0, 2.0, 90.0))
    update = {
        "ball_hue_deg": centre % 360.0,
        "hue_halfwidth_deg": half,
        "hue_hist": tuple(float(w) for w in weights),
        "s_min": s_min,
        "l_min": l_min,
        "l_max": l_max,
    }
    try:
        return VisionConfig.model_validate({**cfg.model_dump(), **update})
    except ValueError as exc:
        raise ConfigError(f"calibration produced an invalid config: {exc}") from exc
