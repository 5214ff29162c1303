"""Compiled hot path: the equations of :mod:`sim_plant.model` and the RK4 sub-step loop in numba.

:func:`sim_plant.model.evaluate` is the readable reference; tests check that :func:`evaluate`
here agrees with it and that whole runs agree. One call of :func:`integrate` advances one
control step (all its sub-steps, servo pulse frames and parametric disturbances) without
returning to Python. Envelope violations come back as status codes (``STATUS_*``) naming a leg.
:func:`integrate_with` is the same step on caller-owned buffers, for compiled loops that call it
every tick (the closed-loop runner of ``stewart_rt.analysis.compiled_runner``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

STATUS_OK = 0
STATUS_LEG_SHORT = 1
STATUS_LEG_LONG = 2
STATUS_ROD_OPEN = 3
STATUS_SERVO_SINGULAR = 4
STATUS_NOT_FINITE = 5

# Indices into the scalar parameter vector ``prm``.
P_ROTARY = 0
P_ARM = 1
P_ROD = 2
P_MASS = 3
P_COM = 4  # 3 entries
P_GRAVITY = 7
P_LEG_MU = 8
P_LEG_ML = 9
P_LEG_LU = 10
P_LEG_LL = 11
P_LEG_IT = 12
P_LMIN = 13
P_LMAX = 14
P_SINGULAR = 15
PRM_SIZE = 16

# Rows of the (6, 6) servo table.
S_K, S_C, S_STALL, S_NOLOAD, S_DEADBAND, S_ARM_INERTIA = 0, 1, 2, 3, 4, 5

# Matched disturbance (4, 6): offset, amplitude, ω, phase. Wrench (13,): F0 (3), M0 (3), axis (3), a, b, ω, φ.
# Pulse table (7, 6), the servos' true calibration: home angle, PW0, gain (direction·rate), pulse min/max,
# angle min/max.
PULSE_HOME, PULSE_PW0, PULSE_GAIN, PULSE_MIN, PULSE_MAX, PULSE_AMIN, PULSE_AMAX = range(7)

# integrate() takes three packed vectors, so a call from Python type-checks 8 arguments, not 22.
# params: every constant parameter; io: state and command (written back on success); out: q, q̇, q̈, τ.
PARAM_LAYOUT = {  # name: (offset, shape)
    "prm": (0, (PRM_SIZE,)),
    "base": (16, (6, 3)),
    "anchors": (34, (6, 3)),
    "beta": (52, (2, 6)),  # cos β, sin β
    "inertia_body": (64, (3, 3)),
    "servo": (73, (6, 6)),
    "dist": (109, (4, 6)),
    "wrench": (133, (13,)),
    "pulse": (146, (7, 6)),
}
PARAMS_SIZE = 188
# Offsets of the blocks _evaluate reads straight from ``params`` (one array argument instead of
# eight views: numba passes each array as its fields, so fewer arrays make a cheaper call).
_BASE, _ANCHORS, _BETA, _INERTIA, _SERVO, _DIST, _WRENCH, _PULSE = (
    PARAM_LAYOUT[name][0] for name in ("base", "anchors", "beta", "inertia_body", "servo", "dist", "wrench", "pulse")
)
IO_LAYOUT = {"y": (0, (13,)), "efforts": (13, (6,)), "targets": (19, (6,)), "pending": (25, (6,)), "frame": (31, (2,))}
IO_SIZE = 33
_EFFORTS, _TARGETS, _PENDING, _FRAME = (IO_LAYOUT[name][0] for name in ("efforts", "targets", "pending", "frame"))


# Columns of _evaluate's (3, _SMALL_COLS) scratch: R, R I_b, I_O, and the leg-mass terms M_P, F, G, M_P G.
_R, _RI, _IO, _MP, _F, _G, _MG = 0, 3, 6, 9, 12, 13, 19
_SMALL_COLS = 25
# Row offsets of its (18, 6) matrices (mass matrix, actuator Jacobian rows, Cholesky factor) and
# rows of its (4, 6) vectors (right-hand side, bias accelerations, ξ̇, solve scratch).
_MM, _ROWS, _CHOL = 0, 6, 12
_RHS, _BIAS, _XI, _Z = 0, 1, 2, 3


def views(packed: np.ndarray, layout: dict) -> dict:
    """Named numpy views into a packed vector (the Python side of the layouts above)."""
    out = {}
    for name, (offset, shape) in layout.items():
        size = int(np.prod(shape))
        out[name] = packed[offset : offset + size].reshape(shape)
    return out


@njit(cache=True, error_model="numpy")
def _servo_torque(angle, rate, target, k, c, db, stall, noload):  # pragma: no cover - compiled
    e = target - angle
    if e > db:
        e_dz = e - db
    elif e < -db:
        e_dz = e + db
    else:
        e_dz = 0.0
    tau = k * e_dz - c * rate
    s = rate / noload
    upper = max(stall * min(1.0, 1.0 - s), -stall)
    lower = min(-stall * min(1.0, 1.0 + s), stall)
    return min(max(tau, lower), upper)


@njit(cache=True, error_model="numpy")
def _solve_spd6(mats, vecs):  # pragma: no cover - compiled
    """Solve M ξ̇ = rhs for the SPD 6×6 mass matrix (mats rows _MM…) by Cholesky into vecs[_XI]
    (factor in mats rows _CHOL…, scratch vecs[_Z]). False if not PD. Reads M's lower triangle only;
    the factor's diagonal holds 1/L_ii, so the solve multiplies instead of dividing."""
    for i in range(6):
        for j in range(i + 1):
            s = mats[_MM + i, j]
            for k in range(j):
                s -= mats[_CHOL + i, k] * mats[_CHOL + j, k]
            if i == j:
                if not s > 0.0:
                    return False
                mats[_CHOL + i, i] = 1.0 / math.sqrt(s)
            else:
                mats[_CHOL + i, j] = s * mats[_CHOL + j, j]
    for i in range(6):
        s = vecs[_RHS, i]
        for k in range(i):
            s -= mats[_CHOL + i, k] * vecs[_Z, k]
        vecs[_Z, i] = s * mats[_CHOL + i, i]
    for i in range(5, -1, -1):
        s = vecs[_Z, i]
        for k in range(i + 1, 6):
            s -= mats[_CHOL + k, i] * vecs[_XI, k]
        vecs[_XI, i] = s * mats[_CHOL + i, i]
    return True


