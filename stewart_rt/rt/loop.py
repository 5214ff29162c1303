"""The fixed-rate scheduler: absolute monotonic deadlines, sleep then spin, overrun policy.

After ros2_control's controller manager: each tick runs the caller's read → update → write with
the measured period; late ticks are counted, the schedule skips ahead instead of bursting, and
a run of overruns trips a fault. SCHED_FIFO and locked memory are requested when permitted
(docs/architecture.md: plain sleeps spike 1.5–4.5 ms; FIFO + sleep-then-spin holds 1 kHz within ≈80 µs).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import os
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from stewart_rt.rt.clock import LoopClock, WallClock

MCL_CURRENT, MCL_FUTURE = 1, 2


def request_realtime(priority: int = 80, lock_memory: bool = True) -> str:
    """Ask for SCHED_FIFO and mlockall; return a sentence saying what we got."""
    got = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        got.append(f"SCHED_FIFO priority {priority}")
    except (PermissionError, OSError, AttributeError) as exc:
        got.append(f"SCHED_OTHER (SCHED_FIFO refused: {exc.__class__.__name__})")
    if lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                got.append("memory locked")
            else:
                got.append(f"memory not locked (errno {ctypes.get_errno()})")
        except OSError:
            got.append("memory not locked (no libc)")
    return ", ".join(got)


def promote_other_threads(priority: int = 1) -> int:
    """Put this process's other Python threads under SCHED_FIFO at a low priority.

    Why: the loop shares the GIL with the threads that publish and log. An ordinary-priority
    thread that is preempted by another process while holding the GIL would stall the
    real-time loop for a whole time slice (priority inversion through the GIL). Threads that
    only wake to move a few messages are safe at FIFO priority 1.

    Only Python's threads: native threads (Zenoh's runtime) do most of their work without the
    GIL, and under a flood of messages they would run flat out at real-time priority, ahead of
    every ordinary process. Returns how many were promoted.
    """
    me = threading.get_native_id()
    done = 0
    for thread in threading.enumerate():
        tid = thread.native_id
        if tid is None or tid == me:
            continue
        with contextlib.suppress(PermissionError, OSError, AttributeError):
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            done += 1
    return done


def _thread_ids(pid: int) -> list[int]:
    try:
        return [int(tid) for tid in os.listdir(f"/proc/{pid}/task")]
    except OSError:  # gone, or no /proc
        return []


def _child_pids(parent: int) -> list[int]:
    """Direct children of ``parent``, from /proc/<pid>/stat (kernels without the ``children`` file)."""
    found: list[int] = []
    try:
        entries = os.listdir("/proc")
    except OSError:  # no /proc
        return found
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as f:
                stat = f.read()
        except OSError:
            continue
        # the fields after the command name, which may hold spaces and parentheses
        fields = stat[stat.rfind(b")") + 2 :].split()
        if len(fields) > 1 and int(fields[1]) == parent:
            found.append(int(entry))
    return found


def reserve_cpu_for_loop(cpu: int) -> str:
    """Pin the calling thread (the loop) to ``cpu`` and move everything else of the daemon off it:
    this process's other threads (Python helpers, Zenoh's runtime) and its children's (the log
    and Rerun workers). Returns a sentence saying what moved.

    Why: on a shared core, whatever runs while the loop sleeps evicts the loop's caches, and a
    tick after that costs several times a warm one (docs/performance.md, "Cold caches"). Threads
    created later inherit their creator's CPUs: a helper started from the loop thread shares its
    CPU, so the daemon reserves after its helpers start. With no other CPU allowed the others stay
    where they are.
    """
    allowed = os.sched_getaffinity(0)
    others = allowed - {cpu}
    me = threading.get_native_id()
    moved = 0
    if others:
        tids = [t for t in _thread_ids(os.getpid()) if t != me]
        for child in _child_pids(os.getpid()):
            tids += _thread_ids(child)
        for tid in tids:
            with contextlib.suppress(OSError):  # a thread that ended meanwhile
                os.sched_setaffinity(tid, others)
                moved += 1
    os.sched_setaffinity(0, {cpu})
    where = ", ".join(map(str, sorted(others)))
    return f"loop pinned to CPU {cpu}, {moved} other threads on CPU {where}" if others else f"loop pinned to CPU {cpu}"


def drop_realtime() -> None:
    """Return the calling thread to SCHED_OTHER (used by helper threads and at shutdown)."""
    with contextlib.suppress(PermissionError, OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


class TimingWindow:
    """Lateness, compute and driver-I/O time of the last N ticks (about a minute at 1 kHz), for
    p50/p99/max without allocation per tick."""

    def __init__(self, size: int = 65536):
        self.lateness_us = np.zeros(size)
        self.compute_us = np.zeros(size)
        self.io_us = np.zeros(size)
        self.n = 0
        self.size = size
        self.max_lateness_us = 0.0
        self.max_compute_us = 0.0

    def add(self, lateness_us: float, compute_us: float, io_us: float = 0.0) -> None:
        i = self.n % self.size
        self.lateness_us[i] = lateness_us
        self.compute_us[i] = compute_us
        self.io_us[i] = io_us
        self.n += 1
        if lateness_us > self.max_lateness_us:
            self.max_lateness_us = lateness_us
        if compute_us > self.max_compute_us:
            self.max_compute_us = compute_us

    def stats(self) -> dict[str, float]:
        k = min(self.n, self.size)
        if k == 0:
            out = {f"{a}_{b}_us": 0.0 for a in ("lateness", "compute") for b in ("p50", "p99", "max")}
            return {**out, "control_p50_us": 0.0, "control_p99_us": 0.0}
        lat, comp = self.lateness_us[:k], self.compute_us[:k]
        p_lat = np.percentile(lat, [50, 99])
        p_comp = np.percentile(comp, [50, 99])
        return {
            "control_p50_us": float(np.percentile(comp - self.io_us[:k], 50)),
            "control_p99_us": float(np.percentile(comp - self.io_us[:k], 99)),
            "lateness_p50_us": float(p_lat[0]),
            "lateness_p99_us": float(p_lat[1]),
            "lateness_max_us": float(self.max_lateness_us),
            "compute_p50_us": float(p_comp[0]),
            "compute_p99_us": float(p_comp[1]),
            "compute_max_us": float(self.max_compute_us),
        }


@dataclass
class TickInfo:
    """What the scheduler tells each tick."""

    tick: int
    deadline_ns: int  # monotonic
    start_ns: int  # monotonic, when the tick actually started
    period_s: float  # measured since the previous tick's start
    lateness_us: float
    missed_deadlines: int


@dataclass
class LoopResult:
    ticks: int = 0
    missed_deadlines: int = 0
    overrun_fault: bool = False
    realtime: str = ""
    timing: TimingWindow = field(default_factory=TimingWindow)


class FixedRateLoop:
    """Runs ``tick(info)`` at ``rate_hz`` until ``stop`` is set or ``max_ticks`` ran.

    ``clock`` is the waiting policy (:mod:`stewart_rt.rt.clock`): the wall clock by default,
    or simulated time for tests and faster-than-real-time runs. ``tick`` may return the µs it
    spent in driver I/O, so the stats can separate the control computation from the link (or, on
    the sim backend, the simulated physics); its compute time is measured here.
    ``on_overrun_fault`` is called once when ``overrun_fault_count`` consecutive ticks overran.
    """

    #: GIL switch intervals (see ``run``): while the loop sleeps, and from its wake-up to the end of its tick.
    WAKE_SWITCH_S = 1e-4
    TICK_SWITCH_S = 2e-3

    def __init__(
        self,
        rate_hz: float,
        *,
        spin_margin_s: float = 0.0002,
        overrun_fault_count: int = 25,
        realtime: bool = True,
        fifo_priority: int = 80,
        clock: LoopClock | None = None,
    ):
        if not rate_hz > 0:
            raise ValueError("rate_hz: must be positive")
        self.rate_hz = float(rate_hz)
        self.period_ns = round(1e9 / rate_hz)
        self.clock: LoopClock = WallClock(spin_margin_s) if clock is None else clock
        self.overrun_fault_count = overrun_fault_count
        self.realtime = realtime
        self.fifo_priority = fifo_priority
        self.result = LoopResult()

    def run(
        self,
        tick: Callable[[TickInfo], float | None],
        stop: threading.Event,
        max_ticks: int | None = None,
        on_overrun_fault: Callable[[int], None] | None = None,
    ) -> LoopResult:
        res = self.result
        res.realtime = request_realtime(self.fifo_priority) if self.realtime else "SCHED_OTHER (not requested)"
        if self.realtime and res.realtime.startswith("SCHED_FIFO"):
            n = promote_other_threads(1)
            res.realtime += f", {n} helper threads at FIFO 1"
        # The GIL's switch interval is how long a thread that wants the GIL waits before forcing its
        # holder to let go, and CPython reads it when the wait starts. Short while the loop sleeps,
        # so a helper holding the GIL when the loop wakes gives it back within WAKE_SWITCH_S; long
        # from the wake-up to the end of the tick, so helpers that ask meanwhile wait for the loop's
        # next sleep instead of cutting into its spin and compute.
        old_switch = sys.getswitchinterval()
        setswitch, wake_switch = sys.setswitchinterval, self.WAKE_SWITCH_S
        on_wake = functools.partial(setswitch, self.TICK_SWITCH_S)
        clock = self.clock.monotonic_ns
        wait_until = self.clock.wait_until
        period = self.period_ns
        start = clock()
        k = 0
        prev_start = start - period
        consecutive = 0
        try:
            while not stop.is_set() and (max_ticks is None or res.ticks < max_ticks):
                deadline = start + k * period
                setswitch(wake_switch)
                wait_until(deadline, on_wake)
                t0 = clock()
                lateness_us = (t0 - deadline) / 1e3
                info = TickInfo(res.ticks, deadline, t0, (t0 - prev_start) * 1e-9, lateness_us, res.missed_deadlines)
                prev_start = t0
                io_us = tick(info)
                t1 = clock()
                res.timing.add(lateness_us, (t1 - t0) / 1e3, io_us or 0.0)
                res.ticks += 1
                next_deadline = deadline + period
                if t1 > next_deadline:
                    # Overrun: count the deadlines we missed and skip ahead rather than burst.
                    skipped = (t1 - deadline) // period
                    res.missed_deadlines += int(skipped)
                    k += int(skipped) + 1
                    consecutive += 1
                    if consecutive == self.overrun_fault_count and on_overrun_fault is not None:
                        res.overrun_fault = True
                        on_overrun_fault(consecutive)
                else:
                    k += 1
                    consecutive = 0
        finally:
            sys.setswitchinterval(old_switch)
            if self.realtime:
                drop_realtime()
        return res
