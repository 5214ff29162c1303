"""A busy wait that does not hold the GIL: the awake loop's wait between ticks (docs/architecture.md).

A Python spin takes the GIL back after every ``sched_yield``, and a thread that wants the GIL
back forces its holder out after the switch interval (0.1 ms while the loop waits). So a loop
spinning in Python cut every helper's work into 0.1 ms slices with a wake-up between them: the
bus intake took a setpoint 0.3–0.5 ms later at the median than with the loop asleep. This numba
function runs with the GIL let go (``nogil=True``) until the deadline, reading the same clock as
``time.monotonic_ns`` and yielding the CPU at each turn, so the helpers have the whole window,
as while the loop sleeps, and the loop's CPU stays awake.

Linux only (libc's ``clock_gettime``); :data:`AVAILABLE` says whether it can run.
"""

from __future__ import annotations

import ctypes
import sys

import numpy as np
from numba import njit, types

_CLOCK_MONOTONIC = 1  # <linux/time.h>: the clock time.monotonic_ns reads


def _libc_has(*names: str) -> bool:
    # The process's own symbols, which hold libc's on Linux (ctypes.util.find_library would run
    # ldconfig in a subprocess at import).
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return False
    return all(hasattr(libc, name) for name in names)


#: Whether :func:`spin_until_without_gil` can run here (Linux, with libc's clock_gettime).
AVAILABLE = sys.platform.startswith("linux") and _libc_has("clock_gettime", "sched_yield")

# Named, not bound to an address (as ctypes functions are), so numba can cache the kernel.
_clock_gettime = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.voidptr))
_sched_yield = types.ExternalFunction("sched_yield", types.int32())


@njit(nogil=True, cache=True)
def _spin_until(deadline_ns, timespec):  # pragma: no cover - compiled
    # timespec: struct timespec of 64-bit Linux, two int64 (seconds, nanoseconds)
    turns = 0
    while True:
        _clock_gettime(_CLOCK_MONOTONIC, timespec.ctypes)
        if timespec[0] * 1_000_000_000 + timespec[1] >= deadline_ns:
            return turns
        _sched_yield()
        turns += 1


def new_timespec() -> np.ndarray:
    """The buffer :func:`spin_until_without_gil` reads the clock into: one per spinning thread,
    made once, so the loop's wait allocates nothing."""
    return np.zeros(2, dtype=np.int64)


def spin_until_without_gil(deadline_ns: int, timespec: np.ndarray | None = None) -> int:
    """Spin, with the GIL let go, until monotonic ``deadline_ns``; returns the turns it yielded.

    ``timespec`` is the caller's :func:`new_timespec` (a new one when omitted). The GIL is taken
    back on return, waiting for a helper that holds it at most the switch interval, as after a
    sleep. Raises RuntimeError where :data:`AVAILABLE` is false.
    """
    if not AVAILABLE:
        raise RuntimeError("spin_until_without_gil: libc's clock_gettime is not available here")
    return int(_spin_until(deadline_ns, new_timespec() if timespec is None else timespec))
