"""Kinematics of the Stewart platform, vectorized numpy, SI units (thesis §2.1, docs/errata.md).

This is the readable reference. :mod:`stewart_rt.core.kernels` holds a compiled copy of the
per-tick subset, tested to agree with these functions.

Pose X = [x, y, z, roll, pitch, yaw] relative to home; the absolute position is
m = [x, y, z + h0] (docs/conventions.md). Twists are [v, ω] with ω in the base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from stewart_rt.core.geometry import Platform

POSE_SIZE = 6


class PoseError(ValueError):
    """A pose that is malformed (wrong length, non-finite)."""


def as_pose(pose: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    """Validate a pose vector: six finite numbers. Raises :class:`PoseError` naming the problem."""
    try:
        x = np.asarray(pose, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PoseError(f"pose: not numeric ({exc})") from None
    if x.shape != (POSE_SIZE,):
        raise PoseError(f"pose: expected 6 values [x, y, z, roll, pitch, yaw], got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        bad = [n for n, v in zip(("x", "y", "z", "roll", "pitch", "yaw"), x, strict=True) if not np.isfinite(v)]
        raise PoseError(f"pose: non-finite value in {', '.join(bad)}")
    return x


def rotation_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll), fixed axes (eq. 2.15–2.17)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def euler_rate_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """T(Θ) with ω = T·Θ̇ for Θ = [roll, pitch, yaw] (matrix under eq. 2.52)."""
    del roll
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array([[cp * cy, -sy, 0.0], [cp * sy, cy, 0.0], [-sp, 0.0, 1.0]])


def euler_rate_matrix_dot(pose: np.ndarray, pose_rate: np.ndarray) -> np.ndarray:
    """Ṫ(Θ, Θ̇), the time derivative of :func:`euler_rate_matrix`."""
    _, p, y = pose[3:6]
    _, dp, dy = pose_rate[3:6]
    cp, sp = np.cos(p), np.sin(p)
    cy, sy = np.cos(y), np.sin(y)
    return np.array(
        [
            [-sp * dp * cy - cp * sy * dy, -cy * dy, 0.0],
            [-sp * dp * sy + cp * cy * dy, -sy * dy, 0.0],
            [-cp * dp, 0.0, 0.0],
        ]
    )


def skew(v: np.ndarray) -> np.ndarray:
    """[v]× such that [v]× w = v × w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def absolute_position(platform: Platform, pose: np.ndarray) -> np.ndarray:
    """m = [x, y, z + h0] (docs/conventions.md)."""
    return np.asarray(pose[:3], dtype=float) + platform.home_absolute_position


def platform_points(platform: Platform, pose: np.ndarray) -> np.ndarray:
    """Platform joint centres P_i = m + R p_i in the base frame (eq. 2.44). Returns (6, 3)."""
    R = rotation_matrix(*pose[3:6])
    return absolute_position(platform, pose) + platform.platform_anchors @ R.T


def leg_vectors(platform: Platform, pose: np.ndarray) -> np.ndarray:
    """Leg vectors l_i = m + R p_i − b_i (eq. 2.3). Returns (6, 3)."""
    return platform_points(platform, pose) - platform.base_anchors


def leg_lengths(platform: Platform, pose: np.ndarray) -> np.ndarray:
    """Leg lengths l_i = ‖m + R p_i − b_i‖ (eq. 2.18)."""
    return np.linalg.norm(leg_vectors(platform, pose), axis=1)


@dataclass(frozen=True)
class ServoSolution:
    """Servo arm angles of eq. 2.43 with reachability. Unreachable legs carry NaN angles."""

    angles_rad: np.ndarray
    reachable: np.ndarray  # bool per leg: a real solution exists
    ratio: np.ndarray  # L/√(M²+N²); |ratio| > 1 means no solution

    @property
    def unreachable_legs(self) -> list[int]:
        """Leg numbers 1..6 with no real solution."""
        return [int(i) + 1 for i in np.flatnonzero(~self.reachable)]


