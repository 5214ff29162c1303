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


@pytest.mark.parametrize("factor", [0.5, 1.0, 2.0])
def test_rotary_sets_state_their_verified_ranges(factor):
    rotary = load_preset("rotary")
    rate = 500.0 * factor
    g = load_gains(None, rotary, rate)
    assert g.verified_at(rate)
    assert g.name == "rotary-500hz"  # robustness holds probe-contact's target at ×0.5 … ×2 (docs/control.md)
    if factor == 0.5:
        assert load_gains(None, rotary, 200.0).name == "rotary-100hz"
        with pytest.raises(GainsError, match="verified only at 250–1000 Hz"):
            load_gains("rotary-500hz", rotary, 200.0)
