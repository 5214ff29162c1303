"""sim_plant on the prismatic (thesis) preset, and the parts shared by both presets."""

import math

import numpy as np
import pytest

from sim_plant import (
    MatchedSinusoid,
    Payload,
    Plant,
    PlantEnvelopeError,
    SensorConfig,
    kernel,
    probe_contact_force_n,
    probe_contact_wrench,
    thesis_leg_disturbance,
)
from sim_plant import model as model_np
from stewart_rt.core import kinematics as kin

G = 9.81
TILTED_POSES = [
    np.zeros(6),
    np.array([0.05, -0.03, 0.1, 0.1, -0.15, 0.2]),
    np.array([-0.1, 0.08, -0.2, -0.2, 0.1, -0.3]),
]


def holding_forces(platform, pose, mass_kg):
    """J⁻ᵀ·G for a body whose centre of mass is at the platform origin (eq. 2.55, docs/errata.md)."""
    J = kin.leg_jacobian(platform, pose)
    return np.linalg.solve(J.T, np.array([0.0, 0.0, mass_kg * G, 0.0, 0.0, 0.0]))


def joint_space_acceleration(platform, pose, pose_rate, tau, mass_kg, inertia_body, arm_inertia=0.0):
    """Reference model of docs/errata.md, written here so the test owns it: A q̈ + H q̇ + B = τ with
    A = J_x⁻ᵀ M J_x⁻¹, H = J_x⁻ᵀ (C − M J_x⁻¹ J̇_x) J_x⁻¹, B = J_x⁻ᵀ G,
    M = diag(m I, Tᵀ I_w T), I_w = R I_b Rᵀ, C Ẋ = [0, Tᵀ(I_w Ṫ Θ̇ + ω × I_w ω)].
    On the rotary preset q are the arm angles, and the arms add I_a to A's diagonal."""
    R = kin.rotation_matrix(*pose[3:6])
    T = kin.euler_rate_matrix(*pose[3:6])
    T_dot = kin.euler_rate_matrix_dot(pose, pose_rate)
    I_w = R @ inertia_body @ R.T
    M = np.zeros((6, 6))
    M[:3, :3] = mass_kg * np.eye(3)
    M[3:, 3:] = T.T @ I_w @ T
    w = T @ pose_rate[3:]
    C = np.zeros((6, 6))
    C[3:, 3:] = T.T @ (I_w @ T_dot + kin.skew(w) @ I_w @ T)
    Gv = np.array([0.0, 0.0, mass_kg * G, 0.0, 0.0, 0.0])
    twist = kin.pose_rate_to_twist(pose, pose_rate)
    J = kin.actuator_jacobian(platform, pose)
    J_dot = kin.actuator_jacobian_dot(platform, pose, twist)
    Jx = kin.pose_jacobian(platform, pose)
    Jx_dot = J_dot.copy()
    Jx_dot[:, 3:] = J_dot[:, 3:] @ T + J[:, 3:] @ T_dot
    Jx_inv = np.linalg.inv(Jx)
    A = Jx_inv.T @ M @ Jx_inv + arm_inertia * np.eye(6)
    H = Jx_inv.T @ (C - M @ Jx_inv @ Jx_dot) @ Jx_inv
    B = Jx_inv.T @ Gv
    q_dot = Jx @ pose_rate
    return np.linalg.solve(A, tau - H @ q_dot - B)


# ---------------------------------------------------------------------------- statics and energy


@pytest.mark.parametrize("pose", TILTED_POSES, ids=["home", "tilted", "tilted-other-way"])
def test_leg_forces_from_the_jacobian_hold_the_platform_still(thesis, pose):
    plant = Plant(thesis)
    plant.reset(pose)
    plant.apply(efforts=holding_forces(thesis, pose, thesis.mass.mass_kg))
    for _ in range(500):
        plant.step(1e-3)
    s = plant.state()
    np.testing.assert_allclose(s.pose, pose, atol=1e-9)
    assert np.max(np.abs(s.twist)) < 1e-9


