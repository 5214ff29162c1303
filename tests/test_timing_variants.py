"""Run conditions: actuation delay, plant variants, position noise, rate-aware gain sets (docs/control.md)."""

import numpy as np
import pytest

from sim_plant.scenarios import INERTIA_ERROR_SCALE, PAYLOAD_COM_HIGH_M, make_scenario, parse_plant_variants
from stewart_rt.analysis.simulation import RunConditions, parse_delay, precompute_references, run_closed_loop
from stewart_rt.config.gains_files import default_set_name, load_gains
from stewart_rt.config.loader import load_preset
from stewart_rt.core.controllers import make_controller
from stewart_rt.core.gains import ControllerGains, GainsError
from stewart_rt.core.trajectories import make_trajectory

RATE = 1000.0


@pytest.fixture(scope="module")
def thesis():
    return load_preset("thesis")


def test_delay_spellings():
    assert parse_delay("tick", 1000.0) == pytest.approx(1e-3)
    assert parse_delay("0.5tick", 1000.0) == pytest.approx(5e-4)
    assert parse_delay("2 ticks", 500.0) == pytest.approx(4e-3)
    assert parse_delay("0.0003", 1000.0) == pytest.approx(3e-4)
    for bad in ("soon", "-1", "nan", "xticks"):
        with pytest.raises(ValueError, match="--actuation-delay"):
            parse_delay(bad, 1000.0)


def test_one_tick_delay_applies_the_command_from_the_previous_sample(thesis):
    """Open loop ignores the measurement, so the delayed run is the ideal run's commands one tick late."""
    scenario = make_scenario("thesis-nominal")
    refs = precompute_references(thesis, make_trajectory(scenario.trajectory, thesis), RATE, 0.01)
    ctl = lambda: make_controller("open-loop", thesis, ControllerGains(), RATE)  # noqa: E731
    ideal = run_closed_loop(thesis, scenario.make_plant(thesis), ctl(), refs, RATE)
    late = run_closed_loop(thesis, scenario.make_plant(thesis), ctl(), refs, RATE, actuation_delay_s=1e-3)
    # By hand: the first tick holds the reset command, then the command computed at t_0 lands.
    plant = scenario.make_plant(thesis)
    plant.reset(refs[0].pose)
    start = plant.state().actuator_positions
    plant.step(1e-3)
    np.testing.assert_allclose(late.record.q_true[1], plant.state().actuator_positions, rtol=0, atol=1e-15)
    np.testing.assert_allclose(late.record.q_true[1], start, atol=1e-9)  # the holding efforts hold it
    assert np.max(np.abs(ideal.record.q_true[1] - start)) > 1e-7  # the ideal run has already moved
    plant.apply(efforts=ideal.record.effort[0])
    plant.step(1e-3)
    np.testing.assert_allclose(late.record.q_true[2], plant.state().actuator_positions, rtol=0, atol=1e-15)
    # half a tick lands between the two
    half = run_closed_loop(thesis, scenario.make_plant(thesis), ctl(), refs, RATE, actuation_delay_s=5e-4)
    d_half = np.abs(half.record.q_true[5] - ideal.record.q_true[5])
    d_late = np.abs(late.record.q_true[5] - ideal.record.q_true[5])
    assert np.all(d_half < d_late) and np.all(d_half > 0)


def test_plant_variants_change_the_plant_only(thesis):
    payload = make_scenario("thesis-payload")
    base = payload.make_plant(thesis)
    high = payload.make_plant(thesis, variants=("payload-com-high",))
    assert base.model.body.com_m[2] == 0.0
    assert high.model.body.com_m[2] == pytest.approx(200.0 * PAYLOAD_COM_HIGH_M / 232.0)
    legs = payload.make_plant(thesis, variants=["leg-masses"])
    assert legs.model.leg_upper_mass_kg == thesis.mass.upper_leg_mass_kg > 0 and base.model.leg_upper_mass_kg == 0
    nominal = make_scenario("thesis-nominal")
    heavy = nominal.make_plant(thesis, variants=("inertia-error",))
    np.testing.assert_allclose(
        heavy.model.body.inertia_origin_kgm2,
        INERTIA_ERROR_SCALE * nominal.make_plant(thesis).model.body.inertia_origin_kgm2,
    )
    moved = nominal.make_plant(thesis, variants=("payload-com-high",))  # no payload: the platform's own COM
    assert moved.model.body.com_m[2] == pytest.approx(PAYLOAD_COM_HIGH_M)
    assert parse_plant_variants("inertia-error, leg-masses") == ("leg-masses", "inertia-error")
    with pytest.raises(ValueError, match="unknown 'heavy'"):
        parse_plant_variants("heavy")


def test_position_noise_and_latency_reach_the_sensors(thesis):
    cond = RunConditions(sensors="realistic", position_noise_std=1e-6, measurement_latency_s=1e-3, seed=4)
    cfg = cond.sensor_config(thesis)
    assert cfg.position_noise_std == 1e-6 and cfg.latency_s == pytest.approx(1e-3) and cfg.position_resolution == 1e-6
    a = cond.make_plant(make_scenario("thesis-nominal"), thesis)
    b = cond.make_plant(make_scenario("thesis-nominal"), thesis)
    np.testing.assert_array_equal(a.measure().actuator_positions, b.measure().actuator_positions)  # seeded
    doc = cond.describe(thesis)
    assert doc["timing"] == "delayed" and doc["sensors"]["position_noise_std"] == 1e-6
    assert RunConditions().ideal_timing


