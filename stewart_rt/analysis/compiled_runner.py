"""The closed loop of :func:`stewart_rt.analysis.simulation.run_closed_loop` as one numba kernel.

One call of :func:`closed_loop_kernel` runs every tick of a run without returning to Python:

    reference row k → sensors (latency, noise, quantisation) → controller (the table's model,
    ReferenceTable.model, and control_law_kernel)
    → servo command α_base + τ/k (α_d or α_meas) and eq. 2.51 pulses (rotary) or leg forces (prismatic)
    → plant RK4 sub-steps (sim_plant.kernel.integrate_with)

It is the same arithmetic as the Python loop, call for call: the same controller kernels on the
same state (the model of each reference row, which depends on the reference alone, computed
once per table and shared by every run, :meth:`ReferenceTable.model`; the control law each
tick), the same pulse kernel, the same plant integrator, and the sensor noise drawn from the
same generator in the same order (``default_rng(seed)``, one 6-vector per reading). So the two
runners agree to rounding (tests hold them to 1e-9 m on every scenario and controller); the
Python loop stays the readable reference.

What the compiled path needs that the Python one does not: the references as arrays
(:class:`ReferenceTable`) and the plant as its packed kernel arrays
(:meth:`sim_plant.plant.Plant.kernel_snapshot`). A :class:`PreparedCase` holds both for one
plant and trajectory, so tuning and ensembles prepare a case once and run it many times.
Plants whose disturbances are arbitrary callables (the plant's numpy engine) have no compiled
form: :func:`prepare_case` refuses them with a one-line error.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from sim_plant import kernel as plant_kernel
from sim_plant.plant import KernelSnapshot, Plant, envelope_message
from stewart_rt.core.controllers import Controller, control_law_kernel, control_model_kernel, make_controller
from stewart_rt.core.gains import ControllerGains
from stewart_rt.core.geometry import Platform
from stewart_rt.core.kernels import CompiledPulses, euler_from_quaternion_wxyz, pulses_kernel
from stewart_rt.core.kinematics import home_servo_angles
from stewart_rt.core.pwm import PulseMapper
from stewart_rt.core.reference import Reference

# How a compiled run ended (result[0]).
END_OK = 0
END_NON_FINITE_STATE = 1
END_CONTROLLER_FAULT = 2
END_PLANT_ENVELOPE = 3
END_COST_LIMIT = 4

# Slots of the result vector.
R_END, R_LAST, R_COST, R_PLANT_STATUS, R_LEG, R_ELAPSED = range(6)
RESULT_SIZE = 6

# Controller state rows (stewart_rt.core.controllers): e, ė, s, w for telemetry.
_ST_W, _ST_E, _ST_ED, _ST_S = 4, 7, 8, 9


@dataclass(frozen=True)
class ReferenceTable:
    """Every tick's :class:`Reference`, stacked: (rows, 6) and (rows, 6, 6) arrays."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    pose: np.ndarray
    pose_rate: np.ndarray
    jacobian: np.ndarray
    jacobian_dot: np.ndarray
    reachable: np.ndarray  # (rows,) bool
    # The controller's model along these references, per model constants (:meth:`model`).
    models: dict = field(default_factory=dict, compare=False, repr=False)

    def model(self, mode: int, consts: np.ndarray, consts_unit: np.ndarray) -> tuple[np.ndarray, ...]:
        """The control model of every row, (rows, n, 6, 6), (rows, 2, 6) and (rows,) ok: it depends
        on the reference only, so every run over this table shares one computation (a sweep's
        runs differ in gains, plants and seeds, not in references)."""
        adaptive = mode == 5
        key = (adaptive, consts.tobytes(), consts_unit.tobytes() if adaptive else b"")
        hit = self.models.get(key)
        if hit is None:
            mats = np.empty((self.rows, 4 if adaptive else 2, 6, 6))
            vecs = np.empty((self.rows, 2, 6))
            ok = np.empty(self.rows, dtype=np.bool_)
            _model_table(mode, self.pose, self.pose_rate, self.jacobian, self.jacobian_dot, consts, consts_unit,
                         mats, vecs, ok)  # fmt: skip
            # Ensembles call this from several threads: two may compute the same model (equal
            # results, harmless); the eviction and the insert must not interleave.
            with _MODELS_LOCK:
                while len(self.models) >= _MODELS_KEPT:  # 6–12 MB each for 10 s at 1 kHz
                    self.models.pop(next(iter(self.models)))
                hit = self.models.setdefault(key, (mats, vecs, ok))
        return hit

    @classmethod
    def from_references(cls, references: list[Reference]) -> ReferenceTable:
        def stack(name: str) -> np.ndarray:
            return np.ascontiguousarray(np.stack([getattr(r, name) for r in references]), dtype=np.float64)

        return cls(
            q=stack("q"),
            qd=stack("qd"),
            qdd=stack("qdd"),
            pose=stack("pose"),
            pose_rate=stack("pose_rate"),
            jacobian=stack("jacobian"),
            jacobian_dot=stack("jacobian_dot"),
            reachable=np.array([r.reachable for r in references], dtype=bool),
        )

    @property
    def rows(self) -> int:
        return int(self.q.shape[0])

    def reference(self, k: int) -> Reference:
        """Row k as a :class:`Reference` (for resets from Python)."""
        return Reference(
            self.q[k], self.qd[k], self.qdd[k], self.pose[k], self.pose_rate[k], self.jacobian[k],
            self.jacobian_dot[k], bool(self.reachable[k]),
        )  # fmt: skip


