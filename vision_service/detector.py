"""Ball detection by equalised HSL colour clustering (paper section 3.1).

Pipeline of `BallDetector.detect` on an RGB window (or the full frame):

1. RGB -> HLS with OpenCV (8-bit, hue over the full 0-255 range, 1.41 deg per code).
2. The equalised test: one look-up table per channel. The hue table is the ball's hue
   histogram normalised to a peak of 1 (learned by `calibration.py`, or a trapezoidal window
   around the configured hue) and thresholded at `hue_weight_min`; the S and L tables are
   min/max bounds. The saturation tested is the exposure-invariant chroma ratio
   (max - min) / (max + min) of the RGB channels (`chroma_saturation`), not HLS's S: the two
   agree for L <= 0.5, but above it HLS divides by 2 - max - min, so a colour's S grows as
   the light brightens it (the brown panel (0.5, 0.3, 0.15), S 0.54 at the standard light,
   reaches the ball's 0.72 at x1.5 with the ball's hue). Hue and this saturation do not
   change when the light is scaled, until a channel clips (a clipped channel only lowers
   the ratio, and turns the ball's hue towards yellow: the outer contour of the unclipped
   rim still gives its disc, step 7); the L bounds only drop black and specular pixels.
3. Morphological closing (fills the pinholes a saturated specular highlight leaves, whose hue
   drifts to yellow) then opening (removes noise and the thin orange-like seams that
   anti-aliasing leaves between red and yellow regions).
4. Blobs by `cv2.connectedComponentsWithStats`, filtered by area.
5. For the best few blobs: the outer contour, a robust circle fit to its points (points on the
   window's border and inward outliers from occluders are dropped), the fill ratio.
6. Neighbourhood selection against the predicted position and radius when several remain.
7. Centre: the area centroid of the outer contour (holes such as the specular highlight are
   ignored) when the disc is complete, the circle fit's centre when it is cut by the window or
   occluded.

Coordinates are full-frame pixels in OpenCV convention (pixel (i, j) has its centre at (i, j)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from schemas.errors import MessageError
from vision_service.config import VisionConfig

_HUE_CODES = 256  # OpenCV's *_FULL HLS conversions map [0, 360) deg onto 0..255
_MAX_REFINED = 5  # at most this many blobs get the (costlier) contour / circle analysis


class ImageFormatError(MessageError):
    """An image is not an HxWx3 uint8 RGB array."""


@dataclass(frozen=True)
class Prediction:
    """Where the ball is expected, in full-frame pixels (OpenCV convention)."""

    u: float  # [px]
    v: float  # [px]
    radius_px: float | None = None  # [px] expected apparent radius, if known


@dataclass(frozen=True)
class Detection:
    """Result of one detector call; every call returns one, `found` False included.

    When `found` is False, `u`, `v` and `radius_px` are NaN and `confidence` is 0.
    """

    found: bool
    u: float  # [px] full-frame, OpenCV convention (pixel centres at integers)
    v: float  # [px]
    radius_px: float  # [px] apparent radius
    confidence: float  # in [0, 1]
    area_px: int  # pixels of the selected blob
    n_candidates: int  # blobs that passed the area filter

    @staticmethod
    def missing(n_candidates: int = 0) -> Detection:
        """A 'not found' detection."""
        return Detection(False, math.nan, math.nan, math.nan, 0.0, 0, n_candidates)


@dataclass(frozen=True)
class Blob:
    """A connected component that passed the area filter (window pixel-index coordinates)."""

    label: int
    area_px: int
    bbox: tuple[int, int, int, int]  # x, y, w, h
    centroid: tuple[float, float]  # pixel-index coordinates (centre of pixel 0 is 0.0)


@dataclass(frozen=True)
class _Fit:
    """Geometry of one blob after contour analysis (window pixel-index coordinates)."""

    x: float
    y: float
    radius: float  # [px] radius of the disc (edge, not boundary pixel centres)
    fill: float  # visible area / fitted disc area, in [0, 1]
    inliers: float  # fraction of usable contour points on the fitted circle


def hue_weights(
    hue_deg: float, halfwidth_deg: float, hist: tuple[float, ...] | None = None
) -> npt.NDArray[np.float64]:
    """Weight in [0, 1] of each of the 256 OpenCV full-range hue codes.

    With `hist` (bins spread evenly over [0, 360) deg) the weights are the histogram normalised
    to a peak of 1 (the equalised histogram); otherwise a trapezoid: 1 within 75 % of
    `halfwidth_deg` of `hue_deg`, falling linearly to 0 at `halfwidth_deg`.
    """
    deg = (np.arange(_HUE_CODES, dtype=np.float64) + 0.5) * (360.0 / _HUE_CODES)
    if hist is not None:
        h = np.asarray(hist, dtype=np.float64)
        idx = np.minimum((deg / 360.0 * h.size).astype(np.int64), h.size - 1)
        peak = float(h.max())
        return h[idx] / peak if peak > 0.0 else np.zeros(_HUE_CODES)
    d = np.abs((deg - hue_deg + 180.0) % 360.0 - 180.0)  # [deg] circular distance
    ramp = 0.25 * halfwidth_deg
    return np.clip((halfwidth_deg - d) / ramp, 0.0, 1.0)


class ColourSegmenter:
    """Binarises an RGB image with the equalised HSL test and returns area-filtered blobs."""

    def __init__(
        self,
        hue_lut_weights: npt.NDArray[np.float64],
        weight_min: float,
        s_range: tuple[float, float],
        l_range: tuple[float, float],
        kernel_px: int,
        area_range_px: tuple[int, int],
    ) -> None:
        """Build the three per-channel look-up tables and the morphology kernel.

        Args:
            hue_lut_weights: (256,) weight of every hue code (see `hue_weights`).
            weight_min: hue codes with a weight below this fail the test.
            s_range: (min, max) HLS saturation in [0, 1].
            l_range: (min, max) HLS lightness in [0, 1].
            kernel_px: side of the closing + opening kernel (cross for 3, else ellipse; 1: off).
            area_range_px: (min, max) blob area kept.
        """
        h_ok = hue_lut_weights >= weight_min
        lo_l, hi_l = _code_range(l_range)
        self._s_range = (float(s_range[0]), float(s_range[1]))
        run = _single_run(h_ok)
        if run is not None:  # a contiguous hue interval: one inRange does hue and L
            self._lo = (float(run[0]), lo_l, 0.0)
            self._hi = (float(run[1]), hi_l, 255.0)
            self._hue_lut: npt.NDArray[np.uint8] | None = None
        else:  # learned or wrapping histogram: L by inRange, hue by a look-up table
            self._lo = (0.0, lo_l, 0.0)
            self._hi = (255.0, hi_l, 255.0)
            self._hue_lut = (h_ok.astype(np.uint8) * 255).reshape(256, 1)
        shape = cv2.MORPH_CROSS if kernel_px <= 3 else cv2.MORPH_ELLIPSE
        self._kernel = (
            cv2.getStructuringElement(shape, (kernel_px, kernel_px)) if kernel_px > 1 else None
        )
        self._area_range = area_range_px

    def mask(self, image_rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """Binary mask (0/255) of the pixels that pass the colour test, after close + open."""
        _check_image(image_rgb)
        hls = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HLS_FULL)
        mask = cv2.inRange(hls, self._lo, self._hi)
        mask = cv2.bitwise_and(mask, _saturation_mask(image_rgb, self._s_range))
        if self._hue_lut is not None:
            hue_ok = cv2.LUT(cv2.extractChannel(hls, 0), self._hue_lut)
            mask = cv2.bitwise_and(mask, hue_ok)
        if self._kernel is not None:  # close the highlight's pinholes, then open away noise
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._kernel)
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        return cast(npt.NDArray[np.uint8], mask)

    def blobs(self, mask: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.int32], list[Blob]]:
        """Label the mask and return (labels, blobs within the area range, largest first).

        Labelling runs on the bounding box of the mask's pixels only (the mask is sparse, and
        labelling costs in proportion to the area); `labels` covers that box and the blobs'
        coordinates are in the mask's frame, so `labels` is indexed with `bbox` minus the
        returned offset: use `label_window` to get both.
        """
        labels, _, blobs = self.label_window(mask)
        return labels, blobs

    def label_window(
        self, mask: npt.NDArray[np.uint8]
    ) -> tuple[npt.NDArray[np.int32], tuple[int, int], list[Blob]]:
        """Label the mask's non-empty bounding box: (labels, box offset (x, y), blobs).

        Blob coordinates are in the mask's frame; `labels[y - oy, x - ox]` is pixel (x, y).
        """
        bx, by, bw, bh = cv2.boundingRect(mask)
        if bw == 0 or bh == 0:
            return np.zeros((0, 0), np.int32), (0, 0), []
        n, labels, stats, cents = cv2.connectedComponentsWithStats(
            mask[by : by + bh, bx : bx + bw], connectivity=8
        )
        if n <= 1:
            return cast(npt.NDArray[np.int32], labels), (bx, by), []
        areas = stats[1:, cv2.CC_STAT_AREA]
        keep = np.flatnonzero((areas >= self._area_range[0]) & (areas <= self._area_range[1]))
        keep = keep[np.argsort(-areas[keep], kind="stable")]
        out = [
            Blob(
                label=int(k + 1),
                area_px=int(areas[k]),
                bbox=(
                    int(stats[k + 1, 0]) + bx,
                    int(stats[k + 1, 1]) + by,
                    int(stats[k + 1, 2]),
                    int(stats[k + 1, 3]),
                ),
                centroid=(float(cents[k + 1, 0]) + bx, float(cents[k + 1, 1]) + by),
            )
            for k in keep
        ]
        return cast(npt.NDArray[np.int32], labels), (bx, by), out


class BallDetector:
    """The paper's ball detector: equalised HSL clustering, blob filtering, selection."""

    def __init__(self, cfg: VisionConfig | None = None) -> None:
        """Build the colour test from `cfg` (defaults: the orange ball of the contracts)."""
        self.cfg = cfg if cfg is not None else VisionConfig()
        c = self.cfg
        self.segmenter = ColourSegmenter(
            hue_weights(c.ball_hue_deg, c.hue_halfwidth_deg, c.hue_hist),
            c.hue_weight_min,
            (c.s_min, c.s_max),
            (c.l_min, c.l_max),
            c.morph_kernel_px,
            (c.min_blob_area_px, c.max_blob_area_px),
        )

    def detect(
        self,
        image_rgb: npt.NDArray[np.uint8],
        origin: tuple[int, int] = (0, 0),
        prediction: Prediction | None = None,
    ) -> Detection:
        """Find the ball in `image_rgb`, a window whose top-left pixel is `origin` in the frame.

        Args:
            image_rgb: HxWx3 uint8 RGB window (a view into the full frame is fine).
            origin: (x0, y0) full-frame pixel index of the window's top-left pixel.
            prediction: expected ball position/radius in full-frame pixels, used to choose
                among several blobs and to scale the confidence.

        Returns:
            The detection, in full-frame pixel coordinates (OpenCV convention).
        """
        mask = self.segmenter.mask(image_rgb)
        labels, offset, blobs = self.segmenter.label_window(mask)
        if not blobs:
            return Detection.missing(0)
        x0, y0 = origin
        pred_w = None
        if prediction is not None and _finite(prediction):  # window pixel-index coordinates
            pred_w = (prediction.u - x0, prediction.v - y0, prediction.radius_px)
        candidates = _preselect(blobs, pred_w, self.cfg.pred_gate_radii)
        h, w = mask.shape
        best: tuple[float, Blob, _Fit] | None = None
        for blob in candidates:
            fit = _fit_blob(labels, offset, blob, (w, h))
            if fit is None or fit.fill < self.cfg.min_fill_ratio:
                continue
            score = _score(blob, fit, pred_w, self.cfg.pred_gate_radii)
            if best is None or score > best[0]:
                best = (score, blob, fit)
        if best is None:
            return Detection.missing(len(blobs))
        _, blob, fit = best
        conf = fit.fill * fit.inliers * _proximity(fit, pred_w, self.cfg.pred_gate_radii)
        return Detection(
            found=True,
            u=fit.x + x0,
            v=fit.y + y0,
            radius_px=fit.radius,
            confidence=float(np.clip(conf, 0.0, 1.0)),
            area_px=blob.area_px,
            n_candidates=len(blobs),
        )


