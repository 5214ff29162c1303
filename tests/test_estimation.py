"""The per-tick pose estimator agrees with forward kinematics and follows motion."""

import numpy as np
import pytest

from stewart_rt.core import kinematics as kin
from stewart_rt.core.estimation import PoseEstimator


def test_converges_from_home_to_a_static_pose(rotary):
    target = np.array([0.006, -0.004, 0.003, 0.05, -0.03, 0.08])
    q = kin.servo_angles(rotary, target).angles_rad
    est = PoseEstimator(rotary)
    for _ in range(5):
        est.update(q)
    np.testing.assert_allclose(est.pose, target, atol=1e-10)
    assert est.valid
    fk = kin.forward_from_servo_angles(rotary, q)
    np.testing.assert_allclose(est.pose, fk.pose, atol=1e-10)


def test_tracks_a_moving_pose_one_update_per_tick(thesis):
    est = PoseEstimator(thesis)
    err = []
    for k in range(1000):
        t = k * 1e-3
        x = np.array([0.1 * np.sin(t), 0.05 * np.cos(2 * t) - 0.05, 0.02 * t, 0.1 * np.sin(3 * t), 0, 0.05 * t])
        est.update(kin.leg_lengths(thesis, x))
        err.append(np.max(np.abs(est.pose - x)))
    assert max(err[10:]) < 1e-9


def test_unreachable_measurement_does_not_corrupt_the_estimate(rotary):
    est = PoseEstimator(rotary)
    est.update(np.full(6, np.nan))
    assert not est.valid and np.all(np.isfinite(est.pose))


def _moving_pose(t):
    """A 0.5 Hz sway, fast enough that 10 ms of tracker latency matters (≈ 6 mm/s, 0.19 rad/s)."""
    w = 2 * np.pi * 0.5
    return np.array([0.002 * np.sin(w * t), 0.0, 0.003, 0.0, 0.06 * np.sin(w * t), 0.0])


def _fuse(rotary, stamp_of, latency_s=0.01, seconds=4.0, rate_hz=500.0, tracker_hz=120.0):
    """Readings off by a constant offset; tracker poses of the truth ``latency_s`` late. Returns the
    worst |q̂ − q| over the last second, and the fusion."""
    from stewart_rt.core.estimation import TrackerFusion

    offset = np.array([4e-3, -5e-3, 3e-3, -2e-3, 6e-3, -4e-3])
    fusion = TrackerFusion(rotary, 0.5, history_s=0.25, capacity=200)
    pending, worst, next_frame = [], 0.0, 0.0
    for k in range(int(seconds * rate_hz)):
        t = k / rate_hz
        if t >= next_frame:  # the tracker sees the platform now; its pose arrives latency_s later
            pending.append((t + latency_s, t, _moving_pose(t)))
            next_frame += 1 / tracker_hz
        arrived = [p for p in pending if p[0] <= t]
        pending = [p for p in pending if p[0] > t]
        q_true = kin.actuator_positions(rotary, _moving_pose(t))
        if arrived:
            arrival, seen, pose = arrived[-1]
            q_hat = fusion.update(q_true + offset, t, pose, stamp_of(arrival, seen))
        else:
            q_hat = fusion.update(q_true + offset, t)
        if t > seconds - 1.0:
            worst = max(worst, float(np.max(np.abs(q_hat - q_true))))
    return worst, fusion


def test_tracker_fusion_removes_a_calibration_offset_while_the_platform_moves(rotary):
    worst, fusion = _fuse(rotary, stamp_of=lambda arrival, seen: seen)
    assert worst < 2e-5  # of a 6 mrad offset, e^-6 left of it and no lag
    assert fusion.poses_refused == 0 and fusion.poses_used > 300
    # stamped on arrival instead, each pose is compared with readings 10 ms too new: the sway leaks in
    lagged, _ = _fuse(rotary, stamp_of=lambda arrival, seen: arrival)
    assert lagged > 20 * worst


def test_tracker_fusion_refuses_poses_it_cannot_use_and_skips_one_it_has_used(rotary):
    from stewart_rt.core.estimation import TrackerFusion

    fusion = TrackerFusion(rotary, 0.5, history_s=0.1, capacity=100)
    q0 = kin.home_servo_angles(rotary)
    for k in range(50):
        fusion.update(q0, k * 0.002)
    home = np.zeros(6)
    assert not fusion.add_tracker_pose(np.full(6, np.nan), 0.09)  # non-finite
    assert not fusion.add_tracker_pose(np.array([0, 0, 0.5, 0, 0, 0]), 0.09)  # unreachable
    assert not fusion.add_tracker_pose(home, -0.2)  # older than the history
    assert fusion.poses_refused == 3 and np.all(fusion.correction == 0)
    assert fusion.add_tracker_pose(home, 0.09)
    fusion.update(q0, 0.1, home, 0.09)  # the same pose on the next tick: skipped, not refused
    assert fusion.poses_used == 1 and fusion.poses_refused == 3
    bad = np.array([0, 0, 0.5, 0, 0, 0])
    for k in range(3):  # an unusable pose offered tick after tick counts once
        fusion.update(q0, 0.102 + 0.002 * k, bad, 0.095)
    assert fusion.poses_refused == 4
    assert not fusion.add_tracker_pose(home, 0.05)  # older than the last one used
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="correction_time_s"):
            TrackerFusion(rotary, bad)


def test_one_pose_after_a_tracker_outage_moves_the_correction_a_bounded_share(rotary):
    from stewart_rt.core.estimation import MAX_POSE_GAP_S, TrackerFusion

    fusion = TrackerFusion(rotary, 0.5, history_s=0.1, capacity=200)
    q0 = kin.home_servo_angles(rotary)
    for k in range(100):
        fusion.update(q0 + 0.01, k * 0.002)  # readings 10 mrad high on every servo, for 0.2 s
    assert fusion.add_tracker_pose(np.zeros(6), 0.198)  # the first pose: 0.2 s of readings, weighed as 0.1
    share = 1 - np.exp(-MAX_POSE_GAP_S / 0.5)
    np.testing.assert_allclose(fusion.correction, -0.01 * share, rtol=0.05)
    for k in range(100, 5100):  # ten seconds later, with no pose in between
        fusion.update(q0 + 0.01, k * 0.002)
    before = fusion.correction.copy()
    assert fusion.add_tracker_pose(np.zeros(6), 10.098)
    np.testing.assert_allclose(fusion.correction - before, (-0.01 - before) * share, rtol=1e-6)
