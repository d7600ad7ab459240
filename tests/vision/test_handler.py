"""The vision handler on bad frames: counted, skipped, and the service keeps working."""

from __future__ import annotations

import numpy as np

from schemas.camera import CameraFrameHeader, Roi
from schemas.keys import Keys
from schemas.vision import BallMeasurement
from services.inprocess import _Emitter
from vision_service.config import VisionConfig
from vision_service.handler import VisionHandler

KEYS = Keys("vis")


class _Collect:
    def __init__(self):
        self.items = []

    def post(self, key, msg, payload):
        self.items.append((key, msg, payload))


def _frame(n: int, full=(500, 375), roi=(0, 0, 500, 375), ball=True):
    x0, y0, w, h = roi
    img = np.full((h, w, 3), 90, np.uint8)
    if ball:
        import cv2

        cv2.circle(img, (w // 2, h // 2), 10, (255, 115, 0), -1)
    hdr = CameraFrameHeader(stamp=1.0 + n / 112, seq=n, source="sim", frame_number=n,
                            full_width=full[0], full_height=full[1],
                            roi=Roi(x0=x0, y0=y0, w=w, h=h))
    return hdr, img.tobytes()


def _run(frames):
    h = VisionHandler(VisionConfig(), KEYS)
    out = _Collect()
    for hdr, payload in frames:
        h.on_message(KEYS.camera_frame, hdr, payload)
    h.on_tick(0, 0.0, 0, _Emitter("vision", out))
    return h, [m for _, m, _ in out.items if isinstance(m, BallMeasurement)]


def test_every_good_frame_yields_a_measurement_found_or_not():
    """Each processed frame gives one measurement stamped with its exposure time."""
    _, meas = _run([_frame(0), _frame(1, ball=False), _frame(2)])
    assert [m.frame_number for m in meas] == [0, 1, 2]
    assert [m.found for m in meas] == [True, False, True]
    assert meas[2].stamp == 1.0 + 2 / 112


def test_bad_frames_are_counted_and_skipped():
    """Wrong sensor size, out-of-order and repeated frames are counted; gaps are drops."""
    frames = [_frame(0), _frame(1, full=(640, 480)), _frame(3), _frame(2), _frame(3),
              _frame(6)]
    h, meas = _run(frames)
    assert [m.frame_number for m in meas] == [0, 3, 6]
    c = h.counters()
    assert c["bad_frames"] == 1
    assert c["out_of_order"] == 2  # 2 after 3, and 3 again
    assert c["dropped_frames"] == 2 + 2  # 1-2 and 4-5 never processed
