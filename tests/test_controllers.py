"""Controllers (docs/control.md): tracking, disturbance rejection, anti-windup, bumpless start, gain sets."""

import dataclasses

import numpy as np
import pytest

from sim_plant import MatchedSinusoid, Plant
from stewart_rt.analysis.simulation import precompute_references, run_closed_loop
from stewart_rt.config.gains_files import load_gains
from stewart_rt.core.controllers import (
    CONTROLLERS,
    control_law_reference,
    make_controller,
    new_reference_state,
    servo_command_angles,
)
from stewart_rt.core.dynamics import actuator_space_model
from stewart_rt.core.gains import ControllerGains, GainsError
from stewart_rt.core.motion import QuinticMove
from stewart_rt.core.reference import reference_from_pose
from stewart_rt.core.trajectories import make_trajectory

RATE = 1000.0


def gains_for(kind, wc=60.0):
    v = lambda x: np.full(6, float(x))  # noqa: E731
    pid = dict(kp=v(3 * wc**2), kd=v(3 * wc), ki=v(wc**3))
    return {
        "open-loop": ControllerGains(),
        "pd+": ControllerGains(pd_kp=v(wc**2), pd_kd=v(2 * wc)),
        "pid-ct": ControllerGains(**pid),
        "pb-ismc": ControllerGains(**pid, k3=v(2.0)),
        "pb-sismc": ControllerGains(**pid, k1=v(50.0), k2=v(1e5)),
        "pb-sismc-ap": ControllerGains(**pid, k1=v(50.0), k2=v(1e5), adapt_rate=50.0, payload_max_kg=300.0),
    }[kind]


def run(platform, kind, trajectory, duration, plant=None, gains=None):
    plant = plant or Plant(platform)
    refs = precompute_references(platform, trajectory, RATE, duration)
    ctl = make_controller(kind, platform, gains or gains_for(kind), RATE)
    return run_closed_loop(platform, plant, ctl, refs, RATE), ctl


@pytest.mark.parametrize("kind", ["pd+", "pid-ct", "pb-ismc", "pb-sismc"])
def test_feedback_controllers_track_a_move(kind, thesis):
    move = QuinticMove.rest_to_rest(np.zeros(6), [0.05, -0.03, 0.04, 0.05, -0.05, 0.1], 0.3)
    result, _ = run(thesis, kind, move, 0.4)
    assert not result.diverged, result.reason
    err = np.abs(result.record.error)
    assert err.max() < 1e-3  # a 5 cm / 0.1 rad move in 0.3 s
    assert err[-50:].max() < 2e-4  # and it settles


def test_open_loop_is_the_feedforward_and_holds_the_nominal_platform(thesis):
    ctl = make_controller("open-loop", thesis, ControllerGains(), RATE)
    assert not ctl.requires_feedback
    x, xd, xdd = make_trajectory("thesis-4.1", thesis).sample(0.4)
    ref = reference_from_pose(thesis, x, xd, xdd)
    ctl.reset(ref.q, ref)
    effort = ctl.step(ref, ref.q + 0.01, 1e-3)  # measurements are ignored
    A, H, B = actuator_space_model(thesis, x, xd)
    np.testing.assert_allclose(effort, A @ ref.qdd + H @ ref.qd + B, rtol=1e-9)
    result, _ = run(thesis, "open-loop", make_trajectory("hold", thesis), 0.2)
    assert np.abs(result.record.error).max() < 1e-6  # exact model, no disturbance: it holds


def test_pb_sismc_rejects_a_constant_matched_disturbance_that_pd_plus_does_not(thesis):
    push = MatchedSinusoid(offset=3000.0, amplitude=0.0, omega_rad_s=0.0)
    hold = make_trajectory("hold", thesis)
    errors = {}
    for kind in ("pd+", "pb-sismc"):
        result, _ = run(thesis, kind, hold, 0.6, plant=Plant(thesis, actuator_disturbance=push))
        errors[kind] = np.abs(result.record.error[-100:]).max()
    assert errors["pd+"] > 1e-3  # a PD+ offset remains under a constant force
    assert errors["pb-sismc"] < errors["pd+"] / 100


