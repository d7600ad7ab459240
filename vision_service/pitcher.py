"""Held or thrown? The detector tuned to the pitcher's green glove (paper 3.1).

While the ball is near the glove, or not visible at all (fully hidden by the glove), it is
HELD. At release the ball stops sharing the hand's acceleration: it flies on under gravity
while the hand goes on round its arc and slows, so the ball's image drifts away from where it
would be if still held, quadratically in time (zero relative velocity at release). Three tests
decide THROWN; each looks at the ball-glove offset o = ball - glove (image, px) measured with
sub-pixel precision (see `_fine`):

1. **Departure, one frame** (the early test). While held, o changes smoothly (the hand's
   swing, perspective, looming): a quadratic in time fitted to the last
   ``throw_fit_frames`` offsets (at least ``throw_fit_min_frames``) predicts the offset of
   the new frame. The residual's component along the held offset's direction (glove ->
   ball: the ball leaves the hand on the side it was held, away from the palm) is the
   departure d. THROWN when ``d > max(throw_depart_min_px, throw_depart_sigmas * s)``, s
   the standard error of the prediction (the fit's residual scatter, floored at
   ``throw_noise_floor_px``, times sqrt(1 + leverage), so a short or stale history asks for
   more). One-sided: a ball pushed into the glove is not a throw.
2. **Departure, two frames** (the weaker test, for a slow release): d over
   ``throw_weak_ratio`` times that threshold in two consecutive frames, and growing by the
   factor ``throw_weak_growth`` at least. A departure from the hand grows as the square of
   the time since the release, by (k + 1)^2 / k^2 from frame k to k + 1: 1.2 or more up
   to about 10 frames after it. An offset that steps once and stays (a centroid moving
   over background clutter) does not grow, and is not a throw.
3. **Displacement or separation** (for a ball that leaves sideways, or was never seen held
   long enough to fit): for ``throw_confirm_frames`` consecutive frames, the offset off
   its prediction (off the median offset, on a short history) by more than
   ``throw_disp_radii`` ball radii, ``throw_margin_px`` and sqrt(2) times test 1's
   threshold, and growing; or the ball separated from the glove's silhouette by more than
   ``max(throw_margin_px, throw_margin_radii * r)`` beyond the held gap (the median gap of
   the recent held frames: a blurred glove leaves a gap of a pixel or two round the ball
   it holds, a ball detected off the glove a constant one) and opening by at least
   ``_GAP_GROWTH_PX`` a frame.

Frames where the glove or the ball's neighbourhood touch the window's border are not
measured (cut blobs have biased centroids); frames without the ball (hidden) break the runs.

The release time is estimated from the departure's quadratic growth (sqrt(d) is linear in
t - t_release) through the departing frames, or, for test 3, by a line through the
displacement or the gap extrapolated back to zero. THROWN is latched: after the throw the
ROI follows the ball and the glove may leave the window, which must not flip the state back;
`reset()` starts a new throw. The decision can be taken back, though, on evidence: for
``_CONFIRM_FRAMES`` frames after it the gap is still measured; the release is *separated*
(confirmed) once the gap opens as in test 3, and *withdrawn* (HELD again, the held history
kept) when the ball stayed on the glove in ``_WITHDRAW_HELD_FRAMES`` of those frames without
leaving it; `withdraw()` does the same when the estimator finds no ballistic flight in the
samples after the declared release (it publishes ``release_withdrawn``).
"""

from __future__ import annotations

import colorsys
import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from vision_service.config import VisionConfig
from vision_service.detector import ColourSegmenter, Detection, hue_weights

