"""How the loop tells time and waits: one policy, chosen once (after ros2_control's node).

- :class:`WallClock`: the machine's monotonic and wall clocks; waits by sleeping until a margin
  before the deadline, then spinning (plain sleeps wake 0.3–4.5 ms late on this machine; the
  spin takes the last ``spin_margin_s``, docs/architecture.md).
- :class:`SimulatedClock`: time that moves only when the loop waits or a tick says it spent
  time (:meth:`SimulatedClock.advance`). Loop and daemon tests run on it, so what they check
  does not depend on how loaded the machine is.

Both give monotonic ns (deadlines) and wall ns since the epoch (stamps at the edges).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol


class LoopClock(Protocol):
    """What the loop and the daemon need of time."""

    def monotonic_ns(self) -> int: ...

    def wall_ns(self) -> int: ...

    def wait_until(self, deadline_ns: int, on_wake: Callable[[], object] | None = None) -> None:
        """Return at (or just after) monotonic ``deadline_ns``; at once if it has passed.
        ``on_wake`` runs once the waiting that lets go of the GIL is over (before any spin)."""
        ...


class WallClock:
    """Real time: sleep until ``spin_margin_s`` before the deadline, then spin."""

    def __init__(self, spin_margin_s: float = 0.0002):
        self.spin_margin_ns = int(spin_margin_s * 1e9)

    monotonic_ns = staticmethod(time.monotonic_ns)
    wall_ns = staticmethod(time.time_ns)

    def wait_until(self, deadline_ns: int, on_wake: Callable[[], object] | None = None) -> None:
        remaining = deadline_ns - time.monotonic_ns() - self.spin_margin_ns
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        if on_wake is not None:
            on_wake()
        while time.monotonic_ns() < deadline_ns:
            pass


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

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass (a tick's compute, a slow board, a stall)."""
        self._now_ns += int(seconds * 1e9)
