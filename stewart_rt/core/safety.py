"""The safety layer: every setpoint is checked before it can move anything, and motion is shaped.

Pure logic with time passed in (no clocks, no I/O), so it is tested tick by tick.

- :class:`SetpointValidator`: finite numbers, inside the configured envelope, every leg reachable
  (real eq. 2.43 solution inside angle limits, or leg stroke eq. 2.61), condition number (eq. 2.58)
  under the limit, not stale, not out of order. A rejection names its reason.
- :class:`MotionSupervisor`: min-jerk, rate-limited moves to each accepted target, replanned from
  the current shaped state and checked tick by tick against the velocity and acceleration limits;
  a setpoint watchdog that holds, then homes; an e-stop that holds or relaxes and needs an explicit
  release; built-in trajectories entered through a min-jerk move to their start.
- :class:`EStopLatch`: engages are counted and never overwritten by a release that follows them.
- :class:`TrackerGate`: tracker poses are checked (stamp, envelope, jump, rate) before they may
  close the loop.
- :class:`RejectionSummary`: a flood of rejections becomes a counter and one event per period.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from stewart_rt.core.geometry import Platform
from stewart_rt.core.motion import QuinticMove, feasible_quintic, limited_step, warm_up
from stewart_rt.core.pwm import PulseMapper
from stewart_rt.core.reachability import ReachabilityChecker

AXES = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class SafetyConfig:
    """Setpoint checks and motion limits (pose relative to home, SI units)."""

    envelope_min: tuple[float, float, float, float, float, float] = (-0.03, -0.03, -0.025, -0.35, -0.35, -0.5)
    envelope_max: tuple[float, float, float, float, float, float] = (0.03, 0.03, 0.025, 0.35, 0.35, 0.5)
    condition_number_max: float = 50.0
    max_linear_speed_m_s: float = 0.10
    max_angular_speed_rad_s: float = 1.5
    max_linear_accel_m_s2: float = 1.0
    max_angular_accel_rad_s2: float = 15.0
    max_pivot_rate_rad_s: float = 0.2  # a pivot about the probe tip turns no faster (a gentle scan)
    watchdog_hold_s: float = 0.5  # setpoints older than this: hold the pose
    watchdog_home_s: float = 5.0  # and after this long without setpoints: move home
    setpoint_max_age_s: float = 1.0  # a setpoint (or an e-stop release) stamped older than this is stale
    estop_mode: str = "hold"  # hold | relax


#: A stamp further ahead of the daemon's clock than this is refused (setpoints, releases, tracker
#: poses): a far-future stamp would otherwise stay "fresh" for as long as it claims.
MAX_FUTURE_S = 0.25
#: How many publishers' sequence numbers the validator remembers (the least recently heard go first).
MAX_SOURCES = 256


class SetpointFields(Protocol):
    """What the validator reads of a setpoint (``stewart_rt.msgs.messages.Setpoint`` has these)."""

    pose: tuple[float, ...]
    velocity: tuple[float, ...] | None
    stamp_ns: int
    seq: int
    source: str


class Rejection(Exception):
    """A setpoint that was refused; ``reason`` is one of messages.REJECTION_REASONS."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason
        self.message = message


