"""How the loop tells time and waits: one policy, chosen once (after ros2_control's node).

- :class:`WallClock`: the machine's monotonic and wall clocks; waits by sleeping until a margin
  before the deadline, then spinning (plain sleeps wake 0.3–4.5 ms late on this machine; the
  spin takes the last ``spin_margin_s``, docs/architecture.md). Or, on a CPU of its own, it
  stays awake: a short rest, then a spin without the GIL (``awake_rest_s``).
- :class:`SimulatedClock`: time that moves only when the loop waits or a tick says it spent
  time (:meth:`SimulatedClock.advance`). Loop and daemon tests run on it, so what they check
  does not depend on how loaded the machine is.

Both give monotonic ns (deadlines) and wall ns since the epoch (stamps at the edges).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Protocol

from stewart_rt.rt import spin


class LoopClock(Protocol):
    """What the loop and the daemon need of time."""

    def monotonic_ns(self) -> int: ...

    def wall_ns(self) -> int: ...

    def wait_until(self, deadline_ns: int, on_wake: Callable[[], object] | None = None) -> None:
        """Return at (or just after) monotonic ``deadline_ns``; at once if it has passed.
        ``on_wake`` runs once the waiting that lets go of the GIL is over (before any spin)."""
        ...

    def warm_up(self) -> None:
        """Load whatever the wait compiles, before the first deadline."""
        ...


#: Share of the period a staying-awake loop still sleeps, at the start of each wait. The kernel
#: throttles SCHED_FIFO work past 95 % of each second (``kernel.sched_rt_runtime_us``): a FIFO
#: loop that never sleeps loses 50 ms a second (about 700 of 15 000 ticks at 1 kHz, measured).
AWAKE_REST_SHARE = 0.1


class WallClock:
    """Real time: sleep until ``spin_margin_s`` before the deadline, then spin holding the GIL.

    With ``awake_rest_s`` (a loop on a CPU of its own) it sleeps only that long after the tick,
    then spins with the GIL let go (:mod:`stewart_rt.rt.spin`; a ``sched_yield`` loop where that
    cannot load) until the margin. A late wake-up from that short sleep lands early in the period,
    where the spin absorbs it, not at the deadline: the daemon's lateness p99 and missed deadlines
    fell about ×0.35 on the 2-core VM (docs/architecture.md)."""

    def __init__(self, spin_margin_s: float = 0.0002, awake_rest_s: float | None = None):
        self.spin_margin_ns = int(spin_margin_s * 1e9)
        self.awake_rest_ns = None if awake_rest_s is None else int(awake_rest_s * 1e9)
        self._timespec = spin.new_timespec()  # the GIL-free spin's clock buffer, made once

    monotonic_ns = staticmethod(time.monotonic_ns)
    wall_ns = staticmethod(time.time_ns)

    def wait_until(self, deadline_ns: int, on_wake: Callable[[], object] | None = None) -> None:
        mono = time.monotonic_ns
        hold_gil_from = deadline_ns - self.spin_margin_ns
        if self.awake_rest_ns is None:
            remaining = hold_gil_from - mono()
            if remaining > 0:
                time.sleep(remaining * 1e-9)
        else:
            if hold_gil_from - mono() > self.awake_rest_ns:
                time.sleep(self.awake_rest_ns * 1e-9)
            self._spin_awake(hold_gil_from)
        if on_wake is not None:
            on_wake()
        while mono() < deadline_ns:
            pass

    def _spin_awake(self, until_ns: int) -> None:
        if spin.AVAILABLE:
            spin.spin_until_without_gil(until_ns, self._timespec)  # the helpers keep the GIL, as while asleep
            return
        mono, yield_cpu = time.monotonic_ns, os.sched_yield  # a system call: CPython lets go of the GIL around it
        while mono() < until_ns:
            yield_cpu()

    def warm_up(self) -> None:
        if self.awake_rest_ns is not None:
            self._spin_awake(0)  # numba loads its cache at the first call

    @classmethod
    def for_loop(cls, rate_hz: float, spin_margin_s: float, awake: bool) -> WallClock:
        """The clock a loop at ``rate_hz`` waits on; ``awake``: it rests AWAKE_REST_SHARE of each period, then spins."""
        return cls(spin_margin_s, AWAKE_REST_SHARE / rate_hz if awake else None)


class SimulatedClock:
    """Simulated time. Waiting jumps to the deadline; :meth:`advance` models time a tick spends,
    so a run of ``n`` ticks at any rate takes no wall time and its timing statistics are exact."""

    def __init__(self, start_wall_ns: int = 1_765_000_000_000_000_000):
        self._now_ns = 0
        self._wall0_ns = start_wall_ns

    def monotonic_ns(self) -> int:
        return self._now_ns

    def wall_ns(self) -> int:
        return self._wall0_ns + self._now_ns

    def wait_until(self, deadline_ns: int, on_wake: Callable[[], object] | None = None) -> None:
        if deadline_ns > self._now_ns:
            self._now_ns = deadline_ns
        if on_wake is not None:
            on_wake()

    def warm_up(self) -> None:
        pass  # nothing compiled: waiting only moves the time

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass (a tick's compute, a slow board, a stall)."""
        self._now_ns += int(seconds * 1e9)
