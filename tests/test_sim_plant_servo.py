"""sim_plant on the rotary preset: RC servos, arms and rods."""

from dataclasses import replace

import numpy as np
import pytest
from test_sim_plant import joint_space_acceleration

from sim_plant import Payload, Plant, PlantEnvelopeError, probe_contact_wrench
from stewart_rt.core import kinematics as kin
from stewart_rt.core.pwm import PulseMapper

G = 9.81
RAISED = np.array([0.0, 0.0, 0.01, 0.0, 0.0, 0.0])
LOWERED = np.array([0.0, 0.0, -0.015, 0.0, 0.0, 0.0])
TILTED = np.array([0.005, -0.004, 0.003, 0.08, -0.06, 0.1])


@pytest.fixture(scope="module")
def mapper(rotary):
    return PulseMapper(rotary, kin.home_servo_angles(rotary), resolution_us=0.0)


def pulses_for(mapper, platform, pose):
    return mapper.to_pulses(kin.servo_angles(platform, pose).angles_rad).pulse_widths_us


def holding_torques(platform, pose, mass_kg):
    """Servo torques by the principle of J⁻ᵀ·G, with the servo Jacobian (differentiated eq. 2.43)."""
    Js = kin.servo_jacobian(platform, pose)
    return np.linalg.solve(Js.T, np.array([0.0, 0.0, mass_kg * G, 0.0, 0.0, 0.0]))


def run(plant, seconds, dt=1e-3):
    rates = []
    for _ in range(round(seconds / dt)):
        plant.step(dt)
        rates.append(plant.state().actuator_velocities)
    return np.array(rates)


# ---------------------------------------------------------------------------- statics and energy


@pytest.mark.parametrize("pose", [np.zeros(6), TILTED], ids=["home", "tilted"])
def test_shaft_torques_from_the_servo_jacobian_hold_the_platform_still(rotary, pose):
    plant = Plant(rotary)
    plant.reset(pose)
    plant.apply(efforts=holding_torques(rotary, pose, rotary.mass.mass_kg))
    run(plant, 0.5)
    np.testing.assert_allclose(plant.state().pose, pose, atol=1e-10)


@pytest.mark.parametrize("pose", [np.zeros(6), TILTED], ids=["home", "tilted"])
def test_servo_targets_that_give_the_holding_torque_hold_the_platform_still(rotary, pose):
    # A servo at rest gives k·(target − α − deadband); so target = α + τ/k + deadband, sent as pulses.
    plant = Plant(rotary)
    plant.reset(pose)
    tau = holding_torques(rotary, pose, rotary.mass.mass_kg)
    deadband = 0.5 * rotary.servo.deadband_us / np.array([c.rate_us_per_rad for c in rotary.calibration])
    target = kin.servo_angles(rotary, pose).angles_rad + tau / rotary.servo.stiffness_nm_per_rad + deadband
    true_map = PulseMapper(rotary, kin.home_servo_angles(rotary), resolution_us=0.0)
    plant.apply(pulse_widths_us=true_map.to_pulses(target).pulse_widths_us)
    run(plant, 0.5)
    np.testing.assert_allclose(plant.state().pose, pose, atol=1e-10)
    np.testing.assert_allclose(plant.state().efforts, tau, rtol=1e-8)


def test_energy_is_conserved_over_10_s_with_limp_servos_and_no_gravity(rotary):
    # Tolerance: 1e-9 relative drift over 10 s at the default 0.25 ms sub-step; arm inertia included.
    plant = Plant(rotary, gravity_m_s2=0.0)
    plant.reset(np.zeros(6), pose_rate=np.array([0.001, -0.001, 0.0005, 0.005, -0.005, 0.01]))
    plant.relax()
    e0 = plant.energy()
    run(plant, 10.0)
    assert plant.state().pose[5] > 0.09
    assert abs(plant.energy() - e0) <= 1e-9 * e0


@pytest.mark.parametrize("step_s", [1.0e-3, 1.17e-3, 1.3e-3, 5e-3, 20e-3])
def test_a_limp_collapse_stops_at_the_servo_singularity_whatever_the_step(rotary, step_s):
    # With a band of 1e-3 a 1.17 ms step carried the arms through the toggle position unseen: they
    # spun at 925 rad/s and the platform came to rest 21 mm above home (docs/sim_plant.md, "Envelope").
    plant = Plant(rotary, physics_dt=5e-4)
    plant.reset(np.zeros(6))
    plant.relax()
    e0, most, fastest = plant.energy(), -np.inf, 0.0
    with pytest.raises(PlantEnvelopeError, match="singularity"):
        for _ in range(int(1.0 / step_s)):  # bounded: it falls in about 0.12 s
            plant.step(step_s)
            most = max(most, plant.energy())
            fastest = max(fastest, float(np.max(np.abs(plant.state().actuator_velocities))))
    assert most <= e0 + 1e-6  # limp and undamped: it may trade height for speed, never gain energy
    assert fastest < 60.0 and -0.047 < plant.state().pose[2] < -0.035