@njit(cache=True, error_model="numpy")
def _evaluate(
    y,
    t,
    params,
    mode,
    io,
    targets,
    k_out,
    stage,
    out,
    info,
    work,
):  # pragma: no cover - compiled; covered by tests against sim_plant.model.evaluate
    """ẏ at (y, t) into row ``stage`` of ``k_out``, and q, q̇, q̈, τ into the rows of ``out`` (4, 6);
    returns a STATUS_* code (leg in info[0]). Whole arrays and row indices, not views: a view
    costs a reference count, an argument its fields.

    ``params`` is the packed parameter vector (PARAM_LAYOUT), read at its offsets (``_BASE`` …),
    ``io`` the packed state and command (IO_LAYOUT; the efforts are read from it);
    ``work`` is the tuple of scratch arrays from :func:`scratch`, so the hot loop allocates nothing.
    """
    # Scalars, not scratch arrays, for everything a leg reads: stores to memory that might alias
    # the output arrays kept LLVM from overlapping the legs (this evaluation took 0.7–1 µs).
    small, mats, vecs = work
    bad = 0.0
    for i in range(13):
        bad += y[i] * 0.0  # NaN if any entry is NaN or ±inf
    if bad != 0.0 or bad != bad:
        info[0] = -1
        return STATUS_NOT_FINITE
    qw, qx, qy, qz = y[3], y[4], y[5], y[6]
    qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
    r00 = 1 - 2 * (qy * qy + qz * qz)
    r01 = 2 * (qx * qy - qw * qz)
    r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz)
    r11 = 1 - 2 * (qx * qx + qz * qz)
    r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy)
    r21 = 2 * (qy * qz + qw * qx)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    px, py, pz = y[0], y[1], y[2]
    v0, v1, v2 = y[7], y[8], y[9]
    w0, w1, w2 = y[10], y[11], y[12]
    m = params[P_MASS]
    gz = -params[P_GRAVITY]

    # c = R c_b, I_O = R I_b Rᵀ
    cb0, cb1, cb2 = params[P_COM], params[P_COM + 1], params[P_COM + 2]
    c0 = r00 * cb0 + r01 * cb1 + r02 * cb2
    c1 = r10 * cb0 + r11 * cb1 + r12 * cb2
    c2 = r20 * cb0 + r21 * cb1 + r22 * cb2
    # small: the 3-row blocks, indexed in place (a view per block would cost a reference count)
    small[0, _R], small[0, _R + 1], small[0, _R + 2] = r00, r01, r02
    small[1, _R], small[1, _R + 1], small[1, _R + 2] = r10, r11, r12
    small[2, _R], small[2, _R + 1], small[2, _R + 2] = r20, r21, r22
    for r in range(3):
        for k in range(3):
            small[r, _RI + k] = (
                small[r, _R] * params[_INERTIA + k] + small[r, _R + 1] * params[_INERTIA + 3 + k]
                + small[r, _R + 2] * params[_INERTIA + 6 + k]
            )  # fmt: skip
    for r in range(3):
        for k in range(3):
            small[r, _IO + k] = (
                small[r, _RI] * small[k, _R]
                + small[r, _RI + 1] * small[k, _R + 1]
                + small[r, _RI + 2] * small[k, _R + 2]
            )

    rotary = params[P_ROTARY] > 0.5
    mu = params[P_LEG_MU]
    ml = params[P_LEG_ML]
    leg_masses = (mu > 0.0 or ml > 0.0) and not rotary
    full_mass_matrix = rotary or leg_masses  # else the Schur complement below reads I_O, c and m only
    if full_mass_matrix:
        for r in range(6):
            for k in range(6):
                mats[_MM + r, k] = 0.0
        for r in range(3):
            mats[_MM + r, r] = m
            for k in range(3):
                mats[_MM + 3 + r, 3 + k] = small[r, _IO + k]
        # m[c]× lower-left, −m[c]× upper-right
        mats[_MM + 3, 1] = -m * c2
        mats[_MM + 3, 2] = m * c1
        mats[_MM + 4, 0] = m * c2
        mats[_MM + 4, 2] = -m * c0
        mats[_MM + 5, 0] = -m * c1
        mats[_MM + 5, 1] = m * c0
        for r in range(3):
            for k in range(3):
                mats[_MM + r, 3 + k] = mats[_MM + 3 + k, r]

    # rhs = [m g − m ω×(ω×c), m c×g − ω×I_O ω] + W_ext
    wc0 = w1 * c2 - w2 * c1
    wc1 = w2 * c0 - w0 * c2
    wc2 = w0 * c1 - w1 * c0
    Iw0 = small[0, _IO] * w0 + small[0, _IO + 1] * w1 + small[0, _IO + 2] * w2
    Iw1 = small[1, _IO] * w0 + small[1, _IO + 1] * w1 + small[1, _IO + 2] * w2
    Iw2 = small[2, _IO] * w0 + small[2, _IO + 1] * w1 + small[2, _IO + 2] * w2
    h0 = -m * (w1 * wc2 - w2 * wc1)
    h1 = -m * (w2 * wc0 - w0 * wc2)
    h2 = m * gz - m * (w0 * wc1 - w1 * wc0)
    h3 = m * (c1 * gz) - (w1 * Iw2 - w2 * Iw1)
    h4 = m * (-c0 * gz) - (w2 * Iw0 - w0 * Iw2)
    h5 = -(w0 * Iw1 - w1 * Iw0)

    # External wrench: constant part plus a force along a body axis (probe contact).
    mag = params[_WRENCH + 9]
    if params[_WRENCH + 10] != 0.0:
        mag += params[_WRENCH + 10] * math.sin(params[_WRENCH + 11] * t + params[_WRENCH + 12])
    ax0, ax1, ax2 = params[_WRENCH + 6], params[_WRENCH + 7], params[_WRENCH + 8]
    h0 += params[_WRENCH] + mag * (r00 * ax0 + r01 * ax1 + r02 * ax2)
    h1 += params[_WRENCH + 1] + mag * (r10 * ax0 + r11 * ax1 + r12 * ax2)
    h2 += params[_WRENCH + 2] + mag * (r20 * ax0 + r21 * ax1 + r22 * ax2)
    h3 += params[_WRENCH + 3]
    h4 += params[_WRENCH + 4]
    h5 += params[_WRENCH + 5]

    r_m = params[P_ARM]
    S = params[P_ROD]
    sine, sine_omega, sine_phase = 0.0, math.nan, math.nan  # the last leg's disturbance wave
    for i in range(6):
        a0, a1, a2 = params[_ANCHORS + 3 * i + 0], params[_ANCHORS + 3 * i + 1], params[_ANCHORS + 3 * i + 2]
        rp0 = r00 * a0 + r01 * a1 + r02 * a2
        rp1 = r10 * a0 + r11 * a1 + r12 * a2
        rp2 = r20 * a0 + r21 * a1 + r22 * a2
        wr0 = w1 * rp2 - w2 * rp1
        wr1 = w2 * rp0 - w0 * rp2
        wr2 = w0 * rp1 - w1 * rp0
        Pd0 = v0 + wr0
        Pd1 = v1 + wr1
        Pd2 = v2 + wr2
        Pb0 = w1 * wr2 - w2 * wr1
        Pb1 = w2 * wr0 - w0 * wr2
        Pb2 = w0 * wr1 - w1 * wr0
        d0 = px + rp0 - params[_BASE + 3 * i + 0]
        d1 = py + rp1 - params[_BASE + 3 * i + 1]
        d2 = pz + rp2 - params[_BASE + 3 * i + 2]
        dist_i = params[_DIST + i]
        if params[_DIST + 6 + i] != 0.0:
            omega, phase = params[_DIST + 12 + i], params[_DIST + 18 + i]
            if omega != sine_omega or phase != sine_phase:  # legs that share a wave share its sine
                sine, sine_omega, sine_phase = math.sin(omega * t + phase), omega, phase
            dist_i += params[_DIST + 6 + i] * sine
        if not rotary:
            length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if length < params[P_LMIN]:
                info[0] = i
                return STATUS_LEG_SHORT
            if length > params[P_LMAX]:
                info[0] = i
                return STATUS_LEG_LONG
            inv_l = 1.0 / length  # one division, then products: divisions dominate this loop
            u0, u1, u2 = d0 * inv_l, d1 * inv_l, d2 * inv_l
            j0, j1, j2 = u0, u1, u2
            j3 = rp1 * u2 - rp2 * u1
            j4 = rp2 * u0 - rp0 * u2
            j5 = rp0 * u1 - rp1 * u0
            l_dot = u0 * Pd0 + u1 * Pd1 + u2 * Pd2
            tau = io[_EFFORTS + i] if mode == 1 else 0.0
            f = tau + dist_i
            pd2 = Pd0 * Pd0 + Pd1 * Pd1 + Pd2 * Pd2
            bias_i = (pd2 - l_dot * l_dot) * inv_l + u0 * Pb0 + u1 * Pb1 + u2 * Pb2
            q_i = length
            qd_i = l_dot
            if leg_masses:
                Lu = params[P_LEG_LU]
                Ll = params[P_LEG_LL]
                ud0 = (Pd0 - u0 * l_dot) / length
                ud1 = (Pd1 - u1 * l_dot) / length
                ud2 = (Pd2 - u2 * l_dot) / length
                Jl = ml * Ll * Ll + mu * (length - Lu) ** 2 + params[P_LEG_IT]
                Jp = 2.0 * mu * (length - Lu)
                ud2s = ud0 * ud0 + ud1 * ud1 + ud2 * ud2
                a_rad = (mu * length - 0.5 * Jp) * ud2s
                a_tan = (Jp - 2.0 * Jl / length) * (l_dot / length)
                gu = gz * u2
                wl = (ml * Ll + mu * (length - Lu)) / length
                uu = (u0, u1, u2)
                ud = (ud0, ud1, ud2)
                gv = (0.0, 0.0, gz)
                pb = (Pb0, Pb1, Pb2)
                aJ = Jl / (length * length)
                for r in range(3):
                    for k in range(3):
                        small[r, _MP + k] = (mu - aJ) * uu[r] * uu[k] + (aJ if r == k else 0.0)
                for r in range(3):
                    cP = uu[r] * a_rad + a_tan * ud[r]
                    Fg = mu * gu * uu[r] + wl * (gv[r] - gu * uu[r])
                    small[r, _F] = (
                        Fg - cP - (small[r, _MP] * pb[0] + small[r, _MP + 1] * pb[1] + small[r, _MP + 2] * pb[2])
                    )
                # G = [I, −[rp]×]: Gᵀ F = [F, rp × F]; Gᵀ M_P G assembled blockwise.
                h0 += small[0, _F]
                h1 += small[1, _F]
                h2 += small[2, _F]
                h3 += rp1 * small[2, _F] - rp2 * small[1, _F]
                h4 += rp2 * small[0, _F] - rp0 * small[2, _F]
                h5 += rp0 * small[1, _F] - rp1 * small[0, _F]
                small[:, _G : _G + 6] = 0.0
                small[0, _G] = 1.0
                small[1, _G + 1] = 1.0
                small[2, _G + 2] = 1.0
                small[0, _G + 4] = rp2
                small[0, _G + 5] = -rp1
                small[1, _G + 3] = -rp2
                small[1, _G + 5] = rp0
                small[2, _G + 3] = rp1
                small[2, _G + 4] = -rp0
                for r in range(3):
                    for k in range(6):
                        small[r, _MG + k] = (
                            small[r, _MP] * small[0, _G + k]
                            + small[r, _MP + 1] * small[1, _G + k]
                            + small[r, _MP + 2] * small[2, _G + k]
                        )
                for r in range(6):
                    for k in range(6):
                        mats[_MM + r, k] += (
                            small[0, _G + r] * small[0, _MG + k]
                            + small[1, _G + r] * small[1, _MG + k]
                            + small[2, _G + r] * small[2, _MG + k]
                        )
        else:
            L = d0 * d0 + d1 * d1 + d2 * d2 - S * S + r_m * r_m
            cb, sb = params[_BETA + i], params[_BETA + 6 + i]
            Mc = 2.0 * r_m * d2
            Nc = 2.0 * r_m * (cb * d0 + sb * d1)
            Kc = math.sqrt(Mc * Mc + Nc * Nc)
            inv_k = 1.0 / Kc
            ratio = L * inv_k
            if not abs(ratio) <= 1.0:
                info[0] = i
                return STATUS_ROD_OPEN
            # α = asin(ρ) − atan2(N, M) (eq. 2.43), via the difference formulas with cos(asin ρ) = √(1 − ρ²)
            # and cos(atan2(N, M)) = M/K: one atan2 instead of asin, atan2, cos and sin. Equal to eq. 2.43
            # for |α| < π, which covers every servo angle.
            root = math.sqrt(1.0 - ratio * ratio)
            ca = (root * Mc + ratio * Nc) * inv_k
            sa = (ratio * Mc - root * Nc) * inv_k
            alpha = math.atan2(sa, ca)
            n0 = d0 - r_m * ca * cb
            n1 = d1 - r_m * ca * sb
            n2 = d2 - r_m * sa
            t0, t1, t2 = -r_m * sa * cb, -r_m * sa * sb, r_m * ca
            nt = n0 * t0 + n1 * t1 + n2 * t2
            nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if not abs(nt) > params[P_SINGULAR] * nn * r_m:
                info[0] = i
                return STATUS_SERVO_SINGULAR
            inv_nt = 1.0 / nt
            j0 = n0 * inv_nt
            j1 = n1 * inv_nt
            j2 = n2 * inv_nt
            j3 = (rp1 * n2 - rp2 * n1) * inv_nt
            j4 = (rp2 * n0 - rp0 * n2) * inv_nt
            j5 = (rp0 * n1 - rp1 * n0) * inv_nt
            a_dot = (n0 * Pd0 + n1 * Pd1 + n2 * Pd2) * inv_nt
            nd0, nd1, nd2 = Pd0 - t0 * a_dot, Pd1 - t1 * a_dot, Pd2 - t2 * a_dot
            ntp = -r_m * (n0 * ca * cb + n1 * ca * sb + n2 * sa)
            bias_i = (nd0 * nd0 + nd1 * nd1 + nd2 * nd2 + n0 * Pb0 + n1 * Pb1 + n2 * Pb2 - ntp * a_dot**2) * inv_nt
            q_i = alpha
            qd_i = a_dot
            if mode == 2:
                sv = _SERVO + i  # the servo table is (6 rows, 6 servos)
                tau = _servo_torque(
                    alpha, a_dot, targets[i], params[sv + 6 * S_K], params[sv + 6 * S_C], params[sv + 6 * S_DEADBAND],
                    params[sv + 6 * S_STALL], params[sv + 6 * S_NOLOAD],
                )  # fmt: skip
            elif mode == 1:
                tau = io[_EFFORTS + i]
            else:
                tau = 0.0
            Ia = params[_SERVO + 6 * S_ARM_INERTIA + i]
            f = tau + dist_i - Ia * bias_i
            # the Cholesky solve reads the lower triangle only
            mats[_MM, 0] += Ia * j0 * j0
            mats[_MM + 1, 0] += Ia * j1 * j0
            mats[_MM + 1, 1] += Ia * j1 * j1
            mats[_MM + 2, 0] += Ia * j2 * j0
            mats[_MM + 2, 1] += Ia * j2 * j1
            mats[_MM + 2, 2] += Ia * j2 * j2
            mats[_MM + 3, 0] += Ia * j3 * j0
            mats[_MM + 3, 1] += Ia * j3 * j1
            mats[_MM + 3, 2] += Ia * j3 * j2
            mats[_MM + 3, 3] += Ia * j3 * j3
            mats[_MM + 4, 0] += Ia * j4 * j0
            mats[_MM + 4, 1] += Ia * j4 * j1
            mats[_MM + 4, 2] += Ia * j4 * j2
            mats[_MM + 4, 3] += Ia * j4 * j3
            mats[_MM + 4, 4] += Ia * j4 * j4
            mats[_MM + 5, 0] += Ia * j5 * j0
            mats[_MM + 5, 1] += Ia * j5 * j1
            mats[_MM + 5, 2] += Ia * j5 * j2
            mats[_MM + 5, 3] += Ia * j5 * j3
            mats[_MM + 5, 4] += Ia * j5 * j4
            mats[_MM + 5, 5] += Ia * j5 * j5
        h0 += j0 * f
        h1 += j1 * f
        h2 += j2 * f
        h3 += j3 * f
        h4 += j4 * f
        h5 += j5 * f
        mats[_ROWS + i, 0] = j0
        mats[_ROWS + i, 1] = j1
        mats[_ROWS + i, 2] = j2
        mats[_ROWS + i, 3] = j3
        mats[_ROWS + i, 4] = j4
        mats[_ROWS + i, 5] = j5
        vecs[_BIAS, i] = bias_i
        out[0, i] = q_i
        out[1, i] = qd_i
        out[3, i] = tau
    vecs[_RHS, 0], vecs[_RHS, 1], vecs[_RHS, 2], vecs[_RHS, 3], vecs[_RHS, 4], vecs[_RHS, 5] = h0, h1, h2, h3, h4, h5

    if full_mass_matrix:
        if not _solve_spd6(mats, vecs):
            info[0] = -1
            return STATUS_NOT_FINITE
    else:
        # Force legs alone leave M = [[m I, Lᵀ], [L, I_O]] with L = m[c]×: eliminate the
        # translation and solve the 3×3 Schur complement S = I_O − m(|c|² I − c cᵀ) for ω̇
        # (a quarter of the 6×6 Cholesky's cost), then v̇ = b_t/m + c × ω̇.
        cc = c0 * c0 + c1 * c1 + c2 * c2
        s00 = small[0, _IO] - m * (cc - c0 * c0)
        s11 = small[1, _IO + 1] - m * (cc - c1 * c1)
        s22 = small[2, _IO + 2] - m * (cc - c2 * c2)
        s01 = small[0, _IO + 1] + m * c0 * c1
        s02 = small[0, _IO + 2] + m * c0 * c2
        s12 = small[1, _IO + 2] + m * c1 * c2
        b0 = h3 - (c1 * h2 - c2 * h1)
        b1 = h4 - (c2 * h0 - c0 * h2)
        b2 = h5 - (c0 * h1 - c1 * h0)
        a00 = s11 * s22 - s12 * s12
        a01 = s02 * s12 - s01 * s22
        a02 = s01 * s12 - s02 * s11
        det = s00 * a00 + s01 * a01 + s02 * a02
        if not (det > 0.0 and s00 > 0.0 and s00 * s11 - s01 * s01 > 0.0 and m > 0.0):  # PD (Sylvester), a mass
            info[0] = -1
            return STATUS_NOT_FINITE
        inv_det = 1.0 / det
        a11 = s00 * s22 - s02 * s02
        a12 = s01 * s02 - s00 * s12
        a22 = s00 * s11 - s01 * s01
        wd0 = (a00 * b0 + a01 * b1 + a02 * b2) * inv_det
        wd1 = (a01 * b0 + a11 * b1 + a12 * b2) * inv_det
        wd2 = (a02 * b0 + a12 * b1 + a22 * b2) * inv_det
        inv_m = 1.0 / m
        vecs[_XI, 0] = h0 * inv_m + (c1 * wd2 - c2 * wd1)
        vecs[_XI, 1] = h1 * inv_m + (c2 * wd0 - c0 * wd2)
        vecs[_XI, 2] = h2 * inv_m + (c0 * wd1 - c1 * wd0)
        vecs[_XI, 3] = wd0
        vecs[_XI, 4] = wd1
        vecs[_XI, 5] = wd2
    k_out[stage, 0] = v0
    k_out[stage, 1] = v1
    k_out[stage, 2] = v2
    k_out[stage, 3] = -0.5 * (w0 * y[4] + w1 * y[5] + w2 * y[6])
    k_out[stage, 4] = 0.5 * (y[3] * w0 + w1 * y[6] - w2 * y[5])
    k_out[stage, 5] = 0.5 * (y[3] * w1 + w2 * y[4] - w0 * y[6])
    k_out[stage, 6] = 0.5 * (y[3] * w2 + w0 * y[5] - w1 * y[4])
    for k in range(6):
        k_out[stage, 7 + k] = vecs[_XI, k]
    for i in range(6):
        s = vecs[_BIAS, i]
        for k in range(6):
            s += mats[_ROWS + i, k] * vecs[_XI, k]
        out[2, i] = s
    return STATUS_OK


