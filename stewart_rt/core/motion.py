"""Smooth, rate-limited moves between pose targets (the safety layer's motion shaping).

A move is a quintic (minimum-jerk) polynomial per pose axis from the current desired state
(p0, v0, a0) to rest at the target. Its duration is the shortest for which the rest-to-rest
min-jerk profile respects the velocity and acceleration limits: peak speed 1.875·D/T and peak
acceleration 5.7735·D/T² (Flash & Hogan 1985). Not in the thesis, which assumes feasible references.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

MIN_JERK_PEAK_SPEED = 1.875  # max of ds/dτ for s = 10τ³ − 15τ⁴ + 6τ⁵
MIN_JERK_PEAK_ACCEL = 5.773502691896258  # max of d²s/dτ², = 10/√3


def move_duration(delta: np.ndarray, max_speed: np.ndarray, max_accel: np.ndarray, minimum_s: float = 0.05) -> float:
    """Shortest min-jerk duration over all axes that keeps speed and acceleration within limits."""
    d = np.abs(delta)
    t_speed = MIN_JERK_PEAK_SPEED * d / max_speed
    t_accel = np.sqrt(MIN_JERK_PEAK_ACCEL * d / max_accel)
    return float(max(minimum_s, np.max(t_speed), np.max(t_accel)))


@dataclass(frozen=True)
class QuinticMove:
    """Quintic per axis from (p0, v0, a0) at t0 to (p1, 0, 0) at t0 + duration; holds p1 after."""

    t0: float
    duration_s: float
    coeffs: np.ndarray  # (6 axes, 6 powers)
    goal: np.ndarray

    @classmethod
    def plan(
        cls, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, p1: np.ndarray, duration_s: float, t0: float = 0.0
    ) -> QuinticMove:
        p0, v0, a0, p1 = (np.ascontiguousarray(x, dtype=np.float64) for x in (p0, v0, a0, p1))
        coeffs = _quintic_coeffs(p0, v0, a0, p1, float(duration_s))
        return cls(t0=t0, duration_s=float(duration_s), coeffs=coeffs, goal=p1.copy())

    @classmethod
    def rest_to_rest(cls, p0, p1, duration_s: float, t0: float = 0.0) -> QuinticMove:
        """The minimum-jerk move s = 10τ³ − 15τ⁴ + 6τ⁵ from rest at ``p0`` to rest at ``p1``.

        The one min-jerk in the code: motion shaping, built-in moves and the drivers' parking ramp.
        """
        if not duration_s > 0 or not math.isfinite(duration_s):
            raise ValueError(f"duration_s: must be a positive finite number, got {duration_s!r}")
        start = np.array(p0, dtype=float)
        rest = np.zeros_like(start)
        return cls.plan(start, rest, rest, np.array(p1, dtype=float), duration_s, t0)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose, pose rate and pose acceleration at time t."""
        tau = t - self.t0
        if tau >= self.duration_s:
            z = np.zeros_like(self.goal)
            return self.goal.copy(), z, z.copy()
        return _quintic_eval(self.coeffs, max(tau, 0.0))

    def peaks(self, samples: int = 65) -> tuple[np.ndarray, np.ndarray]:
        """Largest |velocity| and |acceleration| per axis over the move, on ``samples`` points
        (and both ends). Between points the error is O((T/samples)²); callers keep a margin."""
        return _quintic_peaks(self.coeffs, self.duration_s, samples)

    def done(self, t: float) -> bool:
        return t - self.t0 >= self.duration_s


# Compiled kernels: the supervisor plans (and checks) a move on the loop thread at every new
# target, where numpy's per-call overhead on six-element arrays cost ~100 µs a plan; compiled, a
# few µs. Like every kernel the loop calls, they keep the GIL (docs/architecture.md, "The GIL").


@njit(cache=True)
def _quintic_coeffs(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, p1: np.ndarray, T: float) -> np.ndarray:
    """Standard quintic boundary solution, per axis (end velocity and acceleration zero)."""
    n = p0.shape[0]
    c = np.empty((n, 6))
    T2, T3 = T * T, T * T * T
    for i in range(n):
        d = p1[i] - p0[i]
        c[i, 0] = p0[i]
        c[i, 1] = v0[i]
        c[i, 2] = a0[i] / 2.0
        c[i, 3] = (20 * d - 12 * v0[i] * T - 3 * a0[i] * T2) / (2 * T3)
        c[i, 4] = (-30 * d + 16 * v0[i] * T + 3 * a0[i] * T2) / (2 * T3 * T)
        c[i, 5] = (12 * d - 6 * v0[i] * T - a0[i] * T2) / (2 * T3 * T2)
    return c


@njit(cache=True)
def _quintic_eval(c: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = c.shape[0]
    p, v, a = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        p[i] = c[i, 0] + tau * (c[i, 1] + tau * (c[i, 2] + tau * (c[i, 3] + tau * (c[i, 4] + tau * c[i, 5]))))
        v[i] = c[i, 1] + tau * (2 * c[i, 2] + tau * (3 * c[i, 3] + tau * (4 * c[i, 4] + tau * 5 * c[i, 5])))
        a[i] = 2 * c[i, 2] + tau * (6 * c[i, 3] + tau * (12 * c[i, 4] + tau * 20 * c[i, 5]))
    return p, v, a


@njit(cache=True)
def _quintic_peaks(c: np.ndarray, T: float, samples: int) -> tuple[np.ndarray, np.ndarray]:
    n = c.shape[0]
    peak_v, peak_a = np.zeros(n), np.zeros(n)
    for k in range(samples):
        tau = T * k / (samples - 1)
        for i in range(n):
            v = c[i, 1] + tau * (2 * c[i, 2] + tau * (3 * c[i, 3] + tau * (4 * c[i, 4] + tau * 5 * c[i, 5])))
            a = 2 * c[i, 2] + tau * (6 * c[i, 3] + tau * (12 * c[i, 4] + tau * 20 * c[i, 5]))
            peak_v[i] = max(peak_v[i], abs(v))
            peak_a[i] = max(peak_a[i], abs(a))
    return peak_v, peak_a


@njit(cache=True)
def limited_step(p, p_prev, step_v_prev, dt, span, max_speed, max_accel, limit, out_step_v):  # pragma: no cover
    """The rate (p − p_prev)/dt of one tick's step into ``out_step_v``; with ``limit``, clamped
    inside ±max_speed and within max_accel·span of the last step's rate ``step_v_prev`` (if the
    last step was over the speed limit, braking as hard as allowed). Returns True if clamped.

    One compiled call per tick instead of a dozen numpy calls on 6-vectors (about 15 µs)."""
    clamped = False
    for i in range(p.shape[0]):
        sv = (p[i] - p_prev[i]) / dt
        if limit:
            dv = max_accel[i] * span
            lo_a = step_v_prev[i] - dv
            hi_a = step_v_prev[i] + dv
            lo = min(max(lo_a, -max_speed[i]), hi_a)
            hi = max(min(hi_a, max_speed[i]), lo_a)
            c = min(max(sv, lo), hi)  # np.clip's order: a bound below the other wins as the upper
            if c != sv:
                clamped = True
                sv = c
        out_step_v[i] = sv
    return clamped


def warm_up() -> None:
    """Load (or compile) the kernels now, not at the first replan inside the loop."""
    z = np.zeros(6)
    move = QuinticMove.plan(z, z, z, np.ones(6), 1.0)
    move.sample(0.5)
    move.peaks()
    limited_step(z, z, z, 1e-3, 1e-3, np.ones(6), np.ones(6), True, np.empty(6))
