"""Is a pose reachable? One check shared by `ik`, the workspace scan and the safety layer.

A pose is reachable when every leg has a real eq. 2.43 solution inside its angle limits
(rotary) or a length inside its stroke (prismatic, eq. 2.61), and the Jacobian's condition
number (eq. 2.58, scaled as :func:`stewart_rt.core.kinematics.condition_number` states) is under
the bound.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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


class ReachabilityChecker:
    """:func:`check_pose`'s verdict through the compiled tick kernel, for the setpoint hot path.

    Same rules (eq. 2.43 solutions, angle limits or stroke, condition number of the scaled leg
    Jacobian) at a few µs instead of ≈150 µs; tests check it agrees with :func:`check_pose`.
    """

    def __init__(self, platform: Platform, mapper: PulseMapper | None, condition_number_max: float):
        self.platform = platform
        if mapper is None:
            home = kin.home_servo_angles(platform) if platform.is_rotary else np.zeros(6)
            mapper = PulseMapper(platform, home) if platform.is_rotary else None
        if mapper is not None:
            self._tick: TickKinematics | None = TickKinematics(platform, mapper)
            self._tick_prismatic: _PrismaticTick | None = None
            kinematics = self._tick
        else:
            self._tick, self._tick_prismatic = None, _PrismaticTick(platform)
            kinematics = self._tick_prismatic.kinematics
        self.condition_number_max = condition_number_max
        self._lo = np.array([c.angle_min_rad for c in platform.calibration], dtype=float)
        self._hi = np.array([c.angle_max_rad for c in platform.calibration], dtype=float)
        self._scale = kin.condition_scale(platform)
        self._scaled = np.empty((6, 6))
        r = kinematics.result
        outputs = (r.leg_lengths_m, r.servo_angles_rad, r.reachable, r.leg_jacobian, r.pulse_widths_us, r.clamped)
        stroke = (float(platform.leg_length_min_m), float(platform.leg_length_max_m))
        verdict = (platform.is_rotary, self._lo, self._hi, *stroke, self._scale, self._scaled)
        self._accepts_args = (*kinematics.kernel_args, *outputs, *verdict, float(condition_number_max))

    def accepts(self, pose: np.ndarray, envelope_min: np.ndarray, envelope_max: np.ndarray) -> bool:
        """Whether the pose is finite, inside the envelope and reachable (:meth:`reasons` empty), as
        one compiled call: the setpoint intake's accept path. After a sleep, on cold caches, each
        numpy or compiled call costs tens of µs here, so five of them cost ≈200 µs (docs/performance.md)."""
        if pose.dtype != np.float64 or not pose.flags.c_contiguous:  # one compiled signature
            pose = np.ascontiguousarray(pose, dtype=np.float64)
        return bool(_accepts_kernel(pose, envelope_min, envelope_max, *self._accepts_args))

    def reasons(self, pose: np.ndarray) -> list[str]:
        """Why the (finite) pose is not reachable; an empty list means it is."""
        reasons: list[str] = []
        if self._tick is not None:
            r = self._tick(pose)
            bad, out, cond = _rotary_verdict_kernel(
                r.reachable, r.servo_angles_rad, self._lo, self._hi, r.leg_jacobian, self._scale, self._scaled
            )
            if bad:
                reasons.append(f"no real servo angle (eq. 2.43) on legs {_legs(bad)}")
            if out:
                reasons.append(f"servo angle outside its limits on legs {_legs(out)}")
        else:
            assert self._tick_prismatic is not None  # invariant: built when there is no pulse mapper
            lengths, J = self._tick_prismatic(pose)
            out_of_stroke = (lengths < self.platform.leg_length_min_m) | (lengths > self.platform.leg_length_max_m)
            if out_of_stroke.any():
                legs = [int(i) + 1 for i in np.flatnonzero(out_of_stroke)]
                reasons.append(f"leg length outside its stroke (eq. 2.61) on legs {legs}")
            cond = kin.scaled_condition_kernel(J, self._scale, self._scaled)
        if not cond <= self.condition_number_max:
            reasons.append(f"near-singular pose: condition number {cond:.1f} exceeds {self.condition_number_max:g}")
        return reasons


def _legs(bits: int) -> list[int]:
    return [i + 1 for i in range(6) if bits >> i & 1]


# The verdict as compiled calls: numpy's SVD wrapper, boolean masks and errstate cost ≈15 µs of a
# setpoint's ≈25 µs on the intake thread, which shares the loop's GIL.


@njit(cache=True)
def _rotary_verdict_kernel(reachable, angles, lo, hi, J, scale, scaled):  # pragma: no cover - compiled
    """Bits of the legs without a real eq. 2.43 solution, bits of the (solved) legs outside their
    angle limits, and the scaled condition number."""
    bad = 0
    out = 0
    for i in range(6):
        if not reachable[i]:
            bad |= 1 << i
        elif angles[i] < lo[i] or angles[i] > hi[i]:
            out |= 1 << i
    return bad, out, kin.scaled_condition_kernel(J, scale, scaled)


# fmt: off
@njit(cache=True)
def _accepts_kernel(
    pose, env_lo, env_hi,
    base, anchors, beta, r_m, rod, h0, home, pw0, gain, pmin, pmax, resolution,
    lengths, angles, reachable, J, pulses, clamped,
    rotary, lo, hi, len_min, len_max, scale, scaled, cond_max,
):  # pragma: no cover - compiled
    """:meth:`ReachabilityChecker.accepts`: finite and in the envelope, then the tick kernel's
    kinematics and :meth:`ReachabilityChecker.reasons`' verdict, with no allocation."""
    for i in range(6):
        if not (env_lo[i] <= pose[i] <= env_hi[i]):  # False for NaN too
            return False
    tick_kinematics_kernel(
        pose, base, anchors, beta, r_m, rod, h0, home, pw0, gain, pmin, pmax, resolution,
        lengths, angles, reachable, J, pulses, clamped,
    )
    if rotary:
        bad, out, cond = _rotary_verdict_kernel(reachable, angles, lo, hi, J, scale, scaled)
        return bad == 0 and out == 0 and cond <= cond_max
    for i in range(6):
        if lengths[i] < len_min or lengths[i] > len_max:
            return False
    return kin.scaled_condition_kernel(J, scale, scaled) <= cond_max
# fmt: on


class _PrismaticTick:
    def __init__(self, platform: Platform):
        dummy = PulseMapper(platform, np.zeros(6))
        self.kinematics = TickKinematics(platform, dummy)

    def __call__(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = self.kinematics(pose)
        return r.leg_lengths_m, r.leg_jacobian
