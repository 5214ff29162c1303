"""The compiled closed loop agrees with the Python reference loop on every scenario, controller
and sensor model, and ends runs (divergence, cost limit) the same way."""

import math
from dataclasses import replace

import numpy as np
import pytest

from sim_plant import Payload, Plant, SensorConfig, realistic_sensors
from sim_plant.disturbances import MatchedSinusoid
from sim_plant.scenarios import SCENARIOS, make_scenario
from stewart_rt.analysis import compiled_runner as cr
from stewart_rt.analysis.simulation import default_rate_hz, precompute_references, run_closed_loop
from stewart_rt.config.gains_files import load_gains
from stewart_rt.config.loader import load_preset
from stewart_rt.core.controllers import CONTROLLERS, make_controller
from stewart_rt.core.trajectories import make_trajectory

DURATION_S = 0.25
TOLERANCE_M = 1e-9


def _setup(name: str):
    sc = make_scenario(name)
    platform = load_preset(sc.preset)
    rate = default_rate_hz(platform)
    refs = precompute_references(platform, make_trajectory(sc.trajectory, platform), rate, DURATION_S)
    return sc, platform, rate, refs, load_gains(None, platform, rate)


def _gains(gains, kind: str):
    """The shipped set's gains for ``kind``; pb-sismc-ap (no shipped table) adapts on top of pb-sismc's."""
    if kind != "pb-sismc-ap":
        return gains.for_controller(kind)
    return replace(gains.for_controller("pb-sismc"), adapt_rate=20.0, payload_max_kg=300.0, predict_ticks=1.0)


def _assert_same_run(a, b):
    assert a.diverged == b.diverged and a.aborted == b.aborted
    assert a.reason == b.reason
    assert a.record.t.shape == b.record.t.shape
    np.testing.assert_allclose(b.error_m, a.error_m, rtol=0, atol=TOLERANCE_M)
    ra, rb = a.record, b.record
    for key in ("q_measured", "effort", "e", "e_dot", "s", "w"):
        np.testing.assert_allclose(getattr(rb, key), getattr(ra, key), rtol=1e-9, atol=1e-12, err_msg=key)
    if ra.pulses is not None:
        np.testing.assert_array_equal(rb.pulses, ra.pulses)
    np.testing.assert_allclose(rb.pose_true, ra.pose_true, rtol=0, atol=1e-12)
    assert b.cost == pytest.approx(a.cost, rel=1e-12) or (math.isinf(a.cost) and math.isinf(b.cost))


@pytest.mark.parametrize("delay_ticks", [0.0, 1.0])
@pytest.mark.parametrize("sensors", ["scenario", "realistic"])
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_compiled_runner_matches_the_python_loop_on_every_controller(scenario, sensors, delay_ticks):
    sc, platform, rate, refs, gains = _setup(scenario)
    table = cr.ReferenceTable.from_references(refs)
    cfg = realistic_sensors(platform) if sensors == "realistic" else None
    delay = delay_ticks / rate
    for kind in CONTROLLERS:
        a = run_closed_loop(
            platform,
            sc.make_plant(platform, seed=5, sensors=cfg),
            make_controller(kind, platform, _gains(gains, kind), rate),
            refs,
            rate,
            actuation_delay_s=delay,
        )
        b = run_closed_loop(
            platform,
            sc.make_plant(platform, seed=5, sensors=cfg),
            make_controller(kind, platform, _gains(gains, kind), rate),
            table,
            rate,
            actuation_delay_s=delay,
            engine="compiled",
        )
        assert b.metrics_json().keys() == a.metrics_json().keys()
        _assert_same_run(a, b)


@pytest.mark.parametrize("sensors", ["scenario", "realistic"])
def test_compiled_runner_matches_with_servo_commands_on_either_base(sensors):
    sc, platform, rate, refs, gains = _setup("probe-contact")
    table = cr.ReferenceTable.from_references(refs)
    cfg = realistic_sensors(platform) if sensors == "realistic" else None
    for kind in CONTROLLERS:
        pulses = {}
        for base in ("measured", "reference"):
            g = replace(_gains(gains, kind), servo_command=base)
            runs = [
                run_closed_loop(
                    platform,
                    sc.make_plant(platform, seed=5, sensors=cfg),
                    make_controller(kind, platform, g, rate),
                    table if engine == "compiled" else refs,
                    rate,
                    actuation_delay_s=1.0 / rate,
                    engine=engine,
                )
                for engine in ("python", "compiled")
            ]
            _assert_same_run(*runs)
            pulses[base] = runs[1].record.pulses
        # the base really is what the servo command is built on (open loop sends α_d either way)
        assert np.array_equal(pulses["measured"], pulses["reference"]) == (kind == "open-loop")


def test_compiled_runner_matches_with_noise_a_pose_tracker_and_a_late_payload(thesis):
    rate = 1000.0
    refs = precompute_references(thesis, make_trajectory("thesis-4.1", thesis), rate, DURATION_S)
    gains = load_gains(None, thesis, rate)
    # The tracker's noise is drawn between the encoders' readings: the compiled noise keeps that order.
    sensors = SensorConfig(position_noise_std=1e-6, position_resolution=1e-6, pose_tracker=True,
                           pose_noise_std_m=1e-4, pose_noise_std_rad=1e-3)  # fmt: skip

    def plant():
        return Plant(
            thesis, seed=11, sensors=sensors, payload=Payload(80.0, offset_m=(0.01, 0.0, 0.05)), payload_time_s=0.1,
            actuator_disturbance=MatchedSinusoid(1e3, 5e3, 20.0),
        )  # fmt: skip

    for kind in ("pb-sismc", "pid-ct"):
        a = run_closed_loop(thesis, plant(), make_controller(kind, thesis, _gains(gains, kind), rate), refs, rate)
        b = run_closed_loop(
            thesis, plant(), make_controller(kind, thesis, _gains(gains, kind), rate), refs, rate, engine="compiled"
        )
        assert not a.diverged
        _assert_same_run(a, b)
        assert np.abs(a.record.q_measured - a.record.q_true).max() > 1e-6  # the noise was really on


