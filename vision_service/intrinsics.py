"""Pixel <-> normalised image coordinates of the palm camera.

docs/design.md section 2: X = (u - c_u)/f_u.
Pixels in OpenCV convention (pixel (i, j) centred at (i, j)); the camera frame
is OpenCV's (z optical axis, x right, y down). Distortion: OpenCV's k1, k2, p1, p2, k3 model.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from schemas.errors import BallCatchError
from vision_service.config import CameraIntrinsics


class ProjectionError(BallCatchError):
    """A point cannot be projected (it is at or behind the camera's centre)."""


def camera_matrix(intr: CameraIntrinsics) -> npt.NDArray[np.float64]:
    """The 3x3 pinhole matrix K."""
    return np.array(
        [[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]], dtype=np.float64
    )


def dist_coeffs(intr: CameraIntrinsics) -> npt.NDArray[np.float64]:
    """OpenCV distortion vector (k1, k2, p1, p2, k3)."""
    return np.array([intr.k1, intr.k2, intr.p1, intr.p2, intr.k3], dtype=np.float64)


def has_distortion(intr: CameraIntrinsics) -> bool:
    """True when any distortion coefficient is non-zero."""
    return any(c != 0.0 for c in (intr.k1, intr.k2, intr.p1, intr.p2, intr.k3))


def normalise_points(
    uv: npt.NDArray[np.float64], intr: CameraIntrinsics
) -> npt.NDArray[np.float64]:
    """Undistorted normalised coordinates (N, 2) of pixels (N, 2), via `cv2.undistortPoints`."""
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if not has_distortion(intr):
        return np.column_stack([(pts[:, 0] - intr.cx) / intr.fx, (pts[:, 1] - intr.cy) / intr.fy])
    out = cv2.undistortPoints(
        pts.reshape(-1, 1, 2),
        camera_matrix(intr),
        dist_coeffs(intr),
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
    )
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def normalise(u: float, v: float, intr: CameraIntrinsics) -> tuple[float, float]:
    """Normalised image coordinates (X, Y) = (x_c/z_c, y_c/z_c) of pixel (u, v), undistorted."""
    x = normalise_points(np.array([[u, v]]), intr)[0]
    return float(x[0]), float(x[1])


def project_points(xy: npt.NDArray[np.float64], intr: CameraIntrinsics) -> npt.NDArray[np.float64]:
    """Pixels (N, 2) of normalised coordinates (N, 2), applying the distortion model."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    x, y = p[:, 0], p[:, 1]
    if has_distortion(intr):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (intr.k1 + r2 * (intr.k2 + r2 * intr.k3))
        xd = x * radial + 2.0 * intr.p1 * x * y + intr.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + intr.p1 * (r2 + 2.0 * y * y) + 2.0 * intr.p2 * x * y
        x, y = xd, yd
    return np.column_stack([intr.fx * x + intr.cx, intr.fy * y + intr.cy])


def project(x: float, y: float, intr: CameraIntrinsics) -> tuple[float, float]:
    """Pixel (u, v) of normalised coordinates (X, Y): the inverse of `normalise`."""
    uv = project_points(np.array([[x, y]]), intr)[0]
    return float(uv[0]), float(uv[1])


def project_point_camera(
    p_c: npt.NDArray[np.float64] | tuple[float, float, float], intr: CameraIntrinsics
) -> tuple[float, float]:
    """Pixel (u, v) of a point given in the camera frame [m] (ground-truth projection).

    Raises:
        ProjectionError: the point is not in front of the camera (z_c <= 1 mm).
    """
    p = np.asarray(p_c, dtype=np.float64).reshape(3)
    if not math.isfinite(float(p[2])) or p[2] <= 1e-3:
        raise ProjectionError(f"point {p.tolist()} is not in front of the camera (z_c <= 1 mm)")
    return project(float(p[0] / p[2]), float(p[1] / p[2]), intr)