@pytest.mark.parametrize("kind", ["pid-ct", "pb-ismc", "pb-sismc"])
def test_integrators_do_not_wind_up_under_saturation(kind, thesis):
    weak = dataclasses.replace(thesis, max_actuator_effort=120.0)  # ~2× the static load per leg
    move = QuinticMove.rest_to_rest(np.zeros(6), [0, 0, 0.05, 0, 0, 0], 0.05)  # far too fast for that force
    plant = Plant(weak)
    refs = precompute_references(weak, move, RATE, 0.8)
    ctl = make_controller(kind, weak, gains_for(kind), RATE)
    plant.reset(np.zeros(6))
    ctl.reset(plant.measure().actuator_positions, refs[0])
    saturated_ticks, peak_overshoot = 0, 0.0
    for ref in refs[:-1]:
        before = (ctl.telemetry.e_int.copy(), ctl.telemetry.w.copy())
        plant.apply(efforts=ctl.step(ref, plant.measure().actuator_positions, 1e-3))
        if ctl.saturated:
            saturated_ticks += 1
            np.testing.assert_array_equal(ctl.telemetry.e_int, before[0])  # frozen while saturated
            np.testing.assert_array_equal(ctl.telemetry.w, before[1])
        plant.step(1e-3)
        peak_overshoot = max(peak_overshoot, plant.state().pose[2] - 0.05)
    assert saturated_ticks > 20
    assert peak_overshoot < 0.3 * 0.05  # a wound-up integrator would throw it far past the target
    assert abs(plant.state().pose[2] - 0.05) < 1e-4  # and it settles


def test_first_effort_after_reset_is_bumpless(thesis):
    hold = reference_from_pose(thesis, np.zeros(6), np.zeros(6), np.zeros(6))
    for kind in ("pd+", "pid-ct", "pb-ismc", "pb-sismc"):
        ctl = make_controller(kind, thesis, gains_for(kind), RATE)
        ctl.reset(hold.q, hold)
        effort = ctl.step(hold, hold.q, 1e-3)
        _, _, B = actuator_space_model(thesis, np.zeros(6), np.zeros(6))
        np.testing.assert_allclose(effort, B, rtol=1e-9)  # gravity only, no kick
        np.testing.assert_array_equal(ctl.telemetry.s, 0.0)


@pytest.mark.parametrize(("kind", "disturbance_hz"), [(k, 0.0) for k in sorted(CONTROLLERS)] + [("pb-sismc-ap", 30.0)])
def test_compiled_law_agrees_with_the_numpy_reference(kind, disturbance_hz, thesis):
    g = dataclasses.replace(
        gains_for(kind), velocity_filter_hz=200.0, pd_kp=np.full(6, 900.0), predict_disturbance_hz=disturbance_hz
    )
    traj = make_trajectory("thesis-4.1", thesis)
    ctl = make_controller(kind, thesis, g, RATE)
    rng = np.random.default_rng(3)
    ref = reference_from_pose(thesis, *traj.sample(0.0))
    q = ref.q + rng.normal(0, 1e-4, 6)
    ctl.reset(q, ref)
    state = new_reference_state(q, ref, g.predict_ticks / RATE if kind == "pb-sismc-ap" else 0.0)
    for k in range(1, 40):
        ref = reference_from_pose(thesis, *traj.sample(k * 1e-3))
        q = ref.q + rng.normal(0, 1e-4, 6)
        np.testing.assert_allclose(ctl.step(ref, q, 1e-3), control_law_reference(kind, thesis, g, state, ref, q, 1e-3))
        np.testing.assert_allclose(ctl.telemetry.s, state["s"], atol=1e-12)


def test_thesis_gains_are_refused_below_50_khz(thesis):
    with pytest.raises(GainsError, match="diverge below 50000 Hz"):
        load_gains("thesis", thesis, 1000.0)
    gains = load_gains("thesis", thesis, 50_000.0)
    ctl = make_controller("pb-sismc", thesis, gains, 50_000.0)
    assert ctl.gains.kp[0] == pytest.approx(9.9492e6)
    with pytest.raises(GainsError, match="refusing them at 1000 Hz"):
        make_controller("pb-sismc", thesis, gains, 1000.0)


def test_shipped_defaults_load_for_both_presets(thesis, rotary):
    assert load_gains(None, thesis, 1000.0).name == "thesis-1000hz"
    assert load_gains(None, rotary, 500.0).preset == "rotary"
    with pytest.raises(GainsError, match="neither a file nor a shipped set"):
        load_gains("no-such-set", thesis, 1000.0)


