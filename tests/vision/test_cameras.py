"""Camera drivers: a recorded video goes through the pump into the vision handler."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ballcatch.inprocess import _Emitter
from schemas.camera import Roi, RoiRequest
from schemas.keys import Keys
from schemas.vision import BallMeasurement
from services.world import WorldConfig
from vision_service.cameras import CameraError, CameraPump, OpenCvCamera, VideoFileCamera
from vision_service.config import VisionConfig
from vision_service.handler import VisionHandler


class _Collect:
    def __init__(self):
        self.items = []

    def post(self, key, msg, payload):
        self.items.append((key, msg, payload))


def _video(path: Path, n: int = 20) -> list[tuple[float, float]]:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 112.0, (500, 375))
    centres = []
    for i in range(n):
        img = np.full((375, 500, 3), 90, np.uint8)
        c = (100.0 + 10 * i, 150.0 + 3 * i)
        cv2.circle(img, (int(c[0]), int(c[1])), 12, (0, 115, 255), -1)  # BGR orange
        centres.append(c)
        w.write(img)
    w.release()
    return centres


def test_video_file_frames_are_measured(tmp_path: Path):
    """Every frame of a recorded video yields a measurement at the file's frame times."""
    path = tmp_path / "throw.avi"
    centres = _video(path)
    keys = Keys("video")
    bus = _Collect()
    pump = CameraPump(VideoFileCamera(str(path), t0=10.0), keys, _Emitter("camera", bus))
    while pump.pump_one():
        pass
    assert pump.frames == len(centres)
    handler = VisionHandler(VisionConfig(), keys, world=WorldConfig())
    for key, msg, payload in bus.items:
        handler.on_message(key, msg, payload)
    out = _Collect()
    handler.on_tick(0, 0.0, 0, _Emitter("vision", out))
    meas = [m for k, m, _ in out.items if isinstance(m, BallMeasurement)]
    assert len(meas) == len(centres)
    assert all(m.found for m in meas)
    assert meas[0].stamp == pytest.approx(10.0)
    assert meas[-1].stamp == pytest.approx(10.0 + (len(centres) - 1) / 112.0, abs=1e-6)
    errs = [np.hypot(m.u - c[0], m.v - c[1]) for m, c in zip(meas, centres, strict=True)]
    assert max(errs) < 1.5  # JPEG-compressed, integer-centred circles


def test_roi_requests_cut_the_window(tmp_path: Path):
    """A ROI request makes the driver deliver only that window."""
    path = tmp_path / "v.avi"
    _video(path, 3)
    bus = _Collect()
    pump = CameraPump(VideoFileCamera(str(path)), Keys("video"), _Emitter("camera", bus))
    pump.on_roi(RoiRequest(stamp=0.0, seq=0, source="vision", roi=Roi(x0=40, y0=30, w=150,
                                                                     h=150), from_frame=0))
    pump.pump_one()
    _, header, payload = bus.items[0]
    assert (header.roi.x0, header.roi.w) == (40, 150)
    assert len(payload) == 150 * 150 * 3


def test_missing_device_is_a_clear_error(tmp_path: Path):
    """Opening a camera that does not exist fails with the source named."""
    with pytest.raises(CameraError, match="nope"):
        OpenCvCamera(str(tmp_path / "nope.avi"), now=lambda: 0.0)
