"""The palm camera: MuJoCo rendering of a full frame or of a region of interest (ROI).

A ROI is rendered by itself: the MuJoCo camera's intrinsics are set so that its frustum covers
exactly that window of the full sensor, and the renderer draws a viewport of that size (no
full-frame render, no cropping), which is what makes small windows cheap, like on the real
camera.

Intrinsics: with a sensor of size s and principal offset p (MuJoCo length units), the optical
axis lies (s/2 - p) from the image's left edge and from its top edge (checked by rendering).
In OpenCV pixel convention (pixel centres at integers) the optical axis of a window whose
top-left pixel is (x0, y0) lies at the pixel-edge coordinate (cx - x0 + 0.5, cy - y0 + 0.5),
which gives p = pitch * (w/2 - (cx - x0) - 0.5) and likewise for y.

Where the time goes (``ballcatch bench sim``, docs/benchmarks.md): on a CPU (Mesa llvmpipe)
a frame's cost is the geoms drawn (their triangles: 10-20 us for a box out of sight, 0.15-0.2
ms for a capsule in view, three times that with multisampling) and the samples shaded per
pixel, not the update of the scene or the read-back. What keeps it low; all but the last
change no pixel, the last only pixels that nothing measures:

- **Frustum culling.** Before each render the geoms that cannot put a fragment in the window
  are left out of the scene (no shadows or reflections are drawn): those whose bounding
  sphere or bounding box lies wholly outside one of the window's side planes or nearer than
  the near clipping plane, and a closed convex solid fixed to the camera that holds it (the
  wrist's capsule around the palm camera: from inside, every face of it faces away and the
  renderer culls it). A 150 px window draws about a fifth of them. The image is byte for
  byte the one of the whole scene (``tests/sim/test_camera.py``).
- **The detail objects drawn once.** A ball or glove whose box the detail pass (below)
  draws is left out of the window's pass: every pixel of it in the window lies in its box,
  which is drawn anew (byte for byte the same image, tested).
- **The rasterizer in the rendering thread** (``render_threads = 0``, llvmpipe's
  ``LP_NUM_THREADS``, set while the process opens its first GL context): no hand-off of
  each frame to helper threads, which on two cores shared with the other services cost
  more than they gave.
- **One GL context** for the window, its offscreen buffer sized for the largest render;
  every window size is a viewport of it (no context per size, no switch between them).
- **A detail pass.** The window is drawn at one sample per pixel, without multisampling;
  then the boxes around the ball's and the glove's projections (plus 2 px) are drawn again
  in a second context at ``detail_supersample`` x ``detail_supersample`` sub-pixels with
  ``detail_msaa`` samples each (defaults 2 x 2 and 4x: the earlier camera's sampling) and
  box-averaged into the window. Their edges are what the vision measures to a tenth of a
  pixel (the centroid, the pitcher's held / thrown test, vision_service.pitcher): one
  sample per pixel alone moves a blob's centroid in jumps as it slides across the pixel
  grid, and the renderer's 4x MSAA alone gives an edge's coverage in quarters. The rest of
  the window (walls, boxes, the pitcher's body) keeps hard edges, which nothing measures.

The earlier camera (every pixel of a window 2 x 2 supersampled with 4x MSAA: 16 samples a
pixel everywhere, 2-3 times the cost) is ``supersample = 2, msaa = 4`` (the detail pass is
then not drawn: it would add no samples), kept for comparison (``bench sim`` reports both).
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mujoco
import mujoco.gl_context
import numpy as np
import numpy.typing as npt
from scipy.ndimage import gaussian_filter

from schemas.errors import BallCatchError
from services.robot.description import CAMERA_FRAME
from sim_service.config import CameraConfig, SimConfig
from sim_service.world import BALL_GEOM, GLOVE_GEOM

PIXEL_PITCH = 1.0e-3
"""[length unit / px] nominal pixel size used to express intrinsics in MuJoCo's length units."""

Roi = tuple[int, int, int, int]
"""(x0, y0, w, h) [px]: top-left pixel (OpenCV), width and height."""


