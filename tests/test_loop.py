"""The fixed-rate scheduler: tick counting, overrun accounting, skip-ahead and the fault trip.

Accounting tests run on simulated time (rt.clock.SimulatedClock), so a loaded machine cannot
change what they see; one test runs on the wall clock to check the real waiting policy.
"""

import itertools
import os
import sys
import threading
import time

import pytest

from stewart_rt.rt import clock as clock_module
from stewart_rt.rt import spin as spin_module
from stewart_rt.rt.clock import AWAKE_REST_SHARE, SimulatedClock, WallClock
from stewart_rt.rt.loop import FixedRateLoop, TimingWindow, request_realtime


def test_wall_clock_runs_the_requested_number_of_ticks_never_before_their_deadlines():
    loop = FixedRateLoop(500.0, realtime=False)
    starts = []
    res = loop.run(lambda info: starts.append((info.start_ns, info.deadline_ns)), threading.Event(), max_ticks=100)
    assert res.ticks == 100 and len(starts) == 100
    # the waiting policy never starts a tick early, and deadlines sit on the absolute 2 ms grid
    assert all(start >= deadline for start, deadline in starts)
    first = starts[0][1]
    assert all((deadline - first) % loop.period_ns == 0 for _, deadline in starts)


def test_overruns_are_counted_and_the_schedule_skips_ahead():
    clock = SimulatedClock()
    loop = FixedRateLoop(1000.0, realtime=False, overrun_fault_count=1000, clock=clock)
    deadlines = []

    def slow(info):
        deadlines.append(info.deadline_ns)
        if info.tick == 5:
            clock.advance(0.0105)  # 10.5 periods of compute

    res = loop.run(slow, threading.Event(), max_ticks=20)
    assert res.missed_deadlines == 10
    # every tick has its own deadline (no burst of catch-up ticks), on the 1 ms grid
    steps = [(b - a) / loop.period_ns for a, b in itertools.pairwise(deadlines)]
    assert all(step >= 1 and step == int(step) for step in steps)
    # the deadlines skipped after the overrun are exactly the ones counted as missed
    assert sum(step - 1 for step in steps) == res.missed_deadlines
    assert steps[5] == 11


def test_an_overrun_on_the_final_tick_is_counted():
    clock = SimulatedClock()
    loop = FixedRateLoop(1000.0, realtime=False, clock=clock)
    res = loop.run(lambda info: clock.advance(0.0035) if info.tick == 9 else None, threading.Event(), max_ticks=10)
    assert res.ticks == 10 and res.missed_deadlines == 3


def test_lateness_and_compute_are_measured_on_the_loop_clock():
    clock = SimulatedClock()
    loop = FixedRateLoop(500.0, realtime=False, clock=clock)
    res = loop.run(lambda info: clock.advance(0.0004), threading.Event(), max_ticks=50)
    stats = res.timing.stats()
    assert stats["compute_p50_us"] == 400.0 and stats["lateness_max_us"] == 0.0
    assert res.missed_deadlines == 0


def test_a_run_of_overruns_trips_the_fault_once():
    clock = SimulatedClock()
    loop = FixedRateLoop(1000.0, realtime=False, overrun_fault_count=3, clock=clock)
    faults = []
    res = loop.run(lambda info: clock.advance(0.0025), threading.Event(), max_ticks=10, on_overrun_fault=faults.append)
    assert faults == [3] and res.overrun_fault


def test_stop_event_ends_the_loop():
    loop = FixedRateLoop(1000.0, realtime=False, clock=SimulatedClock())
    stop = threading.Event()

    def tick(info):
        if info.tick == 7:
            stop.set()

    assert loop.run(tick, stop).ticks == 8


def test_wall_clock_waits_until_the_deadline():
    clock = WallClock(spin_margin_s=0.0005)
    deadline = clock.monotonic_ns() + 2_000_000
    clock.wait_until(deadline)
    assert clock.monotonic_ns() >= deadline


@pytest.mark.parametrize("wait", ["sleep", "spin", "spin in Python"])
def test_each_waiting_policy_sleeps_what_it_says_and_ends_at_the_deadline(monkeypatch, wait):
    # What the policies differ in is how they spend the wait, so that is what is counted:
    # "spin" sleeps only its rest (a tenth of the period), then spins with the GIL let go
    # (rt.spin) until the GIL-holding spin of the last margin; where rt.spin cannot load, it
    # yields the CPU, and with it the GIL, at every turn of a Python loop instead.
    slept, yields, spins, woke, buffers = [], [0], [], [], set()
    real_yield, real_spin = os.sched_yield, spin_module.spin_until_without_gil

    def counting_yield():
        yields[0] += 1
        real_yield()

    def counting_spin(deadline_ns, timespec):
        spins.append(deadline_ns)
        buffers.add(id(timespec))
        return real_spin(deadline_ns, timespec)

    monkeypatch.setattr(clock_module.time, "sleep", slept.append)  # counted, not slept: the wait spins instead
    monkeypatch.setattr(os, "sched_yield", counting_yield)
    monkeypatch.setattr(spin_module, "spin_until_without_gil", counting_spin)
    if wait == "spin in Python":
        monkeypatch.setattr(spin_module, "AVAILABLE", False)
    clock = WallClock.for_loop(100.0, 0.0002, awake=wait != "sleep")
    deadline = clock.monotonic_ns() + 10_000_000
    clock.wait_until(deadline, lambda: woke.append(clock.monotonic_ns()))
    assert clock.monotonic_ns() >= deadline and len(woke) == 1
    assert len(slept) == 1
    if wait == "sleep":
        assert slept[0] > 0.009 and yields[0] == 0 and spins == []
    else:
        assert slept[0] == pytest.approx(AWAKE_REST_SHARE / 100.0)
        assert woke[0] >= deadline - 200_000  # awake until the margin
        if wait == "spin":
            clock.wait_until(clock.monotonic_ns() + 1_000_000)  # a second wait
            assert spins[0] == deadline - 200_000 and len(spins) == 2 and yields[0] == 0
            assert len(buffers) == 1  # the clock's buffer, made once: the loop's wait allocates nothing
        else:
            assert spins == [] and yields[0] > 0


