"""Typed messages between services over real Zenoh on loopback."""

from __future__ import annotations

import time

import numpy as np

from schemas.camera import CameraFrameHeader, Roi
from schemas.robot import JointState
from services.handler import Sub
from services.node import ZenohNode

Q7 = (0.0,) * 7


def _wait_matching(pub: ZenohNode, sub: ZenohNode, key: str) -> None:
    """Publish probes until the subscriber sees one (discovery done), then drain them."""
    inbox = sub._inboxes[key]
    for i in range(200):
        pub.emitter.emit(key, JointState, stamp=0.0, step=i, q=Q7, qd=Q7)
        if sub.wait_any(0.05):
            break
    sub.drain()
    inbox.received = 0


def test_typed_exchange_in_order(make_node):
    """Every message published arrives once, validated, in sequence order."""
    a, b = make_node("alpha"), make_node("beta")
    key = a.keys.joint_state
    b.subscribe(Sub(key, JointState))
    _wait_matching(a, b, key)
    first = a.emitter.last_seq[key] + 1
    for i in range(50):
        a.emitter.emit(key, JointState, stamp=1.0 + i * 0.002, step=i, q=Q7, qd=Q7)
    b.wait_for({key: first + 49}, timeout_s=10.0)
    got = [m for _, m, _ in b.drain()]
    assert [m.seq for m in got] == list(range(first, first + 50))
    assert all(isinstance(m, JointState) and m.source == "alpha" for m in got)


def test_malformed_payloads_are_counted_not_fatal(make_node):
    """Garbage, NaN and replays on a subscribed key are rejected and counted; good data flows."""
    a, b = make_node("alpha"), make_node("beta")
    key = a.keys.joint_state
    inbox = b.subscribe(Sub(key, JointState))
    _wait_matching(a, b, key)
    bad = [b"\x00\x01garbage", b"{}", b'{"stamp": NaN}',
           JointState(stamp=1.0, seq=999, source="x", step=1, q=Q7, qd=Q7)
           .model_dump_json().replace('"version":1', '"version":7').encode()]
    for payload in bad:
        a.put(key, payload)
    good_seq = a.emitter.last_seq[key] + 1
    msg = a.emitter.emit(key, JointState, stamp=5.0, step=1, q=Q7, qd=Q7)
    a.put(key, msg.model_dump_json().encode())  # an exact replay of the same message
    a.emitter.emit(key, JointState, stamp=5.002, step=2, q=Q7, qd=Q7)
    b.wait_for({key: good_seq + 1}, timeout_s=10.0)
    deadline_msgs = b.drain()
    assert [m.seq for _, m, _ in deadline_msgs] == [good_seq, good_seq + 1]
    assert inbox.rejected == len(bad) + 1
    assert inbox.stale == 1


def test_frames_travel_as_payload_with_header_attachment(make_node):
    """A frame's pixels are the payload; a payload that disagrees with its header is rejected.

    Frames travel with congestion control DROP (a late frame is worth nothing): on a loaded
    machine zenoh may drop one, so each kind is sent until one has arrived (bounded).
    """
    a, b = make_node("cam"), make_node("vis")
    key = a.keys.camera_frame
    inbox = b.subscribe(Sub(key, CameraFrameHeader, frames=True))
    _wait_matching_frames(a, b, key)
    img = np.arange(20 * 30 * 3, dtype=np.uint8).reshape(20, 30, 3)
    roi = Roi(x0=5, y0=6, w=30, h=20)
    frames: list = []
    for i in range(40):  # a frame whose payload is 5 bytes short of its header, until rejected
        a.emitter.emit(key, CameraFrameHeader, payload=img.tobytes()[:-5], stamp=2.0 + 0.01 * i,
                       frame_number=100 + i, full_width=500, full_height=375, roi=roi)
        for _ in range(20):
            if inbox.rejected:
                break
            time.sleep(0.05)
        if inbox.rejected:
            break
    for i in range(40):  # then a good one, until it arrives
        a.emitter.emit(key, CameraFrameHeader, payload=img.tobytes(), stamp=3.0 + 0.01 * i,
                       frame_number=200 + i, full_width=500, full_height=375, roi=roi)
        if b.wait_any(1.0):
            frames = b.drain()
            break
    assert inbox.rejected >= 1  # (a late one may still come in after the next was sent)
    assert frames and all(m.frame_number >= 200 for _, m, _ in frames)  # no short one
    assert np.array_equal(np.frombuffer(frames[0][2], np.uint8).reshape(20, 30, 3), img)


def _wait_matching_frames(a: ZenohNode, b: ZenohNode, key: str) -> None:
    roi = Roi(x0=0, y0=0, w=8, h=8)
    for i in range(200):
        a.emitter.emit(key, CameraFrameHeader, payload=bytes(8 * 8 * 3), stamp=0.0,
                       frame_number=i, full_width=500, full_height=375, roi=roi)
        if b.wait_any(0.05):
            break
    b.drain()