def test_servo_command_angle_adds_torque_over_stiffness(rotary):
    k = rotary.servo.stiffness_nm_per_rad
    alpha = servo_command_angles(rotary, np.full(6, 0.3), np.array([k * 0.01, 0, -k * 0.02, 0, 0, 0]))
    np.testing.assert_allclose(alpha, [0.31, 0.3, 0.28, 0.3, 0.3, 0.3])


def test_servo_command_key_round_trips_and_refuses_an_unknown_base():
    from stewart_rt.core.gains import controller_gains_from_mapping

    g = controller_gains_from_mapping("x.pb-sismc", {"kp": 1.0, "servo_command": "reference"})
    assert g.servo_command == "reference" and g.to_toml_table()["servo_command"] == "reference"
    assert "servo_command" not in ControllerGains().to_toml_table()  # "measured" is the default
    with pytest.raises(GainsError, match="servo_command: must be 'measured' or 'reference'"):
        controller_gains_from_mapping("x.pb-sismc", {"servo_command": "target"})


def test_predict_disturbance_and_payload_keys_round_trip_and_refuse_bad_values():
    from stewart_rt.core.gains import controller_gains_from_mapping

    g = controller_gains_from_mapping("x.pb-sismc-ap", {"kp": 1.0, "predict_disturbance_hz": 30})
    assert g.predict_disturbance_hz == 30.0 and g.to_toml_table()["predict_disturbance_hz"] == 30.0
    assert "predict_disturbance_hz" not in ControllerGains().to_toml_table()  # 0 (off) is the default
    with pytest.raises(GainsError, match="predict_disturbance_hz: expected a number ≥ 0"):
        controller_gains_from_mapping("x.pb-sismc-ap", {"predict_disturbance_hz": -1.0})
    told = controller_gains_from_mapping("x.pb-sismc-ap", {"payload_initial_kg": 200})
    assert told.payload_initial_kg == 200.0 and told.to_toml_table()["payload_initial_kg"] == 200.0
    with pytest.raises(GainsError, match="payload_initial_kg: 200 kg exceeds payload_max_kg = 100 kg"):
        controller_gains_from_mapping(
            "x.pb-sismc-ap", {"payload_initial_kg": 200, "adapt_rate": 1.0, "payload_max_kg": 100}
        )


def test_semi_implicit_super_twisting_settles_without_chattering():
    """On ṡ = δ − r (nominal surface dynamics) the step drives s to 0 and w to δ, smoothly."""
    from stewart_rt.core.controllers import semi_implicit_super_twist

    dt, delta = 1e-3, 40.0
    s, w, robust = 0.5, 0.0, []
    for _ in range(400):
        r, w, _ = semi_implicit_super_twist(s, w, 30.0, 2e4, dt, 0.25, 1.0)
        robust.append(r)
        s = s + dt * (delta - r)
    assert abs(s) < 1e-9 and w == pytest.approx(delta, rel=1e-9)
    tail = np.diff(robust[-100:])
    assert np.max(np.abs(tail)) < 1e-9  # constant effort at the end: no numerical chattering


def test_shipped_pb_sismc_beats_the_thesis_on_every_leg_under_payload_and_disturbance(thesis):
    # Issue 4: Table 4.5's PB-SISMC max |e| after 1 s, at a 1 kHz loop, over the scenario's 10 s.
    from stewart_rt.analysis.simulation import load_scenario

    scenario = load_scenario("thesis-payload-disturbance")
    refs = precompute_references(thesis, make_trajectory(scenario.trajectory, thesis), RATE, 10.0)
    ctl = make_controller("pb-sismc", thesis, load_gains(None, thesis, RATE), RATE)
    result = run_closed_loop(thesis, scenario.make_plant(thesis), ctl, refs, RATE)
    assert not result.diverged, result.reason
    after = result.record.t >= 1.0
    max_error = np.max(np.abs(result.record.error[after]), axis=0)
    thesis_table_4_5 = np.array([5e-4, 1.8e-3, 2.3e-3, 1.7e-3, 1.7e-3, 6e-4])
    assert np.all(max_error < thesis_table_4_5), max_error
