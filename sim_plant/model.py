"""The plant's equations of motion: the readable numpy reference (docs/errata.md).

State y = [p (3), q (4), v (3), ω (3)]: absolute position of the platform origin (base frame),
unit quaternion [w, x, y, z] (platform → base), linear velocity of the origin and angular
velocity, both in the base frame. The twist ξ = [v, ω] (docs/conventions.md).

Newton–Euler about the platform origin O (which need not be the centre of mass c once a payload
is on), with every leg or servo arm written as extra generalised inertia on ξ:

    [m I    −m[c]×] [v̇]   [m g − m ω×(ω×c)]
    [m[c]×   I_O  ] [ω̇] = [m c×g − ω×I_O ω] + W_ext + Σ_i (actuator and leg terms)

* Prismatic legs (thesis preset, eq. 2.55): a leg force f_i along u_i at P_i gives Jᵀ f. An
  optional two-part leg (Table 2.3: lower part pivoting at B_i, upper part sliding with P_i) has
  kinetic energy ½ m_u l̇² + ½ J(l) |u̇|², J(l) = m_l L_l² + m_u (l − L_u)² + I_t, seen at P_i as
  the inertia M_P = m_u u uᵀ + J/l² (I − u uᵀ) with the velocity term
  c_P = u (m_u l − ½ J′)|u̇|² + (J′ − 2J/l)(l̇/l) u̇ and gravity
  F_g = m_u (g·u) u + (m_l L_l + m_u (l − L_u))/l · (I − u uᵀ) g. Spin about the leg axis is
  not modelled (the joints constrain it), the upper part's transverse inertia rides with it.
* Rotary servos (rotary preset, eq. 2.19–2.27, 2.43): arm i turns about its shaft at B_i; a
  massless rod of length S ties the arm tip A_i to P_i, so ‖P_i − A_i‖ = S and
  α̇_i = n_iᵀ Ṗ_i/(n_i·t_i) with n = P − A, t = dA/dα. The arm inertia I_a adds I_a J_sᵀ J_s to
  the inertia and −I_a J_sᵀ (J̇_s ξ) to the right side; the shaft torques add J_sᵀ τ.

Deviation from the thesis: it gives no plant model beyond "SimMechanics"; this is the model of
docs/errata.md, written independently of the controller's joint-space model (eq. 2.62–2.70).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from stewart_rt.core import kinematics as kin
from stewart_rt.core.frames import euler_from_matrix, matrix_from_quaternion_wxyz, quaternion_wxyz_from_euler
from stewart_rt.core.geometry import Platform, ServoModel

from .bodies import (
    TABLE_2_3_LOWER_LEG_TRANSVERSE_INERTIA_KGM2,
    TABLE_2_3_UPPER_LEG_TRANSVERSE_INERTIA_KGM2,
    RigidBody,
)

STATE_SIZE = 13

# Command modes shared by both engines.
MODE_LIMP = 0  # no actuator effort (servos unpowered, legs free)
MODE_EFFORT = 1  # efforts applied directly: N along legs or N·m on servo shafts
MODE_SERVO = 2  # RC servo loop towards latched target angles (rotary only)

#: |n·t| / (|n| |t|) below this is a servo singularity (rod tangent to the arm's circle).
SERVO_SINGULARITY_COSINE = 0.05


class PlantEnvelopeError(RuntimeError):
    """The plant state left the physical envelope (stroke, rod closure, singularity, divergence)."""


@dataclass(frozen=True)
class PlantModel:
    """Every physical parameter the integrator needs, resolved to arrays (SI)."""

    platform: Platform
    body: RigidBody
    gravity_m_s2: float
    leg_upper_mass_kg: float
    leg_lower_mass_kg: float
    leg_upper_com_from_top_m: float
    leg_lower_com_from_base_m: float
    leg_transverse_inertia_kgm2: float  # lower + upper part, each about its own centre
    arm_inertia_kgm2: np.ndarray  # (6,) kg·m² about each servo shaft
    servo_stiffness: np.ndarray  # (6,) N·m/rad
    servo_damping: np.ndarray  # (6,) N·m·s/rad
    servo_stall_torque: np.ndarray  # (6,) N·m
    servo_no_load_speed: np.ndarray  # (6,) rad/s
    servo_deadband_rad: np.ndarray  # (6,) half-width of the dead zone, rad

    @property
    def rotary(self) -> bool:
        return self.platform.is_rotary

    @property
    def has_leg_mass(self) -> bool:
        return not self.rotary and (self.leg_upper_mass_kg > 0 or self.leg_lower_mass_kg > 0)

    def with_body(self, body: RigidBody) -> PlantModel:
        return replace(self, body=body)


def build_model(
    platform: Platform,
    body: RigidBody,
    servo_models: tuple[ServoModel, ...],
    deadband_rate_us_per_rad: np.ndarray,
    gravity_m_s2: float,
    leg_masses: bool,
) -> PlantModel:
    """Resolve the preset, servo models and options into a :class:`PlantModel`."""
    mp = platform.mass
    use_legs = leg_masses and not platform.is_rotary
    transverse = 0.0
    if use_legs:
        transverse = (TABLE_2_3_LOWER_LEG_TRANSVERSE_INERTIA_KGM2 if mp.lower_leg_mass_kg > 0 else 0.0) + (
            TABLE_2_3_UPPER_LEG_TRANSVERSE_INERTIA_KGM2 if mp.upper_leg_mass_kg > 0 else 0.0
        )
    return PlantModel(
        platform=platform,
        body=body,
        gravity_m_s2=float(gravity_m_s2),
        leg_upper_mass_kg=mp.upper_leg_mass_kg if use_legs else 0.0,
        leg_lower_mass_kg=mp.lower_leg_mass_kg if use_legs else 0.0,
        leg_upper_com_from_top_m=mp.upper_leg_com_from_top_m,
        leg_lower_com_from_base_m=mp.lower_leg_com_from_base_m,
        leg_transverse_inertia_kgm2=transverse,
        arm_inertia_kgm2=np.array([s.arm_inertia_kgm2 if platform.is_rotary else 0.0 for s in servo_models]),
        servo_stiffness=np.array([s.stiffness_nm_per_rad for s in servo_models]),
        servo_damping=np.array([s.damping_nms_per_rad for s in servo_models]),
        servo_stall_torque=np.array([s.stall_torque_nm for s in servo_models]),
        servo_no_load_speed=np.array([s.no_load_speed_rad_s for s in servo_models]),
        servo_deadband_rad=0.5 * np.array([s.deadband_us for s in servo_models]) / deadband_rate_us_per_rad,
    )


# ---------------------------------------------------------------------------
# Attitude helpers.


def pose_from_state(platform: Platform, y: np.ndarray) -> np.ndarray:
    """Pose X relative to home (docs/conventions.md) from the state vector."""
    pose = np.empty(6)
    pose[:3] = y[0:3] - platform.home_absolute_position
    pose[3:] = euler_from_matrix(matrix_from_quaternion_wxyz(y[3:7]))
    return pose


def state_from_pose(platform: Platform, pose: np.ndarray, twist: np.ndarray | None = None) -> np.ndarray:
    """State vector at a pose (relative to home) with a twist [v, ω] (default at rest)."""
    y = np.zeros(STATE_SIZE)
    y[0:3] = kin.absolute_position(platform, pose)
    y[3:7] = quaternion_wxyz_from_euler(*pose[3:6])
    if twist is not None:
        y[7:13] = twist
    return y


# ---------------------------------------------------------------------------
# Servo: torque = k·(target − angle) − c·rate, dead zone, torque–speed line.


def servo_torque(
    angle: np.ndarray,
    rate: np.ndarray,
    target: np.ndarray,
    stiffness: np.ndarray,
    damping: np.ndarray,
    deadband_rad: np.ndarray,
    stall_torque: np.ndarray,
    no_load_speed: np.ndarray,
) -> np.ndarray:
    """RC servo shaft torque (docs/errata.md): τ = k·dz(target − α) − c·α̇, within the torque–speed line.

    dz is a dead zone of half-width ``deadband_rad``. The motor can give τ_s(±1 − α̇/ω_0) at full
    voltage, and never more than τ_s in magnitude (current limit): at ω_0 it cannot drive faster.
    """
    error = target - angle
    error_dz = np.sign(error) * np.maximum(np.abs(error) - deadband_rad, 0.0)
    tau = stiffness * error_dz - damping * rate
    s = rate / no_load_speed
    upper = np.maximum(stall_torque * np.minimum(1.0, 1.0 - s), -stall_torque)
    lower = np.minimum(-stall_torque * np.minimum(1.0, 1.0 + s), stall_torque)
    return np.clip(tau, lower, upper)


def servo_target_for_torque(
    angle: np.ndarray, torque: np.ndarray, stiffness: np.ndarray, deadband_rad: np.ndarray
) -> np.ndarray:
    """The target angle at which a servo at rest gives ``torque`` (inverse of :func:`servo_torque`)."""
    return angle + torque / stiffness + np.sign(torque) * deadband_rad


# ---------------------------------------------------------------------------
# The readable right-hand side.


@dataclass
class Evaluation:
    """Everything one evaluation of the equations of motion produces."""

    y_dot: np.ndarray  # (13,)
    twist_dot: np.ndarray  # (6,) [v̇, ω̇]
    q: np.ndarray  # (6,) actuator positions: leg lengths or arm angles
    q_dot: np.ndarray  # (6,)
    q_ddot: np.ndarray  # (6,)
    efforts: np.ndarray  # (6,) actuator efforts (before the matched disturbance)


def _skew(v: np.ndarray) -> np.ndarray:
    return kin.skew(v)


def evaluate(
    model: PlantModel,
    y: np.ndarray,
    mode: int,
    efforts: np.ndarray,
    targets: np.ndarray,
    disturbance: np.ndarray,
    wrench: np.ndarray,
) -> Evaluation:
    """ẏ for state ``y`` under a command (numpy reference of :func:`sim_plant.kernel.evaluate`).

    ``disturbance`` (6,) adds to the actuator efforts; ``wrench`` (6,) is the external [F, M] at
    the platform origin, base frame. Raises :class:`PlantEnvelopeError` outside the envelope.
    """
    pf = model.platform
    p, quat, v, w = y[0:3], y[3:7], y[7:10], y[10:13]
    twist = y[7:13]
    R = matrix_from_quaternion_wxyz(quat)
    body = model.body
    m = body.mass_kg
    c = R @ body.com_m
    I_O = R @ body.inertia_origin_kgm2 @ R.T
    g = np.array([0.0, 0.0, -model.gravity_m_s2])

    mass_matrix = np.zeros((6, 6))
    mass_matrix[:3, :3] = m * np.eye(3)
    mass_matrix[:3, 3:] = -m * _skew(c)
    mass_matrix[3:, :3] = m * _skew(c)
    mass_matrix[3:, 3:] = I_O
    rhs = np.concatenate([m * g - m * np.cross(w, np.cross(w, c)), m * np.cross(c, g) - np.cross(w, I_O @ w)])
    rhs = rhs + wrench

    rp = pf.platform_anchors @ R.T  # R p_i
    P = p + rp  # joint centres P_i
    P_dot = v + np.cross(w, rp)
    P_acc_bias = np.cross(w, np.cross(w, rp))  # P̈_i = v̇ + ω̇×rp_i + this

    if not model.rotary:
        d = P - pf.base_anchors
        lengths = np.linalg.norm(d, axis=1)
        _check_stroke(pf, lengths)
        u = d / lengths[:, None]
        J = np.hstack([u, np.cross(rp, u)])  # eq. 2.55
        l_dot = np.einsum("ij,ij->i", u, P_dot)
        tau = efforts if mode == MODE_EFFORT else np.zeros(6)
        rhs = rhs + J.T @ (tau + disturbance)
        if model.has_leg_mass:
            mass_matrix, rhs = _add_leg_masses(model, mass_matrix, rhs, g, rp, u, lengths, l_dot, P_dot, P_acc_bias)
        # l̈ = u·P̈ + (|Ṗ|² − l̇²)/l
        q, q_dot, row, bias = lengths, l_dot, J, (np.einsum("ij,ij->i", P_dot, P_dot) - l_dot**2) / lengths
        bias = bias + np.einsum("ij,ij->i", u, P_acc_bias)
    else:
        L, M, N = kin.servo_lmn(pf, P)
        ratio = L / np.sqrt(M * M + N * N)
        bad = np.flatnonzero(~(np.abs(ratio) <= 1.0))
        if bad.size:
            legs = ", ".join(str(i + 1) for i in bad)
            raise PlantEnvelopeError(
                f"rod cannot close on leg(s) {legs}: |L/√(M²+N²)| = {np.max(np.abs(ratio[bad])):.4f} > 1"
            )
        angles = np.arcsin(ratio) - np.arctan2(N, M)  # eq. 2.43
        n = P - kin.arm_tips(pf, angles)
        t = kin.arm_tangents(pf, angles)
        nt = np.einsum("ij,ij->i", n, t)
        _check_servo_singularity(nt, n, t)
        Js = np.hstack([n, np.cross(rp, n)]) / nt[:, None]
        a_dot = Js @ twist
        n_dot = P_dot - t * a_dot[:, None]
        beta = pf.servo_beta_rad
        ca, sa = np.cos(angles), np.sin(angles)
        t_prime = pf.arm_length_m * np.stack([-ca * np.cos(beta), -ca * np.sin(beta), -sa], axis=1)
        # α̈ = J_s ξ̇ + (|ṅ|² + n·(ω×(ω×rp)) − (n·t′) α̇²)/(n·t), from d²/dt² ‖P − A‖² = 0
        bias = (
            np.einsum("ij,ij->i", n_dot, n_dot)
            + np.einsum("ij,ij->i", n, P_acc_bias)
            - np.einsum("ij,ij->i", n, t_prime) * a_dot**2
        ) / nt
        if mode == MODE_SERVO:
            tau = servo_torque(
                angles,
                a_dot,
                targets,
                model.servo_stiffness,
                model.servo_damping,
                model.servo_deadband_rad,
                model.servo_stall_torque,
                model.servo_no_load_speed,
            )
        elif mode == MODE_EFFORT:
            tau = efforts
        else:
            tau = np.zeros(6)
        Ia = model.arm_inertia_kgm2
        mass_matrix = mass_matrix + Js.T @ (Ia[:, None] * Js)
        rhs = rhs + Js.T @ (tau + disturbance - Ia * bias)
        q, q_dot, row = angles, a_dot, Js

    twist_dot = np.linalg.solve(mass_matrix, rhs)
    y_dot = np.empty(STATE_SIZE)
    y_dot[0:3] = v
    qw, qv = quat[0], quat[1:4]
    y_dot[3] = -0.5 * np.dot(w, qv)  # q̇ = ½ [0, ω] ⊗ q, ω in the base frame
    y_dot[4:7] = 0.5 * (qw * w + np.cross(w, qv))
    y_dot[7:13] = twist_dot
    q_ddot = row @ twist_dot + bias
    return Evaluation(y_dot, twist_dot, q, q_dot, q_ddot, np.asarray(tau, dtype=float).copy())


def _check_stroke(pf: Platform, lengths: np.ndarray) -> None:
    short = np.flatnonzero(lengths < pf.leg_length_min_m)
    long = np.flatnonzero(lengths > pf.leg_length_max_m)
    if short.size:
        i = int(short[0])
        raise PlantEnvelopeError(
            f"leg {i + 1} below its stroke: {lengths[i]:.4f} m < leg_length_min_m {pf.leg_length_min_m} m"
        )
    if long.size:
        i = int(long[0])
        raise PlantEnvelopeError(
            f"leg {i + 1} beyond its stroke: {lengths[i]:.4f} m > leg_length_max_m {pf.leg_length_max_m} m"
        )
    if not np.all(np.isfinite(lengths)):
        raise PlantEnvelopeError("plant state is not finite (the integration diverged)")


def _check_servo_singularity(nt: np.ndarray, n: np.ndarray, t: np.ndarray) -> None:
    cosine = np.abs(nt) / (np.linalg.norm(n, axis=1) * np.linalg.norm(t, axis=1))
    bad = np.flatnonzero(~(cosine > SERVO_SINGULARITY_COSINE))
    if bad.size:
        raise PlantEnvelopeError(f"servo {int(bad[0]) + 1} at a singularity: its rod is tangent to the arm's circle")


def _add_leg_masses(model, mass_matrix, rhs, g, rp, u, lengths, l_dot, P_dot, P_acc_bias):
    """Add the two-part legs of Table 2.3 as inertia at P_i (see the module docstring)."""
    mu, ml = model.leg_upper_mass_kg, model.leg_lower_mass_kg
    Lu, Ll = model.leg_upper_com_from_top_m, model.leg_lower_com_from_base_m
    It = model.leg_transverse_inertia_kgm2
    mass_matrix = mass_matrix.copy()
    rhs = rhs.copy()
    for i in range(6):
        ui, li = u[i], lengths[i]
        u_dot = (P_dot[i] - ui * l_dot[i]) / li
        J = ml * Ll**2 + mu * (li - Lu) ** 2 + It
        Jp = 2.0 * mu * (li - Lu)
        proj = np.eye(3) - np.outer(ui, ui)
        M_P = mu * np.outer(ui, ui) + J / li**2 * proj
        c_P = ui * (mu * li - 0.5 * Jp) * np.dot(u_dot, u_dot) + (Jp - 2.0 * J / li) * (l_dot[i] / li) * u_dot
        F_g = mu * np.dot(g, ui) * ui + (ml * Ll + mu * (li - Lu)) / li * (proj @ g)
        G = np.hstack([np.eye(3), -_skew(rp[i])])  # Ṗ_i = G ξ
        mass_matrix += G.T @ M_P @ G
        rhs += G.T @ (F_g - c_P - M_P @ P_acc_bias[i])
    return mass_matrix, rhs


def leg_energy(model: PlantModel, y: np.ndarray) -> tuple[float, float]:
    """Kinetic and potential energy of the Table 2.3 legs (for energy checks), J."""
    if not model.has_leg_mass:
        return 0.0, 0.0
    pf = model.platform
    R = matrix_from_quaternion_wxyz(y[3:7])
    rp = pf.platform_anchors @ R.T
    d = y[0:3] + rp - pf.base_anchors
    P_dot = y[7:10] + np.cross(y[10:13], rp)
    mu, ml = model.leg_upper_mass_kg, model.leg_lower_mass_kg
    Lu, Ll = model.leg_upper_com_from_top_m, model.leg_lower_com_from_base_m
    ke = pe = 0.0
    for i in range(6):
        li = float(np.linalg.norm(d[i]))
        ui = d[i] / li
        l_dot = float(ui @ P_dot[i])
        u_dot = (P_dot[i] - ui * l_dot) / li
        J = ml * Ll**2 + mu * (li - Lu) ** 2 + model.leg_transverse_inertia_kgm2
        ke += 0.5 * mu * l_dot**2 + 0.5 * J * float(u_dot @ u_dot)
        height = pf.base_anchors[i, 2] + (ml * Ll + mu * (li - Lu)) * ui[2] / max(ml + mu, 1e-300)
        pe += (ml + mu) * model.gravity_m_s2 * height
    return ke, pe


def rk4_step(
    model: PlantModel,
    y: np.ndarray,
    t: float,
    h: float,
    mode: int,
    efforts: np.ndarray,
    targets: np.ndarray,
    disturbance_fn,
    wrench_fn,
) -> tuple[np.ndarray, Evaluation]:
    """One classical RK4 step of length h, then the quaternion is renormalised."""

    def f(yy: np.ndarray, tt: float) -> Evaluation:
        pose = pose_from_state(model.platform, yy)
        return evaluate(model, yy, mode, efforts, targets, disturbance_fn(tt), wrench_fn(tt, pose))

    e1 = f(y, t)
    e2 = f(y + 0.5 * h * e1.y_dot, t + 0.5 * h)
    e3 = f(y + 0.5 * h * e2.y_dot, t + 0.5 * h)
    e4 = f(y + h * e3.y_dot, t + h)
    y_new = y + (h / 6.0) * (e1.y_dot + 2.0 * e2.y_dot + 2.0 * e3.y_dot + e4.y_dot)
    y_new[3:7] /= np.linalg.norm(y_new[3:7])
    return y_new, e1