def chroma_saturation(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
    """(max - min) / (max + min) of each pixel's RGB channels, in [0, 1] (0 for black).

    HLS's saturation below L = 0.5; unlike it above, unchanged when the pixel's channels are
    all scaled by one exposure or light factor (until one clips).
    """
    f = np.asarray(rgb, dtype=np.float64)
    mx, mn = f.max(axis=-1), f.min(axis=-1)
    tot = mx + mn
    return np.divide(mx - mn, tot, out=np.zeros_like(tot), where=tot > 0.0)


def _saturation_mask(image_rgb: npt.NDArray[np.uint8], s_range: tuple[float, float]
                     ) -> npt.NDArray[np.uint8]:
    """0/255 mask of the pixels whose `chroma_saturation` lies in ``s_range`` (ends included).

    s_min <= (mx - mn) / (mx + mn) is (1 - s_min) mx - (1 + s_min) mn >= 0: no division.
    """
    r, g, b = cv2.split(image_rgb)
    mx = cv2.max(cv2.max(r, g), b)
    mn = cv2.min(cv2.min(r, g), b)
    lo, hi = s_range
    big = 4.0 * 255.0  # above any weighted sum of two 8-bit values
    ok = cv2.inRange(cv2.addWeighted(mx, 1.0 - lo, mn, -(1.0 + lo), 0.0, dtype=cv2.CV_32F),
                     0.0, big)
    ok = cv2.bitwise_and(ok, cv2.inRange(mx, 1, 255))  # black has no saturation
    if hi < 1.0:
        ok = cv2.bitwise_and(ok, cv2.inRange(
            cv2.addWeighted(mx, 1.0 - hi, mn, -(1.0 + hi), 0.0, dtype=cv2.CV_32F), -big, 0.0))
    return cast(npt.NDArray[np.uint8], ok)


def _code_range(r: tuple[float, float]) -> tuple[float, float]:
    """An inclusive [0, 1] range as 8-bit codes (a code passes when lo <= code <= hi)."""
    return float(math.ceil(r[0] * 255.0 - 1e-9)), float(math.floor(r[1] * 255.0 + 1e-9))


def _single_run(ok: npt.NDArray[np.bool_]) -> tuple[int, int] | None:
    """(first, last) when the True codes form one interval that does not wrap, else None."""
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return (1, 0)  # empty: inRange with lo > hi passes nothing
    if int(idx[-1] - idx[0]) + 1 == idx.size:
        return int(idx[0]), int(idx[-1])
    return None


def _check_image(image: npt.NDArray[np.uint8]) -> None:
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ImageFormatError(
            f"expected an HxWx3 uint8 RGB image, got shape {image.shape} dtype {image.dtype}"
        )
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise ImageFormatError(f"empty image of shape {image.shape}")


def _preselect(
    blobs: list[Blob], pred: tuple[float, float, float | None] | None, gate_radii: float
) -> list[Blob]:
    """The few blobs worth a contour analysis: the nearest to the prediction, else the largest."""
    if pred is None or len(blobs) <= _MAX_REFINED:
        return blobs[:_MAX_REFINED]
    px, py, _ = pred
    d2 = [math.hypot(b.centroid[0] - px, b.centroid[1] - py) for b in blobs]  # no overflow
    order = np.argsort(d2, kind="stable")[:_MAX_REFINED]
    return [blobs[int(i)] for i in order]


def _finite(p: Prediction) -> bool:
    """A prediction with finite numbers (a NaN or infinite one is no prediction at all)."""
    return math.isfinite(p.u) and math.isfinite(p.v) and (
        p.radius_px is None or math.isfinite(p.radius_px))


def _proximity(fit: _Fit, pred: tuple[float, float, float | None] | None, gate: float) -> float:
    """Gaussian factor in (0, 1] of the distance (and size ratio) to the prediction."""
    if pred is None:
        return 1.0
    px, py, pr = pred
    scale = gate * max(pr if pr is not None else fit.radius, 2.0)  # [px]
    d = math.hypot(fit.x - px, fit.y - py) / scale  # (hypot: no overflow for far predictions)
    size = math.log(max(fit.radius, 0.5) / max(pr, 0.5)) / math.log(2.0) if pr else 0.0
    return math.exp(-0.5 * (d * d + size * size))  # (products: inf, never OverflowError)


def _score(
    blob: Blob, fit: _Fit, pred: tuple[float, float, float | None] | None, gate: float
) -> float:
    """Selection score: shape quality times proximity (with a prediction) or times area."""
    quality = fit.fill * fit.inliers
    if pred is None:
        return quality * blob.area_px
    return quality * _proximity(fit, pred, gate)


def _fit_blob(
    labels: npt.NDArray[np.int32], offset: tuple[int, int], blob: Blob, size: tuple[int, int]
) -> _Fit | None:
    """Contour analysis of one blob: area centroid or robust circle fit, fill ratio."""
    x, y, w, h = blob.bbox
    lx, ly = x - offset[0], y - offset[1]
    sub = cv2.compare(labels[ly : ly + h, lx : lx + w], blob.label, cv2.CMP_EQ)  # type: ignore[call-overload]
    contours, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    contour = max(contours, key=len)
    m = cv2.moments(contour)
    area_poly = float(m["m00"])  # [px^2] polygon through the boundary pixel centres
    if area_poly <= 0.0 or len(contour) < 8:  # tiny blob: its pixel centroid is all we have
        r = math.sqrt(blob.area_px / math.pi)
        return _Fit(blob.centroid[0], blob.centroid[1], r, 1.0, 1.0)
    pts = contour.reshape(-1, 2).astype(np.float64)  # boundary pixel centres, bbox coords
    width, height = size
    truncated = False
    usable = pts
    if x <= 0 or y <= 0 or x + w >= width or y + h >= height:  # the box touches the border
        on_border = (
            (pts[:, 0] <= -x)
            | (pts[:, 1] <= -y)
            | (pts[:, 0] >= width - 1 - x)
            | (pts[:, 1] >= height - 1 - y)
        )
        truncated = bool(on_border.any())
        usable = pts[~on_border] if truncated else pts
    if len(usable) < 5:
        return None
    circ = _kasa(usable)
    if circ is None:
        return None
    inliers = _inlier_fraction(usable, circ)
    if not truncated and inliers >= 0.9:  # complete disc: the area centroid is the most precise
        fill = min(1.0, area_poly / (math.pi * circ[2] ** 2))
        cx = float(m["m10"] / area_poly) + x
        cy = float(m["m01"] / area_poly) + y
        return _Fit(cx, cy, math.sqrt(area_poly / math.pi) + 0.5, fill, inliers)
    robust = _robust_circle(usable, circ)
    if robust is None:
        return None
    cx, cy, rc, inliers = robust
    fill = min(1.0, area_poly / (math.pi * rc * rc)) if rc > 0 else 0.0
    return _Fit(cx + x, cy + y, rc + 0.5, fill, inliers)


def _kasa(pts: npt.NDArray[np.float64]) -> tuple[float, float, float] | None:
    """Algebraic (Kasa) circle fit in closed form: centre and radius, or None when degenerate."""
    mx, my = (np.add.reduce(pts, axis=0) / len(pts)).tolist()  # the mean, without its overhead
    a = pts[:, 0] - mx
    b = pts[:, 1] - my
    q = a * a + b * b
    suu, svv, suv = float(a @ a), float(b @ b), float(a @ b)
    r1 = 0.5 * float(a @ q)
    r2 = 0.5 * float(b @ q)
    det = suu * svv - suv * suv
    if abs(det) < 1e-9:
        return None
    uc = (r1 * svv - r2 * suv) / det
    vc = (r2 * suu - r1 * suv) / det
    rad2 = uc * uc + vc * vc + (suu + svv) / len(pts)
    if not math.isfinite(rad2) or rad2 <= 0.0:
        return None
    return float(uc + mx), float(vc + my), math.sqrt(rad2)


def _inlier_fraction(pts: npt.NDArray[np.float64], circ: tuple[float, float, float]) -> float:
    """Fraction of points within 1 px of the circle."""
    cx, cy, r = circ
    res = np.abs(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r)
    return float(np.count_nonzero(res < 1.0)) / len(pts)


def _robust_circle(
    pts: npt.NDArray[np.float64], init: tuple[float, float, float]
) -> tuple[float, float, float, float] | None:
    """Circle fit that drops occluder edges: (cx, cy, r, inlier fraction) or None.

    Points of an occluding edge lie inside the true circle, so points well inside the current
    fit are dropped and the fit repeated; then a few Gauss-Newton steps on the geometric
    distance refine the circle on the inliers.
    """
    cx, cy, r = init
    px, py = pts[:, 0], pts[:, 1]
    keep = np.ones(len(pts), dtype=bool)
    for _ in range(5):
        res = np.hypot(px - cx, py - cy) - r  # [px]
        thr = max(0.9, 2.5 * _median(np.abs(res[keep])))
        new_keep = (res > -thr) & (res < 2.0 * thr)
        if np.count_nonzero(new_keep) < 5 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
        fit = _kasa(pts[keep])
        if fit is None:
            return None
        cx, cy, r = fit
    inl = pts[keep]
    jac = np.empty((3, len(inl)))
    jac[2] = -1.0
    for _ in range(3):  # Gauss-Newton on sum (|p - c| - r)^2
        dx, dy = inl[:, 0] - cx, inl[:, 1] - cy
        d = np.maximum(np.hypot(dx, dy), 1e-9)
        np.divide(-dx, d, out=jac[0])
        np.divide(-dy, d, out=jac[1])
        step = _solve3(jac @ jac.T, -(jac @ (d - r)))
        if step is None:
            return None
        cx, cy, r = cx + step[0], cy + step[1], r + step[2]
    if not (math.isfinite(cx) and math.isfinite(cy) and r > 0.0):
        return None
    return cx, cy, r, _inlier_fraction(pts, (cx, cy, r))


def _solve3(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]
            ) -> tuple[float, float, float] | None:
    """(a + 1e-9 I) x = b for a symmetric 3x3 a, by Cramer's rule (None: singular)."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a.tolist()
    a00, a11, a22 = a00 + 1e-9, a11 + 1e-9, a22 + 1e-9
    b0, b1, b2 = b.tolist()
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not math.isfinite(det) or abs(det) < 1e-300:
        return None
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    return ((c00 * b0 + c01 * b1 + c02 * b2) / det,
            (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det)


def _median(x: npt.NDArray[np.float64]) -> float:
    """np.median of a short 1-D array, without its generality's overhead."""
    s = np.sort(x)
    n = len(s)
    return float(0.5 * (s[(n - 1) // 2] + s[n // 2]))