def test_without_support_the_platform_falls_freely_at_first(thesis):
    plant = Plant(thesis)
    plant.reset(np.zeros(6))
    plant.relax()
    plant.step(0.01)
    assert plant.state().pose[2] == pytest.approx(-0.5 * G * 0.01**2, rel=1e-6)


@pytest.mark.parametrize("leg_masses", [False, True], ids=["massless-legs", "table-2.3-legs"])
def test_energy_is_conserved_over_10_s_without_gravity_actuation_or_damping(thesis, leg_masses):
    # Tolerance: 1e-9 relative drift of the total kinetic energy over 10 s at the default sub-step.
    plant = Plant(thesis, gravity_m_s2=0.0, leg_masses=leg_masses)
    plant.reset(np.zeros(6), pose_rate=np.array([0.01, -0.01, 0.005, 0.01, -0.01, 0.02]))
    plant.relax()
    e0 = plant.energy()
    for _ in range(10_000):
        plant.step(1e-3)
    assert plant.state().pose[5] > 0.15  # it really moved
    assert abs(plant.energy() - e0) <= 1e-9 * e0


def test_energy_with_gravity_and_leg_masses_is_conserved_while_falling(thesis):
    # Legs exchange kinetic and potential energy with the platform: 1e-9 relative of the kinetic energy reached.
    plant = Plant(thesis, leg_masses=True)
    plant.reset(np.zeros(6), pose_rate=np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.0]))
    plant.relax()
    e0 = plant.energy()
    for _ in range(300):
        plant.step(1e-3)
    kinetic = 0.5 * thesis.mass.mass_kg * plant.state().twist[2] ** 2
    assert kinetic > 1.0
    assert abs(plant.energy() - e0) <= 1e-9 * kinetic


# ---------------------------------------------------------------------------- the joint-space cross-check


def test_actuator_accelerations_match_the_joint_space_model_on_random_states(thesis):
    rng = np.random.default_rng(7)
    plant = Plant(thesis)
    scale = np.array([0.2, 0.2, 0.2, 0.3, 0.3, 0.3])
    for _ in range(25):
        pose = rng.uniform(-1, 1, 6) * scale
        pose_rate = rng.uniform(-1, 1, 6) * np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])
        tau = holding_forces(thesis, pose, thesis.mass.mass_kg) + rng.normal(0, 200.0, 6)
        plant.reset(pose, pose_rate=pose_rate)
        plant.apply(efforts=tau)
        _, q_ddot = plant.accelerations()
        expected = joint_space_acceleration(
            thesis, pose, pose_rate, tau, thesis.mass.mass_kg, thesis.mass.inertia_matrix
        )
        np.testing.assert_allclose(q_ddot, expected, rtol=1e-9, atol=1e-9 * np.max(np.abs(expected)))


# ---------------------------------------------------------------------------- payload


def test_payload_changes_the_equilibrium_force_by_m_g(thesis):
    pose = TILTED_POSES[1]
    nominal = holding_forces(thesis, pose, thesis.mass.mass_kg)
    loaded = holding_forces(thesis, pose, thesis.mass.mass_kg + 200.0)
    u = kin.leg_jacobian(thesis, pose)[:, :3]
    assert np.sum((loaded - nominal)[:, None] * u, axis=0)[2] == pytest.approx(200.0 * G)

    plant = Plant(thesis, payload=Payload(200.0))
    plant.reset(pose)
    plant.apply(efforts=loaded)
    for _ in range(200):
        plant.step(1e-3)
    np.testing.assert_allclose(plant.state().pose, pose, atol=1e-9)
    np.testing.assert_allclose(plant.static_efforts(), loaded, rtol=1e-10)

    plant.reset(pose)
    plant.apply(efforts=nominal)  # the controller's 32 kg belief: the platform sinks at 200/232 g
    plant.step(0.01)
    assert plant.state().pose[2] - pose[2] == pytest.approx(-0.5 * G * 200 / 232 * 0.01**2, rel=1e-4)


