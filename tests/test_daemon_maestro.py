"""The daemon on the Maestro backend through the board emulator's pseudo-terminal: closed loop on
pot feedback, a vanished port that comes back, and a board that reports errors."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from stewart_rt.config.loader import load_config, with_overrides
from stewart_rt.msgs.rows import ROW_SLICES
from stewart_rt.service.daemon import Daemon

RATE_HZ = 100.0  # 6 targets + 6 pot reads a tick fit the 115200-baud wire at this rate


def maestro_config(port, **extra):
    cfg = with_overrides(
        load_config(None),
        backend={
            "kind": "maestro",
            "port": port,
            "feedback_channels": (6, 7, 8, 9, 10, 11),
            "reconnect_backoff_s": (0.05, 0.2),
        },
        loop={"rate_hz": RATE_HZ, "realtime": False},
        bus={"enabled": False},
        **extra,
    )
    return cfg


class EmulatorProcess:
    """`stewart-rt emulate-board` in its own process (its own GIL, like a real board)."""

    def __init__(self, link, *extra):
        self.link = link
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "stewart_rt.cli", "emulate-board", "--protocol", "maestro", "--link", link, *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.device = self.proc.stdout.readline().strip()  # the path comes first
        deadline = time.monotonic() + 20
        while not os.path.exists(link) and time.monotonic() < deadline:
            time.sleep(0.02)
        if not os.path.exists(link):
            self.stop()
            pytest.fail(f"emulator did not start: {self.proc.stderr.read()}")

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def run_in_thread(daemon, duration_s):
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("summary", daemon.run(duration_s=duration_s)), daemon=True)
    th.start()
    return th, out


#: The Maestro's factory pulse period, the servo frame rotary-100hz was tuned with. Through this
#: emulator the run below measured 0.48 mm over an 18.7 mm motion (0.31 mm at a 3 ms period); the
#: set it replaced, tuned with a 3 ms frame, gave 9.9 mm here (docs/drivers.md).
FACTORY_PERIOD_S = 0.020


def test_tracks_a_trajectory_in_closed_loop_on_pot_feedback(tmp_path):
    link = str(tmp_path / "maestro")
    with EmulatorProcess(link, "--board", "mini12", "--pulse-period", str(FACTORY_PERIOD_S)):
        cfg = maestro_config(link, controller={"trajectory": "fig-2.12"})
        cfg = with_overrides(cfg, backend={"board": "mini12"})
        assert cfg.closed_loop_servo_frame_s == FACTORY_PERIOD_S  # backend.pulse_period_s unset: the factory's
        d = Daemon(cfg)
        reader = d.ring.reader(from_start=True)
        th, out = run_in_thread(d, 6.0)
        th.join(timeout=60)
    s = out["summary"]
    assert s.backend == "maestro" and s.closed_loop, s
    assert s.faults == [], s.faults
    rows = reader.read_from_non_rt()
    q_meas = rows.floats[:, ROW_SLICES["q_measured"]]
    q_des = rows.floats[:, ROW_SLICES["q_desired"]]
    moving = slice(int(2.5 * RATE_HZ), int(5.5 * RATE_HZ))
    # the reference really moves, and the measured servo angles follow it
    assert np.ptp(q_des[moving], axis=0).max() > 0.05
    err_m = np.abs(q_meas[moving] - q_des[moving]).max() * cfg.platform.arm_length_m
    span_m = np.ptp(q_des[moving], axis=0).max() * cfg.platform.arm_length_m
    print(f"closed loop through the emulator: max error {err_m * 1e3:.2f} mm over a {span_m * 1e3:.1f} mm motion")
    assert err_m < 0.05 * span_m


def test_port_vanishes_then_daemon_reconnects(tmp_path):
    link = str(tmp_path / "maestro")
    emu = EmulatorProcess(link)
    d = Daemon(maestro_config(link))
    events = d.events.cursor()
    th, out = run_in_thread(d, None)
    try:
        deadline = time.monotonic() + 20
        while d.ring.head < 50 and time.monotonic() < deadline:
            time.sleep(0.02)
        emu.stop()  # the pty closes under the daemon
        deadline = time.monotonic() + 10
        while d.state != "fault" and time.monotonic() < deadline:
            time.sleep(0.02)
        assert d.state == "fault"
        time.sleep(0.3)
        emu = EmulatorProcess(link)  # the board comes back
        deadline = time.monotonic() + 10
        while d.state == "fault" and time.monotonic() < deadline:
            time.sleep(0.02)
        assert d.state == "running"
        time.sleep(0.5)
    finally:
        d.request_stop()
        th.join(timeout=30)
        emu.stop()
    kinds = [e.kind for e in events.read_from_non_rt()]
    assert "fault" in kinds and "reconnect" in kinds
    assert out["summary"].faults and d.counters.driver_faults >= 1


def test_board_error_sends_the_daemon_to_safe_state(tmp_path):
    link = str(tmp_path / "maestro")
    with EmulatorProcess(link) as emu:
        cfg = maestro_config(link)
        cfg = with_overrides(cfg, backend={"error_poll_divider": 5})
        d = Daemon(cfg)
        th, _ = run_in_thread(d, None)
        try:
            deadline = time.monotonic() + 20
            while d.ring.head < 30 and time.monotonic() < deadline:
                time.sleep(0.02)
            emu.proc.send_signal(signal.SIGUSR1)  # the emulator latches a serial overrun error
            deadline = time.monotonic() + 5
            while not d.faults and time.monotonic() < deadline:
                time.sleep(0.02)
        finally:
            d.request_stop()
            th.join(timeout=30)
    assert any("driver fault" in f for f in d.faults)