def test_compiled_runner_matches_with_latency_of_several_ticks_and_a_fractional_delay(rotary):
    sc, platform, rate, refs, gains = _setup("probe-contact")
    sensors = SensorConfig(position_noise_std=1e-3, position_resolution=3e-3, latency_s=0.005, pose_tracker=True,
                           pose_noise_std_m=1e-4)  # fmt: skip
    for kind in ("pb-sismc", "pd+"):
        a = run_closed_loop(
            platform,
            sc.make_plant(platform, seed=2, sensors=sensors),
            make_controller(kind, platform, _gains(gains, kind), rate),
            refs,
            rate,
        )
        plant = sc.make_plant(platform, seed=2, sensors=sensors)
        ctl = make_controller(kind, platform, _gains(gains, kind), rate)
        b = run_closed_loop(platform, plant, ctl, refs, rate, engine="compiled")
        assert not a.diverged
        _assert_same_run(a, b)


def test_compiled_runner_stops_at_the_same_cost_limit_and_itae(thesis):
    sc, platform, rate, refs, gains = _setup("thesis-payload")
    full = run_closed_loop(
        platform, sc.make_plant(platform), make_controller("pd+", platform, gains, rate), refs, rate, cost="itae"
    )
    limit = full.cost / 3
    kw = {"cost": "itae", "cost_limit": limit, "record": False}
    a = run_closed_loop(
        platform, sc.make_plant(platform), make_controller("pd+", platform, gains, rate), refs, rate, **kw
    )
    b = run_closed_loop(
        platform,
        sc.make_plant(platform),
        make_controller("pd+", platform, gains, rate),
        refs,
        rate,
        engine="compiled",
        **kw,
    )
    assert a.aborted and b.aborted and a.reason == b.reason and b.cost == pytest.approx(a.cost, rel=1e-12)
    assert b.record.t.size == 0


@pytest.mark.parametrize("cost_limit", [math.inf, "a third"])
def test_a_run_that_ends_early_records_the_same_rows_in_both_runners(thesis, cost_limit):
    # thesis-1000hz has no margin for the one-tick delay: the run leaves the plant's envelope. The
    # compiled runner's output arrays are not filled beforehand, so its last row must get its NaN
    # (no control step) from the kernel, exactly where the Python loop leaves one.
    sc, platform, rate, refs, gains = _setup("thesis-nominal")
    delay = 1.0 / rate

    def run(engine, limit=math.inf):
        ctl = make_controller("pb-sismc", platform, gains, rate)
        kw = {"actuation_delay_s": delay, "engine": engine, "cost_limit": limit}
        return run_closed_loop(platform, sc.make_plant(platform), ctl, refs, rate, **kw)

    limit = run("python").cost / 3 if cost_limit == "a third" else math.inf
    a, b = run("python", limit), run("compiled", limit)
    assert (a.diverged, a.aborted) == ((True, False) if limit == math.inf else (False, True))
    assert a.record.t.size < len(refs)  # it ended early
    _assert_same_run(a, b)
    for key in ("q_measured", "effort", "e", "e_dot", "s", "w", "q_true", "pose_true"):
        assert np.array_equal(np.isnan(getattr(b.record, key)), np.isnan(getattr(a.record, key))), key


def test_compiled_runner_refuses_a_plant_with_python_callables(thesis):
    refs = precompute_references(thesis, make_trajectory("hold", thesis), 1000.0, 0.01)
    plant = Plant(thesis, actuator_disturbance=lambda t: np.zeros(6))
    ctl = make_controller("pd+", thesis, load_gains(None, thesis, 1000.0), 1000.0)
    with pytest.raises(ValueError, match="engine 'compiled'"):
        run_closed_loop(thesis, plant, ctl, refs, 1000.0, engine="compiled")
    with pytest.raises(ValueError, match="engine: must be"):
        run_closed_loop(thesis, plant, ctl, refs, 1000.0, engine="fortran")


def test_runs_over_one_table_share_its_model_per_model_constants():
    """The model along the references is computed once per table and controller model: a
    controller whose model differs (a heavier nominal platform) gets its own, and both runs
    still match the Python loop, which computes the model every tick."""
    sc, platform, rate, refs, gains = _setup("thesis-payload")
    heavier = replace(platform, mass=replace(platform.mass, mass_kg=platform.mass.mass_kg * 1.5))
    table = cr.ReferenceTable.from_references(refs)
    g = gains.for_controller("pb-sismc")
    for nominal in (platform, heavier, platform):
        runs = [
            run_closed_loop(
                platform,
                sc.make_plant(platform),
                make_controller("pb-sismc", nominal, g, rate),
                r,
                rate,
                engine=engine,
            )
            for r, engine in ((refs, "python"), (table, "compiled"))
        ]
        _assert_same_run(*runs)
    assert len(table.models) == 2  # the nominal and the heavier model, each computed once
    light, heavy = (table.models[k][0] for k in table.models)
    assert not np.allclose(light, heavy)  # the heavier model really is another model
