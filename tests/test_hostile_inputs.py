"""Hostile and careless input (issue 16): every failure the attack found, one test each.

Unit level on the real parts (decode, SetpointValidator, EStopLatch, TrackerGate, CommandInputs),
then over real Zenoh sessions on 127.0.0.1 against the bus, then the real daemon on the simulated
plant.
"""

from __future__ import annotations

import itertools
import json
import time

import numpy as np
import pytest
import zenoh
from test_bus import Collector, make_bus, publisher, sessions  # noqa: F401  (fixtures)
from test_bus_ports import LoopbackPorts, free_port, setpoint, wait_until

from stewart_rt.config.loader import load_config, with_overrides
from stewart_rt.core.safety import (
    MAX_SOURCES,
    EStopLatch,
    Rejection,
    RejectionSummary,
    SafetyConfig,
    SetpointValidator,
    TrackerGate,
)
from stewart_rt.edges.zenoh_bus import Keys
from stewart_rt.edges.zenoh_config import open_client_session
from stewart_rt.msgs.messages import (
    MAX_INPUT_PAYLOAD_BYTES,
    MAX_SEQ,
    EStop,
    Event,
    MessageError,
    PoseMeasured,
    Setpoint,
    Status,
    decode,
    encode,
)
from stewart_rt.msgs.rows import STATES

NOW = 1_800_000_000_000_000_000


def raw_setpoint(**fields) -> bytes:
    body = {"seq": 1, "stamp_ns": NOW, "pose": [0, 0, 0, 0, 0, 0]} | fields
    return json.dumps(body).encode()


# ---------------------------------------------------------------------------------- decoding (1, 2, 10)


@pytest.mark.parametrize("seq", [2**63, 2**63 - 1, MAX_SEQ + 1, 2**64, 2**200])
def test_a_seq_the_rows_cannot_hold_is_refused_at_decode(seq):
    with pytest.raises(MessageError) as exc:
        decode(Setpoint, raw_setpoint(seq=seq))
    assert exc.value.reason == "invalid"
    assert decode(Setpoint, raw_setpoint(seq=MAX_SEQ)).seq == MAX_SEQ


@pytest.mark.parametrize(
    "fields", [{"stamp_ns": 2**63}, {"source": "x" * 65}, {"schema_version": 2**40}, {"stamp_ns": -1}]
)
def test_every_bounded_field_is_checked_at_decode(fields):
    with pytest.raises(MessageError):
        decode(Setpoint, raw_setpoint(**fields))


def test_an_oversized_payload_is_refused_before_parsing():
    huge = b'{"seq": 1, "stamp_ns": 1, "pose": [0, 0, 0, 0, 0, 0], "source": "' + b"x" * (10 << 20) + b'"}'
    with pytest.raises(MessageError) as exc:
        decode(Setpoint, huge, MAX_INPUT_PAYLOAD_BYTES)
    assert exc.value.reason == "oversized"
    assert len(str(exc.value)) < 200


@pytest.mark.parametrize("depth", [1000, 1500, 4000])
@pytest.mark.parametrize("where", ["pose", "extra", "top"])
def test_deep_nesting_is_a_counted_rejection_with_an_event(depth, where):
    nest = b"[" * depth + b"]" * depth
    payload = {
        "pose": b'{"seq":1,"stamp_ns":1,"pose":' + nest + b"}",
        "extra": b'{"seq":1,"stamp_ns":1,"pose":[0,0,0,0,0,0],"x":' + nest + b"}",  # skipped when peeking
        "top": nest,
    }[where]
    with pytest.raises(MessageError) as exc:  # not RecursionError
        decode(Setpoint, payload)
    assert exc.value.reason in ("malformed", "invalid")
    ports = LoopbackPorts()
    ports.on_setpoint_payload(payload)
    assert ports.counters.setpoints_rejected == 1
    assert [e.kind for e in ports.events.cursor().read_from_non_rt()] == ["rejection"]


