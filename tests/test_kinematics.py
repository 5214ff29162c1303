"""Kinematics: eq. 2.18, 2.43, 2.48, 2.50, 2.55–2.58 and forward kinematics."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stewart_rt.config.loader import load_preset
from stewart_rt.core import kinematics as kin
from stewart_rt.core.reachability import check_pose

small = st.floats(-1.0, 1.0)
pose_unit = st.tuples(small, small, small, small, small, small).map(np.array)


def rotary_pose(u):
    """Scale a unit-cube sample into the rotary preset's working range."""
    return u * np.array([0.02, 0.02, 0.015, 0.2, 0.2, 0.3])


def thesis_pose(u):
    return u * np.array([0.2, 0.2, 0.2, 0.2, 0.2, 0.3])


def test_home_values_match_spec(rotary):
    assert rotary.home_height_m == pytest.approx(0.153286, abs=1e-6)
    angles = kin.home_servo_angles(rotary)
    np.testing.assert_allclose(angles[[0, 2, 4]], 0.373181, atol=1e-6)
    np.testing.assert_allclose(angles[[1, 3, 5]], 0.187018, atol=1e-6)
    np.testing.assert_allclose(kin.leg_lengths(rotary, np.zeros(6)), 0.154276, atol=1e-6)


def test_home_pose_gives_home_pulses(rotary):
    rep = check_pose(rotary, np.zeros(6))
    assert rep.reachable
    np.testing.assert_allclose(rep.servo_angles_rad, kin.home_servo_angles(rotary), atol=1e-12)
    np.testing.assert_allclose(rep.pulse_widths_us, [c.pw0_us for c in rotary.calibration])


def test_thesis_home_is_at_1p5_m(thesis):
    P = kin.platform_points(thesis, np.zeros(6))
    np.testing.assert_allclose(P[:, 2], 1.5)


def test_rotation_is_z_y_x_fixed_axes():
    r, p, y = 0.1, -0.2, 0.3

    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    np.testing.assert_allclose(kin.rotation_matrix(r, p, y), rz(y) @ ry(p) @ rx(r), atol=1e-15)


def test_euler_rate_matrix_maps_rates_to_angular_velocity():
    th = np.array([0.2, -0.3, 0.4])
    dth = np.array([0.5, -0.1, 0.7])
    h = 1e-6
    R = kin.rotation_matrix(*th)
    Rd = (kin.rotation_matrix(*(th + h * dth)) - kin.rotation_matrix(*(th - h * dth))) / (2 * h)
    W = Rd @ R.T  # [ω]×
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(kin.euler_rate_matrix(*th) @ dth, omega, atol=1e-8)


