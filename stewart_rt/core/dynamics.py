"""Nominal rigid-body model of the platform, in task and actuator space (eq. 2.62, 2.70, docs/errata.md).

Task space, pose coordinates X = [x, y, z, roll, pitch, yaw]:

    M(X) Ẍ + C(X, Ẋ) Ẋ + G(X) = J_xᵀ τ                                   (eq. 2.62)

with M = diag(m I, Tᵀ I_w T), I_w = R I_b Rᵀ, and C = diag(0, Tᵀ(I_w Ṫ + [ω]× I_w T)), which
makes Ṁ − 2C skew. Deviation: appendix B.2's M and C are not used (unrotated inertia, flipped
M45/M46 signs, inconsistent C; docs/errata.md). The platform's centre of mass sits at its origin.

Actuator space (eq. 2.70 with the transposes and the M·d(J⁻¹)/dt term docs/errata.md restores):

    A = J_x⁻ᵀ M J_x⁻¹,   H = J_x⁻ᵀ (C − M J_x⁻¹ J̇_x) J_x⁻¹,   B = J_x⁻ᵀ G

where J_x maps pose rates to actuator rates (leg lengths or servo angles). On the rotary preset
the servo arm inertia is added to A's diagonal and the servo's internal damping to H's
diagonal (deviation: the thesis models force legs only; an RC servo's arm and damping sit
between the controller's torque and the platform).

This module is the readable numpy reference; :func:`actuator_model_kernel` is the compiled copy
the controllers call every tick, tested to agree with :func:`actuator_space_model`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from stewart_rt.core.geometry import Platform
from stewart_rt.core.kinematics import (
    actuator_jacobian,
    actuator_jacobian_dot,
    euler_rate_matrix,
    euler_rate_matrix_dot,
    pose_jacobian,
    pose_rate_to_twist,
    rotation_matrix,
    skew,
)

GRAVITY_M_S2 = 9.81


def task_space_model(
    platform: Platform, pose: np.ndarray, pose_rate: np.ndarray, gravity_m_s2: float = GRAVITY_M_S2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M(X), C(X, Ẋ), G(X) of eq. 2.62 from the rigid body (docs/errata.md; not appendix B.2)."""
    m = platform.mass.mass_kg
    R = rotation_matrix(*pose[3:6])
    T = euler_rate_matrix(*pose[3:6])
    T_dot = euler_rate_matrix_dot(pose, pose_rate)
    I_w = R @ platform.mass.inertia_matrix @ R.T
    omega = T @ pose_rate[3:6]
    M = np.zeros((6, 6))
    M[:3, :3] = m * np.eye(3)
    M[3:, 3:] = T.T @ I_w @ T
    C = np.zeros((6, 6))
    C[3:, 3:] = T.T @ (I_w @ T_dot + skew(omega) @ I_w @ T)
    G = np.array([0.0, 0.0, m * gravity_m_s2, 0.0, 0.0, 0.0])
    return M, C, G


def mass_matrix_dot(platform: Platform, pose: np.ndarray, pose_rate: np.ndarray) -> np.ndarray:
    """Ṁ(X, Ẋ), analytic: d/dt(Tᵀ I_w T) with İ_w = [ω]× I_w − I_w [ω]×. For the skew test."""
    R = rotation_matrix(*pose[3:6])
    T = euler_rate_matrix(*pose[3:6])
    T_dot = euler_rate_matrix_dot(pose, pose_rate)
    I_w = R @ platform.mass.inertia_matrix @ R.T
    W = skew(T @ pose_rate[3:6])
    I_dot = W @ I_w - I_w @ W
    out = np.zeros((6, 6))
    out[3:, 3:] = T_dot.T @ I_w @ T + T.T @ I_dot @ T + T.T @ I_w @ T_dot
    return out


def pose_jacobian_dot(platform: Platform, pose: np.ndarray, pose_rate: np.ndarray) -> np.ndarray:
    """J̇_x for J_x = J·diag(I, T): J̇·diag(I, T) + J·diag(0, Ṫ) (eq. 2.56–2.57, docs/conventions.md)."""
    twist = pose_rate_to_twist(pose, pose_rate)
    J = actuator_jacobian(platform, pose)
    J_dot = actuator_jacobian_dot(platform, pose, twist)
    T = euler_rate_matrix(*pose[3:6])
    out = J_dot.copy()
    out[:, 3:] = J_dot[:, 3:] @ T + J[:, 3:] @ euler_rate_matrix_dot(pose, pose_rate)
    return out


