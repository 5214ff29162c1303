"""Compiled per-tick kinematics: eq. 2.15–2.18, 2.43, 2.55 and 2.51 in one numba kernel.

:mod:`stewart_rt.core.kinematics` and :mod:`stewart_rt.core.pwm` are the readable references; tests check
that this kernel agrees with them. numpy's per-call overhead puts one tick at ≈150 µs (docs/architecture.md),
the kernel at a few µs. ``cache=True`` keeps start-up near 0.4 s after the first compile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from stewart_rt.core.geometry import Platform
from stewart_rt.core.pwm import PulseMapper


@njit(cache=True, inline="always")
def rotation_entries(roll, pitch, yaw):  # pragma: no cover - compiled
    """R = Rz(yaw)·Ry(pitch)·Rx(roll) (eq. 2.15–2.17) as nine scalars, row by row, for kernels."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )


@njit(cache=True, inline="always")
def euler_from_quaternion_wxyz(w, x, y, z):  # pragma: no cover - compiled
    """(roll, pitch, yaw) of the quaternion [w, x, y, z] (normalised here): the compiled twin of
    ``frames.euler_from_matrix(frames.matrix_from_quaternion_wxyz(q))``, the inverse of eq. 2.15–2.17
    for |pitch| < π/2, from the three matrix entries and two more it needs."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    r20 = 2.0 * (x * z - w * y)
    roll = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    pitch = -math.asin(max(-1.0, min(1.0, r20)))
    yaw = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@njit(cache=True, fastmath=False)
def tick_kinematics_kernel(
    pose,
    base,
    anchors,
    beta,
    r_m,
    rod,
    h0,
    home_angles,
    pw0,
    gain,
    pmin,
    pmax,
    resolution,
    out_lengths,
    out_angles,
    out_reachable,
    out_jacobian,
    out_pulses,
    out_clamped,
):  # pragma: no cover - compiled; covered through tests of TickKinematics
    """Leg lengths, servo angles (with reachability), leg Jacobian and clamped pulses in place."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_entries(pose[3], pose[4], pose[5])
    mx, my, mz = pose[0], pose[1], pose[2] + h0
    n_unreach = 0
    for i in range(6):
        px, py, pz = anchors[i, 0], anchors[i, 1], anchors[i, 2]
        rpx = r00 * px + r01 * py + r02 * pz
        rpy = r10 * px + r11 * py + r12 * pz
        rpz = r20 * px + r21 * py + r22 * pz
        dx = mx + rpx - base[i, 0]
        dy = my + rpy - base[i, 1]
        dz = mz + rpz - base[i, 2]
        l2 = dx * dx + dy * dy + dz * dz
        length = math.sqrt(l2)
        out_lengths[i] = length
        ux, uy, uz = dx / length, dy / length, dz / length
        out_jacobian[i, 0] = ux
        out_jacobian[i, 1] = uy
        out_jacobian[i, 2] = uz
        out_jacobian[i, 3] = rpy * uz - rpz * uy
        out_jacobian[i, 4] = rpz * ux - rpx * uz
        out_jacobian[i, 5] = rpx * uy - rpy * ux
        if r_m > 0.0:
            L = l2 - rod * rod + r_m * r_m
            M = 2.0 * r_m * dz
            N = 2.0 * r_m * (math.cos(beta[i]) * dx + math.sin(beta[i]) * dy)
            ratio = L / math.sqrt(M * M + N * N)
            if abs(ratio) <= 1.0:
                a = math.asin(ratio) - math.atan2(N, M)
                out_angles[i] = a
                out_reachable[i] = True
                raw = pw0[i] + gain[i] * (a - home_angles[i])
                if resolution > 0.0:
                    raw = round(raw / resolution) * resolution
                pw = min(max(raw, pmin[i]), pmax[i])
                out_pulses[i] = pw
                out_clamped[i] = pw != raw
            else:
                out_angles[i] = math.nan
                out_reachable[i] = False
                out_pulses[i] = pw0[i]
                out_clamped[i] = True
                n_unreach += 1
        else:
            out_angles[i] = math.nan
            out_reachable[i] = True
            out_pulses[i] = pw0[i]
            out_clamped[i] = False
    return n_unreach