def test_offset_payload_adds_its_moment_and_attaches_at_its_time(thesis):
    payload = Payload(50.0, inertia_kgm2=(0.5, 0.5, 0.5), offset_m=(0.2, 0.0, 0.1))
    plant = Plant(thesis, payload=payload, payload_time_s=0.1)
    plant.reset(np.zeros(6))
    held = plant.state().efforts
    for _ in range(100):
        plant.step(1e-3)
    np.testing.assert_allclose(plant.state().pose, 0.0, atol=1e-12)  # no payload yet: still in equilibrium
    plant.step(1e-3)  # attaches now; the legs still push the bare-platform forces
    loaded = plant.static_efforts(np.zeros(6))
    J = kin.leg_jacobian(thesis, np.zeros(6))
    wrench = J.T @ (loaded - held)
    np.testing.assert_allclose(wrench[:3], [0.0, 0.0, 50.0 * G], atol=1e-6)
    np.testing.assert_allclose(wrench[3:], np.cross([0.2, 0.0, 0.1], [0.0, 0.0, 50.0 * G]), atol=1e-6)
    assert plant.state().twist[2] < 0  # starts to sink


def test_payload_must_be_physical():
    with pytest.raises(ValueError, match=r"payload\.mass_kg"):
        Payload(-1.0)
    with pytest.raises(ValueError, match=r"payload\.offset_m"):
        Payload(1.0, offset_m=(0.0, 0.0))


# ---------------------------------------------------------------------------- disturbances


def test_thesis_disturbance_is_1e4_times_2_plus_18_sin_20t():
    for t in (0.0, 0.1, 0.37, 2.5):
        np.testing.assert_allclose(thesis_leg_disturbance(t), np.full(6, 1e4 * (2 + 18 * math.sin(20 * t))))


def test_probe_contact_is_5_plus_3_sin_along_the_probe_axis():
    pose = np.array([0.0, 0.0, 0.0, 0.2, -0.1, 0.3])
    R = kin.rotation_matrix(*pose[3:])
    for t in (0.0, 1.0, 2.2):
        magnitude = 5 + 3 * math.sin(2 * math.pi * 0.25 * t)
        assert probe_contact_force_n(t) == pytest.approx(magnitude)
        wrench = probe_contact_wrench(t, pose)
        np.testing.assert_allclose(wrench[:3], -magnitude * R[:, 2])  # pushes the probe back along −z_p
        np.testing.assert_allclose(wrench[3:], 0.0)


def test_matched_disturbance_adds_to_the_leg_forces(thesis):
    plant = Plant(thesis, actuator_disturbance=thesis_leg_disturbance)
    plant.reset(np.zeros(6))
    hold = plant.static_efforts()
    plant.apply(efforts=hold - thesis_leg_disturbance(0.0))  # cancels the disturbance at t = 0
    twist_dot, _ = plant.accelerations()
    np.testing.assert_allclose(twist_dot, 0.0, atol=1e-9)


# ---------------------------------------------------------------------------- engines, determinism, sensors


def _run(plant, n, rng_efforts):
    plant.reset(np.array([0.02, 0.0, -0.05, 0.05, 0.0, 0.1]))
    hold = plant.static_efforts()
    out = []
    for k in range(n):
        plant.apply(efforts=hold + rng_efforts[k])
        plant.step(1e-3)
        out.append(plant.measure().actuator_positions)
    return np.array(out), plant.state()


def test_compiled_engine_agrees_with_the_numpy_reference(thesis):
    rng = np.random.default_rng(3)
    efforts = rng.normal(0.0, 300.0, (200, 6))
    wobble = MatchedSinusoid(offset=0.0, amplitude=200.0, omega_rad_s=20.0, phase_rad=0.3)
    a, sa = _run(Plant(thesis, engine="numba", leg_masses=True, actuator_disturbance=wobble), 200, efforts)
    b, sb = _run(Plant(thesis, engine="numpy", leg_masses=True, actuator_disturbance=wobble), 200, efforts)
    np.testing.assert_allclose(a, b, atol=1e-11)
    np.testing.assert_allclose(sa.twist, sb.twist, atol=1e-9)
    np.testing.assert_allclose(sa.efforts, sb.efforts, atol=1e-9)


