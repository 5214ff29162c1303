"""`stewart-rt robustness`: every sweep of the issue, per-leg JSON, gain margins, heat map."""

import json

from stewart_rt.analysis.robustness import DELAY_TICKS, GAIN_FACTORS, NOISE_STD, RATE_FACTORS, gain_margins
from stewart_rt.cli import main


def test_robustness_sweeps_report_each_case_and_the_gain_margins(capsys, tmp_path):
    args = ["robustness", "--scenario", "probe-nominal", "--controller", "pid-ct", "--duration", "1.1"]
    assert main([*args, "--jobs", "2", "--plots", str(tmp_path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    groups = [c["group"] for c in doc["cases"]]
    tuned = ("kp", "kd", "ki", "velocity_filter_hz")  # pid-ct's search space
    assert groups.count("gain") == len(tuned) * len(GAIN_FACTORS)
    assert groups.count("rate") == len(RATE_FACTORS) and groups.count("delay") == len(DELAY_TICKS)
    assert groups.count("noise") == len(NOISE_STD)
    assert {tuple(c["plant_variants"]) for c in doc["cases"] if c["group"] == "variant"} == {
        ("payload-com-high",),
        ("inertia-error",),
    }  # leg masses do not apply to servos
    for c in doc["cases"]:
        assert c["diverged"] == (c["max_abs_error_after_1s_m"] is None)
        if not c["diverged"]:
            assert len(c["max_abs_error_after_1s_m"]) == 6
    delays = sorted(c["actuation_delay_s"] for c in doc["cases"] if c["group"] == "delay")
    assert delays == [0.0, 0.001, 0.002, 0.004]  # 0, ½, 1, 2 ticks at 500 Hz
    assert set(doc["gain_margins"]) == set(tuned)
    assert (tmp_path / "probe-nominal_pid-ct_robustness.png").stat().st_size > 10_000


def test_gain_margin_is_the_contiguous_range_around_one():
    def case(f, ok):
        return {"group": "gain", "parameter": "kp", "value": f, "meets_target": ok}

    rows = [{"group": "nominal", "meets_target": True}]
    rows += [case(0.5, True), case(0.7, False), case(0.8, True), case(0.9, True), case(1.1, True), case(1.25, False)]
    rows += [case(2.0, True)]
    assert gain_margins(rows) == {"kp": [0.8, 1.1]}
    rows[0]["meets_target"] = False
    assert gain_margins(rows) == {"kp": None}


def test_robustness_runs_every_case_on_the_sensors_and_servo_frame_asked_for(capsys):
    args = ["robustness", "--scenario", "probe-contact", "--controller", "pb-sismc", "--rate", "100"]
    args += ["--duration", "1.5", "--sensors", "realistic", "--pulse-period", "0.02", "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["sensors"] == "realistic" and doc["pulse_period_s"] == 0.02
    nominal = next(c for c in doc["cases"] if c["group"] == "nominal")
    assert nominal["meets_target"], nominal
    from stewart_rt.analysis.robustness import build_cases
    from stewart_rt.analysis.simulation import RunConditions
    from stewart_rt.config.gains_files import load_gains
    from stewart_rt.config.loader import load_preset

    rotary = load_preset("rotary")
    gains = load_gains("rotary-100hz", rotary, 100.0).for_controller("pb-sismc")
    base = RunConditions(sensors="realistic", pulse_period_s=0.02)
    cases = build_cases(rotary, "pb-sismc", gains, 100.0, seed=7, base_conditions=base)
    assert {(c.conditions.sensors, c.conditions.pulse_period_s, c.conditions.seed) for c in cases} == {
        ("realistic", 0.02, 7)
    }
    # the set tuned with a 3 ms frame is refused at 20 ms, in one line
    assert main(["robustness", "--scenario", "probe-contact", "--gains", "rotary-500hz", "--pulse-period", "0.02"]) == 2
    assert "servo frame of 2–5 ms only" in capsys.readouterr().err


def test_a_declared_payload_and_the_disturbance_estimate_are_swept_when_a_set_uses_them():
    from dataclasses import replace

    from stewart_rt.analysis.robustness import build_cases
    from stewart_rt.config.gains_files import load_gains
    from stewart_rt.config.loader import load_preset

    thesis = load_preset("thesis")
    base = load_gains("thesis-ap-1000hz", thesis, 1000.0).for_controller("pb-sismc-ap")

    def swept(gains):
        return {c.parameter for c in build_cases(thesis, "pb-sismc-ap", gains, 1000.0) if c.group == "gain"}

    assert not swept(base) & {"predict_disturbance_hz", "payload_initial_kg"}  # off: nothing to sweep
    told = replace(base, predict_disturbance_hz=100.0, payload_initial_kg=200.0)
    declared = [c for c in build_cases(thesis, "pb-sismc-ap", told, 1000.0) if c.parameter == "payload_initial_kg"]
    assert sorted(c.gains.payload_initial_kg for c in declared) == [200.0 * f for f in sorted(GAIN_FACTORS)]
    assert {"predict_disturbance_hz", "payload_initial_kg"} <= swept(told)
