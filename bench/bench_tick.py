"""The daemon's update phase: the compiled update against the Python path, and a whole tick.

In one process, on the daemon's own objects (sim backend, rotary preset, PB-SISMC, 1 kHz):

* python: ``ReferenceGenerator`` then ``ControlStep.update`` (what the tick ran before);
* compiled: ``ControlStep.update_pose``, one compiled call (what the tick runs now);
* kernels: the three kernels alone, each called from Python (reference, control law, pulses),
  and their sum: the floor the update phase is compared with;
* at cadence: the compiled update, and the three kernels in sequence, each call after 0.7 ms
  asleep, as the loop calls them at 1 kHz (on this VM a call after a sleep costs several times a
  back-to-back one: the floor the daemon's own tail is compared with);
* daemon: a real-time run of the daemon at 1 kHz (SCHED_OTHER), its ``control_p50_us`` and
  ``control_p99_us`` (the tick without driver I/O: commands, motion shaping, pose estimate,
  update, telemetry row), and their ratios to the kernels at cadence.

Inputs follow the Fig. 2.12 motion with a measured position 0.1 mrad off. The machine is shared:
compare the ratios, measured in the same run.

Run: python bench/bench_tick.py [--calls 20000] [--seconds 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _stats import row, summary, time_calls

from stewart_rt.config.loader import load_config, with_overrides
from stewart_rt.core.controllers import control_step_kernel
from stewart_rt.core.kernels import pulses_kernel
from stewart_rt.core.reference import reference_kernel
from stewart_rt.core.trajectories import make_trajectory
from stewart_rt.service.daemon import Daemon

RATE = 1000.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cfg = with_overrides(load_config(None), bus={"enabled": False}, loop={"rate_hz": RATE, "realtime": False})
    d = Daemon(cfg)
    step = d.control
    traj = make_trajectory("fig-2.12", d.platform)
    samples = [traj.sample(k / RATE) for k in range(1000)]
    dt = 1.0 / RATE
    ref0 = d.references(*samples[0])
    step.reset(ref0.q, ref0)
    k = [0]

    def python_path():
        p, v, a = samples[k[0] % 1000]
        k[0] += 1
        ref = d.references(p, v, a)
        step.update(ref, ref.q + 1e-4, dt, closed_loop=True)

    def compiled_path():
        p, v, a = samples[k[0] % 1000]
        k[0] += 1
        step.update_pose(p, v, a, ref0.q + 1e-4, dt, closed_loop=True)

    # The kernels alone, on the same arrays (each call from Python pays its own dispatch).
    geometry = d.references.kernel_args
    q, qd, qdd, jx, jxd = np.zeros(6), np.zeros(6), np.zeros(6), np.zeros((6, 6)), np.zeros((6, 6))
    p0, v0, a0 = samples[100]
    mode, consts, consts_unit, gains, vel_hz, pd_force, limit, adapt, st = step.controller.kernel_arguments()
    effort, pulses, clamped = np.zeros(6), np.zeros(6), np.zeros(6, dtype=np.bool_)
    q_meas = ref0.q + 1e-4
    calibration = step.pulses.calibration

    def kernel_reference():
        reference_kernel(p0, v0, a0, *geometry, q, qd, qdd, jx, jxd)

    def kernel_control():
        control_step_kernel(
            mode,
            q,
            qd,
            qdd,
            p0,
            v0,
            jx,
            jxd,
            consts,
            consts_unit,
            q_meas,
            dt,
            gains,
            vel_hz,
            pd_force,
            limit,
            adapt,
            st,
            effort,
        )

    def kernel_pulses():
        pulses_kernel(q_meas, *calibration, pulses, clamped)

    def kernels_in_sequence():
        kernel_reference()
        kernel_control()
        kernel_pulses()

    kernel_reference()
    results = {}
    for name, fn in (
        ("python", python_path),
        ("compiled", compiled_path),
        ("kernel_reference", kernel_reference),
        ("kernel_control", kernel_control),
        ("kernel_pulses", kernel_pulses),
    ):
        results[name] = summary(time_calls(fn, args.calls, warmup=500))
    ks = {
        "median_us": sum(results[n]["median_us"] for n in ("kernel_reference", "kernel_control", "kernel_pulses")),
        "p99_us": sum(results[n]["p99_us"] for n in ("kernel_reference", "kernel_control", "kernel_pulses")),
        "max_us": 0.0,
    }
    results["kernels_sum"] = ks
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; {args.calls} calls each")
    print(row("update, python path", results["python"]))
    print(row("update, compiled (update_pose)", results["compiled"], results["python"]))
    for n in ("kernel_reference", "kernel_control", "kernel_pulses", "kernels_sum"):
        print(row(n, results[n]))
    ratio = results["compiled"]["median_us"] / ks["median_us"]
    print(f"compiled update / kernels' sum: ×{ratio:.2f} (median)")
    # At the daemon's cadence: each call after sleeping most of a 1 kHz period, as the loop's
    # update runs. On this VM that alone costs several times a back-to-back call (cold caches).
    cadence_gap_s = 0.7 / RATE
    cadence_calls = max(1000, args.calls // 10)
    for name, fn in (("compiled_at_cadence", compiled_path), ("kernels_at_cadence", kernels_in_sequence)):
        results[name] = summary(time_calls(fn, cadence_calls, warmup=100, gap_s=cadence_gap_s))
    print(f"at the loop's cadence ({cadence_gap_s * 1e3:.1f} ms asleep before each of {cadence_calls} calls):")
    print(row("update, compiled, at cadence", results["compiled_at_cadence"]))
    print(row("the three kernels, at cadence", results["kernels_at_cadence"]))
    s = Daemon(cfg).run(duration_s=args.seconds)
    results["daemon"] = {
        "ticks": s.ticks,
        "missed_deadlines": s.missed_deadlines,
        "control_p50_us": s.control_p50_us,
        "control_p99_us": s.control_p99_us,
        "compute_p50_us": s.compute_p50_us,
        "compute_p99_us": s.compute_p99_us,
    }
    results["compiled_over_kernels_sum"] = ratio
    at_cadence = results["kernels_at_cadence"]
    results["daemon_control_over_kernels_at_cadence"] = {
        "median": s.control_p50_us / at_cadence["median_us"],
        "p99": s.control_p99_us / at_cadence["p99_us"],
    }
    print(
        f"daemon at {RATE:g} Hz for {args.seconds:g} s: "
        f"control p50 {s.control_p50_us:.1f} p99 {s.control_p99_us:.1f} µs "
        f"(compute with the simulated plant p50 {s.compute_p50_us:.1f} p99 {s.compute_p99_us:.1f} µs; "
        f"{s.missed_deadlines} missed of {s.ticks + s.missed_deadlines})"
    )
    print(
        "daemon control / the three kernels at cadence: "
        f"×{results['daemon_control_over_kernels_at_cadence']['median']:.2f} (median), "
        f"×{results['daemon_control_over_kernels_at_cadence']['p99']:.2f} (p99)"
    )
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