@njit(cache=True, nogil=True)
def _model_table(mode, r_pose, r_rate, r_jx, r_jxd, consts, consts_unit, mats, vecs, ok):  # pragma: no cover
    for k in range(r_pose.shape[0]):
        ok[k] = control_model_kernel(mode, r_pose[k], r_rate[k], r_jx[k], r_jxd[k], consts, consts_unit, mats[k],
                                     vecs[k])  # fmt: skip


_MODELS_KEPT = 4  # per table: sweeps use one model (the nominal one), a few at most
_MODELS_LOCK = threading.Lock()

_TABLES: dict[int, tuple[list, ReferenceTable]] = {}  # id(list) → (the list, kept alive so its id stays its own; table)
_TABLES_KEPT = 16


def as_reference_table(references: list[Reference] | ReferenceTable) -> ReferenceTable:
    """The table of ``references``; a list seen recently gives its cached table (stacking 10⁴ rows
    costs about as much as a compiled run, and sweeps pass the same list for every run)."""
    if isinstance(references, ReferenceTable):
        return references
    hit = _TABLES.get(id(references))
    if hit is not None and hit[0] is references and len(references) == hit[1].rows:
        return hit[1]
    table = ReferenceTable.from_references(references)
    if len(_TABLES) >= _TABLES_KEPT:
        _TABLES.pop(next(iter(_TABLES)))
    _TABLES[id(references)] = (references, table)
    return table


@dataclass(frozen=True)
class PreparedCase:
    """One plant, reset at the first reference and read once, in the form the kernel steps.

    ``noise`` is the position noise of every reading after the first, (rows, 6), drawn from the
    plant's seeded generator in the order the Python sensors draw it (zeros without noise).
    """

    platform: Platform
    rate_hz: float
    table: ReferenceTable
    snapshot: KernelSnapshot
    q_meas0: np.ndarray
    noise: np.ndarray
    has_noise: bool
    resolution: float
    latency_s: float
    n_sub: int  # RK4 sub-steps (and their length) of the step after the command lands: dt − frac
    h: float
    delay_ticks: int  # actuation delay = delay_ticks·dt + delay_frac_s, as run_closed_loop splits it
    delay_frac_s: float
    n_sub_frac: int  # sub-steps of the step before the command lands (frac > 0 only)
    h_frac: float
    pulse_calibration: tuple


