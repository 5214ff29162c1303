"""ZenohBus against real Zenoh sessions on 127.0.0.1 (random ports, multicast scouting off).

The daemon side is :class:`test_bus_ports.LoopbackPorts`: real decode/validation/hand-off parts
without a control loop, so every test pins the bus's own behaviour.
"""

from __future__ import annotations

import json
import time

import pytest
import zenoh
from test_bus_ports import LoopbackPorts, free_port, setpoint, wait_until

from stewart_rt.config.loader import BusConfig
from stewart_rt.edges.zenoh_bus import CpuBudget, Keys, ZenohBus, name_of_key, validate_name
from stewart_rt.edges.zenoh_config import open_client_session
from stewart_rt.msgs.messages import EStop, Event, PoseMeasured, Status, Telemetry, decode, encode


@pytest.fixture
def sessions():
    """Opens client sessions and closes them all at the end (an unclosed session hangs exit)."""
    opened: list[zenoh.Session] = []

    def open_(*endpoints: str) -> zenoh.Session:
        s = open_client_session(connect=list(endpoints))
        opened.append(s)
        return s

    yield open_
    for s in opened:
        s.close()


@pytest.fixture
def make_bus():
    buses: list[ZenohBus] = []

    def make(
        name: str = "stewart", *, connect: tuple[str, ...] = (), ports_type: type = LoopbackPorts, **bus_kw
    ) -> tuple[LoopbackPorts, ZenohBus, str]:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        ports = ports_type(name)
        bus = ZenohBus(ports, BusConfig(name=name, listen=endpoint, connect=connect, **bus_kw)).start()
        buses.append(bus)
        return ports, bus, endpoint

    yield make
    for b in buses:
        b.stop()


def publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: pub.matching_status.matching), f"nobody subscribes to {key}"
    return pub


class Collector:
    """Subscribes to a key expression and keeps (key, decoded message) pairs."""

    def __init__(self, session: zenoh.Session, key: str, kind: type):
        self.items: list[tuple[str, object]] = []
        self.sub = session.declare_subscriber(
            key, lambda s: self.items.append((str(s.key_expr), decode(kind, bytes(s.payload))))
        )

    def messages(self) -> list:
        return [m for _, m in self.items]


def test_keys_live_under_the_platform_name():
    k = Keys("left")
    assert (k.setpoint, k.estop, k.pose_measured) == (
        "stewart/left/cmd/setpoint",
        "stewart/left/cmd/estop",
        "stewart/left/state/pose_measured",
    )
    assert (k.telemetry, k.status, k.events, k.alive) == (
        "stewart/left/state/telemetry",
        "stewart/left/state/status",
        "stewart/left/state/events",
        "stewart/left/alive",
    )
    assert (k.query_status, k.query_config, k.query_gains) == (
        "stewart/left/status",
        "stewart/left/config",
        "stewart/left/gains",
    )
    assert Keys("*").telemetry == "stewart/*/state/telemetry"
    assert name_of_key("stewart/right/state/status") == "right"
    for bad in ("", "a/b", "a*", "has space", "x$"):
        with pytest.raises(ValueError, match="platform name"):
            validate_name(bad)


def test_a_setpoint_put_reaches_the_ports_as_the_new_target(make_bus, sessions):
    ports, bus, endpoint = make_bus()
    pub = publisher(sessions(endpoint), bus.keys.setpoint)
    pub.put(setpoint([0.01, 0, 0, 0, 0, 0.05], seq=3))
    assert wait_until(lambda: ports.target_seq == 3)
    assert ports.target.tolist() == [0.01, 0, 0, 0, 0, 0.05]
    assert bus.counters.setpoints_received == 1


REJECTIONS = [
    ("malformed", b'{"seq": 1, "pose": [0, 0'),
    ("schema_version", json.dumps({"schema_version": 99, "seq": 5, "stamp_ns": 1, "pose": [0] * 6}).encode()),
    ("non_finite", b'{"seq": 5, "stamp_ns": 0, "pose": [1e999, 0, 0, 0, 0, 0]}'),
    ("invalid", b'{"seq": 5, "stamp_ns": 0, "pose": [0, 0, 0]}'),
    ("out_of_envelope", None),  # built in the test: 1 m off home
    ("out_of_order", None),  # seq 1 after the accepted seq 2
]