def servo_lmn(platform: Platform, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """L, M, N of eq. 2.43 from the platform joint centres P_i (base frame)."""
    d = points - platform.base_anchors
    r_m, s = platform.arm_length_m, platform.rod_length_m
    L = np.einsum("ij,ij->i", d, d) - s * s + r_m * r_m
    M = 2.0 * r_m * d[:, 2]
    beta = platform.servo_beta_rad
    N = 2.0 * r_m * (np.cos(beta) * d[:, 0] + np.sin(beta) * d[:, 1])
    return L, M, N


def servo_angles_from_points(platform: Platform, points: np.ndarray) -> ServoSolution:
    """α_si = asin(L/√(M²+N²)) − atan2(N, M) (eq. 2.43, with atan2 and the home branch)."""
    L, M, N = servo_lmn(platform, points)
    ratio = L / np.sqrt(M * M + N * N)
    reachable = np.abs(ratio) <= 1.0
    with np.errstate(invalid="ignore"):
        angles = np.arcsin(np.where(reachable, ratio, np.nan)) - np.arctan2(N, M)
    return ServoSolution(angles_rad=angles, reachable=reachable, ratio=ratio)


def servo_angles(platform: Platform, pose: np.ndarray) -> ServoSolution:
    """Servo arm angles for a pose (eq. 2.18 then 2.43)."""
    return servo_angles_from_points(platform, platform_points(platform, pose))


def home_servo_angles(platform: Platform) -> np.ndarray:
    """α_s0 (eq. 2.50 with L0 = 2 r_m², docs/errata.md erratum; the printed L0 = 2 r_m has no solution)."""
    sol = servo_angles(platform, np.zeros(6))
    if not np.all(sol.reachable):
        raise ValueError(f"home pose unreachable on legs {sol.unreachable_legs}")
    return sol.angles_rad


def arm_tips(platform: Platform, angles_rad: np.ndarray) -> np.ndarray:
    """Servo arm tips A_i = B_i + r_m[cos α cos β, cos α sin β, sin α] (eq. 2.19–2.27). (6, 3)."""
    beta = platform.servo_beta_rad
    ca = np.cos(angles_rad)
    offs = np.stack([ca * np.cos(beta), ca * np.sin(beta), np.sin(angles_rad)], axis=1)
    return platform.base_anchors + platform.arm_length_m * offs


def arm_tangents(platform: Platform, angles_rad: np.ndarray) -> np.ndarray:
    """dA_i/dα_i, the arm tip's direction of motion (derivative of eq. 2.19–2.27). (6, 3)."""
    beta = platform.servo_beta_rad
    sa = np.sin(angles_rad)
    t = np.stack([-sa * np.cos(beta), -sa * np.sin(beta), np.cos(angles_rad)], axis=1)
    return platform.arm_length_m * t


def leg_jacobian(platform: Platform, pose: np.ndarray) -> np.ndarray:
    """Leg-rate Jacobian, row i = [u_iᵀ, ((R p_i) × u_i)ᵀ], maps [v, ω] to l̇ (eq. 2.55)."""
    R = rotation_matrix(*pose[3:6])
    rp = platform.platform_anchors @ R.T
    lv = absolute_position(platform, pose) + rp - platform.base_anchors
    u = lv / np.linalg.norm(lv, axis=1)[:, None]
    return np.hstack([u, np.cross(rp, u)])


def leg_jacobian_dot(platform: Platform, pose: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """J̇ of the leg Jacobian for a twist [v, ω] (eq. 2.56–2.57, written with u̇ = (l̇v − u l̇)/l)."""
    R = rotation_matrix(*pose[3:6])
    rp = platform.platform_anchors @ R.T
    lv = absolute_position(platform, pose) + rp - platform.base_anchors
    lengths = np.linalg.norm(lv, axis=1)
    u = lv / lengths[:, None]
    v, w = twist[:3], twist[3:]
    rp_dot = np.cross(w, rp)
    lv_dot = v + rp_dot
    l_dot = np.einsum("ij,ij->i", u, lv_dot)
    u_dot = (lv_dot - u * l_dot[:, None]) / lengths[:, None]
    return np.hstack([u_dot, np.cross(rp_dot, u) + np.cross(rp, u_dot)])


def _servo_constraint(platform: Platform, pose: np.ndarray, angles_rad: np.ndarray | None):
    """Angles, R p_i, rod vectors n = P − A, arm tangents t = dA/dα and n·t (for the servo Jacobian)."""
    R = rotation_matrix(*pose[3:6])
    rp = platform.platform_anchors @ R.T
    P = absolute_position(platform, pose) + rp
    if angles_rad is None:
        angles_rad = servo_angles_from_points(platform, P).angles_rad
    n = P - arm_tips(platform, angles_rad)
    t = arm_tangents(platform, angles_rad)
    return angles_rad, rp, n, t, np.einsum("ij,ij->i", n, t)


def servo_jacobian(platform: Platform, pose: np.ndarray, angles_rad: np.ndarray | None = None) -> np.ndarray:
    """Servo-rate Jacobian: maps [v, ω] to α̇ by differentiating eq. 2.43.

    Implicitly: ‖P_i − A_i(α_i)‖ = S, so α̇_i = n_iᵀ Ṗ_i / (n_i · t_i) with n = P − A, t = dA/dα
    and Ṗ = v + ω × R p_i.
    """
    _, rp, n, _, d = _servo_constraint(platform, pose, angles_rad)
    return np.hstack([n, np.cross(rp, n)]) / d[:, None]


def servo_jacobian_dot(
    platform: Platform, pose: np.ndarray, twist: np.ndarray, angles_rad: np.ndarray | None = None
) -> np.ndarray:
    """J̇ of :func:`servo_jacobian` along a twist, by the quotient rule on n_iᵀ G_i / (n_i · t_i)."""
    angles_rad, rp, n, t, d = _servo_constraint(platform, pose, angles_rad)
    rows = np.hstack([n, np.cross(rp, n)]) / d[:, None]
    v, w = twist[:3], twist[3:]
    rp_dot = np.cross(w, rp)
    p_dot = v + rp_dot
    a_dot = rows @ twist
    n_dot = p_dot - t * a_dot[:, None]
    beta = platform.servo_beta_rad
    ca, sa = np.cos(angles_rad), np.sin(angles_rad)
    t_dot = platform.arm_length_m * np.stack([-ca * np.cos(beta), -ca * np.sin(beta), -sa], axis=1) * a_dot[:, None]
    d_dot = np.einsum("ij,ij->i", n_dot, t) + np.einsum("ij,ij->i", n, t_dot)
    g_dot = np.hstack([n_dot, np.cross(rp_dot, n) + np.cross(rp, n_dot)])
    return g_dot / d[:, None] - rows * (d_dot / d)[:, None]


def actuator_positions(platform: Platform, pose: np.ndarray) -> np.ndarray:
    """Actuator coordinates q: leg lengths (prismatic) or servo angles (rotary), docs/errata.md."""
    if platform.is_rotary:
        return servo_angles(platform, pose).angles_rad
    return leg_lengths(platform, pose)


def actuator_jacobian(platform: Platform, pose: np.ndarray) -> np.ndarray:
    """Jacobian from the twist [v, ω] to actuator rates q̇ (eq. 2.55 or differentiated 2.43)."""
    return servo_jacobian(platform, pose) if platform.is_rotary else leg_jacobian(platform, pose)


def actuator_jacobian_dot(platform: Platform, pose: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Time derivative of :func:`actuator_jacobian` along a twist."""
    if platform.is_rotary:
        return servo_jacobian_dot(platform, pose, twist)
    return leg_jacobian_dot(platform, pose, twist)


def pose_rate_to_twist(pose: np.ndarray, pose_rate: np.ndarray) -> np.ndarray:
    """[v, ω] from [ẋ, ẏ, ż, roll̇, pitcḣ, yaẇ] via ω = T(Θ) Θ̇ (docs/conventions.md)."""
    return np.concatenate([pose_rate[:3], euler_rate_matrix(*pose[3:6]) @ pose_rate[3:6]])


def pose_jacobian(platform: Platform, pose: np.ndarray) -> np.ndarray:
    """J_x = J · diag(I, T): maps pose rates Ẋ to actuator rates (docs/conventions.md, §4)."""
    J = actuator_jacobian(platform, pose)
    out = J.copy()
    out[:, 3:] = J[:, 3:] @ euler_rate_matrix(*pose[3:6])
    return out


def condition_number(platform: Platform, jacobian: np.ndarray) -> float:
    """σ_max/σ_min of J (eq. 2.58), with the ω columns divided by the platform radius r_p.

    Deviation: the thesis leaves the scaling open; dividing the angular columns by r_p makes
    both column blocks map m/s to m/s so the ratio is unit-free.
    """
    J = np.ascontiguousarray(jacobian, dtype=np.float64)
    return float(scaled_condition_kernel(J, condition_scale(platform), np.empty((6, 6))))


def condition_scale(platform: Platform) -> np.ndarray:
    """The column scale of :func:`condition_number`: 1 for the linear columns, 1/r_p for the angular."""
    scale = np.ones(6)
    scale[3:] = 1.0 / platform.characteristic_length_m
    return scale


@dataclass(frozen=True)
class PoseErrorBound:
    """The worst pose error from actuator errors of at most ``actuator_error[i]`` each (m or rad).

    ``translation_m`` and ``rotation_rad`` are the largest |δp| and |δθ| (the tilt, any axis) over
    every error pattern; ``tip_m`` the probe tip's largest displacement; ``rotation_pattern`` the
    signs that give the worst tilt; ``rotation_rms_rad`` the tilt's rms when the errors are
    independent with that rms instead (noise).
    """

    actuator_error: tuple[float, ...]
    translation_m: float
    rotation_rad: float
    tip_m: float
    rotation_pattern: tuple[int, ...]
    rotation_rms_rad: float


_SIGN_PATTERNS = np.array([[1.0 if (k >> i) & 1 else -1.0 for i in range(6)] for k in range(64)])


def pose_error_bound(
    platform: Platform, pose: np.ndarray, actuator_error: float | np.ndarray, tip_offset_m: np.ndarray | None = None
) -> PoseErrorBound:
    """How far the pose can be from ``pose`` when actuator i is off by up to ``actuator_error`` (a
    number, or one per actuator).

    eq. 2.55 (or eq. 2.43 differentiated) inverted at ``pose``: δ[p, θ] = J⁻¹ δq. A norm is convex,
    so its largest value over the box |δq_i| ≤ e sits at one of the box's 64 corners. Deviation:
    linearised, so exact only to first order in e (the tests hold it to forward kinematics at 1 %).
    ``tip_offset_m``: the probe tip in the platform frame (docs/conventions.md), default the origin.
    """
    pose = as_pose(pose)
    e = np.broadcast_to(np.asarray(actuator_error, dtype=float), (6,))
    if not np.all(np.isfinite(e) & (e >= 0)):
        raise ValueError(f"actuator_error: must be finite numbers ≥ 0, got {actuator_error!r}")
    J_inv = np.linalg.inv(actuator_jacobian(platform, pose))
    offset = np.zeros(3) if tip_offset_m is None else np.asarray(tip_offset_m, dtype=float)
    arm = rotation_matrix(*pose[3:6]) @ offset
    corners = (_SIGN_PATTERNS * e) @ J_inv.T  # (64, 6): [δp, δθ] per sign pattern
    rotation = np.linalg.norm(corners[:, 3:], axis=1)
    tip = corners[:, :3] + np.cross(corners[:, 3:], arm)
    worst = int(np.argmax(rotation))
    return PoseErrorBound(
        actuator_error=tuple(float(v) for v in e),
        translation_m=float(np.linalg.norm(corners[:, :3], axis=1).max()),
        rotation_rad=float(rotation[worst]),
        tip_m=float(np.linalg.norm(tip, axis=1).max()),
        rotation_pattern=tuple(int(v) for v in _SIGN_PATTERNS[worst]),
        rotation_rms_rad=float(math.sqrt(np.sum(J_inv[3:] ** 2 * e**2))),
    )


@njit(cache=True)
def scaled_condition_kernel(J, scale, scratch):  # pragma: no cover - compiled; through condition_number
    """σ_max/σ_min of J with column j times scale[j] (eq. 2.58), as √(λ_max/λ_min) of (JS)ᵀ(JS)
    built in ``scratch``; inf when J is not finite or singular.

    Compiled, and by the symmetric eigenvalues (2.4 µs) rather than an SVD (6.8 µs): the safety
    layer checks every setpoint with it, on a thread that shares the loop's GIL, where numpy's SVD
    wrapper alone cost ≈10 µs. Squaring doubles the digits lost, a few in 10^13 at the bound of 50.
    """
    for i in range(6):
        for j in range(6):
            if not math.isfinite(J[i, j]):
                return math.inf
    for i in range(6):
        for j in range(i, 6):
            acc = 0.0
            for k in range(6):
                acc += J[k, i] * J[k, j]
            scratch[i, j] = scratch[j, i] = acc * scale[i] * scale[j]
    w = np.linalg.eigvalsh(scratch)
    return math.sqrt(w[5] / w[0]) if w[0] > 0 else math.inf


@dataclass(frozen=True)
class ForwardKinematicsResult:
    """Outcome of the Newton iteration: the pose and a convergence report."""

    pose: np.ndarray
    converged: bool
    iterations: int
    residual: float  # max |q(pose) − q_target|, m or rad
    message: str


def _forward(
    platform: Platform,
    target: np.ndarray,
    measure,
    jac,
    seed: np.ndarray | None,
    tol: float,
    max_iter: int,
) -> ForwardKinematicsResult:
    pose = np.zeros(6) if seed is None else np.array(seed, dtype=float)
    residual = np.inf
    for it in range(1, max_iter + 1):
        q = measure(pose)
        if not np.all(np.isfinite(q)):
            return ForwardKinematicsResult(pose, False, it, float("inf"), "iterate left the reachable set")
        err = q - target
        residual = float(np.max(np.abs(err)))
        if residual < tol:
            return ForwardKinematicsResult(pose, True, it, residual, "converged")
        J = jac(pose)
        J[:, 3:] = J[:, 3:] @ euler_rate_matrix(*pose[3:6])
        try:
            step = np.linalg.solve(J, err)
        except np.linalg.LinAlgError:
            return ForwardKinematicsResult(pose, False, it, residual, "singular Jacobian")
        # Damp long steps so a bad seed cannot throw the iterate out of the workspace.
        scale = min(1.0, 0.05 / max(np.max(np.abs(step)), 1e-300))
        pose = pose - scale * step
    return ForwardKinematicsResult(pose, False, max_iter, residual, f"no convergence in {max_iter} iterations")


def forward_from_leg_lengths(
    platform: Platform, lengths_m: np.ndarray, seed: np.ndarray | None = None, tol: float = 1e-12, max_iter: int = 50
) -> ForwardKinematicsResult:
    """Forward kinematics by Newton iteration on eq. 2.18, seeded at the last pose (docs/errata.md)."""
    return _forward(
        platform,
        np.asarray(lengths_m, dtype=float),
        lambda x: leg_lengths(platform, x),
        lambda x: leg_jacobian(platform, x),
        seed,
        tol,
        max_iter,
    )


def forward_from_servo_angles(
    platform: Platform, angles_rad: np.ndarray, seed: np.ndarray | None = None, tol: float = 1e-12, max_iter: int = 50
) -> ForwardKinematicsResult:
    """Forward kinematics by Newton iteration on eq. 2.43, seeded at the last pose (docs/errata.md)."""
    return _forward(
        platform,
        np.asarray(angles_rad, dtype=float),
        lambda x: servo_angles(platform, x).angles_rad,
        lambda x: servo_jacobian(platform, x),
        seed,
        tol,
        max_iter,
    )
