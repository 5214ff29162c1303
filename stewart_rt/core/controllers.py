"""Discrete-time joint-space controllers of thesis Chapter 3 (docs/control.md), at the loop rate.

All controllers act in actuator space (leg lengths or servo angles), with e = q_d − q,
ė = q̇_d − q̂̇ and e_I = Σ e·dt. The nominal model A_N, H_N, B_N comes from
:mod:`stewart_rt.core.dynamics` evaluated along the reference (X_d, Ẋ_d) — deviation: the thesis writes
A(q); the reference pose avoids a forward-kinematics solve per tick and keeps sensor noise out
of the model; the two differ by the tracking error (≈1e-4 m).

- ``open-loop``: τ = B + H q̇_d + A q̈_d (feedforward only).
- ``pd+`` (eq. 3.12): τ = B + H q̇_d + A q̈_d + K_p e + K_d ė.
- ``pid-ct``, nominal PID computed torque (eq. 3.50): τ_nom = A(q̈_d + k_p e + k_d ė + k_i e_I) + H q̂̇ + B.
- ``pb-ismc``: τ = τ_nom + (PD+ feedback) + A K3 sign(s).
- ``pb-sismc`` (eq. 3.57, 3.66): τ = τ_nom + (PD+ feedback) + A(K1 |s|^½ sign(s) + w), ẇ = K2 sign(s).

Integral sliding surface (eq. 3.58, 3.65): s = ė − ė(0) + k_d(e − e(0)) + ∫(k_p e + k_i e_I) dt,
which is ė − ė(0) + ∫(k_p e + k_d ė + k_i e_I) dt with ∫k_d ė dt done exactly. The printed C1 term
multiplies e − e(0) − ∫ė dt ≡ 0, so C1 has no effect and is not a gain.

Deviations from the thesis (docs/control.md):
- eq. 3.66 adds the feedforward B + A q̈_d twice (in τ_pd+ and τ_nom); it is applied once here;
- every gain is in acceleration units and multiplied by A_N (A is coupled, condition ≈ 200–360
  on the thesis preset), so one number means the same bandwidth on every leg; the thesis's PD+
  force gains remain expressible (``pd_units = "force"``);
- the super-twisting term is discretised implicitly (Brogliato, Polyakov & Efimov, "The implicit
  discretization of the super-twisting sliding-mode control algorithm", IEEE TAC 2020): the
  explicit Euler form chatters with an amplitude ∝ K2·dt whatever the disturbance, whereas the
  implicit form solves s⁺ + dt K1 |s⁺|^½ v + dt² K2 v = s − dt w for (s⁺, v ∈ sign(s⁺)) in closed
  form, so it settles exactly (no numerical chattering) once |s − dt w| ≤ dt² K2 and stays the
  continuous ST far from the surface;
- PB-ISMC keeps the explicit sign(s) of the thesis (it is the chattering baseline);
- efforts saturate at ``platform.effort_limit``; on a saturated tick no integrator (e_I, the
  surface integral, w) is advanced (conditional integration = anti-windup);
- ``reset`` captures e(0), ė(0) and zeroes the integrators, so s(0) = 0 and the first effort
  is the feedforward plus PD terms (bumpless start).

Velocity: q̂̇ is the backward difference of measured positions through a first-order low-pass
filter (cut-off ``velocity_filter_hz``; 0 = raw difference). The plant's true velocity is never read.

:func:`control_law_reference` is a readable numpy copy of the compiled law, tested to agree.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from stewart_rt.core.dynamics import actuator_model_kernel, actuator_space_model, model_constants
from stewart_rt.core.gains import ControllerGains, Gains, GainsError
from stewart_rt.core.geometry import Platform
from stewart_rt.core.reference import Reference

#: The controller registry: name → mode number of the compiled law. The config loader, every
#: CLI ``--controller`` and ``tune`` read it, so a name one accepts the others accept too.
CONTROLLERS: dict[str, int] = {"open-loop": 0, "pd+": 1, "pid-ct": 2, "pb-ismc": 3, "pb-sismc": 4, "pb-sismc-ap": 5}
#: the controllers that use feedback, and so have gains to tune
FEEDBACK_CONTROLLERS: tuple[str, ...] = tuple(k for k in CONTROLLERS if k != "open-loop")
CONTROLLER_HELP = {
    "open-loop": "feedforward only (no feedback)",
    "pd+": "PD+ (eq. 3.12)",
    "pid-ct": "nominal PID computed torque (eq. 3.50)",
    "pb-ismc": "passivity-based integral sliding mode, sign switching",
    "pb-sismc": "passivity-based smooth integral sliding mode, super-twisting (eq. 3.66)",
    "pb-sismc-ap": "PB-SISMC with adaptive payload mass and one-tick delay compensation (docs/control.md)",
}

# Rows of the controller state array.
_Q_PREV, _V_EST, _E_INT, _SIGMA, _W, _E0, _ED0, _E, _ED, _S, _ACC1, _ACC2, _MHAT, _Q_PREV2, _ACC3, _DHAT = range(16)
_STATE_ROWS = 16
# Rows of control_law_kernel's scratch (row 0: the payload regressor, row 1: the adapted B).
_W_ACC, _W_PDF, _W_EINT, _W_SIGMA, _W_W, _W_QD, _W_QDD, _W_Q, _W_V = range(2, 11)


@njit(cache=True)
def semi_implicit_super_twist(s, w, k1, k2, dt, alpha, gamma):  # pragma: no cover - compiled
    """One semi-implicit super-twisting step. Returns (robust accel r, w⁺, predicted s⁺).

    The set-valued sign is resolved implicitly (Brogliato, Polyakov & Efimov 2020): with
    φ = dt² K2/α, solve s⁺ + dt K1 |s⁺|^½ v + φ v = s for (s⁺, v ∈ sign(s⁺)) in closed form, then
        r = w + K1 |s⁺|^½ v + γ (φ/dt) v,     w⁺ = w + dt K2 v      (w advanced explicitly).
    Far from the surface (|s| > φ) this is the ST law r = K1|s|^½ sign(s) + w, ẇ = K2 sign(s), plus
    a switching term γ dt K2/α that vanishes with dt. Near it v = s/φ is continuous: r = w + γ s/dt
    (γ = 1: deadbeat on s; no numerical chattering) and w⁺ = w + α s/dt integrates s, so w keeps the
    disturbance estimate and s → 0 under a slowly varying disturbance (BPE's fully implicit
    scheme overwrites w⁺ = s/dt there, which leaves s ≈ dt·δ). α = 1/4, γ = 1 put both closed-loop
    poles of s at 0.5 per tick on the nominal model; γ > 1 speeds s up when the true mass is larger.
    """
    phi = dt * dt * k2 / alpha
    if phi > 0.0 and abs(s) <= phi:
        v = s / phi
        return w + gamma * v * phi / dt, w + dt * k2 * v, 0.0
    x = 0.5 * (-dt * k1 + math.sqrt(dt * dt * k1 * k1 + 4.0 * max(abs(s) - phi, 0.0)))
    v = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
    return w + k1 * x * v + gamma * v * phi / dt, w + dt * k2 * v, v * x * x


@njit(cache=True)
def control_model_kernel(mode, pose, pose_rate, Jx, Jx_dot, consts, consts_unit, mats, vecs):  # pragma: no cover
    """The model a control step uses along the reference (eq. 2.70, :func:`actuator_model_kernel`):
    A, H into mats[0], mats[1] and B into vecs[0]; mode 5 adds the 1 kg payload's A₁, H₁, B₁ in
    mats[2], mats[3], vecs[1]. It depends on the reference only, so a run over a fixed reference
    table computes it once per row (stewart_rt.analysis.compiled_runner). False if J_x is singular."""
    if not actuator_model_kernel(pose, pose_rate, Jx, Jx_dot, consts, mats[0], mats[1], vecs[0]):
        return False
    if mode == 5:
        actuator_model_kernel(pose, pose_rate, Jx, Jx_dot, consts_unit, mats[2], mats[3], vecs[1])
    return True


@njit(cache=True)
def control_step_kernel(
    mode, qd_in, qd_dot_in, qd_ddot, pose, pose_rate, Jx, Jx_dot, consts, consts_unit,
    q_meas, dt, gains, vel_hz, pd_force, limit, adapt, st, out,
):  # fmt: skip  # pragma: no cover - compiled; covered through Controller tests
    """Model (A, H, B) + control law + saturation + anti-windup for one tick. Writes ``out``.

    :func:`control_model_kernel` then :func:`control_law_kernel`; returns the law's code.
    """
    mats = np.empty((4 if mode == 5 else 2, 6, 6))
    vecs = np.empty((2, 6))
    ok = control_model_kernel(mode, pose, pose_rate, Jx, Jx_dot, consts, consts_unit, mats, vecs)
    return control_law_kernel(
        mode, qd_in, qd_dot_in, qd_ddot, ok, mats, vecs, q_meas, dt, gains, vel_hz, pd_force, limit, adapt, st, out
    )


@njit(cache=True)
def control_law_kernel(
    mode, qd_in, qd_dot_in, qd_ddot, model_ok, mats, vecs,
    q_meas, dt, gains, vel_hz, pd_force, limit, adapt, st, out,
):  # fmt: skip  # pragma: no cover - compiled; covered through Controller tests
    """Control law + saturation + anti-windup for one tick on the model of
    :func:`control_model_kernel` (``model_ok`` its result). Writes ``out``.

    Mode 5 (pb-sismc-ap) adds, around the mode-4 law: the model A_N + m̂ A_1 (and H, B) with the
    payload estimate m̂ (``consts_unit``: a 1 kg point mass at the origin, no inertia), the
    projected update m̂⁺ = clip(m̂ + dt γ yᵀσ, 0, m_max) with y = A_1 q̈_d + H_1 q̇_d + B_1 along
    the reference and σ = ė + k_d e, and the prediction of q, q̇ and the reference
    ``adapt[2]`` ticks ahead from the commanded accelerations that are still in flight, plus,
    when ``adapt[3]`` > 0, the disturbance estimate δ̂: the measured acceleration (second
    difference of q) less the commands that made it, low-passed at ``adapt[3]`` Hz.
    ``adapt`` = (γ, m_max, ticks, δ̂ cut-off Hz). Returns 0 normally, 1 if the effort saturated,
    -1 if J_x was singular (effort = 0).
    """
    if not model_ok:
        for i in range(6):
            out[i] = 0.0
        return -1
    work = np.empty((12, 6))  # one allocation for the law's vectors
    y = work[0]  # per-kg payload regressor along the reference (mode 5)
    y[:] = 0.0
    A = mats[0]
    H = mats[1]
    B = vecs[0]
    if mode == 5:
        # the model plus m̂ times the payload's, in fresh arrays: ``mats`` may be a shared table row
        adapted = np.empty((2, 6, 6))
        A = adapted[0]
        H = adapted[1]
        B = work[1]
        A1 = mats[2]
        H1 = mats[3]
        B1 = vecs[1]
        mh = st[_MHAT, 0]
        for i in range(6):
            y[i] = B1[i]
            B[i] = vecs[0, i] + mh * B1[i]
            for j in range(6):
                y[i] += A1[i, j] * qd_ddot[j] + H1[i, j] * qd_dot_in[j]
                A[i, j] = mats[0, i, j] + mh * A1[i, j]
                H[i, j] = mats[1, i, j] + mh * H1[i, j]
    alpha = 1.0 - math.exp(-2.0 * math.pi * vel_hz * dt) if vel_hz > 0.0 else 1.0
    # work's rows, indexed in place (a view each would cost a reference count every tick):
    # acceleration-unit terms multiplied by A, PD+ force-unit terms, e_int⁺, σ⁺, w⁺, the
    # (predicted) reference q_d, q̇_d and the (predicted) q, q̂̇ the law uses.
    h = adapt[2] * dt if mode == 5 else 0.0  # prediction horizon, s
    beta = 1.0 - math.exp(-2.0 * math.pi * adapt[3] * dt) if mode == 5 and adapt[3] > 0.0 else 0.0
    for i in range(6):
        raw = (q_meas[i] - st[_Q_PREV, i]) / dt
        st[_V_EST, i] += alpha * (raw - st[_V_EST, i])
        if beta > 0.0:
            # q's second difference is the mean acceleration of the last two ticks, which the
            # commands two and three ticks old drove: the rest is what the model does not know
            measured = (q_meas[i] - 2.0 * st[_Q_PREV, i] + st[_Q_PREV2, i]) / (dt * dt)
            st[_DHAT, i] += beta * (measured - 0.5 * (st[_ACC2, i] + st[_ACC3, i]) - st[_DHAT, i])
        st[_Q_PREV2, i] = st[_Q_PREV, i]
        st[_Q_PREV, i] = q_meas[i]
        if h > 0.0:
            # the filtered backward difference is about v(t − dt/2); the command two ticks old
            # acted over the last tick, the one a tick old acts until the next sample, each with
            # the disturbance δ̂ (0 when off) on top.
            v_now = st[_V_EST, i] + 0.5 * dt * (st[_ACC2, i] + st[_DHAT, i])
            a_next = st[_ACC1, i] + st[_DHAT, i]
            work[_W_Q, i] = q_meas[i] + h * v_now + 0.5 * h * h * a_next
            work[_W_V, i] = v_now + h * a_next
            work[_W_QD, i] = qd_in[i] + h * qd_dot_in[i] + 0.5 * h * h * qd_ddot[i]
            work[_W_QDD, i] = qd_dot_in[i] + h * qd_ddot[i]
        else:
            work[_W_Q, i] = q_meas[i]
            work[_W_V, i] = st[_V_EST, i]
            work[_W_QD, i] = qd_in[i]
            work[_W_QDD, i] = qd_dot_in[i]
    for i in range(6):
        e = work[_W_QD, i] - work[_W_Q, i]
        ed = work[_W_QDD, i] - work[_W_V, i]
        st[_E, i] = e
        st[_ED, i] = ed
        kp, kd, ki = gains[0, i], gains[1, i], gains[2, i]
        work[_W_EINT, i] = st[_E_INT, i] + e * dt
        work[_W_SIGMA, i] = st[_SIGMA, i] + (kp * e + ki * work[_W_EINT, i]) * dt
        s = ed - st[_ED0, i] + kd * (e - st[_E0, i]) + work[_W_SIGMA, i]
        work[_W_W, i] = st[_W, i]
        a = qd_ddot[i]
        if mode >= 2:
            a += kp * e + kd * ed + ki * work[_W_EINT, i]
        work[_W_PDF, i] = 0.0
        if mode == 1 or mode >= 3:
            if pd_force:
                work[_W_PDF, i] = gains[3, i] * e + gains[4, i] * ed
            else:
                a += gains[3, i] * e + gains[4, i] * ed
        if mode == 3:
            sg = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
            a += gains[7, i] * sg
        elif mode >= 4:
            robust, work[_W_W, i], _ = semi_implicit_super_twist(
                s, st[_W, i], gains[5, i], gains[6, i], dt, gains[8, i], gains[9, i]
            )
            a += robust
        st[_S, i] = s
        work[_W_ACC, i] = a
    # τ = A·acc + H·(q̇_d or q̂̇) + B + PD force terms
    saturated = False
    for i in range(6):
        t = B[i] + work[_W_PDF, i]
        for j in range(6):
            vel = work[_W_QDD, j] if mode <= 1 else work[_W_V, j]
            t += A[i, j] * work[_W_ACC, j] + H[i, j] * vel
        if t > limit:
            t = limit
            saturated = True
        elif t < -limit:
            t = -limit
            saturated = True
        out[i] = t
    if not saturated:
        for i in range(6):
            st[_E_INT, i] = work[_W_EINT, i]
            st[_SIGMA, i] = work[_W_SIGMA, i]
            st[_W, i] = work[_W_W, i]
        if mode == 5 and adapt[0] > 0.0:
            ys = 0.0
            for i in range(6):
                ys += y[i] * (st[_ED, i] - st[_ED0, i] + gains[1, i] * (st[_E, i] - st[_E0, i]))
            st[_MHAT, :] = min(max(st[_MHAT, 0] + dt * adapt[0] * ys, 0.0), adapt[1])
    for i in range(6):
        st[_ACC3, i] = st[_ACC2, i]
        st[_ACC2, i] = st[_ACC1, i]
        st[_ACC1, i] = work[_W_ACC, i]
    return 1 if saturated else 0


@dataclass(frozen=True)
class Telemetry:
    """Controller internals for one tick, per leg (6,): views into the controller state."""

    e: np.ndarray
    e_dot: np.ndarray
    e_int: np.ndarray
    s: np.ndarray
    w: np.ndarray


class Controller:
    """One controller of :data:`CONTROLLERS` for one platform and loop rate (docs/control.md)."""

    def __init__(self, kind: str, platform: Platform, gains: ControllerGains, rate_hz: float):
        if kind not in CONTROLLERS:
            raise ValueError(f"controller: unknown name {kind!r} (expected one of {', '.join(CONTROLLERS)})")
        if not rate_hz > 0:
            raise ValueError(f"rate_hz: must be > 0, got {rate_hz!r}")
        self.kind = kind
        self.platform = platform
        self.gains = gains
        self.rate_hz = float(rate_hz)
        self.requires_feedback = kind != "open-loop"
        self._mode = CONTROLLERS[kind]
        self._consts = model_constants(platform)
        # a 1 kg point mass at the platform origin: the payload direction of the model (mode 5)
        self._consts_unit = self._consts.copy()
        self._consts_unit[0], self._consts_unit[1:4], self._consts_unit[5:7] = 1.0, 0.0, 0.0
        self._packed = gains.packed()
        adapt = (gains.adapt_rate, gains.payload_max_kg, gains.predict_ticks, gains.predict_disturbance_hz)
        self._adapt = np.array(adapt, dtype=np.float64)
        self._limit = float(platform.effort_limit)
        self._state = np.zeros((_STATE_ROWS, 6))
        self.saturated = False
        self.singular = False
        st = self._state
        self.telemetry = Telemetry(st[_E], st[_ED], st[_E_INT], st[_S], st[_W])

    def reset(self, q_meas: np.ndarray, ref: Reference, q_rate: np.ndarray | None = None) -> None:
        """Bumpless start: capture e(0), ė(0), zero the integrators (s(0) = 0). ``q_rate`` defaults to rest."""
        st = self._state
        st[:] = 0.0
        st[_Q_PREV] = q_meas
        st[_V_EST] = 0.0 if q_rate is None else q_rate
        st[_Q_PREV2] = q_meas - st[_V_EST] / self.rate_hz
        st[_MHAT] = self.gains.payload_initial_kg if self._mode == 5 else 0.0
        h = self.gains.predict_ticks / self.rate_hz if self._mode == 5 else 0.0
        # e(0), ė(0) as the first step will see them (predicted h ahead on pb-sismc-ap): s(0) = 0
        st[_E0] = ref.q + h * ref.qd + 0.5 * h * h * ref.qdd - q_meas
        st[_ED0] = ref.qd + h * ref.qdd - st[_V_EST]
        st[_E] = st[_E0]
        st[_ED] = st[_ED0]

    @property
    def commands_about_reference(self) -> bool:
        """Whether an RC servo's command is built on α_d rather than α_meas (gains ``servo_command``)."""
        return self.gains.servo_command == "reference"

    @property
    def payload_estimate_kg(self) -> float:
        """pb-sismc-ap's payload mass estimate m̂ (0 for the other controllers)."""
        return float(self._state[_MHAT, 0])

    def kernel_arguments(self) -> tuple:
        """Everything :func:`control_step_kernel` takes besides the reference, the reading, dt and
        the output: (mode, model constants, unit-payload constants, packed gains, velocity filter
        Hz, PD force units, effort limit, adaptation, state). For compiled loops that step this
        controller (stewart_rt.core.step; stewart_rt.analysis.compiled_runner, which takes the
        model constants to its table's model and the rest to :func:`control_law_kernel`): the
        state is this controller's own array, the kernel advances it, so telemetry stays current."""
        g = self.gains
        return (
            self._mode,
            self._consts,
            self._consts_unit,
            self._packed,
            float(g.velocity_filter_hz),
            bool(g.pd_force_units),
            self._limit,
            self._adapt,
            self._state,
        )

    def step(self, ref: Reference, q_meas: np.ndarray, dt: float) -> np.ndarray:
        """Effort (6,) in N (legs) or N·m (servos), saturated at ``platform.effort_limit``."""
        out = np.empty(6)
        g = self.gains
        rc = control_step_kernel(
            self._mode,
            ref.q,
            ref.qd,
            ref.qdd,
            ref.pose,
            ref.pose_rate,
            ref.jacobian,
            ref.jacobian_dot,
            self._consts,
            self._consts_unit,
            np.asarray(q_meas, dtype=np.float64),
            float(dt),
            self._packed,
            g.velocity_filter_hz,
            g.pd_force_units,
            self._limit,
            self._adapt,
            self._state,
            out,
        )
        self.saturated = rc == 1
        self.singular = rc == -1
        return out