@pytest.mark.parametrize(("reason", "payload"), REJECTIONS, ids=[r for r, _ in REJECTIONS])
def test_each_rejection_comes_back_on_status_and_events_and_the_target_stays(make_bus, sessions, reason, payload):
    ports, bus, endpoint = make_bus()
    client = sessions(endpoint)
    statuses = Collector(client, bus.keys.status, Status)
    events = Collector(client, bus.keys.events, Event)
    pub = publisher(client, bus.keys.setpoint)
    pub.put(setpoint([0, 0, 0.005, 0, 0, 0], seq=2))
    assert wait_until(lambda: ports.target_seq == 2)
    if payload is None:
        payload = setpoint([1.0, 0, 0, 0, 0, 0], seq=3) if reason == "out_of_envelope" else setpoint([0] * 6, seq=1)
    pub.put(payload)

    assert wait_until(
        lambda: any(s.last_rejection and s.last_rejection.startswith(reason) for s in statuses.messages())
    )
    assert wait_until(lambda: [e.reason for e in events.messages() if e.kind == "rejection"] == [reason])
    assert ports.target_seq == 2
    assert ports.target.tolist() == [0, 0, 0.005, 0, 0, 0]
    status = statuses.messages()[-1]
    assert (status.counters.setpoints_accepted, status.counters.setpoints_rejected) == (1, 1)


def test_estop_from_any_publisher_and_release_from_another(make_bus, sessions):
    _ports, bus, endpoint = make_bus()
    operator, bystander = sessions(endpoint), sessions(endpoint)
    statuses = Collector(operator, bus.keys.status, Status)
    publisher(bystander, bus.keys.estop).put(encode(EStop(stamp_ns=time.time_ns(), engage=True, source="bystander")))
    assert wait_until(lambda: any(s.estop and s.state == "estop" for s in statuses.messages()))
    # while engaged, setpoints are refused with the e-stop reason
    publisher(operator, bus.keys.setpoint).put(setpoint([0.002, 0, 0, 0, 0, 0], seq=1))
    assert wait_until(lambda: any((s.last_rejection or "").startswith("estop") for s in statuses.messages()))
    publisher(operator, bus.keys.release).put(encode(EStop(stamp_ns=time.time_ns(), engage=False, source="operator")))
    assert wait_until(lambda: not statuses.messages()[-1].estop)
    assert statuses.messages()[-1].state == "running"
    assert (bus.counters.estops_received, bus.counters.releases_received) == (1, 1)


def test_a_wildcard_estop_stops_every_platform(make_bus, sessions):
    left, _, endpoint = make_bus("left")
    right, _, _ = make_bus("right", connect=(endpoint,))
    client = sessions(endpoint)
    for name in ("left", "right"):  # gossip has connected us to both daemons
        publisher(client, Keys(name).estop)
    stop = encode(EStop(stamp_ns=time.time_ns(), engage=True))
    client.put(Keys("*").estop, stop, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: left.estop and right.estop)


def test_tracker_poses_reach_the_ports(make_bus, sessions):
    ports, bus, endpoint = make_bus()
    pub = publisher(sessions(endpoint), bus.keys.pose_measured)
    stamp = time.time_ns()
    pub.put(encode(PoseMeasured(stamp_ns=stamp, pose=[0.001, 0, 0, 0, 0, 0], source="tracker")))
    assert wait_until(lambda: ports.tracker.peek_from_rt() is not None)
    got = ports.tracker.peek_from_rt()
    assert (got.pose.tolist(), got.stamp_ns, got.live) == ([0.001, 0, 0, 0, 0, 0], stamp, False)  # not live yet


def test_every_tick_of_telemetry_arrives_in_order(make_bus, sessions):
    ports, bus, endpoint = make_bus()
    telemetry = Collector(sessions(endpoint), bus.keys.telemetry, Telemetry)
    assert wait_until(lambda: bus._telemetry_pub.matching_status.matching)
    ports.on_setpoint_payload(setpoint([0, 0, 0, 0.01, 0, 0], seq=4))
    for _ in range(200):
        ports.write_row()
    assert wait_until(lambda: len(telemetry.items) == 200)
    ticks = [t.tick for t in telemetry.messages()]
    assert ticks == list(range(200))
    last = telemetry.messages()[-1]
    assert (last.setpoint_seq, last.setpoint_pose[3], last.q_measured) == (4, 0.01, None)
    assert bus.counters.telemetry_dropped == 0


