"""The Maestro and SSC-32 drivers against the board emulator through real pseudo-terminals.

Every test moves real bytes through a pty; loops are bounded by tick counts, never by clocks.
"""

import itertools
import os
import time

import numpy as np
import pytest

from drivers import BoardError, DriverFault, State
from drivers import maestro as mp
from drivers.emulator import BoardEmulator
from drivers.maestro import MaestroDriver
from drivers.ssc32 import Ssc32Driver, group_move
from stewart_rt.config.loader import BackendConfig
from stewart_rt.core import kinematics as kin

BAUD = 200000
FEEDBACK = (6, 7, 8, 9, 10, 11)
RATE_HZ = 200.0
POSE = np.array([0.008, -0.004, 0.006, 0.03, -0.05, 0.08])  # well inside the rotary workspace


def maestro_backend(port, **kw):
    # a generous I/O timeout: the in-process emulator shares a busy CI machine
    kw = {"write_timeout_s": 0.5, "board": "mini12", "feedback_channels": FEEDBACK, "baud": BAUD} | kw
    return BackendConfig(kind="maestro", port=port, **kw)


def run_ticks(drv, pulses, ticks, until=None):
    """read → write at the loop rate for a bounded number of ticks; stops early when ``until(fb)``."""
    fb = None
    for _ in range(ticks):
        fb = drv.read()
        drv.write(pulse_widths_us=pulses)
        if until is not None and until(fb):
            break
        time.sleep(1.0 / RATE_HZ)
    return fb


@pytest.fixture
def emulator(rotary):
    emu = BoardEmulator("maestro", rotary, baud=BAUD, feedback_channels=FEEDBACK, record_bytes=1 << 16).start()
    yield emu
    emu.stop()


def test_closed_loop_pot_feedback_follows_the_commanded_pose(rotary, emulator):
    drv = MaestroDriver(maestro_backend(emulator.device_path), rotary, RATE_HZ)
    target = kin.servo_angles(rotary, POSE).angles_rad
    home = kin.home_servo_angles(rotary)
    with drv:
        assert drv.capabilities.measures_positions and not drv.capabilities.accepts_effort
        assert drv.multi_target is True  # backend.board = "mini12": this board has 0x9F
        start = drv.read().actuator_positions
        np.testing.assert_allclose(start, home, atol=0.01)
        assert np.max(np.abs(target - home)) > 0.05

        pulses = drv.mapper.to_pulses(target).pulse_widths_us
        fb = run_ticks(drv, pulses, 400, until=lambda fb: np.max(np.abs(fb.actuator_positions - target)) < 0.012)
        # The pots read the plant: within gravity sag (stiffness) and 10-bit quantisation of the target.
        np.testing.assert_allclose(fb.actuator_positions, target, atol=0.012)
        run_ticks(drv, pulses, 40)  # settled (20 ms servo frames): the arms stop between the read and the look
        fb = drv.read()
        truth = emulator.plant_state().actuator_positions
        np.testing.assert_allclose(fb.actuator_positions, truth, atol=0.008)
        np.testing.assert_allclose(emulator.targets_us(), pulses)
    assert emulator.stats["0x9F"] > 0 and emulator.stats["0x84"] == 0


def test_driver_sends_exactly_the_documented_bytes(rotary, emulator):
    drv = MaestroDriver(maestro_backend(emulator.device_path), rotary, RATE_HZ, multi_target=True)
    drv.configure()
    drv.activate()
    drv.read()
    drv.write(pulse_widths_us=np.array([1500.0, 1500.25, 1600.0, 1400.0, 2500.0, 500.0]))
    drv.read()  # replies only come after the targets were received
    drv.cleanup()
    expected = (
        bytes([0xA1])  # configure: Get Errors (board present, stale errors cleared)
        + b"".join(bytes([0x87, ch, 0, 0, 0x89, ch, 0, 0]) for ch in range(6))  # no stored speed/accel limits
        + bytes([0xA1])  # the reset was taken
        + b"".join(bytes([0x90, ch]) for ch in FEEDBACK)
        + bytes([0x9F, 6, 0])
        + b"".join(bytes([t & 0x7F, t >> 7]) for t in (6000, 6001, 6400, 5600, 10000, 2000))
        + b"".join(bytes([0x90, ch]) for ch in FEEDBACK)
    )
    assert bytes(emulator.received) == expected