_WEIGHT_FLOOR = 8.0  # [grey levels] chroma below this is background / sensor noise
_BALL_PAD_PX = 1.0  # [px] the ball's centroid is taken over the disc of radius r + this
_OCCLUDE_PAD_PX = 2.0  # [px] glove pixels within r + this of the ball are left out (occluded)
_HELD_PAD_PX = 2.5  # [px] ... and within r + this of where the ball is held (a wider disc)
_HELD_ITERATIONS = 4  # fixed-point steps placing the held disc relative to the glove
_HELD_GAPS = 20  # held frames whose median gap is the held gap (a blurred glove leaves one)
_MIN_HELD_GAPS = 6  # fewer held frames measured: the held gap is not known yet ...
_UNKNOWN_HELD_GAP_PX = 2.0  # [px] ... and taken as this, or the ball's radius if larger
_OTHER_BLOB_RATIO = 2.0  # a "ball" this many times the held radius (or 1 / it) is not it
_GAP_GROWTH_PX = 0.2  # [px] a frame: how much a separating gap must open (noise: ~0.05)
_CONFIRM_FRAMES = 16  # frames after THROWN watched for the ball leaving the glove (0.14 s)
_WITHDRAW_HELD_FRAMES = 12  # of those, frames with the ball on the glove that withdraw it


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
    departure_px: float | None = None  # [px] offset residual along the held direction
    separated: bool = False  # after THROWN: the ball was seen leaving the glove
    withdrawn_release: float | None = None  # [s] a release taken back (HELD again)


