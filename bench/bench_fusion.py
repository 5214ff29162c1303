"""Tracker fusion's cost on the loop thread (core.estimation.TrackerFusion), rotary preset.

In one process: a tick with no new tracker pose (the reading kept and corrected), a tick with one
(eq. 2.18 / 2.43 on the compiled reference kernel, the like-timed reading found and the correction
moved), and as baseline the numpy IK the correction would cost written the readable way
(kinematics.actuator_positions). Run: python bench/bench_fusion.py
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _stats import row, summary, time_calls

from stewart_rt.config.loader import load_preset
from stewart_rt.core import kinematics as kin
from stewart_rt.core.estimation import TrackerFusion


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("-n", type=int, default=20000)
    ap.add_argument("--rate", type=float, default=500.0, help="loop rate, Hz (the readings' spacing)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    platform = load_preset("rotary")
    dt = 1.0 / args.rate
    fusion = TrackerFusion(platform, 0.5, history_s=0.05, capacity=int(0.05 * args.rate) + 4)
    pose = np.array([0.002, -0.001, 0.004, 0.01, -0.02, 0.03])
    q = kin.actuator_positions(platform, pose)
    ticks = itertools.count()

    def plain_tick():
        fusion.update(q, next(ticks) * dt)

    def pose_tick():
        t = next(ticks) * dt
        fusion.update(q, t, pose, t - 0.01)  # a pose seen 10 ms ago, as an optical tracker sends

    baseline = summary(time_calls(lambda: kin.actuator_positions(platform, pose), args.n))
    plain = summary(time_calls(plain_tick, args.n))
    with_pose = summary(time_calls(pose_tick, args.n))
    if args.json:
        print(json.dumps({"numpy_ik": baseline, "tick": plain, "tick_with_pose": with_pose}))
        return
    print(row("baseline: numpy IK (one pose)", baseline))
    print(row("fusion tick, no pose", plain, baseline))
    print(row("fusion tick with a tracker pose", with_pose, baseline))
    print(f"poses used {fusion.poses_used}, refused {fusion.poses_refused}")


if __name__ == "__main__":
    main()