def test_telemetry_is_decimated_to_the_configured_rate_on_the_row_stamps(make_bus, sessions):
    ports, bus, endpoint = make_bus(telemetry_rate_hz=100.0)
    telemetry = Collector(sessions(endpoint), bus.keys.telemetry, Telemetry)
    assert wait_until(lambda: bus._telemetry_pub.matching_status.matching)
    t0 = time.time_ns()
    for i in range(500):  # half a second at 1 kHz: 100 Hz keeps every 10th row
        ports.write_row(stamp_ns=t0 + i * 1_000_000)
    assert wait_until(lambda: bus.counters.telemetry_published + bus.counters.telemetry_decimated == 500)
    assert wait_until(lambda: len(telemetry.items) == 50)
    assert [t.tick for t in telemetry.messages()] == list(range(0, 500, 10))


def test_a_reader_a_whole_ring_behind_counts_the_rows_it_lost(make_bus, sessions):
    ports, bus, _endpoint = make_bus()
    bus._stop.set()  # park the publisher thread so the loop laps it
    bus._thread.join()
    for _ in range(ports.ring.capacity + 100):
        ports.write_row()
    bus._publish_telemetry()
    assert bus.counters.telemetry_dropped >= 100
    assert bus._status().counters.telemetry_dropped == bus.counters.telemetry_dropped


def test_status_is_published_at_least_once_a_second_without_changes(make_bus, sessions):
    _, bus, endpoint = make_bus()
    statuses = Collector(sessions(endpoint), bus.keys.status, Status)
    assert wait_until(lambda: len(statuses.items) >= 2, timeout_s=5.0)
    assert statuses.messages()[-1].name == "stewart"


def test_queryables_answer_status_config_and_gains(make_bus, sessions):
    ports, bus, endpoint = make_bus("qtest")
    client = sessions(endpoint)
    ports.on_setpoint_payload(b"nope")
    replies = [r.ok for r in client.get(bus.keys.query_status, timeout=5.0) if r.ok]
    assert len(replies) == 1
    status = decode(Status, bytes(replies[0].payload))
    assert (status.name, status.counters.setpoints_rejected) == ("qtest", 1)
    assert status.last_rejection.startswith("malformed")
    (config,) = [json.loads(bytes(r.ok.payload)) for r in client.get(bus.keys.query_config, timeout=5.0) if r.ok]
    assert config["bus"]["pose_feedback_max_age_s"] == ports.config.bus.pose_feedback_max_age_s
    (gains,) = [json.loads(bytes(r.ok.payload)) for r in client.get(bus.keys.query_gains, timeout=5.0) if r.ok]
    assert gains == ports.gains_json()


def test_a_wildcard_follows_telemetry_and_status_of_two_platforms(make_bus, sessions):
    left, _, endpoint = make_bus("left")
    right, _, _ = make_bus("right", connect=(endpoint,))  # a second daemon joins the first
    watcher = sessions(endpoint)  # knows only the first daemon's endpoint: gossip finds the second
    telemetry = Collector(watcher, Keys("*").telemetry, Telemetry)
    statuses = Collector(watcher, Keys("*").status, Status)
    names = {"left", "right"}
    assert wait_until(lambda: {name_of_key(k) for k, _ in statuses.items} == names)
    for _ in range(3):
        left.write_row()
        right.write_row()
    assert wait_until(lambda: len(telemetry.items) == 6)
    assert {name_of_key(k) for k, _ in telemetry.items} == names
    replies = [r.ok for r in watcher.get(Keys("*").query_status, timeout=5.0) if r.ok]
    assert sorted(decode(Status, bytes(r.payload)).name for r in replies) == ["left", "right"]


def test_the_liveliness_token_lives_as_long_as_the_bus(make_bus, sessions):
    _, bus, endpoint = make_bus("alive-test")
    client = sessions(endpoint)
    alive = [str(r.ok.key_expr) for r in client.liveliness().get(Keys("*").alive, timeout=5.0) if r.ok]
    assert alive == ["stewart/alive-test/alive"]
    bus.stop()
    assert wait_until(lambda: not [r for r in client.liveliness().get(Keys("*").alive, timeout=1.0) if r.ok])


