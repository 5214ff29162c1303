"""Pose trajectories with analytic rates and accelerations (thesis eq. 4.1, Figs 2.10–2.12, docs/control.md).

Every trajectory returns ``(pose, pose_rate, pose_acc)``: X = [x, y, z, roll, pitch, yaw]
relative to home (docs/conventions.md) and its first and second time derivatives. Derivatives are exact:
each coordinate is built from value/rate/acceleration triples ("jets") with the product and
chain rules, in plain ``math`` on floats so one sample costs a few µs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from stewart_rt.core.geometry import Platform
from stewart_rt.core.kinematics import as_pose
from stewart_rt.core.safety import SafetyConfig
from stewart_rt.core.tool import ToolFrame, planned_pivot, tip_position

Jet = tuple[float, float, float]  # value, first derivative, second derivative


def _mul(a: Jet, b: Jet) -> Jet:
    return (a[0] * b[0], a[1] * b[0] + a[0] * b[1], a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2])


def _sin(u: Jet) -> Jet:
    s, c = math.sin(u[0]), math.cos(u[0])
    return (s, c * u[1], -s * u[1] * u[1] + c * u[2])


def _cos(u: Jet) -> Jet:
    s, c = math.sin(u[0]), math.cos(u[0])
    return (c, -s * u[1], -c * u[1] * u[1] - s * u[2])


def _ramp_in(t: float) -> Jet:
    """(1 − e^{−πt}), the smooth start every thesis trajectory uses."""
    e = math.exp(-math.pi * t)
    return (1.0 - e, math.pi * e, -math.pi * math.pi * e)


def _ramped_wave(amplitude: float, omega: float, t: float, wave: Callable[[Jet], Jet]) -> Jet:
    """a(1 − e^{−πt})·wave(ωt)."""
    w = _mul(_ramp_in(t), wave((omega * t, omega, 0.0)))
    return (amplitude * w[0], amplitude * w[1], amplitude * w[2])


def _wave(amplitude: float, omega: float, t: float, wave: Callable[[Jet], Jet]) -> Jet:
    w = wave((omega * t, omega, 0.0))
    return (amplitude * w[0], amplitude * w[1], amplitude * w[2])


def _heave_4_1(t: float) -> Jet:
    """z of eq. 4.1 centred on home (docs/control.md): 0.02/(1 + 0.9t)·sin(2πt(0.1 + 5.9t)/10.5)."""
    k = 2.0 * math.pi / 10.5
    phase = (k * (0.1 * t + 5.9 * t * t), k * (0.1 + 11.8 * t), k * 11.8)
    d = 1.0 + 0.9 * t
    decay = (0.02 / d, -0.02 * 0.9 / (d * d), 2.0 * 0.02 * 0.81 / (d * d * d))
    return _mul(decay, _sin(phase))


_ZERO: Jet = (0.0, 0.0, 0.0)


def _stack(jets: list[Jet]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.array(jets)
    return a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy()


def _thesis_4_1(t: float) -> list[Jet]:
    """Eq. 4.1 read as docs/control.md: circle 0.5 m at 1.88π rad/s, heave about home, pitch 0.5 rad, yaw 0.3°."""
    return [
        _ramped_wave(0.5, 1.88 * math.pi, t, _cos),
        _ramped_wave(0.5, 1.88 * math.pi, t, _sin),
        _heave_4_1(t),
        _ZERO,
        _ramped_wave(0.5, 0.86 * math.pi, t, _sin),
        _ramped_wave(math.radians(0.3), 0.74 * math.pi, t, _sin),
    ]


def _fig_2_10_position(t: float) -> list[Jet]:
    return [
        _ramped_wave(0.018, 0.38 * math.pi, t, _cos),
        _ramped_wave(0.019, 0.18 * math.pi, t, _sin),
        _wave(0.014, 0.28 * math.pi, t, _cos),
    ]


def _fig_2_10(t: float) -> list[Jet]:
    """Fig. 2.10: position only (m_x, m_y, m_z as printed, offsets from home)."""
    return [*_fig_2_10_position(t), _ZERO, _ZERO, _ZERO]


def _fig_2_11(t: float) -> list[Jet]:
    """Fig. 2.11: orientation only, rad."""
    return [
        _ZERO,
        _ZERO,
        _ZERO,
        _ramped_wave(0.24, 0.26 * math.pi, t, _sin),
        _ramped_wave(0.15, 0.26 * math.pi, t, _cos),
        _ramped_wave(0.13, 0.28 * math.pi, t, _cos),
    ]


def _fig_2_12(t: float) -> list[Jet]:
    """Fig. 2.12: Fig. 2.10's position with small orientation waves."""
    return [
        *_fig_2_10_position(t),
        _ramped_wave(0.018, 0.26 * math.pi, t, _sin),
        _ramped_wave(0.048, 0.26 * math.pi, t, _cos),
        _ramped_wave(0.015, 0.78 * math.pi, t, _sin),
    ]