@njit(cache=True, error_model="numpy")
def scratch():  # pragma: no cover - compiled
    """Scratch arrays for :func:`_evaluate`, allocated once per call of :func:`integrate`.

    Three 2-D arrays indexed in place at row offsets: every array in this tuple, and every view
    of one, costs a reference-count increment and decrement per evaluation (an atomic call
    each), and every array argument is passed as its fields. With fifteen arrays and eight
    parameter views the evaluation took a third longer."""
    return np.empty((3, _SMALL_COLS)), np.empty((18, 6)), np.empty((4, 6))


@njit(cache=True, error_model="numpy")
def evaluate(
    y, t, params, mode, efforts, targets, y_dot, q, q_dot, q_ddot, tau_out, info
):  # fmt: skip  # pragma: no cover - compiled
    """:func:`_evaluate` with its own scratch space, for calls from Python (tests, checks).
    ``params`` is the packed parameter vector (PARAM_LAYOUT)."""
    k_out = np.zeros((1, 13))
    out = np.zeros((4, 6))
    io = np.zeros(IO_SIZE)
    io[_EFFORTS : _EFFORTS + 6] = efforts
    status = _evaluate(y, t, params, mode, io, targets, k_out, 0, out, info, scratch())
    y_dot[:] = k_out[0]
    q[:], q_dot[:], q_ddot[:], tau_out[:] = out[0], out[1], out[2], out[3]
    return status


