"""Benchmark core for `ballcatch bench vision`: speed and accuracy of the ball detector.

`bench_vision` times the detector in a ROI window and on the full frame, times a plain
baseline (full-frame OpenCV HSV `inRange` + `findContours` + the largest contour's moments)
and measures accuracy on labelled frames. `synthetic_frames` draws labelled frames (a shaded,
anti-aliased orange ball at a sub-pixel centre on a cluttered background with red, yellow and
brown distractors and a green glove, brightness scaled by 0.6-1.4, Gaussian noise) so the
bench also runs without the simulator.

The timing uses an injectable clock (`time.perf_counter` by default): a benchmark has to read
a clock, the detector itself never does.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from vision_service.config import VisionConfig
from vision_service.detector import BallDetector, Prediction

BALL_RGB = (1.0, 0.45, 0.0)
GLOVE_RGB = (0.1, 0.6, 0.2)
DISTRACTOR_RGB = ((0.8, 0.1, 0.1), (0.9, 0.8, 0.1), (0.5, 0.3, 0.15))  # red, yellow, brown


@dataclass(frozen=True)
class LabelledFrame:
    """A full frame and the ball's true centre (None when the ball is not fully in view)."""

    image: npt.NDArray[np.uint8]  # HxWx3 RGB
    centre: tuple[float, float] | None  # [px] OpenCV convention (pixel centres at integers)
    radius_px: float | None = None  # [px] true apparent radius, when known


def draw_ball(
    img: npt.NDArray[np.float64],
    centre: tuple[float, float],
    radius: float,
    rgb: tuple[float, float, float] = BALL_RGB,
    light: tuple[float, float, float] = (-0.3, -0.4, 0.87),
    specular: float = 0.35,
    supersample: int = 4,
) -> None:
    """Paint a Lambert-shaded, anti-aliased sphere into a float RGB image in [0, 1], in place.

    `centre` is in OpenCV pixel coordinates (pixel (i, j) covers [i - .5, i + .5]).
    """
    h, w, _ = img.shape
    u, v = centre
    x0, x1 = max(int(np.floor(u - radius - 1)), 0), min(int(np.ceil(u + radius + 1)), w)
    y0, y1 = max(int(np.floor(v - radius - 1)), 0), min(int(np.ceil(v + radius + 1)), h)
    if x0 >= x1 or y0 >= y1:
        return
    s = supersample
    offs = (np.arange(s) + 0.5) / s - 0.5
    xs = (np.arange(x0, x1)[:, None] + offs[None, :]).ravel()
    ys = (np.arange(y0, y1)[:, None] + offs[None, :]).ravel()
    dx = (xs[None, :] - u) / radius
    dy = (ys[:, None] - v) / radius
    rho2 = dx * dx + dy * dy
    inside = rho2 < 1.0
    nz = np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0))
    lx, ly, lz = np.asarray(light) / np.linalg.norm(light)
    lam = np.clip(dx * lx + dy * ly + nz * lz, 0.0, 1.0)
    shade = 0.3 + 0.7 * lam  # ambient + diffuse
    hx, hy, hz = lx, ly, lz + 1.0  # Blinn half vector with the viewer along +z
    hn = np.sqrt(hx * hx + hy * hy + hz * hz)
    spec = specular * np.clip((dx * hx + dy * hy + nz * hz) / hn, 0.0, 1.0) ** 40
    col = shade[..., None] * np.asarray(rgb) + spec[..., None]
    col = np.where(inside[..., None], col, 0.0)
    nh, nw = y1 - y0, x1 - x0
    cover = inside.reshape(nh, s, nw, s).mean(axis=(1, 3))[..., None]
    col_px = col.reshape(nh, s, nw, s, 3).sum(axis=(1, 3)) / (s * s)
    patch = img[y0:y1, x0:x1]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_col = np.where(cover > 0, col_px / np.maximum(cover, 1e-12), 0.0)
    img[y0:y1, x0:x1] = patch * (1.0 - cover) + mean_col * cover