def test_the_spin_without_the_gil_ends_at_its_deadline_and_lets_a_helper_run_throughout():
    """rt.spin reads the clock time.monotonic_ns reads, and never asks for the GIL while it
    spins: a helper thread doing pure Python work, which never lets go by itself, keeps running.
    Counted, not timed."""
    assert spin_module.AVAILABLE  # Linux: libc's clock_gettime
    progress, stop = [0], threading.Event()

    def busy_helper():
        while not stop.is_set():
            progress[0] += 1

    th = threading.Thread(target=busy_helper, daemon=True)
    th.start()
    try:
        while progress[0] == 0:
            time.sleep(1e-3)
        before = progress[0]
        deadline = time.monotonic_ns() + 100_000_000
        turns = spin_module.spin_until_without_gil(deadline)
        after = progress[0]
        assert time.monotonic_ns() >= deadline and turns > 0
    finally:
        stop.set()
        th.join(5)
    assert after - before > 1000, after - before
    assert spin_module.spin_until_without_gil(0) == 0  # a deadline that has passed returns at once


def test_an_awake_wait_lets_go_of_the_gil_at_every_turn_and_the_final_spin_does_not():
    """With a 1 s switch interval, a helper that wants the GIL gets it during a 0.2 s wait only if
    the waiting thread lets go by itself: the awake wait does (rt.spin), a GIL-holding spin of
    the same length does not. Counted, not timed."""
    progress, stop = [0], threading.Event()

    def helper():
        while not stop.is_set():
            progress[0] += 1
            time.sleep(1e-4)  # each turn wants the GIL again

    def helper_turns_during(clock):
        before = progress[0]
        clock.wait_until(clock.monotonic_ns() + 200_000_000)
        return progress[0] - before

    old = sys.getswitchinterval()
    th = threading.Thread(target=helper, daemon=True)
    sys.setswitchinterval(1.0)
    try:
        th.start()
        while progress[0] == 0:
            time.sleep(1e-3)
        awake = helper_turns_during(WallClock(spin_margin_s=0.0, awake_rest_s=1e-6))
        holding = helper_turns_during(WallClock(spin_margin_s=0.2))  # the whole wait is the final spin
    finally:
        stop.set()
        th.join(5)
        sys.setswitchinterval(old)
    assert awake > 10 and holding <= 1, (awake, holding)


def test_timing_window_statistics():
    w = TimingWindow(size=100)
    for k in range(200):
        w.add(float(k), 2.0 * k)
    s = w.stats()
    assert s["lateness_max_us"] == 199.0 and 148 < s["lateness_p50_us"] < 151
    assert s["compute_p99_us"] > s["compute_p50_us"]


def test_realtime_request_says_what_it_got():
    def probe():
        out.append(request_realtime(10, lock_memory=False))

    out = []
    th = threading.Thread(target=probe)
    th.start()
    th.join()
    assert out[0].startswith(("SCHED_FIFO", "SCHED_OTHER"))


def test_the_gil_switch_interval_is_short_while_the_loop_sleeps_and_long_through_its_tick():
    """Helpers that ask for the GIL during a tick wait for the loop's next sleep (docs/architecture.md):
    the wait starts with the short interval, the wake-up (before the spin) sets the long one, and
    the previous interval is back after the run."""
    seen_at_wait, seen_at_wake = [], []

    class RecordingClock(WallClock):
        def wait_until(self, deadline_ns, on_wake=None):
            seen_at_wait.append(sys.getswitchinterval())

            def woke():
                on_wake()
                seen_at_wake.append(sys.getswitchinterval())

            super().wait_until(deadline_ns, woke)

    before = sys.getswitchinterval()
    loop = FixedRateLoop(500.0, realtime=False, clock=RecordingClock())
    in_tick = []
    loop.run(lambda info: in_tick.append(sys.getswitchinterval()), threading.Event(), max_ticks=20)
    # CPython keeps the interval in whole µs
    assert {round(x, 6) for x in seen_at_wait} == {FixedRateLoop.WAKE_SWITCH_S}
    assert {round(x, 6) for x in seen_at_wake + in_tick} == {FixedRateLoop.TICK_SWITCH_S}
    assert len(in_tick) == 20 and round(sys.getswitchinterval(), 6) == round(before, 6)