def make_controller(kind: str, platform: Platform, gains: Gains | ControllerGains, rate_hz: float) -> Controller:
    """A controller by name; a :class:`Gains` set is checked against the rate (thesis set ≥ 50 kHz)."""
    if isinstance(gains, Gains):
        gains.check_rate(rate_hz)
        cg = gains.for_controller(kind)
    elif isinstance(gains, ControllerGains):
        cg = gains
    else:
        raise GainsError(f"gains: expected Gains or ControllerGains, got {type(gains).__name__}")
    return Controller(kind, platform, cg, rate_hz)


def servo_command_angles(platform: Platform, base_angles: np.ndarray, effort: np.ndarray) -> np.ndarray:
    """α_cmd = α_base + τ/k_servo: an RC servo's position command that yields torque τ at α_base
    (docs/control.md, "Servo command"). α_base is α_meas, or α_d with ``servo_command = "reference"``."""
    return np.asarray(base_angles, dtype=float) + np.asarray(effort, dtype=float) / platform.servo.stiffness_nm_per_rad


def control_law_reference(
    kind: str, platform: Platform, gains: ControllerGains, state: dict[str, np.ndarray], ref: Reference, q_meas, dt
) -> np.ndarray:
    """Readable numpy copy of :func:`control_step_kernel` (same state dict keys as the rows).

    ``state`` holds q_prev, q_prev2, v, e_int, sigma, w, e0, ed0, acc1–3, dhat, mhat and is updated in place.
    """
    mode = CONTROLLERS[kind]
    A, H, B = actuator_space_model(platform, ref.pose, ref.pose_rate)
    y = np.zeros(6)
    if mode == 5:
        # the payload direction: the model's change per kg of point mass at the origin (it is linear in m)
        heavier = dataclasses.replace(
            platform, mass=dataclasses.replace(platform.mass, mass_kg=platform.mass.mass_kg + 1)
        )
        A2, H2, B2 = actuator_space_model(heavier, ref.pose, ref.pose_rate)
        A1, H1, B1 = A2 - A, H2 - H, B2 - B
        y = A1 @ ref.qdd + H1 @ ref.qd + B1
        mh = state["mhat"]
        A, H, B = A + mh * A1, H + mh * H1, B + mh * B1
    fc = gains.velocity_filter_hz
    alpha = 1.0 - math.exp(-2.0 * math.pi * fc * dt) if fc > 0 else 1.0
    q_meas = np.asarray(q_meas, dtype=float)
    state["v"] = state["v"] + alpha * ((q_meas - state["q_prev"]) / dt - state["v"])
    fd = gains.predict_disturbance_hz
    if mode == 5 and fd > 0:
        measured = (q_meas - 2.0 * state["q_prev"] + state["q_prev2"]) / dt**2
        beta = 1.0 - math.exp(-2.0 * math.pi * fd * dt)
        state["dhat"] = state["dhat"] + beta * (measured - 0.5 * (state["acc2"] + state["acc3"]) - state["dhat"])
    state["q_prev2"], state["q_prev"] = state["q_prev"], q_meas.copy()
    qd, qd_dot, q_use, v_use = ref.q, ref.qd, q_meas, state["v"]
    h = gains.predict_ticks * dt if mode == 5 else 0.0
    if h > 0:
        v_now = state["v"] + 0.5 * dt * (state["acc2"] + state["dhat"])
        a_next = state["acc1"] + state["dhat"]
        q_use = q_meas + h * v_now + 0.5 * h * h * a_next
        v_use = v_now + h * a_next
        qd = ref.q + h * ref.qd + 0.5 * h * h * ref.qdd
        qd_dot = ref.qd + h * ref.qdd
    e = qd - q_use
    ed = qd_dot - v_use
    e_int = state["e_int"] + e * dt
    sigma = state["sigma"] + (gains.kp * e + gains.ki * e_int) * dt
    s = ed - state["ed0"] + gains.kd * (e - state["e0"]) + sigma
    w = state["w"].copy()
    acc = ref.qdd.copy()
    pd_force = np.zeros(6)
    if mode >= 2:
        acc += gains.kp * e + gains.kd * ed + gains.ki * e_int
    if mode == 1 or mode >= 3:
        if gains.pd_force_units:
            pd_force = gains.pd_kp * e + gains.pd_kd * ed
        else:
            acc += gains.pd_kp * e + gains.pd_kd * ed
    if mode == 3:
        acc += gains.k3 * np.sign(s)
    elif mode >= 4:
        for i in range(6):
            robust, w[i], _ = semi_implicit_super_twist(
                s[i], state["w"][i], gains.k1[i], gains.k2[i], dt, gains.st_alpha[i], gains.st_gamma[i]
            )
            acc[i] += robust
    vel = qd_dot if mode <= 1 else v_use
    tau = A @ acc + H @ vel + B + pd_force
    limit = platform.effort_limit
    if np.any(np.abs(tau) > limit):
        tau = np.clip(tau, -limit, limit)
    else:
        state["e_int"], state["sigma"], state["w"] = e_int, sigma, w
        if mode == 5 and gains.adapt_rate > 0:
            surface = ed - state["ed0"] + gains.kd * (e - state["e0"])
            estimate = float(state["mhat"]) + dt * gains.adapt_rate * float(y @ surface)
            state["mhat"] = np.clip(estimate, 0.0, gains.payload_max_kg)  # the projection onto [0, max]
    state["acc3"], state["acc2"], state["acc1"] = state["acc2"], state["acc1"], acc.copy()
    state["e"], state["ed"], state["s"] = e, ed, s
    return tau