def test_servo_accelerations_match_the_joint_space_model_with_arm_inertia(rotary):
    rng = np.random.default_rng(5)
    plant = Plant(rotary)
    arm = rotary.servo.arm_inertia_kgm2
    for _ in range(25):
        pose = rng.uniform(-1, 1, 6) * np.array([0.01, 0.01, 0.01, 0.15, 0.15, 0.15])
        pose_rate = rng.uniform(-1, 1, 6) * np.array([0.05, 0.05, 0.05, 1.0, 1.0, 1.0])
        tau = holding_torques(rotary, pose, rotary.mass.mass_kg) + rng.normal(0, 0.02, 6)
        plant.reset(pose, pose_rate=pose_rate)
        plant.apply(efforts=tau)
        _, q_ddot = plant.accelerations()
        expected = joint_space_acceleration(
            rotary, pose, pose_rate, tau, rotary.mass.mass_kg, rotary.mass.inertia_matrix, arm_inertia=arm
        )
        np.testing.assert_allclose(q_ddot, expected, rtol=1e-8, atol=1e-8 * np.max(np.abs(expected)))


# ---------------------------------------------------------------------------- the RC servo


def test_a_pulse_step_settles_at_the_target_angle_without_load(rotary, mapper):
    plant = Plant(rotary, gravity_m_s2=0.0)
    plant.reset(np.zeros(6))
    plant.apply(pulse_widths_us=pulses_for(mapper, rotary, RAISED))
    run(plant, 0.4)
    deadband = 0.5 * rotary.servo.deadband_us / rotary.calibration[0].rate_us_per_rad
    target = kin.servo_angles(rotary, RAISED).angles_rad
    assert np.max(np.abs(plant.state().actuator_positions - target)) <= deadband + 1e-9
    assert np.max(np.abs(plant.state().actuator_velocities)) < 1e-6


def test_a_pulse_step_under_gravity_settles_short_of_the_target_by_tau_over_k(rotary, mapper):
    plant = Plant(rotary, payload=Payload(3.0))
    plant.reset(np.zeros(6))
    plant.apply(pulse_widths_us=pulses_for(mapper, rotary, RAISED))
    run(plant, 1.5)  # the yaw mode (servos 2, 4, 6 sag more than 1, 3, 5) is the slowest to settle
    s = plant.state()
    target = kin.servo_angles(rotary, RAISED).angles_rad
    deadband = 0.5 * rotary.servo.deadband_us / rotary.calibration[0].rate_us_per_rad
    expected_sag = s.efforts / rotary.servo.stiffness_nm_per_rad + np.sign(s.efforts) * deadband
    np.testing.assert_allclose(target - s.actuator_positions, expected_sag, rtol=1e-6)
    np.testing.assert_allclose(s.efforts, plant.static_efforts(), rtol=1e-6)  # the servos carry the weight
    assert np.max(expected_sag) > 0.02


def test_the_torque_speed_line_limits_the_speed_under_load(rotary, mapper):
    servo = rotary.servo
    peaks = {}
    for mass in (0.0, 3.0):
        plant = Plant(rotary, payload=Payload(mass))
        plant.reset(LOWERED)
        plant.apply(pulse_widths_us=pulses_for(mapper, rotary, RAISED))
        rates = run(plant, 0.3)
        peaks[mass] = np.max(np.abs(rates[:, 1]))  # leg 2 carries the largest share of the weight
        if mass:
            hold = plant.static_efforts(0.5 * (LOWERED + RAISED))[1]
            line = servo.no_load_speed_rad_s * (1.0 - hold / servo.stall_torque_nm)
            assert peaks[mass] == pytest.approx(line, rel=0.05)
    assert peaks[0.0] <= servo.no_load_speed_rad_s
    assert peaks[0.0] > 0.9 * servo.no_load_speed_rad_s
    assert peaks[3.0] < 0.75 * peaks[0.0]


def test_a_target_held_past_stall_torque_sags_under_a_heavy_payload(rotary, mapper):
    heavy = Payload(12.0)
    plant = Plant(rotary, payload=heavy)
    plant.reset(RAISED)
    assert np.max(np.abs(plant.static_efforts())) > rotary.servo.stall_torque_nm  # more than the servos can give
    plant.apply(pulse_widths_us=pulses_for(mapper, rotary, RAISED))
    run(plant, 0.2)
    s = plant.state()
    assert s.pose[2] < RAISED[2] - 0.02
    assert np.max(np.abs(s.efforts)) == pytest.approx(rotary.servo.stall_torque_nm)