def actuator_space_model(
    platform: Platform, pose: np.ndarray, pose_rate: np.ndarray, gravity_m_s2: float = GRAVITY_M_S2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, H, B of eq. 2.70 (docs/errata.md form), plus arm inertia and servo damping on rotary platforms."""
    M, C, G = task_space_model(platform, pose, pose_rate, gravity_m_s2)
    Jx = pose_jacobian(platform, pose)
    Jx_dot = pose_jacobian_dot(platform, pose, pose_rate)
    J_inv = np.linalg.inv(Jx)
    A = J_inv.T @ M @ J_inv
    H = J_inv.T @ (C - M @ J_inv @ Jx_dot) @ J_inv
    B = J_inv.T @ G
    if platform.is_rotary:
        A = A + platform.servo.arm_inertia_kgm2 * np.eye(6)
        H = H + platform.servo.damping_nms_per_rad * np.eye(6)
    return A, H, B


def model_constants(platform: Platform, gravity_m_s2: float = GRAVITY_M_S2) -> np.ndarray:
    """Packed constants for :func:`actuator_model_kernel`: m, I_x, I_y, I_z, g, arm inertia, damping."""
    rotary = platform.is_rotary
    return np.array(
        [
            platform.mass.mass_kg,
            *platform.mass.inertia_kgm2,
            gravity_m_s2,
            platform.servo.arm_inertia_kgm2 if rotary else 0.0,
            platform.servo.damping_nms_per_rad if rotary else 0.0,
        ],
        dtype=np.float64,
    )


@njit(cache=True)
def invert6_with(Jm, out, a):  # pragma: no cover - compiled; covered through actuator_model_kernel tests
    """out = Jm⁻¹ by Gauss–Jordan with partial pivoting on the caller's (6, 12) tableau ``a``;
    returns False if singular."""
    for i in range(6):
        for j in range(6):
            a[i, j] = Jm[i, j]
            a[i, 6 + j] = 1.0 if i == j else 0.0
    for c in range(6):
        p = c
        best = abs(a[c, c])
        for r in range(c + 1, 6):
            if abs(a[r, c]) > best:
                best = abs(a[r, c])
                p = r
        if best < 1e-300:
            return False
        if p != c:
            for j in range(12):
                tmp = a[c, j]
                a[c, j] = a[p, j]
                a[p, j] = tmp
        inv_piv = 1.0 / a[c, c]
        for j in range(c, 12):  # columns left of c are already zero in row c
            a[c, j] *= inv_piv
        for r in range(6):
            if r != c:
                f = a[r, c]
                if f != 0.0:
                    for j in range(c, 12):
                        a[r, j] -= f * a[c, j]
    for i in range(6):
        for j in range(6):
            out[i, j] = a[i, 6 + j]
    return True


@njit(cache=True)
def invert6(Jm, out):  # pragma: no cover - compiled; covered through actuator_model_kernel tests
    """out = Jm⁻¹ by Gauss–Jordan with partial pivoting; returns False if singular."""
    return invert6_with(Jm, out, np.empty((6, 12)))


@njit(cache=True)
def actuator_model_kernel(pose, pose_rate, Jx, Jx_dot, consts, A, H, B):  # pragma: no cover - compiled
    """Compiled :func:`actuator_space_model` given J_x and J̇_x. Writes A, H, B; False if J_x singular.

    Hand-written products on one scratch allocation: numpy's ``@`` on 3×3 and 6×6 operands
    costs a BLAS call and an allocation each, which made this kernel 2 µs a tick. M's block
    structure (m·I, Tᵀ I_w T) and C's (zero but the rotational block) are used directly.
    """
    m, g = consts[0], consts[4]
    cr, sr = math.cos(pose[3]), math.sin(pose[3])
    cp, sp = math.cos(pose[4]), math.sin(pose[4])
    cy, sy = math.cos(pose[5]), math.sin(pose[5])
    work = np.empty((4, 6, 12))
    tab = work[0]  # Gauss–Jordan tableau
    Ji = work[1]  # columns 0..5: J_x⁻¹; 6..11: M J_x⁻¹
    Q = work[2]  # columns 0..5: C − M J_x⁻¹ J̇_x; 6..11: Q J_x⁻¹
    small = work[3]  # 3×3 blocks: R, T, Ṫ, I_w (rows 0..2), I_w T, M_r, C_r, scratch (rows 3..5)
    if not invert6_with(Jx, Ji, tab):
        return False
    R = small[0:3, 0:3]
    T = small[0:3, 3:6]
    Td = small[0:3, 6:9]
    Iw = small[0:3, 9:12]
    IwT = small[3:6, 0:3]
    Mr = small[3:6, 3:6]
    Cr = small[3:6, 6:9]
    X = small[3:6, 9:12]
    R[0, 0] = cy * cp
    R[0, 1] = cy * sp * sr - sy * cr
    R[0, 2] = cy * sp * cr + sy * sr
    R[1, 0] = sy * cp
    R[1, 1] = sy * sp * sr + cy * cr
    R[1, 2] = sy * sp * cr - cy * sr
    R[2, 0] = -sp
    R[2, 1] = cp * sr
    R[2, 2] = cp * cr
    dp, dy = pose_rate[4], pose_rate[5]
    T[0, 0] = cp * cy
    T[0, 1] = -sy
    T[0, 2] = 0.0
    T[1, 0] = cp * sy
    T[1, 1] = cy
    T[1, 2] = 0.0
    T[2, 0] = -sp
    T[2, 1] = 0.0
    T[2, 2] = 1.0
    Td[0, 0] = -sp * dp * cy - cp * sy * dy
    Td[0, 1] = -cy * dy
    Td[0, 2] = 0.0
    Td[1, 0] = -sp * dp * sy + cp * cy * dy
    Td[1, 1] = -sy * dy
    Td[1, 2] = 0.0
    Td[2, 0] = -cp * dp
    Td[2, 1] = 0.0
    Td[2, 2] = 0.0
    # I_w = R diag(I) Rᵀ
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += R[i, k] * consts[1 + k] * R[j, k]
            Iw[i, j] = acc
    w0 = T[0, 0] * pose_rate[3] + T[0, 1] * dp
    w1 = T[1, 0] * pose_rate[3] + T[1, 1] * dp
    w2 = T[2, 0] * pose_rate[3] + dy
    for i in range(3):
        for j in range(3):
            IwT[i, j] = Iw[i, 0] * T[0, j] + Iw[i, 1] * T[1, j] + Iw[i, 2] * T[2, j]
    # X = I_w Ṫ + [ω]× I_w T
    for j in range(3):
        for i in range(3):
            X[i, j] = Iw[i, 0] * Td[0, j] + Iw[i, 1] * Td[1, j] + Iw[i, 2] * Td[2, j]
        X[0, j] += -w2 * IwT[1, j] + w1 * IwT[2, j]
        X[1, j] += w2 * IwT[0, j] - w0 * IwT[2, j]
        X[2, j] += -w1 * IwT[0, j] + w0 * IwT[1, j]
    # M_r = Tᵀ I_w T, C_r = Tᵀ X
    for i in range(3):
        for j in range(3):
            Mr[i, j] = T[0, i] * IwT[0, j] + T[1, i] * IwT[1, j] + T[2, i] * IwT[2, j]
            Cr[i, j] = T[0, i] * X[0, j] + T[1, i] * X[1, j] + T[2, i] * X[2, j]
    # M J⁻¹: rows 0..2 are m J⁻¹, rows 3..5 are M_r J⁻¹[3:6]
    for j in range(6):
        for i in range(3):
            Ji[i, 6 + j] = m * Ji[i, j]
            Ji[3 + i, 6 + j] = Mr[i, 0] * Ji[3, j] + Mr[i, 1] * Ji[4, j] + Mr[i, 2] * Ji[5, j]
    # Q = C − (M J⁻¹) J̇_x
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += Ji[i, 6 + k] * Jx_dot[k, j]
            Q[i, j] = -acc
    for i in range(3):
        for j in range(3):
            Q[3 + i, 3 + j] += Cr[i, j]
    # Q J⁻¹
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += Q[i, k] * Ji[k, j]
            Q[i, 6 + j] = acc
    # A = J⁻ᵀ (M J⁻¹), H = J⁻ᵀ (Q J⁻¹), B = J⁻ᵀ G
    for i in range(6):
        for j in range(6):
            a = 0.0
            h = 0.0
            for k in range(6):
                a += Ji[k, i] * Ji[k, 6 + j]
                h += Ji[k, i] * Q[k, 6 + j]
            A[i, j] = a
            H[i, j] = h
        B[i] = Ji[2, i] * m * g
        A[i, i] += consts[5]
        H[i, i] += consts[6]
    return True
