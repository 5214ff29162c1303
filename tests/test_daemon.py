"""The daemon on the simulated plant: holds home, tracks setpoints, rejects bad ones while moving,
watchdog, e-stop, faults, and the `run` command's exit summary and signals."""

import dataclasses
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from stewart_rt.config.loader import load_config, with_overrides
from stewart_rt.core import kinematics as kin
from stewart_rt.msgs.messages import EStop, Setpoint, encode
from stewart_rt.msgs.rows import ROW_SLICES
from stewart_rt.rt.clock import SimulatedClock


def config(**sections):
    base = {"bus": {"enabled": False}, "loop": {"realtime": False, "rate_hz": 250.0}}
    for k, v in sections.items():
        base.setdefault(k, {}).update(v)
    return with_overrides(load_config(None), **base)


class Running:
    """A daemon in a background thread for the length of a test."""

    def __init__(self, cfg, duration_s, **kw):
        from stewart_rt.service.daemon import Daemon

        self.daemon = Daemon(cfg, **kw)
        self.reader = self.daemon.ring.reader(from_start=True)
        self.events = self.daemon.events.cursor()
        self.summary = None
        self.thread = threading.Thread(target=self._run, args=(duration_s,), daemon=True)

    def _run(self, duration_s):
        self.summary = self.daemon.run(duration_s=duration_s)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.daemon.request_stop()
        self.thread.join(timeout=30)
        assert not self.thread.is_alive()

    def wait_ticks(self, n, timeout=20.0):
        t_end = time.monotonic() + timeout
        while self.daemon.ring.head < n and time.monotonic() < t_end:
            time.sleep(0.01)
        assert self.daemon.ring.head >= n

    def sp(self, pose, seq, stamp=None, **kw):
        return encode(Setpoint(seq=seq, stamp_ns=stamp if stamp is not None else time.time_ns(), pose=pose, **kw))


def pose_error_m(daemon, rows):
    q = rows.floats[:, ROW_SLICES["q_measured"]]
    qd = rows.floats[:, ROW_SLICES["q_desired"]]
    return np.max(np.abs(q - qd), axis=1) * daemon.platform.arm_length_m


def test_daemon_on_sim_holds_home():
    cfg = config()
    with Running(cfg, duration_s=1.5, clock=SimulatedClock()) as r:
        r.thread.join(timeout=30)
    s = r.summary
    assert s.ticks >= 375 and s.missed_deadlines == 0 and s.backend == "sim" and s.closed_loop
    rows = r.reader.read_from_non_rt()
    assert len(rows) == s.ticks and rows.dropped == 0
    home = kin.home_servo_angles(cfg.platform)
    q = rows.floats[-50:, ROW_SLICES["q_measured"]]
    assert np.max(np.abs(q - home)) * cfg.platform.arm_length_m < 1e-4  # within 0.1 mm at the arm tip
    pw = rows.floats[-1, ROW_SLICES["pulse_widths_us"]]
    assert np.all(np.abs(pw - 1500) < 40)