def test_a_second_daemon_on_the_default_port_joins_the_first(monkeypatch):
    """Two daemons with default networking: the second finds the block's first port taken and joins it.

    The block is moved to free ports of its own, so another Zenoh user on 7447 (a daemon someone
    left running, a parallel test run) cannot take the first port before this test does.
    """
    from test_zenoh_reachability import free_block

    from stewart_rt.edges.zenoh_config import PORT_ENV

    base = free_block()
    monkeypatch.setenv(PORT_ENV, str(base))
    first_ports, second_ports = LoopbackPorts("first"), LoopbackPorts("second")
    first = ZenohBus(first_ports, BusConfig(name="first"))
    first.start()
    try:
        assert f"listening on tcp/127.0.0.1:{base} " in first.networking
        with ZenohBus(second_ports, BusConfig(name="second")) as second:
            assert f"listening on tcp/127.0.0.1:{base + 1}" in second.networking
            assert f"connected to tcp/127.0.0.1:{base}" in second.networking
            # A client with default networking joins the mesh too and reaches the second through it.
            client = open_client_session()
            try:
                pub = client.declare_publisher(
                    Keys("second").setpoint, congestion_control=zenoh.CongestionControl.BLOCK
                )
                assert wait_until(lambda: pub.matching_status.matching)
                pub.put(setpoint([0, 0, 0, 0, 0.01, 0], seq=1))
                assert wait_until(lambda: second_ports.target_seq == 1)
                assert first_ports.target_seq == -1
            finally:
                client.close()
    finally:
        first.stop()


class BrokenTrackerPorts(LoopbackPorts):
    def on_pose_payload(self, payload: bytes) -> None:
        raise RuntimeError("tracker decoder crashed")


def test_a_port_that_raises_is_counted_and_the_bus_keeps_going(make_bus, sessions):
    ports, bus, endpoint = make_bus(ports_type=BrokenTrackerPorts)
    client = sessions(endpoint)
    publisher(client, bus.keys.pose_measured).put(b"{}")
    assert wait_until(lambda: bus.counters.handler_errors == 1)
    publisher(client, bus.keys.setpoint).put(setpoint([0] * 6, seq=9))
    assert wait_until(lambda: ports.target_seq == 9)


def test_bad_bus_settings_are_one_line_errors():
    with pytest.raises(ValueError, match="telemetry_rate_hz"):
        ZenohBus(LoopbackPorts(), BusConfig(telemetry_rate_hz=0.0))
    with pytest.raises(ValueError, match="no such file"):
        ZenohBus(LoopbackPorts(), BusConfig(zenoh_config="/nonexistent/zenoh.json5")).start()
    with pytest.raises(ValueError, match="platform name"):
        ZenohBus(LoopbackPorts("a/b"), BusConfig())


def test_status_telemetry_and_events_follow_the_published_schemas(make_bus, sessions):
    jsonschema = pytest.importorskip("jsonschema")
    from stewart_rt.msgs.messages import SCHEMA_DIR

    ports, bus, endpoint = make_bus()
    client = sessions(endpoint)
    raw: dict[str, list[dict]] = {"telemetry": [], "event": []}
    subs = [
        client.declare_subscriber(bus.keys.telemetry, lambda s: raw["telemetry"].append(json.loads(bytes(s.payload)))),
        client.declare_subscriber(bus.keys.events, lambda s: raw["event"].append(json.loads(bytes(s.payload)))),
    ]
    assert wait_until(lambda: bus._telemetry_pub.matching_status.matching and bus._events_pub.matching_status.matching)
    ports.on_setpoint_payload(b"[]")
    ports.write_row()
    (reply,) = [r.ok for r in client.get(bus.keys.query_status, timeout=5.0) if r.ok]
    raw["status"] = [json.loads(bytes(reply.payload))]
    assert wait_until(lambda: raw["telemetry"] and raw["event"])
    for kind, docs in raw.items():
        schema = json.loads((SCHEMA_DIR / f"{kind}.schema.json").read_text())
        for doc in docs:
            jsonschema.validate(doc, schema)
            assert doc["schema_version"] == 1
    assert len(subs) == 2


MS = 1_000_000  # ns


def test_a_window_with_more_arrivals_than_a_stream_is_followed_by_one_at_the_flood_share():
    budget = CpuBudget(0.03, 0.01, 0.005, flood_arrivals=50)  # 300 µs a 10 ms window, 50 µs after a flood
    assert budget.rest_ns(0) == 0
    budget.arrived(40)  # a 4 kHz stream: not a flood
    budget.spend(250_000)
    assert budget.rest_ns(5 * MS) == 0
    budget.spend(100_000)
    assert budget.rest_ns(6 * MS) == 4 * MS  # the share is spent: rest to the window's end
    assert budget.rest_ns(10 * MS) == 0 and budget.flood_windows == 0  # a new window, full share
    budget.arrived(51)
    budget.spend(60_000)
    assert budget.rest_ns(20 * MS) == 0 and budget.flood_windows == 1  # after 51 arrivals
    budget.spend(60_000)
    assert budget.rest_ns(21 * MS) == 9 * MS  # 60 µs is over the flood share's 50 µs
    budget.arrived(3)
    assert budget.rest_ns(30 * MS) == 0  # the flood is over: the full share again
    budget.spend(250_000)
    assert budget.rest_ns(31 * MS) == 0 and budget.flood_windows == 1
    budget.arrived(500)
    assert budget.rest_ns(55 * MS) == 0  # more than a window later: that flood is history
    budget.spend(250_000)
    assert budget.rest_ns(56 * MS) == 0 and budget.flood_windows == 1
    commands = CpuBudget(0.05, 0.01)  # without flood_arrivals: the share never changes
    assert commands.rest_ns(0) == 0
    commands.arrived(10_000)
    commands.spend(400_000)
    assert commands.rest_ns(10 * MS) == 0
    commands.spend(400_000)
    assert commands.rest_ns(11 * MS) == 0 and commands.flood_windows == 0