class SetpointValidator:
    """Checks setpoints against the envelope, reachability, conditioning, age and order."""

    def __init__(self, platform: Platform, safety: SafetyConfig, mapper: PulseMapper | None = None):
        self.platform = platform
        self.safety = safety
        self.mapper = mapper
        self.lo = np.asarray(safety.envelope_min, dtype=float)
        self.hi = np.asarray(safety.envelope_max, dtype=float)
        self._last_seq: OrderedDict[str, tuple[int, int]] = OrderedDict()  # source -> (seq, accepted ns)
        self._reachability = ReachabilityChecker(platform, mapper, safety.condition_number_max)

    def check_pose(self, pose: np.ndarray) -> None:
        """Raise :class:`Rejection` unless the pose is finite, in the envelope and reachable: one
        compiled verdict, put in words only for a refusal."""
        v = self._reachability.verdict(pose, self.lo, self.hi)
        if v.accepted:
            return
        if v.non_finite_axes:
            raise Rejection("non_finite", f"non-finite value in {', '.join(_axes(v.non_finite_axes))}")
        if v.outside_axes:
            parts = [
                f"{AXES[i]}={pose[i]:.4g} outside [{self.lo[i]:.4g}, {self.hi[i]:.4g}]"
                for i in range(6)
                if v.outside_axes >> i & 1
            ]
            raise Rejection("out_of_envelope", "out of envelope: " + "; ".join(parts))
        solved = not (v.no_solution_legs or v.outside_limits_legs or v.outside_stroke_legs)
        reason = "; ".join(self._reachability.reasons_of(v))
        raise Rejection("near_singular" if solved else "unreachable", reason)  # solved: only the conditioning failed

    def check(self, setpoint: SetpointFields, now_ns: int) -> np.ndarray:
        """Validate a decoded setpoint; returns the target pose or raises :class:`Rejection`.

        Ordering is per source and only inside the freshness window: once a source has been quiet
        for ``setpoint_max_age_s`` its sequence is forgotten (anything older would be stale
        anyway), so a forged huge seq blocks a source for at most that long. The table keeps at most
        :data:`MAX_SOURCES` sources.
        """
        pose = np.asarray(setpoint.pose, dtype=float)
        if setpoint.velocity is not None and not np.all(np.isfinite(setpoint.velocity)):
            raise Rejection("non_finite", "non-finite velocity")
        check_stamp(setpoint.stamp_ns, now_ns, self.safety.setpoint_max_age_s, "setpoint")
        window_ns = int(self.safety.setpoint_max_age_s * 1e9)
        entry = self._last_seq.get(setpoint.source)
        if entry is not None and now_ns - entry[1] <= window_ns and setpoint.seq <= entry[0]:
            raise Rejection("out_of_order", f"out of order: seq {setpoint.seq} after {entry[0]} from this source")
        self.check_pose(pose)
        self._remember(setpoint.source, setpoint.seq, now_ns)
        return pose

    def _remember(self, source: str, seq: int, now_ns: int) -> None:
        table = self._last_seq
        table[source] = (seq, now_ns)
        table.move_to_end(source)
        while len(table) > MAX_SOURCES:
            table.popitem(last=False)

    @property
    def sources(self) -> int:
        """How many sources' sequences are remembered now."""
        return len(self._last_seq)


def _axes(bits: int) -> list[str]:
    return [AXES[i] for i in range(6) if bits >> i & 1]


def check_stamp(stamp_ns: int, now_ns: int, max_age_s: float, what: str) -> None:
    """Raise ``stale`` unless the stamp is set, at most ``max_age_s`` old and at most
    :data:`MAX_FUTURE_S` ahead (a stamp of 0 no longer skips the check)."""
    if stamp_ns <= 0:
        raise Rejection("stale", f"{what} has no stamp (stamp_ns 0)")
    age_s = (now_ns - stamp_ns) * 1e-9
    if age_s > max_age_s:
        raise Rejection("stale", f"stale: {what} stamped {age_s:.3g} s ago (limit {max_age_s:g} s)")
    if age_s < -MAX_FUTURE_S:
        raise Rejection("stale", f"{what} stamped {-age_s:.3g} s in the future: check the publisher's clock")


Sampler = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass
class SupervisorEvent:
    kind: str  # watchdog | estop | release | mode | info
    message: str


