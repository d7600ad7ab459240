"""What a real C4G can do to the link: standby modes, drives off, repeated packets.

The C4G side is :mod:`tests.c4g.peer` (struct-built packets from the public facts, an ideal
servo that follows the PC's target only in modes 1 and 4 with its drives on); the PC side
is the bridge's pure session (:class:`robot_bridge.c4g.server.C4gSession`), fed a reference
that moves the arm as the controller would. Each scenario asserts the largest change per
cycle of the commanded position on any axis against its speed limit, the modes answered,
that no fault is latched, and the bridge's note; the figures are printed for the notes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_bridge.c4g.server import MODE_ROLES, C4gSession, Mode
from tests.c4g import peer
from tests.c4g.fakes import INIT_BYTES, sync_bytes

DT = 0.002
HOME = np.array([0.0, 0.0, 0.03, -2.1, 0.0, -0.57, 0.0])
STEP_MAX = peer.QD_MAX * DT + 1e-6  # [m, rad] per cycle, plus the float32 rounding
MODE_STANDBY_ABS = 14
DEG = math.pi / 180.0


class Arm:
    """The peer's C4G and its ideal servo, talking to a session, one 2 ms cycle at a time."""

    def __init__(self) -> None:
        self.s = C4gSession()
        for seq in range(1, 10):
            self.s.handle(sync_bytes(seq, HOME), 0.0)
        self.s.handle(INIT_BYTES, 0.0)
        for seq in (11, 12):
            self.s.handle(sync_bytes(seq, HOME), 0.0)
        self.q = HOME.copy()
        self.seq = 12
        self.t = 0.0
        self.replies: list[peer.Reply] = []
        self.raw: list[bytes] = []

    def cycle(self, mode: int = peer.MODE_ABS, status: int = peer.DRIVE_ON,
              repeat: int = 1, ref: np.ndarray | None = None) -> peer.Reply:
        """One C4G cycle (sent ``repeat`` times); the servo follows in modes 1 and 4 only."""
        self.seq += 1
        self.t += DT
        if ref is not None:
            self.s.set_reference(ref, np.zeros(7))
        data = peer.cycle_packet(self.seq, self.q, mode=mode, status=status)
        answers = [self.s.handle(data, self.t) for _ in range(repeat)]
        assert all(a == answers[0] for a in answers), "a repeated packet, another answer"
        assert answers[0] is not None
        self.raw.append(answers[0])
        reply = peer.read_reply(answers[0], self.q)
        self.replies.append(reply)
        if status == peer.DRIVE_ON and mode in (1, peer.MODE_ABS) and \
                set(reply.modes) == {mode}:
            self.q = reply.target.copy()  # the ideal servo
        return reply

    def move(self, n: int, **kw: object) -> None:
        """``n`` cycles with a reference that swings j1 and j3 at about their speed limits."""
        for _ in range(n):
            k = len(self.replies)
            ref = HOME + np.array([0.0, 0.6, 0.0, 0.6, 0.0, 0.0, 0.0]) * math.sin(k * 0.02)
            self.cycle(ref=ref, **kw)  # type: ignore[arg-type]

    def hold(self, n: int, **kw: object) -> None:
        """``n`` cycles with the reference at home (a controller at rest)."""
        for _ in range(n):
            self.cycle(ref=HOME, **kw)  # type: ignore[arg-type]

    def notes(self) -> list[str]:
        return [text for _, text in self.s.notes]


def largest_step(replies: list[peer.Reply]) -> np.ndarray:
    """Largest per-cycle change of the commanded target of each joint [m, rad]."""
    t = np.array([r.target for r in replies])
    return np.max(np.abs(np.diff(t, axis=0)), axis=0)


def report(name: str, replies: list[peer.Reply]) -> None:
    worst = largest_step(replies)
    ratio = np.round(worst / (peer.QD_MAX * DT), 3).tolist()
    answered = sorted({m for r in replies for m in r.modes})
    print(f"{name}: largest step / (qd_max dt) {ratio}; modes {answered}")
    assert np.all(worst <= STEP_MAX), (name, worst, STEP_MAX)


def test_every_public_mode_has_one_meaning_and_only_1_and_4_follow() -> None:
    """The table is the public list (docs/design.md section 4), every mode once.

    0, 10, 1, 2, 4, 5, 7, 8, 9, the standby variants 11, 12, 14, 15, 17, the special codes.
    """
    public = {0, 10, 1, 2, 4, 5, 7, 8, 9, 11, 12, 14, 15, 17, 500, 501, 502, 504, 505, 506, 508}
    assert set(MODE_ROLES) == public == {int(m) for m in Mode}
    assert {m for m, r in MODE_ROLES.items() if r.follows} == {1, 4}
    for m in (11, 14, 0, 500, 501, 502, 504, 505, 506, 508):
        assert MODE_ROLES[m].answer == "pose", m  # an absolute target that moves nothing
    for m in (2, 5, 7, 8, 9, 12, 15, 17):
        assert MODE_ROLES[m].answer == "zero", m  # an increment / feed-forward of 0