def _mapper_args(mapper: PulseMapper) -> tuple:
    """A PulseMapper's calibration as the contiguous arrays the kernels take."""
    return (
        np.ascontiguousarray(mapper.home_angles_rad, dtype=np.float64),
        np.ascontiguousarray(mapper.pw0_us, dtype=np.float64),
        np.ascontiguousarray(mapper.direction * mapper.rate_us_per_rad, dtype=np.float64),
        np.ascontiguousarray(mapper.pulse_min_us, dtype=np.float64),
        np.ascontiguousarray(mapper.pulse_max_us, dtype=np.float64),
        float(mapper.resolution_us),
    )


@dataclass
class TickResult:
    """Preallocated outputs of one tick's kinematics (overwritten on every call)."""

    leg_lengths_m: np.ndarray
    servo_angles_rad: np.ndarray
    reachable: np.ndarray
    leg_jacobian: np.ndarray
    pulse_widths_us: np.ndarray
    clamped: np.ndarray
    unreachable_count: int = 0


class TickKinematics:
    """Per-tick IK + Jacobian + PWM for one platform, allocation-free after construction."""

    def __init__(self, platform: Platform, mapper: PulseMapper):
        self.platform = platform
        #: geometry and calibration, as :func:`tick_kinematics_kernel` takes them after the pose
        self.kernel_args = (
            np.ascontiguousarray(platform.base_anchors, dtype=np.float64),
            np.ascontiguousarray(platform.platform_anchors, dtype=np.float64),
            np.ascontiguousarray(platform.servo_beta_rad, dtype=np.float64),
            float(platform.arm_length_m if platform.is_rotary else 0.0),
            float(platform.rod_length_m),
            float(platform.home_height_m),
            *_mapper_args(mapper),
        )
        self.result = TickResult(
            leg_lengths_m=np.zeros(6),
            servo_angles_rad=np.zeros(6),
            reachable=np.zeros(6, dtype=np.bool_),
            leg_jacobian=np.zeros((6, 6)),
            pulse_widths_us=np.zeros(6),
            clamped=np.zeros(6, dtype=np.bool_),
        )
        self._pose = np.zeros(6)

    def __call__(self, pose: np.ndarray) -> TickResult:
        self._pose[:] = pose
        r = self.result
        r.unreachable_count = tick_kinematics_kernel(
            self._pose,
            *self.kernel_args,
            r.leg_lengths_m,
            r.servo_angles_rad,
            r.reachable,
            r.leg_jacobian,
            r.pulse_widths_us,
            r.clamped,
        )
        return r


@njit(cache=True)
def pulses_kernel(angles, home_angles, pw0, gain, pmin, pmax, resolution, out_pulses, out_clamped):
    """Eq. 2.51 with quantisation and clamping in place; a non-finite angle gives PW0, flagged."""
    for i in range(6):
        raw = pw0[i] + gain[i] * (angles[i] - home_angles[i])
        if not math.isfinite(raw):
            out_pulses[i] = pw0[i]
            out_clamped[i] = True
            continue
        if resolution > 0.0:
            raw = round(raw / resolution) * resolution
        pw = min(max(raw, pmin[i]), pmax[i])
        out_pulses[i] = pw
        out_clamped[i] = pw != raw


class CompiledPulses:
    """:meth:`PulseMapper.to_pulses` as a compiled, allocation-free call for the loop."""

    def __init__(self, mapper: PulseMapper):
        self._args = _mapper_args(mapper)
        #: (home angles, PW0, gain, pulse min, pulse max, resolution) as :func:`pulses_kernel` takes them
        self.calibration = self._args
        self.pulse_widths_us = np.zeros(6)
        self.clamped = np.zeros(6, dtype=np.bool_)

    def __call__(self, angles_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        angles = np.ascontiguousarray(angles_rad, dtype=np.float64)
        pulses_kernel(angles, *self._args, self.pulse_widths_us, self.clamped)
        return self.pulse_widths_us, self.clamped
