"""`stewart-rt ik POSE`: leg lengths, servo angles, pulses and reachability of one pose (docs/interfaces.md)."""

from __future__ import annotations

import argparse

import numpy as np

from stewart_rt.cli.common import (
    CliError,
    add_frame_args,
    add_platform_args,
    add_pose_args,
    parse_pose,
    platform_from_args,
    print_json,
    tool_from_args,
)
from stewart_rt.core.geometry import Platform
from stewart_rt.core.kinematics import PoseErrorBound, pose_error_bound
from stewart_rt.core.reachability import DEFAULT_CONDITION_NUMBER_MAX, check_pose
from stewart_rt.core.tool import platform_pose_from_tool, tool_pose_from_platform


def register(p: argparse.ArgumentParser) -> None:
    add_pose_args(p)
    add_platform_args(p)
    add_frame_args(p)
    p.add_argument("--json", action="store_true", help="print the docs/interfaces.md JSON object")
    p.add_argument(
        "--condition-max",
        type=float,
        default=DEFAULT_CONDITION_NUMBER_MAX,
        help=f"condition-number bound for reachability (default {DEFAULT_CONDITION_NUMBER_MAX:g})",
    )
    p.add_argument(
        "--actuator-error",
        type=float,
        default=None,
        metavar="E",
        help="report the worst pose error when each actuator is off by up to E (m or rad; default on a "
        "rotary platform: the servo's dead band, half of backend deadband_us)",
    )


def actuator_error_bound(
    platform: Platform, pose: np.ndarray, error: float | None, tip_offset_m
) -> PoseErrorBound | None:
    """The pose error bound for ``error`` (or, on a rotary platform, the servo's dead band)."""
    if error is None:
        if not platform.is_rotary:
            return None
        # a servo rests anywhere within ±deadband/2 of its command (docs/control.md, "What limits the rotary tilt")
        e = np.array([0.5 * platform.servo.deadband_us / c.rate_us_per_rad for c in platform.calibration])
    elif np.isfinite(error) and error >= 0:
        e = np.full(6, error)
    else:
        raise CliError(f"--actuator-error: must be a finite number ≥ 0 (m or rad), got {error}")
    return pose_error_bound(platform, pose, e, tip_offset_m)


def run(args: argparse.Namespace) -> int:
    platform = platform_from_args(args)
    pose = parse_pose(args.pose, args.deg)
    tool = tool_from_args(args)
    if args.frame == "tool":
        tool_pose, pose = pose, platform_pose_from_tool(pose, tool)
    else:
        tool_pose = np.asarray(tool_pose_from_platform(pose, tool))
    report = check_pose(platform, pose, condition_number_max=args.condition_max)
    bound = actuator_error_bound(platform, pose, args.actuator_error, tool.offset) if report.reachable else None
    if args.json:
        doc = report.to_json()  # exactly the docs/cli.md object in the home frame
        if args.frame == "tool":
            doc |= {"platform_pose": pose.tolist(), "tool_pose": list(tool_pose)}
        if bound is not None:
            doc["pose_error_bound"] = {
                "actuator_error": list(bound.actuator_error),
                "translation_m": bound.translation_m,
                "rotation_rad": bound.rotation_rad,
                "tip_m": bound.tip_m,
                "rotation_pattern": list(bound.rotation_pattern),
                "rotation_rms_rad": bound.rotation_rms_rad,
            }
        print_json(doc)
    else:
        print(f"platform {platform.name} ({platform.actuator}), h0 = {platform.home_height_m:.6f} m")
        print("leg  length_m   angle_rad  angle_deg  pulse_us")
        for i in range(6):
            a = report.servo_angles_rad[i]
            pw = report.pulse_widths_us[i]
            mark = "  clamped" if report.clamped[i] else ""
            print(f"{i + 1:>3}  {report.leg_lengths_m[i]:.6f}  {a:>9.6f}  {np.degrees(a):>9.4f}  {pw:>8.2f}{mark}")
        print(f"condition number {report.condition_number:.3f} (ω columns scaled by r_p)")
        print("platform pose (m, rad) " + " ".join(f"{v:.6g}" for v in pose))
        print("probe tip pose (m, rad) " + " ".join(f"{v:.6g}" for v in tool_pose))
        print("reachable" if report.reachable else "UNREACHABLE: " + "; ".join(report.reasons))
        if bound is not None:
            unit, scale = ("mrad", 1e3) if platform.is_rotary else ("µm", 1e6)
            what = f"±{max(bound.actuator_error) * scale:.4g} {unit}"
            if args.actuator_error is None:
                what += f" (the servo's dead band, ±{0.5 * platform.servo.deadband_us:g} µs)"
            signs = " ".join("+" if v > 0 else "-" for v in bound.rotation_pattern)
            print(
                f"actuator error {what}: the pose may be off by up to {bound.translation_m * 1e3:.3g} mm and "
                f"{np.degrees(bound.rotation_rad):.3g}° (worst tilt with signs {signs}), the probe tip by "
                f"{bound.tip_m * 1e3:.3g} mm\n"
                f"independent actuator errors of that rms: {np.degrees(bound.rotation_rms_rad):.3g}° rms of tilt"
            )
    return 0 if report.reachable else 1
