"""The daemon's Zenoh edge: commands in, telemetry/status/events out, queryables, liveliness (docs/interfaces.md).

Keys live under ``stewart/<name>/`` (:class:`Keys`; the full table is in docs/zenoh.md):

- inputs ``cmd/setpoint``, ``cmd/estop``, ``cmd/release`` and ``state/pose_measured`` (an
  external tracker). Each waits in a bounded channel of Zenoh's own, in Rust, without the GIL,
  and one intake thread per key takes it (``_run_intake``): a payload over
  :data:`~stewart_rt.msgs.messages.MAX_INPUT_PAYLOAD_BYTES` is refused on its length before
  anything reads it (``oversized``), the rest go to ``ports.on_*_payload(bytes)``, which decode,
  validate and hand over through :mod:`stewart_rt.rt.handoff`. Each intake thread keeps to a CPU
  share, so no flood holds the GIL the loop needs for more than that share. Setpoints and poses
  wait in rings that keep the newest; e-stop engages and releases wait in FIFOs that never drop:
  a full one holds Zenoh's receive task, which slows the sender's link instead of losing an engage;
- outputs, from one publisher thread, all with congestion control BLOCK: ``state/telemetry``
  (every tick by default, or decimated to ``telemetry_rate_hz`` on the rows' own stamps),
  ``state/status`` (on new events and state changes, and at 1 Hz) and ``state/events`` (one
  message per Event);
- queryables ``status``, ``config`` and ``gains`` (read-only JSON), and the liveliness token ``alive``.

The publisher thread drains ``ports.ring`` through its own reader; if it ever falls a whole ring
behind, the loop overwrites rows and the bus counts them (``telemetry_dropped``, also reported in
the status counters) instead of ever making the loop wait.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import zenoh

from stewart_rt.config.loader import BusConfig
from stewart_rt.edges.zenoh_config import open_daemon_session
from stewart_rt.msgs.messages import MAX_INPUT_PAYLOAD_BYTES, Status, encode
from stewart_rt.msgs.rows import ROW_INT_INDEX, telemetry_from_lists
from stewart_rt.rt.handoff import EventRing, RowRing

log = logging.getLogger(__name__)

PREFIX = "stewart"
JSON = zenoh.Encoding.APPLICATION_JSON
_FORBIDDEN_IN_NAME = set("/*$?#@ \t\r\n")


def validate_name(name: str, *, wildcard: bool = False) -> str:
    """A platform name is one key chunk (``stewart/<name>/...``); ``*`` only where a wildcard may go."""
    if wildcard and name == "*":
        return name
    if not name or any(c in _FORBIDDEN_IN_NAME for c in name):
        raise ValueError(f"platform name {name!r}: must be non-empty, without '/', '*', '$', '?', '#', '@' or spaces")
    return name


@dataclass(frozen=True)
class Keys:
    """Every key of one platform (or, with name ``*``, of all of them)."""

    name: str

    def __post_init__(self) -> None:
        validate_name(self.name, wildcard=True)

    @property
    def base(self) -> str:
        return f"{PREFIX}/{self.name}"

    # inputs
    @property
    def setpoint(self) -> str:
        return f"{self.base}/cmd/setpoint"

    @property
    def estop(self) -> str:
        return f"{self.base}/cmd/estop"

    @property
    def release(self) -> str:
        """Releases have their own key so that an ACL can keep them for the operator."""
        return f"{self.base}/cmd/release"

    @property
    def pose_measured(self) -> str:
        return f"{self.base}/state/pose_measured"

    # outputs
    @property
    def telemetry(self) -> str:
        return f"{self.base}/state/telemetry"

    @property
    def status(self) -> str:
        return f"{self.base}/state/status"

    @property
    def events(self) -> str:
        return f"{self.base}/state/events"

    # queryables and liveliness
    @property
    def query_status(self) -> str:
        return f"{self.base}/status"

    @property
    def query_config(self) -> str:
        return f"{self.base}/config"

    @property
    def query_gains(self) -> str:
        return f"{self.base}/gains"

    @property
    def alive(self) -> str:
        return f"{self.base}/alive"


def name_of_key(key: str) -> str:
    """The platform name in ``stewart/<name>/...``."""
    parts = str(key).split("/")
    return parts[1] if len(parts) > 1 and parts[0] == PREFIX else str(key)


class Ports(Protocol):
    """What the daemon gives the bus (docs/interfaces.md, "Daemon ports")."""

    name: str
    ring: RowRing
    events: EventRing

    def on_setpoint_payload(self, payload: bytes) -> None: ...
    def on_estop_payload(self, payload: bytes) -> None: ...
    def on_release_payload(self, payload: bytes) -> None: ...
    def on_estop_flood(self) -> None: ...
    def on_input_refused(self, kind: str, reason: str, message: str, count: int = 1) -> None: ...
    def on_input_idle(self) -> None: ...
    def on_pose_payload(self, payload: bytes) -> None: ...
    def status(self) -> Status: ...
    def config_json(self) -> dict[str, Any]: ...
    def gains_json(self) -> dict[str, Any]: ...


@dataclass
class BusCounters:
    """What the bus did so far (read from other threads; plain ints, GIL-atomic updates)."""

    setpoints_received: int = 0
    estops_received: int = 0
    releases_received: int = 0
    poses_received: int = 0
    inputs_oversized: int = 0  # refused on size before any decoding
    handler_errors: int = 0
    telemetry_published: int = 0
    telemetry_decimated: int = 0  # rows skipped on purpose (telemetry_rate_hz)
    telemetry_dropped: int = 0  # rows the loop overwrote before the bus read them
    status_published: int = 0
    events_published: int = 0
    queries_answered: int = 0
    publish_cpu_ns: int = 0  # bus-thread CPU time spent turning rows into messages and putting them
    intake_cpu_ns: int = 0  # intake-thread CPU time spent decoding and checking inputs
    intake_rests: int = 0  # times an intake used its CPU share and rested (a flood: rings drop, FIFOs hold the link)
    inputs_superseded: int = 0  # setpoints and poses skipped unread: a newer one was already waiting


class CpuBudget:
    """A share of the CPU over fixed windows, spent by several threads in turn (under their lock).

    With ``flood_arrivals``, a window in which more payloads arrived than that (a stream the loop
    could use is far below it) is followed by one at ``flood_share``: a flood then costs the
    loop's GIL less.
    """

    def __init__(
        self, share: float, window_s: float, flood_share: float | None = None, flood_arrivals: int | None = None
    ):
        self.window_ns = int(window_s * 1e9)
        self.budget_ns = int(share * self.window_ns)
        self.flood_budget_ns = int((share if flood_share is None else flood_share) * self.window_ns)
        self.flood_arrivals = flood_arrivals
        self.flood_windows = 0  # windows spent at the flood share
        self._window_budget_ns = self.budget_ns
        self._window_end_ns = 0
        self._spent_ns = 0
        self._arrivals = 0

    def arrived(self, n: int = 1) -> None:
        """Count payloads taken from a channel in this window (read or skipped)."""
        self._arrivals += n

    def rest_ns(self, now_ns: int) -> int:
        """How long to rest before spending more: 0 to go ahead, else until the window ends."""
        if now_ns >= self._window_end_ns:
            flooded = (
                self.flood_arrivals is not None
                and self._arrivals > self.flood_arrivals
                and now_ns < self._window_end_ns + self.window_ns  # else that window is history
            )
            self._window_budget_ns = self.flood_budget_ns if flooded else self.budget_ns
            self.flood_windows += flooded
            self._window_end_ns, self._spent_ns, self._arrivals = now_ns + self.window_ns, 0, 0
            return 0
        return self._window_end_ns - now_ns if self._spent_ns >= self._window_budget_ns else 0

    def spend(self, ns: int) -> None:
        self._spent_ns += ns


class ZenohBus:
    """The daemon's Zenoh session, its publisher thread and its intake thread.
    ``start()``/``stop()`` or ``with``."""

    STATUS_PERIOD_S = 1.0
    #: Setpoints and tracker poses waiting for their intake thread in Zenoh's own ring (beyond this,
    #: Zenoh drops the oldest without Python, uncounted; ``intake_rests`` shows such a flood).
    QUEUE_LENGTH = 64
    #: E-stop engages and releases waiting in Zenoh's FIFO: beyond this, Zenoh's receive task waits
    #: (nothing is dropped), so an engage behind a flood on its key waits at most this many payloads.
    COMMAND_QUEUE_LENGTH = 64
    #: The publisher thread calls ``ports.on_input_idle`` this often (rejection summaries).
    IDLE_PERIOD_S = 0.25
    #: Each intake group's share of the CPU (and so of the GIL the loop needs) over each window. A
    #: flood that would take more waits in Zenoh's channels. The streams' 3 % checks about 300
    #: setpoints a second (≈100 µs each as they arrive, on cold caches: docs/performance.md), and a
    #: faster stream is thinned to the newest; the e-stop commands' 5 % takes about 1 000 e-stop
    #: messages a second (≈50 µs each), which no operator sends. At 10 % each, the hostile flood of
    #: bench/bench_fuzz.py missed 26–29 deadlines per 10^4 ticks; at these, 8.6–22.6 (whole runs,
    #: which dilute the flood: docs/zenoh.md counts inside its windows too).
    STREAM_CPU_SHARE = 0.03
    COMMAND_CPU_SHARE = 0.05
    INTAKE_WINDOW_S = 0.01
    #: The streams' share in a window after one with more than ``STREAM_FLOOD_ARRIVALS`` setpoints
    #: and poses (5 000 a second, five times a 1 kHz stream): a flood. The e-stop commands keep
    #: theirs: at 0.5 % too, their FIFO held the flooding link so long that the daemon's RSS grew
    #: 20–29 MB over bench_fuzz's floods, against 6–10 MB (docs/zenoh.md).
    STREAM_FLOOD_CPU_SHARE = 0.005
    STREAM_FLOOD_ARRIVALS = 50

    def __init__(self, ports: Ports, bus_config: BusConfig, *, poll_s: float = 0.002):
        self.ports = ports
        self.config = bus_config
        name = getattr(ports, "name", None) or bus_config.name
        self.keys = Keys(validate_name(name))
        rate = bus_config.telemetry_rate_hz
        if rate is not None and not rate > 0:
            raise ValueError(f"bus.telemetry_rate_hz: must be positive, got {rate}")
        self._period_ns = int(1e9 / rate) if rate else 0
        self.poll_s = poll_s
        self.counters = BusCounters()
        self.networking = ""
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._status_lock = threading.Lock()
        self._reader = ports.ring.reader()
        self._events = ports.events.cursor(from_start=True)
        self._next_due_ns = 0
        self._intakes: list[threading.Thread] = []
        self._intake_subs: list[Any] = []
        # The intake threads call the ports one at a time. E-stop commands and the streams
        # (setpoints, poses) each spend their own CPU budget: a setpoint flood cannot delay an engage.
        self._intake_lock = threading.Lock()
        window = self.INTAKE_WINDOW_S
        self._command_budget = CpuBudget(self.COMMAND_CPU_SHARE, window)
        self._stream_budget = CpuBudget(
            self.STREAM_CPU_SHARE, window, self.STREAM_FLOOD_CPU_SHARE, self.STREAM_FLOOD_ARRIVALS
        )

    @property
    def intake_flood_windows(self) -> int:
        """Windows the stream intake spent at its flood share (``STREAM_FLOOD_CPU_SHARE``)."""
        return self._stream_budget.flood_windows

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ZenohBus:
        if self.session is not None:
            raise RuntimeError("ZenohBus already started")
        cfg = self.config
        # A bad config file or endpoint raises ZenohConfigError (a ValueError), one line.
        self.session, self.networking = open_daemon_session(
            config_file=cfg.zenoh_config, listen=cfg.listen, connect=cfg.connect
        )
        s, k = self.session, self.keys
        self._reader = self.ports.ring.reader()  # telemetry from now on
        # BLOCK even for telemetry: DROP silently loses bursts (docs/architecture.md), while a blocked put only
        # holds this thread; the ring absorbs it and any rows the loop laps are counted.
        self._telemetry_pub = s.declare_publisher(
            k.telemetry,
            encoding=JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA,
        )
        reliable = {"encoding": JSON, "congestion_control": zenoh.CongestionControl.BLOCK}
        self._status_pub = s.declare_publisher(k.status, priority=zenoh.Priority.DATA_HIGH, **reliable)
        self._events_pub = s.declare_publisher(k.events, priority=zenoh.Priority.DATA_HIGH, **reliable)
        self._declared += [self._telemetry_pub, self._status_pub, self._events_pub]
        self._declared += [
            s.declare_queryable(k.query_status, self._answer(k.query_status, lambda: encode(self._status()))),
            s.declare_queryable(k.query_config, self._answer(k.query_config, lambda: _json(self.ports.config_json()))),
            s.declare_queryable(k.query_gains, self._answer(k.query_gains, lambda: _json(self.ports.gains_json()))),
            s.liveliness().declare_token(k.alive),
        ]
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"zenoh-bus-{k.name}", daemon=True)
        self._thread.start()
        # Every input waits in a channel of Zenoh's, not in a Python callback: a flood costs the GIL
        # only for what the intake threads take, within their CPU share (``_run_intake``).
        ring, fifo = (
            zenoh.handlers.RingChannel(self.QUEUE_LENGTH),
            zenoh.handlers.FifoChannel(self.COMMAND_QUEUE_LENGTH),
        )
        self._intakes, self._intake_subs = [], []
        commands, streams = self._command_budget, self._stream_budget
        for kind, key, port, counter, channel, budget, newest_only in (
            ("estop", k.estop, self.ports.on_estop_payload, "estops_received", fifo, commands, False),
            ("release", k.release, self._release_port(), "releases_received", fifo, commands, False),
            ("setpoint", k.setpoint, self.ports.on_setpoint_payload, "setpoints_received", ring, streams, True),
            ("pose", k.pose_measured, self.ports.on_pose_payload, "poses_received", ring, streams, True),
        ):
            sub = s.declare_subscriber(key, channel)
            self._intake_subs.append(sub)
            t = threading.Thread(
                target=self._run_intake,
                args=(kind, sub.handler, port, counter, budget, newest_only),
                name=f"zenoh-{kind}-{k.name}",
                daemon=True,
            )
            self._intakes.append(t)
            t.start()
        return self

    def stop(self) -> None:
        """Publish a last status, undeclare everything and close the session (idempotent)."""
        self._stop.set()
        # An intake thread waits in its handler's recv(): undeclaring the subscriber closes the
        # channel, which wakes it (and frees a receive task held by a full FIFO).
        for sub in self._intake_subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        self._intake_subs = []
        for t in (self._thread, *self._intakes):
            if t is not None:
                t.join(timeout=5.0)
        self._thread, self._intakes = None, []
        if self.session is None:
            return
        try:
            self._drain_events()
            self._publish_status()
        except Exception as exc:  # the session may already be failing; closing matters more
            log.warning("final status not published: %s", exc)
        for obj in reversed(self._declared):
            with contextlib.suppress(Exception):  # already undeclared by a closing session
                obj.undeclare()
        self._declared.clear()
        self.session.close()
        self.session = None

    def __enter__(self) -> ZenohBus:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ inputs (Zenoh threads)
    def _oversized(self, sample: zenoh.Sample, kind: str) -> bool:
        """Refuse a payload on its size alone (no copy, no parse: a 10 MiB payload costs nothing)."""
        size = len(sample.payload)
        if size <= MAX_INPUT_PAYLOAD_BYTES:
            return False
        self.counters.inputs_oversized += 1
        refuse = getattr(self.ports, "on_input_refused", None)
        if refuse is not None:
            refuse(kind, "oversized", f"{kind} payload of {size} bytes over the {MAX_INPUT_PAYLOAD_BYTES}-byte limit")
        return True

    def _release_port(self) -> Callable[[bytes], None]:
        port = getattr(self.ports, "on_release_payload", None)
        if port is not None:
            return port

        def refuse(payload: bytes) -> None:
            self.counters.handler_errors += 1
            log.error("these ports take no releases on %s", self.keys.release)

        return refuse

    def _run_intake(
        self,
        kind: str,
        handler: Any,
        port: Callable[[bytes], None],
        counter: str,
        budget: CpuBudget,
        newest_only: bool,
    ) -> None:
        """Take one key's payloads from Zenoh's channel into the ports, in arrival order.

        ``recv`` waits in Zenoh without the GIL. The intake threads of a group (e-stop commands;
        setpoints and poses) share one CPU budget, ``COMMAND_CPU_SHARE`` or ``STREAM_CPU_SHARE`` of each
        ``INTAKE_WINDOW_S``: once it is spent, a thread sleeps (letting go of the GIL) to the end
        of the window; meanwhile a ring keeps only the newest and a FIFO holds Zenoh's receive
        task. Decoding a hostile flood at line rate would otherwise hold the GIL most of the time,
        and the loop waits for the GIL every tick. An e-stop intake that must rest engages the
        e-stop first (``ports.on_estop_flood``): an engage may wait behind the flood.

        With ``newest_only`` (setpoints, poses) the thread takes the newest payload waiting and
        skips the older ones, counted in ``inputs_superseded``: the loop would only take the newest
        anyway (a newest-wins hand-off), and checking each in turn lets a stream faster than the
        intake queue up, each setpoint later than the one before.
        """
        counters = self.counters
        flooded = getattr(self.ports, "on_estop_flood", None) if kind == "estop" else None
        while not self._stop.is_set():
            try:
                sample = handler.recv()
            except Exception as exc:  # the subscriber was undeclared (stop) or the session closed
                if not self._stop.is_set():
                    log.error("%s intake stopped: %s", kind, exc)
                return
            setattr(counters, counter, getattr(counters, counter) + 1)
            arrivals = 1
            while not self._stop.is_set():
                if newest_only:
                    sample, skipped = self._newest(handler, sample, counter)
                    arrivals += skipped
                with self._intake_lock:
                    rest_ns = budget.rest_ns(time.monotonic_ns())
                    budget.arrived(arrivals)
                    arrivals = 0
                    if rest_ns == 0:
                        cpu_before = time.thread_time_ns()
                        try:
                            if not self._oversized(sample, kind):
                                port(sample.payload.to_bytes())
                        except Exception as exc:  # a port must never raise; count it, keep the bus up
                            counters.handler_errors += 1
                            log.error("%s handler failed: %s", kind, exc)
                        spent = time.thread_time_ns() - cpu_before
                        budget.spend(spent)
                        counters.intake_cpu_ns += spent
                        break
                counters.intake_rests += 1
                if flooded is not None:
                    with self._intake_lock:
                        flooded()
                time.sleep(rest_ns * 1e-9)

    def _newest(self, handler: Any, sample: zenoh.Sample, counter: str) -> tuple[zenoh.Sample, int]:
        """The newest payload in the ring, starting from ``sample``, and how many it skipped (counted)."""
        counters = self.counters
        skipped = 0
        while True:
            try:
                newer = handler.try_recv()
            except Exception:  # closed by stop(): the next recv() says so
                return sample, skipped
            if newer is None:
                return sample, skipped
            sample = newer
            skipped += 1
            setattr(counters, counter, getattr(counters, counter) + 1)
            counters.inputs_superseded += 1

    def _call_idle(self) -> None:
        """``ports.on_input_idle`` (rejection summaries), from the publisher thread, between intakes."""
        idle = getattr(self.ports, "on_input_idle", None)
        if idle is None:
            return
        try:
            with self._intake_lock:
                idle()
        except Exception as exc:
            self.counters.handler_errors += 1
            log.error("idle handler failed: %s", exc)

    def _answer(self, key: str, body):
        def on_query(query: zenoh.Query) -> None:
            try:
                query.reply(key, body(), encoding=JSON)
                self.counters.queries_answered += 1
            except Exception as exc:
                self.counters.handler_errors += 1
                query.reply_err(f"{key}: {exc}".encode())

        return on_query

    # ------------------------------------------------------------------ outputs (publisher thread)
    def _run(self) -> None:
        next_status = next_idle = 0.0
        last_state = -1
        while not self._stop.is_set():
            if time.monotonic() >= next_idle:
                next_idle = time.monotonic() + self.IDLE_PERIOD_S
                self._call_idle()
            try:
                state = self._publish_telemetry()
                had_events = self._drain_events()
                now = time.monotonic()
                changed = state is not None and state != last_state
                if changed:
                    last_state = state
                if had_events or changed or now >= next_status:
                    self._publish_status()
                    next_status = now + self.STATUS_PERIOD_S
            except Exception as exc:  # keep publishing; a closed session ends with stop()
                self.counters.handler_errors += 1
                log.error("bus publisher: %s", exc)
                self._stop.wait(0.1)
            self._stop.wait(self.poll_s)

    def _publish_telemetry(self) -> int | None:
        """Publish the new rows (decimated if configured); returns the newest row's state code."""
        batch = self._reader.read_from_non_rt()
        c = self.counters
        if batch.dropped:
            c.telemetry_dropped += batch.dropped
        n = len(batch)
        if not n:
            return None
        t0 = time.thread_time_ns()
        put = self._telemetry_pub.put
        tool = getattr(self.ports, "tool", None)  # the probe tip poses are derived here, off the loop
        stamp_col = ROW_INT_INDEX["stamp_ns"]
        period = self._period_ns
        for ints, floats in zip(batch.ints.tolist(), batch.floats.tolist(), strict=True):
            if period:
                stamp = ints[stamp_col]
                if stamp < self._next_due_ns:
                    c.telemetry_decimated += 1
                    continue
                # keep to a grid so jitter does not slow the rate; resync after a gap
                self._next_due_ns = self._next_due_ns + period if stamp - self._next_due_ns < period else stamp + period
            put(encode(telemetry_from_lists(ints, floats, tool)))
            c.telemetry_published += 1
        c.publish_cpu_ns += time.thread_time_ns() - t0
        return int(batch.ints[n - 1][ROW_INT_INDEX["state_code"]])

    def _drain_events(self) -> bool:
        events = self._events.read_from_non_rt()
        for ev in events:
            self._events_pub.put(encode(ev))
            self.counters.events_published += 1
        return bool(events)

    def _status(self) -> Status:
        st = self.ports.status()
        # The bus is the one that sees telemetry drops: report them in the status it serves.
        dropped = self.counters.telemetry_dropped
        if dropped > st.counters.telemetry_dropped:
            st.counters.telemetry_dropped = dropped
        return st

    def _publish_status(self) -> None:
        with self._status_lock:
            self._status_pub.put(encode(self._status()))
            self.counters.status_published += 1


def _json(obj: Any) -> bytes:
    """Strict JSON (no NaN/Infinity literals): non-finite floats become null."""
    return json.dumps(_finite(obj), default=str, allow_nan=False).encode()


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def discover_platforms(session: zenoh.Session, timeout_s: float, settle_s: float = 0.25) -> list[str]:
    """Names of the daemons whose liveliness token this session sees, once the set stops growing.

    Gossip connects a new peer to the daemons one by one, so one look right after opening may see
    only the first; poll until the set has been stable for ``settle_s`` (bounded by ``timeout_s``).
    """
    deadline = time.monotonic() + max(0.0, timeout_s)
    seen: set[str] = set()
    stable_since = time.monotonic()
    while True:
        remaining = deadline - time.monotonic()
        replies = session.liveliness().get(Keys("*").alive, timeout=max(0.05, min(0.5, remaining)))
        names = {name_of_key(r.ok.key_expr) for r in replies if r.ok is not None}
        now = time.monotonic()
        if names != seen:
            seen, stable_since = names, now
        if (seen and now - stable_since >= settle_s) or now >= deadline:
            return sorted(seen)
        time.sleep(0.05)