def test_compiled_evaluation_agrees_with_the_numpy_reference_on_random_states(thesis):
    rng = np.random.default_rng(11)
    plant = Plant(thesis, leg_masses=True, payload=Payload(20.0, (0.3, 0.2, 0.1), (0.1, -0.05, 0.2)))
    plant.step(1e-3)  # attach the payload
    model = plant.model
    for _ in range(20):
        pose = rng.uniform(-1, 1, 6) * np.array([0.2, 0.2, 0.2, 0.3, 0.3, 0.3])
        y = model_np.state_from_pose(thesis, pose, rng.normal(0, 0.5, 6))
        tau = rng.normal(0, 500.0, 6)
        ref = model_np.evaluate(model, y, model_np.MODE_EFFORT, tau, np.zeros(6), np.zeros(6), np.zeros(6))
        out = [np.zeros(13), np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(2, dtype=np.int64)]
        params = plant._params.copy()  # the plant's own, payload attached; no disturbance or wrench
        status = kernel.evaluate(y, 0.0, params, model_np.MODE_EFFORT, tau, np.zeros(6), *out)
        assert status == kernel.STATUS_OK
        np.testing.assert_allclose(out[0], ref.y_dot, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(out[3], ref.q_ddot, rtol=1e-11, atol=1e-11)


def test_each_leg_keeps_its_own_disturbance_wave_in_the_compiled_evaluation(thesis):
    # Legs that share a wave share one sine in the kernel; legs with their own ω or φ must not.
    plant = Plant(thesis)
    y = model_np.state_from_pose(thesis, np.array([0.01, 0.0, -0.02, 0.02, 0.0, 0.05]), np.zeros(6))
    offset, amp = np.full(6, 50.0), np.array([0.0, 300.0, 300.0, 300.0, 200.0, 200.0])
    omega, phase = np.array([0.0, 20.0, 20.0, 7.0, 7.0, 7.0]), np.array([0.0, 0.3, 0.3, 0.3, 0.3, 1.1])
    t = 0.137
    outs = []
    for waves in ((offset, amp, omega, phase), (offset + amp * np.sin(omega * t + phase), 0 * amp, omega, phase)):
        params = plant._params.copy()
        kernel.views(params, kernel.PARAM_LAYOUT)["dist"][:] = np.stack(waves)
        out = [np.zeros(13), np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(2, dtype=np.int64)]
        assert kernel.evaluate(y, t, params, model_np.MODE_EFFORT, np.zeros(6), np.zeros(6), *out) == kernel.STATUS_OK
        outs.append(out[0])
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-12, atol=1e-12)  # waves at t = the constants they give


def test_same_seed_same_run_different_seed_different_noise(thesis):
    sensors = SensorConfig(position_noise_std=1e-5, position_resolution=1e-6)
    efforts = np.random.default_rng(0).normal(0.0, 100.0, (50, 6))
    a, _ = _run(Plant(thesis, seed=4, sensors=sensors), 50, efforts)
    b, _ = _run(Plant(thesis, seed=4, sensors=sensors), 50, efforts)
    c, _ = _run(Plant(thesis, seed=5, sensors=sensors), 50, efforts)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-6


def test_encoder_noise_quantisation_and_latency(thesis):
    latency = SensorConfig(latency_s=0.005, position_resolution=1e-4)
    plant = Plant(thesis, sensors=latency)
    plant.reset(np.zeros(6))
    plant.relax()
    truth = []
    for _ in range(20):
        plant.step(1e-3)
        truth.append(plant.state().actuator_positions)
    m = plant.measure()
    assert m.time_s == pytest.approx(0.02)
    assert m.pose is None
    np.testing.assert_allclose(m.actuator_positions, np.round(truth[-6] / 1e-4) * 1e-4)
    assert np.all(np.abs(m.actuator_positions / 1e-4 - np.round(m.actuator_positions / 1e-4)) < 1e-6)

    tracked = Plant(thesis, sensors=SensorConfig(pose_tracker=True, pose_noise_std_m=1e-4, pose_noise_std_rad=1e-3))
    tracked.reset(TILTED_POSES[1])
    poses = np.array([tracked.measure().pose for _ in range(400)])
    np.testing.assert_allclose(poses.mean(axis=0), TILTED_POSES[1], atol=3e-4)
    np.testing.assert_allclose(poses[:, :3].std(axis=0), 1e-4, rtol=0.2)


