"""The safety layer: setpoint checks with reasons, min-jerk shaping, watchdog and e-stop."""

import numpy as np
import pytest

from stewart_rt.core import kinematics as kin
from stewart_rt.core.motion import (
    MIN_JERK_PEAK_ACCEL,
    MIN_JERK_PEAK_SPEED,
    QuinticMove,
    feasible_quintic,
    move_duration,
)
from stewart_rt.core.pwm import PulseMapper
from stewart_rt.core.safety import MotionSupervisor, Rejection, SafetyConfig, SetpointValidator
from stewart_rt.msgs.messages import Setpoint

NOW = 1_800_000_000_000_000_000


def sp(pose, seq=1, stamp=NOW, source="t"):
    return Setpoint(seq=seq, stamp_ns=stamp, pose=list(pose), source=source)


@pytest.fixture
def validator(rotary):
    return SetpointValidator(rotary, SafetyConfig(), PulseMapper(rotary, kin.home_servo_angles(rotary)))


def test_a_refusal_names_the_axes_from_the_compiled_verdict(validator):
    with pytest.raises(Rejection) as err:
        validator.check_pose(np.array([0.0, np.nan, 0.0, 0.0, 0.0, np.inf]))
    assert err.value.reason == "non_finite" and str(err.value).endswith("non-finite value in y, yaw")
    with pytest.raises(Rejection) as err:
        validator.check_pose(np.array([0.04, 0.0, -0.03, 0.0, 0.0, 0.0]))
    assert err.value.reason == "out_of_envelope"
    assert str(err.value).endswith("out of envelope: x=0.04 outside [-0.03, 0.03]; z=-0.03 outside [-0.025, 0.025]")


def test_valid_setpoint_passes(validator):
    pose = validator.check(sp([0.01, 0, 0.005, 0, 0.05, 0]), NOW)
    assert pose[0] == 0.01


@pytest.mark.parametrize(
    ("setpoint", "reason"),
    [
        (sp([0, 0, float("nan"), 0, 0, 0]), "non_finite"),
        (sp([0.05, 0, 0, 0, 0, 0]), "out_of_envelope"),
        (sp([0, 0, 0, 0, 0, 0], stamp=NOW - 5_000_000_000), "stale"),
        (sp([0, 0, 0, 0, 0, 0], stamp=NOW + 5_000_000_000), "stale"),
    ],
)
def test_bad_setpoints_are_rejected_with_reason(validator, setpoint, reason):
    with pytest.raises(Rejection) as exc:
        validator.check(setpoint, NOW)
    assert exc.value.reason == reason


def test_unreachable_inside_envelope_is_refused(rotary):
    wide = SafetyConfig(envelope_min=(-1, -1, -1, -1, -1, -1), envelope_max=(1, 1, 1, 1, 1, 1))
    v = SetpointValidator(rotary, wide)
    with pytest.raises(Rejection) as exc:
        v.check(sp([0, 0, 0.2, 0, 0, 0]), NOW)
    assert exc.value.reason == "unreachable" and "legs [1, 2, 3, 4, 5, 6]" in exc.value.message


def test_near_singular_is_refused(rotary):
    v = SetpointValidator(rotary, SafetyConfig(condition_number_max=5.0))
    with pytest.raises(Rejection) as exc:
        v.check(sp([0, 0, 0, 0, 0, 0]), NOW)
    assert exc.value.reason == "near_singular"


def test_out_of_order_per_source(validator):
    validator.check(sp([0, 0, 0, 0, 0, 0], seq=5), NOW)
    with pytest.raises(Rejection) as exc:
        validator.check(sp([0, 0, 0, 0, 0, 0], seq=5), NOW)
    assert exc.value.reason == "out_of_order"
    validator.check(sp([0, 0, 0, 0, 0, 0], seq=1, source="other"), NOW)  # another publisher's sequence