@pytest.mark.parametrize("moving", [True, False])
def test_standby_holds_the_reference_at_the_pose_and_mode_4_re_enters(moving: bool) -> None:
    """0.5 s of mode 14 (the arm held still) while the controller keeps moving it (or not).

    In 14 every answer is mode 14 with the measured pose as target (nothing runs ahead);
    back in 4 the link re-enters at the measured pose: no following error, no jump.
    """
    arm = Arm()
    drive = arm.move if moving else arm.hold
    drive(250)
    link = arm.s.link
    standby_from = len(arm.replies)
    held = arm.q.copy()
    drive(250, mode=MODE_STANDBY_ABS)
    in_standby = arm.replies[standby_from:]
    assert {m for r in in_standby for m in r.modes} == {MODE_STANDBY_ABS}
    for r in in_standby:
        np.testing.assert_allclose(r.target, held, atol=1e-5)  # the pose, not a running ref
    back = len(arm.replies)
    drive(250)
    assert not arm.s.faulted, arm.s.fault_detail
    assert arm.s.counters["following_error"] == 0
    np.testing.assert_allclose(arm.replies[back].target, held, atol=1e-5)  # re-entry: the pose
    assert arm.s.link > link  # references of before the standby are stale
    report(f"standby {'while moving' if moving else 'at rest'}", arm.replies)
    assert any("engaged" in n for n in arm.notes())
    said = [n for n in arm.notes() if "mode 14" in n]
    assert said == ["axes in mode 14 (standby of 4: the axis is held): the command tracks "
                    "the measured pose"], arm.notes()
    print("notes:", said, [n for n in arm.notes() if "engaged" in n][-1:])


def test_a_repeated_packet_gets_the_first_answer_and_moves_nothing_more() -> None:
    """2 s of every cycle packet arriving twice: each copy answered alike, the speed kept."""
    arm = Arm()
    arm.move(1000, repeat=2)
    assert not arm.s.faulted and arm.s.counters["duplicates"] == 1000
    report("duplicates for 2 s", arm.replies)
    worst = largest_step(arm.replies)
    assert worst[3] > 0.5 * peer.QD_MAX[3] * DT  # j3 did move near its limit (not a no-op)


def test_drives_off_answers_the_pose_logs_once_and_re_enters() -> None:
    """0.5 s without DRIVE_ON while the arm is moved 10 deg by hand (j3), then drives on."""
    arm = Arm()
    arm.move(200)
    off_from = len(arm.replies)
    for _ in range(250):
        arm.q[3] -= 10 * DEG / 250  # pushed by hand, brakes off
        arm.hold(1, status=0)
    for r in arm.replies[off_from:]:
        np.testing.assert_allclose(r.target, r.actual, atol=1e-5)  # the measured pose
    on_from = len(arm.replies)
    arm.move(200)
    assert not arm.s.faulted
    np.testing.assert_allclose(arm.replies[on_from].target, arm.replies[on_from].actual,
                               atol=1e-5)
    c = arm.s.counters
    assert c["drive_off"] == 1 and c["drive_on"] == 1
    notes = arm.notes()
    assert sum("drives off" in n for n in notes) == 1 and sum("drives on" in n for n in notes) == 1
    report("drives off for 0.5 s, pose moved 10 deg", arm.replies[on_from:])
    print("notes:", [n for n in notes if "drives" in n])


def test_a_sequence_gap_allows_the_c4g_time_it_spans_no_more() -> None:
    """A gap of 3 sequence numbers (and 3 cycles of time) moves 3 cycles' worth.

    A jump of the number alone (no time) allows one cycle's.
    """
    arm = Arm()
    arm.move(100)
    far = HOME + np.array([0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    arm.cycle(ref=far)
    before = arm.replies[-1].target
    arm.seq += 2  # two packets lost: this one is 3 cycles on
    arm.t += 2 * DT
    after = arm.cycle(ref=far).target
    assert np.max(np.abs(after - before)[1]) <= 3 * STEP_MAX[1]
    before = after
    arm.seq += 50  # a number that jumps without the time
    after = arm.cycle(ref=far).target
    assert np.abs(after - before)[1] <= STEP_MAX[1]
