"""The compiled tick kernel agrees with the readable numpy reference."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stewart_rt.core import kinematics as kin
from stewart_rt.core.kernels import TickKinematics
from stewart_rt.core.pwm import PulseMapper

u = st.floats(-1.0, 1.0)


@settings(max_examples=80, deadline=None)
@given(st.tuples(u, u, u, u, u, u).map(np.array))
def test_kernel_matches_reference(rotary, x):
    pose = x * np.array([0.06, 0.06, 0.05, 0.5, 0.5, 0.6])  # includes unreachable poses
    mapper = PulseMapper(rotary, kin.home_servo_angles(rotary))
    tick = TickKinematics(rotary, mapper)
    r = tick(pose)
    np.testing.assert_allclose(r.leg_lengths_m, kin.leg_lengths(rotary, pose), atol=1e-14)
    np.testing.assert_allclose(r.leg_jacobian, kin.leg_jacobian(rotary, pose), atol=1e-13)
    sol = kin.servo_angles(rotary, pose)
    np.testing.assert_array_equal(r.reachable, sol.reachable)
    np.testing.assert_allclose(r.servo_angles_rad, sol.angles_rad, atol=1e-13, equal_nan=True)
    ref = mapper.to_pulses(sol.angles_rad)
    np.testing.assert_allclose(r.pulse_widths_us, ref.pulse_widths_us, atol=1e-9)
    np.testing.assert_array_equal(r.clamped, ref.clamped)
    assert r.unreachable_count == int((~sol.reachable).sum())


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6))
def test_compiled_pulses_match_the_mapper(rotary, d):
    from stewart_rt.core.kernels import CompiledPulses

    mapper = PulseMapper(rotary, kin.home_servo_angles(rotary))
    fast = CompiledPulses(mapper)
    angles = kin.home_servo_angles(rotary) + np.array(d)
    angles[0] = np.nan
    pw, clamped = fast(angles)
    ref = mapper.to_pulses(angles)
    np.testing.assert_array_equal(pw, ref.pulse_widths_us)
    np.testing.assert_array_equal(clamped, ref.clamped)


def _away_from_gimbal_lock(q: list[float]) -> bool:
    norm2 = sum(x * x for x in q)
    return norm2 > 1e-6 and abs(2 * (q[1] * q[3] - q[0] * q[2])) < 0.99 * norm2  # |sin pitch| < 0.99


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=4, max_size=4).filter(_away_from_gimbal_lock))
def test_the_compiled_euler_angles_of_a_quaternion_match_the_frames_module(q):
    # The compiled runner records poses with it; frames is the readable reference (pitch away from ±90°).
    from stewart_rt.core.frames import euler_from_matrix, matrix_from_quaternion_wxyz
    from stewart_rt.core.kernels import euler_from_quaternion_wxyz

    expected = euler_from_matrix(matrix_from_quaternion_wxyz(np.array(q)))
    np.testing.assert_allclose(euler_from_quaternion_wxyz(*q), expected, rtol=0, atol=1e-12)