class RenderError(BallCatchError):
    """The camera cannot render the requested window."""


def clamp_roi(roi: Roi, width: int, height: int) -> Roi:
    """Clamp a ROI inside the full frame (keeping its size where it fits).

    Args:
        roi: requested (x0, y0, w, h) [px].
        width: full-frame width [px].
        height: full-frame height [px].

    Returns:
        A window inside the frame, at least 1 x 1.
    """
    x0, y0, w, h = (int(v) for v in roi)
    w = min(max(w, 1), width)
    h = min(max(h, 1), height)
    x0 = min(max(x0, 0), width - w)
    y0 = min(max(y0, 0), height - h)
    return (x0, y0, w, h)


def block_mean(img: npt.NDArray[np.uint8], k: int) -> npt.NDArray[np.uint8]:
    """Each k x k block of an (h k, w k, c) image averaged, rounded half up: (h, w, c).

    Integer arithmetic: ``floor(sum / k^2 + 1/2) = (sum + floor(k^2 / 2)) // k^2`` (sum an
    integer), the same values as a float mean plus one half truncated, without the float
    pass over the image (the sum is built from the k^2 strided sub-images, in uint16 while
    it fits).
    """
    n = k * k
    acc: npt.NDArray[np.unsignedinteger[Any]] = img[0::k, 0::k].astype(
        np.uint16 if 255 * n + n // 2 < 2**16 else np.uint32)
    for dy in range(k):
        for dx in range(k):
            if dy or dx:
                acc += img[dy::k, dx::k]
    acc += n // 2
    acc //= n
    return acc.astype(np.uint8)


def blur(img: npt.NDArray[np.uint8], sigma_px: float) -> npt.NDArray[np.uint8]:
    """The image blurred by an isotropic Gaussian of ``sigma_px`` pixels, rounded to uint8.

    Each colour channel separately, kernel cut at 3 sigma, the window's edge pixels
    repeated outwards (a window is rendered alone: what lies outside it is not known). A
    stand-in for motion blur (a ball moving 2 px in an exposure smears about as much as a
    sigma of 1 px) and defocus alike: the blur does not follow the image motion.
    """
    out = gaussian_filter(img.astype(np.float32), sigma=(sigma_px, sigma_px, 0.0),
                          mode="nearest", truncate=3.0)
    return np.clip(np.rint(out), 0.0, 255.0).astype(np.uint8)


RENDER_THREADS_ENV = "LP_NUM_THREADS"
"""The variable Mesa's llvmpipe reads its rasterizer threads from, when a process opens its
first GL context (``CameraConfig.render_threads``)."""


@contextlib.contextmanager
def render_threads(n: int) -> Iterator[None]:
    """``LP_NUM_THREADS = n`` in this process's environment for the block, then as before.

    Around the creation of a GL context: Mesa's llvmpipe reads it when the process's first
    one opens the EGL display; restored afterwards, so processes started later (and the
    later cameras' settings) are not affected. ``n < 0``: the environment is left alone.
    """
    if n < 0:
        yield
        return
    saved = os.environ.get(RENDER_THREADS_ENV)
    os.environ[RENDER_THREADS_ENV] = str(n)
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop(RENDER_THREADS_ENV, None)
        else:
            os.environ[RENDER_THREADS_ENV] = saved


def rasterizer_threads() -> int:
    """Mesa llvmpipe's rasterizer threads in this process (named ``llvmpipe-N``; Linux)."""
    n = 0
    for comm in Path("/proc/self/task").glob("*/comm"):
        with contextlib.suppress(OSError):
            n += comm.read_text().startswith("llvmpipe-")
    return n


CULLED_GROUP = 5
"""The geom group a culled geom is moved to for one scene update (the camera's option hides it)."""

DETAIL_MARGIN_PX = 2.0
"""[px] margin around a detail object's projected bounding box."""

CULL_MARGIN_M = 0.02
"""[m] margin on each geom's bounding sphere and box in the frustum's side planes."""

NEAR_MARGIN_M = 1.0e-3
"""[m] margin on each geom's bounding sphere and box in the near clipping plane."""

ENCLOSE_FRACTION = 0.9
"""[-] a convex geom counts as holding the camera when the camera lies within this fraction
of its radius (half-sizes) of its centre (axis, for a capsule or a cylinder)."""

_OPENCV_AXES = np.array((1.0, -1.0, -1.0))
"""MuJoCo's camera axes (x right, y up, z back) times these: OpenCV's (y down, z ahead)."""

_SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX = (
    int(t) for t in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE,
                     mujoco.mjtGeom.mjGEOM_ELLIPSOID, mujoco.mjtGeom.mjGEOM_CYLINDER,
                     mujoco.mjtGeom.mjGEOM_BOX))
