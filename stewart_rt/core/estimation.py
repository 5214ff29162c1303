"""The measured platform pose from measured actuator positions, every tick (docs/errata.md forward kinematics).

Newton iteration on eq. 2.18 / 2.43 seeded at the previous estimate: the pose moves little
between ticks, so one or two steps per tick keep the estimate converged (continuation). The
compiled kernels of :mod:`stewart_rt.core.reference` (q and J_x at a pose) and
:mod:`stewart_rt.core.dynamics` (6×6 inverse) do the work, so a tick costs a few µs;
:func:`stewart_rt.core.kinematics.forward_from_servo_angles` is the readable reference it is tested against.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from stewart_rt.core.dynamics import invert6
from stewart_rt.core.geometry import Platform
from stewart_rt.core.reference import ReferenceGenerator, reference_kernel


@njit(cache=True)
def newton_pose_kernel(
    q_measured, pose, iterations, base, anchors, beta, r_m, rod, h0, rotary, zero, q, s1, s2, J, Jd, Jinv
):  # pragma: no cover - compiled; covered through PoseEstimator tests
    """``iterations`` Newton steps X ← X + J_x⁻¹ (q_meas − q(X)) in place. Returns the last residual
    (max |q_meas − q(X)| before the last step), or −1 when q(X) or J_x is undefined."""
    residual = -1.0
    for _ in range(iterations):
        mask = reference_kernel(pose, zero, zero, base, anchors, beta, r_m, rod, h0, rotary, q, s1, s2, J, Jd)
        if mask != 0 or not invert6(J, Jinv):
            return -1.0
        residual = 0.0
        for i in range(6):
            d = q_measured[i] - q[i]
            if not math.isfinite(d):
                return -1.0
            residual = max(residual, abs(d))
            s1[i] = d
        for i in range(6):
            acc = 0.0
            for j in range(6):
                acc += Jinv[i, j] * s1[j]
            pose[i] += acc
    return residual


#: Rows of :attr:`PoseEstimator.work`: J_x, J̇_x and J_x⁻¹ (six rows each), q(X), two 6-vectors of
#: scratch, the estimate before this tick, zeros (the pose rates), and the residual (column 0).
_J, _JD, _JINV, _Q, _S1, _S2, _PREV, _ZERO, RESIDUAL_ROW = 0, 6, 12, 18, 19, 20, 21, 22, 23
WORK_ROWS = 24


@njit(cache=True)
def estimate_pose_kernel(
    q_measured, pose, iterations, base, anchors, beta, r_m, rod, h0, rotary, work
):  # pragma: no cover - compiled; covered through PoseEstimator tests and tests/test_step.py
    """One tick of the estimate, in place: ``iterations`` Newton steps from the last pose. If q(X)
    or J_x is undefined or the pose is no longer finite, the pose before the tick is restored and
    the residual is −1. The residual is returned and kept in ``work[RESIDUAL_ROW, 0]``."""
    prev = work[_PREV]
    for i in range(6):
        prev[i] = pose[i]
    r = newton_pose_kernel(
        q_measured, pose, iterations, base, anchors, beta, r_m, rod, h0, rotary, work[_ZERO], work[_Q],
        work[_S1], work[_S2], work[_J:_JD], work[_JD:_JINV], work[_JINV:_Q],
    )  # fmt: skip
    for i in range(6):
        if not math.isfinite(pose[i]):
            r = -1.0
    if r < 0:
        for i in range(6):
            pose[i] = prev[i]
        r = -1.0
    work[RESIDUAL_ROW, 0] = r
    return r


class PoseEstimator:
    """Tracks X from measured q (servo angles or leg lengths) by Newton steps from the last estimate.

    :meth:`update` runs one tick; the daemon runs the same kernel inside its compiled update
    (:meth:`stewart_rt.core.step.ControlStep.update_pose` with ``estimator``), then :meth:`record_tick`.
    """

    def __init__(self, platform: Platform, iterations: int = 2, start_pose: np.ndarray | None = None):
        self.iterations = iterations
        self.kernel_args = ReferenceGenerator(platform)._args  # the same per-platform constants
        self.pose = np.zeros(6) if start_pose is None else np.array(start_pose, dtype=float)
        self.residual = np.inf
        self.valid = False
        self.work = np.zeros((WORK_ROWS, 6))  # estimate_pose_kernel's scratch and result

    def reset(self, pose: np.ndarray) -> None:
        self.pose[:] = pose
        self.valid = False

    def update(self, q_measured: np.ndarray) -> np.ndarray:
        """One tick: refine the estimate towards q_measured. ``valid`` says whether it converged."""
        q = np.ascontiguousarray(q_measured, dtype=np.float64)
        estimate_pose_kernel(q, self.pose, self.iterations, *self.kernel_args, self.work)
        self.record_tick()
        return self.pose

    def record_tick(self) -> None:
        """Take the residual of the tick the kernel just ran: ``valid`` once within 1e-4."""
        r = float(self.work[RESIDUAL_ROW, 0])
        self.residual = np.inf if r < 0 else r
        self.valid = 0 <= r < 1e-4


#: How long a tracker takes to pull the actuator readings onto its poses (``controller.tracker_correction_s``).
DEFAULT_TRACKER_CORRECTION_S = 0.5
#: The most time one tracker pose may stand for (a 10 Hz tracker's spacing): after an outage the
#: next pose moves the correction by 1 − exp(−0.1/τ) of the way, 18 % at τ = 0.5 s.
MAX_POSE_GAP_S = 0.1


class TrackerFusion:
    """Actuator positions corrected by an external pose tracker (docs/control.md, "Tracker fusion").

    A complementary filter in actuator space. Every tick the board's reading q_m(t) passes
    through with a correction b: q̂(t) = q_m(t) + b. Each tracker pose X_s, taken at t_s (its
    stamp; it arrives a latency later), maps by eq. 2.18 / 2.43 to q_s and is compared with the
    reading that saw the same instant, kept in a short history (q_s by the compiled kernel of
    :mod:`stewart_rt.core.reference`, so a pose costs a few µs on the loop thread):
    b ← b + g·(q_s − q_m(t_s + sensor latency) − b), g = 1 − exp(−Δt/τ).

    So the tracker fixes what the actuator sensors get wrong slowly (pot calibration offsets,
    drift) over τ, while fast motion still comes from the sensors without the tracker's latency;
    comparing like-timed values keeps that latency from biasing b while the platform moves.
    Times are seconds on any one clock the caller keeps (the daemon: wall time).
    """

    def __init__(
        self,
        platform: Platform,
        correction_time_s: float = DEFAULT_TRACKER_CORRECTION_S,
        history_s: float = 0.25,
        capacity: int = 512,
        sensor_latency_s: float = 0.0,
    ):
        for name, value in (("correction_time_s", correction_time_s), ("history_s", history_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"tracker fusion {name}: must be a positive number of seconds, got {value!r}")
        if not (math.isfinite(sensor_latency_s) and sensor_latency_s >= 0):
            raise ValueError(f"tracker fusion sensor_latency_s: must be ≥ 0 s, got {sensor_latency_s!r}")
        self.platform = platform
        self._args = ReferenceGenerator(platform)._args  # eq. 2.18 / 2.43, compiled
        self._zero = np.zeros(6)
        self._q = np.empty(6)
        self._scratch = (np.empty(6), np.empty(6), np.empty((6, 6)), np.empty((6, 6)))
        self.correction_time_s = float(correction_time_s)
        self.history_s = float(history_s)
        self.sensor_latency_s = float(sensor_latency_s)
        self.correction = np.zeros(6)
        self._times = np.full(capacity, -np.inf)  # a ring of (time, reading), oldest overwritten
        self._readings = np.zeros((capacity, 6))
        self._head = 0
        self._count = 0
        self._last_stamp_s = -math.inf  # of the last pose used
        self._last_offered_s = -math.inf  # of the last pose offered, used or refused
        self.poses_used = 0
        self.poses_refused = 0

    def reset(self) -> None:
        """Forget the history and the correction (a new run)."""
        self.correction = np.zeros(6)
        self._forget_history()

    def _forget_history(self) -> None:
        self._times[:] = -np.inf
        self._count = 0
        self._last_stamp_s = -math.inf
        self._last_offered_s = -math.inf

    @classmethod
    def for_loop(
        cls,
        platform: Platform,
        correction_time_s: float,
        max_pose_age_s: float,
        rate_hz: float,
        sensor_latency_s: float = 0.0,
    ) -> TrackerFusion:
        """The fusion a loop at ``rate_hz`` runs: readings kept as long as a tracker pose may be old
        (``bus.pose_feedback_max_age_s``) plus two ticks, since a reading is stamped after the tick starts."""
        history = max_pose_age_s + 2.0 / rate_hz
        return cls(
            platform,
            correction_time_s,
            history_s=history,
            capacity=math.ceil(history * rate_hz) + 4,
            sensor_latency_s=sensor_latency_s,
        )

    def update(
        self, q_measured: np.ndarray, t_s: float, pose: np.ndarray | None = None, pose_stamp_s: float | None = None
    ) -> np.ndarray:
        """One tick: keep the reading taken at ``t_s``, correct by the tracker pose taken at
        ``pose_stamp_s`` if one is given (a pose offered before, used or refused, is skipped:
        the daemon offers the newest every tick), and return the corrected reading (a new array)."""
        if self._count and t_s < self._times[(self._head - 1) % self._times.size]:
            self._forget_history()  # the clock stepped back: kept readings no longer line up with stamps
        i = self._head
        self._times[i] = t_s
        self._readings[i] = q_measured
        self._head = (i + 1) % self._times.size
        self._count = min(self._count + 1, self._times.size)
        if pose is not None and pose_stamp_s is not None and pose_stamp_s != self._last_offered_s:
            self.add_tracker_pose(pose, pose_stamp_s)
        if self.poses_used == 0:
            return q_measured  # no tracker yet: the reading as it is
        return q_measured + self.correction

    def _oldest_time(self) -> float:
        return float(self._times[(self._head - self._count) % self._times.size])

    def _reading_at(self, t_s: float) -> np.ndarray | None:
        """The reading at ``t_s``, interpolated between the two around it; None outside the history."""
        size, newest = self._times.size, (self._head - 1) % self._times.size
        if self._count == 0:
            return None
        if t_s >= self._times[newest]:
            return self._readings[newest].copy()  # at or after the newest reading: hold it
        if t_s < self._times[newest] - self.history_s:
            return None
        newer = newest
        for back in range(1, self._count):  # newest first: a tracker's latency is a few ticks
            older = (newest - back) % size
            t_old = self._times[older]
            if t_old <= t_s:
                span = self._times[newer] - t_old
                w = 0.0 if span <= 0 else (t_s - t_old) / span
                return (1 - w) * self._readings[older] + w * self._readings[newer]
            newer = older
        return None

    def add_tracker_pose(self, pose: np.ndarray, stamp_s: float) -> bool:
        """Correct by one tracker pose taken at ``stamp_s``. False (and counted) when it cannot
        be used: not newer than the last, older than the history, non-finite or unreachable."""
        self._last_offered_s = stamp_s
        if not (math.isfinite(stamp_s) and stamp_s > self._last_stamp_s) or not np.all(np.isfinite(pose)):
            self.poses_refused += 1
            return False
        seen = self._reading_at(stamp_s + self.sensor_latency_s)
        x = np.ascontiguousarray(pose, dtype=np.float64)
        unreachable = reference_kernel(x, self._zero, self._zero, *self._args, self._q, *self._scratch)
        q_tracked = self._q
        if seen is None or unreachable != 0 or not np.all(np.isfinite(q_tracked)):
            self.poses_refused += 1
            return False
        # Δt since the last pose used (the first: since the oldest reading kept), at most
        # MAX_POSE_GAP_S, so one pose after a tracker outage moves b by a bounded share, not all of it
        since = self._last_stamp_s if math.isfinite(self._last_stamp_s) else self._oldest_time()
        dt = min(max(stamp_s - since, 0.0), MAX_POSE_GAP_S)
        gain = 1.0 - math.exp(-dt / self.correction_time_s)
        # a new array, not in place: status() reads it from another thread
        self.correction = self.correction + gain * (q_tracked - seen - self.correction)
        self._last_stamp_s = stamp_s
        self.poses_used += 1
        return True