def test_rejected_setpoint_does_not_advance_sequence(validator):
    with pytest.raises(Rejection):
        validator.check(sp([0.05, 0, 0, 0, 0, 0], seq=9), NOW)
    validator.check(sp([0, 0, 0, 0, 0, 0], seq=2), NOW)


def test_quintic_meets_its_boundary_conditions():
    p0, v0, a0, p1 = np.full(6, 0.1), np.full(6, 0.2), np.full(6, -0.3), np.full(6, 0.5)
    m = QuinticMove.plan(p0, v0, a0, p1, 2.0, t0=1.0)
    p, v, a = m.sample(1.0)
    np.testing.assert_allclose([p, v, a], [p0, v0, a0], atol=1e-12)
    p, v, a = m.sample(3.0)
    np.testing.assert_allclose([p, v, a], [p1, 0 * p1, 0 * p1], atol=1e-12)
    h = 1e-6
    pp, _, _ = m.sample(2.0 + h)
    pm, _, _ = m.sample(2.0 - h)
    _, vmid, _ = m.sample(2.0)
    np.testing.assert_allclose((pp - pm) / (2 * h), vmid, atol=1e-6)


def test_move_duration_respects_limits():
    delta = np.array([0.02, 0, 0, 0.3, 0, 0])
    vmax = np.array([0.1] * 3 + [1.0] * 3)
    amax = np.array([1.0] * 3 + [10.0] * 3)
    T = move_duration(delta, vmax, amax)
    m = QuinticMove.plan(np.zeros(6), np.zeros(6), np.zeros(6), delta, T)
    ts = np.linspace(0, T, 2001)
    v = np.array([m.sample(t)[1] for t in ts])
    a = np.array([m.sample(t)[2] for t in ts])
    assert np.all(np.abs(v) <= vmax * (1 + 1e-6))
    assert np.all(np.abs(a) <= amax * (1 + 1e-6))
    assert MIN_JERK_PEAK_SPEED == pytest.approx(1.875) and MIN_JERK_PEAK_ACCEL == pytest.approx(10 / np.sqrt(3))


def test_the_compiled_replan_is_the_first_duration_of_its_search_inside_the_limits():
    """feasible_quintic tries the min-jerk duration plus the braking time, then ×1.25, 16 times: it
    returns the first try whose peaks are within 0.99 of the limits, else the best try (a quintic
    from a fast start may overshoot at any length; the per-tick check in _step holds the limits)."""
    rng = np.random.default_rng(3)
    vmax = np.array([0.1] * 3 + [1.5] * 3)
    amax = np.array([1.0] * 3 + [10.0] * 3)

    def excess(T, p0, v0, a0, p1):
        peak_v, peak_a = QuinticMove.plan(p0, v0, a0, p1, T).peaks()
        return max(np.max(peak_v / vmax), np.max(peak_a / amax))

    outcomes = {"first": 0, "grown": 0, "best": 0}
    for _ in range(200):
        p0, p1 = rng.uniform(-0.03, 0.03, 6), rng.uniform(-0.03, 0.03, 6)
        v0, a0 = rng.uniform(-1, 1, 6) * vmax, rng.uniform(-1, 1, 6) * amax
        coeffs = np.empty((6, 6))
        T = feasible_quintic(p0, v0, a0, p1, vmax, amax, 0.95, 0.99, 1.25, 16, 65, coeffs)
        move = QuinticMove(t0=0.0, duration_s=T, coeffs=coeffs, goal=p1)
        assert np.allclose(move.sample(0.0)[0], p0) and np.allclose(move.sample(T)[0], p1)
        first = move_duration(p1 - p0, 0.95 * vmax, 0.95 * amax) + np.max(np.abs(v0) / (0.95 * amax))
        tries = [first * 1.25**k for k in range(16)]
        excesses = [excess(t, p0, v0, a0, p1) for t in tries]
        inside = [k for k, e in enumerate(excesses) if e <= 0.99]
        k = inside[0] if inside else int(np.argmin(excesses))
        assert T == pytest.approx(tries[k], rel=1e-9)
        outcomes["best" if not inside else "first" if k == 0 else "grown"] += 1
    assert all(n > 10 for n in outcomes.values()), outcomes  # every branch of the search ran


