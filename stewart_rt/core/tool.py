"""The tool frame (the ultrasound probe's tip) and moves about a remote centre of motion.

Not in the thesis: the thesis commands the platform frame. A user commands the probe tip.

The tool is a fixed transform from the platform frame: the tip sits at ``offset_m`` in platform
coordinates, its axes turned by ``rpy_rad`` (R = Rz·Ry·Rx, conventions.md). A *tool pose* is the
tip's pose relative to its own home pose, in the base frame, like a platform pose:

- position: t − t0, where t = m + R·o is the tip in the base frame and t0 = m0 + o its home;
- rotation: R_tool·R_tool0ᵀ = R·R_o·(R_o)ᵀ = R, the platform's own rotation relative to home.

So the two poses share their angles and differ in position by R·o − o.

A *pivot* rotates the probe by ΔR = R(Δroll, Δpitch, Δyaw) about a point c fixed in space (a
remote centre of motion, by default the tip): every body point x moves to c + ΔR·(x − c).
Interpolating the angles along a min-jerk profile keeps c exactly still at every instant, which a
pose-space move between the end poses does not.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from stewart_rt.core.frames import euler_from_matrix
from stewart_rt.core.geometry import Platform
from stewart_rt.core.kinematics import absolute_position, rotation_matrix
from stewart_rt.core.motion import QuinticMove, move_duration


@dataclass(frozen=True)
class ToolFrame:
    """The probe tip as a fixed transform from the platform frame (m, rad)."""

    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.08)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def offset(self) -> np.ndarray:
        return np.asarray(self.offset_m, dtype=float)


def _rotate(angles: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """R(roll, pitch, yaw)·v with R = Rz·Ry·Rx, in plain floats: this runs per telemetry row."""
    roll, pitch, yaw = angles
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    x, y, z = v
    return (
        cy * cp * x + (cy * sp * sr - sy * cr) * y + (cy * sp * cr + sy * sr) * z,
        sy * cp * x + (sy * sp * sr + cy * cr) * y + (sy * sp * cr - cy * sr) * z,
        -sp * x + cp * sr * y + cp * cr * z,
    )


def tool_pose_from_platform(pose: Sequence[float], tool: ToolFrame) -> list[float]:
    """The tip's pose relative to its home pose, from the platform pose (both relative to home)."""
    o = tool.offset_m
    r = _rotate(pose[3:6], o)
    return [pose[0] + r[0] - o[0], pose[1] + r[1] - o[1], pose[2] + r[2] - o[2], *pose[3:6]]


def platform_pose_from_tool(tool_pose: Sequence[float], tool: ToolFrame) -> np.ndarray:
    """The platform pose that puts the tip at ``tool_pose`` (the inverse of the above)."""
    o = tool.offset_m
    r = _rotate(tool_pose[3:6], o)
    return np.array(
        [tool_pose[0] + o[0] - r[0], tool_pose[1] + o[1] - r[1], tool_pose[2] + o[2] - r[2], *tool_pose[3:6]]
    )


def tip_position(platform: Platform, pose: np.ndarray, tool: ToolFrame) -> np.ndarray:
    """The tip in the base frame (m): m + R·o, with m = [x, y, z + h0]."""
    pose = np.asarray(pose, dtype=float)
    return absolute_position(platform, pose) + rotation_matrix(*pose[3:6]) @ tool.offset


def pivot_pose(platform: Platform, pose: np.ndarray, centre_m: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """The platform pose after rotating it by R(angles) about ``centre_m`` (base frame, m)."""
    pose = np.asarray(pose, dtype=float)
    c = np.asarray(centre_m, dtype=float)
    dR = rotation_matrix(*np.asarray(angles_rad, dtype=float))
    m = absolute_position(platform, pose)
    m_new = c + dR @ (m - c)
    R_new = dR @ rotation_matrix(*pose[3:6])
    out = np.empty(6)
    out[:3] = m_new - absolute_position(platform, np.zeros(6))
    out[3:] = euler_from_matrix(R_new)
    return out


Sampler = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


class PivotLimits(Protocol):
    """The motion limits a pivot keeps (``core.safety.SafetyConfig`` has them)."""

    @property
    def max_linear_speed_m_s(self) -> float: ...
    @property
    def max_angular_speed_rad_s(self) -> float: ...
    @property
    def max_pivot_rate_rad_s(self) -> float: ...
    @property
    def max_linear_accel_m_s2(self) -> float: ...
    @property
    def max_angular_accel_rad_s2(self) -> float: ...


def pivot_sampler(
    platform: Platform,
    start_pose: np.ndarray,
    centre_m: np.ndarray,
    angles_rad: np.ndarray,
    duration_s: float,
) -> Sampler:
    """Pose, pose rate and pose acceleration of a pivot at time t ∈ [0, duration] (held after).

    The angle fraction follows a rest-to-rest min-jerk profile; rates come from central
    differences of the exact pose path (its curvature is small next to the step).
    """
    start = np.asarray(start_pose, dtype=float).copy()
    angles = np.asarray(angles_rad, dtype=float).copy()
    profile = QuinticMove.rest_to_rest(np.zeros(1), np.ones(1), duration_s)
    h = min(1e-3, duration_s / 100.0)

    def at(t: float) -> np.ndarray:
        s = float(profile.sample(t)[0][0])
        return pivot_pose(platform, start, centre_m, s * angles)

    def sample(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = at(t)
        p_minus, p_plus = at(t - h), at(t + h)
        return p, (p_plus - p_minus) / (2 * h), (p_plus - 2 * p + p_minus) / (h * h)

    return sample


def pivot_duration_s(
    angles_rad: np.ndarray,
    lever_m: float,
    max_speed: tuple[float, float],
    max_accel: tuple[float, float],
) -> float:
    """The shortest min-jerk duration that keeps a pivot within the motion limits.

    ``lever_m`` is the distance from the centre to the platform origin, which moves at lever·ω;
    ``max_speed`` and ``max_accel`` are (linear, angular) limits in m/s, rad/s and m/s², rad/s².
    """
    theta = float(np.max(np.abs(angles_rad)))
    distances = np.array([lever_m * theta, theta])
    return move_duration(distances, np.asarray(max_speed, dtype=float), np.asarray(max_accel, dtype=float))


def planned_pivot(
    platform: Platform, start_pose: np.ndarray, centre_m: np.ndarray, angles_rad: np.ndarray, limits: PivotLimits
) -> tuple[Sampler, float]:
    """The pivot the daemon runs for a ``pivot`` setpoint: its sampler and duration, as fast as
    ``limits`` (a ``core.safety.SafetyConfig``: linear/angular speed and acceleration, and the
    pivot rate) allow."""
    lever = float(np.linalg.norm(absolute_position(platform, start_pose) - np.asarray(centre_m, dtype=float)))
    duration = pivot_duration_s(
        angles_rad,
        lever,
        (limits.max_linear_speed_m_s, min(limits.max_angular_speed_rad_s, limits.max_pivot_rate_rad_s)),
        (limits.max_linear_accel_m_s2, limits.max_angular_accel_rad_s2),
    )
    return pivot_sampler(platform, start_pose, centre_m, angles_rad, duration), duration