@dataclass(frozen=True)
class _Obs:
    """One frame's sub-pixel ball-glove offset."""

    frame: int
    t: float  # [s]
    offset: tuple[float, float]  # [px] ball - glove
    departure: float | None  # [px] its residual along the held direction (None: no fit yet)
    threshold: float | None  # [px] the one-frame threshold it was tested against
    resid: float | None  # [px] the residual's magnitude (None: no history yet)
    resid_threshold: float  # [px] test 3's threshold on it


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
        self._ball_dir = _chroma_direction(c.ball_hue_deg)
        self._glove_dir = _chroma_direction(c.glove_hue_deg)
        self._kernel = np.ones((3, 3), np.uint8)
        self._gbox = (0, 0, 0, 0)  # glove's extent in the window, set by `_measure`
        self.reset()

    def reset(self) -> None:
        """Back to HELD, forgetting any throw."""
        self._state = ThrowState.HELD
        self._run: list[tuple[float, float]] = []  # (t [s], gap [px]) of consecutive separations
        self._obs: list[_Obs] = []  # sub-pixel offsets, the departure tests' history
        self._radii: list[float] = []  # [px] recent detected ball radii
        self._t_contact: float | None = None  # [s] last frame seen touching the glove
        self._release_time: float | None = None
        self._release_frame: int | None = None
        self._gaps: list[float] = []  # [px] gaps of the recent held frames
        self._confirming = 0  # frames watched since THROWN (0: not watching)
        self._on_glove = 0  # of those, frames with the ball on the glove
        self._sep_run: list[float] = []  # [px] growing gaps beyond the held gap, since THROWN
        self._separated = False
        self._withdrawn: float | None = None

    def withdraw(self) -> None:
        """Take the THROWN decision back (HELD again), keeping the held history.

        Called when the ball still moves with the glove after the decision, or when the
        estimator found no ballistic flight in the samples after the declared release.
        """
        if self._state is not ThrowState.THROWN:
            return
        self._withdrawn = self._release_time
        self._state = ThrowState.HELD
        self._release_time = None
        self._release_frame = None
        self._run = []
        self._confirming = 0
        self._separated = False
        self._sep_run = []

    @property
    def held_radius(self) -> float | None:
        """[px] mean radius of the ball's recent detections while HELD (None: none yet)."""
        return float(np.mean(self._radii)) if self._radii else None

    @property
    def release_time(self) -> float | None:
        """[s] the release time of the current THROWN decision (None while HELD)."""
        return self._release_time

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
            if self._confirming == 0:
                return self._out(None, None)
            return self._confirm(image, origin, ball)
        if self._other_blob(ball):
            ball = Detection.missing(ball.n_candidates)  # not the ball the glove holds
        mask = self.segmenter.mask(image)
        glove, gap, gmask = self._measure(mask, origin, ball)
        if gap is None or glove is None or gmask is None:
            if not ball.found:  # hidden (by the glove) or out of view: held, runs broken
                self._run = []
            return self._out(glove, gap)
        r_ball = _radius(ball)
        margin = max(self.cfg.throw_margin_px, self.cfg.throw_margin_radii * r_ball)
        if gap > self._held_gap(margin, r_ball) and (
                not self._run or gap > self._run[-1][1] + _GAP_GROWTH_PX):
            self._run.append((t, gap))  # separated beyond the held gap, and opening
        else:
            self._run = []
            self._t_contact = t
            self._gaps = [*self._gaps, gap][-_HELD_GAPS:]
        obs = self._departure(frame_number, t, image, origin, ball, gmask)
        dep = None if obs is None else obs.departure
        how = None if obs is None else self._departed(obs)
        if how == "departure" and obs is not None:
            return self._decide(frame_number, self._estimate_departure_release(obs), glove,
                                gap, dep)
        if how == "displacement":
            return self._decide(frame_number, self._estimate_displacement_release(), glove,
                                gap, dep)
        if len(self._run) >= self.cfg.throw_confirm_frames:
            return self._decide(frame_number, self._estimate_gap_release(), glove, gap, dep)
        return self._out(glove, gap, dep)

    def _decide(self, frame_number: int, release: float, glove: tuple[float, float],
                gap: float, departure: float | None) -> PitcherState:
        self._state = ThrowState.THROWN
        self._release_frame = frame_number
        self._release_time = release
        self._confirming = 1
        self._on_glove = 0
        self._sep_run = []
        self._separated = False
        return self._out(glove, gap, departure)

    def _other_blob(self, ball: Detection) -> bool:
        """A detection of another size than the held ball's: another blob, not the ball.

        While held the ball's apparent radius changes by about 1 % a frame (it is as far as
        the glove); a detection of half or twice the held radius is an orange blob elsewhere
        (a distractor in bright light), whose offset from the glove says nothing of a throw.
        """
        held = self.held_radius
        if not ball.found or held is None or not math.isfinite(ball.radius_px):
            return False
        return not held / _OTHER_BLOB_RATIO <= ball.radius_px <= _OTHER_BLOB_RATIO * held

    def _held_gap(self, margin: float, r_ball: float) -> float:
        """[px] the gap a separation must exceed: the held frames' median gap plus the margin.

        A sharp glove touches the ball it holds (gap about 0); a blurred one leaves a gap of
        a pixel or two all the time, and a ball detected off the glove (a distractor in
        bright light) a constant gap: neither is a ball leaving the hand.

        Until ``_MIN_HELD_GAPS`` held frames were measured the held gap is not known: it is
        taken as ``_UNKNOWN_HELD_GAP_PX`` or the ball's radius ``r_ball``, whichever is larger
        (a blurred, noisy glove's first frames, blur 1.7 px and 3x the sensor noise, left
        a gap of 1.7-2.5 px round a ball of 3.3 px that noise opened over two frames:
        "thrown" at the wind-up's second frame, 0.4 s before the release). A ball first seen
        well away from the glove (too blurred to be found while held) still separates.
        """
        if len(self._gaps) < _MIN_HELD_GAPS:
            held = max(_UNKNOWN_HELD_GAP_PX, r_ball, *self._gaps)
        else:
            held = float(np.median(self._gaps))
        return max(margin, held + margin)

    def _confirm(self, image: npt.NDArray[np.uint8], origin: tuple[int, int],
                 ball: Detection) -> PitcherState:
        """After THROWN: watch the ball leave the glove, or take the decision back.

        For ``_CONFIRM_FRAMES`` frames the gap is measured as while HELD: separated (the
        release confirmed) once it exceeds the held gap and grows for
        ``throw_confirm_frames`` frames; withdrawn (HELD again) when the ball was on the
        glove (gap within the held gap) in ``_WITHDRAW_HELD_FRAMES`` of them and never
        left. A glove out of the window says nothing either way.
        """
        mask = self.segmenter.mask(image)
        glove, gap, _ = self._measure(mask, origin, ball)
        self._confirming += 1
        if gap is not None:
            r_ball = _radius(ball)
            margin = max(self.cfg.throw_margin_px, self.cfg.throw_margin_radii * r_ball)
            if gap > self._held_gap(margin, r_ball) and (
                    not self._sep_run or gap > self._sep_run[-1] + _GAP_GROWTH_PX):
                self._sep_run.append(gap)
            else:
                self._sep_run = []
                self._on_glove += 1
            if len(self._sep_run) >= self.cfg.throw_confirm_frames:
                self._separated = True
                self._confirming = 0
                return self._out(glove, gap)
        if self._confirming > _CONFIRM_FRAMES:
            self._confirming = 0
            if self._on_glove >= _WITHDRAW_HELD_FRAMES:
                self.withdraw()
        return self._out(glove, gap)

    # ------------------------------------------------------------ departure test
    def _departure(
        self, frame_number: int, t: float, image: npt.NDArray[np.uint8],
        origin: tuple[int, int], ball: Detection, gmask: npt.NDArray[np.uint8],
    ) -> _Obs | None:
        """Measure this frame's sub-pixel offset and its residuals against the held history."""
        c = self.cfg
        r_ball = _radius(ball)
        self._radii = [*self._radii, r_ball][-c.throw_fit_frames :]
        r_ref = float(np.mean(self._radii))  # steadier than one frame's radius
        ref = [o for o in self._obs if frame_number - o.frame <= 2 * c.throw_fit_frames]
        ref = ref[-c.throw_fit_frames :]
        fit = _fit_offsets(ref) if len(ref) >= c.throw_fit_min_frames else None
        pred = None if fit is None else fit.predict(t)  # the held offset expected now
        fine = self._fine(image, origin, ball, r_ref, gmask, pred)
        if fine is None:
            return None
        (bu, bv), (gu, gv) = fine
        offset = (bu - gu, bv - gv)
        disp_min = max(c.throw_margin_px, c.throw_disp_radii * r_ball)
        if fit is None:  # a short history: the displacement from its median only
            obs = _Obs(frame_number, t, offset, None, None, None, disp_min)
            if len(ref) >= 2:
                med = np.median(np.array([o.offset for o in ref]), axis=0)
                obs = _Obs(frame_number, t, offset, None, None,
                           math.hypot(offset[0] - float(med[0]), offset[1] - float(med[1])),
                           disp_min)
        else:
            assert pred is not None
            res = (offset[0] - pred[0], offset[1] - pred[1])
            ref_u, ref_v = fit.mean
            n = math.hypot(ref_u, ref_v)
            # the ball leaves the hand on the side it is held (away from the palm); over the
            # glove's centre there is no such side and the magnitude is tested instead
            d = ((res[0] * ref_u + res[1] * ref_v) / n if n > 0.5 * r_ref
                 else math.hypot(*res) / math.sqrt(2.0))
            s = max(fit.sigma, c.throw_noise_floor_px) * math.sqrt(1.0 + fit.leverage(t))
            thr = max(c.throw_depart_min_px, c.throw_depart_sigmas * s)
            obs = _Obs(frame_number, t, offset, d, thr, math.hypot(*res),
                       max(disp_min, math.sqrt(2.0) * thr))
        self._obs = [*self._obs, obs][-2 * c.throw_fit_frames :]
        return obs

    def _departed(self, obs: _Obs) -> str | None:
        """Which test, if any, says THROWN: "departure" (1, 2) or "displacement" (3)."""
        if obs.departure is not None and obs.threshold is not None:
            if obs.departure > obs.threshold:
                return "departure"
            prev = self._obs[-2] if len(self._obs) >= 2 else None
            w = self.cfg.throw_weak_ratio
            if (prev is not None and prev.departure is not None and prev.threshold is not None
                    and obs.frame - prev.frame == 1 and prev.departure > w * prev.threshold
                    and obs.departure > w * obs.threshold
                    and obs.departure > self.cfg.throw_weak_growth * prev.departure):
                return "departure"
        last = self._moving_run()
        return "displacement" if len(last) >= self.cfg.throw_confirm_frames else None

    def _moving_run(self) -> list[_Obs]:
        """The consecutive frames up to now displaced beyond their threshold, growing."""
        run: list[_Obs] = []
        for o in reversed(self._obs):
            if (o.resid is None or o.resid <= o.resid_threshold
                    or (run and (run[0].frame - o.frame != 1
                                 or o.resid >= (run[0].resid or 0.0)))):
                break
            run.insert(0, o)
        return run

    def _estimate_displacement_release(self) -> float:
        """Release for test 3: a line through the displacements, back to zero (as the gap)."""
        run = self._moving_run()
        ts = np.array([o.t for o in run])
        ys = np.array([o.resid or 0.0 for o in run])
        if len(ts) >= 2 and ts[-1] > ts[0]:
            slope, icpt = np.polyfit(ts, ys, 1)
            if slope > 0.0:
                return float(min(-icpt / slope, ts[0]))
        return float(ts[0]) if len(ts) else self._t_contact or 0.0

    def _estimate_departure_release(self, obs: _Obs) -> float:
        """Release time from the departure's quadratic growth, d ~ (t - t_r)^2.

        sqrt(d) is linear in t and zero at the release: a line through sqrt(d) of the
        departing frames (the consecutive frames up to this one whose departure passes the
        two-frame test's threshold and grows, at most 3), or, when only this frame has left,
        through it and the frame before (its departure clipped at 0). The result is kept within one
        frame period before the last frame that did not depart (that first frame after the
        release can look held) and the first departing frame.
        """
        hist = [o for o in self._obs if o.departure is not None and o.threshold is not None]
        w = self.cfg.throw_weak_ratio
        run = [obs]
        for o in reversed(hist[:-1]):
            if (run[0].frame - o.frame != 1 or o.departure is None or o.threshold is None
                    or o.departure <= w * o.threshold or o.departure >= (run[0].departure or 0)):
                break
            run.insert(0, o)
        run = run[-3:]
        before = [o for o in hist if o.frame < run[0].frame]
        prev = before[-1] if before else None
        t_prev = prev.t if prev is not None else run[0].t - self.cfg.frame_period_s
        pts = [(o.t, math.sqrt(max(o.departure or 0.0, 0.0))) for o in run]
        if len(run) == 1 and prev is not None:
            pts.insert(0, (prev.t, math.sqrt(max(prev.departure or 0.0, 0.0))))
        if len(pts) >= 2 and pts[-1][0] > pts[0][0]:
            ts = np.array([p[0] for p in pts])
            ys = np.array([p[1] for p in pts])
            slope, icpt = np.polyfit(ts, ys, 1)
            if slope > 0.0:
                lo = t_prev - (run[0].t - t_prev)
                return float(np.clip(-icpt / slope, lo, run[0].t))
        return t_prev

    def _fine(
        self, image: npt.NDArray[np.uint8], origin: tuple[int, int], ball: Detection,
        r_ref: float, gmask: npt.NDArray[np.uint8], held_at: tuple[float, float] | None,
    ) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """Sub-pixel (ball, glove) centres [px, full frame] from chroma-weighted centroids.

        Weights are the pixel's chroma along the ball's (glove's) hue, linear in the fraction
        of the pixel the object covers, so the centroids move smoothly with sub-pixel motion.

        - The ball's centroid is taken over the disc of radius r_ref + ``_BALL_PAD_PX`` around
          it (anti-aliased), recentred once: wide enough for its anti-aliased edge, narrow
          enough to leave out most of a background of a similar hue (a brown wall).
        - The glove's leaves out, softly, the ball's disc (r_ref + ``_OCCLUDE_PAD_PX``) and
          the wider disc (r_ref + ``_HELD_PAD_PX``) where the ball is when held: the glove
          centroid g plus the held offset predicted from the history (``held_at``). The held
          disc is placed relative to g itself (a fixed point, found in a few steps: moving the
          disc by x moves g by about 0.4 x), not relative to the ball. Placed relative to the
          ball, the cut through the glove pixels round the ball moves with a leaving ball, and
          the glove's centroid follows it by a tenth to a third of its departure. Without a
          history the wider disc is centred on the ball.

        None when the glove or the wider disc touches the window's border.
        """
        x0, y0 = origin
        h, w = gmask.shape
        gx0, gx1, gy0, gy1 = self._gbox
        rad = r_ref + _OCCLUDE_PAD_PX
        wide = r_ref + _HELD_PAD_PX
        bu, bv = ball.u - x0, ball.v - y0
        if (gx0 == 0 or gy0 == 0 or gx1 == w - 1 or gy1 == h - 1 or min(bu, bv) < wide
                or bu > w - 1 - wide or bv > h - 1 - wide):
            return None  # the glove or the ball's disc cut by the window: centroids biased
        lo_x = max(int(min(gx0, bu - wide)) - 2, 0)
        hi_x = min(int(max(gx1, bu + wide)) + 3, w)
        lo_y = max(int(min(gy0, bv - wide)) - 2, 0)
        hi_y = min(int(max(gy1, bv + wide)) + 3, h)
        crop = image[lo_y:hi_y, lo_x:hi_x].astype(np.float32)
        chroma = crop - crop.mean(axis=2, keepdims=True)
        wb_all = np.clip(chroma @ self._ball_dir - _WEIGHT_FLOOR, 0.0, None)
        near = cv2.dilate(gmask[lo_y:hi_y, lo_x:hi_x], self._kernel) > 0
        wg_all = np.where(near, np.clip(chroma @ self._glove_dir - _WEIGHT_FLOOR, 0.0, None), 0.0)
        gx = np.arange(lo_x, hi_x, dtype=np.float32)[None, :]  # broadcast: pixel centres
        gy = np.arange(lo_y, hi_y, dtype=np.float32)[:, None]
        cb: tuple[float, float] = (bu, bv)
        for _ in range(2):  # recentre the disc on the weighted centre once
            got = _centroid(_disc(gx, gy, cb, r_ref + _BALL_PAD_PX) * wb_all, gx, gy)
            if got is None:
                return None
            cb = got
        if held_at is None:
            cg = _centroid((1.0 - _disc(gx, gy, cb, wide)) * wg_all, gx, gy)
        else:
            keep = 1.0 - _disc(gx, gy, cb, rad)
            cg = _centroid(keep * wg_all, gx, gy)
            for _ in range(_HELD_ITERATIONS):
                if cg is None:
                    break
                held = (cg[0] + held_at[0], cg[1] + held_at[1])
                cg = _centroid(keep * (1.0 - _disc(gx, gy, held, wide)) * wg_all, gx, gy)
        if cg is None:
            return None
        return (cb[0] + x0, cb[1] + y0), (cg[0] + x0, cg[1] + y0)

    # ------------------------------------------------------------ separation test
    def _out(self, glove: tuple[float, float] | None, gap: float | None,
             departure: float | None = None) -> PitcherState:
        return PitcherState(self._state, glove, self._release_time, self._release_frame, gap,
                            departure, self._separated, self._withdrawn)

    def _measure(
        self, mask: npt.NDArray[np.uint8], origin: tuple[int, int], ball: Detection
    ) -> tuple[tuple[float, float] | None, float | None, npt.NDArray[np.uint8] | None]:
        """Glove centroid (full frame), ball-glove surface gap [px] and the glove's mask."""
        labels, (ox, oy), blobs = self.segmenter.label_window(mask)
        if not blobs:
            return None, None, None
        x0, y0 = origin
        area = float(sum(b.area_px for b in blobs))
        gu = sum(b.centroid[0] * b.area_px for b in blobs) / area + x0
        gv = sum(b.centroid[1] * b.area_px for b in blobs) / area + y0
        if not ball.found:
            return (gu, gv), None, None
        lut = np.zeros(int(labels.max()) + 1, dtype=bool)
        lut[[b.label for b in blobs]] = True
        sel = lut[labels]
        ys, xs = np.nonzero(sel)
        bx = ball.u - x0 - ox  # ball centre in label-window index coordinates
        by = ball.v - y0 - oy
        d_min = math.sqrt(float(np.min((xs - bx) ** 2 + (ys - by) ** 2)))  # [px]
        gmask = np.zeros(mask.shape, np.uint8)
        gmask[oy : oy + sel.shape[0], ox : ox + sel.shape[1]] = sel
        self._gbox = (int(xs.min()) + ox, int(xs.max()) + ox, int(ys.min()) + oy,
                      int(ys.max()) + oy)  # glove's extent in window pixels (inclusive)
        # glove pixel centres lie half a pixel inside the glove's edge
        return (gu, gv), d_min - 0.5 - _radius(ball), gmask

    def _estimate_gap_release(self) -> float:
        """Time the gap opened: a line through the separated samples, back to zero."""
        samples = self._run
        if not samples:  # pragma: no cover - THROWN is only decided on a non-empty run
            return self._t_contact if self._t_contact is not None else 0.0
        ts = np.array([s[0] for s in samples])
        ys = np.array([s[1] for s in samples])
        lo = self._t_contact if self._t_contact is not None else float(ts[0]) - 1.0
        if len(ts) >= 2 and ts[-1] > ts[0]:
            slope, icpt = np.polyfit(ts, ys, 1)
            if slope > 0.0:
                return float(np.clip(-icpt / slope, lo, ts[0]))
        if self._t_contact is not None and self._t_contact < ts[0]:
            return 0.5 * (self._t_contact + float(ts[0]))
        return float(ts[0])