def test_setpoint_moves_platform_and_bad_setpoints_are_rejected_while_moving():
    # The motion pipeline (validation → shaping → IK → PWM → plant) on its own: open loop.
    cfg = config(safety={"watchdog_hold_s": 30.0, "watchdog_home_s": 60.0}, controller={"kind": "open-loop"})
    with Running(cfg, duration_s=None) as r:
        r.wait_ticks(50)
        d = r.daemon
        d.on_setpoint_payload(r.sp([0.01, 0, 0, 0, 0, 0], seq=1))
        bad = [
            (b"{oops", "malformed"),
            (b'{"schema_version":9,"seq":2,"stamp_ns":1,"pose":[0,0,0,0,0,0]}', "schema_version"),
            (b'{"seq":2,"stamp_ns":1,"pose":[0,0,0,0,0,1e999]}', "non_finite"),
            (r.sp([0.2, 0, 0, 0, 0, 0], seq=3), "out_of_envelope"),
            (r.sp([0, 0, 0, 0, 0, 0], seq=4, stamp=time.time_ns() - 10**10), "stale"),
            (r.sp([0, 0, 0, 0, 0, 0], seq=1), "out_of_order"),
        ]
        for payload, _ in bad:
            d.on_setpoint_payload(payload)
        time.sleep(1.5)
        d.on_input_idle()  # as the bus's intake thread does: the summary of the rest (issue 16)
        rows = r.reader.read_from_non_rt()
        rejections = [e for e in r.events.read_from_non_rt() if e.kind == "rejection"]
    # the first rejection at once, the others counted in one summary event
    assert [e.reason for e in rejections] == ["malformed", None]
    assert all(reason in rejections[1].message for _, reason in bad[1:])
    assert d.counters.setpoints_accepted == 1 and d.counters.setpoints_rejected == len(bad)
    assert d.status().last_rejection.startswith("out_of_order")
    # the platform kept going to its last valid target
    target = rows.floats[-1, ROW_SLICES["setpoint_pose"]]
    np.testing.assert_allclose(target, [0.01, 0, 0, 0, 0, 0])
    q_goal = kin.servo_angles(cfg.platform, np.array([0.01, 0, 0, 0, 0, 0])).angles_rad
    q_end = rows.floats[-1, ROW_SLICES["q_measured"]]
    assert np.max(np.abs(q_end - q_goal)) * cfg.platform.arm_length_m < 5e-4


def test_watchdog_holds_then_homes():
    cfg = config(safety={"watchdog_hold_s": 0.3, "watchdog_home_s": 0.8})
    with Running(cfg, duration_s=None) as r:
        r.wait_ticks(25)
        r.daemon.on_setpoint_payload(r.sp([0.0, 0.01, 0, 0, 0, 0], seq=1))
        time.sleep(2.5)
        kinds = [e.message for e in r.events.read_from_non_rt() if e.kind == "watchdog"]
        rows = r.reader.read_from_non_rt()
    assert any("holding" in k for k in kinds) and any("moving home" in k for k in kinds)
    np.testing.assert_allclose(rows.floats[-1, ROW_SLICES["desired_pose"]], np.zeros(6), atol=1e-9)


def test_estop_holds_ignores_setpoints_and_needs_release():
    cfg = config(safety={"watchdog_hold_s": 30.0, "watchdog_home_s": 60.0})
    with Running(cfg, duration_s=None) as r:
        r.wait_ticks(25)
        d = r.daemon
        d.on_estop_payload(encode(EStop(stamp_ns=time.time_ns(), engage=True, source="pedal")))
        time.sleep(0.2)
        assert d.state == "estop"
        d.on_setpoint_payload(r.sp([0.01, 0, 0, 0, 0, 0], seq=1))
        time.sleep(0.2)
        assert d.status().estop and d.counters.setpoints_rejected == 1
        d.on_release_payload(encode(EStop(stamp_ns=time.time_ns(), engage=False, source="console")))
        time.sleep(0.2)
        assert d.state == "running"
        d.on_setpoint_payload(r.sp([0.01, 0, 0, 0, 0, 0], seq=2))
        time.sleep(0.2)
        kinds = [e.kind for e in r.events.read_from_non_rt()]
    assert "estop" in kinds and "release" in kinds
    assert d.counters.setpoints_accepted == 1


def test_an_estop_and_its_release_survive_a_flood_of_events_between_two_reads():
    """Issue 16: fault and e-stop events have a lane no flood can lap; the rest are counted."""
    from stewart_rt.msgs.messages import Event

    with Running(config(), duration_s=None) as r:
        r.wait_ticks(25)
        d = r.daemon
        r.events.read_from_non_rt()
        d.on_estop_payload(encode(EStop(stamp_ns=time.time_ns(), engage=True, source="pedal")))
        assert wait_for(lambda: d.state == "estop")
        for k in range(10_000):  # far more than the ring holds, before the consumer reads again
            d.events.put(Event(stamp_ns=time.time_ns(), tick=0, kind="rejection", message=f"flood {k}"))
        d.on_release_payload(encode(EStop(stamp_ns=time.time_ns(), engage=False, source="console")))
        assert wait_for(lambda: d.state == "running")
        events = r.events.read_from_non_rt()
    kinds = [e.kind for e in events]
    assert kinds.index("estop") < kinds.index("release")
    assert r.events.dropped_total > 5000 and d.events.critical_dropped == 0


