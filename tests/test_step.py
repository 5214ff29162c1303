"""One control step for the daemon and the simulator: same pulses for the same inputs, the same
fault policy, and the daemon's tick on simulated time."""

from dataclasses import replace

import numpy as np
import pytest

from drivers.base import Feedback
from stewart_rt.analysis.simulation import load_scenario, precompute_references, run_closed_loop
from stewart_rt.config.gains_files import load_gains
from stewart_rt.config.loader import load_config, load_preset, with_overrides
from stewart_rt.core.controllers import CONTROLLERS, make_controller
from stewart_rt.core.estimation import PoseEstimator
from stewart_rt.core.reference import reference_from_pose
from stewart_rt.core.step import make_control_step
from stewart_rt.core.trajectories import make_trajectory
from stewart_rt.msgs.messages import STATES
from stewart_rt.rt.clock import SimulatedClock
from stewart_rt.rt.loop import TickInfo
from stewart_rt.service.daemon import Daemon
from stewart_rt.service.state import TRANSITIONS, DaemonState

RATE = 500.0


def daemon_config(controller="pb-sismc"):
    return with_overrides(
        load_config(None),
        bus={"enabled": False},
        loop={"realtime": False, "rate_hz": RATE},
        controller={"kind": controller},
    )


@pytest.mark.parametrize("controller", ["pb-sismc", "pb-ismc", "pd+", "open-loop"])
def test_daemon_and_simulator_give_the_same_pulses_for_the_same_inputs(controller):
    scenario = load_scenario("probe-nominal")
    platform = load_preset(scenario.preset)
    gains = load_gains(None, platform, RATE)
    refs = precompute_references(platform, make_trajectory(scenario.trajectory, platform), RATE, 0.4)
    sim_ctl = make_controller(controller, platform, gains, RATE)
    result = run_closed_loop(platform, scenario.make_plant(platform, seed=3), sim_ctl, refs, RATE)
    assert not result.diverged
    rec = result.record

    # The daemon's own step (built from its config: preset, gains, controller) fed the same
    # references and the same measurements the simulated plant gave.
    daemon = Daemon(daemon_config(controller), clock=SimulatedClock())
    step = daemon.control
    step.reset(rec.q_measured[0], refs[0])
    n = len(rec.t) - 1
    pulses = np.empty((n, 6))
    for k in range(n):
        out = step.update(refs[k], rec.q_measured[k], 1.0 / RATE, closed_loop=step.closes_loop)
        pulses[k] = out.pulse_widths_us
    np.testing.assert_array_equal(pulses, rec.pulses[:n])
    assert np.ptp(pulses, axis=0).max() > 10.0  # the trajectory really moved the servos


def test_a_non_finite_effort_falls_back_to_open_loop_in_the_step_and_the_daemon():
    platform = load_preset("rotary")
    step = make_control_step(platform, make_controller("pb-sismc", platform, load_gains(None, platform, RATE), RATE))
    refs = precompute_references(platform, make_trajectory("hold", platform), RATE, 0.01)
    step.reset(refs[0].q, refs[0])
    out = step.update(refs[0], np.full(6, np.nan), 1.0 / RATE, closed_loop=True)
    assert out.fault and "non-finite" in out.fault and not out.closed_loop
    assert np.all(np.isfinite(out.effort)) and np.all(np.isfinite(out.pulse_widths_us))

    # The daemon's policy: a fault event, then open loop for the rest of the run.
    d = Daemon(daemon_config(), clock=SimulatedClock())
    d._closed_loop = True
    cursor = d.events.cursor()
    bad = Feedback(d.clock.wall_ns(), np.full(6, np.nan), None)
    info = TickInfo(0, 0, 0, 1.0 / RATE, 0.0, 0)
    upd = d.update(info, bad, d.clock.wall_ns())
    assert upd.step.fault and not d._closed_loop_allowed
    assert any(e.kind == "fault" and "open-loop" in e.message for e in cursor.read_from_non_rt())
    assert np.all(np.isfinite(upd.step.pulse_widths_us))


def test_daemon_on_simulated_time_runs_exactly_its_ticks_and_holds_home():
    clock = SimulatedClock()
    d = Daemon(daemon_config(), clock=clock)
    reader = d.ring.reader(from_start=True)
    summary = d.run(duration_s=1.0)
    rows = reader.read_from_non_rt()
    assert summary.missed_deadlines == 0 and summary.closed_loop and summary.state == "stopped"
    # 1 s of running plus the park (a short move home and 0.1 s) at 500 Hz, on simulated time
    assert 500 <= summary.ticks <= 600 and len(rows) == summary.ticks
    assert summary.final_pose_error_m < 1e-4
    # simulated time makes the run deterministic: the same run again gives the same ticks
    again = Daemon(daemon_config(), clock=SimulatedClock()).run(duration_s=1.0)
    assert again.ticks == summary.ticks and again.final_pose_error_m == summary.final_pose_error_m
    stamps = rows.ints[:, 1]
    assert np.all(np.diff(stamps) == int(1e9 / RATE))  # one period between stamps, exactly
    assert clock.monotonic_ns() == pytest.approx(summary.ticks * 1e9 / RATE, abs=2e7)


