"""The config loader: presets, overrides and errors that name the key."""

import pytest

from stewart_rt.config.loader import ConfigError, load_config, load_platform, load_preset, with_overrides


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_presets_load(rotary, thesis):
    assert rotary.actuator == "rotary" and thesis.actuator == "prismatic"
    assert rotary.calibration[0].direction == -1 and rotary.calibration[1].direction == 1
    assert thesis.mass.mass_kg == 32.0


def test_unknown_preset_names_the_key():
    with pytest.raises(ConfigError, match=r"platform\.preset"):
        load_preset("hexapod9000")


def test_preset_with_override(tmp_path):
    p = write(tmp_path, '[platform]\npreset = "rotary"\nrod_length_m = 0.16\n')
    plat = load_platform(p)
    assert plat.rod_length_m == 0.16
    assert plat.home_height_m > load_preset("rotary").home_height_m


def test_per_servo_calibration(tmp_path):
    cal = "\n".join("[[platform.calibration]]\npw0_us = 1510.0" for _ in range(6))
    plat = load_platform(write(tmp_path, f'[platform]\npreset = "rotary"\n{cal}\n'))
    assert all(c.pw0_us == 1510.0 for c in plat.calibration)
    assert plat.calibration[0].direction == -1


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ('[platform]\npreset = "rotary"\nrod_lenght_m = 0.1\n', "platform.rod_lenght_m"),
        ('[platform]\npreset = "rotary"\nrod_length_m = "long"\n', "platform.rod_length_m"),
        (
            '[platform]\npreset = "rotary"\n[platform.mass]\nmass_kg = -1.0\ninertia_kgm2 = [1,1,1]\n',
            "platform.mass.mass_kg",
        ),
        ('[platform]\npreset = "rotary"\n[platform.servo]\nstall_torqe_nm = 1.0\n', "platform.servo.stall_torqe_nm"),
        ("[loop]\nrate_hz = -5\n", "loop.rate_hz"),
        ("[loop]\nrate = 5\n", "loop.rate"),
        ('[backend]\nkind = "usb-magic"\n', "backend.kind"),
        ("[safety]\nenvelope_min = [0, 0, 0]\n", "safety.envelope_min"),
        ("[bogus]\nx = 1\n", "bogus"),
        ("[controller]\nkind = 3\n", "controller.kind"),
        ("[controller]\ntracker_correction_s = -1.0\n", "controller.tracker_correction_s"),
        ("[controller]\ntracker_correction_s = nan\n", "controller.tracker_correction_s"),
    ],
)
def test_errors_name_the_key(tmp_path, text, key):
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, text))
    assert str(exc.value).startswith(key), str(exc.value)


def test_malformed_toml_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match="malformed TOML") as exc:
        load_config(write(tmp_path, "[loop\nrate_hz = 1"))
    assert "\n" not in str(exc.value)


def test_defaults_and_cli_overrides():
    cfg = load_config(None)
    assert cfg.backend.kind == "sim" and cfg.platform.name == "rotary"
    cfg2 = with_overrides(cfg, loop={"rate_hz": 1000.0}, backend={"kind": None})
    assert cfg2.loop.rate_hz == 1000.0 and cfg2.backend.kind == "sim"
    with pytest.raises(ConfigError, match=r"loop\.rate_hz"):
        with_overrides(cfg, loop={"rate_hz": 0.0})


def test_a_loop_that_stays_awake_needs_a_cpu_of_its_own():
    cfg = load_config(None)
    with pytest.raises(ConfigError, match=r'loop\.wait: "spin" needs loop\.cpu'):
        with_overrides(cfg, loop={"wait": "spin"})
    with pytest.raises(ConfigError, match=r"loop\.wait: must be one of sleep, spin"):
        with_overrides(cfg, loop={"wait": "doze", "cpu": 1})
    assert with_overrides(cfg, loop={"wait": "spin", "cpu": 1}).loop.wait == "spin"
    assert cfg.loop.wait == "sleep"


def test_closed_loop_on_an_rc_servo_board_is_held_to_the_frame_its_gains_were_verified_at():
    from stewart_rt.cli.common import CliError
    from stewart_rt.cli.run import check_gains
    from stewart_rt.service.daemon import Daemon

    cfg = load_config(None)
    assert cfg.closed_loop_servo_frame_s == 0.003  # the simulator's digital servos
    maestro = with_overrides(cfg, backend={"kind": "maestro", "port": "/dev/null"})
    assert maestro.closed_loop_servo_frame_s == 0.020  # the board's factory period
    assert with_overrides(maestro, backend={"pulse_period_s": 0.005}).closed_loop_servo_frame_s == 0.005
    assert with_overrides(maestro, controller={"kind": "open-loop"}).closed_loop_servo_frame_s is None
    assert with_overrides(cfg, backend={"kind": "dynamixel", "port": "/dev/null"}).closed_loop_servo_frame_s is None
    blind = with_overrides(maestro, backend={"feedback_channels": ()})  # no pots on the board
    assert blind.closed_loop_servo_frame_s == 0.020  # a tracker on the bus may still close the loop
    assert with_overrides(blind, bus={"enabled": False}).closed_loop_servo_frame_s is None  # open loop for good
    # 500 Hz on a factory Maestro: no shipped set holds a 20 ms frame at that rate, so it is refused
    # before anything opens the port, in one line that says what to change
    with pytest.raises(CliError, match="verified at 500 Hz with a 20 ms servo frame"):
        check_gains(maestro)
    with pytest.raises(Exception, match="verified at 500 Hz with a 20 ms servo frame"):
        Daemon(maestro)
    assert check_gains(with_overrides(maestro, loop={"rate_hz": 100.0})) == []
    # the shipped Maestro config: the factory period at 200 Hz, where rotary-200hz is verified
    from pathlib import Path

    from stewart_rt.config.gains_files import load_gains

    shipped = load_config(Path(__file__).parents[1] / "deploy" / "maestro.toml")
    assert shipped.closed_loop_servo_frame_s == 0.020 and shipped.loop.rate_hz == 200.0
    frame = shipped.closed_loop_servo_frame_s
    assert load_gains(None, shipped.platform, shipped.loop.rate_hz, frame).name == "rotary-200hz"
