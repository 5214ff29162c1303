"""PSO (eq. 3.67–3.69) and `stewart-rt tune`: it lowers its cost and writes a loadable gains TOML."""

import itertools
import json

import numpy as np
import pytest

from stewart_rt.analysis.tuning import pso
from stewart_rt.cli import main
from stewart_rt.config.gains_files import load_gains
from stewart_rt.config.loader import load_preset
from stewart_rt.core.gains import GainsError


def test_pso_finds_the_minimum_of_a_bowl():
    centre = np.array([0.3, -1.2, 2.0])

    def batch(X, limits):
        return np.sum((X - centre) ** 2, axis=1)

    bounds = np.array([[-5.0, 5.0]] * 3)
    best, _cost, history = pso(batch, bounds, swarm=20, iterations=50, seed=1)
    np.testing.assert_allclose(best, centre, atol=1e-3)
    assert all(b <= a for a, b in itertools.pairwise(history))  # the best never gets worse
    again = pso(batch, bounds, swarm=20, iterations=50, seed=1)
    np.testing.assert_array_equal(again[0], best)  # seedable


def test_tiny_tune_lowers_its_cost_and_writes_a_loadable_toml(capsys, tmp_path):
    weak = tmp_path / "weak.toml"
    weak.write_text(
        'name = "weak"\npreset = "thesis"\nrate_hz = 1000.0\n[pid-ct]\nkp = 400.0\nkd = 40.0\nki = 2000.0\n'
    )
    out = tmp_path / "tuned.toml"
    args = [
        "tune",
        "--scenario",
        "thesis-nominal",
        "--controller",
        "pid-ct",
        "--duration",
        "0.3",
        "--ensemble",
        "single",
    ]
    args += ["--swarm", "4", "--iterations", "3", "--jobs", "1", "--gains", str(weak), "--out", str(out), "--json"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)["results"][0]
    assert summary["best_cost"] < summary["start_cost"]
    gains = load_gains(str(out), load_preset("thesis"), 1000.0)
    tuned = gains.for_controller("pid-ct")
    assert tuned.kp[0] == pytest.approx(summary["gains"]["kp"], rel=1e-12)
    assert "Made by: stewart-rt tune --scenario thesis-nominal" in out.read_text()


def test_tune_rejects_bad_input(capsys, tmp_path):
    assert main(["tune", "--scenario", "thesis-nominal", "--controller", "open-loop", "--out", "x.toml"]) == 2
    assert "--controller" in capsys.readouterr().err
    assert main(["tune", "--scenario", "thesis-nominal", "--out", str(tmp_path / "no" / "x.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_robust_tune_scores_a_worst_case_ensemble_and_records_a_held_out_validation(capsys, tmp_path):
    out = tmp_path / "robust.toml"
    args = ["tune", "--scenario", "thesis-nominal", "--controller", "pid-ct", "--duration", "1.2"]
    args += ["--swarm", "2", "--iterations", "1", "--jobs", "1", "--out", str(out), "--json"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)["results"][0]
    assert summary["best_cost"] <= summary["start_cost"]
    cases = [c["case"] for c in summary["validation"]]
    assert any("leg-masses" in c for c in cases) and any("payload-com-high" in c for c in cases)
    assert any("noise 1e-05" in c for c in cases)
    gains = load_gains(str(out), load_preset("thesis"), 1000.0)
    record = gains.validation["pid-ct"]
    assert record["training_cases"] == 6 and len(record["validation_worst_ratio"]) == 3
    assert gains.verified_range == (900.0, 1100.0)
    with pytest.raises(GainsError, match="verified only at 900–1100 Hz"):
        load_gains(str(out), load_preset("thesis"), 2000.0)
    assert "Held out (never seen by the tuner)" in out.read_text()


def test_a_rotary_tune_records_the_servo_frame_it_ran_and_the_daemon_holds_the_set_to_it(capsys, tmp_path):
    out = tmp_path / "maestro.toml"
    base = ["tune", "--scenario", "probe-contact", "--controller", "pid-ct", "--rate", "100", "--duration", "0.5"]
    args = [*base, "--ensemble", "single", "--pulse-period", "0.02", "--swarm", "2", "--iterations", "1"]
    assert main([*args, "--jobs", "1", "--gains", "rotary-100hz", "--out", str(out), "--no-progress"]) == 0
    rotary = load_preset("rotary")
    gains = load_gains(str(out), rotary, 100.0, pulse_period_s=0.02)
    assert gains.verified_pulse_period_s == (0.02, 0.02)
    with pytest.raises(GainsError, match="servo frame of 20 ms only; refusing them for closed loop with a 3 ms"):
        load_gains(str(out), rotary, 100.0, pulse_period_s=0.003)
    # the robust ensemble runs the servo model's own frame, so it does not take one
    assert main([*base, "--pulse-period", "0.02", "--out", str(out)]) == 2
    assert "--pulse-period: the robust ensemble" in capsys.readouterr().err
