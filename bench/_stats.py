"""Timing helpers shared by the benchmarks: medians and tails in µs, never asserted in tests."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np


def time_calls(fn: Callable[[], object], n: int, warmup: int = 200, gap_s: float = 0.0) -> np.ndarray:
    """Per-call wall times in µs over n calls (after a warm-up). With ``gap_s`` each call follows a
    sleep of that long (untimed), as an input's call does: on this VM, a call after a few ms asleep
    costs several times the same call back to back (cold caches, docs/performance.md)."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        if gap_s:
            time.sleep(gap_s)
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out / 1e3


def summary(samples_us: np.ndarray) -> dict[str, float]:
    return {
        "median_us": float(np.median(samples_us)),
        "p99_us": float(np.percentile(samples_us, 99)),
        "max_us": float(np.max(samples_us)),
    }


def row(name: str, s: dict[str, float], base: dict[str, float] | None = None) -> str:
    ratio = f"  ×{base['median_us'] / s['median_us']:.1f} vs baseline" if base else ""
    return f"{name:<34} median {s['median_us']:9.2f} µs   p99 {s['p99_us']:9.2f} µs{ratio}"


def alternating_runs_parser(doc: str, seconds: float, rounds: int, rate_hz: float) -> argparse.ArgumentParser:
    """The options of a bench that alternates two variants of the daemon over rounds of fresh runs
    (bench_pinning, bench_wait): ``--seconds`` a run, ``--rounds``, the loop's ``--cpu`` and ``--rate``, ``--json``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=seconds)
    ap.add_argument("--rounds", type=int, default=rounds)
    ap.add_argument("--cpu", type=int, default=1)
    ap.add_argument("--rate", type=float, default=rate_hz)
    ap.add_argument("--json", action="store_true")
    return ap