def cluttered_background(
    rng: np.random.Generator, size: tuple[int, int] = (500, 375), n_distractors: int = 8
) -> npt.NDArray[np.float64]:
    """A float RGB background: grey gradient, low-saturation blocks, coloured distractors."""
    w, h = size
    gy, gx = np.mgrid[0:h, 0:w]
    base = 0.35 + 0.25 * (gx / w) * rng.uniform(-1, 1) + 0.15 * (gy / h) * rng.uniform(-1, 1)
    img = np.repeat(base[..., None], 3, axis=2) * rng.uniform(0.9, 1.1, 3)
    for _ in range(12):  # low-saturation clutter
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        g = rng.uniform(0.1, 0.9)
        col = np.clip(g + rng.uniform(-0.06, 0.06, 3), 0, 1)
        cv2.rectangle(
            img,
            (x, y),
            (x + int(rng.integers(10, 90)), y + int(rng.integers(10, 90))),
            col.tolist(),
            -1,
        )
    for i in range(n_distractors):
        col = np.asarray(DISTRACTOR_RGB[i % 3]) * rng.uniform(0.7, 1.0)
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        kind = i % 4
        if kind == 0:
            cv2.circle(img, (x, y), int(rng.integers(4, 30)), col.tolist(), -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(
                img,
                (x, y),
                (x + int(rng.integers(8, 80)), y + int(rng.integers(8, 60))),
                col.tolist(),
                -1,
            )
        else:
            cv2.ellipse(
                img,
                (x, y),
                (int(rng.integers(5, 40)), int(rng.integers(3, 20))),
                float(rng.uniform(0, 180)),
                0,
                360,
                col.tolist(),
                -1,
                cv2.LINE_AA,
            )
    return img


def finish(
    img: npt.NDArray[np.float64], rng: np.random.Generator, gain: float, noise_sigma: float
) -> npt.NDArray[np.uint8]:
    """Scale the brightness by `gain`, add Gaussian noise (sigma in 8-bit levels), quantise."""
    out = img * gain * 255.0 + rng.normal(0.0, noise_sigma, img.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def synthetic_frames(
    n: int,
    seed: int = 0,
    size: tuple[int, int] = (500, 375),
    radius_range: tuple[float, float] = (4.0, 30.0),
    p_absent: float = 0.15,
    gain_range: tuple[float, float] = (0.6, 1.4),
    noise_sigma: float = 3.0,
) -> list[LabelledFrame]:
    """Labelled synthetic frames; about `p_absent` of them have no ball (label None)."""
    rng = np.random.default_rng(seed)
    w, h = size
    frames: list[LabelledFrame] = []
    for _ in range(n):
        img = cluttered_background(rng, size)
        if rng.uniform() < 0.5:  # a glove somewhere
            gx, gy = int(rng.integers(0, w)), int(rng.integers(0, h))
            cv2.ellipse(img, (gx, gy), (14, 10), 20.0, 0, 360, GLOVE_RGB, -1, cv2.LINE_AA)
        gain = float(rng.uniform(*gain_range))
        if rng.uniform() < p_absent:
            frames.append(LabelledFrame(finish(img, rng, gain, noise_sigma), None, None))
            continue
        r = float(rng.uniform(*radius_range))
        c = (float(rng.uniform(r + 2, w - r - 2)), float(rng.uniform(r + 2, h - r - 2)))
        cv2.circle(img, (int(c[0]), int(c[1])), int(r * 1.6 + 3), (0.4, 0.4, 0.42), -1)
        lx, ly, lz = rng.normal(0, 0.4, 3) + np.array([0.0, 0.0, 1.0])
        draw_ball(img, c, r, light=(float(lx), float(ly), float(lz)))
        frames.append(LabelledFrame(finish(img, rng, gain, noise_sigma), c, r))
    return frames


def baseline_detect(image_rgb: npt.NDArray[np.uint8]) -> tuple[float, float] | None:
    """Plain baseline: HSV `inRange` on the full frame, largest contour's moments centroid."""
    hsv = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, (7, 180, 40), (20, 255, 255))  # OpenCV hue 0-180: 14-40 deg
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea)
    m = cv2.moments(c)
    if m["m00"] <= 0:
        return None
    return (m["m10"] / m["m00"], m["m01"] / m["m00"])


