"""A small real "daemon ports" object for the bus tests and benchmark, and tests of it.

It is what docs/interfaces.md ("Daemon ports") asks of the daemon, built from the real parts —
``messages.decode`` (malformed / schema_version / non_finite / invalid), the real
``safety.SetpointValidator`` (envelope, reachability, staleness, order), ``RowRing``,
``EventRing`` and ``LatestBox`` — with no control loop: a test writes telemetry rows with
:meth:`LoopbackPorts.write_row`. That lets the bus be tested before and apart from the daemon.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

import numpy as np

from stewart_rt.config.loader import load_config, load_preset, to_plain
from stewart_rt.core.safety import SetpointValidator
from stewart_rt.msgs.messages import (
    STATES,
    Counters,
    Event,
    Setpoint,
    Status,
    decode,
    encode,
    is_critical_event,
)
from stewart_rt.msgs.rows import ROW_FLOATS, ROW_INT_INDEX, ROW_INTS, ROW_SLICES
from stewart_rt.rt.handoff import EventRing, RowRing
from stewart_rt.service.inputs import CommandInputs


def free_port() -> int:
    """A loopback TCP port nobody listens on right now (tests run in parallel with others)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate: Callable[[], bool], timeout_s: float = 5.0, step_s: float = 0.005) -> bool:
    """Poll a condition with a bound; returns whether it became true."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


class LoopbackPorts:
    """The daemon's ports without the loop: the daemon's own input checks
    (:class:`stewart_rt.service.inputs.CommandInputs`), and each input applied at once as a tick
    would (newest target, e-stop latch)."""

    def __init__(self, name: str = "stewart", preset: str = "rotary"):
        self.name = name
        self.config = load_config(None)
        self.platform = load_preset(preset)
        self.validator = SetpointValidator(self.platform, self.config.safety)
        self.ring = RowRing(1024, ROW_INTS, ROW_FLOATS)
        self.events = EventRing(critical=is_critical_event)  # as the daemon's
        self.counters = Counters()
        self.estop = False
        self.state = "running"
        self.inputs = CommandInputs(
            self.config.safety,
            self.validator,
            self.events,
            self.counters,
            pose_max_age_s=self.config.bus.pose_feedback_max_age_s,
            tick=lambda: self._tick,
            estopped=lambda: self.estop,
        )
        self.target = np.zeros(6)
        self.target_seq = -1
        self.accepted: list[tuple[int, int, int]] = []  # (seq, sender stamp_ns, handed-over time_ns)
        self._lock = threading.Lock()
        self._tick = 0

    @property
    def last_rejection(self) -> str | None:
        return self.inputs.last_rejection

    @property
    def tracker(self):
        return self.inputs.tracker

    # ---- ports
    def on_setpoint_payload(self, payload: bytes) -> None:
        with self._lock:
            self.inputs.on_setpoint_payload(payload)
            target = self.inputs.setpoints.take_from_rt()
            if target is not None:
                self.target, self.target_seq = target.pose, target.seq
                self.accepted.append((target.seq, decode(Setpoint, payload).stamp_ns, time.time_ns()))

    def on_estop_payload(self, payload: bytes) -> None:
        self.inputs.on_estop_payload(payload)
        self._apply_estop()

    def on_estop_flood(self) -> None:
        self.inputs.on_estop_flood()
        self._apply_estop()

    def on_release_payload(self, payload: bytes) -> None:
        self.inputs.on_release_payload(payload)
        self._apply_estop()

    def on_pose_payload(self, payload: bytes) -> None:
        self.inputs.on_pose_payload(payload)

    def on_input_refused(self, kind: str, reason: str, message: str, count: int = 1) -> None:
        self.inputs.on_input_refused(kind, reason, message, count)

    def on_input_idle(self) -> None:
        self.inputs.on_input_idle()

    def _apply_estop(self) -> None:
        """What the loop does with the latch, one tick per action."""
        with self._lock:
            while (action := self.inputs.estop.poll()) is not None:
                kind, note = action
                if kind == "engage":
                    self.estop, self.state = True, "estop"
                    self._event("estop", f"e-stop engaged {note}".strip(), time.time_ns())
                elif kind == "release" and self.estop:
                    self.estop, self.state = False, "running"
                    self._event("release", f"e-stop released {note}".strip(), time.time_ns())
                elif kind == "ignored":
                    self._event("info", note, time.time_ns())
                self._tick += 1

    def status(self) -> Status:
        return Status(
            stamp_ns=time.time_ns(),
            name=self.name,
            state=self.state,
            controller="open-loop",
            backend="none",
            closed_loop=False,
            feedback="none: loopback ports",
            realtime="none",
            rate_hz=1000.0,
            last_rejection=self.last_rejection,
            estop=self.estop,
            counters=Counters(**{f: getattr(self.counters, f) for f in Counters.__struct_fields__}),
        )

    def config_json(self) -> dict:
        return to_plain(self.config)

    def gains_json(self) -> dict:
        return {"controller": "open-loop", "gains": {}}

    # ---- what the loop would do each tick
    def write_row(self, stamp_ns: int | None = None) -> int:
        ints, floats = self.ring.slot_from_rt()
        ints[ROW_INT_INDEX["tick"]] = self._tick
        ints[ROW_INT_INDEX["stamp_ns"]] = time.time_ns() if stamp_ns is None else stamp_ns
        ints[ROW_INT_INDEX["setpoint_seq"]] = self.target_seq
        ints[ROW_INT_INDEX["state_code"]] = STATES.index(self.state)
        ints[ROW_INT_INDEX["missed_deadlines"]] = 0
        floats[:] = 0.0
        for key in ("setpoint_pose", "desired_pose", "measured_pose"):
            floats[ROW_SLICES[key]] = self.target
        floats[ROW_SLICES["q_measured"]] = np.nan  # open loop: nothing measured
        self.ring.commit_from_rt()
        self._tick += 1
        return self._tick - 1

    def _event(self, kind: str, message: str, now: int, reason: str | None = None) -> None:
        self.events.put(Event(stamp_ns=now, tick=self._tick, kind=kind, message=message, reason=reason))


def setpoint(pose, seq: int, **kw) -> bytes:
    return encode(Setpoint(seq=seq, stamp_ns=time.time_ns(), pose=list(map(float, pose)), **kw))


# ---------------------------------------------------------------------------- tests of the helper


def test_loopback_ports_accept_a_valid_setpoint_and_keep_it_through_a_rejection():
    ports = LoopbackPorts()
    ports.on_setpoint_payload(setpoint([0.005, 0, 0, 0, 0, 0], seq=1))
    ports.on_setpoint_payload(b"{not json")
    assert ports.target_seq == 1
    assert ports.target[0] == 0.005
    assert ports.status().last_rejection.startswith("malformed")
    assert [e.reason for e in ports.events.cursor().read_from_non_rt()] == ["malformed"]


def test_loopback_ports_rows_become_telemetry():
    from stewart_rt.msgs.rows import telemetry_from_row

    ports = LoopbackPorts()
    ports.on_setpoint_payload(setpoint([0, 0.004, 0, 0, 0, 0], seq=7))
    reader = ports.ring.reader()
    ports.write_row()
    batch = reader.read_from_non_rt()
    t = telemetry_from_row(batch.ints[0], batch.floats[0])
    assert (t.setpoint_seq, t.setpoint_pose[1], t.q_measured, t.state) == (7, 0.004, None, "running")