def wait_for(predicate, timeout_s=10.0):
    t_end = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < t_end:
        time.sleep(0.01)
    return predicate()


MAESTRO_TOML = Path(__file__).parents[1] / "deploy" / "maestro.toml"


def run_cli(*args, timeout=90):
    return subprocess.run(
        [sys.executable, "-m", "stewart_rt.cli", "run", *args], capture_output=True, text=True, timeout=timeout
    )


def test_run_duration_json_summary():
    r = run_cli("--duration", "1", "--no-bus", "--no-realtime", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    for key in (
        "ticks",
        "rate_hz",
        "missed_deadlines",
        "lateness_p99_us",
        "compute_p99_us",
        "backend",
        "controller",
        "closed_loop",
        "setpoints_accepted",
        "setpoints_rejected",
        "log_messages",
    ):
        assert key in s
    assert s["backend"] == "sim" and s["closed_loop"] is True and s["log_messages"] is None
    assert s["ticks"] + s["missed_deadlines"] >= 495 and s["rate_hz"] == 500.0  # every deadline: run or counted


def test_sigterm_parks_and_exits_zero():
    # The signal goes once the loop has run 500 ticks, as its own telemetry shows: a timer started
    # at the start-up line would also count the warm-up (numba cache loads), which under load
    # takes seconds.
    import zenoh
    from test_bus_ports import free_port, wait_until

    from stewart_rt.edges.zenoh_bus import Keys
    from stewart_rt.edges.zenoh_config import open_client_session
    from stewart_rt.msgs.messages import Telemetry, decode

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "stewart_rt.cli", "run", "--no-realtime", "--json", "--name", "sigterm"]
    p = subprocess.Popen([*cmd, "--listen", endpoint], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    session = open_client_session(connect=[endpoint])
    ticks = [0]

    def on_telemetry(sample: zenoh.Sample) -> None:
        ticks[0] = decode(Telemetry, bytes(sample.payload)).tick

    session.declare_subscriber(Keys("sigterm").telemetry, on_telemetry)
    try:
        assert wait_until(lambda: ticks[0] >= 500 or p.poll() is not None, timeout_s=120), "the loop never ran"
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=30)
    finally:
        session.close()
        p.kill()
    assert p.returncode == 0, err
    s = json.loads(out)
    assert s["state"] == "stopped" and s["ticks"] >= 500
    assert s["final_pose_error_m"] is not None and s["final_pose_error_m"] < 2e-4  # parked at home


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--rate", "-5"], "loop.rate_hz"),
        (["--backend", "maestro", "--rate", "100"], "port"),
        # the shipped Maestro config (pots, the factory 20 ms frame) at 500 Hz: no set is verified there
        (
            ["--config", str(MAESTRO_TOML), "--rate", "500", "--port", "/dev/null"],
            "verified at 500 Hz with a 20 ms servo frame",
        ),
        (["--config", "/nonexistent.toml"], "no such file"),
    ],
)
def test_run_config_errors_are_one_line(args, needle):
    r = run_cli(*args, "--no-bus", "--duration", "1")
    assert r.returncode == 2
    assert needle in r.stderr and "Traceback" not in r.stderr


def test_open_loop_without_feedback_says_so():
    cfg = config(controller={"kind": "open-loop"})
    with Running(cfg, duration_s=0.5) as r:
        r.thread.join(timeout=30)
    assert not r.summary.closed_loop and r.summary.controller == "open-loop"
    _ = dataclasses.asdict(r.summary)


def test_tracker_fusion_runs_with_a_bus_and_board_readings_and_is_off_at_zero():
    from stewart_rt.service.daemon import Daemon

    cfg = with_overrides(load_config(None), loop={"realtime": False})
    assert cfg.bus.enabled and Daemon(cfg).fusion is not None  # poses may arrive on state/pose_measured
    assert Daemon(with_overrides(cfg, controller={"tracker_correction_s": 0.0})).fusion is None
    assert Daemon(with_overrides(cfg, bus={"enabled": False})).fusion is None  # no tracker can reach it