@njit(cache=True, error_model="numpy")
def _latch(targets, io, params):  # pragma: no cover - compiled
    """Targets from the pending pulses (in ``io``) through the servos' own calibration (the pulse
    table in ``params``; inverse eq. 2.51), clamped."""
    for i in range(6):
        pw = min(max(io[_PENDING + i], params[_PULSE + 6 * PULSE_MIN + i]), params[_PULSE + 6 * PULSE_MAX + i])
        a = (
            params[_PULSE + 6 * PULSE_HOME + i]
            + (pw - params[_PULSE + 6 * PULSE_PW0 + i]) / params[_PULSE + 6 * PULSE_GAIN + i]
        )
        targets[i] = min(max(a, params[_PULSE + 6 * PULSE_AMIN + i]), params[_PULSE + 6 * PULSE_AMAX + i])


@njit(cache=True, error_model="numpy")
def integrate_work():  # pragma: no cover - compiled
    """Every buffer :func:`integrate_with` needs, so a caller stepping many times allocates once:
    the evaluation's scratch, the RK4 rows (k₁…k₄, then the state being stepped), the stage state
    and the latched servo targets."""
    return scratch(), np.empty((5, 13)), np.empty(13), np.empty(6)


@njit(cache=True, error_model="numpy")
def integrate(io, t0, h, n_sub, params, mode, out, info):  # pragma: no cover - compiled; tested against numpy
    """Advance the state by n_sub RK4 sub-steps of length h from time t0.

    ``io`` packs y, efforts, targets, pending pulses and frame = [next frame time, period]
    (IO_LAYOUT); ``params`` packs the constants (PARAM_LAYOUT); ``out`` is (4, 6): q, q̇, q̈, τ.
    Servo targets latch from the pending pulses at pulse frames. io is written back only on
    success; on a violation it keeps its values and info = [leg, sub-steps done]. Returns STATUS_*.
    """
    return integrate_with(io, t0, h, n_sub, params, mode, out, info, integrate_work())


