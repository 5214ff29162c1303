"""End to end: the real daemon on the simulated plant, driven and watched over Zenoh.

- ``stewart-rt run`` as a process, moved by ``stewart-rt publish pose``; telemetry shows it arrive;
  each rejection comes back on status while motion goes on; e-stop and release from the CLI.
- A tracker-pose feedback loop: a board without position feedback (the sim plant with its
  actuator sensor left out), closed through poses a tracker publishes on ``state/pose_measured``;
  the loop opens again when the tracker goes quiet (freshness check).
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from test_bus_ports import free_port, wait_until

from stewart_rt.edges.zenoh_bus import Keys
from stewart_rt.edges.zenoh_config import open_client_session
from stewart_rt.msgs.messages import Event, PoseMeasured, Status, Telemetry, decode, encode

CLI = [sys.executable, "-m", "stewart_rt.cli"]
NAME = "e2e"


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=60)


class Watcher:
    """Keeps the newest telemetry, every status and every event of one platform."""

    def __init__(self, session: zenoh.Session, name: str):
        keys = Keys(name)
        self.telemetry: Telemetry | None = None
        self.ticks = 0
        self.statuses: list[Status] = []
        self.events: list[Event] = []
        self._subs = [
            session.declare_subscriber(keys.telemetry, self._on_telemetry),
            session.declare_subscriber(keys.status, lambda s: self.statuses.append(decode(Status, bytes(s.payload)))),
            session.declare_subscriber(keys.events, lambda s: self.events.append(decode(Event, bytes(s.payload)))),
        ]

    def _on_telemetry(self, sample: zenoh.Sample) -> None:
        self.telemetry = decode(Telemetry, bytes(sample.payload))
        self.ticks += 1


@pytest.fixture(scope="module")
def daemon_process():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [*CLI, "run", "--no-realtime", "--name", NAME, "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    session = open_client_session(connect=[endpoint])
    watcher = Watcher(session, NAME)
    try:
        if not wait_until(lambda: watcher.telemetry is not None or proc.poll() is not None, timeout_s=60):
            pytest.fail("the daemon sent no telemetry within 60 s")
        if proc.poll() is not None:
            pytest.fail(f"the daemon exited: {proc.stderr.read()}")
        yield proc, endpoint, watcher
    finally:
        session.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_publish_pose_moves_the_simulated_platform_and_telemetry_shows_it(daemon_process):
    _, endpoint, watcher = daemon_process
    r = cli("publish", "pose", "0.01", "0", "0", "0", "0", "0", "--name", NAME, "--connect", endpoint, "--json")
    assert r.returncode == 0, r.stderr
    import json

    seq = json.loads(r.stdout)["message"]["seq"]
    assert wait_until(lambda: watcher.telemetry.setpoint_seq == seq, timeout_s=10)
    assert watcher.telemetry.setpoint_pose == [0.01, 0, 0, 0, 0, 0]
    # the shaped reference arrives at the target, and the measured platform follows it there
    assert wait_until(lambda: abs(watcher.telemetry.desired_pose[0] - 0.01) < 1e-6, timeout_s=10)
    assert wait_until(lambda: abs(watcher.telemetry.measured_pose[0] - 0.01) < 2e-3, timeout_s=10)


@pytest.mark.parametrize(
    ("reason", "pose"),
    [("out_of_envelope", ["0.5", "0", "0", "0", "0", "0"]), ("unreachable", ["0", "0", "0.025", "0.35", "0", "0"])],
)
def test_rejections_come_back_on_status_while_motion_continues(daemon_process, reason, pose):
    _, endpoint, watcher = daemon_process
    ok = cli("publish", "pose", "0", "0.005", "0", "0", "0", "0", "--name", NAME, "--connect", endpoint)
    assert ok.returncode == 0, ok.stderr
    assert wait_until(lambda: watcher.telemetry.setpoint_pose[1] == 0.005, timeout_s=10)
    seq_before, ticks_before = watcher.telemetry.setpoint_seq, watcher.ticks
    r = cli("publish", "pose", *pose, "--name", NAME, "--connect", endpoint)
    assert r.returncode == 0, r.stderr
    # Its own event, or (within a second of the previous case's rejection) the once-a-second
    # summary, which names each reason it counts (docs/zenoh.md, "Rejections").
    assert wait_until(
        lambda: any(
            e.kind == "rejection" and (e.reason == reason or (e.reason is None and f"{reason} " in e.message))
            for e in watcher.events
        ),
        timeout_s=10,
    )
    assert wait_until(lambda: (watcher.statuses[-1].last_rejection or "").startswith(reason), timeout_s=10)
    assert wait_until(lambda: watcher.ticks > ticks_before + 50, timeout_s=10)  # the loop went on
    assert watcher.telemetry.setpoint_seq == seq_before  # holding the last valid target
    assert watcher.telemetry.state != "fault"


def test_estop_and_release_from_the_cli(daemon_process):
    _, endpoint, watcher = daemon_process
    assert cli("publish", "estop", "--name", NAME, "--connect", endpoint).returncode == 0
    assert wait_until(lambda: watcher.statuses and watcher.statuses[-1].estop, timeout_s=10)
    assert wait_until(lambda: watcher.telemetry.state == "estop", timeout_s=10)
    refused = cli("publish", "pose", "0.004", "0", "0", "0", "0", "0", "--name", NAME, "--connect", endpoint)
    assert refused.returncode == 0
    assert wait_until(lambda: (watcher.statuses[-1].last_rejection or "").startswith("estop"), timeout_s=10)
    assert cli("publish", "release", "--name", NAME, "--connect", endpoint).returncode == 0
    assert wait_until(lambda: not watcher.statuses[-1].estop, timeout_s=10)
    assert wait_until(lambda: watcher.telemetry.state != "estop", timeout_s=10)


def test_status_cli_answers_from_the_daemon(daemon_process):
    _, endpoint, _ = daemon_process
    r = cli("status", "--name", NAME, "--json", "--connect", endpoint)
    assert r.returncode == 0, r.stderr
    st = decode(Status, r.stdout.encode())
    assert (st.name, st.backend) == (NAME, "sim")


# ---------------------------------------------------------------------------- tracker feedback


def blind_sim_driver(config):
    """The sim backend as a board without position feedback: the plant runs, its sensor is left out."""
    from drivers.base import Capabilities, Feedback
    from drivers.sim import SimDriver

    class BlindSimDriver(SimDriver):
        @property
        def capabilities(self) -> Capabilities:
            caps = super().capabilities
            return Capabilities(
                measures_positions=False,
                measures_pose=False,
                accepts_effort=caps.accepts_effort,
                accepts_pulses=caps.accepts_pulses,
            )

        def _read(self) -> Feedback:
            fb = super()._read()
            return Feedback(fb.stamp_ns, None, None)

    return BlindSimDriver(config.backend, config.platform, config.loop.rate_hz)


@contextlib.contextmanager
def daemon_on_the_bus(name: str, make_driver):
    """A daemon at 200 Hz listening on loopback Zenoh, its driver ``make_driver(config)``, and a client session."""
    from stewart_rt.config.loader import load_config, with_overrides
    from stewart_rt.service.daemon import Daemon

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = with_overrides(
        load_config(None), loop={"rate_hz": 200.0, "realtime": False}, bus={"name": name, "listen": endpoint}
    )
    driver = make_driver(cfg)
    daemon = Daemon(cfg, driver=driver)
    daemon.start_threads(bus=True)
    runner = threading.Thread(target=daemon.run, kwargs={"duration_s": 60.0}, daemon=True)
    runner.start()
    session = None
    try:
        session = open_client_session(connect=[endpoint])
        yield daemon, driver, session, endpoint
    finally:
        if session is not None:
            session.close()
        daemon.request_stop()
        runner.join(timeout=30)
        daemon.stop_threads()


class TrackerThread:
    """A motion tracker watching the simulated platform, each pose stamped when it was seen."""

    def __init__(self, session, name: str, driver, rate_hz: float):
        self.pub = session.declare_publisher(Keys(name).pose_measured, congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_until(lambda: self.pub.matching_status.matching)
        self.driver, self.period_s = driver, 1.0 / rate_hz
        self.running = threading.Event()
        self.thread = threading.Thread(target=self._track, daemon=True)

    def _track(self) -> None:
        while self.running.is_set():
            stamp, pose = time.time_ns(), self.driver.plant.state().pose
            self.pub.put(encode(PoseMeasured(stamp_ns=stamp, pose=[float(v) for v in pose], source="tracker")))
            time.sleep(self.period_s)

    def __enter__(self) -> TrackerThread:
        self.running.set()
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.running.clear()
        self.thread.join(timeout=10)


def test_a_tracker_closes_the_loop_and_its_silence_opens_it():
    with daemon_on_the_bus("tracked", blind_sim_driver) as (_, driver, session, endpoint):
        watcher = Watcher(session, "tracked")
        assert wait_until(lambda: watcher.telemetry is not None, timeout_s=30)
        assert watcher.telemetry.q_measured is None  # no feedback: open loop
        with TrackerThread(session, "tracked", driver, 200.0):
            assert wait_until(lambda: watcher.statuses and watcher.statuses[-1].closed_loop, timeout_s=10)
            assert any(e.kind == "mode" and "closed loop armed" in e.message for e in watcher.events)
            assert wait_until(lambda: watcher.telemetry.q_measured is not None, timeout_s=5)

            r = cli("publish", "pose", "0", "0", "0.008", "0", "0", "0", "--name", "tracked", "--connect", endpoint)
            assert r.returncode == 0, r.stderr
            assert wait_until(lambda: abs(driver.plant.state().pose[2] - 0.008) < 2e-3, timeout_s=10)
        # the tracker went quiet: its poses turn stale and the loop opens
        assert wait_until(lambda: not watcher.statuses[-1].closed_loop, timeout_s=10)
        assert wait_until(lambda: watcher.telemetry.q_measured is None, timeout_s=5)
        assert np.isfinite(driver.plant.state().pose).all()


def test_tracker_poses_correct_miscalibrated_pots_on_the_running_daemon():
    """Pots that read 5 mrad off (rms, per servo) hold the platform off its target; a tracker on
    ``state/pose_measured`` pulls the readings onto the truth (core.estimation.TrackerFusion)."""
    from drivers.sim import SimDriver
    from sim_plant import Plant
    from sim_plant.sensors import SensorConfig

    def miscalibrated(cfg):
        plant = Plant(cfg.platform, seed=3, pulse_period_s=0.003, sensors=SensorConfig(position_offset_std=5e-3))
        return SimDriver(cfg.backend, cfg.platform, cfg.loop.rate_hz, plant=plant)

    def error() -> tuple[float, float]:
        pose = driver.plant.state().pose  # the target is home
        return float(np.linalg.norm(pose[:3])), float(np.linalg.norm(pose[3:]))

    def converged() -> bool:  # the correction within 0.5 mrad of the pots' true offsets
        c = daemon.status().tracker_correction
        return c is not None and bool(np.all(np.abs(np.add(c, driver.plant._sensor_offsets)) < 5e-4))

    with daemon_on_the_bus("fused", miscalibrated) as (daemon, driver, session, endpoint):
        assert daemon.fusion is not None and "corrected by tracker poses" in daemon.feedback
        watcher = Watcher(session, "fused")
        assert wait_until(lambda: watcher.statuses and watcher.statuses[-1].closed_loop, timeout_s=30)
        time.sleep(2.0)  # the pots' loop settled (its transient is over within 1 s)
        pos_pots, rot_pots = error()
        with TrackerThread(session, "fused", driver, 120.0):  # an optical tracker at about 120 Hz
            assert wait_until(converged, timeout_s=30)  # six correction times on an idle machine
            time.sleep(1.0)  # the loop follows the corrected readings
            pos_fused, rot_fused = error()
        print(
            f"pots alone {pos_pots * 1e3:.3f} mm {np.degrees(rot_pots):.3f}°; "
            f"with the tracker {pos_fused * 1e3:.3f} mm {np.degrees(rot_fused):.3f}°"
        )
        assert rot_pots > 2e-3  # the offsets really tilt the platform (> 0.11°)
        assert rot_fused < 0.3 * rot_pots and pos_fused < max(0.5 * pos_pots, 2e-5)
        # status says what the tracker found (converged above): each pot's calibration error
        assert daemon.status().counters.poses_fused >= 100
        assert wait_until(lambda: watcher.statuses[-1].tracker_correction is not None, timeout_s=5)
        r = cli("status", "--name", "fused", "--connect", endpoint)
        assert r.returncode == 0 and "fused  tracker correction (" in r.stdout, r.stdout + r.stderr