class _OffsetFit:
    """Least-squares quadratic (linear on few samples) of the offsets against time."""

    def __init__(self, ts: npt.NDArray[np.float64], offs: npt.NDArray[np.float64]) -> None:
        self.t0 = float(ts[-1])
        self.span = max(float(ts[-1] - ts[0]), 1e-6)
        deg = 2 if len(ts) >= 7 else 1
        a = self._design(ts, deg)
        self.deg = deg
        self._inv = np.linalg.pinv(a.T @ a)  # (deg+1)^2: cheap
        self.coef = self._inv @ (a.T @ offs)
        res = offs - a @ self.coef
        dof = max(len(ts) - deg - 1, 1)
        self.sigma = math.sqrt(float(np.sum(res**2)) / (2 * dof))  # [px] per coordinate
        self.mean = (float(np.mean(offs[:, 0])), float(np.mean(offs[:, 1])))

    def _design(self, ts: npt.NDArray[np.float64], deg: int) -> npt.NDArray[np.float64]:
        x = (np.asarray(ts, dtype=np.float64) - self.t0) / self.span
        return np.stack([x**i for i in range(deg + 1)], axis=-1)

    def predict(self, t: float) -> tuple[float, float]:
        row = self._design(np.array([t]), self.deg)[0]
        p = row @ self.coef
        return float(p[0]), float(p[1])

    def leverage(self, t: float) -> float:
        """x^T (A^T A)^-1 x at t: the prediction's variance over the noise's."""
        row = self._design(np.array([t]), self.deg)[0]
        return float(row @ self._inv @ row)