def test_a_new_pulse_takes_effect_at_the_next_pulse_frame(rotary, mapper):
    plant = Plant(rotary)  # 3 ms frames, the first at t = 0
    plant.reset(np.zeros(6))
    hold = plant.state().efforts
    plant.step(1e-3)
    plant.apply(pulse_widths_us=pulses_for(mapper, rotary, RAISED))
    efforts = []
    for _ in range(3):
        plant.step(1e-3)
        efforts.append(plant.state().efforts)
    np.testing.assert_allclose(efforts[0], hold, atol=1e-9)  # t = 2 ms: the old target
    np.testing.assert_allclose(efforts[1], hold, atol=1e-9)  # t = 3 ms: the frame starts now
    assert np.max(np.abs(efforts[2] - hold)) > 0.2  # t = 4 ms: driving towards the new target


def test_the_servos_own_calibration_decides_the_angle(rotary, mapper):
    true_cal = list(rotary.calibration)
    true_cal[0] = replace(true_cal[0], pw0_us=true_cal[0].pw0_us + 20.0)  # horn one spline off on servo 1
    plant = Plant(rotary, gravity_m_s2=0.0, servo_calibration=true_cal)
    plant.reset(np.zeros(6))
    plant.apply(pulse_widths_us=mapper.home_pulses())
    run(plant, 0.3)
    home = kin.home_servo_angles(rotary)
    deadband = 0.5 * rotary.servo.deadband_us / rotary.calibration[0].rate_us_per_rad
    offset = -true_cal[0].direction * 20.0 / true_cal[0].rate_us_per_rad
    assert plant.state().actuator_positions[0] - home[0] == pytest.approx(offset, abs=deadband + 1e-9)
    np.testing.assert_allclose(plant.state().actuator_positions[1:], home[1:], atol=0.01)


def test_per_servo_stiffness_scales_the_sag(rotary, mapper):
    soft = replace(rotary.servo, stiffness_nm_per_rad=0.9 * rotary.servo.stiffness_nm_per_rad)
    stiff = replace(rotary.servo, stiffness_nm_per_rad=1.1 * rotary.servo.stiffness_nm_per_rad)
    plant = Plant(rotary, payload=Payload(2.0), servo_model=[stiff, soft] * 3)
    plant.reset(np.zeros(6))
    tau = plant.static_efforts()
    np.testing.assert_allclose(
        plant._targets - plant.state().actuator_positions,
        tau / np.array([1.1, 0.9] * 3) / rotary.servo.stiffness_nm_per_rad
        + np.sign(tau) * plant.model.servo_deadband_rad,
    )


def test_probe_contact_pushes_the_platform_down_against_its_servos(rotary):
    free = Plant(rotary)
    pushed = Plant(rotary, external_wrench=probe_contact_wrench)
    for plant in (free, pushed):
        plant.reset(np.zeros(6))
        run(plant, 0.2)
    assert pushed.state().pose[2] < free.state().pose[2] - 1e-4
    np.testing.assert_allclose(free.state().pose, 0.0, atol=1e-12)


def test_compiled_engine_agrees_with_the_numpy_reference_through_servo_frames(rotary, mapper):
    runs = []
    for engine in ("numba", "numpy"):
        plant = Plant(
            rotary,
            engine=engine,
            payload=Payload(1.0, offset_m=(0.01, 0.0, 0.03)),
            external_wrench=probe_contact_wrench,
        )
        plant.reset(np.zeros(6))
        positions = []
        for k in range(60):
            pose = np.array([0.0, 0.0, 0.01 * np.sin(0.1 * k), 0.05 * np.sin(0.07 * k), 0.0, 0.0])
            plant.apply(pulse_widths_us=pulses_for(mapper, rotary, pose))
            plant.step(1e-3)
            positions.append(plant.state().actuator_positions)
        runs.append(np.array(positions))
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-11)


# ---------------------------------------------------------------------------- envelope


def test_a_rod_that_cannot_close_is_refused_cleanly(rotary):
    with pytest.raises(PlantEnvelopeError, match=r"rod cannot close on leg\(s\)"):
        Plant(rotary).reset(np.array([0.0, 0.0, 0.06, 0.0, 0.0, 0.0]))
    plant = Plant(rotary, payload=Payload(25.0))
    plant.reset(RAISED)
    with pytest.raises(PlantEnvelopeError, match=r"rod cannot close|singularity"):
        run(plant, 0.5)
    assert np.all(np.isfinite(plant.state().pose))


def test_pulse_commands_are_checked(rotary):
    plant = Plant(rotary)
    with pytest.raises(ValueError, match="pulse_widths_us: expected 6"):
        plant.apply(pulse_widths_us=[1500.0] * 5)
    with pytest.raises(ValueError, match="servo_model"):
        Plant(rotary, servo_model=[rotary.servo] * 2)