def test_pololu_protocol_addresses_the_device_number(rotary):
    with BoardEmulator(
        "maestro", rotary, baud=BAUD, feedback_channels=FEEDBACK, device_number=5, record_bytes=256
    ) as emu:
        drv = MaestroDriver(
            maestro_backend(emu.device_path, protocol="pololu", device_number=5), rotary, RATE_HZ, multi_target=True
        )
        with drv:
            pulses = np.full(6, 1550.0)
            run_ticks(drv, pulses, 3)
            np.testing.assert_allclose(emu.targets_us(), pulses)
        # 1550 µs = 6200 quarter-µs = 0x1838: low 7 bits 0x38, high 7 bits 0x30
        assert bytes(emu.received).startswith(
            bytes([0xAA, 5, 0x21])
            + b"".join(bytes([0xAA, 5, 0x07, ch, 0, 0, 0xAA, 5, 0x09, ch, 0, 0]) for ch in range(6))
            + bytes([0xAA, 5, 0x21])
            + b"".join(bytes([0xAA, 5, 0x10, ch]) for ch in FEEDBACK)
            + bytes([0xAA, 5, 0x1F, 6, 0])
            + bytes([0x38, 0x30]) * 6
        )
        other = MaestroDriver(
            maestro_backend(emu.device_path, protocol="pololu", device_number=6), rotary, RATE_HZ, multi_target=True
        )
        with pytest.raises(DriverFault, match="no reply"):
            other.configure()  # a packet for device 6: this board stays silent
        assert other.state is State.UNCONFIGURED


def test_board_without_set_multiple_targets_gets_set_target(rotary):
    with BoardEmulator("maestro", rotary, baud=BAUD, feedback_channels=(), board="micro6", record_bytes=1 << 14) as emu:
        drv = MaestroDriver(maestro_backend(emu.device_path, board="micro6", feedback_channels=()), rotary, RATE_HZ)
        with drv:
            assert drv.multi_target is False
            sent_before = emu.stats["0x84"]
            pulses = np.array([1450.0, 1550.0, 1450.0, 1550.0, 1450.0, 1550.0])
            run_ticks(drv, pulses, 3)
            np.testing.assert_allclose(emu.targets_us(), pulses)
            assert emu.stats["0x84"] >= sent_before + 6
        assert emu.wait_idle()
        assert mp.SET_MULTIPLE_TARGETS not in emu.received and emu.stats["protocol_errors"] == 0


def test_board_error_is_raised_with_decoded_bits_then_reconnect_recovers(rotary, emulator):
    drv = MaestroDriver(maestro_backend(emulator.device_path, error_poll_divider=5), rotary, RATE_HZ)
    home = drv.home_pulses_us
    with drv:
        run_ticks(drv, home, 6)  # polls once, clean
        emulator.inject_error((1 << 1) | (1 << 5))
        with pytest.raises(BoardError) as info:
            run_ticks(drv, home, 6)
        assert info.value.bits == ("serial overrun error", "serial timeout")
        assert info.value.code == 0x22
        assert drv.state is State.ERROR
        drv.reconnect()
        assert drv.state is State.ACTIVE
        run_ticks(drv, home, 6)  # the error register was cleared by the poll


def test_protocol_error_from_garbage_is_reported(rotary, emulator):
    drv = MaestroDriver(maestro_backend(emulator.device_path, error_poll_divider=1), rotary, RATE_HZ)
    with drv:
        drv.link.send(bytes([0x84, 0x00]) + bytes([0x90, 0x06]))  # an unfinished Set Target interrupted
        with pytest.raises(BoardError, match="serial protocol error"):
            for _ in range(3):
                drv.read()


def test_port_vanishing_faults_then_reconnect_finds_the_new_board(rotary, tmp_path):
    link = str(tmp_path / "maestro")
    first = BoardEmulator("maestro", rotary, baud=BAUD, feedback_channels=FEEDBACK, link=link).start()
    drv = MaestroDriver(maestro_backend(link), rotary, RATE_HZ)
    try:
        drv.configure()
        drv.activate()
        run_ticks(drv, drv.home_pulses_us, 3)
        first.stop()  # the pty closes under the driver: a cable pulled
        assert not os.path.lexists(link)
        with pytest.raises(DriverFault):
            run_ticks(drv, drv.home_pulses_us, 3)
        assert drv.state is State.ERROR
        with pytest.raises(DriverFault, match="cannot open"):
            drv.reconnect()  # nothing at the link yet
        with BoardEmulator("maestro", rotary, baud=BAUD, feedback_channels=FEEDBACK, link=link) as second:
            assert os.path.realpath(link) == second.device_path
            drv.reconnect()
            fb = run_ticks(drv, drv.home_pulses_us, 3)
            np.testing.assert_allclose(fb.actuator_positions, kin.home_servo_angles(rotary), atol=0.01)
            drv.shutdown()
    finally:
        drv.cleanup()
        first.stop()


