"""Lockstep time: the simulator owns time and advances only when everyone has answered.

Each control step ``k`` is split into rounds (default: 0 = bridge state, vision and
estimator; 1 = controller; 2 = bridge command). For each round the simulator publishes a
:class:`~schemas.clock.ClockTick` carrying *watermarks*: the last sequence number of every
stream published so far. A participant waits until it has received everything up to those
numbers on the streams it subscribes to, drains its inbox in a fixed order, runs its
handler, and acknowledges with the last sequence numbers of what it published. Delivery
is therefore identical in every run (the pattern of CARLA's synchronous mode and Gazebo's
lockstep), and a run can go slower or faster than real time.

Faults. A participant that does not acknowledge a round within the master's timeout
(``timeout_s``, 2 s by default) is *lost*: the master logs it with its cause (process gone
or alive but silent), drops it from the rounds and keeps stepping, so that the rest of the
system (the bridge's watchdog, the simulated servo's watchdog, the controller's stale-data
stops) brings the robot to a defined stop. The watermarks of a lost participant's streams
stay at the last acknowledged values (everything up to them was sent before the
acknowledgement, on the same priority, so every subscriber has it); what it publishes
after being dropped is never announced, so nobody waits on it. At the start of the next
episode (:meth:`LockstepMaster.begin_episode`) every lost participant whose liveliness
token is back rejoins; one still absent is a fault of that episode too (named in its
throw result), so that a throw flown without a service never reads as an ordinary miss.

Sessions. Every message names its publisher session (:attr:`schemas.base.Message.session`,
drawn when the emitter starts), and its number counts within it; an acknowledgement names
its sender's session (its own header's), which numbers everything it claims. The master
keeps per stream the last number announced in each of its recent sessions, and the tick
names, per stream, the session of the last claim adopted with its number: a subscriber
waits on that session's numbers and delivers that session's messages only, so a number of
another session (a forgery, a lost publisher's leftovers) delays nothing.

A participant that (re)starts joins at the start of an episode (its first tick: round 0 at
simulated time 0, where every episode starts), never in the middle of one. Its first
tick's watermarks name streams it may have missed (published before it subscribed), so it
waits for them only briefly and never again (in the sessions they name: a publisher that
restarts later is waited for). A restarted service is a new session whose numbers start
again at 0: its first acknowledgement switches its streams' watermarks to the new session,
and nobody takes its messages for replays of the old one's. Messages stamped later than the
current tick (left from an episode that ended) are never delivered.

The lab's delays. A throw's conditions may give the camera's and the lab link's latency
(:mod:`services.link_delay`): the tick then carries, per delayed reader, lower watermarks
for its delayed streams (``ClockTick.lagged``, in the sessions of ``lagged_sessions``: each
stream's number at the same round of the last step whose messages are due), so that reader
gets a delayed message exactly that many steps later, in the round it would have got it
undelayed; everyone else, and the simulator, as before.

Rejected input never stalls a round: a watermark is checked against what each stream's
authorised publisher sent (:class:`services.node.ZenohNode`: wildcard puts, foreign
sources, malformed payloads and, in lockstep, any older sequence number are rejected and
change nothing), so a stray message can neither make a participant wait for data that
will never come nor stand in for data that has not come yet.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Protocol

from schemas.base import Message
from schemas.clock import ClockTick, LockstepAck
from schemas.errors import LockstepError
from schemas.streams import writers_of
from services.handler import ServiceHandler, Sub
from services.link_delay import LinkDelays
from services.log import log_event
from services.node import MAX_SEQ_JUMP, MAX_SESSIONS, Inbox, ZenohNode

DEFAULT_ACK_TIMEOUT_S = 2.0  # [s] wall clock: a participant silent this long is lost
JOIN_WAIT_S = 0.5  # [s] a joining participant's wait for data announced by its first tick
STAMP_EPS = 1e-9  # [s]


class Receiver(Protocol):
    """Anything that takes messages: a service handler, the simulator's driver."""

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Take one validated message."""
        ...


def deliver(
    node: ZenohNode, handler: Receiver, watermarks: dict[str, int] | None = None,
    not_after: float | None = None, sessions: dict[str, int] | None = None,
) -> int:
    """Hand waiting messages (up to the watermarks) to the handler in the fixed order.

    ``sessions``: the session each watermark counts in (:meth:`ZenohNode.drain`).

    With ``not_after`` (lockstep: the current tick's time), a message stamped later is
    dropped and counted (``lockstep_future_dropped``): nothing published in the current
    episode can be stamped after its current time, so it is a leftover of an earlier one.
    """
    batch = node.drain(watermarks, sessions)
    n = 0
    for key, msg, payload in batch:
        if not_after is not None and msg.stamp > not_after + STAMP_EPS:
            node.counters["lockstep_future_dropped"] = (
                node.counters.get("lockstep_future_dropped", 0) + 1)
            continue
        handler.on_message(key, msg, payload)
        n += 1
    return n


def _past_floor(floor: tuple[int, int] | None, session: int, seq: int) -> bool:
    """Whether (``session``, ``seq``) is past a joining participant's floor for its stream.

    Another session than the floor's (a publisher restarted since) always is.
    """
    return floor is None or floor[0] != session or seq > floor[1]


def _newer_episode_waiting(ticks: Inbox, episode: int) -> bool:
    """Whether a tick of a later episode is already queued (the master has moved on)."""
    items = ticks.items
    if not items:
        return False
    try:
        newest = items[-1][0]
    except IndexError:  # emptied concurrently
        return False
    return isinstance(newest, ClockTick) and newest.episode > episode


def run_participant(
    node: ZenohNode, handler: ServiceHandler, stop: threading.Event, timeout_s: float = 30.0,
    join_wait_s: float = JOIN_WAIT_S,
) -> None:
    """Serve lockstep ticks until ``stop`` is set.

    The participant joins at the first tick of an episode (round 0, time 0). Data announced
    by a tick that does not arrive within ``timeout_s`` is logged and counted
    (``lockstep_data_timeouts``) and the participant goes on with what it has (the master
    has dropped it by then; it rejoins at the next episode). Ticks of an episode the master
    has already left are handed their messages but not worked on nor acknowledged.
    """
    node.lockstep = True
    for sub in handler.subscriptions():
        node.subscribe(sub)
    ticks = node.subscribe_internal(Sub(node.keys.clock_tick, ClockTick, sources=("sim",)))
    node.announce()
    ack_key = node.keys.clock_ack(handler.name)
    out = node.emitter  # one session: the acknowledgement's names the numbers it claims
    episode = -1
    joined = False
    # (session, number) of each stream at the first tick served: never waited on again
    floor: dict[str, tuple[int, int]] = {}
    last_tick = [0.0]
    node.now = lambda: last_tick[0]
    while not stop.is_set():
        tick = node.take(ticks, timeout_s=0.2)
        if tick is None:
            continue
        if not isinstance(tick, ClockTick):  # pragma: no cover - the inbox is typed
            raise LockstepError(f"{handler.name}: unexpected {type(tick).__name__}")
        last_tick[0] = tick.stamp
        sessions = {k: tick.sessions.get(k, 0) for k in tick.watermarks}  # absent: an old tick
        lag = tick.lagged.get(handler.name, {})  # the lab's delays
        lag_sessions = tick.lagged_sessions.get(handler.name, {})
        lagged = {k: lag_sessions.get(k, sessions.get(k, 0)) for k in lag}
        # a number nobody announced, a session nobody named, wedges nothing
        node.drop_unannounced(tick.watermarks, sessions, also=lagged)
        marks = tick.watermarks | lag
        marks_sessions = sessions | lagged
        if tick.episode < episode:
            continue  # a late tick of an episode already left behind
        if _newer_episode_waiting(ticks, tick.episode):
            if joined:  # keep the delivery order; the master no longer waits for this tick
                deliver(node, handler, marks, not_after=tick.stamp, sessions=marks_sessions)
            continue
        if not joined:
            if tick.rnd != 0 or tick.stamp > STAMP_EPS:
                continue  # a throw in progress without us: join at the start of the next
            joined = True
            try:
                node.wait_for(marks, join_wait_s, marks_sessions)
            except LockstepError as exc:
                log_event(node.log, logging.INFO, "joining: data published before this "
                          "service subscribed is not waited for", detail=str(exc))
            floor = {k: (marks_sessions[k], s) for k, s in marks.items()}
            log_event(node.log, logging.INFO, "lockstep joined", service=handler.name,
                      episode=tick.episode)
        else:
            waits = {k: s for k, s in marks.items()
                     if _past_floor(floor.get(k), marks_sessions[k], s)}
            try:
                node.wait_for(waits, timeout_s, marks_sessions)
            except LockstepError as exc:
                node.counters["lockstep_data_timeouts"] = (
                    node.counters.get("lockstep_data_timeouts", 0) + 1)
                log_event(node.log, logging.ERROR, "lockstep data missing; going on without it",
                          step=tick.step, round=tick.rnd, episode=tick.episode, error=str(exc))
        if tick.episode != episode:
            episode = tick.episode
            handler.reset(episode)
        deliver(node, handler, marks, not_after=tick.stamp, sessions=marks_sessions)
        if tick.rnd in handler.rounds:
            handler.on_tick(tick.step, tick.stamp, tick.rnd, out)
        out.emit(
            ack_key, LockstepAck, stamp=tick.stamp, step=tick.step, rnd=tick.rnd,
            published=dict(node.emitter.last_seq),
        )
    log_event(node.log, logging.INFO, "lockstep participant stopped", service=handler.name)


class LockstepMaster:
    """The simulator's side: publishes the rounds of each step and collects the acks.

    Args:
        node: the simulator's node.
        rounds: participant names per round.
        dt: control period [s].
        timeout_s: [s] wall clock; a participant that does not acknowledge a round (or whose
            announced data does not reach the simulator) within it is declared lost.
    """

    def __init__(
        self,
        node: ZenohNode,
        rounds: tuple[tuple[str, ...], ...],
        dt: float = 0.002,
        timeout_s: float = DEFAULT_ACK_TIMEOUT_S,
    ) -> None:
        """Subscribe to every participant's acknowledgements."""
        self.node = node
        node.lockstep = True
        self.rounds = tuple(tuple(r) for r in rounds)
        self.dt = dt
        self.timeout_s = timeout_s
        self.participants = sorted({p for r in self.rounds for p in r})
        self._acks = {
            p: node.subscribe_internal(Sub(node.keys.clock_ack(p), LockstepAck, sources=(p,)),
                                       ordered=False)  # matched to the round here
            for p in self.participants
        }
        self.watermarks: dict[str, int] = {}  # stream key -> number, in sessions[key]
        self.sessions: dict[str, int] = {}  # stream key -> the session of its watermark
        # stream key -> session -> (last number announced, claims adopted): MAX_SESSIONS
        self._known: dict[str, dict[int, tuple[int, int]]] = {}
        self.active: set[str] = set(self.participants)
        self.lost: dict[str, str] = {}  # name -> why it was dropped
        self.faults: list[str] = []  # what went wrong in the current episode
        self._owner: dict[str, str] = {}  # stream key -> the participant that publishes it
        self.delays: LinkDelays | None = None  # the lab's delays of the current episode
        # (session, number) per stream before the episode's first step
        self._floor: dict[str, tuple[int, int]] = {}
        # (step, round) -> (session, number) per delayed stream
        self._snaps: dict[tuple[int, int], dict[str, tuple[int, int]]] = {}
        self._claims_faulted: set[str] = set()  # participants whose claim was rejected

    # ------------------------------------------------------------------ liveliness
    def alive(self, timeout_s: float = 1.0) -> set[str]:
        """Names of the services whose liveliness token is seen now."""
        seen: set[str] = set()
        for reply in self.node.session.liveliness().get(self.node.keys.alive_all,
                                                         timeout=timeout_s):
            if reply.ok is not None:
                seen.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        return seen

    def wait_participants(self, stop: threading.Event, timeout_s: float = 60.0) -> None:
        """Block until every participant's liveliness token is seen.

        Raises:
            LockstepError: listing the participants still missing after ``timeout_s``.
        """
        waited = 0.0
        missing = set(self.participants)
        while missing and not stop.is_set():
            missing = set(self.participants) - self.alive()
            if missing:
                waited += 0.25
                if waited > timeout_s:
                    raise LockstepError(f"lockstep participants not alive: {sorted(missing)}")
                stop.wait(0.25)

    # -------------------------------------------------------------------- episodes
    def begin_episode(self, episode: int, delays: LinkDelays | None = None) -> list[str]:
        """Before the first step of an episode: lost participants that are alive rejoin.

        Returns the names that rejoined. Acknowledgements still queued (late ones of the
        episode before) are discarded: they must not answer the new episode's rounds.
        ``delays``: the lab's delays of this episode's streams (None: none).
        """
        self.faults = []
        self._claims_faulted = set()
        self.delays = delays if delays is not None and delays.active else None
        own = self.node.emitter
        self._floor = ({k: (self.sessions[k], w) for k, w in self.watermarks.items()}
                       | {k: (own.session, s) for k, s in own.last_seq.items()})
        self._snaps = {}
        back: list[str] = []
        if self.lost:
            alive = self.alive()
            for name in sorted(self.lost):
                if name in alive:
                    back.append(name)
                    del self.lost[name]
                    self.active.add(name)
                    self.node.counters[f"lost:{name}"] = 0
                    self.node.counters["lockstep_rejoined"] = (
                        self.node.counters.get("lockstep_rejoined", 0) + 1)
                    log_event(self.node.log, logging.INFO, "lockstep participant rejoined",
                              participant=name, episode=episode)
            if self.lost:
                # a throw without, say, the estimator is flown on the prior alone: its
                # result must say so, not read as an ordinary miss
                for name in sorted(self.lost):
                    self.faults.append(f"lockstep participant {name!r} absent from the "
                                       f"start: {self.lost[name]}")
                log_event(self.node.log, logging.WARNING, "episode starts without",
                          participants=sorted(self.lost), episode=episode)
        for inbox in self._acks.values():
            while self.node.take(inbox, 0.0) is not None:
                pass
        return back

    # ------------------------------------------------------------------------ steps
    def run_step(self, step: int, t: float, episode: int = 0) -> None:
        """Run every round of step ``step``; on return all inputs of the step were received.

        A participant that does not answer within ``timeout_s`` is declared lost
        (:attr:`lost`, :attr:`faults`) and the step goes on without it.
        """
        emitter = self.node.emitter
        if self.delays is not None:
            self.delays.begin_step(step)
        for rnd, names in enumerate(self.rounds):
            for key, seq in emitter.last_seq.items():
                self._adopt(key, emitter.session, seq)
            lagged, lagged_sessions = self._lagged(step, rnd)
            emitter.emit(
                self.node.keys.clock_tick, ClockTick, stamp=t, step=step, rnd=rnd,
                episode=episode, dt=self.dt, watermarks=dict(self.watermarks),
                sessions=dict(self.sessions), lagged=lagged, lagged_sessions=lagged_sessions,
            )
            for name in names:
                if name in self.active:
                    self._await_ack(name, step, rnd, episode, t)
        self._await_inputs(step, episode)

    def _adopt(self, key: str, session: int, seq: int) -> None:
        """``key`` reached ``seq`` in ``session``: its watermark counts in that session now.

        Within a session a watermark never goes back. The master remembers the last number
        of :data:`~services.node.MAX_SESSIONS` sessions of a stream; a new one evicts the
        one adopted fewest times (of those, the least recently): a real participant's
        session is adopted every round, so forged acknowledgements in fresh sessions (each
        must match a round) cannot make the master forget it, and then take its numbers,
        far beyond the jump bound after a long run, for a new session's.
        """
        known = self._known.setdefault(key, {})
        last, count = known.pop(session, (-1, 0))
        known[session] = (max(last, seq), count + 1)  # now the most recent
        while len(known) > MAX_SESSIONS:
            del known[min((s for s in known if s != session), key=lambda s: known[s][1])]
        self.sessions[key] = session
        self.watermarks[key] = known[session][0]

    def _lagged(self, step: int, rnd: int
                ) -> tuple[dict[str, dict[str, int]], dict[str, dict[str, int]]]:
        """Each delayed reader's watermarks at tick (step, rnd), and their sessions.

        A stream's number (and session) at the tick of the same round of the last step whose
        messages are due (:meth:`LinkDelays.visible_step`); before any is, the one before
        the episode.
        """
        d = self.delays
        if d is None:
            return {}, {}
        keys = {k for k, _ in d.lag}
        self._snaps[(step, rnd)] = {k: (self.sessions.get(k, 0), self.watermarks.get(k, -1))
                                    for k in keys}
        marks: dict[str, dict[str, int]] = {}
        sessions: dict[str, dict[str, int]] = {}
        for key, reader in d.lag:
            j = d.visible_step(key, reader, step)
            session, mark = (self._floor.get(key, (self.sessions.get(key, 0), -1)) if j is None
                             else self._snaps[(j, rnd)][key])
            marks.setdefault(reader, {})[key] = mark
            sessions.setdefault(reader, {})[key] = session
        return marks, sessions

    def _await_ack(self, name: str, step: int, rnd: int, episode: int, t: float) -> None:
        inbox = self._acks[name]
        deadline = time.monotonic() + self.timeout_s
        while True:
            ack = self.node.take(inbox, max(0.0, deadline - time.monotonic()))
            if ack is None:
                self._lose(name, f"no acknowledgement within {self.timeout_s:g} s",
                           step, rnd, episode)
                return
            if not isinstance(ack, LockstepAck):  # pragma: no cover - the inbox is typed
                continue
            if (ack.step, ack.rnd) == (step, rnd) and abs(ack.stamp - t) <= STAMP_EPS:
                for key, seq in ack.published.items():  # numbers of the ack's session
                    why = self._bad_claim(name, key, ack.session, seq)
                    if why is not None:
                        self._reject_claim(name, key, seq, why, step, rnd, episode)
                        continue
                    self._adopt(key, ack.session, seq)
                    self._owner.setdefault(key, name)
                return
            # not this round's (late, early or forged): nothing of it is adopted, but a claim
            # on a stream its sender does not write is a fault wherever it arrives, so that
            # whether it is named does not depend on when it came
            for key, seq in ack.published.items():
                why = self._foreign_claim(name, key)
                if why is not None:
                    self._reject_claim(name, key, seq, why, step, rnd, episode)

    def _foreign_claim(self, name: str, key: str) -> str | None:
        """Why ``key`` is not ``name``'s to claim (the stream table's writers), or None."""
        if not self.node.table_sources:
            return None
        writers = writers_of(key)
        if writers is None or not key.startswith(f"bc/{self.node.keys.robot}/"):
            return "a key outside this robot's stream table"
        if name not in writers:
            return f"a stream {name} does not publish (its writers: {', '.join(writers)})"
        return None

    def _bad_claim(self, name: str, key: str, session: int, seq: int) -> str | None:
        """Why ``name``'s claim that ``key`` reached ``seq`` in ``session`` cannot be adopted.

        None: it can. Only a stream's writers (:data:`schemas.streams.STREAMS`, on a node
        that checks sources against the table) number it, and a number moves by at most
        :data:`~services.node.MAX_SEQ_JUMP` over the last one announced in its session (a
        session not seen yet counts from 0): a claim for another's stream, or one far
        ahead, would make everyone wait for messages that never come.
        """
        foreign = self._foreign_claim(name, key)  # the services' node: the table's writers
        if foreign is not None:
            return foreign
        known = self._known.get(key, {}).get(session)
        last = max(known[0] if known is not None else 0, 0)
        if seq > last + MAX_SEQ_JUMP:
            new = "" if known is not None else " (a new session counts from 0)"
            return f"sequence number {seq} more than {MAX_SEQ_JUMP} beyond {last}{new}"
        return None

    def _reject_claim(self, name: str, key: str, seq: int, why: str, step: int, rnd: int,
                      episode: int) -> None:
        """Count a rejected claim; the first of each participant in an episode is a fault."""
        c = self.node.counters
        c["ack_claims_rejected"] = c.get("ack_claims_rejected", 0) + 1
        c[f"ack_claims_rejected:{name}"] = c.get(f"ack_claims_rejected:{name}", 0) + 1
        if name in self._claims_faulted:
            return
        self._claims_faulted.add(name)
        text = (f"lockstep: {name}'s acknowledgement claimed {key} at {seq}: {why}; rejected "
                f"(step {step} round {rnd}; a forged or broken acknowledgement, counted as "
                "ack_claims_rejected)")
        self.faults.append(text)
        log_event(self.node.log, logging.ERROR, "lockstep claim rejected", participant=name,
                  key=key, seq=seq, why=why, step=step, round=rnd, episode=episode)

    def _await_inputs(self, step: int, episode: int) -> None:
        """Wait for the simulator's own inputs of the step, per publishing participant."""
        self.node.drop_unannounced(self.watermarks, self.sessions)
        by_owner: dict[str, dict[str, int]] = {}
        for key, s in self.watermarks.items():
            owner = self._owner.get(key, "")
            if owner not in self.lost:
                by_owner.setdefault(owner, {})[key] = s
        deadline = time.monotonic() + self.timeout_s
        for owner, marks in sorted(by_owner.items()):
            try:
                self.node.wait_for(marks, max(0.0, deadline - time.monotonic()),
                                   self.sessions)
            except LockstepError as exc:
                if owner in self.active:
                    self._lose(owner, f"announced data did not arrive: {exc}", step,
                               len(self.rounds) - 1, episode)
                else:
                    raise

    def _state_of(self, name: str) -> str:
        """Why ``name`` may be silent, from a liveliness query: gone, present, or unknown.

        The simulator's own token answers from inside its session; when no other token
        comes back the query did not get through the router (stalled, or cut off), and a
        missing token then says nothing: the participant may be slow, not gone.
        """
        try:
            seen = self.alive(timeout_s=0.5)
        except Exception:  # the cause is a detail: finding it must not fail the step
            seen = set()
        if not seen - {self.node.name}:
            return ("unknown: no liveliness token came back through the router (stalled or "
                    "cut off): slow or gone")
        if name not in seen:
            return "its process is gone (liveliness token lost)"
        return ("its liveliness token is present: frozen, overloaded, cut off, or already "
                "restarted")

    def _lose(self, name: str, cause: str, step: int, rnd: int, episode: int) -> None:
        """Drop ``name`` from the rounds; log, count and remember why."""
        state = self._state_of(name)
        self.active.discard(name)
        self.lost[name] = f"{cause}; {state}"
        self.faults.append(f"lockstep participant {name!r} lost at step {step} round {rnd}: "
                           f"{cause}; {state}")
        c = self.node.counters
        c["lockstep_lost"] = c.get("lockstep_lost", 0) + 1
        c[f"lost:{name}"] = 1
        log_event(self.node.log, logging.ERROR, "lockstep participant lost", participant=name,
                  step=step, round=rnd, episode=episode, cause=cause, state=state,
                  remaining=sorted(self.active))
