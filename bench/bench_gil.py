"""The loop's GIL switch-interval policy against helper threads that want the GIL (issue 16).

The daemon shares the GIL with its helper threads (the bus's intake and publisher threads, the
log forwarder). CPython lets a thread that waits for the GIL force its holder to let go after
the switch interval. ``FixedRateLoop`` keeps it short (``WAKE_SWITCH_S``) while the loop sleeps,
so the loop gets the GIL back soon after it wakes, and long (``TICK_SWITCH_S``) from the wake-up
to the end of the tick, so helpers that ask meanwhile wait for the loop's next sleep.

In one process, alternating rounds: the loop at 500 Hz with a tick of fixed Python work (about
0.3 ms), and helper threads that wake at random (0.2–1.5 ms apart) to do about 0.1 ms of Python
work each, like intake threads decoding a flood. Policies:

* ``wake-short/tick-long``: the loop's policy;
* ``single 0.1 ms``: the interval the loop used before, all the time (the baseline).

Reported per policy: the tick's compute (its wall time: the fixed work plus any time a helper
took the GIL from it) p50/p99/max, lateness p99, missed deadlines per 10^4 ticks, and the
helpers' work done. Figures are printed, never asserted.

Run: python bench/bench_gil.py [--rounds 4] [--seconds 5] [--helpers 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from stewart_rt.rt.loop import FixedRateLoop

RATE = 500.0


def python_work(n: int) -> float:
    acc = 0.0
    for i in range(n):
        acc += i * 0.5
    return acc


def calibrate(target_s: float) -> int:
    """Iterations of python_work that take ``target_s`` alone on this machine."""
    n = 1000
    while True:
        t0 = time.perf_counter()
        python_work(n)
        dt = time.perf_counter() - t0
        if dt > 0.002:
            return max(1, int(n * target_s / dt))
        n *= 2


def run_round(policy: str, seconds: float, helpers: int, tick_n: int, helper_n: int) -> dict:
    loop = FixedRateLoop(RATE, realtime=True)
    if policy == "single":
        loop.TICK_SWITCH_S = loop.WAKE_SWITCH_S  # the instance's own: the class keeps the policy
    stop = threading.Event()
    done = [0] * helpers

    def helper(k: int) -> None:
        rng = random.Random(k)
        while not stop.is_set():
            time.sleep(rng.uniform(0.0002, 0.0015))
            python_work(helper_n)
            done[k] += 1

    threads = [threading.Thread(target=helper, args=(k,), daemon=True) for k in range(helpers)]
    for t in threads:
        t.start()
    ticks = int(seconds * RATE)
    res = loop.run(lambda info: python_work(tick_n), threading.Event(), max_ticks=ticks)
    stop.set()
    for t in threads:
        t.join()
    n = min(res.timing.n, res.timing.size)
    comp, lat = res.timing.compute_us[:n], res.timing.lateness_us[:n]
    return {
        "compute_us": comp.copy(),
        "lateness_us": lat.copy(),
        "missed": res.missed_deadlines,
        "ticks": res.ticks,
        "helper_work": sum(done),
        "scheduler": res.realtime,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--helpers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    tick_n, helper_n = calibrate(0.0003), calibrate(0.0001)
    policies = {"tick": "wake-short/tick-long", "single": "single 0.1 ms"}
    runs: dict[str, list[dict]] = {k: [] for k in policies}
    for _ in range(args.rounds):
        for key in policies:
            runs[key].append(run_round(key, args.seconds, args.helpers, tick_n, helper_n))
    out = {}
    for key, name in policies.items():
        comp = np.concatenate([r["compute_us"] for r in runs[key]])
        lat = np.concatenate([r["lateness_us"] for r in runs[key]])
        ticks = sum(r["ticks"] for r in runs[key])
        out[key] = {
            "policy": name,
            "compute_p50_us": float(np.median(comp)),
            "compute_p99_us": float(np.percentile(comp, 99)),
            "compute_max_us": float(np.max(comp)),
            "lateness_p99_us": float(np.percentile(lat, 99)),
            "missed_per_10k_ticks": 1e4 * sum(r["missed"] for r in runs[key]) / ticks,
            "helper_work_per_s": sum(r["helper_work"] for r in runs[key]) / (args.rounds * args.seconds),
            "ticks": ticks,
        }
    print(f"{args.rounds} rounds of {args.seconds:.0f} s each at {RATE:.0f} Hz, {args.helpers} helper threads; "
          f"scheduler: {runs['tick'][0]['scheduler']}")  # fmt: skip
    for key in policies:
        r = out[key]
        print(
            f"{r['policy']:<22} compute p50 {r['compute_p50_us']:6.0f} p99 {r['compute_p99_us']:6.0f} "
            f"max {r['compute_max_us']:6.0f} µs; lateness p99 {r['lateness_p99_us']:5.0f} µs; missed "
            f"{r['missed_per_10k_ticks']:6.1f} per 10^4 ticks; helper work {r['helper_work_per_s']:6.0f}/s"
        )
    t, s = out["tick"], out["single"]
    print(f"compute p99, single ÷ policy: ×{s['compute_p99_us'] / t['compute_p99_us']:.2f}")
    if args.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