@njit(cache=True, error_model="numpy")
def integrate_with(io, t0, h, n_sub, params, mode, out, info, buffers):  # pragma: no cover - compiled
    """:func:`integrate` on caller-owned ``buffers`` (from :func:`integrate_work`): the entry point of
    compiled loops that step the plant every tick (stewart_rt.analysis.compiled_runner)."""
    work, k, tmp, targets = buffers  # k rows 0..3: the stages' derivatives; row 4: the state
    for j in range(13):
        k[4, j] = io[j]
    for i in range(6):
        targets[i] = io[_TARGETS + i]
    next_frame, period = io[_FRAME], io[_FRAME + 1]
    t = t0
    st = STATUS_OK
    # One call site of _evaluate for the 4·n_sub RK4 stages and the final describe pass: each
    # copy LLVM inlines costs seconds of compile (the daemon's cold start), not speed.
    n_evals = 4 * n_sub + 1
    for e in range(n_evals):
        step = e // 4
        s = e - 4 * step
        final = e == n_evals - 1
        if final:  # describe (and check) the final state; targets latch at the next sub-step
            for j in range(13):
                tmp[j] = k[4, j]
            t_eval = t
            stage = 0
        else:
            if s == 0 and mode == 2 and t >= next_frame - 1e-12:
                _latch(targets, io, params)
                while next_frame <= t + 1e-12:
                    next_frame += period
            c = 0.0 if s == 0 else (1.0 if s == 3 else 0.5)  # RK4's stage times
            if s == 0:
                for j in range(13):
                    tmp[j] = k[4, j]
            else:
                for j in range(13):
                    tmp[j] = k[4, j] + c * h * k[s - 1, j]
            t_eval = t + c * h
            stage = s
        st = _evaluate(tmp, t_eval, params, mode, io, targets, k, stage, out, info, work)
        if final:
            break
        if st != STATUS_OK:
            info[1] = step
            return st
        if s == 3:
            for j in range(13):
                k[4, j] += (h / 6.0) * (k[0, j] + 2.0 * k[1, j] + 2.0 * k[2, j] + k[3, j])
            qn = math.sqrt(k[4, 3] * k[4, 3] + k[4, 4] * k[4, 4] + k[4, 5] * k[4, 5] + k[4, 6] * k[4, 6])
            for j in range(3, 7):
                k[4, j] /= qn
            t = t0 + (step + 1) * h
    info[1] = n_sub
    if st == STATUS_OK:
        for j in range(13):
            io[j] = k[4, j]
        for i in range(6):
            io[_TARGETS + i] = targets[i]
        io[_FRAME] = next_frame
    return st
