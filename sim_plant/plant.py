"""The simulated Stewart platform a control loop drives: reset, apply, step, measure (docs/errata.md).

An independent model: it shares geometry (``stewart_rt.core.geometry``/``kinematics``/``pwm``) with
the controller and none of its dynamics. See :mod:`sim_plant.model` for the equations and
docs/sim_plant.md for the defaults and the sub-step choice.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from stewart_rt.core import kinematics as kin
from stewart_rt.core.geometry import Platform, ServoCalibration, ServoModel, complete_calibration
from stewart_rt.core.pwm import PulseMapper

from . import kernel
from .bodies import Payload, platform_body, with_payload
from .disturbances import AxialForce, MatchedSinusoid
from .model import (
    MODE_EFFORT,
    MODE_LIMP,
    MODE_SERVO,
    SERVO_SINGULARITY_COSINE,
    PlantEnvelopeError,
    PlantModel,
    build_model,
    evaluate,
    matrix_from_quaternion_wxyz,
    pose_from_state,
    rk4_step,
    servo_target_for_torque,
    state_from_pose,
)
from .sensors import Measurement, SensorConfig, SensorModel

#: Default physics sub-step per actuator kind (s); see docs/sim_plant.md for the accuracy study.
DEFAULT_PHYSICS_DT_S = {"prismatic": 5.0e-4, "rotary": 5.0e-4}

ActuatorDisturbance = Callable[[float], np.ndarray]
ExternalWrench = Callable[[float, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PlantState:
    """The truth, for evaluation only (a controller must use :meth:`Plant.measure`)."""

    time_s: float
    pose: np.ndarray  # X relative to home
    pose_rate: np.ndarray  # Ẋ (Euler rates)
    twist: np.ndarray  # [v, ω], base frame
    actuator_positions: np.ndarray  # leg lengths (m) or arm angles (rad)
    actuator_velocities: np.ndarray
    efforts: np.ndarray  # actuator efforts acting now (N or N·m), without the matched disturbance


@dataclass(frozen=True)
class KernelSnapshot:
    """The compiled engine's view of a plant, copied: what a compiled loop needs to step it alone.

    ``params`` holds the body in force now, ``params_payload`` the body once the payload is on
    (the same values when there is none or it is already on); the payload goes on at the first
    step starting at or after ``payload_time_s``, as :meth:`Plant.step` does.
    """

    io: np.ndarray  # kernel.IO_LAYOUT: state, command, pending pulses, frame
    params: np.ndarray  # kernel.PARAM_LAYOUT
    params_payload: np.ndarray
    payload_time_s: float
    payload_on: bool
    mode: int  # MODE_*
    physics_dt: float
    time_s: float
    actuator_positions: np.ndarray  # q now (what the sensors record)


def _zero_disturbance(t: float) -> np.ndarray:
    return np.zeros(6)


def _zero_wrench(t: float, pose: np.ndarray) -> np.ndarray:
    return np.zeros(6)


class Plant:
    """A 6-DOF Stewart platform plant: Newton–Euler rigid body, legs or RC servos, sensors.

    ``engine`` is ``"numba"`` (compiled, the default when every disturbance is one of the
    parametric kinds of :mod:`sim_plant.disturbances`), ``"numpy"`` (the readable reference,
    any callables) or ``"auto"``. ``leg_masses`` adds the Table 2.3 legs on the prismatic preset.
    ``pulse_period_s`` is the RC-servo pulse frame the board sends (a servo takes a new pulse only
    once a frame); unset, the servo model's ``update_period_s``.
    ``body_com_offset_m`` moves the platform's own centre of mass (platform frame) and
    ``inertia_scale`` multiplies its inertia: model errors the controller does not know about
    (the plant variants of :mod:`sim_plant.scenarios`).
    """

    def __init__(
        self,
        platform: Platform,
        *,
        seed: int = 0,
        physics_dt: float | None = None,
        payload: Payload | None = None,
        payload_time_s: float = 0.0,
        actuator_disturbance: ActuatorDisturbance | None = None,
        external_wrench: ExternalWrench | None = None,
        servo_calibration: Sequence[ServoCalibration] | None = None,
        servo_model: ServoModel | Sequence[ServoModel] | None = None,
        sensors: SensorConfig | None = None,
        gravity_m_s2: float = 9.81,
        leg_masses: bool = False,
        body_com_offset_m: Sequence[float] = (0.0, 0.0, 0.0),
        inertia_scale: float = 1.0,
        engine: str = "auto",
        pulse_period_s: float | None = None,
    ):
        self.platform = platform
        self.seed = int(seed)
        kind = platform.actuator
        self.physics_dt = float(DEFAULT_PHYSICS_DT_S[kind] if physics_dt is None else physics_dt)
        if not (math.isfinite(self.physics_dt) and self.physics_dt > 0):
            raise ValueError(f"physics_dt: must be a positive number of seconds, got {physics_dt!r}")
        if not math.isfinite(gravity_m_s2):
            raise ValueError(f"gravity_m_s2: must be finite, got {gravity_m_s2!r}")
        if not math.isfinite(payload_time_s):
            raise ValueError(f"payload_time_s: must be finite, got {payload_time_s!r}")
        self.payload = payload
        self.payload_time_s = float(payload_time_s)
        self.sensor_config = sensors if sensors is not None else SensorConfig()

        # The servos' TRUE calibration and mechanics (may differ from what the controller believes).
        if platform.is_rotary:
            self._home_angles = kin.home_servo_angles(platform)
            cal = tuple(servo_calibration) if servo_calibration is not None else platform.calibration
            if len(cal) != 6:
                raise ValueError(f"servo_calibration: expected 6 calibrations, got {len(cal)}")
            cal = complete_calibration(cal, self._home_angles)
            self.servo_calibration = cal
            self._pulse_map = PulseMapper(platform.with_calibration(cal), self._home_angles, resolution_us=0.0)
            self._angle_min = np.array([c.angle_min_rad for c in cal])
            self._angle_max = np.array([c.angle_max_rad for c in cal])
            rates = np.array([c.rate_us_per_rad for c in cal])
        else:
            if servo_calibration is not None:
                raise ValueError("servo_calibration: only a rotary platform has servos")
            self._home_angles = None
            self.servo_calibration = None
            self._pulse_map = None
            rates = np.ones(6)
        if servo_model is None:
            models = (platform.servo,) * 6
        elif isinstance(servo_model, ServoModel):
            models = (servo_model,) * 6
        else:
            models = tuple(servo_model)
            if len(models) != 6 or not all(isinstance(m, ServoModel) for m in models):
                raise ValueError("servo_model: expected a ServoModel or a sequence of 6 ServoModels")
        self.servo_models = models

        if not (math.isfinite(inertia_scale) and inertia_scale > 0):
            raise ValueError(f"inertia_scale: must be a positive number, got {inertia_scale!r}")
        self._base_body = platform_body(platform.mass, body_com_offset_m, inertia_scale)
        self._model: PlantModel = build_model(platform, self._base_body, models, rates, gravity_m_s2, leg_masses)

        self._disturbance_fn = actuator_disturbance or _zero_disturbance
        self._wrench_fn = external_wrench or _zero_wrench
        parametric = (actuator_disturbance is None or isinstance(actuator_disturbance, MatchedSinusoid)) and (
            external_wrench is None or isinstance(external_wrench, AxialForce)
        )
        if engine == "auto":
            engine = "numba" if parametric else "numpy"
        if engine not in ("numba", "numpy"):
            raise ValueError(f"engine: must be 'auto', 'numba' or 'numpy', got {engine!r}")
        if engine == "numba" and not parametric:
            raise ValueError(
                "engine 'numba' needs a MatchedSinusoid disturbance and an AxialForce wrench "
                "(sim_plant.disturbances); use engine='numpy' for other callables"
            )
        self.engine = engine
        self._pack_kernel_arrays(actuator_disturbance, external_wrench)

        self._rng = np.random.default_rng(self.seed)
        # calibration offsets belong to the sensors, not to a run: their own stream, kept over resets
        std = self.sensor_config.position_offset_std
        self._sensor_offsets = np.random.default_rng([self.seed, 0x0FF5E7]).normal(0.0, std, 6) if std > 0 else None
        self._sensors = SensorModel(self.sensor_config, self._rng, self._pose_of_state, self._sensor_offsets)
        self._mode = MODE_LIMP
        # State and command, packed for the kernel: y, efforts, targets (rad), pending pulses (µs), frame.
        self._io = np.zeros(kernel.IO_SIZE)
        io = kernel.views(self._io, kernel.IO_LAYOUT)
        self._y, self._efforts, self._targets = io["y"], io["efforts"], io["targets"]
        self._pending, self._frame = io["pending"], io["frame"]
        # The pulse frame is the board's (docs/sim_plant.md: a Maestro sends every 20 ms by factory
        # default); without one, the servo model's own update period.
        frame_s = models[0].update_period_s if pulse_period_s is None else pulse_period_s
        if not (math.isfinite(frame_s) and frame_s > 0):
            raise ValueError(f"pulse_period_s: must be a positive number of seconds, got {pulse_period_s!r}")
        self.pulse_period_s = float(frame_s)
        self._frame[1] = self.pulse_period_s
        self._out = np.zeros((4, 6))
        self._q, self._q_dot, self._q_ddot, self._tau = self._out
        self._info = np.zeros(2, dtype=np.int64)
        self._eval_buffers: tuple | None = None  # for _evaluate_compiled, made at first use
        self._eval_out = np.zeros((4, 6))
        self._time = 0.0
        self._payload_on = False
        self.reset(np.zeros(6))

    # ------------------------------------------------------------------ set-up helpers

    def _pack_kernel_arrays(self, disturbance, wrench) -> None:
        m = self._model
        pf = self.platform
        self._params = np.zeros(kernel.PARAMS_SIZE)
        v = kernel.views(self._params, kernel.PARAM_LAYOUT)
        prm = v["prm"]
        prm[kernel.P_ROTARY] = 1.0 if pf.is_rotary else 0.0
        prm[kernel.P_ARM] = pf.arm_length_m
        prm[kernel.P_ROD] = pf.rod_length_m
        prm[kernel.P_GRAVITY] = m.gravity_m_s2
        prm[kernel.P_LEG_MU] = m.leg_upper_mass_kg
        prm[kernel.P_LEG_ML] = m.leg_lower_mass_kg
        prm[kernel.P_LEG_LU] = m.leg_upper_com_from_top_m
        prm[kernel.P_LEG_LL] = m.leg_lower_com_from_base_m
        prm[kernel.P_LEG_IT] = m.leg_transverse_inertia_kgm2
        prm[kernel.P_LMIN] = pf.leg_length_min_m
        prm[kernel.P_LMAX] = pf.leg_length_max_m if math.isfinite(pf.leg_length_max_m) else 1e300
        prm[kernel.P_SINGULAR] = SERVO_SINGULARITY_COSINE
        self._prm = prm
        self._inertia_body = v["inertia_body"]
        self._set_body(self._base_body)
        self._servo_table = v["servo"]
        self._servo_table[:] = np.stack(
            [
                m.servo_stiffness,
                m.servo_damping,
                m.servo_stall_torque,
                m.servo_no_load_speed,
                m.servo_deadband_rad,
                m.arm_inertia_kgm2,
            ]
        )
        self._base, self._anchors, self._beta = v["base"], v["anchors"], v["beta"]
        self._base[:] = pf.base_anchors
        self._anchors[:] = pf.platform_anchors
        self._beta[:] = np.stack([np.cos(pf.servo_beta_rad), np.sin(pf.servo_beta_rad)])
        self._pulse_table = v["pulse"]
        self._pulse_table[kernel.PULSE_GAIN] = 1.0
        if self._pulse_map is not None:
            mp = self._pulse_map
            self._pulse_table[:] = np.stack(
                [mp.home_angles_rad, mp.pw0_us, mp.direction * mp.rate_us_per_rad, mp.pulse_min_us,
                 mp.pulse_max_us, self._angle_min, self._angle_max]
            )  # fmt: skip
        self._dist = v["dist"]
        if isinstance(disturbance, MatchedSinusoid):
            self._dist[:] = np.array(
                [[disturbance.offset], [disturbance.amplitude], [disturbance.omega_rad_s], [disturbance.phase_rad]]
            )
        self._wrench = v["wrench"]
        if isinstance(wrench, AxialForce):
            self._wrench[6:9] = wrench.axis_body
            self._wrench[9:13] = (wrench.offset_n, wrench.amplitude_n, wrench.omega_rad_s, wrench.phase_rad)

    def _pose_of_state(self, y: np.ndarray) -> np.ndarray:
        return pose_from_state(self.platform, y)

    def _set_body(self, body) -> None:
        self._model = self._model.with_body(body)
        self._prm[kernel.P_MASS] = body.mass_kg
        self._prm[kernel.P_COM : kernel.P_COM + 3] = body.com_m
        self._inertia_body[:] = body.inertia_origin_kgm2

    def _update_payload(self) -> None:
        if self.payload is not None and not self._payload_on and self._time >= self.payload_time_s - 1e-12:
            self._set_body(with_payload(self._base_body, self.payload))
            self._payload_on = True

    # ------------------------------------------------------------------ the control-loop API

    @property
    def time_s(self) -> float:
        return self._time

    @property
    def model(self) -> PlantModel:
        """The physical parameters in force now (payload included once attached)."""
        return self._model

    def reset(self, pose, pose_rate=None) -> None:
        """Put the platform at ``pose`` (relative to home), time 0, at rest (or at ``pose_rate``).

        The actuators start in equilibrium: legs push the holding forces, servos hold targets that
        give the holding torques, so a plant left alone stays put. Raises PlantEnvelopeError if
        the pose is outside the envelope.
        """
        pose = kin.as_pose(pose)
        twist = np.zeros(6) if pose_rate is None else kin.pose_rate_to_twist(pose, kin.as_pose(pose_rate))
        self._time = 0.0
        self._payload_on = False
        self._set_body(self._base_body)
        self._update_payload()
        self._y[:] = state_from_pose(self.platform, pose, twist)
        self._rng = np.random.default_rng(self.seed)
        self._sensors = SensorModel(self.sensor_config, self._rng, self._pose_of_state, self._sensor_offsets)
        self._frame[0] = 0.0
        self._describe_now(check_only=True)
        holding = self.static_efforts()
        if self.platform.is_rotary:
            m = self._model
            self._targets[:] = servo_target_for_torque(self._q, holding, m.servo_stiffness, m.servo_deadband_rad)
            self._pending[:] = self._pulse_map.raw_pulses(self._targets)
            self._mode = MODE_SERVO
        else:
            self._efforts[:] = holding
            self._mode = MODE_EFFORT
        self._describe_now()
        self._sensors.record(self._time, self._q, self._y)

    def apply(self, efforts=None, pulse_widths_us=None) -> None:
        """Command the actuators: ``efforts`` (N per leg, or N·m on each servo shaft, bypassing
        the servo loop) or ``pulse_widths_us`` (RC servos; the target takes effect at the next
        pulse frame, through the servos' own calibration). Exactly one."""
        if (efforts is None) == (pulse_widths_us is None):
            raise ValueError("apply: give exactly one of efforts or pulse_widths_us")
        if efforts is not None:
            e = np.asarray(efforts, dtype=float)
            if e.shape != (6,) or not np.all(np.isfinite(e)):
                raise ValueError(f"efforts: expected 6 finite numbers, got {efforts!r}")
            self._efforts[:] = e
            self._mode = MODE_EFFORT
            return
        if not self.platform.is_rotary:
            raise ValueError("pulse_widths_us: the prismatic platform takes efforts, not pulses")
        pw = np.asarray(pulse_widths_us, dtype=float)
        if pw.shape != (6,) or not np.all(np.isfinite(pw)):
            raise ValueError(f"pulse_widths_us: expected 6 finite numbers, got {pulse_widths_us!r}")
        self._pending[:] = pw  # converted through the true calibration when the next frame latches it
        if self._mode != MODE_SERVO:
            self._targets[:] = self._q  # a servo waking up holds where it is until its next frame
        self._mode = MODE_SERVO

    def relax(self) -> None:
        """Servos limp / legs unpowered: no actuator effort until the next :meth:`apply`."""
        self._mode = MODE_LIMP

    def step(self, dt: float) -> None:
        """Advance by ``dt`` seconds in ceil(dt/physics_dt) equal RK4 sub-steps.

        Raises PlantEnvelopeError (the state stays at the start of the step) if the platform
        leaves the envelope; never returns a non-finite state.
        """
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a positive number of seconds, got {dt!r}")
        self._update_payload()
        n_sub = max(1, math.ceil(dt / self.physics_dt - 1e-9))
        h = dt / n_sub
        try:
            if self.engine == "numba":
                self._integrate_numba(h, n_sub)
            else:
                self._integrate_numpy(h, n_sub)
        except PlantEnvelopeError:
            self._describe_now()  # both engines leave the state at the start of the step
            raise
        self._time = self._time + dt
        self._sensors.record(self._time, self._q, self._y)

    def measure(self) -> Measurement:
        """Sensor readings now: noisy, quantised, delayed actuator positions (and pose, if tracked)."""
        return self._sensors.measure(self._time)

    def state(self) -> PlantState:
        """The true state, for evaluation only."""
        pose = pose_from_state(self.platform, self._y)
        twist = self._y[7:13].copy()
        T = kin.euler_rate_matrix(*pose[3:6])
        pose_rate = np.concatenate([twist[:3], np.linalg.solve(T, twist[3:])])
        return PlantState(
            time_s=self._time,
            pose=pose,
            pose_rate=pose_rate,
            twist=twist,
            actuator_positions=self._q.copy(),
            actuator_velocities=self._q_dot.copy(),
            efforts=self._tau.copy(),
        )

    def kernel_snapshot(self) -> KernelSnapshot:
        """A copy of the packed arrays the compiled engine steps (engine "numba" only)."""
        if self.engine != "numba":
            raise ValueError("kernel_snapshot: needs the compiled engine (parametric disturbances only)")
        params_payload = self._params.copy()
        if self.payload is not None and not self._payload_on:
            body = with_payload(self._base_body, self.payload)
            v = kernel.views(params_payload, kernel.PARAM_LAYOUT)
            v["prm"][kernel.P_MASS] = body.mass_kg
            v["prm"][kernel.P_COM : kernel.P_COM + 3] = body.com_m
            v["inertia_body"][:] = body.inertia_origin_kgm2
        return KernelSnapshot(
            io=self._io.copy(),
            params=self._params.copy(),
            params_payload=params_payload,
            payload_time_s=self.payload_time_s if self.payload is not None else math.inf,
            payload_on=self._payload_on,
            mode=int(self._mode),
            physics_dt=self.physics_dt,
            time_s=self._time,
            actuator_positions=self._q.copy(),
        )

    # ------------------------------------------------------------------ extras for tests and feed-forward

    def accelerations(self) -> tuple[np.ndarray, np.ndarray]:
        """(twist rate [v̇, ω̇], actuator accelerations q̈) at the current state and command."""
        self._describe_now()
        return self._xi_dot.copy(), self._q_ddot.copy()

    def static_efforts(self, pose=None) -> np.ndarray:
        """Actuator efforts that hold the platform at rest at ``pose`` (default: where it is) against
        gravity, payload and leg weight: τ with J_aᵀ τ = −G (docs/errata.md), found from the model's own
        right-hand side (external wrench and disturbance excluded)."""
        y = self._y.copy() if pose is None else state_from_pose(self.platform, kin.as_pose(pose))
        y[7:13] = 0.0
        zero = np.zeros(6)
        if self.engine == "numba":
            # The compiled equations (the engines agree to 1e-11): seven numpy evaluations made
            # every reset about 5 ms, twice per simulated run.
            params = self._params.copy()
            v = kernel.views(params, kernel.PARAM_LAYOUT)
            v["dist"][:] = 0.0
            v["wrench"][:] = 0.0
            io = np.zeros(kernel.IO_SIZE)

            def accel(tau: np.ndarray) -> np.ndarray:
                io[:13], io[kernel.IO_LAYOUT["efforts"][0] : kernel.IO_LAYOUT["efforts"][0] + 6] = y, tau
                status, y_dot = self._evaluate_compiled(io, params, MODE_EFFORT)
                if status != kernel.STATUS_OK:  # outside the envelope: the numpy model says where
                    return evaluate(self._model, y, MODE_EFFORT, tau, zero, zero, zero).twist_dot
                return y_dot[7:13].copy()

        else:

            def accel(tau: np.ndarray) -> np.ndarray:
                return evaluate(self._model, y, MODE_EFFORT, tau, zero, zero, zero).twist_dot

        a0 = accel(zero)
        columns = np.column_stack([accel(np.eye(6)[k]) - a0 for k in range(6)])
        return np.linalg.solve(columns, -a0)

    def energy(self) -> float:
        """Total mechanical energy (J): rigid body, legs, servo arms, gravity. For conservation checks."""
        from .model import leg_energy

        m = self._model
        y = self._y
        R = matrix_from_quaternion_wxyz(y[3:7])
        c = R @ m.body.com_m
        I_O = R @ m.body.inertia_origin_kgm2 @ R.T
        v, w = y[7:10], y[10:13]
        ke = 0.5 * m.body.mass_kg * v @ v + m.body.mass_kg * v @ np.cross(w, c) + 0.5 * w @ I_O @ w
        pe = m.body.mass_kg * m.gravity_m_s2 * (y[2] + c[2])
        ke += 0.5 * float(np.sum(m.arm_inertia_kgm2 * self._q_dot**2))
        leg_ke, leg_pe = leg_energy(m, y)
        return float(ke + pe + leg_ke + leg_pe)

    # ------------------------------------------------------------------ engines

    def _evaluate_compiled(self, io: np.ndarray, params: np.ndarray, mode: int, t: float = 0.0):
        """(status, ẏ) of the compiled equations at ``io``'s state and command; q, q̇, q̈, τ land in
        ``self._eval_out``. A step of zero sub-steps: its describe pass alone, through the same
        compiled function as every step (a second entry point would cost seconds of first compile)."""
        if self._eval_buffers is None:
            self._eval_buffers = kernel.integrate_work()
        info = np.zeros(2, dtype=np.int64)
        status = kernel.integrate_with(io, t, 0.0, 0, params, int(mode), self._eval_out, info, self._eval_buffers)
        return status, self._eval_buffers[1][0]

    def _describe_now(self, check_only: bool = False) -> None:
        """Evaluate the equations at the current state (fills q, q̇, q̈, τ; checks the envelope)."""
        if self.engine == "numba":
            status, y_dot = self._evaluate_compiled(self._io.copy(), self._params, self._mode, self._time)
            if status == kernel.STATUS_OK:  # else the numpy model below raises with the details
                out = self._eval_out
                self._q[:], self._q_dot[:], self._q_ddot[:] = out[0], out[1], out[2]
                if not check_only:
                    self._tau[:] = out[3]
                self._xi_dot = y_dot[7:13].copy()
                return
        pose = pose_from_state(self.platform, self._y)
        ev = evaluate(
            self._model,
            self._y,
            self._mode,
            self._efforts,
            self._targets,
            self._disturbance_fn(self._time),
            self._wrench_fn(self._time, pose),
        )
        self._q[:], self._q_dot[:], self._q_ddot[:] = ev.q, ev.q_dot, ev.q_ddot
        if not check_only:
            self._tau[:] = ev.efforts
        self._xi_dot = ev.twist_dot

    def _integrate_numba(self, h: float, n_sub: int) -> None:
        status = kernel.integrate(self._io, self._time, h, n_sub, self._params, self._mode, self._out, self._info)
        if status != kernel.STATUS_OK:
            raise PlantEnvelopeError(self._status_message(status, int(self._info[0]), self._info[1] * h))

    def _integrate_numpy(self, h: float, n_sub: int) -> None:
        y = self._y.copy()
        targets, frame = self._targets.copy(), self._frame.copy()
        t0 = self._time
        t = t0
        for k in range(n_sub):
            if self._mode == MODE_SERVO and t >= frame[0] - 1e-12:
                targets[:] = self._latched_targets()
                while frame[0] <= t + 1e-12:
                    frame[0] += frame[1]
            y, _ = rk4_step(
                self._model, y, t, h, self._mode, self._efforts, targets, self._disturbance_fn, self._wrench_fn
            )
            t = t0 + (k + 1) * h
        pose = pose_from_state(self.platform, y)
        ev = evaluate(
            self._model, y, self._mode, self._efforts, targets, self._disturbance_fn(t), self._wrench_fn(t, pose)
        )
        self._y[:], self._targets[:], self._frame[:] = y, targets, frame
        self._q[:], self._q_dot[:], self._q_ddot[:], self._tau[:] = ev.q, ev.q_dot, ev.q_ddot, ev.efforts

    def _latched_targets(self) -> np.ndarray:
        """Targets the servos take from the pending pulses (the numpy twin of ``kernel._latch``)."""
        mp = self._pulse_map
        pw = np.clip(self._pending, mp.pulse_min_us, mp.pulse_max_us)
        return np.clip(mp.to_angles(pw), self._angle_min, self._angle_max)

    def _status_message(self, status: int, leg: int, elapsed: float) -> str:
        return envelope_message(self.platform, status, leg, self._time + elapsed)


def envelope_message(platform: Platform, status: int, leg: int, time_s: float) -> str:
    """The one-line reason for a ``kernel.STATUS_*`` envelope violation on leg ``leg`` (0-based) at ``time_s``."""
    pf = platform
    when = f"at t ≈ {time_s:.4f} s"
    if status == kernel.STATUS_LEG_SHORT:
        return f"leg {leg + 1} below its stroke (leg_length_min_m {pf.leg_length_min_m} m) {when}"
    if status == kernel.STATUS_LEG_LONG:
        return f"leg {leg + 1} beyond its stroke (leg_length_max_m {pf.leg_length_max_m} m) {when}"
    if status == kernel.STATUS_ROD_OPEN:
        return f"rod cannot close on leg {leg + 1}: the arm tip cannot reach the platform joint {when}"
    if status == kernel.STATUS_SERVO_SINGULAR:
        return f"servo {leg + 1} at a singularity: its rod is tangent to the arm's circle {when}"
    return f"plant state is not finite (the integration diverged) {when}"
