"""The one control step: the *update* phase of read → update → write, shared by the daemon and
the simulator (docs/architecture.md).

Each tick the caller *reads* a measurement (a driver, or the simulated plant's sensors), calls
:meth:`ControlStep.update` with the reference and that measurement, then *writes* what it
returns (pulses or efforts) to the same driver or plant. Everything between the two I/O phases
happens here, once:

1. the controller's effort from the reference and the measured actuator positions
   (docs/control.md), or the open-loop feedforward when the loop is not closed;
2. a closed-loop effort that is not finite, or a controller that raises an arithmetic error,
   falls back to open loop *for this tick* and is reported in :attr:`StepOutput.fault`; what
   follows is the caller's policy (the daemon stays on open loop, a simulation ends the run as
   diverged);
3. on a position servo, the effort becomes a commanded angle α_cmd = α_base + τ/k_servo, α_base
   = α_d or α_meas by the gains key servo_command (docs/control.md, "Servo command");
   open loop commands the reference angles;
4. the commanded angles become pulses by eq. 2.51 (clamped and quantised,
   :class:`stewart_rt.core.kernels.CompiledPulses`).

The step allocates nothing per tick except the controller's effort vector.

:meth:`ControlStep.update_pose` is the daemon's form of the same update: from the shaped desired
pose and its rates to pulses in ONE compiled call (:func:`update_kernel`: eq. 2.18/2.43/2.52–2.57
reference, the control law, the servo command and eq. 2.51), on arrays preallocated at
construction, so the tick pays one dispatch instead of a dozen numpy calls. It gives the same
numbers as the reference generator followed by :meth:`ControlStep.update` (tests/test_step.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from stewart_rt.core.controllers import Controller, control_step_kernel, make_controller, servo_command_angles
from stewart_rt.core.estimation import WORK_ROWS, PoseEstimator, estimate_pose_kernel
from stewart_rt.core.gains import ControllerGains
from stewart_rt.core.geometry import Platform
from stewart_rt.core.kernels import CompiledPulses, pulses_kernel
from stewart_rt.core.kinematics import home_servo_angles
from stewart_rt.core.pwm import PulseMapper
from stewart_rt.core.reference import Reference, ReferenceGenerator, reference_kernel

# Bits of update_kernel's return value above the unreachable-leg mask (bits 0..5).
UPDATE_CLOSED = 1 << 8  # the feedback controller produced the effort
UPDATE_FAULT = 1 << 9  # the feedback controller's effort was not finite: fell back to open loop
UPDATE_PULSES = 1 << 10  # pulses were computed


@njit(cache=True)
def update_kernel(
    pose, pose_rate, pose_acc, base, anchors, beta, r_m, rod, h0, rotary,
    q_meas, have_meas, closed_loop, want_pulses, est_pose, est_iterations, est_work,
    mode, consts, consts_unit, gains, vel_hz, pd_force, limit, adapt, st,
    fb_mode, fb_consts, fb_consts_unit, fb_gains, fb_vel_hz, fb_pd_force, fb_limit, fb_adapt, fb_st,
    stiffness, about_ref, p_home, p_pw0, p_gain, p_min, p_max, p_res,
    dt, r_q, r_qd, r_qdd, r_pose, r_rate, r_jx, r_jxd, effort, angles, pulses, clamped,
):  # fmt: skip  # pragma: no cover - compiled; held to ControlStep.update by tests/test_step.py
    """Pose estimate → reference → controller (or open-loop fallback) → servo command → eq. 2.51
    pulses, in place.

    With ``est_iterations`` > 0 and a reading, the pose estimate ``est_pose`` takes its Newton steps
    on ``q_meas`` first (:func:`~stewart_rt.core.estimation.estimate_pose_kernel`). ``closed_loop``
    (with ``have_meas``) runs the feedback controller on ``q_meas``; otherwise the fallback (mode 0)
    runs on ``q_meas``, or on the reference angles without a reading (written into ``q_meas``), as
    :meth:`ControlStep.update` does. Returns the unreachable-leg mask | UPDATE_* bits.
    """
    if have_meas and est_iterations > 0:
        estimate_pose_kernel(q_meas, est_pose, est_iterations, base, anchors, beta, r_m, rod, h0, rotary, est_work)
    mask = reference_kernel(pose, pose_rate, pose_acc, base, anchors, beta, r_m, rod, h0, rotary,
                            r_q, r_qd, r_qdd, r_jx, r_jxd)  # fmt: skip
    for i in range(6):
        r_pose[i] = pose[i]
        r_rate[i] = pose_rate[i]
    flags = mask
    if not have_meas:
        for i in range(6):
            q_meas[i] = r_q[i]
    closed = closed_loop and have_meas
    if closed:
        control_step_kernel(
            mode, r_q, r_qd, r_qdd, r_pose, r_rate, r_jx, r_jxd, consts, consts_unit, q_meas, dt, gains, vel_hz,
            pd_force, limit, adapt, st, effort,
        )  # fmt: skip
        for i in range(6):
            if not math.isfinite(effort[i]):
                closed = False
        if not closed:
            flags |= UPDATE_FAULT
    if not closed:
        control_step_kernel(
            fb_mode, r_q, r_qd, r_qdd, r_pose, r_rate, r_jx, r_jxd, fb_consts, fb_consts_unit, q_meas, dt, fb_gains,
            fb_vel_hz, fb_pd_force, fb_limit, fb_adapt, fb_st, effort,
        )  # fmt: skip
    else:
        flags |= UPDATE_CLOSED
    if want_pulses:
        for i in range(6):
            base_angle = r_q[i] if about_ref else q_meas[i]
            angles[i] = base_angle + effort[i] / stiffness if closed else r_q[i]
        pulses_kernel(angles, p_home, p_pw0, p_gain, p_min, p_max, p_res, pulses, clamped)
        flags |= UPDATE_PULSES
    return flags


@dataclass
class StepOutput:
    """What one update produced. Arrays are views the next update overwrites."""

    effort: np.ndarray = field(default_factory=lambda: np.zeros(6))  # N (legs) or N·m (servos)
    pulse_widths_us: np.ndarray | None = None  # None: effort-driven plant, or pulses not wanted
    clamped: np.ndarray = field(default_factory=lambda: np.zeros(6, dtype=bool))
    closed_loop: bool = False  # the feedback controller produced this tick's effort
    controller: Controller | None = None  # whose telemetry describes this tick
    fault: str | None = None  # why a closed-loop tick fell back to open loop


class ControlStep:
    """Controller → servo command → pulses for one platform, controller and loop rate.

    ``controller`` runs when the caller closes the loop; ``fallback`` (open loop: IK feedforward)
    runs otherwise. ``pulses`` is the pulse mapper of a platform whose actuators take pulses
    (``None`` for force-driven legs).
    """

    def __init__(
        self,
        platform: Platform,
        controller: Controller,
        fallback: Controller,
        pulses: CompiledPulses | None,
    ):
        if fallback.requires_feedback:
            raise ValueError("fallback: must be an open-loop controller")
        self.platform = platform
        self.controller = controller
        self.fallback = fallback
        self.pulses = pulses
        self._no_clamp = np.zeros(6, dtype=bool)
        self._out = StepOutput()
        # update_pose: everything preallocated, one Reference per reachability sharing the arrays.
        self._geometry = ReferenceGenerator(platform).kernel_args
        q, qd, qdd, pose, rate = (np.zeros(6) for _ in range(5))
        jx, jxd = np.zeros((6, 6)), np.zeros((6, 6))
        self._ref_arrays = (q, qd, qdd, pose, rate, jx, jxd)
        self._refs = (Reference(*self._ref_arrays, False), Reference(*self._ref_arrays, True))
        self._effort = np.zeros(6)
        self._angles = np.zeros(6)
        self._pulses = np.zeros(6)
        self._clamped = np.zeros(6, dtype=np.bool_)
        self._q_meas = np.zeros(6)
        self._targets = (np.zeros(6), np.zeros(6), np.zeros(6))  # one kernel signature, whatever the caller passes
        self._stiffness = float(platform.servo.stiffness_nm_per_rad) if platform.is_rotary else 1.0
        self._about_ref = controller.commands_about_reference  # read once: gains do not change per tick
        if pulses is not None:
            self._calibration = pulses.calibration
        else:  # unused: no pulses on force legs
            self._calibration = (np.zeros(6), np.zeros(6), np.ones(6), np.zeros(6), np.zeros(6), 0.0)
        self._fb_args = fallback.kernel_arguments()
        self._no_estimate = (np.zeros(6), 0, np.zeros((WORK_ROWS, 6)))

    @property
    def closes_loop(self) -> bool:
        """Whether the configured controller uses feedback (open loop never does)."""
        return self.controller.requires_feedback

    def reset(self, q_meas: np.ndarray, ref: Reference) -> None:
        """Bumpless start of the feedback controller from where the actuators are now."""
        self.controller.reset(q_meas, ref)

    def update(
        self,
        ref: Reference,
        q_meas: np.ndarray | None,
        dt: float,
        *,
        closed_loop: bool,
        want_pulses: bool = True,
    ) -> StepOutput:
        """One tick. ``closed_loop`` asks for the feedback controller (it needs ``q_meas``)."""
        out = self._out
        out.fault = None
        closed = closed_loop and q_meas is not None and self.controller.requires_feedback
        effort = None
        if closed:
            assert q_meas is not None  # invariant: closed implies a measurement
            try:
                effort = self.controller.step(ref, q_meas, dt)
                if not np.all(np.isfinite(effort)):
                    raise FloatingPointError("non-finite effort")
            except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
                out.fault = f"controller {self.controller.kind} failed ({exc})"
                closed, effort = False, None
        ctl = self.controller if closed else self.fallback
        if effort is None:
            effort = self.fallback.step(ref, q_meas if q_meas is not None else ref.q, dt)
        out.effort = effort
        out.closed_loop = closed
        out.controller = ctl
        if want_pulses and self.pulses is not None:
            if closed and q_meas is not None:
                base = ref.q if self._about_ref else q_meas
                angles = servo_command_angles(self.platform, base, effort)
            else:
                angles = ref.q
            out.pulse_widths_us, out.clamped = self.pulses(angles)
        else:
            out.pulse_widths_us, out.clamped = None, self._no_clamp
        return out

    def update_pose(
        self,
        pose: np.ndarray,
        pose_rate: np.ndarray,
        pose_acc: np.ndarray,
        q_meas: np.ndarray | None,
        dt: float,
        *,
        closed_loop: bool,
        want_pulses: bool = True,
        estimator: PoseEstimator | None = None,
    ) -> tuple[Reference, StepOutput]:
        """The reference at (X_d, Ẋ_d, Ẍ_d) and :meth:`update` on it, as one compiled call; with an
        ``estimator`` and a reading, that call also runs the estimator's tick (then ``record_tick``).

        The Reference and the output are views of preallocated arrays the next call overwrites.
        """
        out = self._out
        out.fault = None
        closed = closed_loop and q_meas is not None and self.controller.requires_feedback
        qm = self._q_meas
        if q_meas is not None:
            qm[:] = q_meas
        x, xd, xdd = self._targets
        x[:], xd[:], xdd[:] = pose, pose_rate, pose_acc
        wants = want_pulses and self.pulses is not None
        if estimator is not None and q_meas is not None:
            est = (estimator.pose, estimator.iterations, estimator.work)
        else:
            estimator, est = None, self._no_estimate  # no reading: the estimate keeps its last pose
        flags = update_kernel(
            x, xd, xdd, *self._geometry,
            qm, q_meas is not None, closed, wants, *est,
            *self.controller.kernel_arguments(),
            *self._fb_args,
            self._stiffness, self._about_ref, *self._calibration,
            float(dt), *self._ref_arrays, self._effort, self._angles, self._pulses, self._clamped,
        )  # fmt: skip
        if estimator is not None:
            estimator.record_tick()
        ref = self._refs[1 if flags & 0x3F == 0 else 0]
        if flags & UPDATE_FAULT:
            out.fault = f"controller {self.controller.kind} failed (non-finite effort)"
        closed = bool(flags & UPDATE_CLOSED)
        out.effort = self._effort
        out.closed_loop = closed
        out.controller = self.controller if closed else self.fallback
        if flags & UPDATE_PULSES:
            out.pulse_widths_us, out.clamped = self._pulses, self._clamped
        else:
            out.pulse_widths_us, out.clamped = None, self._no_clamp
        return ref, out


def make_control_step(platform: Platform, controller: Controller) -> ControlStep:
    """The step for ``controller``: an open-loop fallback at its rate, and eq. 2.51 pulses on a
    rotary platform (the platform's own calibration about its home angles)."""
    fallback = make_controller("open-loop", platform, ControllerGains(), controller.rate_hz)
    pulses = CompiledPulses(PulseMapper(platform, home_servo_angles(platform))) if platform.is_rotary else None
    return ControlStep(platform, controller, fallback, pulses)