def spend_cpu(ns: int = 2_000_000) -> None:
    """Use ``ns`` of this thread's CPU time: several windows' worth of an intake group's share."""
    until = time.thread_time_ns() + ns
    while time.thread_time_ns() < until:
        pass


class CostlySetpointPorts(LoopbackPorts):
    """Each setpoint costs 2 ms of CPU on the intake thread, more than its share allows per window."""

    def on_setpoint_payload(self, payload: bytes) -> None:
        spend_cpu()
        super().on_setpoint_payload(payload)


def test_a_stream_faster_than_the_intake_is_thinned_to_the_newest(make_bus, sessions):
    """Issue 16: the intake skips to the newest payload waiting (Zenoh's ring keeps the newest
    meanwhile), so a stream it cannot keep up with does not queue: checked setpoints are few, in
    order, and the last one sent is the target. (CpuBudget's share: the tests above and below.)"""
    ports, bus, endpoint = make_bus(ports_type=CostlySetpointPorts)
    pub = publisher(sessions(endpoint), bus.keys.setpoint)
    for seq in range(1, 301):
        pub.put(setpoint([0, 0, 0, 0, 0.01, 0], seq=seq))
    assert wait_until(lambda: ports.target_seq == 300, timeout_s=30)
    c = bus.counters
    # Whether the ring dropped any or the intake rested depends on how the puts and the checks
    # interleave; that it skipped older ones waiting does not: 300 puts take far less than 300 × 2 ms.
    assert c.setpoints_received <= 300 and c.inputs_superseded > 0
    checked = c.setpoints_received - c.inputs_superseded
    assert ports.counters.setpoints_accepted == checked  # each payload read was checked once
    accepted_seqs = [seq for seq, _, _ in ports.accepted]
    assert accepted_seqs == sorted(accepted_seqs) and len(accepted_seqs) == checked < 300
    assert c.intake_cpu_ns >= 2_000_000 * checked


class CostlyEStopPorts(LoopbackPorts):
    """Each e-stop payload costs 2 ms of CPU on its intake thread, more than its share per window."""

    def on_estop_payload(self, payload: bytes) -> None:
        spend_cpu()
        super().on_estop_payload(payload)


def test_a_flood_on_the_estop_key_engages_rests_its_intake_and_drops_nothing(make_bus, sessions):
    """Issue 16: junk on cmd/estop costs the GIL only the commands' share. Zenoh's FIFO holds the
    sender's link instead of dropping, so the engage behind 150 junk payloads arrives; and since
    it could wait there, the intake engages the e-stop itself as soon as it must rest."""
    ports, bus, endpoint = make_bus(ports_type=CostlyEStopPorts)
    pub = publisher(sessions(endpoint), bus.keys.estop)
    for _ in range(150):
        pub.put(b"{not an e-stop")
    pub.put(encode(EStop(stamp_ns=time.time_ns(), engage=True, source="test", reason="behind the flood")))
    assert wait_until(lambda: ports.estop, timeout_s=5)  # well before the 151st payload is read
    assert bus.counters.estops_received < 151
    assert wait_until(lambda: bus.counters.estops_received == 151, timeout_s=30)  # none dropped
    assert wait_until(lambda: ports.counters.estops_engaged >= 2, timeout_s=5)  # the flood's and the real one
    assert bus.counters.intake_rests > 0
    assert bus.counters.intake_cpu_ns >= 2_000_000 * 151
    assert any("flood on cmd/estop" in e.message for e in ports.events.cursor(from_start=True).read_from_non_rt())


def test_stop_wakes_the_intake_threads_waiting_in_zenoh(make_bus):
    _, bus, _ = make_bus()
    threads = list(bus._intakes)
    assert len(threads) == 4 and all(t.is_alive() for t in threads)
    bus.stop()
    assert not any(t.is_alive() for t in threads)