def _sensor_noise(plant: Plant, rows: int) -> tuple[np.ndarray, bool]:
    """Position noise of readings 1..rows-1 (reading 0 is the one taken at reset), as the plant draws it."""
    cfg = plant.sensor_config
    per = 0
    if cfg.position_noise_std > 0:
        per += 6
    if cfg.pose_tracker:
        per += 3 if cfg.pose_noise_std_m > 0 else 0
        per += 3 if cfg.pose_noise_std_rad > 0 else 0
    noise = np.zeros((rows, 6))
    if cfg.position_noise_std > 0:
        # Generator.normal(0, σ, 6) is 0 + σ·z on the same standard normals, in draw order.
        z = np.random.default_rng(plant.seed).standard_normal((rows, per))
        noise[:] = cfg.position_noise_std * z[:, :6]
        noise[0] = 0.0  # reading 0 was taken by the plant itself
    return noise, cfg.position_noise_std > 0


def prepare_case(
    platform: Platform,
    plant: Plant,
    references: list[Reference] | ReferenceTable,
    rate_hz: float,
    actuation_delay_s: float = 0.0,
) -> PreparedCase:
    """Reset ``plant`` at the first reference, take the first reading, and pack both for the kernel.

    ``actuation_delay_s`` as in ``run_closed_loop``: the command of tick k lands at t_{k+whole} + frac.
    """
    if plant.engine != "numba":
        raise ValueError(
            "engine 'compiled': the plant's disturbances are Python callables (numpy engine); "
            "use MatchedSinusoid / AxialForce (sim_plant.disturbances) or engine='python'"
        )
    sensors = plant.sensor_config
    if sensors.pose_rate_hz > 0 or sensors.position_offset_std > 0:
        raise ValueError(
            "engine 'compiled': a tracker at its own rate and sensor calibration offsets are modelled "
            "by the Python loop only; use engine='python'"
        )
    table = as_reference_table(references)
    dt = 1.0 / rate_hz
    plant.reset(table.pose[0])
    q_meas0 = plant.measure().actuator_positions.copy()
    snap = plant.kernel_snapshot()
    noise, has_noise = _sensor_noise(plant, table.rows)
    # The same split and sub-steps as run_closed_loop and Plant.step.
    whole = math.floor(actuation_delay_s / dt + 1e-9)
    frac = actuation_delay_s - whole * dt
    if frac < 1e-12 * dt:
        frac = 0.0
    rest = dt - frac
    n_sub = max(1, math.ceil(rest / snap.physics_dt - 1e-9))
    n_sub_frac = max(1, math.ceil(frac / snap.physics_dt - 1e-9)) if frac > 0.0 else 1
    if platform.is_rotary:
        calibration = CompiledPulses(PulseMapper(platform, home_servo_angles(platform))).calibration
    else:
        calibration = (np.zeros(6), np.zeros(6), np.ones(6), np.zeros(6), np.zeros(6), 0.0)
    cfg = plant.sensor_config
    return PreparedCase(
        platform=platform,
        rate_hz=float(rate_hz),
        table=table,
        snapshot=snap,
        q_meas0=q_meas0,
        noise=noise,
        has_noise=has_noise,
        resolution=float(cfg.position_resolution),
        latency_s=float(cfg.latency_s),
        n_sub=n_sub,
        h=rest / n_sub,
        delay_ticks=whole,
        delay_frac_s=frac,
        n_sub_frac=n_sub_frac,
        h_frac=frac / n_sub_frac,
        pulse_calibration=calibration,
    )