@settings(max_examples=40, deadline=None)
@given(pose_unit, st.tuples(small, small, small, small, small, small).map(np.array))
def test_leg_jacobian_and_derivative_equal_finite_differences(thesis, u, du):
    pose = thesis_pose(u)
    pose_rate = du * 0.3
    twist = kin.pose_rate_to_twist(pose, pose_rate)
    h = 1e-6
    fd = (kin.leg_lengths(thesis, pose + h * pose_rate) - kin.leg_lengths(thesis, pose - h * pose_rate)) / (2 * h)
    np.testing.assert_allclose(kin.leg_jacobian(thesis, pose) @ twist, fd, atol=1e-7)
    Jd_fd = (kin.leg_jacobian(thesis, pose + h * pose_rate) - kin.leg_jacobian(thesis, pose - h * pose_rate)) / (2 * h)
    np.testing.assert_allclose(kin.leg_jacobian_dot(thesis, pose, twist), Jd_fd, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(pose_unit, st.tuples(small, small, small, small, small, small).map(np.array))
def test_servo_jacobian_and_derivative_equal_finite_differences(rotary, u, du):
    pose = rotary_pose(u)
    assume(kin.servo_angles(rotary, pose).reachable.all())
    pose_rate = du * np.array([0.05, 0.05, 0.05, 0.5, 0.5, 0.5])
    twist = kin.pose_rate_to_twist(pose, pose_rate)
    h = 1e-7

    def ang(x):
        return kin.servo_angles(rotary, x).angles_rad

    fd = (ang(pose + h * pose_rate) - ang(pose - h * pose_rate)) / (2 * h)
    np.testing.assert_allclose(kin.servo_jacobian(rotary, pose) @ twist, fd, rtol=1e-5, atol=1e-7)
    Jd_fd = (kin.servo_jacobian(rotary, pose + h * pose_rate) - kin.servo_jacobian(rotary, pose - h * pose_rate)) / (
        2 * h
    )
    np.testing.assert_allclose(kin.servo_jacobian_dot(rotary, pose, twist), Jd_fd, rtol=1e-4, atol=1e-5)


@settings(max_examples=60, deadline=None)
@given(pose_unit)
def test_arm_tip_lies_at_rod_length_from_platform_joint(rotary, u):
    pose = rotary_pose(u)
    sol = kin.servo_angles(rotary, pose)
    assume(sol.reachable.all())
    A = kin.arm_tips(rotary, sol.angles_rad)
    P = kin.platform_points(rotary, pose)
    np.testing.assert_allclose(np.linalg.norm(P - A, axis=1), rotary.rod_length_m, atol=1e-12)
    # and the arm itself has length r_m
    np.testing.assert_allclose(np.linalg.norm(A - rotary.base_anchors, axis=1), rotary.arm_length_m, atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(pose_unit)
def test_forward_kinematics_inverts_leg_lengths(thesis, u):
    pose = thesis_pose(u)
    fk = kin.forward_from_leg_lengths(thesis, kin.leg_lengths(thesis, pose), seed=pose * 0.8)
    assert fk.converged, fk.message
    np.testing.assert_allclose(fk.pose, pose, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(pose_unit)
def test_forward_kinematics_inverts_servo_angles(rotary, u):
    pose = rotary_pose(u)
    assume(kin.servo_angles(rotary, pose).reachable.all())
    fk = kin.forward_from_servo_angles(rotary, kin.servo_angles(rotary, pose).angles_rad, seed=np.zeros(6))
    assert fk.converged, fk.message
    np.testing.assert_allclose(fk.pose, pose, atol=1e-9)


def test_forward_kinematics_reports_failure_on_impossible_lengths(thesis):
    fk = kin.forward_from_leg_lengths(thesis, np.array([1.5, 1.5, 1.5, 1.5, 1.5, 5.0]), max_iter=20)
    assert not fk.converged
    assert fk.message
    assert np.all(np.isfinite(fk.pose))


def test_unreachable_legs_are_reported_by_number_without_nan_pulses(rotary):
    rep = check_pose(rotary, np.array([0.0, 0.0, 0.2, 0, 0, 0]))
    assert not rep.reachable
    assert rep.unreachable_legs == [1, 2, 3, 4, 5, 6]
    assert np.all(np.isfinite(rep.pulse_widths_us))
    # a sideways shift strains only some legs
    rep = check_pose(rotary, np.array([0.1, 0.0, 0.0, 0, 0, 0]))
    assert not rep.reachable
    assert 0 < len(rep.unreachable_legs) < 6
    sol = kin.servo_angles(rotary, np.array([0.1, 0.0, 0.0, 0, 0, 0]))
    assert set(sol.unreachable_legs) <= set(rep.unreachable_legs)
    assert np.all(np.isfinite(rep.pulse_widths_us))


def test_near_singular_pose_is_refused(rotary):
    rep = check_pose(rotary, np.zeros(6), condition_number_max=5.0)
    assert not rep.reachable
    assert "condition number" in rep.reasons[0]


def test_condition_number_is_scale_free(thesis):
    J = kin.leg_jacobian(thesis, np.zeros(6))
    assert kin.condition_number(thesis, J) == pytest.approx(np.linalg.cond(J @ np.diag([1, 1, 1, 2, 2, 2])))


@pytest.mark.parametrize("bad", [[0, 0, 0, 0, 0], [0, 0, float("nan"), 0, 0, 0], [0, 0, 0, float("inf"), 0, 0]])
def test_bad_pose_is_a_clear_error(bad):
    with pytest.raises(kin.PoseError, match="pose"):
        kin.as_pose(bad)


@settings(max_examples=80, deadline=None)
@given(pose_unit)
def test_compiled_reachability_agrees_with_check_pose(rotary, thesis, u):
    from stewart_rt.core.reachability import ReachabilityChecker

    for platform, pose in ((rotary, u * np.array([0.1, 0.1, 0.06, 0.8, 0.8, 1.0])), (thesis, u * 0.8)):
        fast = ReachabilityChecker(platform, None, 30.0)
        reasons = check_pose(platform, pose, condition_number_max=30.0).reasons
        assert fast.reasons(pose) == reasons
        unbounded = np.full(6, np.inf)
        assert fast.verdict(pose, -unbounded, unbounded).accepted == (not reasons)  # the one-call accept path
        below = fast.verdict(pose, -unbounded, pose - 1e-9)  # every axis over an envelope bound
        assert not below.accepted and below.outside_axes == 0b111111
        assert fast.reasons_of(below) == reasons  # the envelope does not change the reachability


@pytest.mark.parametrize("preset", ["rotary", "thesis"])
def test_the_compiled_condition_number_is_numpys_svd_ratio_and_inf_when_undefined(preset):
    """kinematics.condition_number (eigenvalues of (JS)ᵀ(JS), compiled) against σ_max/σ_min from
    numpy's SVD of the same scaled Jacobian, over random poses; inf for a singular or NaN one."""
    platform = load_preset(preset)
    rng = np.random.default_rng(1)
    for _ in range(100):
        pose = rng.uniform(-1, 1, 6) * np.array([0.02, 0.02, 0.02, 0.2, 0.2, 0.3])
        J = kin.leg_jacobian(platform, pose)
        scaled = J.copy()
        scaled[:, 3:] /= platform.characteristic_length_m
        s = np.linalg.svd(scaled, compute_uv=False)
        assert kin.condition_number(platform, J) == pytest.approx(s[0] / s[-1], rel=1e-12)
    J = kin.leg_jacobian(platform, np.zeros(6))
    singular = J.copy()
    singular[:, 5] = singular[:, 4]
    assert kin.condition_number(platform, singular) > 1e12
    J[2, 3] = np.nan
    assert kin.condition_number(platform, J) == np.inf


@pytest.mark.parametrize("preset, error", [("rotary", 1.5e-3), ("thesis", 1e-5)])
def test_pose_error_bound_is_the_worst_corner_forward_kinematics_finds(preset, error):
    platform = load_preset(preset)
    pose = np.array([0.004, -0.003, 0.005, 0.02, -0.03, 0.05]) * (1 if preset == "rotary" else 10)
    bound = kin.pose_error_bound(platform, pose, error, tip_offset_m=np.array([0.0, 0.0, 0.08]))
    q0 = kin.actuator_positions(platform, pose)
    forward = kin.forward_from_servo_angles if platform.is_rotary else kin.forward_from_leg_lengths
    R0 = kin.rotation_matrix(*pose[3:])
    worst_t = worst_r = 0.0
    rng = np.random.default_rng(0)
    patterns = [np.array([1.0 if (k >> i) & 1 else -1.0 for i in range(6)]) for k in range(64)]
    for signs in patterns + list(rng.uniform(-1, 1, (50, 6))):
        fk = forward(platform, q0 + error * signs, seed=pose)
        assert fk.converged
        dR = kin.rotation_matrix(*fk.pose[3:]) @ R0.T
        tilt = np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))
        worst_t = max(worst_t, np.linalg.norm(fk.pose[:3] - pose[:3]))
        worst_r = max(worst_r, tilt)
    # first order in the error: the corners of forward kinematics give the bound to 1 %
    assert worst_t == pytest.approx(bound.translation_m, rel=0.01)
    assert worst_r == pytest.approx(bound.rotation_rad, rel=0.01)
    signs = np.array(bound.rotation_pattern, dtype=float)
    fk = forward(platform, q0 + error * signs, seed=pose)
    dR = kin.rotation_matrix(*fk.pose[3:]) @ R0.T
    assert np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)) == pytest.approx(bound.rotation_rad, rel=0.01)


def test_pose_error_bound_refuses_a_negative_error_and_scales_with_it(rotary):
    with pytest.raises(ValueError, match="actuator_error"):
        kin.pose_error_bound(rotary, np.zeros(6), -1e-3)
    small = kin.pose_error_bound(rotary, np.zeros(6), 1e-3)
    large = kin.pose_error_bound(rotary, np.zeros(6), 2e-3)
    assert large.rotation_rad == pytest.approx(2 * small.rotation_rad)
    assert large.rotation_rms_rad == pytest.approx(2 * small.rotation_rms_rad)
    assert small.rotation_rms_rad < small.rotation_rad
