"""One controller tick — reference (IK, J_x, J̇_x, q̇_d, q̈_d) + model (A, H, B) + law — on both presets.

Compares, in one process: the plain numpy path (kinematics + dynamics reference functions and
``control_law_reference``) as the baseline, and the compiled path the daemon runs
(``reference_from_pose`` + ``Controller.step``). Target: ≤ 30 µs p99 per step.
Run: python bench/bench_controller.py [--n 20000] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _stats import row, summary, time_calls

from stewart_rt.config.gains_files import load_gains
from stewart_rt.config.loader import load_preset
from stewart_rt.core.controllers import control_law_reference, make_controller, new_reference_state
from stewart_rt.core.dynamics import pose_jacobian_dot
from stewart_rt.core.kinematics import actuator_positions, pose_jacobian
from stewart_rt.core.reference import Reference, reference_from_pose
from stewart_rt.core.trajectories import make_trajectory

TRAJECTORY = {"thesis": "thesis-4.1", "rotary": "fig-2.12"}
RATE = {"thesis": 1000.0, "rotary": 500.0}


def numpy_reference(platform, x, xd, xdd) -> Reference:
    Jx = pose_jacobian(platform, x)
    Jxd = pose_jacobian_dot(platform, x, xd)
    return Reference(actuator_positions(platform, x), Jx @ xd, Jx @ xdd + Jxd @ xd, x, xd, Jx, Jxd, True)


def bench(preset: str, kind: str, n: int, gains_set: str | None = None, label: str = "", **changes) -> dict:
    platform = load_preset(preset)
    rate = RATE[preset]
    gains = dataclasses.replace(load_gains(gains_set, platform, rate).for_controller(kind), **changes)
    x, xd, xdd = make_trajectory(TRAJECTORY[preset], platform).sample(1.3)
    ref = reference_from_pose(platform, x, xd, xdd)
    q = ref.q + 1e-4
    ctl = make_controller(kind, platform, gains, rate)
    ctl.reset(q, ref)
    dt = 1.0 / rate
    state = new_reference_state(
        q, ref, gains.predict_ticks * dt if kind == "pb-sismc-ap" else 0.0, gains.payload_initial_kg
    )

    def compiled_tick():
        r = reference_from_pose(platform, x, xd, xdd)
        return ctl.step(r, q, dt)

    def numpy_tick():
        r = numpy_reference(platform, x, xd, xdd)
        return control_law_reference(kind, platform, gains, state, r, q, dt)

    base = summary(time_calls(numpy_tick, max(n // 10, 500), warmup=50))
    out = {
        "numpy_tick": base,
        "reference_from_pose": summary(time_calls(lambda: reference_from_pose(platform, x, xd, xdd), n)),
        "controller_step": summary(time_calls(lambda: ctl.step(ref, q, dt), n)),
        "compiled_tick": summary(time_calls(compiled_tick, n)),
    }
    print(f"\n{preset} / {kind}{label}")
    print(row("numpy reference tick (baseline)", base))
    for key in ("reference_from_pose", "controller_step", "compiled_tick"):
        print(row(key, out[key], base))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    results = {
        f"{preset}/{kind}": bench(preset, kind, args.n)
        for preset in ("thesis", "rotary")
        for kind in ("pb-sismc", "pb-ismc", "pd+")
    }
    # the delay-compensated law, as shipped and with the disturbance estimate and a declared payload
    results["thesis/pb-sismc-ap"] = bench("thesis", "pb-sismc-ap", args.n, "thesis-ap-1000hz")
    results["thesis/pb-sismc-ap+dhat"] = bench(
        "thesis", "pb-sismc-ap", args.n, "thesis-ap-1000hz", " (δ̂ 100 Hz, 200 kg declared)",
        predict_disturbance_hz=100.0, payload_initial_kg=200.0,
    )  # fmt: skip
    worst = max(r["compiled_tick"]["p99_us"] for r in results.values())
    print(f"\nworst compiled tick p99: {worst:.1f} µs (target ≤ 30 µs)")
    if args.json:
        print(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