def test_rejection_texts_do_not_quote_a_long_payload():
    with pytest.raises(MessageError) as exc:
        decode(Setpoint, b'{"seq": 1, "pose": "' + b"A" * 3000 + b'"}')
    assert len(str(exc.value)) <= 200


# ---------------------------------------------------------------------------------- validator (5, 6, 10)


@pytest.fixture
def validator(rotary):
    return SetpointValidator(rotary, SafetyConfig())


def sp(seq=1, stamp=NOW, source="t", pose=(0, 0, 0, 0, 0, 0)):
    return Setpoint(seq=seq, stamp_ns=stamp, pose=list(pose), source=source)


def test_an_unstamped_setpoint_is_stale(validator):
    with pytest.raises(Rejection) as exc:
        validator.check(sp(stamp=0), NOW)
    assert exc.value.reason == "stale"


def test_a_far_future_stamp_is_stale(validator):
    with pytest.raises(Rejection) as exc:
        validator.check(sp(stamp=NOW + 500_000_000), NOW)
    assert exc.value.reason == "stale"


def test_the_sequence_table_is_bounded(validator):
    for i in range(5 * MAX_SOURCES):
        validator.check(sp(source=f"s{i}"), NOW)
    assert validator.sources == MAX_SOURCES


def test_a_poisoned_sequence_blocks_its_source_only_within_the_freshness_window(validator):
    validator.check(sp(seq=10, source="victim"), NOW)
    validator.check(sp(seq=MAX_SEQ, source="victim", stamp=NOW + 1), NOW + 1)  # the forger
    with pytest.raises(Rejection):
        validator.check(sp(seq=11, source="victim", stamp=NOW + 2), NOW + 2)
    later = NOW + int(1.1e9)  # past setpoint_max_age_s: the forged sequence is forgotten
    assert validator.check(sp(seq=12, source="victim", stamp=later), later) is not None
    with pytest.raises(Rejection):
        validator.check(sp(seq=12, source="victim", stamp=later + 1), later + 1)  # ordering still holds


def test_out_of_order_reasons_do_not_quote_the_source(validator):
    validator.check(sp(seq=5, source="s" * 64), NOW)
    with pytest.raises(Rejection) as exc:
        validator.check(sp(seq=4, source="s" * 64), NOW)
    assert "s" * 10 not in exc.value.message


# ---------------------------------------------------------------------------------- e-stop latch (3)


def test_an_engage_followed_at_once_by_a_release_is_latched_then_released():
    latch = EStopLatch()
    latch.engage("pedal")
    latch.release("console")
    assert latch.poll() == ("engage", "pedal")  # this tick
    assert latch.poll() == ("release", "console")  # the next
    assert latch.poll() is None


def test_a_release_that_raced_ahead_of_an_engage_does_not_cancel_it():
    latch = EStopLatch()
    latch.release("console")
    latch.engage("pedal")
    assert latch.poll() == ("engage", "pedal")
    assert latch.poll()[0] == "ignored"
    assert latch.poll() is None


def test_many_engages_in_one_tick_are_one_engage_and_none_is_lost():
    latch = EStopLatch()
    for _ in range(100):
        latch.engage()
        latch.release()
    assert latch.poll()[0] == "engage"
    assert latch.poll()[0] == "release"


# ---------------------------------------------------------------------------------- tracker (7)


@pytest.fixture
def gate():
    return TrackerGate.for_safety(SafetyConfig(), max_age_s=0.05)


@pytest.mark.parametrize(
    ("pose", "stamp", "reason"),
    [
        ([0] * 6, 2**63 - 1, "stale"),
        ([0] * 6, 0, "stale"),
        ([1e300, 0, 0, 0, 0, 0], NOW, "out_of_envelope"),
        ([0, 0, 0, float("inf"), 0, 0], NOW, "non_finite"),
    ],
)
def test_implausible_tracker_poses_are_refused(gate, pose, stamp, reason):
    with pytest.raises(Rejection) as exc:
        gate.accept(np.array(pose, dtype=float), stamp, NOW)
    assert exc.value.reason == reason