def run_supervisor(sup, t_end, dt=0.002, t0=0.0):
    out = []
    t = t0
    while t < t_end:
        out.append((t, *sup.sample(t)))
        t += dt
    return out


def test_supervisor_moves_smoothly_to_target_and_holds():
    sup = MotionSupervisor(SafetyConfig(watchdog_hold_s=100, watchdog_home_s=200))
    goal = np.array([0.01, 0, 0, 0, 0, 0.1])
    sup.set_target(goal, 0.0)
    trace = run_supervisor(sup, 2.0)
    ps = np.array([p for _, p, _, _ in trace])
    vs = np.array([v for _, _, v, _ in trace])
    np.testing.assert_allclose(ps[-1], goal, atol=1e-12)
    assert np.all(np.abs(vs[:, :3]) <= 0.1 + 1e-9)
    assert np.all(np.abs(vs[:, 3:]) <= 1.5 + 1e-9)
    assert np.all(np.abs(np.diff(ps, axis=0)) <= sup.max_speed * 0.002 * 1.01)  # no jump


def test_watchdog_holds_then_homes():
    sup = MotionSupervisor(SafetyConfig(watchdog_hold_s=0.2, watchdog_home_s=0.6))
    sup.set_target(np.array([0.01, 0, 0, 0, 0, 0]), 0.0)
    run_supervisor(sup, 0.19)
    assert sup.state == "running"
    run_supervisor(sup, 0.5, t0=0.2)
    assert sup.state == "holding"
    p_hold = sup.sample(0.5)[0].copy()
    run_supervisor(sup, 2.0, t0=0.5)
    assert sup.state == "homing"
    np.testing.assert_allclose(sup.sample(2.0)[0], np.zeros(6), atol=1e-12)
    assert np.linalg.norm(p_hold) > 0
    assert [e.kind for e in sup.events] == ["watchdog", "watchdog"]


def test_estop_holds_ignores_setpoints_until_release():
    sup = MotionSupervisor(SafetyConfig(watchdog_hold_s=100, watchdog_home_s=200))
    sup.set_target(np.array([0.02, 0, 0, 0, 0, 0]), 0.0)
    run_supervisor(sup, 0.1)
    sup.engage_estop(0.1)
    frozen = sup.sample(0.1)[0].copy()
    assert not sup.set_target(np.array([-0.02, 0, 0, 0, 0, 0]), 0.2)
    np.testing.assert_array_equal(sup.sample(1.0)[0], frozen)
    assert sup.release(1.0)
    assert sup.state == "running"
    np.testing.assert_array_equal(sup.sample(1.1)[0], frozen)  # no jump to the old target
    assert sup.set_target(np.array([-0.01, 0, 0, 0, 0, 0]), 1.2)


def test_estop_relax_mode_flags_relax():
    sup = MotionSupervisor(SafetyConfig(estop_mode="relax"))
    sup.engage_estop(0.0)
    assert sup.relaxed
    sup.release(0.1)
    assert not sup.relaxed


def test_trajectory_is_entered_through_a_smooth_approach():
    sup = MotionSupervisor(SafetyConfig())

    def circle(t):
        p = np.array([0.01 * np.cos(t), 0.01 * np.sin(t), 0, 0, 0, 0])
        v = np.array([-0.01 * np.sin(t), 0.01 * np.cos(t), 0, 0, 0, 0])
        return p, v, -p

    sup.start_trajectory(circle, 0.0)
    trace = run_supervisor(sup, 3.0)
    ps = np.array([p for _, p, _, _ in trace])
    assert np.allclose(ps[0], 0)
    assert np.all(np.abs(np.diff(ps, axis=0)) < 1e-3)
    t_last = trace[-1][0]
    np.testing.assert_allclose(ps[-1], circle(t_last - sup._trajectory_t0)[0], atol=1e-12)