def new_reference_state(
    q_meas: np.ndarray, ref: Reference, horizon_s: float = 0.0, payload_initial_kg: float = 0.0
) -> dict:
    """Initial state for :func:`control_law_reference`, matching :meth:`Controller.reset` at rest.

    ``horizon_s`` is pb-sismc-ap's prediction horizon (predict_ticks / rate), 0 for the others;
    ``payload_initial_kg`` its m̂ at reset (gains ``payload_initial_kg``).
    """
    z = np.zeros(6)
    h = horizon_s
    return {
        "q_prev": np.asarray(q_meas, dtype=float).copy(),
        "q_prev2": np.asarray(q_meas, dtype=float).copy(),
        "v": z.copy(),
        "e_int": z.copy(),
        "sigma": z.copy(),
        "w": z.copy(),
        "e0": ref.q + h * ref.qd + 0.5 * h * h * ref.qdd - q_meas,
        "ed0": ref.qd + h * ref.qdd,
        "acc1": z.copy(),
        "acc2": z.copy(),
        "acc3": z.copy(),
        "dhat": z.copy(),
        "mhat": payload_initial_kg,
    }


__all__ = [
    "CONTROLLERS",
    "CONTROLLER_HELP",
    "Controller",
    "GainsError",
    "Telemetry",
    "control_law_reference",
    "make_controller",
    "new_reference_state",
    "servo_command_angles",
]