def test_one_spoofed_pose_does_not_make_a_tracker_live(gate):
    gate.accept(np.array([0.004, 0, 0, 0, 0, 0]), NOW, NOW)
    assert not gate.live(NOW)


def test_a_tracker_is_live_at_a_steady_rate_and_not_after_a_jump(gate):
    period = 20_000_000  # 50 Hz
    for k in range(12):
        gate.accept(np.array([0.001 * k / 12, 0, 0, 0, 0, 0]), NOW + k * period, NOW + k * period)
    assert gate.live(NOW + 11 * period)
    with pytest.raises(Rejection):
        gate.accept(np.array([0.02, 0, 0, 0, 0, 0]), NOW + 12 * period, NOW + 12 * period)
    assert not gate.live(NOW + 12 * period)


# ---------------------------------------------------------------------------------- aggregation (8)


def test_a_flood_of_rejections_is_one_event_then_one_summary_a_second():
    summary = RejectionSummary(period_s=1.0)
    events = [summary.add("invalid", f"bad {i}", NOW + i * 100_000) for i in range(20_000)]  # 2 s at 10 kHz
    events.append(summary.flush(NOW + 3 * 10**9))
    texts = [e for e in events if e]
    assert summary.total == 20_000 and 2 <= len(texts) <= 4
    assert texts[0] == "bad 0" and "invalid" in texts[1]


def test_a_fault_event_survives_a_rejection_flood_in_the_event_ring():
    ports = LoopbackPorts()
    cursor = ports.events.cursor()
    for i in range(50_000):  # more than the event ring holds, had each been an event
        ports.on_setpoint_payload(b"{bad %d" % i)
    ports.on_estop_payload(encode(EStop(stamp_ns=time.time_ns(), engage=True, source="pedal")))
    events = cursor.read_from_non_rt()
    assert cursor.dropped_total == 0
    assert [e.kind for e in events if e.kind != "rejection"] == ["estop"]
    assert ports.counters.setpoints_rejected == 50_000


# ---------------------------------------------------------------------------------- over the bus (2, 3)


def test_an_oversized_setpoint_on_the_bus_is_refused_on_its_size(make_bus, sessions):  # noqa: F811
    ports, bus, endpoint = make_bus()
    pub = publisher(sessions(endpoint), bus.keys.setpoint)
    pub.put(setpoint([0.003, 0, 0, 0, 0, 0], seq=1))
    assert wait_until(lambda: ports.target_seq == 1)
    pub.put(b"[" * (10 << 20))  # over Zenoh's 64 KiB transport limit: dropped inside Zenoh
    pub.put(b"[" * 8192)  # under it, over the bus's own 4 KiB limit: refused on its length
    assert wait_until(lambda: bus.counters.inputs_oversized == 1)  # before a newer one supersedes it
    pub.put(setpoint([0.004, 0, 0, 0, 0, 0], seq=2))
    assert wait_until(lambda: ports.target_seq == 2)
    assert bus.counters.inputs_oversized == 1
    assert ports.counters.setpoints_rejected == 1 and ports.last_rejection.startswith("oversized")


def test_a_release_must_be_fresh(make_bus, sessions):  # noqa: F811
    ports, bus, endpoint = make_bus()
    client = sessions(endpoint)
    publisher(client, bus.keys.estop).put(encode(EStop(stamp_ns=time.time_ns(), engage=True)))
    assert wait_until(lambda: ports.estop)
    release = publisher(client, bus.keys.release)
    release.put(encode(EStop(stamp_ns=86_400 * 10**9, engage=False)))  # stamped in 1970
    release.put(encode(EStop(stamp_ns=0, engage=False)))
    assert wait_until(lambda: ports.counters.releases_refused == 2)
    assert ports.estop
    release.put(encode(EStop(stamp_ns=time.time_ns(), engage=False)))
    assert wait_until(lambda: not ports.estop)


# ---------------------------------------------------------------------------------- the daemon