def test_context_manager_parks_at_home_then_relaxes_on_an_exception(rotary, emulator):
    drv = MaestroDriver(maestro_backend(emulator.device_path), rotary, RATE_HZ)
    target = drv.mapper.to_pulses(kin.servo_angles(rotary, POSE).angles_rad).pulse_widths_us
    with pytest.raises(RuntimeError, match="controller blew up"), drv:
        run_ticks(drv, target, 5)
        raise RuntimeError("controller blew up")
    assert drv.state is State.UNCONFIGURED
    assert emulator.wait_idle()
    pulses = [p for _, p in emulator.history]
    assert np.all(pulses[-1] == 0)  # relaxed: no pulses on any servo
    np.testing.assert_allclose(pulses[-2], drv.home_pulses_us)  # parked at home just before
    ramp = [p for p in pulses if np.all(p > 0)]
    i_target = max(i for i, p in enumerate(ramp) if np.allclose(p, target))
    steps = ramp[i_target:]
    assert len(steps) > 3  # a ramp, not a jump
    dist = [np.max(np.abs(p - drv.home_pulses_us)) for p in steps]
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(dist))


def test_relax_sends_target_zero_on_every_channel(rotary, emulator):
    drv = MaestroDriver(maestro_backend(emulator.device_path), rotary, RATE_HZ, multi_target=True)
    with drv:
        start = len(emulator.received)
        drv.relax()
        drv.read()
        assert bytes(emulator.received[start : start + 15]) == mp.set_multiple_targets(0, [0] * 6)
        np.testing.assert_array_equal(emulator.targets_us(), np.zeros(6))


def test_ssc32_group_move_moves_the_servos_open_loop(rotary):
    with BoardEmulator("ssc32", rotary, baud=115200, feedback_channels=(), record_bytes=4096) as emu:
        cfg = BackendConfig(kind="ssc32", port=emu.device_path, baud=115200, write_timeout_s=0.5)
        drv = Ssc32Driver(cfg, rotary, 100.0)
        pulses = np.array([1400.0, 1600.4, 1450.0, 1550.0, 1500.0, 1700.0])
        with drv:
            assert not drv.capabilities.measures_positions
            assert drv.read().actuator_positions is None
            drv.write(pulse_widths_us=pulses)
            expected = b"VER\r#0P1400#1P1600#2P1450#3P1550#4P1500#5P1700T10\r"
            assert drv.version == "SSC32-V2.50USB"
            assert emu.wait_idle()
            assert bytes(emu.received) == expected
            for _ in range(200):  # bounded wait for the board to finish the 10 ms timed move
                if emu.ssc32_command("Q") == b".":
                    break
                time.sleep(0.005)
            np.testing.assert_allclose(emu.targets_us(), np.round(pulses))
        assert emu.wait_idle()
        assert np.all(emu.targets_us() == 0)  # relaxed on exit
        assert bytes(emu.received).endswith(b"#0L#1L#2L#3L#4L#5L\r")  # discrete low, not the undocumented P0


def test_ssc32_frame_and_wire_limit(rotary):
    assert group_move((0, 1), [1500.0, 499.6], 20) == b"#0P1500#1P500T20\r"
    assert group_move((0,), [0.0], None) == b"#0P0\r"
    cfg = BackendConfig(kind="ssc32", port="/dev/null", baud=115200, channels=(10, 11, 12, 13, 14, 15))
    drv = Ssc32Driver(cfg, rotary, 100.0)
    assert drv.frame_bytes() == len(b"#10P2500" * 6 + b"T10\r")
    with pytest.raises(Exception, match="faster than the ssc32 link"):
        Ssc32Driver(BackendConfig(kind="ssc32", port="/dev/null", baud=9600), rotary, 100.0)