def _percentiles(ms: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(ms, dtype=np.float64)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def roi_origin(centre: tuple[float, float], roi: int, size: tuple[int, int]) -> tuple[int, int]:
    """Top-left pixel of a roi x roi window centred on `centre`, clamped inside the image."""
    w, h = size
    x0 = int(np.clip(math.floor(centre[0] - (roi - 1) / 2 + 0.5), 0, w - roi))
    y0 = int(np.clip(math.floor(centre[1] - (roi - 1) / 2 + 0.5), 0, h - roi))
    return x0, y0


def accuracy(
    frames: Sequence[LabelledFrame], cfg: VisionConfig | None = None, gate_px: float = 3.0
) -> dict[str, float]:
    """Full-frame detection accuracy on labelled frames.

    Returns centroid error p50/p95 (frames with a label and a detection), detection rate
    (labelled frames detected within `gate_px`), false-positive rate (frames labelled None
    with a detection) and wrong-detection rate (labelled frames detected farther than
    `gate_px`), and the apparent radius's error where the true radius is known (detections
    within `gate_px`): ``radius_err_px_p50``/``_p95`` (|r - r_true| [px]) and
    ``radius_rel_err_p50``/``_p95`` (|r - r_true| / r_true), with ``radius_bias_px`` (the
    mean of r - r_true), the figures behind the estimator's radius noise model
    (``EstimatorConfig.radius_sigma_px``, ``radius_rel_sigma``).
    """
    det = BallDetector(cfg)
    errs: list[float] = []
    r_err: list[float] = []  # [px] r - r_true
    r_true: list[float] = []  # [px]
    n_pos = n_hit = n_wrong = n_neg = n_fp = 0
    for f in frames:
        d = det.detect(f.image)
        if f.centre is None:
            n_neg += 1
            n_fp += int(d.found)
            continue
        n_pos += 1
        if d.found:
            e = float(np.hypot(d.u - f.centre[0], d.v - f.centre[1]))
            errs.append(e)
            n_hit += int(e <= gate_px)
            n_wrong += int(e > gate_px)
            if e <= gate_px and f.radius_px is not None and np.isfinite(d.radius_px):
                r_err.append(float(d.radius_px) - f.radius_px)
                r_true.append(f.radius_px)
    err = np.asarray(errs) if errs else np.asarray([np.nan])
    re = np.abs(np.asarray(r_err)) if r_err else np.asarray([np.nan])
    rel = re / np.asarray(r_true) if r_err else np.asarray([np.nan])
    return {
        "centroid_err_px_p50": float(np.percentile(err, 50)),
        "centroid_err_px_p95": float(np.percentile(err, 95)),
        "detection_rate": n_hit / n_pos if n_pos else float("nan"),
        "false_positive_rate": n_fp / n_neg if n_neg else float("nan"),
        "wrong_detection_rate": n_wrong / n_pos if n_pos else float("nan"),
        "radius_err_px_p50": float(np.percentile(re, 50)),
        "radius_err_px_p95": float(np.percentile(re, 95)),
        "radius_rel_err_p50": float(np.percentile(rel, 50)),
        "radius_rel_err_p95": float(np.percentile(rel, 95)),
        "radius_bias_px": float(np.mean(r_err)) if r_err else float("nan"),
    }


def timing(
    frames: Sequence[LabelledFrame],
    cfg: VisionConfig | None = None,
    repeats: int = 1,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, float]:
    """Per-frame time [ms] (p50, p99) in the ROI window, on the full frame, and the baseline."""
    c = cfg if cfg is not None else VisionConfig()
    det = BallDetector(c)
    size = c.image_size
    roi_ms: list[float] = []
    full_ms: list[float] = []
    base_ms: list[float] = []
    for f in list(frames[:3]):  # warm-up (allocations, OpenCV dispatch)
        det.detect(f.image)
        baseline_detect(f.image)
    windows = []
    for f in frames:
        centre = f.centre if f.centre is not None else (size[0] / 2, size[1] / 2)
        x0, y0 = roi_origin(centre, c.roi_size_px, size)
        win = f.image[y0 : y0 + c.roi_size_px, x0 : x0 + c.roi_size_px]
        windows.append((win, (x0, y0), Prediction(centre[0], centre[1], f.radius_px)))
    gc_was_enabled = gc.isenabled()
    gc.disable()  # a collection inside a timed call is not the detector's cost
    try:
        _timed_passes(det, windows, frames, repeats, clock, (roi_ms, full_ms, base_ms))
    finally:
        if gc_was_enabled:
            gc.enable()
    roi50, roi99 = _percentiles(roi_ms)
    full50, full99 = _percentiles(full_ms)
    base50, base99 = _percentiles(base_ms)
    return {
        "roi_ms_p50": roi50,
        "roi_ms_p99": roi99,
        "full_ms_p50": full50,
        "full_ms_p99": full99,
        "baseline_full_ms_p50": base50,
        "baseline_full_ms_p99": base99,
        "n_timed_frames": float(len(roi_ms)),
    }


def bench_vision(
    frames: Sequence[LabelledFrame] | None = None,
    cfg: VisionConfig | None = None,
    repeats: int = 3,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, float]:
    """Speed and accuracy figures of the detector (synthetic frames when none are given).

    Keys: roi_ms_p50, roi_ms_p99, full_ms_p50, full_ms_p99, baseline_full_ms_p50,
    baseline_full_ms_p99, n_timed_frames, centroid_err_px_p50, centroid_err_px_p95,
    detection_rate, false_positive_rate, wrong_detection_rate, baseline_centroid_err_px_p50,
    baseline_detection_rate.
    """
    fr = list(frames) if frames is not None else synthetic_frames(200, seed=1)
    out = timing(fr, cfg, repeats, clock)
    out.update(accuracy(fr, cfg))
    out.update(_baseline_accuracy(fr))
    return out


def _baseline_accuracy(frames: Sequence[LabelledFrame], gate_px: float = 3.0) -> dict[str, float]:
    errs: list[float] = []
    n_pos = n_hit = 0
    for f in frames:
        if f.centre is None:
            continue
        n_pos += 1
        b = baseline_detect(f.image)
        if b is not None:
            e = float(np.hypot(b[0] - f.centre[0], b[1] - f.centre[1]))
            errs.append(e)
            n_hit += int(e <= gate_px)
    return {
        "baseline_centroid_err_px_p50": float(np.median(errs)) if errs else float("nan"),
        "baseline_detection_rate": n_hit / n_pos if n_pos else float("nan"),
    }


def _timed_passes(
    det: BallDetector,
    windows: Sequence[tuple[npt.NDArray[np.uint8], tuple[int, int], Prediction]],
    frames: Sequence[LabelledFrame],
    repeats: int,
    clock: Callable[[], float],
    out: tuple[list[float], list[float], list[float]],
) -> None:
    """Time each mode in its own pass (as a running tracker would see it), into `out` [ms]."""
    roi_ms, full_ms, base_ms = out
    for _ in range(repeats):
        for win, origin, pred in windows:
            t0 = clock()
            det.detect(win, origin, pred)
            roi_ms.append((clock() - t0) * 1e3)
        for f in frames:
            t0 = clock()
            det.detect(f.image)
            full_ms.append((clock() - t0) * 1e3)
        for f in frames:
            t0 = clock()
            baseline_detect(f.image)
            base_ms.append((clock() - t0) * 1e3)
