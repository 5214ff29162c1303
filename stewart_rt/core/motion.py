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
    f = lambda x: np.ascontiguousarray(x, dtype=np.float64)  # noqa: E731
    return float(_move_duration_kernel(f(delta), f(max_speed), f(max_accel), float(minimum_s)))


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
    c = np.empty((p0.shape[0], 6))
    _quintic_coeffs_into(p0, v0, a0, p1, T, c)
    return c


@njit(cache=True)
def _quintic_coeffs_into(p0, v0, a0, p1, T, c):  # pragma: no cover - compiled
    T2, T3 = T * T, T * T * T
    for i in range(p0.shape[0]):
        d = p1[i] - p0[i]
        c[i, 0] = p0[i]
        c[i, 1] = v0[i]
        c[i, 2] = a0[i] / 2.0
        c[i, 3] = (20 * d - 12 * v0[i] * T - 3 * a0[i] * T2) / (2 * T3)
        c[i, 4] = (-30 * d + 16 * v0[i] * T + 3 * a0[i] * T2) / (2 * T3 * T)
        c[i, 5] = (12 * d - 6 * v0[i] * T - a0[i] * T2) / (2 * T3 * T2)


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
    _quintic_peaks_into(c, T, samples, peak_v, peak_a)
    return peak_v, peak_a


@njit(cache=True)
def _quintic_peaks_into(c, T, samples, peak_v, peak_a):  # pragma: no cover - compiled
    for i in range(c.shape[0]):
        peak_v[i] = 0.0
        peak_a[i] = 0.0
    for k in range(samples):
        tau = T * k / (samples - 1)
        for i in range(c.shape[0]):
            v = c[i, 1] + tau * (2 * c[i, 2] + tau * (3 * c[i, 3] + tau * (4 * c[i, 4] + tau * 5 * c[i, 5])))
            a = 2 * c[i, 2] + tau * (6 * c[i, 3] + tau * (12 * c[i, 4] + tau * 20 * c[i, 5]))
            peak_v[i] = max(peak_v[i], abs(v))
            peak_a[i] = max(peak_a[i], abs(a))


@njit(cache=True)
def _move_duration_kernel(delta, max_speed, max_accel, minimum_s):  # pragma: no cover - compiled
    t = minimum_s
    for i in range(delta.shape[0]):
        d = abs(delta[i])
        t = max(t, MIN_JERK_PEAK_SPEED * d / max_speed[i], math.sqrt(MIN_JERK_PEAK_ACCEL * d / max_accel[i]))
    return t


@njit(cache=True)
def feasible_quintic(
    p0, v0, a0, p1, max_speed, max_accel, margin, accept, grow, tries, samples, coeffs
):  # pragma: no cover - compiled; held to the limits by tests/test_safety.py
    """The shortest quintic from (p0, v0, a0) to rest at p1 found inside the limits, into ``coeffs``;
    returns its duration.

    It starts from the rest-to-rest min-jerk duration at ``margin`` × the limits plus the time to
    brake from v0, and grows it by ``grow`` until the peaks (on ``samples`` points) are within
    ``accept`` × the limits, for at most ``tries``; else the best one tried. One compiled call:
    the search in numpy cost up to 0.3 ms a replan, and a stream of new targets replans every tick.
    """
    n = p0.shape[0]
    delta = np.empty(n)
    vmax = np.empty(n)
    amax = np.empty(n)
    stop = 0.0
    for i in range(n):
        delta[i] = p1[i] - p0[i]
        vmax[i] = max_speed[i] * margin
        amax[i] = max_accel[i] * margin
        stop = max(stop, abs(v0[i]) / amax[i])
    duration = _move_duration_kernel(delta, vmax, amax, 0.05) + stop
    peak_v = np.empty(n)
    peak_a = np.empty(n)
    best, best_excess = duration, math.inf
    for _ in range(tries):
        _quintic_coeffs_into(p0, v0, a0, p1, duration, coeffs)
        _quintic_peaks_into(coeffs, duration, samples, peak_v, peak_a)
        excess = 0.0
        for i in range(n):
            excess = max(excess, peak_v[i] / max_speed[i], peak_a[i] / max_accel[i])
        if excess <= accept:
            return duration
        if excess < best_excess:
            best, best_excess = duration, excess
        duration *= grow
    _quintic_coeffs_into(p0, v0, a0, p1, best, coeffs)
    return best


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
    feasible_quintic(z, z, z, np.ones(6), np.ones(6), np.ones(6), 0.95, 0.99, 1.25, 16, 65, np.empty((6, 6)))
    move_duration(np.ones(6), np.ones(6), np.ones(6))
    limited_step(z, z, z, 1e-3, 1e-3, np.ones(6), np.ones(6), True, np.empty(6))