# Inlined into the loop at numba's IR level: as a call, its 13 arguments (arrays passed as their
# fields, each with a reference count) cost 0.15-0.3 us a tick, a tenth of the plant step.
@njit(cache=True, nogil=True, inline="always")
def _step_plant(
    io, t, h, n_sub, params, params_payload, payload_time, payload, plant_mode, out, info, buffers, result
):  # pragma: no cover - compiled
    """One ``Plant.step`` of n_sub·h from t (the payload goes on at the step's start). Returns
    (status, payload on); on a violation the R_* envelope slots of ``result`` are filled."""
    if not payload and t >= payload_time - 1e-12:
        payload = True
    status = plant_kernel.integrate_with(
        io, t, h, n_sub, params_payload if payload else params, plant_mode, out, info, buffers
    )
    if status != 0:
        result[R_PLANT_STATUS] = status
        result[R_LEG] = info[0]
        result[R_ELAPSED] = t + info[1] * h
    return status, payload


@njit(cache=True, nogil=True)
def closed_loop_kernel(
    r_q, r_qd, r_qdd, m_mats, m_vecs, m_ok,
    mode, gains, vel_hz, pd_force, limit, adapt, st,
    rotary, stiffness, about_ref, p_home, p_pw0, p_gain, p_min, p_max, p_res,
    io, params, params_payload, payload_time, payload_on, plant_mode, q0,
    dt, h, n_sub, delay_ticks, frac, h_frac, n_sub_frac,
    noise, has_noise, resolution, latency,
    itae, scale, cost_limit, record, home_position,
    out_qt, out_qm, out_e, out_ed, out_s, out_w, out_u, out_pw, out_pose, result,
):  # fmt: skip  # pragma: no cover - compiled; held to the Python runner by tests
    """Every tick of one closed-loop run (the loop of ``run_closed_loop``, in the same order).

    ``io``/``params`` are the plant's packed arrays (advanced in place), ``st`` the controller's
    state after its reset (advanced in place). The command of tick k lands at
    t_{k+delay_ticks} + frac: the plant steps ``frac`` on the old command, takes the oldest queued
    one, then steps dt − frac. The sensors see every recorded plant sample (one per step) through
    their latency. With ``record`` the ``out_*`` rows 0..last are written (``out_pose``: the
    plant's true pose relative to home, ``home_position`` its absolute origin there, as
    ``sim_plant.model.pose_from_state``); ``result`` gets the R_* slots.
    """
    rows = r_q.shape[0]
    q_hist = np.empty((2 * rows, 6))  # every Plant.step records one sample (two per tick with frac)
    t_hist = np.empty(2 * rows)
    queue = np.empty((delay_ticks + 1, 6))  # commands computed but not yet applied, oldest at head
    head = 0
    queued = 0
    out = np.zeros((4, 6))
    info = np.zeros(2, dtype=np.int64)
    buffers = plant_kernel.integrate_work()
    u = np.empty(6)
    qm = np.empty(6)
    angles = np.empty(6)
    pw = np.empty(6)
    clamped = np.empty(6, dtype=np.bool_)
    y = io[0:13]
    efforts = io[13:19]
    pending = io[25:31]
    t = 0.0
    n_hist = 1
    t_hist[0] = t
    for i in range(6):
        q_hist[0, i] = q0[i]
    j = 0  # the newest sample old enough for the latency (never moves back)
    running = 0.0
    last = -1
    controlled = -1  # the last row whose control step was recorded
    end = 0
    for k in range(rows):
        q_true = q_hist[n_hist - 1]
        finite = True
        err_sum = 0.0
        for i in range(6):
            e = r_q[k, i] - q_true[i]
            if not math.isfinite(e):
                finite = False
            err_sum += abs(e)
        if not finite:
            end = 1
            break
        w_t = k * dt if itae else 1.0
        running += w_t * err_sum * scale * dt
        if record:
            for i in range(6):
                out_qt[k, i] = q_true[i]
            for i in range(3):
                out_pose[k, i] = y[i] - home_position[i]
            out_pose[k, 3], out_pose[k, 4], out_pose[k, 5] = euler_from_quaternion_wxyz(y[3], y[4], y[5], y[6])
        last = k
        if running > cost_limit:
            end = 4
            break
        if k == rows - 1:
            break
        # read: the sensors at the plant's time now
        now = t_hist[n_hist - 1]
        while j + 1 < n_hist and t_hist[j + 1] <= now - latency + 1e-12:
            j += 1
        for i in range(6):
            x = q_hist[j, i]
            if has_noise:
                x = x + noise[k + 1, i]
            if resolution > 0.0:
                x = np.rint(x / resolution) * resolution
            qm[i] = x
        # update
        control_law_kernel(
            mode, r_q[k], r_qd[k], r_qdd[k], m_ok[k], m_mats[k], m_vecs[k], qm, dt, gains, vel_hz, pd_force, limit,
            adapt, st, u,
        )  # fmt: skip
        ok = True
        for i in range(6):
            if not math.isfinite(u[i]):
                ok = False
        if not ok:
            end = 2
            break
        if rotary:
            for i in range(6):
                base_angle = r_q[k, i] if about_ref else qm[i]
                angles[i] = base_angle + u[i] / stiffness if mode != 0 else r_q[k, i]
            pulses_kernel(angles, p_home, p_pw0, p_gain, p_min, p_max, p_res, pw, clamped)
        # write: queue the command; it reaches the actuators delay_ticks·dt + frac later
        tail = (head + queued) % (delay_ticks + 1)
        for i in range(6):
            queue[tail, i] = pw[i] if rotary else u[i]
        queued += 1
        if frac > 0.0:
            status, payload_on = _step_plant(
                io, t, h_frac, n_sub_frac, params, params_payload, payload_time, payload_on, plant_mode, out, info,
                buffers, result,
            )  # fmt: skip
            if status != 0:
                end = 3
                break
            t = t + frac
            t_hist[n_hist] = t
            for i in range(6):
                q_hist[n_hist, i] = out[0, i]
            n_hist += 1
        if queued > delay_ticks:
            for i in range(6):
                if rotary:
                    pending[i] = queue[head, i]
                else:
                    efforts[i] = queue[head, i]
            head = (head + 1) % (delay_ticks + 1)
            queued -= 1
        status, payload_on = _step_plant(
            io, t, h, n_sub, params, params_payload, payload_time, payload_on, plant_mode, out, info, buffers, result
        )
        if status != 0:
            end = 3
            break
        t = t + (dt - frac)
        t_hist[n_hist] = t
        for i in range(6):
            q_hist[n_hist, i] = out[0, i]
        n_hist += 1
        if record:
            controlled = k
            for i in range(6):
                out_qm[k, i] = qm[i]
                out_e[k, i] = st[_ST_E, i]
                out_ed[k, i] = st[_ST_ED, i]
                out_s[k, i] = st[_ST_S, i]
                out_w[k, i] = st[_ST_W, i]
                out_u[k, i] = u[i]
                if rotary:
                    out_pw[k, i] = pw[i]
    if record and last >= 0 and controlled < last:  # the last row had no control step: NaN, as documented
        for i in range(6):
            out_qm[last, i] = out_e[last, i] = out_ed[last, i] = out_s[last, i] = math.nan
            out_w[last, i] = out_u[last, i] = math.nan
            if rotary:
                out_pw[last, i] = math.nan
    result[R_END] = end
    result[R_LAST] = last
    result[R_COST] = running
    return end