class BusDaemon:
    """The real daemon in this process on the simulated plant, with its bus on a loopback port."""

    def __init__(self, **sections):
        import threading

        from stewart_rt.service.daemon import Daemon

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        base = {
            "bus": {"enabled": True, "name": "hostile", "listen": self.endpoint},
            "loop": {"realtime": False, "rate_hz": 250.0},
        }
        for k, v in sections.items():
            base.setdefault(k, {}).update(v)
        self.daemon = Daemon(with_overrides(load_config(None), **base))
        self.reader = self.daemon.ring.reader(from_start=True)
        self.events = self.daemon.events.cursor()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.summary = None

    def _run(self):
        self.daemon.start_threads()
        try:
            self.summary = self.daemon.run()
        finally:
            self.daemon.stop_threads()

    def __enter__(self):
        self.thread.start()
        assert wait_until(lambda: self.daemon.ring.head > 20, timeout_s=60)
        self.session = open_client_session(connect=[self.endpoint])
        self.keys = Keys("hostile")
        return self

    def __exit__(self, *exc):
        self.session.close()
        self.daemon.request_stop()
        self.thread.join(timeout=30)
        assert not self.thread.is_alive()


def test_seq_2_63_over_the_bus_is_rejected_and_the_daemon_keeps_running():
    with BusDaemon() as d:
        pub = publisher(d.session, d.keys.setpoint)
        pub.put(raw_setpoint(seq=2**63, stamp_ns=time.time_ns(), pose=[0.01, 0, 0, 0, 0, 0]))
        assert wait_until(lambda: d.daemon.counters.setpoints_rejected == 1)
        head = d.daemon.ring.head
        assert wait_until(lambda: d.daemon.ring.head > head + 50)
        assert d.daemon.last_rejection.startswith("invalid")
    assert d.summary.state == "stopped"


def test_engage_then_release_at_once_over_zenoh_always_stops_the_platform():
    pairs = 20
    with BusDaemon(safety={"watchdog_hold_s": 30.0, "watchdog_home_s": 60.0}) as d:
        engage = publisher(d.session, d.keys.estop)
        release = publisher(d.session, d.keys.release)
        bus = d.daemon._threads[0]
        overtaken = 0
        for i in range(pairs):
            engage.put(encode(EStop(stamp_ns=time.time_ns(), engage=True, reason=f"pair {i}")))
            release.put(encode(EStop(stamp_ns=time.time_ns(), engage=False)))
            # both arrived, then the loop acted on both: the next pair is a new race
            assert wait_until(
                lambda want=(i + 1, i + 1 + overtaken): (
                    (bus.counters.estops_received, bus.counters.releases_received) == want
                )
            )
            assert wait_until(lambda: d.daemon.inputs.estop.poll_idle)
            if d.daemon.supervisor.state == "estop":
                # Zenoh does not order puts on two keys: this release overtook its engage, so it
                # did not cancel it (an event says so) and the platform stays stopped until a new
                # release.
                overtaken += 1
                release.put(encode(EStop(stamp_ns=time.time_ns(), engage=False)))
            assert wait_until(lambda: d.daemon.inputs.estop.poll_idle and d.daemon.state == "running")
        events = d.events.read_from_non_rt()
        rows = d.reader.read_from_non_rt()
    kinds = [e.kind for e in events if e.kind in ("estop", "release", "info")]
    assert kinds.count("estop") == pairs, [(e.kind, e.message) for e in events]
    assert kinds.count("release") == pairs
    states = [STATES[int(s)] for s in rows.ints[:, 3]]
    runs = sum(1 for a, b in itertools.pairwise(states) if a != "estop" and b == "estop")
    assert runs == pairs  # every engage held the platform for at least one tick
    ignored = [e for e in events if e.kind == "info" and e.message.startswith("release ignored")]
    assert len(ignored) == overtaken  # each overtaken release said so