@dataclass(frozen=True)
class Trajectory:
    """A named pose trajectory; ``sample(t)`` gives pose, pose rate and pose acceleration."""

    name: str
    description: str
    _fn: Callable[[float], list[Jet]]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _stack(self._fn(float(t)))


@dataclass(frozen=True)
class Hold:
    """Hold one pose (default home): zero rate and acceleration."""

    pose: np.ndarray
    name: str = "hold"
    description: str = "hold a fixed pose (default home)"

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        del t
        return self.pose.copy(), np.zeros(6), np.zeros(6)


@dataclass(frozen=True)
class Pivot:
    """Home for ``start_s``, then a pivot by ``angles_rad`` about the probe tip at home, then hold.

    The motion is the daemon's own for a ``pivot`` setpoint (``core.tool.planned_pivot``: min-jerk,
    as fast as the default safety limits and pivot rate allow), about the default tool frame's tip.
    Deviation from this module's exact jets: the pivot's rates are central differences of its
    exact pose path, as the daemon's are.
    """

    name: str
    description: str
    angles_rad: tuple[float, float, float]
    start_s: float
    _sample: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]

    @classmethod
    def about_default_tip(
        cls,
        platform: Platform,
        name: str,
        description: str,
        angles_deg: tuple[float, float, float],
        start_s: float = 1.0,
    ) -> Pivot:
        angles = np.radians(np.asarray(angles_deg, dtype=float))
        centre = tip_position(platform, np.zeros(6), ToolFrame())
        sampler, _ = planned_pivot(platform, np.zeros(6), centre, angles, SafetyConfig())
        return cls(name, description, (float(angles[0]), float(angles[1]), float(angles[2])), float(start_s), sampler)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = float(t) - self.start_s
        if tau <= 0.0:  # at rest at home (the sampler's central difference would straddle the start)
            return np.zeros(6), np.zeros(6), np.zeros(6)
        return self._sample(tau)


#: Pivots about the probe tip (issue: remote centre of motion): degrees of roll, pitch, yaw.
_PIVOTS: dict[str, tuple[float, float, float]] = {"pivot-roll-10": (10.0, 0.0, 0.0), "pivot-pitch-15": (0.0, 15.0, 0.0)}

TRAJECTORIES: dict[str, str] = {
    "thesis-4.1": "eq. 4.1 as docs/control.md reads it (circle 0.5 m, heave about home, pitch 0.5 rad, yaw 0.3°)",
    "fig-2.10": "Fig. 2.10: translation only (18/19/14 mm waves)",
    "fig-2.11": "Fig. 2.11: rotation only (0.24/0.15/0.13 rad waves)",
    "fig-2.12": "Fig. 2.12: translation plus small rotations",
    "pivot-roll-10": "after 1 s at home, a 10° roll pivot about the probe tip (the daemon's pivot motion)",
    "pivot-pitch-15": "after 1 s at home, a 15° pitch pivot about the probe tip (the daemon's pivot motion)",
    "hold": "hold a fixed pose (default home)",
}

_FUNCTIONS = {"thesis-4.1": _thesis_4_1, "fig-2.10": _fig_2_10, "fig-2.11": _fig_2_11, "fig-2.12": _fig_2_12}


def make_trajectory(name: str, platform: Platform | None = None, pose=None) -> Trajectory | Hold | Pivot:
    """A built-in trajectory by name (see :data:`TRAJECTORIES`); ``pose`` is the target of "hold".

    The waves and holds are pose offsets from home, the same for any platform; a pivot turns about
    the probe tip, so it needs the ``platform``.
    """
    if name == "hold":
        return Hold(np.zeros(6) if pose is None else as_pose(pose).copy())
    if name in _PIVOTS:
        if platform is None:
            raise ValueError(f"trajectory {name!r}: a pivot needs the platform it turns")
        return Pivot.about_default_tip(platform, name, TRAJECTORIES[name], _PIVOTS[name])
    if name not in _FUNCTIONS:
        raise ValueError(f"trajectory: unknown name {name!r} (expected one of {', '.join(TRAJECTORIES)})")
    return Trajectory(name, TRAJECTORIES[name], _FUNCTIONS[name])