"""Geom types drawn as closed convex solids."""


class PalmCamera:
    """Renders the ``palm_camera`` of a MuJoCo model with OpenCV intrinsics.

    A GL and MuJoCo render context for the window and one for the detail pass, each made
    on first use; shadows, reflections and skybox off; geoms outside the frustum culled.
    """

    def __init__(
        self, model: mujoco.MjModel, data: mujoco.MjData, cfg: SimConfig | CameraConfig
    ) -> None:
        """Bind the camera to a model and its data.

        Args:
            model: the compiled world (must contain the camera ``palm_camera``).
            data: its data (the state rendered is the one in ``data`` at render time).
            cfg: simulation config (its ``camera`` part is used) or a camera config.
        """
        self.model = model
        self.data = data
        self.cfg: CameraConfig = cfg.camera if isinstance(cfg, SimConfig) else cfg
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_FRAME)
        if cam_id < 0:
            raise RenderError(f"model has no camera {CAMERA_FRAME!r}")
        self.cam_id = int(cam_id)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[CULLED_GROUP] = 0
        self._mjcam = mujoco.MjvCamera()
        self._mjcam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._mjcam.fixedcamid = self.cam_id
        self._scene = mujoco.MjvScene(model, maxgeom=max(model.ngeom + 100, 1000))
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        # GL and render contexts: the window's (False) and the detail pass's (True)
        self._contexts: dict[bool, tuple[mujoco.gl_context.GLContext, mujoco.MjrContext]] = {}
        self._buffer = self._buffer_size()
        self._groups = np.array(model.geom_group, copy=True)
        self._cullable = model.geom_rbound > 0.0  # planes (rbound 0) are never culled
        self._plane_margins = np.tile((NEAR_MARGIN_M,) + (CULL_MARGIN_M,) * 4, 8)
        convex = np.isin(model.geom_type, (_SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX))
        self._convex_ids = np.flatnonzero(convex & (model.geom_matid < 0))
        self._enclosed: list[int] | None = None  # (found at the first render)
        self._aabb_offset = bool(np.any(model.geom_aabb[:, :3]))  # boxes off-centre (meshes)
        self._cull_face = int(mujoco.mjtRndFlag.mjRND_CULL_FACE)
        self._detail = [g for g in (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)
                                    for n in (BALL_GEOM, GLOVE_GEOM)) if g >= 0]
        self.culled = 0
        """Geoms left out of the last render's scene (for benches and tests)."""

    @property
    def full_roi(self) -> Roi:
        """The whole sensor as a window."""
        return (0, 0, self.cfg.width, self.cfg.height)

    def _buffer_size(self) -> tuple[int, int]:
        """(w, h) of the offscreen buffer: the largest window at its supersampling."""
        c = self.cfg
        k = c.supersample
        if c.supersample_max_side == 0:
            return c.width * k, c.height * k
        side = min(c.supersample_max_side, max(c.width, c.height))
        return max(c.width, min(side, c.width) * k), max(c.height, min(side, c.height) * k)

    def _context(self, detail: bool) -> mujoco.MjrContext:
        """The window's or the detail pass's render context, made current (made on first use).

        Each has its own GL context with its MSAA (``msaa``, ``detail_msaa``) and its
        offscreen buffer sized for its largest render: the window's at its supersampling,
        or, for the detail pass, any box up to the full frame at ``detail_supersample``.
        """
        got = self._contexts.get(detail)
        if got is None:
            c = self.cfg
            w, h = self._buffer
            if detail:
                k = max(c.detail_supersample, 1)
                w, h = max(w, c.width * k), max(h, c.height * k)
            vis = self.model.vis
            saved = (vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples)
            vis.global_.offwidth, vis.global_.offheight = w, h
            vis.quality.offsamples = c.detail_msaa if detail else c.msaa
            try:
                with render_threads(c.render_threads):
                    gl = mujoco.gl_context.GLContext(w, h)
                gl.make_current()
                ctx = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
                mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, ctx)
            finally:
                vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples = saved
            got = self._contexts[detail] = (gl, ctx)
        got[0].make_current()
        return got[1]

    def supersample_of(self, w: int, h: int) -> int:
        """The supersampling of a w x h window.

        ``supersample``, or 1 for a window with a side longer than ``supersample_max_side``
        (a search for a lost ball).
        """
        return 1 if self._search(w, h) else self.cfg.supersample

    def _search(self, w: int, h: int) -> bool:
        """A window with a side longer than ``supersample_max_side``: a search window."""
        c = self.cfg
        return c.supersample_max_side > 0 and max(w, h) > c.supersample_max_side

    def set_window(self, roi: Roi, k: int | None = None) -> None:
        """Set the MuJoCo camera's intrinsics so its frustum is exactly the window ``roi``.

        The rendered resolution is ``k`` (default: :meth:`supersample_of`) times the
        window's in each direction (the sensor's size, hence the intrinsics, stay those of
        the window).
        """
        c = self.cfg
        x0, y0, w, h = roi
        i = self.cam_id
        k = self.supersample_of(w, h) if k is None else k
        self.model.cam_resolution[i] = (w * k, h * k)
        self.model.cam_sensorsize[i] = (w * PIXEL_PITCH, h * PIXEL_PITCH)
        px = PIXEL_PITCH * (w / 2.0 - (c.cx - x0) - 0.5)
        py = PIXEL_PITCH * (h / 2.0 - (c.cy - y0) - 0.5)
        self.model.cam_intrinsic[i] = (c.fx * PIXEL_PITCH, c.fy * PIXEL_PITCH, px, py)

    def visible_geoms(self, roi: Roi) -> npt.NDArray[np.bool_]:
        """Geoms that may put a pixel in the window ``roi`` (the others are culled).

        :meth:`visible_in` for one window.
        """
        return self.visible_in([roi])[0]

    def visible_in(self, rois: list[Roi]) -> npt.NDArray[np.bool_]:
        """(len(rois), ngeom): the geoms that may put a pixel in each window of ``rois``.

        A geom is left out when its bounding sphere or its bounding box (MuJoCo's
        ``geom_aabb``, in the geom's frame), each with ``CULL_MARGIN_M``, lies wholly
        outside one of the window's side planes (through the optical centre and the pixel
        edges), or wholly nearer than the near clipping plane (``znear``, with
        ``NEAR_MARGIN_M``); and when it is a closed convex solid, opaque, fixed to the
        camera with the camera well inside it (:meth:`_enclosing`): from inside, every face
        of such a solid faces away from the camera and the renderer culls it (the wrist's
        capsule around the palm camera). Planes (``geom_rbound`` 0) and geoms the model
        hides anyway count as visible. All the windows in one pass over the geoms (the
        window and its detail boxes).
        """
        c = self.cfg
        rows: list[tuple[float, float, float]] = []
        for x0, y0, w, h in rois:
            ax0, ax1 = (x0 - 0.5 - c.cx) / c.fx, (x0 + w - 0.5 - c.cx) / c.fx
            ay0, ay1 = (y0 - 0.5 - c.cy) / c.fy, (y0 + h - 0.5 - c.cy) / c.fy
            n0, n1, n2, n3 = (1.0 / math.hypot(1.0, a) for a in (ax0, ax1, ay0, ay1))
            # inward unit normals in camera coordinates: near, left, right, top, bottom
            rows += ((0.0, 0.0, 1.0), (n0, 0.0, -ax0 * n0), (-n1, 0.0, ax1 * n1),
                     (0.0, n2, -ay0 * n2), (0.0, -n3, ay1 * n3))
        rc = self.data.cam_xmat[self.cam_id].reshape(3, 3) * _OPENCV_AXES  # columns: x, y, z
        nw = np.array(rows) @ rc.T  # the normals in the world frame
        # inside a plane when n . p >= offset (the near plane znear ahead of the camera)
        offsets = nw @ self.data.cam_xpos[self.cam_id]
        offsets[::5] += c.znear
        margins = self._plane_margins  # (the bounds reach this much further)
        offsets -= margins[:len(rois) * 5] if len(rois) * 5 <= len(margins) else np.tile(
            margins[:5], len(rois))
        # signed distances of the centres, plus each bound's reach towards the plane
        # (read each time: a throw may change the ball's radius)
        xpos = self.data.geom_xpos
        sphere = xpos @ nw.T
        sphere += self.model.geom_rbound[:, None]
        mats = self.data.geom_xmat.reshape(-1, 3, 3)
        aabb = self.model.geom_aabb
        centres = xpos
        if self._aabb_offset:  # boxes not centred on their geom's frame (meshes)
            centres = xpos + np.einsum("gij,gj->gi", mats, aabb[:, :3])
        box = centres @ nw.T
        box += np.einsum("gpj,gj->gp", np.abs(nw @ mats), aabb[:, 3:])
        np.minimum(sphere, box, out=box)
        box -= offsets
        ok = box.reshape(len(xpos), len(rois), 5).min(axis=2).T > 0.0
        ok[:, self._enclosing()] = False
        ok |= ~self._cullable
        return ok

    def _enclosing(self) -> list[int]:
        """Closed convex opaque geoms fixed to the camera with its centre well inside them.

        Inside by a margin of ``1 - ENCLOSE_FRACTION`` of the solid's radius (half-sizes for
        a box or an ellipsoid), more where the renderer's polygons (inscribed in a round
        surface, ``numslices`` x ``numstacks``) are coarse, so that the camera lies inside
        what is drawn too. Only geoms on bodies welded to the camera's (no joint between
        them, no mocap body), whose pose relative to the camera never changes: found at the
        first render, then kept. Only with back-face culling on (MuJoCo's default).
        """
        if self._enclosed is None:
            m, d = self.model, self.data
            if abs(np.linalg.det(d.cam_xmat[self.cam_id].reshape(3, 3)) - 1.0) > 1e-6:
                return []  # no kinematics yet (poses all zero): nothing found, look again
            pc = d.cam_xpos[self.cam_id]
            out = []
            f = ENCLOSE_FRACTION
            # round solids are drawn as polygons of numslices x numstacks, inscribed
            q = m.vis.quality
            fr = min(f, 0.95 * math.cos(math.pi / q.numslices) * math.cos(math.pi / q.numstacks))
            for g in self._convex_ids.tolist():
                if (m.geom_rgba[g, 3] < 0.995  # drawn with blending, in the transparent pass
                        or not self._welded(int(m.geom_bodyid[g]), int(m.cam_bodyid[self.cam_id]))):
                    continue
                x, y, z = (pc - d.geom_xpos[g]) @ d.geom_xmat[g].reshape(3, 3)
                t = int(m.geom_type[g])
                s0, s1, s2 = m.geom_size[g].tolist()
                if t == _SPHERE:
                    inside = math.hypot(x, y, z) < fr * s0
                elif t == _CAPSULE:
                    inside = math.hypot(x, y, max(abs(z) - s1, 0.0)) < fr * s0
                elif t == _CYLINDER:
                    inside = math.hypot(x, y) < fr * s0 and abs(z) < f * s1
                elif t == _ELLIPSOID:
                    inside = math.hypot(x / s0, y / s1, z / s2) < fr
                else:  # box
                    inside = abs(x) < f * s0 and abs(y) < f * s1 and abs(z) < f * s2
                if inside:
                    out.append(g)
            self._enclosed = out
        return self._enclosed if self._scene.flags[self._cull_face] else []

    def _welded(self, a: int, b: int) -> bool:
        """Bodies ``a`` and ``b`` move as one: no joint and no mocap body between them."""
        m = self.model

        def chain(body: int) -> list[int]:
            out = [body]
            while body != 0:
                body = int(m.body_parentid[body])
                out.append(body)
            return out

        ca, cb = chain(a), chain(b)
        common = next(x for x in ca if x in cb)
        path = ca[:ca.index(common)] + cb[:cb.index(common)]
        return all(m.body_jntnum[x] == 0 and m.body_mocapid[x] < 0 for x in path)

    def _draw(self, roi: Roi, k: int, detail: bool = False,
              hidden: npt.NDArray[np.bool_] | None = None) -> npt.NDArray[np.uint8]:
        """The window ``roi`` at k x k sub-pixels, box-averaged.

        In the window's context (its MSAA), or with ``detail`` the detail pass's; the geoms
        ``hidden`` left out (default: those outside the window, :meth:`visible_geoms`).
        """
        _, _, w, h = roi
        self.set_window(roi, k)
        if hidden is None:
            hidden = ~self.visible_geoms(roi)
        self.culled = int(hidden.sum())
        groups = self.model.geom_group
        groups[hidden] = CULLED_GROUP
        try:
            mujoco.mjv_updateScene(self.model, self.data, self._option, None, self._mjcam,
                                   mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        finally:
            groups[:] = self._groups
        ctx = self._context(detail)
        rect = mujoco.MjrRect(0, 0, w * k, h * k)
        mujoco.mjr_render(rect, self._scene, ctx)
        buf = np.empty((h * k, w * k, 3), np.uint8)
        mujoco.mjr_readPixels(buf, None, rect, ctx)
        img = buf[::-1]  # OpenGL's row 0 is the bottom
        return block_mean(img, k) if k > 1 else np.ascontiguousarray(img)

    def detail_boxes(self, roi: Roi) -> list[Roi]:
        """The boxes (inside ``roi``, full-frame pixels) drawn again with detail supersampling.

        Each detail object's (ball, glove) bounding sphere projected (its silhouette lies
        inside f rb / sqrt(z^2 - rb^2) of the projected centre), plus ``DETAIL_MARGIN_PX``;
        overlapping boxes are merged; objects behind the camera or outside the window give
        none.
        """
        return self._detail_boxes(roi)[0]

    def _detail_boxes(self, roi: Roi) -> tuple[list[Roi], list[int]]:
        """:meth:`detail_boxes`, and the detail geoms they hold (each wholly, in the window)."""
        c = self.cfg
        x0, y0, w, h = roi
        if not self._detail:
            return [], []
        r = self.data.cam_xmat[self.cam_id].reshape(3, 3) * _OPENCV_AXES
        pc = self.data.cam_xpos[self.cam_id]
        p = (self.data.geom_xpos[self._detail] - pc) @ r  # OpenCV camera coordinates
        boxes: list[list[int]] = []
        held: list[int] = []
        m = DETAIL_MARGIN_PX
        for g, (x, y, z) in zip(self._detail, p.tolist(), strict=True):
            rb = float(self.model.geom_rbound[g])
            if z <= rb + c.znear:
                continue  # (partly) behind the camera or at its lens: no detail pass
            s = rb / math.sqrt(z * z - rb * rb)
            u, v = c.fx * x / z + c.cx, c.fy * y / z + c.cy
            ru, rv = c.fx * s * math.hypot(1.0, x / z), c.fy * s * math.hypot(1.0, y / z)
            b = [max(math.floor(u - ru - m + 0.5), x0), max(math.floor(v - rv - m + 0.5), y0),
                 min(math.ceil(u + ru + m + 0.5), x0 + w), min(math.ceil(v + rv + m + 0.5), y0 + h)]
            if b[0] < b[2] and b[1] < b[3]:
                boxes.append(b)
                held.append(g)
        if len(boxes) == 2 and not (boxes[0][2] <= boxes[1][0] or boxes[1][2] <= boxes[0][0]
                                    or boxes[0][3] <= boxes[1][1] or boxes[1][3] <= boxes[0][1]):
            a, b2 = boxes
            boxes = [[min(a[0], b2[0]), min(a[1], b2[1]), max(a[2], b2[2]), max(a[3], b2[3])]]
        return [(b[0], b[1], b[2] - b[0], b[3] - b[1]) for b in boxes], held

    def render(
        self, roi: Roi | None = None, rng: np.random.Generator | None = None,
        blur_px: float = 0.0, noise_sigma: float | None = None,
    ) -> npt.NDArray[np.uint8]:
        """Render the full frame or a window of it.

        Args:
            roi: (x0, y0, w, h) window in full-frame pixels, or None for the full frame. It must
                lie inside the frame (see :func:`clamp_roi`).
            rng: when given and the noise sigma > 0, Gaussian sensor noise is added.
            blur_px: sigma [px] of a Gaussian blur of the window (after the supersampling,
                before the noise; a stand-in for motion blur: :func:`blur`); 0: none.
            noise_sigma: the noise's sigma [grey levels]; None: ``pixel_noise_sigma``.

        Returns:
            (h, w, 3) uint8 RGB image, row 0 at the top (v down), column 0 at the left (u right).

        Raises:
            RenderError: the window does not lie inside the full frame.
        """
        x0, y0, w, h = self.full_roi if roi is None else (int(v) for v in roi)
        win = (x0, y0, w, h)
        inside = x0 >= 0 and y0 >= 0 and x0 + w <= self.cfg.width and y0 + h <= self.cfg.height
        if w < 1 or h < 1 or not inside:
            raise RenderError(f"ROI {win} outside the {self.cfg.width}x{self.cfg.height} frame")
        k = self.supersample_of(w, h)
        c = self.cfg
        # the boxes at the sampling the earlier camera gave such a window: a search window
        # (a side longer than supersample_max_side) without sub-pixels, like the window
        kd = 1 if self._search(w, h) else c.detail_supersample
        boxes: list[Roi] = []
        held: list[int] = []
        if kd * max(c.detail_msaa, 1) > k * max(c.msaa, 1):
            boxes, held = self._detail_boxes(win)
        hidden = ~self.visible_in([win, *boxes])
        # a detail object with a box is left out of the window's pass: its every pixel in
        # the window lies in its box, which the detail pass draws anew (no pixel changes)
        hidden[0, held] = True
        img = self._draw(win, k, hidden=hidden[0])
        culled = self.culled
        for (bx, by, dw, dh), box_hidden in zip(boxes, hidden[1:], strict=True):
            img[by - y0:by - y0 + dh, bx - x0:bx - x0 + dw] = self._draw(
                (bx, by, dw, dh), kd, detail=True, hidden=box_hidden)
        self.culled = culled
        if blur_px > 0.0:
            img = blur(img, blur_px)
        sigma = self.cfg.pixel_noise_sigma if noise_sigma is None else noise_sigma
        if rng is not None and sigma > 0.0:
            noise = rng.standard_normal(img.shape, dtype=np.float32) * np.float32(sigma)
            img = np.clip(img.astype(np.float32) + noise, 0.0, 255.0).astype(np.uint8)
        return img

    def close(self) -> None:
        """Release the render contexts, each with its own GL context current, then those.

        Also on garbage collection (:meth:`__del__`): a render context freed with another
        camera's GL context current frees that one's framebuffers and textures (GL names
        are per context, and MuJoCo frees by name), and its frames come out blank.
        """
        contexts = getattr(self, "_contexts", {})
        for gl, ctx in contexts.values():
            with gl.as_current():
                ctx.free()
            gl.free()
        contexts.clear()

    def __del__(self) -> None:
        """Free the GL resources as :meth:`close` does (a camera nobody closed)."""
        with contextlib.suppress(Exception):  # at interpreter exit EGL may be gone already
            self.close()