def test_relax_mode_estop_on_the_sim_does_not_cycle_faults_or_arm_closed_loop():
    with BusDaemon(safety={"estop_mode": "relax", "watchdog_hold_s": 30.0, "watchdog_home_s": 60.0}) as d:
        d.events.read_from_non_rt()
        publisher(d.session, d.keys.estop).put(encode(EStop(stamp_ns=time.time_ns(), engage=True)))
        assert wait_until(lambda: d.daemon.supervisor.state == "estop")
        time.sleep(1.5)  # the old daemon cycled through fault and reconnect every 240 ms here
        during = d.events.read_from_non_rt()
        publisher(d.session, d.keys.release).put(encode(EStop(stamp_ns=time.time_ns(), engage=False)))
        assert wait_until(lambda: d.daemon.state == "running", timeout_s=20)
    kinds = [e.kind for e in during]
    assert kinds.count("fault") <= 1 and "reconnect" not in kinds
    assert not any(e.kind == "mode" and "armed" in e.message for e in during)


def test_a_flood_of_bad_setpoints_over_the_bus_leaves_faults_and_estops_in_the_log():
    with BusDaemon(safety={"watchdog_hold_s": 30.0, "watchdog_home_s": 60.0}) as d:
        watcher = Collector(d.session, d.keys.events, Event)
        statuses = Collector(d.session, d.keys.status, Status)
        pub = d.session.declare_publisher(d.keys.setpoint, congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_until(lambda: pub.matching_status.matching)
        for i in range(5000):
            pub.put(b'{"seq": %d, "pose": "x"}' % i)
        publisher(d.session, d.keys.estop).put(encode(EStop(stamp_ns=time.time_ns(), engage=True)))
        assert wait_until(lambda: any(e.kind == "estop" for e in watcher.messages()))
        from stewart_rt.edges.zenoh_bus import ZenohBus

        bus = next(t for t in d.daemon._threads if isinstance(t, ZenohBus))

        def checked() -> int:  # taken from the ring and not skipped for a newer one
            return bus.counters.setpoints_received - bus.counters.inputs_superseded

        def settled() -> bool:  # every setpoint the intake checked was rejected
            return checked() > 0 and d.daemon.counters.setpoints_rejected == checked()

        assert wait_until(settled, 20)
        time.sleep(0.3)
        assert settled()
        taken = checked()
        assert wait_until(lambda: any(s.counters.setpoints_rejected == taken for s in statuses.messages()), 20)
    rejections = [e for e in watcher.messages() if e.kind == "rejection"]
    assert len(rejections) < 20  # one event, then summaries: not one per message
    # Zenoh's ring of 64 kept the newest while the intake worked; older ones went unread, uncounted,
    # and of those it read, the intake checked only the newest waiting each time.
    assert 64 <= bus.counters.setpoints_received <= 5000 and bus.counters.inputs_superseded > 0
    # Not asserted: that the intake took its flood share. Whether over 50 arrive inside one 10 ms
    # window depends on how fast this machine sends (under CI load once, none did); the share
    # itself is tested in test_bus.py's CpuBudget test.
    assert d.daemon.counters.setpoints_accepted == 0


def test_a_tracker_arms_closed_loop_only_when_live():
    """A single spoofed pose (or a burst at the wrong rate) does not arm; a steady tracker does."""
    import dataclasses

    from stewart_rt.service.daemon import Daemon

    cfg = with_overrides(
        load_config(None),
        bus={"enabled": True, "name": "gate"},
        loop={"realtime": False, "rate_hz": 250.0},
        safety={"watchdog_hold_s": 30.0, "watchdog_home_s": 60.0},
    )
    d = Daemon(cfg)
    d._board_feedback = False  # as on a Maestro without pot feedback
    now = time.time_ns()
    d.on_pose_payload(encode(PoseMeasured(stamp_ns=now, pose=[0.004, 0, 0, 0, 0, 0])))
    assert d._measured_q(None, d.inputs.tracker_sample(now)) is None
    for k in range(1, 12):
        stamp = now + k * 20_000_000
        d.inputs._wall_ns = lambda s=stamp: s  # the receive clock at that pose's arrival
        d.on_pose_payload(encode(PoseMeasured(stamp_ns=stamp, pose=[0.004, 0, 0, 0, 0, 0])))
    assert d._measured_q(None, d.inputs.tracker_sample(stamp)) is not None
    assert dataclasses.is_dataclass(d.inputs.tracker.peek_from_rt())
