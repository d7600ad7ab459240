"""Tests of pixel <-> normalised coordinate conversions."""

from __future__ import annotations

import numpy as np
import pytest

from vision_service.config import CameraIntrinsics
from vision_service.intrinsics import (
    ProjectionError,
    normalise,
    normalise_points,
    project,
    project_point_camera,
    project_points,
)

DISTORTED = CameraIntrinsics(k1=-0.2, k2=0.05, p1=0.001, p2=-0.002, k3=0.01)


def test_pinhole_formula() -> None:
    """Without distortion X = (u - cx)/fx, Y = (v - cy)/fy."""
    intr = CameraIntrinsics()
    assert normalise(300.0, 137.5, intr) == pytest.approx((0.1, -0.1))
    assert project(0.1, -0.1, intr) == pytest.approx((300.0, 137.5))


@pytest.mark.parametrize("intr", [CameraIntrinsics(), DISTORTED])
def test_round_trip(intr: CameraIntrinsics) -> None:
    """normalise(project(X, Y)) == (X, Y) over the field of view, with and without distortion."""
    rng = np.random.default_rng(0)
    xy = rng.uniform([-0.45, -0.35], [0.45, 0.35], size=(200, 2))
    back = normalise_points(project_points(xy, intr), intr)
    assert np.max(np.abs(back - xy)) < 1e-7


def test_distortion_moves_points() -> None:
    """Barrel distortion (k1 < 0) pulls an off-centre point towards the principal point."""
    u_d, _ = project(0.4, 0.0, DISTORTED)
    u_p, _ = project(0.4, 0.0, CameraIntrinsics())
    assert 250.0 < u_d < u_p


def test_project_point_camera() -> None:
    """A camera-frame point projects to f * (x/z, y/z) + c; points behind the camera raise."""
    intr = CameraIntrinsics()
    assert project_point_camera((0.3, -0.15, 3.0), intr) == pytest.approx((300.0, 162.5))
    with pytest.raises(ProjectionError):
        project_point_camera((0.0, 0.0, -1.0), intr)
