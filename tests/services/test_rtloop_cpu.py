"""The loop's statistics split a cycle's wall time into its CPU and its wait."""

from __future__ import annotations

import threading
import time

from controller_service.realtime import loop_summary
from services.rtloop import LoopStats, run_periodic


def _spin(ns: int) -> None:
    """Burn ``ns`` of this thread's CPU time."""
    t = time.thread_time_ns()
    while time.thread_time_ns() - t < ns:
        pass


def test_a_cycle_that_sleeps_is_wait_and_one_that_spins_is_cpu():
    """Sleeping 1 ms in a cycle is waiting (not CPU); spinning 1 ms is CPU.

    Bounds are loose (a shared machine), but the two cases cannot be confused: a sleep
    costs almost no CPU, a spin almost all of its wall time.
    """
    def run(body_kind: str) -> dict[str, float]:
        stats = LoopStats()
        n = [0]

        def body(cycle: int, deadline_ns: int) -> None:
            n[0] += 1
            if body_kind == "sleep":
                time.sleep(0.001)
            else:
                _spin(1_000_000)

        stop = threading.Event()
        threading.Timer(0.6, stop.set).start()
        run_periodic(0.004, body, stop.is_set, stats)
        return loop_summary(stats)

    slept, spun = run("sleep"), run("spin")
    assert slept["compute_cpu_us_p50"] < 300 < slept["compute_us_p50"]
    assert spun["compute_cpu_us_p50"] >= 900
    assert slept["compute_wait_us_p99"] >= 500


def test_the_cycles_a_body_tags_are_summarised_alone():
    """A body that tags every third cycle as servoing and spins in those.

    The servo figures are those cycles' own; the tag is taken once per cycle and reset.
    """
    stats = LoopStats()

    def body(cycle: int, deadline_ns: int) -> None:
        if cycle % 3 == 0:
            stats.tag = 1
            _spin(800_000)

    stop = threading.Event()
    threading.Timer(0.9, stop.set).start()
    run_periodic(0.003, body, stop.is_set, stats)
    s = loop_summary(stats)
    assert len(stats.tags) == stats.cycles
    assert set(stats.tags) == {-1, 1} and stats.tag == -1
    assert s["servo_cycles"] == stats.tags[100:].count(1) > 0
    assert s["compute_servo_us_p50"] >= 750 > s["compute_us_p50"]


def test_helper_threads_are_lifted_below_the_loop():
    """In a child process: another thread ends under SCHED_FIFO, the caller keeps its policy.

    Without the right to, nothing is lifted and nothing raises.
    """
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import logging, os, threading, time\n"
        "from services.rtloop import lift_helper_threads\n"
        "ev = threading.Event(); tid = []\n"
        "def idle():\n"
        "    tid.append(threading.get_native_id()); ev.wait()\n"
        "t = threading.Thread(target=idle); t.start()\n"
        "while not tid: time.sleep(0.01)\n"
        "n = lift_helper_threads(logging.getLogger('t'), priority=10)\n"
        "pol = os.sched_getscheduler(tid[0])\n"
        "me = os.sched_getscheduler(0)\n"
        "ev.set(); t.join()\n"
        "print(n, pol == os.SCHED_FIFO, me == os.SCHED_FIFO)\n")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=root, env={**os.environ, "PYTHONPATH": str(root)}, timeout=60)
    assert out.returncode == 0, out.stderr
    n, lifted, me_fifo = out.stdout.split()
    assert me_fifo == "False"  # the caller (the loop) is not touched
    if int(n) > 0:  # allowed here (root, or CAP_SYS_NICE): the idle thread is lifted
        assert lifted == "True"
    else:  # not allowed: refused quietly
        assert lifted == "False"


def test_the_parts_a_body_marks_are_summarised_per_cycle():
    """Parts marked in a cycle are kept one entry per cycle (0 where a part did not run).

    "a" runs every cycle (2 us), "b" only in the tagged cycles (5 us, marked twice): the
    summary gives each over every cycle and over the servo cycles, exactly.
    """
    stats = LoopStats()

    def body(cycle: int, deadline_ns: int) -> None:
        stats.mark("a", 2_000)
        if cycle % 2 == 1:
            stats.tag = 1
            stats.mark("b", 2_000)
            stats.mark("b", 3_000)

    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()
    run_periodic(0.002, body, stop.is_set, stats)
    s = loop_summary(stats)
    assert all(len(v) == stats.cycles for v in stats.parts.values())
    assert stats.parts["b"][:2] == [0, 5_000]
    assert s["part_a_us_p50"] == s["part_servo_a_us_p99"] == 2.0
    assert s["part_servo_b_us_p50"] == s["part_servo_b_us_p99"] == 5.0
    assert s["part_b_us_p99"] == 5.0
    # the latest start over the whole run, and when (Unix time: to find it in other logs)
    assert s["worst_late_us"] >= s["period_err_us_max"] >= 0.0
    assert abs(s["worst_late_at"] - time.time()) < 60.0
