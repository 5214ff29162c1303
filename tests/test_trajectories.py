"""Trajectories (eq. 4.1, Figs 2.10–2.12, min-jerk) and reference generation (q_d, q̇_d, q̈_d)."""

import math

import numpy as np
import pytest

from stewart_rt.core.dynamics import pose_jacobian_dot
from stewart_rt.core.kinematics import actuator_positions, pose_jacobian
from stewart_rt.core.motion import QuinticMove
from stewart_rt.core.reference import reference_from_pose, unreachable_legs
from stewart_rt.core.safety import SafetyConfig
from stewart_rt.core.tool import ToolFrame, planned_pivot, tip_position
from stewart_rt.core.trajectories import TRAJECTORIES, make_trajectory


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_rates_and_accelerations_are_the_derivatives(name, thesis):
    traj = make_trajectory(name, thesis)
    h = 1e-5
    for t in (0.05, 0.7, 2.3, 6.1):
        _x, xd, xdd = traj.sample(t)
        xp, xdp, _ = traj.sample(t + h)
        xm, xdm, _ = traj.sample(t - h)
        np.testing.assert_allclose((xp - xm) / (2 * h), xd, atol=1e-7)
        np.testing.assert_allclose((xdp - xdm) / (2 * h), xdd, atol=1e-5)


def test_thesis_trajectory_reads_eq_4_1_as_spec(thesis):
    traj = make_trajectory("thesis-4.1", thesis)
    x0, _, _ = traj.sample(0.0)
    np.testing.assert_allclose(x0, 0.0, atol=1e-15)  # starts at home
    ts = np.linspace(5.0, 15.0, 4001)
    poses = np.array([traj.sample(t)[0] for t in ts])
    assert np.hypot(poses[:, 0], poses[:, 1]).max() == pytest.approx(0.5, abs=1e-4)  # circle radius
    assert np.abs(poses[:, 2]).max() < 0.02  # heave about home, not about 3 m
    assert np.abs(poses[:, 4]).max() == pytest.approx(0.5, abs=1e-3)  # pitch amplitude, rad
    assert np.abs(poses[:, 5]).max() == pytest.approx(math.radians(0.3), rel=1e-2)  # yaw, 0.3°
    np.testing.assert_array_equal(poses[:, 3], 0.0)


def test_fig_2_12_is_reachable_on_the_rotary_preset(rotary):
    traj = make_trajectory("fig-2.12", rotary)
    for t in np.linspace(0, 20, 81):
        assert reference_from_pose(rotary, *traj.sample(t)).reachable


def test_min_jerk_starts_and_ends_at_rest():
    a, b = np.zeros(6), np.array([0.01, -0.02, 0.005, 0.1, 0.0, -0.2])
    mj = QuinticMove.rest_to_rest(a, b, 2.0, t0=1.0)
    for t, want in ((0.0, a), (1.0, a), (3.0, b), (9.0, b)):
        x, xd, _xdd = mj.sample(t)
        np.testing.assert_allclose(x, want, atol=1e-15)
        np.testing.assert_allclose(xd, 0.0, atol=1e-15)
    np.testing.assert_allclose(mj.sample(2.0)[0], 0.5 * (a + b))
    with pytest.raises(ValueError, match="duration_s"):
        QuinticMove.rest_to_rest(a, b, 0.0)


def test_hold_and_unknown_names(rotary):
    x, xd, xdd = make_trajectory("hold", rotary, pose=[0, 0, 0.01, 0, 0, 0]).sample(3.0)
    assert x[2] == 0.01 and not xd.any() and not xdd.any()
    with pytest.raises(ValueError, match="unknown name 'nope'"):
        make_trajectory("nope", rotary)


@pytest.mark.parametrize("preset,name", [("thesis", "thesis-4.1"), ("rotary", "fig-2.12")])
def test_reference_is_ik_jacobian_and_jdot(preset, name, request):
    platform = request.getfixturevalue(preset)
    x, xd, xdd = make_trajectory(name, platform).sample(0.9)
    ref = reference_from_pose(platform, x, xd, xdd)
    Jx = pose_jacobian(platform, x)
    np.testing.assert_allclose(ref.q, actuator_positions(platform, x), atol=1e-14)
    np.testing.assert_allclose(ref.jacobian, Jx, atol=1e-13)
    np.testing.assert_allclose(ref.qd, Jx @ xd, atol=1e-13)
    np.testing.assert_allclose(ref.qdd, Jx @ xdd + pose_jacobian_dot(platform, x, xd) @ xd, atol=1e-11)


def test_reference_flags_unreachable_legs(rotary):
    ref = reference_from_pose(rotary, np.array([0, 0, 0.2, 0, 0, 0]), np.zeros(6), np.zeros(6))
    assert not ref.reachable
    assert unreachable_legs(ref) == [1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize("name, axis, degrees", [("pivot-roll-10", 3, 10.0), ("pivot-pitch-15", 4, 15.0)])
def test_a_pivot_trajectory_turns_about_the_probe_tip_as_the_daemon_does(rotary, name, axis, degrees):
    traj = make_trajectory(name, rotary)
    home_tip = tip_position(rotary, np.zeros(6), ToolFrame())
    angles = np.zeros(3)
    angles[axis - 3] = math.radians(degrees)
    daemon_pivot, duration = planned_pivot(rotary, np.zeros(6), home_tip, angles, SafetyConfig())
    for t in np.linspace(0.0, 1.0 + duration + 0.5, 60):
        pose = traj.sample(t)[0]
        assert np.linalg.norm(tip_position(rotary, pose, ToolFrame()) - home_tip) < 1e-12  # the tip stays put
        np.testing.assert_allclose(
            pose, daemon_pivot(max(t - 1.0, 0.0))[0], atol=1e-15
        )  # 1 s at home, then the same motion
        assert reference_from_pose(rotary, *traj.sample(t)).reachable
    assert traj.sample(1.0 + duration)[0][axis] == pytest.approx(math.radians(degrees))
    with pytest.raises(ValueError, match="needs the platform"):
        make_trajectory(name)
