"""`stewart-rt simulate`: closed loop against sim_plant scenarios, docs/interfaces.md JSON, tables, plots."""

import json

import numpy as np
import pytest

from stewart_rt.cli import main

SPEC_KEYS = {
    "scenario",
    "controller",
    "rate_hz",
    "duration_s",
    "diverged",
    "max_abs_error_after_1s_m",
    "rms_error_m",
    "iae_m_s",
    "itae_m_s2",
    "effort_tv_per_s",
    "effort_hf_fraction",
    "pulse_tv_us_per_s",
    "max_pose_error_after_1s",
    "wall_s",
    "timing",
    "actuation_delay_s",
    "measurement_latency_s",
    "sensors",
    "plant_variants",
    "seed",
    "pulse_period_s",
    "position_offset_std",
    "tracker",
    "engine",
}


def simulate_json(capsys, *args):
    assert main(["simulate", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_thesis_nominal_json_has_the_spec_keys_and_tracks(capsys):
    doc = simulate_json(
        capsys, "--scenario", "thesis-nominal", "--controller", "pb-sismc", "--duration", "1.2", "--ideal-timing"
    )
    assert set(doc) == SPEC_KEYS
    assert doc["scenario"] == "thesis-nominal" and doc["rate_hz"] == 1000.0 and doc["duration_s"] == 1.2
    assert doc["diverged"] is False
    assert len(doc["max_abs_error_after_1s_m"]) == 6
    assert max(doc["max_abs_error_after_1s_m"]) < 1e-4  # the thesis's Table 4.3 PB-SISMC is 1.4e-5..1.5e-4
    assert doc["pulse_tv_us_per_s"] is None  # force legs: no pulses
    assert set(doc["max_pose_error_after_1s"]) == {"position_m", "rotation_rad"}


def test_rotary_run_drives_pulses(capsys):
    doc = simulate_json(capsys, "--scenario", "probe-contact", "--controller", "pb-sismc", "--duration", "1.1")
    assert doc["rate_hz"] == 500.0
    assert not doc["diverged"]
    assert len(doc["pulse_tv_us_per_s"]) == 6 and all(v > 0 for v in doc["pulse_tv_us_per_s"])
    assert doc["max_pose_error_after_1s"]["position_m"] < 5e-3


def test_all_controllers_print_a_table_beside_the_thesis(capsys):
    assert main(["simulate", "--scenario", "thesis-payload", "--controller", "all", "--duration", "0.3"]) == 0
    out = capsys.readouterr().out
    for name in ("pb-sismc", "pb-ismc", "pid-ct", "pd+", "open-loop", "thesis pb-sismc (Table 4.4)"):
        assert f"| {name} |" in out


def test_a_diverging_run_is_reported_not_raised(capsys, tmp_path):
    wild = tmp_path / "wild.toml"
    wild.write_text('name = "wild"\npreset = "thesis"\nrate_hz = 1000.0\n["pd+"]\npd_kp = 1e9\npd_kd = 1e5\n')
    doc = simulate_json(capsys, "--scenario", "thesis-nominal", "--controller", "pd+", "--gains", str(wild))
    assert doc["diverged"] is True
    assert doc["max_abs_error_after_1s_m"] == [None] * 6


@pytest.mark.parametrize(
    "args,message",
    [
        (["--scenario", "nope"], "unknown 'nope'"),
        (["--scenario", "thesis-nominal", "--gains", "thesis"], "diverge below 50000 Hz"),
        (["--scenario", "thesis-nominal", "--controller", "pid"], "--controller: unknown 'pid'"),
        (["--scenario", "thesis-nominal", "--duration", "-1"], "--duration"),
    ],
)
def test_bad_input_is_one_line(capsys, args, message):
    assert main(["simulate", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_plots_are_written(capsys, tmp_path):
    code = main(["simulate", "--scenario", "thesis-nominal", "--duration", "0.2", "--plots", str(tmp_path / "figs")])
    assert code == 0
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == [
        f"thesis-nominal_pb-sismc_{k}.png"
        for k in sorted(["sliding_surface", "control_effort", "tracking_error", "leg_response", "phase_portrait"])
    ]
    assert all((tmp_path / "figs" / n).stat().st_size > 10_000 for n in names)
    assert np.all([f"wrote {tmp_path}" in line for line in capsys.readouterr().out.splitlines()[-5:]])


def test_a_tracker_corrects_miscalibrated_pots_in_the_simulator_as_on_the_daemon(capsys):
    base = ["--scenario", "probe-contact", "--rate", "200", "--duration", "3", "--sensors", "realistic"]
    base += ["--seed", "7", "--position-offset", "0.005"]  # pots 5 mrad off, rms; a held-out seed
    off = simulate_json(capsys, *base)
    fused = simulate_json(capsys, *base, "--tracker", "120,0.01,1e-4,8.7e-4")  # the tracker
    assert fused["engine"] == "python" and fused["tracker"]["rate_hz"] == 120.0  # the Python loop has it
    assert fused["position_offset_std"] == 0.005
    e_off, e_fused = off["max_pose_error_after_1s"], fused["max_pose_error_after_1s"]
    # measured: 0.50 mm / 0.52° with the offsets, 0.30 mm / 0.20° with the tracker (0.36 / 0.22 without offsets)
    assert e_fused["rotation_rad"] < 0.5 * e_off["rotation_rad"]
    assert e_fused["position_m"] < 0.8 * e_off["position_m"]
    assert main(["tune", "--scenario", "probe-contact", "--tracker", "120,0.01,1e-4,8.7e-4", "--out", "x.toml"]) == 2
    assert "tune runs the compiled loop" in capsys.readouterr().err
