"""Is a pose reachable? One check shared by `ik`, the workspace scan and the safety layer.

A pose is reachable when every leg has a real eq. 2.43 solution inside its angle limits
(rotary) or a length inside its stroke (prismatic, eq. 2.61), and the Jacobian's condition
number (eq. 2.58, scaled as :func:`stewart_rt.core.kinematics.condition_number` states) is under
the bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from stewart_rt.core import kinematics as kin
from stewart_rt.core.geometry import Platform
from stewart_rt.core.kernels import TickKinematics, tick_kinematics_kernel
from stewart_rt.core.pwm import PulseMapper

DEFAULT_CONDITION_NUMBER_MAX = 50.0


@dataclass(frozen=True)
class PoseReport:
    """Inverse kinematics of one pose with everything a caller needs to accept or refuse it."""

    pose: np.ndarray
    leg_lengths_m: np.ndarray
    servo_angles_rad: np.ndarray
    pulse_widths_us: np.ndarray
    clamped: np.ndarray
    unreachable_legs: list[int]
    condition_number: float
    condition_number_max: float
    reasons: list[str] = field(default_factory=list)

    @property
    def reachable(self) -> bool:
        return not self.reasons

    def to_json(self) -> dict:
        """The `stewart-rt ik --json` shape of docs/interfaces.md (NaN angles become null)."""

        def clean(a: np.ndarray) -> list:
            return [float(x) if np.isfinite(x) else None for x in a]

        return {
            "leg_lengths_m": clean(self.leg_lengths_m),
            "servo_angles_rad": clean(self.servo_angles_rad),
            "pulse_widths_us": clean(self.pulse_widths_us),
            "reachable": self.reachable,
            "unreachable_legs": list(self.unreachable_legs),
            "condition_number": float(self.condition_number) if np.isfinite(self.condition_number) else None,
        }


def check_pose(
    platform: Platform,
    pose: np.ndarray,
    mapper: PulseMapper | None = None,
    condition_number_max: float = DEFAULT_CONDITION_NUMBER_MAX,
) -> PoseReport:
    """IK (eq. 2.18, 2.43), pulses (eq. 2.51) and reachability of a validated pose."""
    pose = kin.as_pose(pose)
    lengths = kin.leg_lengths(platform, pose)
    reasons: list[str] = []
    bad: set[int] = set()
    if platform.is_rotary:
        sol = kin.servo_angles(platform, pose)
        angles = sol.angles_rad
        if sol.unreachable_legs:
            bad.update(sol.unreachable_legs)
            reasons.append(f"no real servo angle (eq. 2.43) on legs {sol.unreachable_legs}")
        lo = np.array([c.angle_min_rad for c in platform.calibration], dtype=float)
        hi = np.array([c.angle_max_rad for c in platform.calibration], dtype=float)
        with np.errstate(invalid="ignore"):
            out = sol.reachable & ((angles < lo) | (angles > hi))
        if out.any():
            legs = [int(i) + 1 for i in np.flatnonzero(out)]
            bad.update(legs)
            reasons.append(f"servo angle outside its limits on legs {legs}")
        if mapper is None:
            mapper = PulseMapper(platform, kin.home_servo_angles(platform))
        cmd = mapper.to_pulses(angles)
        pulses, clamped = cmd.pulse_widths_us, cmd.clamped
    else:
        angles = np.full(6, np.nan)
        pulses = np.full(6, np.nan)
        clamped = np.zeros(6, dtype=bool)
        out = (lengths < platform.leg_length_min_m) | (lengths > platform.leg_length_max_m)
        if out.any():
            legs = [int(i) + 1 for i in np.flatnonzero(out)]
            bad.update(legs)
            reasons.append(f"leg length outside its stroke (eq. 2.61) on legs {legs}")
    cond = kin.condition_number(platform, kin.leg_jacobian(platform, pose))
    if not cond <= condition_number_max:
        reasons.append(f"near-singular pose: condition number {cond:.1f} exceeds {condition_number_max:g}")
    return PoseReport(
        pose=pose,
        leg_lengths_m=lengths,
        servo_angles_rad=angles,
        pulse_widths_us=pulses,
        clamped=clamped,
        unreachable_legs=sorted(bad),
        condition_number=cond,
        condition_number_max=condition_number_max,
        reasons=reasons,
    )


class PoseVerdict(NamedTuple):
    """What :func:`_verdict_kernel` found: leg (or axis) bit masks and the condition number."""

    accepted: bool
    non_finite_axes: int  # axes that are NaN or infinite (then nothing else is computed)
    outside_axes: int  # axes outside the envelope
    no_solution_legs: int  # rotary legs without a real eq. 2.43 solution
    outside_limits_legs: int  # rotary legs solved, outside their angle limits
    outside_stroke_legs: int  # prismatic legs outside their stroke (eq. 2.61)
    condition_number: float


class ReachabilityChecker:
    """:func:`check_pose`'s verdict through the compiled tick kernel, for the setpoint hot path.

    Same rules (eq. 2.43 solutions, angle limits or stroke, condition number of the scaled leg
    Jacobian), plus the setpoint envelope, as one compiled call of a few µs; tests check it agrees
    with :func:`check_pose`. After a sleep, on cold caches, each numpy or compiled call costs tens
    of µs on this VM, which is why it is one call (docs/performance.md).
    """

    def __init__(self, platform: Platform, mapper: PulseMapper | None, condition_number_max: float):
        self.platform = platform
        if mapper is None:  # prismatic legs need no pulses: a dummy calibration feeds the tick kernel
            home = kin.home_servo_angles(platform) if platform.is_rotary else np.zeros(6)
            mapper = PulseMapper(platform, home)
        kinematics = TickKinematics(platform, mapper)
        self.condition_number_max = condition_number_max
        r = kinematics.result
        outputs = (r.leg_lengths_m, r.servo_angles_rad, r.reachable, r.leg_jacobian, r.pulse_widths_us, r.clamped)
        limits = (
            platform.is_rotary,
            np.array([c.angle_min_rad for c in platform.calibration], dtype=float),
            np.array([c.angle_max_rad for c in platform.calibration], dtype=float),
            float(platform.leg_length_min_m),
            float(platform.leg_length_max_m),
        )
        condition = (kin.condition_scale(platform), np.empty((6, 6)), float(condition_number_max))
        self._args = (*kinematics.kernel_args, *outputs, *limits, *condition)
        self._unbounded = (np.full(6, -np.inf), np.full(6, np.inf))

    def verdict(self, pose: np.ndarray, envelope_min: np.ndarray, envelope_max: np.ndarray) -> PoseVerdict:
        """Finite, inside the envelope, reachable and well conditioned: one compiled call."""
        if pose.dtype != np.float64 or not pose.flags.c_contiguous:  # one compiled signature
            pose = np.ascontiguousarray(pose, dtype=np.float64)
        return PoseVerdict(*_verdict_kernel(pose, envelope_min, envelope_max, *self._args))

    def reasons(self, pose: np.ndarray) -> list[str]:
        """Why the (finite) pose is not reachable; an empty list means it is."""
        return self.reasons_of(self.verdict(pose, *self._unbounded))

    def reasons_of(self, v: PoseVerdict) -> list[str]:
        """The reachability part of a verdict in words (not the envelope's)."""
        reasons: list[str] = []
        if v.no_solution_legs:
            reasons.append(f"no real servo angle (eq. 2.43) on legs {_legs(v.no_solution_legs)}")
        if v.outside_limits_legs:
            reasons.append(f"servo angle outside its limits on legs {_legs(v.outside_limits_legs)}")
        if v.outside_stroke_legs:
            reasons.append(f"leg length outside its stroke (eq. 2.61) on legs {_legs(v.outside_stroke_legs)}")
        if not v.condition_number <= self.condition_number_max:
            reasons.append(
                f"near-singular pose: condition number {v.condition_number:.1f} exceeds {self.condition_number_max:g}"
            )
        return reasons


def _legs(bits: int) -> list[int]:
    return [i + 1 for i in range(6) if bits >> i & 1]


# fmt: off
@njit(cache=True)
def _verdict_kernel(
    pose, env_lo, env_hi,
    base, anchors, beta, r_m, rod, h0, home, pw0, gain, pmin, pmax, resolution,
    lengths, angles, reachable, J, pulses, clamped,
    rotary, lo, hi, len_min, len_max, scale, scaled, cond_max,
):  # pragma: no cover - compiled
    """:class:`PoseVerdict`'s fields: the envelope, then the tick kernel's eq. 2.18/2.43/2.55 and
    the scaled condition number (eq. 2.58), with no allocation."""
    non_finite = 0
    outside = 0
    for i in range(6):
        if not math.isfinite(pose[i]):
            non_finite |= 1 << i
        elif pose[i] < env_lo[i] or pose[i] > env_hi[i]:
            outside |= 1 << i
    if non_finite:
        return False, non_finite, outside, 0, 0, 0, math.inf
    tick_kinematics_kernel(
        pose, base, anchors, beta, r_m, rod, h0, home, pw0, gain, pmin, pmax, resolution,
        lengths, angles, reachable, J, pulses, clamped,
    )
    bad = 0
    out = 0
    stroke = 0
    for i in range(6):
        if rotary:
            if not reachable[i]:
                bad |= 1 << i
            elif angles[i] < lo[i] or angles[i] > hi[i]:
                out |= 1 << i
        elif lengths[i] < len_min or lengths[i] > len_max:
            stroke |= 1 << i
    cond = kin.scaled_condition_kernel(J, scale, scaled)
    accepted = outside == 0 and bad == 0 and out == 0 and stroke == 0 and cond <= cond_max
    return accepted, non_finite, outside, bad, out, stroke, cond
# fmt: on
