"""Missed deadlines with the loop pinned to one CPU (``[loop] cpu``) against unpinned (issue 14).

Runs the real daemon (sim backend, rotary preset, PB-SISMC, 500 Hz, no bus, real-time requested
as the unit does) for ``--seconds`` pinned to ``--cpu``, then as long unpinned, alternating in
``--rounds`` rounds so a change in the machine's load hits both alike. Each run is a fresh
process (affinity is per thread and inherited). Reports missed deadlines, lateness p50/p99/max
and the unpinned/pinned ratio of the p99 lateness.

    python bench/bench_pinning.py --seconds 600 --rounds 1     # the issue's 10 minutes each
    python bench/bench_pinning.py --seconds 60 --rounds 2      # a shorter look
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from _stats import alternating_runs_parser

REPO = Path(__file__).resolve().parents[1]


def one_run(seconds: float, cpu: int | None, rate_hz: float) -> dict:
    """The daemon for ``seconds`` in this process, pinned to ``cpu`` (or not)."""
    import os

    from stewart_rt.config.loader import load_config, with_overrides
    from stewart_rt.service.daemon import Daemon

    cfg = with_overrides(load_config(None), loop={"rate_hz": rate_hz}, bus={"enabled": False})
    daemon = Daemon(cfg)
    daemon.run(max_ticks=50)  # compile / load the kernels outside the measured run
    daemon = Daemon(cfg)
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    s = daemon.run(duration_s=seconds)
    return {
        "cpu": cpu,
        "seconds": seconds,
        "ticks": s.ticks,
        "missed_deadlines": s.missed_deadlines,
        "lateness_p50_us": s.lateness_p50_us,
        "lateness_p99_us": s.lateness_p99_us,
        "lateness_max_us": s.lateness_max_us,
        "realtime": s.realtime,
    }


def main() -> None:
    ap = alternating_runs_parser(__doc__, seconds=600.0, rounds=1, rate_hz=500.0)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        cpu = None if args.child == "none" else int(args.child)
        print(json.dumps(one_run(args.seconds, cpu, args.rate)))
        return
    results: dict[str, list[dict]] = {"pinned": [], "unpinned": []}
    for _ in range(args.rounds):
        for label, cpu in (("pinned", str(args.cpu)), ("unpinned", "none")):
            out = subprocess.run(
                [sys.executable, __file__, "--child", cpu, "--seconds", str(args.seconds), "--rate", str(args.rate)],
                capture_output=True,
                text=True,
                check=True,
                cwd=REPO,
            )
            results[label].append(json.loads(out.stdout.strip().splitlines()[-1]))
    report = {}
    for label, runs in results.items():
        report[label] = {
            "missed_deadlines": sum(r["missed_deadlines"] for r in runs),
            "ticks": sum(r["ticks"] for r in runs),
            "lateness_p50_us_median": sorted(r["lateness_p50_us"] for r in runs)[len(runs) // 2],
            "lateness_p99_us_median": sorted(r["lateness_p99_us"] for r in runs)[len(runs) // 2],
            "lateness_max_us": max(r["lateness_max_us"] for r in runs),
            "realtime": runs[0]["realtime"],
            "runs": runs,
        }
    ratio = report["unpinned"]["lateness_p99_us_median"] / max(report["pinned"]["lateness_p99_us_median"], 1e-3)
    report["p99_ratio_unpinned_over_pinned"] = ratio
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"{args.rounds} round(s) of {args.seconds:g} s each at {args.rate:g} Hz ({report['pinned']['realtime']})")
    for label in ("pinned", "unpinned"):
        r = report[label]
        print(
            f"{label:<9} missed {r['missed_deadlines']:6d} of {r['ticks']} ticks   lateness p50 "
            f"{r['lateness_p50_us_median']:8.1f} µs  p99 {r['lateness_p99_us_median']:8.1f} µs  "
            f"max {r['lateness_max_us']:8.1f} µs"
        )
    print(f"p99 lateness unpinned / pinned: ×{ratio:.1f}")


if __name__ == "__main__":
    main()
