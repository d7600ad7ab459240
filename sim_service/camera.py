"""The palm camera: MuJoCo rendering of a full frame or of a region of interest (ROI).

A ROI is rendered by itself: the MuJoCo camera's intrinsics are set so that its frustum covers
exactly that window of the full sensor, and a renderer sized w x h draws it (no full-frame
render, no cropping), which is what makes small windows cheap, like on the real camera.

Intrinsics: with a sensor of size s and principal offset p (MuJoCo length units), the optical
axis lies (s/2 - p) from the image's left edge and from its top edge (checked by rendering).
In OpenCV pixel convention (pixel centres at integers) the optical axis of a window whose
top-left pixel is (x0, y0) lies at the pixel-edge coordinate (cx - x0 + 0.5, cy - y0 + 0.5),
which gives p = pitch * (w/2 - (cx - x0) - 0.5) and likewise for y.

Supersampling (``CameraConfig.supersample`` = k, for windows no larger than
``supersample_max_side``): the window is rendered at k times its
resolution over the same sensor area, then each k x k block is averaged, so a pixel holds
the light integrated over its area, as a sensor's pixel does. The renderer's own 4x MSAA
alone gives an edge's coverage of a pixel in quarters, and a blob's centroid then moves in
jumps of a few hundredths of a pixel as the blob slides across the pixel grid; the pitcher's
held / thrown test measures offsets of tenths of a pixel (vision_service.pitcher).
"""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.ndimage import gaussian_filter

from schemas.errors import BallCatchError
from services.robot.description import CAMERA_FRAME
from sim_service.config import CameraConfig, SimConfig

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

    Integer arithmetic: ``floor(sum / k^2 + 1/2) = (2 sum + k^2) // (2 k^2)``, the same values
    as a float mean plus one half truncated, without the float pass over the image (the
    sum is built from the k^2 strided sub-images, in uint32).
    """
    acc = np.zeros((img.shape[0] // k, img.shape[1] // k, img.shape[2]), dtype=np.uint32)
    for dy in range(k):
        for dx in range(k):
            acc += img[dy::k, dx::k]
    return ((2 * acc + k * k) // (2 * k * k)).astype(np.uint8)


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


MAX_RENDERERS = 12
"""Window sizes kept ready; the least recently used renderer is closed beyond this (a
throw's searches for a lost ball grow through about ten sizes: with fewer kept, every
throw built them again, 50 ms each)."""


class PalmCamera:
    """Renders the ``palm_camera`` of a MuJoCo model with OpenCV intrinsics.

    Keeps one ``mujoco.Renderer`` per window size; shadows, reflections and skybox off.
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
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._option = mujoco.MjvOption()

    @property
    def full_roi(self) -> Roi:
        """The whole sensor as a window."""
        return (0, 0, self.cfg.width, self.cfg.height)

    def _renderer(self, w: int, h: int) -> mujoco.Renderer:
        key = (w, h)
        r = self._renderers.pop(key, None)
        if r is not None:
            self._renderers[key] = r  # most recently used last
        else:
            while len(self._renderers) >= MAX_RENDERERS:  # each holds a GL context and buffers
                self._renderers.pop(next(iter(self._renderers))).close()
            r = mujoco.Renderer(self.model, height=h, width=w)
            flags = r.scene.flags
            flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
            self._renderers[key] = r
        return r

    def supersample_of(self, w: int, h: int) -> int:
        """The supersampling of a w x h window.

        ``supersample``, or 1 for a window with a side longer than ``supersample_max_side``
        (a search for a lost ball).
        """
        c = self.cfg
        big = c.supersample_max_side > 0 and max(w, h) > c.supersample_max_side
        return 1 if big else c.supersample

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
        win = self.full_roi if roi is None else tuple(int(v) for v in roi)
        x0, y0, w, h = win
        inside = x0 >= 0 and y0 >= 0 and x0 + w <= self.cfg.width and y0 + h <= self.cfg.height
        if w < 1 or h < 1 or not inside:
            raise RenderError(f"ROI {win} outside the {self.cfg.width}x{self.cfg.height} frame")
        k = self.supersample_of(w, h)
        self.set_window((x0, y0, w, h), k)
        r = self._renderer(w * k, h * k)
        r.update_scene(self.data, camera=self.cam_id, scene_option=self._option)
        img = r.render()
        if k > 1:  # each pixel integrates the light over its area, as a sensor's does
            img = block_mean(img, k)
        if blur_px > 0.0:
            img = blur(img, blur_px)
        sigma = self.cfg.pixel_noise_sigma if noise_sigma is None else noise_sigma
        if rng is not None and sigma > 0.0:
            noise = rng.standard_normal(img.shape, dtype=np.float32) * np.float32(sigma)
            img = np.clip(img.astype(np.float32) + noise, 0.0, 255.0).astype(np.uint8)
        return img

    def close(self) -> None:
        """Release the renderers (GL contexts)."""
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
