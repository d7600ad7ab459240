"""Schema round trips and every kind of rejected input."""

from __future__ import annotations

import math

import pytest

from schemas.base import SCHEMA_VERSION
from schemas.camera import CameraFrameHeader, Roi, RoiRequest
from schemas.clock import ClockTick, LockstepAck, TimeSyncReply
from schemas.errors import ConfigError, MessageError
from schemas.estimate import TrajectoryEstimate
from schemas.health import ControllerStatus, ServiceHealth
from schemas.keys import Keys
from schemas.robot import HandCommand, HandState, JointCommand, JointState
from schemas.throw import ExplicitThrow, ThrowRequest, ThrowResult
from schemas.truth import GroundTruth
from schemas.vision import BallMeasurement, PitcherHandState
from services.codec import decode, encode

H = {"stamp": 1.25, "seq": 3, "source": "test"}
Q7 = (0.1, 0.2, -0.3, 0.4, 0.5, 0.6, 0.7)
ROI = Roi(x0=10, y0=20, w=150, h=150)

EXAMPLES = [
    ClockTick(**H, step=5, rnd=1, episode=2, dt=0.002, watermarks={"bc/x/a": 4}),
    LockstepAck(**H, step=5, rnd=1, published={"bc/x/a": 4}),
    TimeSyncReply(**H, receive_time=1.2),
    CameraFrameHeader(**H, frame_number=7, full_width=500, full_height=375, roi=ROI),
    RoiRequest(**H, roi=ROI, from_frame=8),
    BallMeasurement(**H, frame_number=7, found=True, u=80.5, v=90.25, x_n=-0.3, y_n=-0.2,
                    radius_px=5.5, confidence=0.9, roi=ROI),
    PitcherHandState(**H, frame_number=7, state="thrown", release_time=1.0),
    JointState(**H, step=9, q=Q7, qd=Q7),
    JointCommand(**H, step=9, q_ref=Q7, qd_ref=Q7),
    HandCommand(**H, close=True, reason="catch"),
    HandState(**H, finger_angles=(0.1, 0.2, 0.3, 0.4), closed_fraction=0.5,
              commanded_close=True),
    TrajectoryEstimate(**H, valid=True, n_samples=60, gravity=(0.0, 0.0, -9.81),
                       p0=(7.0, 0.1, 1.8), v0=(-8, 0, 2),
                       catch_point=(1.0, 0.1, 1.3), catch_time=2.0),
    ThrowRequest(**H, seed=4),
    ThrowRequest(**H, explicit=ExplicitThrow(distance=6.2, flight_time=0.8, arrival_y=0.1,
                                             arrival_z=1.3)),
    ThrowResult(**H, throw_id=1, seed=4, outcome="caught", miss_distance=0.01,
                release_pos=(7, 0, 1.8), release_vel=(-8, 0, 1), arrival_point=(1, 0, 1.3),
                flight_time=0.8, arrival_time=1.2),
    GroundTruth(**H, ball_pos=(1, 2, 3), ball_vel=(0, 0, 0), camera_pos=(0.9, 0, 1.3),
                camera_rot=((1, 0, 0), (0, 1, 0), (0, 0, 1)), glove_pos=(7, 0, 1.8), q=Q7,
                phase="flight"),
    ServiceHealth(**H, state="running", uptime_s=3.0, counters={"a": 1}),
    ControllerStatus(**H, step=3, phase="intercept", image_error_px=12.0),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    """Every message family encodes to JSON and decodes to an equal message."""
    assert decode(type(msg), encode(msg)) == msg
    assert msg.version == SCHEMA_VERSION


def test_the_publisher_session_on_the_wire():
    """A message without a session (an older build's) decodes as session 0; 0 is left out.

    So an older build, which knows no session field, reads what is built without an
    emitter; an emitter's session (63 bits) goes through whole; a session, and the ticks'
    sessions, outside 0..2^63-1 are rejected.
    """
    import json

    old = json.dumps({k: v for k, v in _raw(EXAMPLES[7]).items() if k != "session"}).encode()
    assert decode(JointState, old).session == 0
    assert b"session" not in encode(EXAMPLES[7])
    mine = EXAMPLES[7].model_copy(update={"session": 2**63 - 1})
    assert decode(JointState, encode(mine)).session == 2**63 - 1
    for bad in (-1, 2**63):
        with pytest.raises(MessageError, match="session"):
            decode(JointState, json.dumps(_raw(EXAMPLES[7], session=bad)).encode())
    tick = ClockTick(**H, step=0, dt=0.002, watermarks={"bc/x/a": 4},
                     sessions={"bc/x/a": 2**63 - 1}, lagged={"vision": {"bc/x/a": -1}},
                     lagged_sessions={"vision": {"bc/x/a": 5}})
    assert decode(ClockTick, encode(tick)) == tick
    assert decode(ClockTick, json.dumps(_raw(EXAMPLES[0])).encode()).sessions == {}
    with pytest.raises(MessageError, match="sessions"):
        decode(ClockTick, json.dumps(_raw(tick, sessions={"bc/x/a": 2**63})).encode())


def _raw(msg, **changes):
    d = msg.model_dump(mode="json")
    d.update(changes)
    return d


def test_rejects_unknown_version():
    """A message of another schema version is rejected with the version named."""
    import json

    data = json.dumps(_raw(EXAMPLES[7], version=2)).encode()
    with pytest.raises(MessageError, match="version"):
        decode(JointState, data)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_rejects_non_finite(bad):
    """NaN and inf are rejected wherever a float is expected."""
    with pytest.raises(ValueError):
        JointState(**H, step=1, q=(bad, *Q7[1:]), qd=Q7)
    with pytest.raises(ValueError):
        BallMeasurement(**{**H, "stamp": bad}, frame_number=1, found=False, roi=ROI)


def test_rejects_wrong_shapes_and_ranges():
    """Wrong vector lengths, out-of-range values and unknown fields are rejected."""
    with pytest.raises(ValueError, match="at least 7"):
        JointState(**H, step=1, q=Q7[:6], qd=Q7)
    with pytest.raises(ValueError, match="less than or equal to 100"):
        JointCommand(**H, step=1, q_ref=(1e6, *Q7[1:]), qd_ref=Q7)
    with pytest.raises(ValueError):
        BallMeasurement(**H, frame_number=1, found=True, confidence=1.5, roi=ROI)
    with pytest.raises(ValueError):
        JointState(**H, step=1, q=Q7, qd=Q7, extra_field=1)
    with pytest.raises(ValueError):
        JointState(**{**H, "seq": -1}, step=1, q=Q7, qd=Q7)
    with pytest.raises(ValueError, match="exceeds the sensor"):
        CameraFrameHeader(**H, frame_number=1, full_width=100, full_height=100, roi=ROI)
    with pytest.raises(ValueError, match="exactly one"):
        ThrowRequest(**H)


@pytest.mark.parametrize("data", [b"", b"\x00\xff\x13", b"{", b"[]", b'{"stamp": "x"}',
                                  b"9" * 70000])
def test_garbage_is_a_message_error(data):
    """Random bytes and truncated JSON give a MessageError naming the type."""
    with pytest.raises(MessageError, match="JointState"):
        decode(JointState, data)


def test_keys_are_namespaced_per_robot():
    """Key expressions live under bc/<robot>/ and a bad robot name fails at start."""
    k = Keys("arm-2")
    assert k.joint_state == "bc/arm-2/robot/joint_state"
    assert k.clock_ack("vision") == "bc/arm-2/clock/ack/vision"
    with pytest.raises(ConfigError):
        Keys("Bad Name")