def _fit_offsets(ref: list[_Obs]) -> _OffsetFit:
    ts = np.array([o.t for o in ref], dtype=np.float64)
    offs = np.array([o.offset for o in ref], dtype=np.float64)
    return _OffsetFit(ts, offs)


def _chroma_direction(hue_deg: float) -> npt.NDArray[np.float32]:
    """Unit RGB chroma vector (grey removed) of the fully saturated colour of this hue."""
    rgb = np.array(colorsys.hsv_to_rgb((hue_deg % 360.0) / 360.0, 1.0, 1.0), dtype=np.float64)
    c = rgb - rgb.mean()
    return np.asarray(c / np.linalg.norm(c), dtype=np.float32)


def _disc(gx: npt.NDArray[np.float32], gy: npt.NDArray[np.float32], c: tuple[float, float],
          rad: float) -> npt.NDArray[np.float32]:
    """Fraction of each pixel inside the disc (anti-aliased over one pixel)."""
    d = np.sqrt((gx - np.float32(c[0])) ** 2 + (gy - np.float32(c[1])) ** 2)
    return np.clip(np.float32(rad + 0.5) - d, 0.0, 1.0)


def _centroid(wt: npt.NDArray[np.float32], gx: npt.NDArray[np.float32],
              gy: npt.NDArray[np.float32]) -> tuple[float, float] | None:
    s = float(wt.sum())
    if s <= 1e-6:
        return None
    return float((wt * gx).sum() / s), float((wt * gy).sum() / s)


def _radius(ball: Detection) -> float:
    return ball.radius_px if ball.found and math.isfinite(ball.radius_px) else 0.0
