"""How the loop waits between ticks: asleep (run's default) against awake (--spin), in the real daemon.

Sleep then spin (the default) against staying awake (``--spin``, ``[loop] wait = "spin"``),
the daemon otherwise as the unit runs it.

Each run is a fresh ``stewart-rt run`` (sim backend, bus on 127.0.0.1, an MCAP log, SCHED_FIFO,
the loop's CPU reserved with ``--cpu``) for ``--seconds``. The two policies alternate over
``--rounds`` rounds, so a change in the machine's load hits both alike. Reports, per policy, the
median over runs of missed deadlines, lateness p99, compute p99 and control p99, the CPU time
the daemon used, and the spin/sleep ratios of those medians.

    python bench/bench_wait.py --rounds 5 --seconds 15 --rate 1000
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from _stats import alternating_runs_parser

REPO = Path(__file__).resolve().parents[1]
KEYS = ("missed_deadlines", "lateness_p99_us", "compute_p99_us", "control_p99_us")


def one_run(policy: str, seconds: float, rate_hz: float, cpu: int, folder: Path, k: int) -> dict:
    log = folder / f"{policy}-{k}.mcap"
    argv = [sys.executable, "-m", "stewart_rt.cli", "run", "--rate", str(rate_hz), "--cpu", str(cpu)]
    argv += ["--listen", f"tcp/127.0.0.1:{7600 + k}", "--name", f"bench-wait-{os.getpid()}"]
    argv += ["--duration", str(seconds), "--log", str(log), "--json"] + (["--spin"] if policy == "spin" else [])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=seconds + 120, check=False)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{policy} run failed ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    summary = json.loads(done.stdout)
    log.unlink(missing_ok=True)
    cpu_s = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return {"policy": policy, "ticks": summary["ticks"], "cpu_s": cpu_s, **{key: summary[key] for key in KEYS}}


def main() -> None:
    args = alternating_runs_parser(__doc__, seconds=15.0, rounds=5, rate_hz=1000.0).parse_args()
    runs: list[dict] = []
    print(f"load average at start {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)
    with tempfile.TemporaryDirectory(prefix="stewart-rt-bench-wait-") as tmp:
        for r in range(args.rounds):
            for policy in ("sleep", "spin"):
                run = one_run(policy, args.seconds, args.rate, args.cpu, Path(tmp), len(runs))
                runs.append(run)
                print(
                    f"round {r + 1} {policy:<5}: {run['missed_deadlines']:4d} missed of {run['ticks']} ticks, "
                    f"lateness p99 {run['lateness_p99_us']:6.0f} µs, compute p99 {run['compute_p99_us']:5.0f} µs, "
                    f"control p99 {run['control_p99_us']:5.0f} µs, CPU {run['cpu_s']:5.1f} s",
                    flush=True,
                )
    medians = {
        policy: {key: statistics.median(r[key] for r in runs if r["policy"] == policy) for key in (*KEYS, "cpu_s")}
        for policy in ("sleep", "spin")
    }
    ratios = {
        key: medians["spin"][key] / medians["sleep"][key] if medians["sleep"][key] else float("nan")
        for key in medians["spin"]
    }
    for policy, m in medians.items():
        print(f"median {policy:<5}: " + ", ".join(f"{k} {v:.1f}" for k, v in m.items()))
    print("spin / sleep: " + ", ".join(f"{k} ×{v:.2f}" for k, v in ratios.items()))
    if args.json:
        print(json.dumps({"runs": runs, "medians": medians, "spin_over_sleep": ratios}, indent=2))


if __name__ == "__main__":
    main()
