"""The measured platform pose from measured actuator positions, every tick (SPEC §3 forward kinematics).

Newton iteration on eq. 2.18 / 2.43 seeded at the previous estimate: the pose moves little
between ticks, so one or two steps per tick keep the estimate converged (continuation). The
compiled kernels of :mod:`stewart_rt.reference` (q and J_x at a pose) and
:mod:`stewart_rt.dynamics` (6×6 inverse) do the work, so a tick costs a few µs;
:func:`stewart_rt.kinematics.forward_from_servo_angles` is the readable reference it is tested against.
"""

from __future__ import annotations

import numpy as np

from stewart_rt.dynamics import invert6
from stewart_rt.geometry import Platform
from stewart_rt.reference import reference_kernel


class PoseEstimator:
    """Tracks X from measured q (servo angles or leg lengths) by Newton steps from the last estimate."""

    def __init__(self, platform: Platform, iterations: int = 2, start_pose: np.ndarray | None = None):
        self.iterations = iterations
        self._args = (
            np.ascontiguousarray(platform.base_anchors, dtype=np.float64),
            np.ascontiguousarray(platform.platform_anchors, dtype=np.float64),
            np.ascontiguousarray(platform.servo_beta_rad, dtype=np.float64),
            float(platform.arm_length_m),
            float(platform.rod_length_m),
            float(platform.home_height_m),
            bool(platform.is_rotary),
        )
        self.pose = np.zeros(6) if start_pose is None else np.array(start_pose, dtype=float)
        self.residual = np.inf
        self.valid = False
        self._zero = np.zeros(6)
        self._q = np.empty(6)
        self._scratch = (np.empty(6), np.empty(6))
        self._J = np.empty((6, 6))
        self._Jd = np.empty((6, 6))
        self._Jinv = np.empty((6, 6))

    def reset(self, pose: np.ndarray) -> None:
        self.pose[:] = pose
        self.valid = False

    def update(self, q_measured: np.ndarray) -> np.ndarray:
        """One tick: refine the estimate towards q_measured. ``valid`` says whether it converged."""
        z = self._zero
        for _ in range(self.iterations):
            mask = reference_kernel(self.pose, z, z, *self._args, self._q, *self._scratch, self._J, self._Jd)
            err = q_measured - self._q
            self.residual = float(np.max(np.abs(err)))
            if mask or not invert6(self._J, self._Jinv):
                self.valid = False
                return self.pose
            step = self._Jinv @ err
            if not np.all(np.isfinite(step)):
                self.valid = False
                return self.pose
            self.pose += step
        self.valid = self.residual < 1e-4
        return self.pose