def test_a_tracker_sends_a_pose_a_frame_stamped_with_what_it_saw_and_offsets_belong_to_the_plant(thesis):
    cfg = SensorConfig(pose_tracker=True, pose_rate_hz=100.0, pose_latency_s=0.005, position_offset_std=1e-3)
    plant = Plant(thesis, seed=4, sensors=cfg)
    plant.reset(np.zeros(6))
    seen = []
    for _ in range(50):  # 50 ms at 1 kHz: five tracker frames
        m = plant.measure()
        if m.pose is not None:
            seen.append((m.time_s, m.pose_time_s))
        plant.step(1e-3)
    assert [round(t, 6) for t, _ in seen] == [0.0, 0.01, 0.02, 0.03, 0.04]
    assert [round(s, 6) for _, s in seen] == [0.0, 0.005, 0.015, 0.025, 0.035]  # its latency old
    offsets = plant.measure().actuator_positions - plant.state().actuator_positions
    assert np.all(offsets != 0) and np.std(offsets) < 5e-3
    plant.reset(np.zeros(6))  # a calibration error survives a reset; another seed has another
    np.testing.assert_allclose(plant.measure().actuator_positions - plant.state().actuator_positions, offsets)
    other = Plant(thesis, seed=5, sensors=cfg)
    assert not np.allclose(other.measure().actuator_positions - other.state().actuator_positions, offsets)


def test_measurements_never_carry_velocities(thesis):
    m = Plant(thesis).measure()
    assert set(vars(m)) == {"time_s", "actuator_positions", "pose", "pose_time_s"}  # no rates


# ---------------------------------------------------------------------------- envelope and bad input


def test_leaving_the_stroke_is_refused_cleanly(thesis):
    plant = Plant(thesis)
    plant.reset(np.zeros(6))
    plant.relax()
    with pytest.raises(PlantEnvelopeError, match=r"leg \d below its stroke"):
        for _ in range(2000):
            plant.step(1e-3)
    s = plant.state()
    assert np.all(np.isfinite(s.pose)) and np.all(s.actuator_positions >= thesis.leg_length_min_m)


def test_a_pose_outside_the_stroke_is_refused_at_reset(thesis):
    with pytest.raises(PlantEnvelopeError, match="beyond its stroke"):
        Plant(thesis).reset(np.array([0.0, 0.0, 0.7, 0.0, 0.0, 0.0]))


def test_diverging_efforts_raise_instead_of_returning_nan(thesis):
    plant = Plant(thesis)
    plant.reset(np.zeros(6))
    plant.apply(efforts=np.full(6, 1e300))
    with pytest.raises(PlantEnvelopeError):
        plant.step(1e-3)
    assert np.all(np.isfinite(plant.state().pose))


def test_bad_commands_are_one_line_errors(thesis):
    plant = Plant(thesis)
    with pytest.raises(ValueError, match="exactly one"):
        plant.apply()
    with pytest.raises(ValueError, match="efforts: expected 6"):
        plant.apply(efforts=[1.0, 2.0])
    with pytest.raises(ValueError, match="prismatic platform takes efforts"):
        plant.apply(pulse_widths_us=np.full(6, 1500.0))
    with pytest.raises(ValueError, match="dt: must be a positive"):
        plant.step(0.0)
    with pytest.raises(ValueError, match="physics_dt"):
        Plant(thesis, physics_dt=-1.0)
    with pytest.raises(ValueError, match="engine 'numba' needs"):
        Plant(thesis, engine="numba", actuator_disturbance=lambda t: np.zeros(6))


def test_the_plant_shares_no_code_with_the_controllers_model():
    import ast
    from pathlib import Path

    import sim_plant

    forbidden = {"stewart_rt.core.dynamics", "stewart_rt.core.controllers", "stewart_rt.core.reference"}
    for path in Path(sim_plant.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = {node.module} | {f"{node.module}.{a.name}" for a in node.names}
            elif isinstance(node, ast.Import):
                names = {a.name for a in node.names}
            else:
                continue
            assert not names & forbidden, f"{path.name} imports {names & forbidden}"