@dataclass
class CompiledRun:
    """What one kernel call produced (arrays (rows, 6) when recorded, else empty). Rows 0..last
    hold the run, with NaN in the control series of a last row that had no control step (and in
    the pulses of a platform without servos); rows after last are left unwritten."""

    end: int
    last: int
    cost: float
    reason: str
    wall_s: float
    q_true: np.ndarray
    q_measured: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray
    s: np.ndarray
    w: np.ndarray
    effort: np.ndarray
    pulses: np.ndarray
    pose_true: np.ndarray  # (rows, 6) the plant's poses relative to home


def loop_controller(controller: Controller, case: PreparedCase) -> Controller:
    """The controller whose kernel arguments a run uses: ``controller`` reset bumplessly at the
    first reading, or (open loop) the step's fallback, as :class:`stewart_rt.core.step.ControlStep` does."""
    if controller.requires_feedback:
        controller.reset(case.q_meas0, case.table.reference(0))
        return controller
    # ControlStep's fallback: never reset; its telemetry describes open-loop ticks.
    return make_controller("open-loop", case.platform, ControllerGains(), controller.rate_hz)


def run_case(
    case: PreparedCase,
    controller: Controller,
    *,
    cost: str = "iae",
    cost_limit: float = math.inf,
    record: bool = True,
) -> CompiledRun:
    """Run ``controller`` over ``case`` in one kernel call (the case is not changed: runs repeat)."""
    platform = case.platform
    dt = 1.0 / case.rate_hz
    rows = case.table.rows
    ctl = loop_controller(controller, case)
    mode, consts, consts_unit, *law_args = ctl.kernel_arguments()
    m_mats, m_vecs, m_ok = case.table.model(mode, consts, consts_unit)
    n = rows if record else 0
    # Not filled: the kernel writes rows 0..last (NaN where a row had no control step), and
    # nobody reads past last. A fill was one more pass over 4.9 MB, 3 % of a 10 s run.
    out = [np.empty((n, 6)) for _ in range(7)]
    out.append(np.empty((n, 6)) if platform.is_rotary else np.full((n, 6), np.nan))  # pulses
    poses = np.empty((n, 6))
    result = np.zeros(RESULT_SIZE)
    snap = case.snapshot
    tb = case.table
    home, pw0, gain, pmin, pmax, res = case.pulse_calibration
    rotary = platform.is_rotary
    stiffness = float(platform.servo.stiffness_nm_per_rad) if rotary else 1.0
    t0 = time.perf_counter()
    closed_loop_kernel(
        tb.q, tb.qd, tb.qdd, m_mats, m_vecs, m_ok,
        mode, *law_args,
        rotary, stiffness, ctl.commands_about_reference, home, pw0, gain, pmin, pmax, res,
        snap.io.copy(), snap.params, snap.params_payload, snap.payload_time_s, snap.payload_on, snap.mode,
        snap.actuator_positions,
        dt, case.h, case.n_sub, case.delay_ticks, case.delay_frac_s, case.h_frac, case.n_sub_frac,
        case.noise, case.has_noise, case.resolution, case.latency_s,
        cost == "itae", platform.arm_length_m if rotary else 1.0, float(cost_limit), record,
        platform.home_absolute_position, *out, poses, result,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    end, last = int(result[R_END]), int(result[R_LAST])
    reason = ""
    if end == END_NON_FINITE_STATE:  # the tick after the last complete one
        reason = f"non-finite state {_tick_at(last + 1, dt)}"
    elif end == END_CONTROLLER_FAULT:
        reason = f"controller {controller.kind} failed (non-finite effort) {_tick_at(last, dt)}"
    elif end == END_PLANT_ENVELOPE:
        msg = envelope_message(platform, int(result[R_PLANT_STATUS]), int(result[R_LEG]), float(result[R_ELAPSED]))
        reason = f"plant envelope {_tick_at(last, dt)}: {msg}"
    elif end == END_COST_LIMIT:
        reason = f"cost passed {cost_limit:.4g} {_tick_at(last, dt)}"
    qt, qm, e, ed, s, w, u, pw = out
    return CompiledRun(end, last, float(result[R_COST]), reason, wall, qt, qm, e, ed, s, w, u, pw, poses)


def _tick_at(k: int, dt: float) -> str:
    return f"at t = {k * dt:.4f} s"
