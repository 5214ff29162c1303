"""Simulated sensors: leg encoders or servo potentiometers, and an optional pose tracker (docs/errata.md).

Each reading is the true value some latency ago, plus Gaussian noise, then quantised. True
velocities are never measured: a controller must estimate them (docs/control.md).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from stewart_rt.core.geometry import Platform


@dataclass(frozen=True)
class SensorConfig:
    """Sensor imperfections. Defaults are ideal: exact positions, no latency, no pose tracker.

    ``position_*`` are in the actuator's units: m for leg encoders, rad for servo potentiometers.
    """

    position_noise_std: float = 0.0
    position_resolution: float = 0.0  # quantisation step; 0 = none
    latency_s: float = 0.0
    pose_tracker: bool = False
    pose_noise_std_m: float = 0.0
    pose_noise_std_rad: float = 0.0
    pose_latency_s: float = 0.0
    #: tracker poses a second (a new one when a 1/rate frame starts); 0 = one with every reading
    pose_rate_hz: float = 0.0
    #: a constant calibration error per actuator, drawn once per plant seed (rms, actuator units)
    position_offset_std: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "position_noise_std",
            "position_resolution",
            "latency_s",
            "pose_noise_std_m",
            "pose_noise_std_rad",
            "pose_latency_s",
            "pose_rate_hz",
            "position_offset_std",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"sensors.{name}: must be a finite number >= 0, got {value!r}")


def realistic_sensors(platform: Platform, pose_tracker: bool = False) -> SensorConfig:
    """Plausible real sensors for a preset.

    * Rotary: the servo's own potentiometer read by a Maestro analog input, 10 bits over the
      ≈ π rad the 500–2500 µs pulse range sweeps (≈ 3.1 mrad a count), ½ count of noise, 1 ms
      latency (one USB frame plus the read request).
    * Prismatic: a 1 µm linear encoder, no noise, no latency.
    * Pose tracker: an optical tracker, 0.1 mm and 1 mrad (1σ), 5 ms latency.
    """
    if platform.is_rotary:
        span = max(c.angle_max_rad - c.angle_min_rad for c in platform.calibration if c.angle_max_rad is not None)
        count = span / 1023.0
        base = SensorConfig(position_noise_std=0.5 * count, position_resolution=count, latency_s=0.001)
    else:
        base = SensorConfig(position_resolution=1e-6)
    if not pose_tracker:
        return base
    return SensorConfig(
        position_noise_std=base.position_noise_std,
        position_resolution=base.position_resolution,
        latency_s=base.latency_s,
        pose_tracker=True,
        pose_noise_std_m=1e-4,
        pose_noise_std_rad=1e-3,
        pose_latency_s=0.005,
    )


@dataclass(frozen=True)
class Measurement:
    """What the sensors report: actuator positions and, with a tracker, the pose.

    ``time_s`` is the plant time of the reading; the values are ``latency_s`` older than it.
    """

    time_s: float
    actuator_positions: np.ndarray  # (6,)
    pose: np.ndarray | None  # (6,) relative to home; None without a tracker or between its frames
    pose_time_s: float | None = None  # the instant ``pose`` shows (about time_s − pose latency)


class SensorModel:
    """Holds a short history of true values and turns it into noisy, quantised, delayed readings.

    ``pose_of_state`` turns a stored plant state vector into a pose, only when a tracker reads it.
    """

    def __init__(self, config: SensorConfig, rng: np.random.Generator, pose_of_state, offsets=None):
        self.config = config
        self.rng = rng
        self.pose_of_state = pose_of_state
        self.offsets = np.zeros(6) if offsets is None else np.asarray(offsets, dtype=float)
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._next_pose_s = -math.inf

    def clear(self) -> None:
        self._history.clear()
        self._next_pose_s = -math.inf

    def record(self, time_s: float, positions: np.ndarray, state: np.ndarray) -> None:
        self._history.append((time_s, positions.copy(), state.copy()))
        keep = max(self.config.latency_s, self.config.pose_latency_s)
        # Drop samples older than the newest one that is at least `keep` old.
        while len(self._history) > 1 and self._history[1][0] <= time_s - keep + 1e-12:
            self._history.popleft()

    def _delayed(self, now: float, latency: float) -> tuple[float, np.ndarray, np.ndarray]:
        """The newest recorded (time, positions, state) at least ``latency`` old."""
        sample = self._history[0]
        for entry in self._history:
            if entry[0] <= now - latency + 1e-12:
                sample = entry
            else:
                break
        return sample

    @staticmethod
    def _quantise(x: np.ndarray, step: float) -> np.ndarray:
        return np.round(x / step) * step if step > 0 else x

    def measure(self, now: float) -> Measurement:
        cfg = self.config
        _, positions, _ = self._delayed(now, cfg.latency_s)
        positions = positions.copy()
        if cfg.position_noise_std > 0:
            positions = positions + self.rng.normal(0.0, cfg.position_noise_std, 6)
        # a calibration error shifts the converted reading, after the sensor's own steps
        positions = self._quantise(positions, cfg.position_resolution) + self.offsets
        pose, seen = None, None
        if cfg.pose_tracker and now >= self._next_pose_s - 1e-12:
            if cfg.pose_rate_hz > 0:  # the tracker's own frame clock, from t = 0
                self._next_pose_s = (math.floor(now * cfg.pose_rate_hz + 1e-9) + 1) / cfg.pose_rate_hz
            seen, _, state = self._delayed(now, cfg.pose_latency_s)
            pose = self.pose_of_state(state)
            if cfg.pose_noise_std_m > 0:
                pose[:3] += self.rng.normal(0.0, cfg.pose_noise_std_m, 3)
            if cfg.pose_noise_std_rad > 0:
                pose[3:] += self.rng.normal(0.0, cfg.pose_noise_std_rad, 3)
        return Measurement(time_s=now, actuator_positions=positions, pose=pose, pose_time_s=seen)