class MotionSupervisor:
    """Turns targets, trajectories, the watchdog and the e-stop into a smooth desired pose.

    States: ``running`` (moving to or holding a commanded target, or on a trajectory),
    ``holding`` (watchdog: setpoints went stale), ``homing`` (watchdog: long silence),
    ``estop`` (engaged; needs :meth:`release`).

    Motion limits hold at every tick for any sequence of targets. A new target starts its quintic
    at the time and state of the last sample (position, velocity and acceleration continuous, no
    frozen tick), with the shortest duration whose whole profile stays inside the limits
    (:meth:`QuinticMove.peaks`). Each sample is then checked as the loop sees it: the per-tick
    velocity ``(p_k − p_{k−1}) / dt_k`` and acceleration ``2 (v_k − v_{k−1}) / (dt_k + dt_{k−1})``
    (the second divided difference, which equals the acceleration somewhere on the interval for a
    smooth reference) must be inside the limits; if a replan from an extreme state has no feasible
    quintic, the step is clamped to the limits and the move replanned from the clamped state
    (``limited_steps`` counts it). Built-in trajectories are followed as they are, and an e-stop
    in hold mode stops the reference at once (a deliberate exception).
    """

    #: Moves are planned to this share of the limits, so that sampling and rounding stay inside.
    PLAN_MARGIN = 0.95

    def __init__(self, safety: SafetyConfig, home: np.ndarray | None = None):
        self.safety = safety
        self.home = np.zeros(6) if home is None else np.asarray(home, dtype=float)
        self.max_speed = np.array([safety.max_linear_speed_m_s] * 3 + [safety.max_angular_speed_rad_s] * 3)
        self.max_accel = np.array([safety.max_linear_accel_m_s2] * 3 + [safety.max_angular_accel_rad_s2] * 3)
        self.state = "running"
        self.relaxed = False
        self._p = self.home.copy()
        self._v = np.zeros(6)
        self._a = np.zeros(6)
        self._t: float | None = None  # time of the last sample
        self._step_v = np.zeros(6)  # per-tick velocity of the last step
        self._step_dt = 0.0  # and its length
        self.limited_steps = 0
        self.target = self.home.copy()
        self._move: QuinticMove | None = None
        self._trajectory: Sampler | None = None
        self._trajectory_t0 = 0.0
        self._trajectory_validate: Callable[[np.ndarray], None] | None = None
        self._trajectory_duration_s: float | None = None
        self._last_setpoint_s: float | None = None
        self.events: list[SupervisorEvent] = []
        warm_up()  # the compiled planner, before any loop runs

    # -- inputs --------------------------------------------------------------------------
    def reset(self, pose: np.ndarray) -> None:
        """Start from a measured pose at rest (bumpless start)."""
        self._p = np.asarray(pose, dtype=float).copy()
        self._v = np.zeros(6)
        self._a = np.zeros(6)
        self._step_v = np.zeros(6)
        self.target = self._p.copy()
        self._move = None

    def set_target(self, pose: np.ndarray, now_s: float) -> bool:
        """Move to an accepted target; ignored (False) while the e-stop is engaged."""
        self._last_setpoint_s = now_s
        if self.state == "estop":
            return False
        resumed = self.state in ("holding", "homing")
        if resumed:
            self.events.append(SupervisorEvent("watchdog", "setpoints resumed"))
        self.state = "running"
        goal = np.asarray(pose, dtype=float)
        if self._trajectory is None and not resumed and np.array_equal(goal, self.target):
            return True  # the same target again (a stream at a fixed pose): keep the move going
        self._trajectory = None
        self._plan(goal, now_s)
        return True

    def hold(self, pose: np.ndarray, now_s: float) -> bool:
        """Move to ``pose`` and hold it without starting a remote session (no watchdog yet)."""
        moved = self.set_target(pose, now_s)
        self._last_setpoint_s = None
        return moved

    def move_remaining_s(self, now_s: float) -> float:
        """Seconds until the current move ends (0 when none is under way)."""
        if self._move is None:
            return 0.0
        return max(0.0, self._move.t0 + self._move.duration_s - now_s)

    def start_trajectory(
        self,
        sampler: Sampler,
        now_s: float,
        validate: Callable[[np.ndarray], None] | None = None,
        duration_s: float | None = None,
    ) -> None:
        """Follow ``sampler(t)`` after a min-jerk approach to its start pose.

        With ``duration_s`` (a one-shot move such as a pivot) the end pose becomes an ordinary
        held target when it is reached, and the setpoint watchdog runs again from then.
        """
        start, _, _ = sampler(0.0)
        self._plan(start, now_s)
        self._trajectory = sampler
        self._trajectory_t0 = self._move.t0 + self._move.duration_s if self._move else now_s
        self._trajectory_validate = validate
        self._trajectory_duration_s = duration_s

    def engage_estop(self, now_s: float, reason: str = "") -> None:
        if self.state == "estop":
            return
        self.state = "estop"
        self._trajectory = None
        self._move = None
        self._v = np.zeros(6)
        self._a = np.zeros(6)
        self.target = self._p.copy()
        self.relaxed = self.safety.estop_mode == "relax"
        self.events.append(SupervisorEvent("estop", f"e-stop engaged ({self.safety.estop_mode}) {reason}".strip()))

    def release(self, now_s: float, actual_pose: np.ndarray | None = None) -> bool:
        """Release the e-stop: resume from where the platform is (no jump to an old target)."""
        if self.state != "estop":
            return False
        if actual_pose is not None:
            self.reset(actual_pose)
        self.state = "running"
        self.relaxed = False
        self._last_setpoint_s = None
        self.events.append(SupervisorEvent("release", "e-stop released"))
        return True

    # -- output --------------------------------------------------------------------------
    def current(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The last sample (pose, rate, acceleration), without advancing time."""
        return self._p, self._v, self._a

    def sample(self, now_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired pose, pose rate and acceleration at ``now_s``; runs the watchdog."""
        if self._t is not None and now_s <= self._t:
            return self._p, self._v, self._a  # the same instant again (or a clock step back): no motion
        self._watchdog(now_s)
        if self.state == "estop":
            self._step(self._p, np.zeros(6), np.zeros(6), now_s, limit=False)
            return self._p, self._v, self._a
        if self._trajectory is not None and now_s >= self._trajectory_t0:
            p, v, a = self._trajectory(now_s - self._trajectory_t0)
            try:
                if self._trajectory_validate is not None:
                    self._trajectory_validate(p)
            except Rejection as exc:
                self.events.append(SupervisorEvent("info", f"trajectory stopped: {exc.message}"))
                self._trajectory = None
                self._plan(self._p, now_s)
            else:
                self._step(p, v, a, now_s, limit=False)
                self.target = p
                if (
                    self._trajectory_duration_s is not None
                    and now_s - self._trajectory_t0 >= self._trajectory_duration_s
                ):
                    self._trajectory = None  # a one-shot move ended: hold its end pose as a target
                    self._move = None  # the approach move is long done; never fall back to it
                    self._v, self._a = np.zeros(6), np.zeros(6)
                    self.target = np.array(p, dtype=float)
                    self._last_setpoint_s = now_s
                return self._p, self._v, self._a
        move = self._move
        if move is not None:
            p, v, a = move.sample(now_s)
            self._step(p, v, a, now_s, limit=True)
            if self._move is move and move.done(now_s):  # (a clamped step may have replanned)
                self._move = None
        else:
            self._step(self._p, np.zeros(6), np.zeros(6), now_s, limit=True)
        return self._p, self._v, self._a

    # -- internals -----------------------------------------------------------------------
    def _step(self, p: np.ndarray, v: np.ndarray, a: np.ndarray, now_s: float, *, limit: bool) -> None:
        """Take the sample at ``now_s``; with ``limit``, keep the per-tick rates inside the limits."""
        if self._t is None:
            self._p, self._v, self._a, self._t = np.array(p, dtype=float), np.asarray(v), np.asarray(a), now_s
            self._step_v = np.zeros(6)
            self._step_dt = 0.0
            return
        dt = now_s - self._t
        span = 0.5 * (dt + (self._step_dt or dt))
        step_v = np.empty(6)
        # Inside both the speed and the acceleration bounds; if the last step was faster than
        # the speed limit (after a trajectory), brake as hard as allowed.
        clamped = limited_step(
            np.ascontiguousarray(p, dtype=float),
            self._p,
            self._step_v,
            dt,
            span,
            self.max_speed,
            self.max_accel,
            limit,
            step_v,
        )
        if clamped:
            self.limited_steps += 1
            a = (step_v - self._step_v) / span
            v = step_v
            p = self._p + step_v * dt
            self._p, self._v, self._a = p, v, a
            self._move = self._feasible_move(self.target, now_s)
        self._p, self._v, self._a = np.array(p, dtype=float), np.asarray(v), np.asarray(a)
        self._step_v, self._step_dt, self._t = step_v, dt, now_s

    def _plan(self, goal: np.ndarray, now_s: float) -> None:
        # From the state of the last sample, at its time: the next sample is already on the new move.
        t0 = self._t if self._t is not None else now_s
        self._move = self._feasible_move(goal, t0)
        self.target = np.array(goal, dtype=float)

    def _feasible_move(self, goal: np.ndarray, t0: float) -> QuinticMove:
        """The shortest quintic from the current state to rest at ``goal`` found inside the limits
        (from the limits × PLAN_MARGIN plus the time to brake, ×1.25 until within 0.99 of them)."""
        # C-contiguous float64 always: another layout would compile a new kernel inside the loop.
        p0, v0, a0, goal = (np.ascontiguousarray(x, dtype=np.float64) for x in (self._p, self._v, self._a, goal))
        coeffs = np.empty((goal.shape[0], 6))
        vmax, amax = self.max_speed, self.max_accel
        duration = feasible_quintic(p0, v0, a0, goal, vmax, amax, self.PLAN_MARGIN, 0.99, 1.25, 16, 65, coeffs)
        # If no duration tried was within 0.99, this is the best one: the per-tick check in _step keeps the limits.
        return QuinticMove(t0=t0, duration_s=float(duration), coeffs=coeffs, goal=goal.copy())

    def _watchdog(self, now_s: float) -> None:
        if self._last_setpoint_s is None or self.state == "estop" or self._trajectory is not None:
            return
        silent = now_s - self._last_setpoint_s
        if self.state == "running" and silent > self.safety.watchdog_hold_s:
            self.state = "holding"
            if self._move is not None:
                self._plan(self._p, now_s)  # stop where we are, smoothly
            self.events.append(SupervisorEvent("watchdog", f"no setpoint for {silent:.2f} s: holding"))
        if self.state == "holding" and silent > self.safety.watchdog_home_s:
            self.state = "homing"
            self._plan(self.home, now_s)
            self.events.append(SupervisorEvent("watchdog", f"no setpoint for {silent:.2f} s: moving home"))


class EStopLatch:
    """E-stop commands from a receive thread to the loop, where no engage is ever lost.

    Engages are counted (never overwritten); a release records how many engages its sender could
    have seen. Each :meth:`poll` on the loop thread returns at most one action: an engage first,
    whenever one arrived since the last poll; a release only if no engage arrived after it and the
    loop has already acted on every engage before it. So an engage followed at once by a release
    is latched for at least one tick and then released, while a release that raced ahead of an
    engage is dropped (with ``ignored``). One writer (the receive path) and one reader (the loop);
    each field is a single reference swap under the GIL.
    """

    def __init__(self) -> None:
        self._engages = 0  # written by the receive path only
        self._engage_reason = ""
        self._release: tuple[int, str] | None = None
        self._acted_engages = 0  # read by the loop only
        self._acted_release: tuple[int, str] | None = None

    def engage(self, reason: str = "") -> None:
        self._engage_reason = reason
        self._engages += 1

    def release(self, reason: str = "") -> None:
        self._release = (self._engages, reason)

    @property
    def engage_pending(self) -> bool:
        """An engage arrived that the loop has not acted on yet."""
        return self._engages != self._acted_engages

    @property
    def poll_idle(self) -> bool:
        """The loop has acted on every engage and release that arrived so far."""
        return not self.engage_pending and self._release is self._acted_release

    def poll(self) -> tuple[str, str] | None:
        """``("engage", reason)``, ``("release", reason)``, ``("ignored", why)`` or None."""
        engages = self._engages
        if engages != self._acted_engages:
            self._acted_engages = engages
            return "engage", self._engage_reason
        release = self._release
        if release is None or release is self._acted_release:
            return None
        self._acted_release = release
        if release[0] != engages:
            return "ignored", "release ignored: an e-stop was engaged after it was sent"
        return "release", release[1]


@dataclass
class TrackerGate:
    """Checks external tracker poses before they may close the loop (issue 16, item 7).

    A pose is accepted if its stamp is set, at most ``max_age_s`` old and at most
    :data:`MAX_FUTURE_S` ahead, newer than the last one, finite and inside the envelope widened by
    ``envelope_margin``, and within a plausible jump of the last accepted pose (the speed limits
    times the stamp gap, times ``jump_factor``, plus ``jump_floor``). The tracker may arm closed
    loop only while it is *live*: at least ``min_poses`` accepted poses in the last ``window_s``
    (so at ``min_poses / window_s`` Hz or more) with no implausible pose among them.
    """

    lo: np.ndarray
    hi: np.ndarray
    max_speed: np.ndarray
    max_age_s: float
    envelope_margin: float = 0.5
    jump_factor: float = 3.0
    jump_floor: np.ndarray = field(default_factory=lambda: np.array([0.002] * 3 + [0.02] * 3))
    min_poses: int = 10
    window_s: float = 0.5
    _stamps: list[int] = field(default_factory=list)
    _last: np.ndarray | None = None
    _last_stamp: int = 0

    @classmethod
    def for_safety(cls, safety: SafetyConfig, max_age_s: float) -> TrackerGate:
        sup = MotionSupervisor(safety)
        return cls(np.asarray(safety.envelope_min), np.asarray(safety.envelope_max), sup.max_speed, max_age_s)

    def accept(self, pose: np.ndarray, stamp_ns: int, now_ns: int) -> np.ndarray:
        """Return the pose if plausible, else raise :class:`Rejection` (and stop being live)."""
        check_stamp(stamp_ns, now_ns, self.max_age_s, "tracker pose")
        if stamp_ns <= self._last_stamp:
            raise Rejection("out_of_order", "tracker pose not newer than the last one")
        pose = np.asarray(pose, dtype=float)
        if not np.all(np.isfinite(pose)):
            raise Rejection("non_finite", "non-finite tracker pose")
        width = self.hi - self.lo
        if np.any(pose < self.lo - self.envelope_margin * width) or np.any(
            pose > self.hi + self.envelope_margin * width
        ):
            self._stamps.clear()
            raise Rejection("out_of_envelope", "tracker pose far outside the envelope")
        if self._last is not None:
            gap_s = (stamp_ns - self._last_stamp) * 1e-9
            allowed = self.max_speed * self.jump_factor * gap_s + self.jump_floor
            if np.any(np.abs(pose - self._last) > allowed):
                self._stamps.clear()
                self._last, self._last_stamp = pose, stamp_ns
                raise Rejection("invalid", "tracker pose jumped further than the platform can move")
        self._last, self._last_stamp = pose, stamp_ns
        self._stamps.append(stamp_ns)
        if len(self._stamps) > 4 * self.min_poses:
            del self._stamps[: len(self._stamps) - 2 * self.min_poses]
        return pose

    def live(self, now_ns: int) -> bool:
        """Enough recent, consistent poses to trust the tracker for closed loop."""
        since = now_ns - int(self.window_s * 1e9)
        return sum(1 for s in self._stamps if s >= since) >= self.min_poses


class RejectionSummary:
    """Aggregates rejections: the first of a quiet spell is reported at once, later ones are
    counted and summed up in one event per ``period_s`` (time passed in, ns)."""

    def __init__(self, period_s: float = 1.0):
        self.period_ns = int(period_s * 1e9)
        self.total = 0
        self._pending: dict[str, int] = {}
        self._last_report_ns: int | None = None
        self._last_message = ""

    def add(self, reason: str, message: str, now_ns: int) -> str | None:
        """Count one rejection; returns the text of an event to publish now, if any."""
        self.total += 1
        self._last_message = message
        quiet = self._last_report_ns is None or now_ns - self._last_report_ns >= self.period_ns
        if quiet and not self._pending:
            self._last_report_ns = now_ns
            return message
        self._pending[reason] = self._pending.get(reason, 0) + 1
        return self.flush(now_ns)

    def flush(self, now_ns: int, force: bool = False) -> str | None:
        """The summary of what was counted since the last report, once a period has passed."""
        if not self._pending or not (
            force or self._last_report_ns is None or now_ns - self._last_report_ns >= self.period_ns
        ):
            return None
        n = sum(self._pending.values())
        parts = ", ".join(f"{r} {k}" for r, k in sorted(self._pending.items(), key=lambda x: -x[1]))
        text = f"{n} more rejections ({parts}); last: {self._last_message}"
        self._pending.clear()
        self._last_report_ns = now_ns
        return text[:400]