def test_limp_servos_let_the_platform_sag_to_rest_and_pulses_lift_it_back(rotary, emulator):
    drv = MaestroDriver(maestro_backend(emulator.device_path), rotary, RATE_HZ)
    home = kin.home_servo_angles(rotary)
    with drv:
        drv.relax()
        fb = None
        for _ in range(200):  # bounded: until the sagging platform meets its limit
            fb = drv.read()
            if emulator.stats["plant_envelope_errors"]:
                break
            time.sleep(1.0 / RATE_HZ)
        assert emulator.stats["plant_envelope_errors"] >= 1
        # The collapse twists the platform in yaw, so an arm may end above home, below it, or
        # passing through it: what holds for every arm is that the pots read where it lies now (at
        # rest against the limit), up to the end of their travel, which spans the pulse range:
        # compared as pulses, clipped. The platform itself falls 40-45 mm whatever the emulator's
        # step timing (docs/sim_plant.md, "Envelope"; it once came to rest 19 mm above home under
        # load, when the servo singularity band was thinner than a step).
        time.sleep(5.0 / RATE_HZ)  # the platform lies still now: read the pots and the truth together
        fb = drv.read()
        truth = emulator.plant.state()
        assert -0.05 < truth.pose[2] < -0.035, truth.pose
        assert np.max(np.abs(fb.actuator_positions - home)) > 0.1
        m = emulator.mapper
        lies = np.clip(m.raw_pulses(truth.actuator_positions), m.pulse_min_us, m.pulse_max_us)
        np.testing.assert_allclose(m.raw_pulses(fb.actuator_positions), lies, atol=20.0)  # µs, ≈ 0.02 rad
        fb = run_ticks(
            drv, drv.home_pulses_us, 300, until=lambda fb: np.max(np.abs(fb.actuator_positions - home)) < 0.01
        )
        np.testing.assert_allclose(fb.actuator_positions, home, atol=0.01)
        assert emulator.stats["plant_resets"] >= 1  # restarted where it lay (or at home), lifted by the servos


def test_leaving_after_a_board_error_still_parks_and_relaxes(rotary, emulator):
    drv = MaestroDriver(maestro_backend(emulator.device_path, error_poll_divider=1), rotary, RATE_HZ)
    offset = drv.home_pulses_us + 40.0
    with pytest.raises(BoardError), drv:
        run_ticks(drv, offset, 3)
        emulator.inject_error(1 << 0)
        run_ticks(drv, offset, 3)
    assert emulator.wait_idle()
    pulses = [p for _, p in emulator.history]
    np.testing.assert_array_equal(pulses[-1], np.zeros(6))
    np.testing.assert_allclose(pulses[-2], drv.home_pulses_us)


def test_ssc32_refuses_a_reply_that_is_not_an_ssc32_version(rotary):
    with BoardEmulator("ssc32", rotary, baud=115200, feedback_channels=()) as emu:
        emu.ssc32_version = "OK"  # something on the port answers, but not an SSC-32
        drv = Ssc32Driver(BackendConfig(kind="ssc32", port=emu.device_path, write_timeout_s=0.5), rotary, 100.0)
        with pytest.raises(DriverFault, match="'OK' is not an SSC-32 version reply"):
            drv.configure()
        assert drv.state is State.UNCONFIGURED


def test_ssc32_silent_at_the_wrong_baud_says_the_board_ships_at_9600(rotary):
    with BoardEmulator("ssc32", rotary, baud=115200, feedback_channels=()) as emu:
        emu.inject_reply_fault("silence")  # what a board at 9600 baud gives a host at 115200
        cfg = BackendConfig(kind="ssc32", port=emu.device_path, write_timeout_s=0.1)
        with pytest.raises(DriverFault, match="ships at 9600 baud"):
            Ssc32Driver(cfg, rotary, 100.0).configure()
    with pytest.raises(Exception, match="ships at 9600 baud; set it to 115200"):
        Ssc32Driver(BackendConfig(kind="ssc32", port="/dev/null", baud=9600), rotary, 100.0)


def test_ssc32_analog_inputs_give_coarse_closed_loop_feedback(rotary):
    inputs = (0, 1, 2, 3, 4, 5)  # VA..VF wired to the six pots
    with BoardEmulator(
        "ssc32",
        rotary,
        baud=115200,
        feedback_channels=inputs,
        counts_at_pulse_min=0,
        counts_at_pulse_max=255,
        record_bytes=4096,
    ) as emu:
        cfg = BackendConfig(
            kind="ssc32",
            port=emu.device_path,
            feedback_channels=inputs,
            feedback_counts_at_pulse_min=0.0,
            feedback_counts_at_pulse_max=255.0,
            write_timeout_s=0.5,
        )
        drv = Ssc32Driver(cfg, rotary, 50.0)
        target = kin.servo_angles(rotary, POSE).angles_rad
        with drv:
            assert drv.capabilities.measures_positions
            # configure read once and threw the invalid first reading away
            assert bytes(emu.received).startswith(b"VER\rVA VB VC VD VE VF\r") and emu.stats["analog_reads"] == 1
            home = drv.read().actuator_positions
            np.testing.assert_allclose(home, kin.home_servo_angles(rotary), atol=0.02)  # 8 bits: ~8 µs a count
            pulses = drv.mapper.to_pulses(target).pulse_widths_us
            fb = None
            for _ in range(150):
                drv.write(pulse_widths_us=pulses)
                fb = drv.read()
                if np.max(np.abs(fb.actuator_positions - target)) < 0.03:
                    break
                time.sleep(0.02)
            np.testing.assert_allclose(fb.actuator_positions, target, atol=0.03)
