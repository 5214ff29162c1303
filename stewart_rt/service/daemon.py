"""The daemon: one fixed-rate loop whose tick is three calls, read → update → write, and the
threads around it (after ros2_control's ``ros2_control_node``).

- :meth:`Daemon.read`: the driver's measurement (and a reconnect attempt while in ``fault``);
- :meth:`Daemon.update`: commands and the newest setpoint → motion shaping → reference →
  :class:`stewart_rt.core.step.ControlStep` (the step the simulator runs too);
- :meth:`Daemon.write`: pulses, efforts or relax to the driver; then one telemetry row.

Zenoh, MCAP and Rerun run on their own threads or processes and meet the loop only through
:mod:`stewart_rt.rt.handoff`. Faults (a vanished port, a board error, a controller that produces
a non-finite effort, a run of overruns) send the platform to a safe state, log an event and, for
the driver, retry with backoff. The lifecycle states are :mod:`stewart_rt.service.state`.
Time comes from an injectable clock (:mod:`stewart_rt.rt.clock`), so tests run on simulated time.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import platform as host_platform
import signal
import socket
import threading
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np

from drivers import DriverError, backoff_delays, make_driver
from stewart_rt import __version__
from stewart_rt.config.gains_files import load_gains
from stewart_rt.config.loader import Config, to_plain
from stewart_rt.core import kinematics as kin
from stewart_rt.core.controllers import make_controller
from stewart_rt.core.estimation import PoseEstimator, TrackerFusion
from stewart_rt.core.pwm import PulseMapper
from stewart_rt.core.reference import Reference, ReferenceGenerator
from stewart_rt.core.safety import MotionSupervisor, Rejection, SetpointValidator
from stewart_rt.core.step import StepOutput, make_control_step
from stewart_rt.core.tool import pivot_pose, planned_pivot, platform_pose_from_tool, tip_position
from stewart_rt.core.trajectories import make_trajectory
from stewart_rt.msgs.messages import (
    Counters,
    Event,
    Setpoint,
    Status,
    TimingStats,
    encode,
    is_critical_event,
)
from stewart_rt.msgs.rows import ROW_FLOATS, ROW_INTS, pack_row
from stewart_rt.rt.clock import LoopClock, WallClock
from stewart_rt.rt.handoff import EventRing, RowRing
from stewart_rt.rt.loop import FixedRateLoop, TickInfo
from stewart_rt.service.inputs import CommandInputs, TrackerSample
from stewart_rt.service.state import FROM_SUPERVISOR, DaemonState, check_transition, writes_commands

log = logging.getLogger("stewart_rt.daemon")


@dataclass
class TickUpdate:
    """What :meth:`Daemon.update` hands to :meth:`Daemon.write` and the telemetry row."""

    pose: np.ndarray  # the shaped desired pose
    ref: Reference
    q_meas: np.ndarray | None
    step: StepOutput
    relax: bool  # e-stop in relax mode: release the servos instead of commanding them


@dataclass
class RunSummary:
    """What `stewart-rt run --duration S --json` prints on exit (docs/interfaces.md)."""

    ticks: int
    rate_hz: float
    missed_deadlines: int
    lateness_p99_us: float
    compute_p99_us: float
    backend: str
    controller: str
    closed_loop: bool
    setpoints_accepted: int
    setpoints_rejected: int
    log_messages: int | None
    realtime: str = ""
    feedback: str = ""
    state: str = "stopped"
    faults: list[str] = field(default_factory=list)
    lateness_p50_us: float = 0.0
    lateness_max_us: float = 0.0
    compute_p50_us: float = 0.0
    compute_max_us: float = 0.0
    control_p50_us: float = 0.0  # compute without driver I/O (on sim: without the simulated physics)
    control_p99_us: float = 0.0
    telemetry_dropped: int = 0
    log_dropped: int = 0
    final_pose_error_m: float | None = None
    log_files: list[str] = field(default_factory=list)


class Daemon:
    """The running service. Build it with a :class:`Config`, then :meth:`run`.

    It is also the "ports" object that the Zenoh bus and the loggers talk to
    (docs/interfaces.md): ``ring``, ``events``, ``on_*_payload``, ``status()``, ``config_json()``,
    ``gains_json()``, ``metadata()``.
    """

    def __init__(
        self,
        config: Config,
        *,
        driver: Any = None,
        trajectory: str | None = None,
        clock: LoopClock | None = None,
    ):
        self.config = config
        loop_cfg = config.loop
        self.clock: LoopClock = (
            WallClock.for_loop(loop_cfg.rate_hz, loop_cfg.spin_margin_s, awake=loop_cfg.wait == "spin")
            if clock is None
            else clock
        )
        self.platform = config.platform
        self.name = config.bus.name
        self.rate_hz = config.loop.rate_hz
        self.ring = RowRing(max(4096, int(self.rate_hz * 4)), ROW_INTS, ROW_FLOATS)
        self.events = EventRing(critical=is_critical_event)
        self.counters = Counters()
        self.faults: list[str] = []
        self.state = DaemonState.STARTING
        self.trajectory_name = trajectory if trajectory is not None else config.controller.trajectory

        p = self.platform
        self.home_angles = kin.home_servo_angles(p) if p.is_rotary else None
        self.mapper = PulseMapper(p, self.home_angles) if p.is_rotary else None
        self.validator = SetpointValidator(p, config.safety, self.mapper)
        self.supervisor = MotionSupervisor(config.safety)
        # Everything that comes in is bounded and checked off the loop thread (issue 16).
        self.inputs = CommandInputs(
            config.safety,
            self.validator,
            self.events,
            self.counters,
            pose_max_age_s=config.bus.pose_feedback_max_age_s,
            tick=lambda: self._tick,
            estopped=lambda: self.supervisor.state == "estop",
            wall_ns=self.clock.wall_ns,
            resolve=self._resolve_setpoint,
        )
        self.references = ReferenceGenerator(p)
        self.estimator = PoseEstimator(p)
        self.fusion: TrackerFusion | None = None  # made once the driver says it measures positions
        self._measured_pose = np.full(6, np.nan)
        self._no_pose = np.full(6, np.nan)  # the row's measured pose while the estimate has not converged
        self.tool = config.tool
        self._desired_pose = np.zeros(6)  # last tick's shaped pose: where a pivot starts from

        self.gains = load_gains(config.controller.gains, p, self.rate_hz, config.closed_loop_servo_frame_s)
        self.controller_kind = config.controller.kind
        self.controller = make_controller(self.controller_kind, p, self.gains, self.rate_hz)
        self.control = make_control_step(p, self.controller)

        if driver is None:
            driver = make_driver(config, p, rate_hz=self.rate_hz, clock=self.clock)
        self.driver = driver
        caps = driver.capabilities
        self._board_feedback = caps.measures_positions
        self._pulses = caps.accepts_pulses and p.is_rotary
        correction_s = config.controller.tracker_correction_s
        if self._board_feedback and config.bus.enabled and correction_s > 0:
            # tracker poses on state/pose_measured correct the board's readings over correction_s;
            # a board's reading latency is not known here, so it counts as 0 (docs/control.md)
            self.fusion = TrackerFusion.for_loop(p, correction_s, config.bus.pose_feedback_max_age_s, self.rate_hz)
        if self._board_feedback:
            self.feedback = f"{driver.kind}: measured actuator positions"
            if self.fusion is not None:
                self.feedback += f", corrected by tracker poses over {correction_s:g} s when they arrive"
        elif config.bus.enabled:
            self.feedback = "none yet: closed loop arms when a tracker pose arrives on state/pose_measured"
        else:
            self.feedback = "none: open-loop IK → PWM (no position feedback)"

        self.realtime = "not started"
        self._stop = threading.Event()
        self._stopping_at: float | None = None
        self._t0_ns = 0
        self._tick = 0
        # Closed loop is allowed until a fault or a run of overruns forces open loop.
        self._closed_loop_allowed = self.controller.requires_feedback
        self._closed_loop = False
        self._last_q: np.ndarray | None = None
        self._last_pose = np.zeros(6)
        self._fault_until_ns = 0
        self._reconnect_delays = iter(())
        self._loop: FixedRateLoop | None = None
        self._threads: list[Any] = []
        self.log_files: list[str] = []
        self._stop_requested = threading.Event()
        self._park_until = 0.0
        self._last_seq = -1
        self._closed_ticks = 0

    # ------------------------------------------------------------------ ports (other threads)
    def on_setpoint_payload(self, payload: bytes) -> None:
        """Decode and validate a setpoint off the loop thread; hand it over or reject it."""
        self.inputs.on_setpoint_payload(payload)

    def _resolve_setpoint(self, sp: Setpoint, now: int) -> tuple[np.ndarray, Any, float]:
        """The platform target of a setpoint, checked; for a pivot also its path and duration.

        A ``tool`` pose becomes the platform pose that puts the tip there; a pivot's end pose and
        eight points along its path must all pass the same checks as any setpoint.
        """
        if sp.kind == "pivot":
            if any(sp.pose[:3]):
                raise Rejection("invalid", "a pivot carries only roll, pitch, yaw: its x, y, z must be 0")
            angles = np.asarray(sp.pose[3:6], dtype=float)
            start = self._desired_pose.copy()
            centre = tip_position(self.platform, start, self.tool) if sp.about_m is None else np.asarray(sp.about_m)
            if not np.all(np.isfinite(centre)) or not np.all(np.isfinite(angles)):
                raise Rejection("non_finite", "non-finite pivot angle or centre")
            final = pivot_pose(self.platform, start, centre, angles)
            pose = self.validator.check(msgspec.structs.replace(sp, pose=final.tolist(), kind="pose"), now)
            sampler, duration = planned_pivot(self.platform, start, centre, angles, self.config.safety)
            for t in np.linspace(0.0, duration, 8):
                self.validator.check_pose(sampler(float(t))[0])
            return pose, sampler, duration
        if sp.frame == "tool":
            sp = msgspec.structs.replace(sp, pose=platform_pose_from_tool(sp.pose, self.tool).tolist(), frame="home")
        return self.validator.check(sp, now), None, 0.0

    def submit_setpoint(self, setpoint: Setpoint) -> bool:
        """In-process setpoint (the built-in path, tests): same checks as the bus."""
        before = self.counters.setpoints_accepted
        self.on_setpoint_payload(encode(setpoint))
        return self.counters.setpoints_accepted > before

    def on_estop_payload(self, payload: bytes) -> None:
        self.inputs.on_estop_payload(payload)

    def on_estop_flood(self) -> None:
        self.inputs.on_estop_flood()

    def on_release_payload(self, payload: bytes) -> None:
        self.inputs.on_release_payload(payload)

    def on_pose_payload(self, payload: bytes) -> None:
        self.inputs.on_pose_payload(payload)

    def on_input_refused(self, kind: str, reason: str, message: str, count: int = 1) -> None:
        self.inputs.on_input_refused(kind, reason, message, count)

    def on_input_idle(self) -> None:
        self.inputs.on_input_idle()

    @property
    def ticks(self) -> int:
        """Ticks the loop has run so far (0 before it starts); safe to read from any thread."""
        loop = self._loop
        return loop.result.ticks if loop is not None else 0

    @property
    def last_rejection(self) -> str | None:
        return self.inputs.last_rejection

    def status(self) -> Status:
        loop = self._loop
        t = loop.result.timing.stats() if loop else {}
        counters = Counters(**{k: getattr(self.counters, k) for k in Counters.__struct_fields__})
        if loop:
            counters.ticks = loop.result.ticks
            counters.missed_deadlines = loop.result.missed_deadlines
        fusion = self.fusion
        correction = None  # read once: the loop thread replaces the array, never writes into it
        if fusion is not None:
            counters.poses_fused = fusion.poses_used
            counters.poses_rejected += fusion.poses_refused
            correction = fusion.correction if counters.poses_fused else None
        return Status(
            stamp_ns=self.clock.wall_ns(),
            name=self.name,
            state=self.state.value,
            controller=self.controller_kind if self._closed_loop else "open-loop",
            backend=self.driver.kind,
            closed_loop=self._closed_loop,
            feedback=self.feedback,
            realtime=loop.result.realtime if loop and loop.result.realtime else self.realtime,
            rate_hz=self.rate_hz,
            faults=list(self.faults[-10:]),
            last_rejection=self.last_rejection,
            estop=self.supervisor.state == "estop",
            counters=counters,
            timing=TimingStats(**t) if t else TimingStats(),
            tracker_correction=None if correction is None else [float(v) for v in correction],
        )

    def config_json(self) -> dict[str, Any]:
        return to_plain(self.config)

    def gains_json(self) -> dict[str, Any]:
        g = self.gains
        return to_plain(g) if hasattr(g, "__dataclass_fields__") else {"gains": str(g)}

    def metadata(self) -> dict[str, str]:
        return {
            "version": __version__,
            "host": socket.gethostname(),
            "os": f"{host_platform.system()} {host_platform.release()}",
            "python": host_platform.python_version(),
            "pid": str(os.getpid()),
            "config": json.dumps(self.config_json()),
            "calibration": json.dumps(to_plain(list(self.platform.calibration))),
            "gains": json.dumps(self.gains_json()),
            "controller": self.controller_kind,
            "backend": self.driver.kind,
            "rate_hz": str(self.rate_hz),
            "platform": self.platform.name,
        }

    # ------------------------------------------------------------------ events
    def _event(self, kind: str, message: str, stamp_ns: int | None = None, reason: str | None = None) -> None:
        self.events.put(
            Event(stamp_ns=stamp_ns or self.clock.wall_ns(), tick=self._tick, kind=kind, message=message, reason=reason)
        )

    def _fault(self, message: str) -> None:
        self.faults.append(message)
        self._event("fault", message)

    # ------------------------------------------------------------------ the tick
    def _measured_q(self, fb: Any, tracked: TrackerSample | None) -> np.ndarray | None:
        """This tick's actuator positions: the board's (corrected by the tracker when fusion runs),
        else the tracker's pose by IK. ``tracked`` is the fresh sample of a live tracker, or None."""
        if fb is not None and fb.actuator_positions is not None:
            if self.fusion is None:
                return fb.actuator_positions
            if tracked is None:
                return self.fusion.update(fb.actuator_positions, fb.stamp_ns * 1e-9)
            return self.fusion.update(fb.actuator_positions, fb.stamp_ns * 1e-9, tracked.pose, tracked.stamp_ns * 1e-9)
        if tracked is not None:
            q = kin.actuator_positions(self.platform, tracked.pose)
            if np.all(np.isfinite(q)):
                return q
        return None

    def _update_mode(self, q_meas: np.ndarray | None) -> None:
        # Never while the servos are relaxed by an e-stop: there is nothing to close the loop on.
        relaxed = self.supervisor.state == "estop" and self.supervisor.relaxed
        want_closed = self._closed_loop_allowed and q_meas is not None and not relaxed
        if want_closed and not self._closed_loop:
            self._closed_loop = True
            self._reset_controller(q_meas)
            self._event("mode", f"closed loop armed ({self.controller_kind}); feedback: {self.feedback}")
        elif not want_closed and self._closed_loop:
            self._closed_loop = False
            why = "feedback lost" if q_meas is None else "fallback controller"
            self._event("mode", f"open-loop IK → PWM ({why})")

    def _reset_controller(self, q_meas: np.ndarray) -> None:
        p, v, a = self.supervisor.current()  # this tick's sample: no extra step of the shaping
        self.control.reset(q_meas, self.references(p, v, a))

    def _now_s(self) -> float:
        return (self.clock.monotonic_ns() - self._t0_ns) * 1e-9

    def _handle_commands(self, now_s: float) -> None:
        # One e-stop action a tick, engages first: an engage is held for at least a tick even
        # when a release came right behind it (core.safety.EStopLatch).
        action = self.inputs.estop.poll()
        if action is not None:
            kind, note = action
            if kind == "engage":
                self.supervisor.engage_estop(now_s, note)
            elif kind == "release":
                if not self.supervisor.release(now_s):
                    self._event("info", "release ignored: the e-stop was not engaged")
            else:
                self.counters.releases_refused += 1
                self._event("info", note)
        target = self.inputs.setpoints.take_from_rt()
        if target is not None:
            if target.sampler is not None and self.supervisor.state != "estop":
                self.supervisor.start_trajectory(
                    target.sampler, now_s, validate=self.validator.check_pose, duration_s=target.duration_s
                )
            else:
                self.supervisor.set_target(target.pose, now_s)
            self._last_seq = target.seq
        for ev in self.supervisor.events:
            self._event(ev.kind, ev.message)
        self.supervisor.events.clear()

    def _tick_fn(self, info: TickInfo) -> float:
        """One tick: read → update → write, then a telemetry row. Returns the µs of driver I/O."""
        now_ns = self.clock.wall_ns()
        self._tick = info.tick
        fb, io_ns = self.read(info)
        upd = self.update(info, fb, now_ns)
        io_ns += self.write(info, upd)
        self._write_row(info, now_ns, upd)
        self._update_state((info.start_ns - self._t0_ns) * 1e-9)
        return io_ns / 1e3

    def read(self, info: TickInfo) -> tuple[Any, int]:
        """The driver's feedback (None in ``fault`` or without feedback) and the ns it took."""
        if self.state is DaemonState.FAULT:
            if self.supervisor.state == "estop" and self.supervisor.relaxed:
                return None, 0  # relaxed servos fall onto their stops: reconnect after the release
            self._try_reconnect(info.start_ns)
            if self.state is DaemonState.FAULT:
                return None, 0
        t_io = self.clock.monotonic_ns()
        fb = self._guarded_io("read", self.driver.read, info.start_ns)
        return fb, self.clock.monotonic_ns() - t_io

    def update(self, info: TickInfo, fb: Any, now_ns: int) -> TickUpdate:
        """Commands → shaped target → reference → the control step (no I/O)."""
        now_s = (info.start_ns - self._t0_ns) * 1e-9
        self._handle_commands(now_s)
        if self._stopping_at is None and self._stop_requested.is_set():
            self._begin_stop(now_s)
        pose, pose_rate, pose_acc = self.supervisor.sample(now_s)
        self._desired_pose[:] = pose
        tracked = self.inputs.tracker_sample(now_ns)  # once a tick: both uses see the same sample
        q_meas = self._measured_q(fb, tracked)
        if q_meas is not None:
            self._last_q = q_meas
        self._update_mode(q_meas)
        relax = self.supervisor.state == "estop" and self.supervisor.relaxed
        dt = max(info.period_s, 0.25 / self.rate_hz)
        want_pulses = self._pulses and not relax and self.state is not DaemonState.FAULT
        # reference → controller → servo command → pulses: one compiled call (core/step.py)
        # The pose estimate runs inside the same compiled call, unless a live tracker gives the pose.
        estimator = self.estimator if tracked is None else None
        ref, out = self.control.update_pose(
            pose, pose_rate, pose_acc, q_meas, dt, closed_loop=self._closed_loop, want_pulses=want_pulses,
            estimator=estimator,
        )  # fmt: skip
        if q_meas is not None:
            if tracked is not None:
                self._measured_pose = tracked.pose
            else:
                self._measured_pose = self.estimator.pose if self.estimator.valid else self._no_pose
        if out.fault is not None:
            self._fault(f"{out.fault}: falling back to open-loop")
            self._closed_loop_allowed = False
            self._closed_loop = False
        if self._closed_loop:
            self._closed_ticks += 1
        return TickUpdate(pose, ref, q_meas, out, relax)

    def write(self, info: TickInfo, upd: TickUpdate) -> int:
        """Send the update to the driver (nothing in ``fault``); returns the ns it took."""
        if self.state is DaemonState.FAULT:
            return 0
        t_io = self.clock.monotonic_ns()
        if upd.relax:
            self._guarded_io("relax", self.driver.relax, info.start_ns)
        elif upd.step.pulse_widths_us is not None:
            pulses = upd.step.pulse_widths_us
            self._guarded_io("write", lambda: self.driver.write(pulse_widths_us=pulses), info.start_ns)
        else:
            effort = upd.step.effort
            self._guarded_io("write", lambda: self.driver.write(efforts=effort), info.start_ns)
        return self.clock.monotonic_ns() - t_io

    def _guarded_io(self, what: str, call: Any, now_mono_ns: int) -> Any:
        """Run one driver call; a failure puts the daemon in ``fault`` instead of ending it.

        A :class:`DriverError` is the driver's own report. Anything else is a bug in a driver
        or its link: it is faulted the same way, and its traceback is logged (ros2_control
        catches once, where the component is managed, and names it).
        """
        try:
            return call()
        except DriverError as exc:
            self._enter_driver_fault(exc, now_mono_ns)
        except Exception as exc:
            log.exception("driver %s %s raised %s", self.driver.kind, what, type(exc).__name__)
            self._enter_driver_fault(exc, now_mono_ns)
        return None

    def _write_row(self, info: TickInfo, now_ns: int, upd: TickUpdate) -> None:
        ints, floats = self.ring.slot_from_rt()
        step = upd.step
        tel = step.controller.telemetry
        pack_row(
            ints,
            floats,
            info.tick,
            now_ns,
            self._last_seq,
            self.state.value,
            info.missed_deadlines,
            self.supervisor.target,
            upd.pose,
            self._measured_pose,
            upd.ref.q,
            upd.ref.qd,
            upd.q_meas,
            tel.e,
            tel.e_dot,
            tel.e_int,
            tel.s,
            tel.w,
            step.effort,
            step.pulse_widths_us,
            step.clamped,
            info.period_s * 1e6,
            info.lateness_us,
            (self.clock.monotonic_ns() - info.start_ns) / 1e3,
        )
        self.ring.commit_from_rt()

    def _set_state(self, new: DaemonState) -> None:
        self.state = check_transition(self.state, new)

    def _update_state(self, now_s: float) -> None:
        if writes_commands(self.state):
            new = FROM_SUPERVISOR[self.supervisor.state]
            # The watchdog's move home ends at home, and from there the platform holds. (The
            # supervisor stays "homing", so its watchdog does not start the move again.)
            if new is DaemonState.HOMING and self.supervisor.move_remaining_s(now_s) <= 0.0:
                new = DaemonState.HOLDING
            self._set_state(new)

    # ------------------------------------------------------------------ faults
    def _enter_driver_fault(self, exc: Exception, now_mono_ns: int) -> None:
        self.counters.driver_faults += 1
        self._set_state(DaemonState.FAULT)
        self._closed_loop = False
        self._fault(f"driver fault: {exc}")
        first, maximum = self.config.backend.reconnect_backoff_s
        self._reconnect_delays = iter(backoff_delays(first, maximum))
        self._fault_until_ns = now_mono_ns + int(next(self._reconnect_delays) * 1e9)

    def _try_reconnect(self, now_mono_ns: int) -> None:
        if now_mono_ns < self._fault_until_ns:
            return
        try:
            self.driver.reconnect()
            fb = self.driver.read()  # guarded too: a board that fails its first read stays in fault
        except Exception as exc:
            if not isinstance(exc, DriverError):
                log.exception("driver %s reconnect raised %s", self.driver.kind, type(exc).__name__)
            delay = next(self._reconnect_delays)
            self._fault_until_ns = self.clock.monotonic_ns() + int(delay * 1e9)
            self._event("reconnect", f"reconnect failed ({exc}); next try in {delay:.2f} s")
            return
        self._set_state(DaemonState.RUNNING)
        self._event("reconnect", "driver reconnected")
        # Resume bumplessly from where the platform is now.
        self.supervisor.reset(self._pose_from_feedback(fb, self.supervisor.target))

    def _pose_from_feedback(self, fb: Any, seed: np.ndarray) -> np.ndarray:
        """Where the platform is, by forward kinematics of the measured actuators (else ``seed``)."""
        if fb is None or fb.actuator_positions is None:
            return np.array(seed, dtype=float)
        solve = kin.forward_from_servo_angles if self.platform.is_rotary else kin.forward_from_leg_lengths
        fk = solve(self.platform, fb.actuator_positions, seed=seed)
        if fk.converged:
            self.estimator.reset(fk.pose)
            return fk.pose
        return np.array(seed, dtype=float)

    def _on_overrun_fault(self, count: int) -> None:
        self._fault(f"{count} consecutive overruns: falling back to open-loop")
        self._closed_loop_allowed = False

    # ------------------------------------------------------------------ running
    def _begin_stop(self, now_s: float) -> None:
        """Park: move home smoothly (unless e-stopped), then end the loop."""
        self._stopping_at = now_s
        if self.supervisor.state != "estop":
            self.supervisor.set_target(np.zeros(6), now_s)
            self._park_until = now_s + self.supervisor.move_remaining_s(now_s) + 0.1
        else:
            self._park_until = now_s
        self._event("info", "stopping: parking at home")

    def request_stop(self) -> None:
        """Ask the loop to park at home and exit (signal-safe)."""
        self._stop_requested.set()

    def start_threads(self, *, log_path: str | None = None, rerun: str | None = None, bus: bool = True) -> None:
        """Start the Zenoh bus, the MCAP recorder and the Rerun view as configured."""
        cfg = self.config
        # The edges are imported only when enabled: zenoh and rerun take long to import.
        if bus and cfg.bus.enabled:
            from stewart_rt.edges.zenoh_bus import ZenohBus

            b = ZenohBus(self, cfg.bus)
            b.start()
            self._threads.append(b)
        if log_path:
            from stewart_rt.edges.mcap_recorder import McapRecorder  # lazy, like the other edges

            rec = McapRecorder(
                log_path,
                self.ring.reader(),
                self.events.cursor(),
                self.metadata(),
                chunk_size=cfg.log.chunk_size_bytes,
                rotate_size_bytes=cfg.log.rotate_size_bytes,
                rotate_duration_s=cfg.log.rotate_duration_s,
                platform=self.platform,
                tool=self.tool,
                status_source=self.status,
            )
            rec.start()
            self._threads.append(rec)
            self._recorder = rec
        if rerun and rerun != "off":
            from stewart_rt.edges.rerun_view import RerunView

            view = RerunView(
                rerun,
                self.platform,
                self.ring.reader(),
                event_cursor=self.events.cursor(),
                rate_3d_hz=cfg.log.rerun_3d_rate_hz,
            )
            view.start()
            self._threads.append(view)

    def stop_threads(self) -> None:
        for t in reversed(self._threads):
            try:
                t.stop()
            except Exception as exc:  # a logger that fails at close must not hide the run's result
                self._fault(f"{type(t).__name__} stop failed: {exc}")

    def run(self, duration_s: float | None = None, max_ticks: int | None = None) -> RunSummary:
        """Run until stopped (signal, :meth:`request_stop`, duration or tick count), then park."""
        cfg = self.config
        loop = FixedRateLoop(
            self.rate_hz,
            spin_margin_s=cfg.loop.spin_margin_s,
            overrun_fault_count=cfg.loop.overrun_fault_count,
            realtime=cfg.loop.realtime,
            fifo_priority=cfg.loop.fifo_priority,
            clock=self.clock,
        )
        self._loop = loop
        self.warm_up()
        with self.driver:
            self.supervisor.reset(self._pose_from_feedback(self.driver.read(), np.zeros(6)))
            self._t0_ns = self.clock.monotonic_ns()
            if self.trajectory_name and self.trajectory_name != "hold":
                traj = make_trajectory(self.trajectory_name, self.platform)
                self.supervisor.start_trajectory(traj.sample, 0.0, validate=self.validator.check_pose)
            else:
                self.supervisor.hold(np.zeros(6), 0.0)  # holding home is not a remote session
            self._set_state(DaemonState.RUNNING)
            self._event("info", f"started: {self.driver.kind} backend, {self.controller_kind}, {self.rate_hz:g} Hz")
            end_s = duration_s

            def tick(info: TickInfo) -> float:
                io_us = self._tick_fn(info)
                t = (info.start_ns - self._t0_ns) * 1e-9
                if end_s is not None and t >= end_s and self._stopping_at is None:
                    self._stop_requested.set()
                if self._stopping_at is not None and (
                    t >= self._park_until or self.state is DaemonState.FAULT or self.supervisor.state == "estop"
                ):
                    self._stop.set()
                return io_us

            loop.run(tick, self._stop, max_ticks=max_ticks, on_overrun_fault=self._on_overrun_fault)
            self.realtime = loop.result.realtime
        self._set_state(DaemonState.STOPPED)
        self._event("info", "stopped: parked at home and relaxed")
        return self.summary()

    def warm_up(self) -> None:
        """Run every compiled kernel once before the first deadline (numba loads its cache lazily).

        ``run`` calls it; a caller may call it earlier (in a thread it can interrupt) to do the compile
        while the state says ``warming up``.
        """
        z = np.zeros(6)
        ref = self.references(z, z, z)
        for closed in (True, False):
            self.control.reset(ref.q, ref)
            self.control.update(ref, ref.q, 1.0 / self.rate_hz, closed_loop=closed)
            self.control.update_pose(z, z, z, ref.q, 1.0 / self.rate_hz, closed_loop=closed)
        self.estimator.update(ref.q)
        self.estimator.reset(z)
        self.clock.warm_up()
        # The setpoint checks run on the bus's intake thread: loading their kernels there at the
        # first setpoint held the GIL for about 10 ms.
        with contextlib.suppress(Rejection):
            self.validator.check_pose(self.supervisor.home)

    def summary(self) -> RunSummary:
        res = self._loop.result
        t = res.timing.stats()
        rec = getattr(self, "_recorder", None)
        err = None
        if self._last_q is not None:
            home_q = kin.actuator_positions(self.platform, np.zeros(6))
            scale = self.platform.arm_length_m if self.platform.is_rotary else 1.0
            err = float(np.max(np.abs(self._last_q - home_q)) * scale)
        return RunSummary(
            ticks=res.ticks,
            rate_hz=self.rate_hz,
            missed_deadlines=res.missed_deadlines,
            lateness_p99_us=t["lateness_p99_us"],
            compute_p99_us=t["compute_p99_us"],
            backend=self.driver.kind,
            controller=self.controller_kind if self._closed_loop_allowed and self._closed_ticks else "open-loop",
            # After the overrun fallback the run ended open-loop, whatever came before it.
            closed_loop=self._closed_ticks > 0 and self._closed_loop_allowed,
            setpoints_accepted=self.counters.setpoints_accepted,
            setpoints_rejected=self.counters.setpoints_rejected,
            log_messages=getattr(rec, "messages_written", None) if rec is not None else None,
            realtime=res.realtime,
            feedback=self.feedback,
            state=self.state.value,
            faults=list(self.faults),
            lateness_p50_us=t["lateness_p50_us"],
            lateness_max_us=t["lateness_max_us"],
            compute_p50_us=t["compute_p50_us"],
            compute_max_us=t["compute_max_us"],
            control_p50_us=t["control_p50_us"],
            control_p99_us=t["control_p99_us"],
            log_dropped=getattr(rec, "dropped", 0) if rec is not None else 0,
            final_pose_error_m=err,
            log_files=list(getattr(rec, "files", []) or []) if rec is not None else [],
        )


def install_signal_handlers(daemon: Daemon) -> None:
    """SIGINT and SIGTERM park at home and exit 0."""

    def handler(signum, frame):
        daemon.request_stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
