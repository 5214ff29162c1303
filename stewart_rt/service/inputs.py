"""The receive side of the daemon's ports: what comes in from the bus, checked before the loop sees it.

Runs on the bus's intake threads (one per input key), never on the loop thread. Every input is
bounded before it is decoded (:data:`~stewart_rt.msgs.messages.MAX_INPUT_PAYLOAD_BYTES`), then
validated, then handed over through :mod:`stewart_rt.rt.handoff` or the :class:`~stewart_rt.core.safety.EStopLatch`:

- setpoints: decode, :class:`~stewart_rt.core.safety.SetpointValidator`, newest-wins box;
- e-stop engages (``cmd/estop``): always taken, whatever their stamp, and latched so that a
  release right behind them cannot cancel them before the loop acted;
- releases (``cmd/release``): only fresh ones (stamped, at most ``safety.setpoint_max_age_s`` old);
  a release on ``cmd/estop`` is refused, so an ACL on ``cmd/release`` decides who may release;
- tracker poses: :class:`~stewart_rt.core.safety.TrackerGate` (stamp bounds, envelope, jumps),
  and a pose may close the loop only while the tracker is live (enough recent poses).

Rejections are counted one by one but reported as events at most once per second with a
summary (:class:`~stewart_rt.core.safety.RejectionSummary`), so a flood cannot push fault and
e-stop events out of the event ring that the bus and the MCAP recorder read.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from stewart_rt.core.safety import (
    EStopLatch,
    Rejection,
    RejectionSummary,
    SafetyConfig,
    SetpointValidator,
    TrackerGate,
    check_stamp,
)
from stewart_rt.msgs.messages import (
    MAX_INPUT_PAYLOAD_BYTES,
    Counters,
    EStop,
    Event,
    MessageError,
    PoseMeasured,
    Setpoint,
    decode,
)
from stewart_rt.rt.handoff import EventRing, LatestBox


@dataclass
class Target:
    """An accepted setpoint on its way to the loop."""

    pose: np.ndarray
    seq: int
    received_ns: int
    sampler: Any = None  # a one-shot move (a pivot) to follow instead of a min-jerk move to ``pose``
    duration_s: float = 0.0


#: Turns a decoded setpoint into its checked platform target: (pose, sampler or None, duration).
Resolver = Callable[[Setpoint, int], tuple[np.ndarray, Any, float]]


@dataclass
class TrackerSample:
    """An accepted tracker pose; ``live`` says the tracker was live when it arrived."""

    pose: np.ndarray
    stamp_ns: int
    live: bool


class CommandInputs:
    """Decodes, bounds and validates every input; hands setpoints, e-stops and poses to the loop."""

    def __init__(
        self,
        safety: SafetyConfig,
        validator: SetpointValidator,
        events: EventRing,
        counters: Counters,
        *,
        pose_max_age_s: float,
        tick: Callable[[], int] = lambda: 0,
        estopped: Callable[[], bool] = lambda: False,
        wall_ns: Callable[[], int] = time.time_ns,
        resolve: Resolver | None = None,
    ):
        self.safety = safety
        self.validator = validator
        self.events = events
        self.counters = counters
        self.pose_max_age_s = pose_max_age_s
        self._tick = tick
        self._estopped = estopped
        self._wall_ns = wall_ns
        self._resolve: Resolver = resolve or (lambda sp, now: (validator.check(sp, now), None, 0.0))
        self.setpoints: LatestBox[Target] = LatestBox()
        self.estop = EStopLatch()
        self.tracker: LatestBox[TrackerSample] = LatestBox()
        # The gate takes poses up to the setpoint age (a loaded intake must not starve liveness);
        # the loop uses one only while it is pose_max_age_s fresh (tracker_pose).
        self.tracker_gate = TrackerGate.for_safety(safety, safety.setpoint_max_age_s)
        self.rejections = RejectionSummary()
        self.ignored = RejectionSummary()  # tracker poses and e-stop messages that were refused
        self.last_rejection: str | None = None
        self._lock = threading.Lock()  # one receive path at a time (the bus has two threads)

    # ------------------------------------------------------------------ ports
    def on_setpoint_payload(self, payload: bytes) -> None:
        now = self._wall_ns()
        with self._lock:
            try:
                sp = decode(Setpoint, payload, MAX_INPUT_PAYLOAD_BYTES)
                pose, sampler, duration = self._resolve(sp, now)
            except (MessageError, Rejection) as exc:
                self._reject(exc.reason, str(exc), now)
                return
            if self._estopped() or self.estop.engage_pending:
                self._reject("estop", "e-stop engaged: setpoint ignored until release", now)
                return
            self.counters.setpoints_accepted += 1
            self.setpoints.put_from_non_rt(Target(pose, sp.seq, now, sampler, duration))

    def on_estop_payload(self, payload: bytes) -> None:
        """``cmd/estop``: an engage is always taken (even unstamped or stale: stopping is safe)."""
        now = self._wall_ns()
        with self._lock:
            try:
                msg = decode(EStop, payload, MAX_INPUT_PAYLOAD_BYTES)
            except MessageError as exc:
                self._ignored(f"ignored e-stop message: {exc}", now)
                return
            if not msg.engage:
                self.counters.releases_refused += 1
                self._ignored("release refused: releases go on cmd/release", now)
                return
            self.counters.estops_engaged += 1
            self.estop.engage(_note(msg))

    def on_estop_flood(self) -> None:
        """The bus's e-stop intake used its CPU share with payloads still waiting: one of them may be
        an engage, so engage now (fail safe; whoever can flood cmd/estop can engage it anyway)."""
        with self._lock:
            self.counters.estops_engaged += 1
            self.estop.engage("by the bus: a flood on cmd/estop, an engage may be waiting behind it")

    def on_release_payload(self, payload: bytes) -> None:
        """``cmd/release``: a fresh release (an engage sent here is still an engage)."""
        now = self._wall_ns()
        with self._lock:
            try:
                msg = decode(EStop, payload, MAX_INPUT_PAYLOAD_BYTES)
                if msg.engage:
                    self.counters.estops_engaged += 1
                    self.estop.engage(_note(msg))
                    return
                check_stamp(msg.stamp_ns, now, self.safety.setpoint_max_age_s, "release")
            except (MessageError, Rejection) as exc:
                self.counters.releases_refused += 1
                self._ignored(f"release refused: {exc}", now)
                return
            self.estop.release(_note(msg))

    def on_pose_payload(self, payload: bytes) -> None:
        now = self._wall_ns()
        with self._lock:
            try:
                msg = decode(PoseMeasured, payload, MAX_INPUT_PAYLOAD_BYTES)
                pose = self.tracker_gate.accept(np.asarray(msg.pose, dtype=float), msg.stamp_ns, now)
            except (MessageError, Rejection) as exc:
                self.counters.poses_rejected += 1
                self._ignored(f"ignored tracker pose: {exc}", now)
                return
            self.tracker.put_from_non_rt(TrackerSample(pose, msg.stamp_ns, self.tracker_gate.live(msg.stamp_ns)))

    def on_input_refused(self, kind: str, reason: str, message: str, count: int = 1) -> None:
        """The bus refused ``count`` inputs before decoding them (oversized, dropped)."""
        now = self._wall_ns()
        with self._lock:
            if kind == "setpoint":
                self.counters.setpoints_rejected += count - 1
                self._reject(reason, message, now)
            elif kind == "pose":
                self.counters.poses_rejected += count
                self._ignored(message, now)
            else:
                self._ignored(message, now)

    def on_input_idle(self) -> None:
        """Publish the summaries of rejections counted since the last report (bus intake thread)."""
        now = self._wall_ns()
        with self._lock:
            text = self.rejections.flush(now)
            if text:
                self._event("rejection", text, now)
            text = self.ignored.flush(now)
            if text:
                self._event("info", text, now)

    # ------------------------------------------------------------------ loop side
    def tracker_sample(self, now_ns: int) -> TrackerSample | None:
        """The newest tracker sample if it is fresh and came from a live tracker, else None."""
        item = self.tracker.peek_from_rt()
        if item is None or not item.live or (now_ns - item.stamp_ns) * 1e-9 > self.pose_max_age_s:
            return None
        return item

    def tracker_pose(self, now_ns: int) -> np.ndarray | None:
        """The newest tracker pose if it is fresh and came from a live tracker, else None."""
        item = self.tracker_sample(now_ns)
        return None if item is None else item.pose

    # ------------------------------------------------------------------ events
    def _event(self, kind: str, message: str, now: int, reason: str | None = None) -> None:
        self.events.put(Event(stamp_ns=now, tick=self._tick(), kind=kind, message=message, reason=reason))

    def _reject(self, reason: str, message: str, now: int) -> None:
        self.counters.setpoints_rejected += 1
        self.last_rejection = f"{reason}: {message}"
        text = self.rejections.add(reason, message, now)
        if text is not None:
            self._event("rejection", text, now, reason if text == message else None)

    def _ignored(self, message: str, now: int) -> None:
        text = self.ignored.add("ignored", message, now)
        if text is not None:
            self._event("info", text, now)


def _note(msg: EStop) -> str:
    """What the loop's e-stop event says of a command: its source and reason, already bounded."""
    return " ".join(part for part in (f"from {msg.source}" if msg.source else "", msg.reason) if part)