@pytest.mark.parametrize("factor", [0.5, 1.0, 2.0])
def test_a_set_is_refused_outside_the_rates_it_was_verified_at(thesis, factor):
    rate = 1000.0 * factor
    if factor == 1.0:
        assert load_gains("thesis-1000hz", thesis, rate).name == "thesis-1000hz"
        assert default_set_name(thesis, rate) == "thesis-1000hz"
        return
    with pytest.raises(GainsError, match=f"verified only at 1000 Hz; refusing them at {rate:g} Hz"):
        load_gains("thesis-1000hz", thesis, rate)
    with pytest.raises(GainsError, match=f"no shipped thesis gain set is verified at {rate:g} Hz"):
        load_gains(None, thesis, rate)


@pytest.mark.parametrize(
    "rate, expected",
    [
        (90.0, "rotary-100hz"),
        (100.0, "rotary-100hz"),
        (200.0, "rotary-200hz"),
        (250.0, "rotary-200hz"),
        (500.0, "rotary-500hz"),
        (1000.0, "rotary-500hz"),
    ],
)
def test_the_default_rotary_set_is_the_one_tuned_nearest_the_rate_among_those_verified_there(rate, expected):
    rotary = load_preset("rotary")
    g = load_gains(None, rotary, rate)
    assert g.verified_at(rate)
    assert g.name == expected  # ranges from probe-contact's held-out table (docs/control.md)


def test_a_rotary_set_named_outside_its_rates_is_refused():
    rotary = load_preset("rotary")
    with pytest.raises(GainsError, match="verified only at 250–1000 Hz"):
        load_gains("rotary-500hz", rotary, 200.0)
    with pytest.raises(GainsError, match="verified only at 100–300 Hz"):
        load_gains("rotary-200hz", rotary, 500.0)


def test_a_rotary_set_is_refused_at_a_servo_frame_it_was_not_verified_at():
    rotary = load_preset("rotary")
    # rotary-500hz was tuned with the sim's 3 ms frame; at a Maestro's factory 20 ms it oscillates
    with pytest.raises(GainsError, match="servo frame of 2–5 ms only; refusing them for closed loop with a 20 ms"):
        load_gains("rotary-500hz", rotary, 500.0, pulse_period_s=0.020)
    with pytest.raises(GainsError, match="no shipped rotary gain set is verified at 500 Hz with a 20 ms servo frame"):
        load_gains(None, rotary, 500.0, pulse_period_s=0.020)
    assert load_gains(None, rotary, 100.0, pulse_period_s=0.020).name == "rotary-100hz"
    assert load_gains(None, rotary, 500.0, pulse_period_s=0.003).name == "rotary-500hz"
    assert load_gains("rotary-500hz", rotary, 500.0).name == "rotary-500hz"  # no frame given: no frame check
    # a prismatic platform has no servo frame: the argument is ignored
    assert load_gains(None, load_preset("thesis"), 1000.0, pulse_period_s=0.020).name == "thesis-1000hz"


def test_a_frame_claim_round_trips_and_a_bad_one_is_refused(tmp_path):
    from stewart_rt.config.gains_files import read_gains_file, write_gains_file
    from stewart_rt.core.gains import gains_from_mapping

    g = load_gains("rotary-100hz", load_preset("rotary"), 100.0)
    write_gains_file(tmp_path / "g.toml", g, ["copy"])
    assert read_gains_file(tmp_path / "g.toml").verified_pulse_period_s == g.verified_pulse_period_s == (0.003, 0.02)
    base = {"name": "x", "preset": "rotary", "rate_hz": 100.0}
    for bad in ([0.02, 0.003], [0.0, 0.02], [0.003], "20 ms"):
        with pytest.raises(GainsError, match="verified_pulse_period_s: expected"):
            gains_from_mapping(base | {"verified_pulse_period_s": bad})
    with pytest.raises(GainsError, match="states no servo frame it was verified at"):
        gains_from_mapping(base).check_pulse_period(0.02)


def _probe_contact_pose_error(gains, controller, rate, frame):
    """Max pose error after 1 s on probe-contact, held-out conditions: 10-bit pots, seed 7, payload COM 5 cm high."""
    rotary = load_preset("rotary")
    sc = make_scenario("probe-contact")
    cond = RunConditions(
        actuation_delay_s=1 / rate,
        sensors="realistic",
        seed=7,
        plant_variants=("payload-com-high",),
        pulse_period_s=frame,
    )
    refs = precompute_references(rotary, make_trajectory(sc.trajectory, rotary), rate, 3.0)
    ctl = make_controller(controller, rotary, gains, rate)
    r = run_closed_loop(
        rotary, cond.make_plant(sc, rotary), ctl, refs, rate, actuation_delay_s=1 / rate, engine="compiled"
    )
    assert not r.diverged, r.reason
    m = r.metrics_json()["max_pose_error_after_1s"]
    return m["position_m"], m["rotation_rad"]


@pytest.mark.parametrize(
    "name, rate, frame",
    [
        ("rotary-100hz", 100.0, 0.003),
        ("rotary-100hz", 100.0, 0.020),
        ("rotary-200hz", 200.0, 0.003),
        ("rotary-200hz", 200.0, 0.020),
        ("rotary-200hz", 300.0, 0.010),
    ],
)
def test_the_wired_board_sets_on_10_bit_pots_beat_open_loop_at_any_servo_frame(name, rate, frame):
    rotary = load_preset("rotary")
    gains = load_gains(name, rotary, rate, pulse_period_s=frame)
    pos, rot = _probe_contact_pose_error(gains, "pb-sismc", rate, frame)
    pos_ol, rot_ol = _probe_contact_pose_error(gains, "open-loop", rate, frame)
    # measured (held out): 0.36–0.90 mm and 0.20–0.29° against open loop's 0.94–1.0 mm and 1.5°
    assert pos < pos_ol and rot < 0.25 * rot_ol