def test_daemon_states_match_the_wire_vocabulary_and_every_state_can_stop():
    assert [s.value for s in DaemonState] == list(STATES)
    assert all(DaemonState.STOPPED in TRANSITIONS[s] for s in DaemonState)
    assert TRANSITIONS[DaemonState.STOPPED] == {DaemonState.STOPPED}


def test_an_illegal_state_change_is_refused():
    from stewart_rt.service.state import StateError, check_transition

    with pytest.raises(StateError, match="stopped → running"):
        check_transition(DaemonState.STOPPED, DaemonState.RUNNING)


@pytest.mark.parametrize(
    ("preset", "servo_command"), [("rotary", "measured"), ("rotary", "reference"), ("thesis", "measured")]
)
@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_compiled_update_gives_what_the_reference_generator_and_update_give(preset, servo_command, controller):
    """update_pose (one compiled call, with the pose estimate inside) against reference_from_pose +
    ControlStep.update and PoseEstimator.update, tick by tick, through closed-loop ticks, ticks
    without a reading, a non-finite reading and an unreachable pose."""
    platform = load_preset(preset)
    rate = RATE if platform.is_rotary else 1000.0
    gains = load_gains(None, platform, rate)
    traj = make_trajectory("fig-2.12" if platform.is_rotary else "thesis-4.1", platform)
    if controller == "pb-sismc-ap":  # no shipped table: adapt on top of pb-sismc's gains
        gains = replace(gains.for_controller("pb-sismc"), adapt_rate=20.0, payload_max_kg=300.0)
    if servo_command != "measured":
        gains = replace(gains.for_controller(controller) if hasattr(gains, "for_controller") else gains,
                        servo_command=servo_command)  # fmt: skip
    python = make_control_step(platform, make_controller(controller, platform, gains, rate))
    compiled = make_control_step(platform, make_controller(controller, platform, gains, rate))
    rng = np.random.default_rng(4)
    ref0 = reference_from_pose(platform, *traj.sample(0.0))
    python.reset(ref0.q, ref0)
    compiled.reset(ref0.q, ref0)
    estimators = (PoseEstimator(platform, start_pose=ref0.pose), PoseEstimator(platform, start_pose=ref0.pose))
    dt = 1.0 / rate
    for k in range(200):
        p, v, a = traj.sample(k * dt)
        if k == 150:
            p = p + np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0])  # far out of reach
        ref = reference_from_pose(platform, p, v, a)
        q_meas = ref.q + rng.normal(0.0, 1e-4, 6) if np.all(np.isfinite(ref.q)) else np.full(6, 0.1)
        if k in (40, 41):
            q_meas = None
        elif k == 100:
            q_meas = np.full(6, np.nan)
        closed = k < 120 or k > 160
        a_out = python.update(ref, q_meas, dt, closed_loop=closed)
        a_effort, a_pulses, a_clamped = a_out.effort.copy(), a_out.pulse_widths_us, a_out.clamped.copy()
        a_pulses = None if a_pulses is None else a_pulses.copy()
        a_fault, a_closed, a_tel = a_out.fault, a_out.closed_loop, a_out.controller.telemetry
        a_tel = (a_tel.e.copy(), a_tel.s.copy(), a_tel.w.copy())
        if q_meas is not None:
            estimators[0].update(q_meas)
        b_ref, b_out = compiled.update_pose(p, v, a, q_meas, dt, closed_loop=closed, estimator=estimators[1])
        np.testing.assert_array_equal(estimators[1].pose, estimators[0].pose, err_msg=f"tick {k} estimate")
        assert (estimators[1].valid, estimators[1].residual) == (estimators[0].valid, estimators[0].residual)
        assert b_ref.reachable == ref.reachable
        for name in ("q", "qd", "qdd", "pose", "pose_rate", "jacobian", "jacobian_dot"):
            np.testing.assert_array_equal(getattr(b_ref, name), getattr(ref, name), err_msg=f"tick {k} {name}")
        np.testing.assert_array_equal(b_out.effort, a_effort, err_msg=f"tick {k}")
        assert b_out.fault == a_fault and b_out.closed_loop == a_closed
        if a_pulses is None:
            assert b_out.pulse_widths_us is None
        else:
            np.testing.assert_array_equal(b_out.pulse_widths_us, a_pulses, err_msg=f"tick {k}")
        np.testing.assert_array_equal(b_out.clamped, a_clamped)
        b_tel = b_out.controller.telemetry
        for x, y in zip((b_tel.e, b_tel.s, b_tel.w), a_tel, strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"tick {k}")
