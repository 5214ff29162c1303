"""Closed-loop runs of a controller against ``sim_plant`` scenarios, with docs/control.md/§7 metrics.

The loop, per tick k at t = k·dt, is the daemon's read → update → write:

- read: ``plant.measure()`` (the plant's sensors, never its true state);
- update: :class:`stewart_rt.core.step.ControlStep`, the same step the daemon's tick runs, on the
  reference X_d, Ẋ_d, Ẍ_d = trajectory(t) → reference_from_pose;
- write: ``plant.apply(...)`` then ``plant.step(dt)``.

Timing (``actuation_delay_s``): the daemon reads at t_k, computes, and its write reaches the
actuators about one tick later, so the command computed from the sample at t_k acts from
t_k + delay on (held until the next one takes over). ``actuation_delay_s = 0`` is the idealised
timing of the thesis's comparison; the CLIs default to one tick (:data:`DEFAULT_ACTUATION_DELAY`).
Measurement latency is the sensors' own ``latency_s`` (:class:`RunConditions`).

On the thesis (prismatic) preset the effort (N) goes to the legs; on the rotary preset the step
turns it into a servo angle command α_base + τ/k (α_d or α_meas, docs/control.md "Servo
command") and a pulse (eq. 2.51); open loop sends
IK → PWM of q_d. A closed-loop tick whose effort is not finite falls back to open loop in the
step (as on the daemon); here it also ends the run as diverged.

The controller sees only ``plant.measure()``. The plant's true state is read only to score the
run. Per-leg errors are reported in metres: leg length on the thesis preset, arc length at the
servo arm tip (r_m·e_α) on the rotary preset, so ``*_m`` keys keep their meaning.
A run that leaves the plant's envelope or turns non-finite ends early with ``diverged = True``.
Chattering metrics (effort TV, HF share, pulse TV) use t ≥ 1 s, the window of the max |e| figure,
so the start-up transient (eq. 4.1 asks for 1.6 m/s at t = 0 from rest) does not swamp them.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from sim_plant import PlantEnvelopeError, SensorConfig, realistic_sensors
from sim_plant.scenarios import SCENARIOS, make_scenario, parse_plant_variants
from stewart_rt.analysis import compiled_runner as cr
from stewart_rt.analysis import metrics
from stewart_rt.config.loader import BusConfig
from stewart_rt.core.controllers import Controller
from stewart_rt.core.estimation import DEFAULT_TRACKER_CORRECTION_S, TrackerFusion
from stewart_rt.core.geometry import Platform
from stewart_rt.core.kinematics import rotation_matrix
from stewart_rt.core.reference import Reference, reference_from_pose
from stewart_rt.core.step import make_control_step

#: The thesis's max |e| per leg (m), docs/control.md table: scenario → controller → 6 values.
THESIS_MAX_ERROR_M: dict[str, dict[str, list[float]]] = {
    "thesis-nominal": {
        "pb-ismc": [1.26e-4, 1.31e-4, 1.92e-4, 3.03e-4, 1.81e-4, 1.62e-4],
        "pb-sismc": [1.43e-5, 1.17e-4, 1.12e-4, 1.26e-4, 1.51e-4, 1.16e-4],
    },
    "thesis-payload": {
        "pb-ismc": [0.0159, 0.0183, 0.0268, 0.0049, 0.0068, 0.0182],
        "pb-sismc": [0.0006, 0.0031, 0.0018, 0.0011, 0.0041, 0.0003],
    },
    "thesis-payload-disturbance": {
        "pb-ismc": [0.1717, 0.0070, 0.1580, 0.0307, 0.0037, 0.0151],
        "pb-sismc": [0.0005, 0.0018, 0.0023, 0.0017, 0.0017, 0.0006],
    },
}
THESIS_TABLE = {"thesis-nominal": "4.3", "thesis-payload": "4.4", "thesis-payload-disturbance": "4.5"}
#: the order ``simulate --controller all`` runs them in
ALL_CONTROLLERS = ("pb-sismc", "pb-ismc", "pid-ct", "pd+", "open-loop")


#: what ``--actuation-delay`` means when not given: the daemon's write lands one tick after its read
DEFAULT_ACTUATION_DELAY = "tick"


def parse_delay(spec: str | float | None, rate_hz: float, what: str = "--actuation-delay") -> float:
    """``"tick"`` (1/rate), ``"N ticks"``-style ``"0.5tick"``/``"2ticks"``, or seconds → seconds ≥ 0."""
    if spec is None:
        return 0.0
    if isinstance(spec, int | float):
        value = float(spec)
    else:
        text = str(spec).strip().lower()
        for suffix in ("ticks", "tick"):
            if text.endswith(suffix):
                head = text[: -len(suffix)].strip()
                try:
                    n = float(head) if head else 1.0
                except ValueError:
                    raise ValueError(f"{what}: expected 'tick', 'N ticks' or seconds, got {spec!r}") from None
                value = n / rate_hz
                break
        else:
            try:
                value = float(text)
            except ValueError:
                raise ValueError(f"{what}: expected 'tick', 'N ticks' or seconds, got {spec!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{what}: must be ≥ 0 s, got {spec!r}")
    return value


@dataclass(frozen=True)
class TrackerSpec:
    """An external pose tracker in the sim (sim_plant's pose sensor) and the fusion that uses it.

    ``rate_hz`` poses a second, each ``latency_s`` old when it arrives, with Gaussian noise
    ``noise_m`` / ``noise_rad`` rms per axis; ``correction_s`` is
    :class:`~stewart_rt.core.estimation.TrackerFusion`'s time constant.
    """

    rate_hz: float
    latency_s: float
    noise_m: float
    noise_rad: float
    correction_s: float = DEFAULT_TRACKER_CORRECTION_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"tracker rate: must be a positive number of Hz, got {self.rate_hz!r}")
        for name in ("latency_s", "noise_m", "noise_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"tracker {name}: must be a finite number ≥ 0, got {v!r}")
        if not (math.isfinite(self.correction_s) and self.correction_s > 0):
            raise ValueError(f"tracker correction: must be a positive number of seconds, got {self.correction_s!r}")

    @classmethod
    def parse(cls, text: str) -> TrackerSpec:
        """``HZ,LATENCY_S,NOISE_M,NOISE_RAD[,CORRECTION_S]``, e.g. ``120,0.01,1e-4,8.7e-4``."""
        try:
            values = [float(x) for x in text.split(",")]
        except ValueError:
            values = []
        if len(values) not in (4, 5):
            raise ValueError(f"--tracker: expected HZ,LATENCY_S,NOISE_M,NOISE_RAD[,CORRECTION_S], got {text!r}")
        return cls(*values)


@dataclass(frozen=True)
class RunConditions:
    """How a run is timed and what the plant and sensors are, beyond the scenario itself.

    ``actuation_delay_s``: command computed at t_k acts from t_k + delay (0 = ideal timing);
    ``measurement_latency_s`` adds to the sensors' latency; ``sensors`` is "scenario" or
    "realistic" (sim_plant.realistic_sensors); ``position_noise_std`` overrides the position noise
    rms (actuator units); ``plant_variants`` are :data:`sim_plant.scenarios.PLANT_VARIANTS` names;
    ``pulse_period_s`` is the RC-servo pulse frame of a rotary plant (unset: the servo model's own,
    3 ms; a Maestro's factory period is 20 ms).
    """

    actuation_delay_s: float = 0.0
    measurement_latency_s: float = 0.0
    sensors: str = "scenario"
    position_noise_std: float | None = None
    plant_variants: tuple[str, ...] = ()
    seed: int = 0
    pulse_period_s: float | None = None
    tracker: TrackerSpec | None = None
    position_offset_std: float | None = None

    def __post_init__(self) -> None:
        if self.position_offset_std is not None and not (
            math.isfinite(self.position_offset_std) and self.position_offset_std >= 0
        ):
            raise ValueError(f"position offset: must be a finite number ≥ 0, got {self.position_offset_std!r}")
        if self.pulse_period_s is not None and not (math.isfinite(self.pulse_period_s) and self.pulse_period_s > 0):
            raise ValueError(f"pulse period: must be a positive number of seconds, got {self.pulse_period_s!r}")
        if self.sensors not in ("scenario", "realistic"):
            raise ValueError(f"sensors: must be 'scenario' or 'realistic', got {self.sensors!r}")
        for name in ("actuation_delay_s", "measurement_latency_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be a finite number ≥ 0, got {v!r}")
        if self.position_noise_std is not None and not (
            math.isfinite(self.position_noise_std) and self.position_noise_std >= 0
        ):
            raise ValueError(f"position noise: must be a finite number ≥ 0, got {self.position_noise_std!r}")
        object.__setattr__(self, "plant_variants", parse_plant_variants(list(self.plant_variants)))

    @property
    def ideal_timing(self) -> bool:
        return self.actuation_delay_s == 0.0 and self.measurement_latency_s == 0.0

    def sensor_config(self, platform: Platform) -> SensorConfig:
        base = realistic_sensors(platform) if self.sensors == "realistic" else SensorConfig()
        cfg = replace(base, latency_s=base.latency_s + self.measurement_latency_s)
        if self.position_noise_std is not None:
            cfg = replace(cfg, position_noise_std=self.position_noise_std)
        if self.position_offset_std is not None:
            cfg = replace(cfg, position_offset_std=self.position_offset_std)
        if self.tracker is not None:
            t = self.tracker
            cfg = replace(
                cfg,
                pose_tracker=True,
                pose_rate_hz=t.rate_hz,
                pose_latency_s=t.latency_s,
                pose_noise_std_m=t.noise_m,
                pose_noise_std_rad=t.noise_rad,
            )
        return cfg

    @property
    def needs_python_loop(self) -> bool:
        """A tracker or sensor calibration offsets: only the Python loop models them."""
        return self.tracker is not None or bool(self.position_offset_std)

    def make_fusion(self, platform: Platform, rate_hz: float) -> TrackerFusion | None:
        """The daemon's tracker fusion for a run with a tracker (the default bus's pose age limit),
        else None. One difference: the sim knows its sensors' latency and passes it; a board's
        is unknown, so the daemon counts it as 0."""
        if self.tracker is None:
            return None
        max_age_s = BusConfig().pose_feedback_max_age_s
        latency_s = self.sensor_config(platform).latency_s
        return TrackerFusion.for_loop(platform, self.tracker.correction_s, max_age_s, rate_hz, latency_s)

    def servo_frame_s(self, platform: Platform) -> float | None:
        """The RC-servo frame the plant will have: ``pulse_period_s``, or the servo model's (rotary only)."""
        if not platform.is_rotary:
            return None
        return self.pulse_period_s if self.pulse_period_s is not None else platform.servo.update_period_s

    def make_plant(self, scenario, platform: Platform):
        options = {}
        if self.pulse_period_s is not None:
            if not platform.is_rotary:
                raise ValueError("pulse period: only a rotary (RC servo) platform has one")
            options["pulse_period_s"] = self.pulse_period_s
        return scenario.make_plant(
            platform, seed=self.seed, sensors=self.sensor_config(platform), variants=self.plant_variants, **options
        )

    def describe(self, platform: Platform) -> dict:
        """The ``simulate --json`` keys that say how the run was timed and what it sensed."""
        cfg = self.sensor_config(platform)
        return {
            "timing": "ideal" if self.ideal_timing else "delayed",
            "actuation_delay_s": self.actuation_delay_s,
            "measurement_latency_s": self.measurement_latency_s,
            "sensors": {
                "kind": self.sensors,
                "position_noise_std": cfg.position_noise_std,
                "position_resolution": cfg.position_resolution,
                "latency_s": cfg.latency_s,
            },
            "plant_variants": list(self.plant_variants),
            "seed": self.seed,
            "pulse_period_s": self.pulse_period_s,
            "position_offset_std": cfg.position_offset_std,
            "tracker": None if self.tracker is None else asdict(self.tracker),
        }

    def label(self) -> str:
        """One line for tables: timing, sensors, variants."""
        timing = "ideal timing" if self.ideal_timing else f"delay {self.actuation_delay_s * 1e3:.3g} ms"
        if self.measurement_latency_s:
            timing += f" + latency {self.measurement_latency_s * 1e3:.3g} ms"
        sens = self.sensors + (f", noise {self.position_noise_std:.3g}" if self.position_noise_std is not None else "")
        plant = "+".join(self.plant_variants) or "as scenario"
        if self.pulse_period_s is not None:
            plant += f", {self.pulse_period_s * 1e3:.3g} ms servo frame"
        if self.position_offset_std:
            sens += f", offsets {self.position_offset_std:.3g}"
        if self.tracker is not None:
            sens += f", tracker {self.tracker.rate_hz:g} Hz"
        return f"{timing}; sensors {sens}; plant {plant}"


class ScenarioError(ValueError):
    """An unknown scenario name, or sim_plant's scenarios missing."""


def scenario_names() -> list[str]:
    return list(SCENARIOS)


def load_scenario(name: str):
    """``sim_plant.scenarios.make_scenario(name)``, with a one-line error for unknown names."""
    names = scenario_names()
    if name not in names:
        raise ScenarioError(f"--scenario: unknown {name!r} (expected one of {', '.join(names)})")
    return make_scenario(name)


def default_rate_hz(platform: Platform) -> float:
    """The loop rate the shipped gains are tuned for: 1 kHz on force legs, 500 Hz on RC servos.

    RC servos latch a new pulse only every few ms (3 ms digital, 20 ms analog; docs/architecture.md), and the
    daemon holds 500 Hz with margin; the thesis's targets are stated at 1 kHz.
    """
    return 500.0 if platform.is_rotary else 1000.0


@dataclass
class RunRecord:
    """Every tick of a run (arrays (n, 6) unless noted), ready for metrics and plots."""

    t: np.ndarray  # (n,)
    q_desired: np.ndarray
    q_true: np.ndarray
    q_measured: np.ndarray
    error: np.ndarray  # q_d − q_true, in actuator units
    e: np.ndarray  # controller's e (from measurements)
    e_dot: np.ndarray
    s: np.ndarray
    w: np.ndarray
    effort: np.ndarray
    pulses: np.ndarray | None
    pose_desired: np.ndarray
    pose_true: np.ndarray


@dataclass
class RunResult:
    scenario: str
    controller: str
    platform: Platform
    rate_hz: float
    duration_s: float
    diverged: bool
    reason: str
    record: RunRecord
    wall_s: float
    aborted: bool = False  # stopped early because the running cost passed ``cost_limit``
    cost: float = math.nan
    extra: dict = field(default_factory=dict)

    @property
    def error_m(self) -> np.ndarray:
        """Per-leg error in metres: leg length, or arc at the servo arm tip (r_m·e)."""
        e = self.record.error
        return e * self.platform.arm_length_m if self.platform.is_rotary else e

    def metrics_json(self) -> dict:
        """The docs/interfaces.md ``simulate --json`` object."""
        r = self.record
        n = r.t.size
        ok = n >= 2
        err = self.error_m

        def legs(x) -> list[float | None]:
            return [float(v) if math.isfinite(v) else None for v in x]

        none6 = [None] * 6
        tm = metrics.tracking_metrics(r.t, err) if ok else {}
        # Chattering is scored after the start-up transient, over the window of the max |e| figure.
        steady = r.t >= 1.0 - 1e-12
        if np.count_nonzero(steady) < 2:
            steady = np.ones_like(r.t, dtype=bool)
        ts, us = r.t[steady], r.effort[steady]
        pos_err, rot_err = pose_errors(r.pose_desired, r.pose_true)
        after = r.t >= 1.0 - 1e-12
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "rate_hz": self.rate_hz,
            "duration_s": self.duration_s,
            "diverged": bool(self.diverged),
            "max_abs_error_after_1s_m": legs(tm["max_abs_error_after_1s"]) if ok else none6,
            "rms_error_m": legs(tm["rms_error"]) if ok else none6,
            "iae_m_s": legs(tm["iae"]) if ok else none6,
            "itae_m_s2": legs(tm["itae"]) if ok else none6,
            "effort_tv_per_s": legs(metrics.total_variation_per_s(ts, us)) if ok else none6,
            "effort_hf_fraction": legs(metrics.high_frequency_fraction(ts, us)) if ok else none6,
            "pulse_tv_us_per_s": (
                legs(metrics.total_variation_per_s(ts, r.pulses[steady])) if (ok and r.pulses is not None) else None
            ),
            "max_pose_error_after_1s": {
                "position_m": float(np.max(pos_err[after])) if np.any(after) else None,
                "rotation_rad": float(np.max(rot_err[after])) if np.any(after) else None,
            },
            "wall_s": self.wall_s,
        }


def pose_errors(pose_desired: np.ndarray, pose_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample position error ‖p − p_d‖ (m) and rotation angle of R_dᵀR (rad)."""
    pos = np.linalg.norm(pose_true[:, :3] - pose_desired[:, :3], axis=1)
    # All samples at once: rotation_matrix broadcasts to (3, 3, n); trace(R_dᵀR) = Σ_ij R_d,ij R_ij.
    Rd = rotation_matrix(*pose_desired[:, 3:6].T)
    R = rotation_matrix(*pose_true[:, 3:6].T)
    c = (np.einsum("ijn,ijn->n", Rd, R) - 1.0) / 2.0
    rot = np.arccos(np.clip(c, -1.0, 1.0))
    return pos, rot


def precompute_references(platform: Platform, trajectory, rate_hz: float, duration_s: float) -> list[Reference]:
    """References for every tick (they depend on the trajectory only): reused across tuning runs."""
    n = round(duration_s * rate_hz)
    dt = 1.0 / rate_hz
    return [reference_from_pose(platform, *trajectory.sample(k * dt)) for k in range(n + 1)]


def run_closed_loop(
    platform: Platform,
    plant,
    controller: Controller,
    references: list[Reference],
    rate_hz: float,
    *,
    scenario: str = "",
    cost: str = "iae",
    cost_limit: float = math.inf,
    record: bool = True,
    actuation_delay_s: float = 0.0,
    engine: str = "python",
    tracker_fusion: TrackerFusion | None = None,
) -> RunResult:
    """Run ``controller`` against ``plant`` (already built) over the precomputed references.

    ``cost`` ("iae" or "itae") is accumulated on the true per-leg error in metres (eq. 3.69
    summed over legs); the run stops early once it passes ``cost_limit`` (exact for PSO, since
    the cost only grows with time). ``actuation_delay_s``: the command computed from the sample
    at t_k acts on the plant from t_k + delay (zero-order hold until the next one); before the
    first command lands the plant holds its reset command (the holding efforts or pulses).
    ``engine`` is "python" (this loop, the readable reference) or "compiled" (the same loop as one
    numba kernel, :mod:`stewart_rt.analysis.compiled_runner`; ``references`` may then also be its
    ReferenceTable). ``tracker_fusion``: the plant's tracker poses correct its actuator readings
    as on the daemon (Python loop only).
    """
    if not (math.isfinite(actuation_delay_s) and actuation_delay_s >= 0):
        raise ValueError(f"actuation_delay_s: must be a finite number ≥ 0, got {actuation_delay_s!r}")
    if engine == "compiled":
        if tracker_fusion is not None:
            raise ValueError("tracker fusion: runs in the Python loop only; use engine='python'")
        return _run_compiled(
            platform, plant, controller, references, rate_hz, scenario, cost, cost_limit, record, actuation_delay_s
        )
    if engine != "python":
        raise ValueError(f"engine: must be 'python' or 'compiled', got {engine!r}")
    dt = 1.0 / rate_hz
    # delay = whole ticks + a fraction of a tick: command k lands at t_{k+whole} + frac.
    whole = math.floor(actuation_delay_s / dt + 1e-9)
    frac = actuation_delay_s - whole * dt
    if frac < 1e-12 * dt:
        frac = 0.0
    pending: deque[tuple[bool, np.ndarray]] = deque()
    n = len(references) - 1
    rotary = platform.is_rotary
    step = make_control_step(platform, controller)
    closed_loop = controller.requires_feedback
    scale = platform.arm_length_m if rotary else 1.0
    rows = n + 1
    buf = {k: np.full((rows, 6), np.nan) for k in ("qd", "qt", "qm", "e", "ed", "s", "w", "u", "pd", "pt")}
    pulses = np.full((rows, 6), np.nan) if rotary else None
    t = np.arange(rows) * dt

    ref0 = references[0]
    plant.reset(ref0.pose)
    meas = plant.measure()
    step.reset(meas.actuator_positions, ref0)
    if tracker_fusion is not None:
        tracker_fusion.reset()
    diverged, reason, aborted = False, "", False
    running = 0.0
    last = -1
    t_wall = time.perf_counter()
    for k in range(rows):
        ref = references[k]
        state = plant.state()
        q_true = state.actuator_positions
        err = ref.q - q_true
        if not np.all(np.isfinite(err)):
            diverged, reason = True, f"non-finite state at t = {k * dt:.4f} s"
            break
        w_t = 1.0 if cost == "iae" else k * dt
        running += w_t * float(np.sum(np.abs(err))) * scale * dt
        if record:
            buf["qd"][k] = ref.q
            buf["qt"][k] = q_true
            buf["pd"][k] = ref.pose
            buf["pt"][k] = state.pose
        last = k
        if running > cost_limit:
            aborted, reason = True, f"cost passed {cost_limit:.4g} at t = {k * dt:.4f} s"
            break
        if k == rows - 1:
            break
        # read
        meas = plant.measure()
        q_meas = meas.actuator_positions
        if tracker_fusion is not None:
            q_meas = tracker_fusion.update(q_meas, meas.time_s, meas.pose, meas.pose_time_s)
        # update
        out = step.update(ref, q_meas, dt, closed_loop=closed_loop)
        if out.fault is not None:
            diverged, reason = True, f"{out.fault} at t = {k * dt:.4f} s"
            break
        # write (it reaches the actuators ``actuation_delay_s`` later)
        if out.pulse_widths_us is not None:
            pending.append((True, out.pulse_widths_us.copy()))
        else:
            pending.append((False, out.effort.copy()))
        try:
            if frac > 0.0:
                plant.step(frac)
            if len(pending) > whole:
                is_pulses, command = pending.popleft()
                if is_pulses:
                    plant.apply(pulse_widths_us=command)
                else:
                    plant.apply(efforts=command)
            plant.step(dt - frac)
        except PlantEnvelopeError as exc:
            diverged, reason = True, f"plant envelope at t = {k * dt:.4f} s: {exc}"
            break
        if record:
            tel = out.controller.telemetry
            buf["qm"][k] = q_meas
            buf["e"][k] = tel.e
            buf["ed"][k] = tel.e_dot
            buf["s"][k] = tel.s
            buf["w"][k] = tel.w
            buf["u"][k] = out.effort
            if pulses is not None and out.pulse_widths_us is not None:
                pulses[k] = out.pulse_widths_us
    wall = time.perf_counter() - t_wall
    m = last + 1 if record else 0
    if record and m >= 2:
        # The last row has no control step; repeat the previous one so every series has n rows.
        for key in ("qm", "e", "ed", "s", "w", "u"):
            if np.isnan(buf[key][m - 1, 0]):
                buf[key][m - 1] = buf[key][m - 2]
        if pulses is not None and np.isnan(pulses[m - 1, 0]):
            pulses[m - 1] = pulses[m - 2]
    rec = RunRecord(
        t=t[:m],
        q_desired=buf["qd"][:m],
        q_true=buf["qt"][:m],
        q_measured=buf["qm"][:m],
        error=buf["qd"][:m] - buf["qt"][:m],
        e=buf["e"][:m],
        e_dot=buf["ed"][:m],
        s=buf["s"][:m],
        w=buf["w"][:m],
        effort=buf["u"][:m],
        pulses=None if pulses is None else pulses[:m],
        pose_desired=buf["pd"][:m],
        pose_true=buf["pt"][:m],
    )
    return RunResult(
        scenario=scenario,
        controller=controller.kind,
        platform=platform,
        rate_hz=rate_hz,
        duration_s=n * dt,
        diverged=diverged,
        reason=reason,
        record=rec,
        wall_s=wall,
        aborted=aborted,
        cost=running if not diverged else math.inf,
    )


def _run_compiled(
    platform, plant, controller, references, rate_hz, scenario, cost, cost_limit, record, actuation_delay_s
) -> RunResult:
    """:func:`run_closed_loop` on the compiled runner, into the same :class:`RunResult`."""
    case = cr.prepare_case(platform, plant, references, rate_hz, actuation_delay_s)
    run = cr.run_case(case, controller, cost=cost, cost_limit=cost_limit, record=record)
    return result_from_compiled(case, controller.kind, run, scenario)


def _read_only(table_rows: np.ndarray) -> np.ndarray:
    """A view of a reference table's rows that a record may share but not change: the table
    serves every run over it (copying both series was 0.2 ms of a 33 ms run)."""
    view = table_rows.view()
    view.flags.writeable = False
    return view


def result_from_compiled(case: cr.PreparedCase, controller: str, run: cr.CompiledRun, scenario: str = "") -> RunResult:
    """A compiled run as a :class:`RunResult` (the compiled kernel does not build Python objects)."""
    platform = case.platform
    dt = 1.0 / case.rate_hz
    rows = case.table.rows
    recorded = run.q_true.shape[0] > 0
    m = run.last + 1 if recorded else 0
    if recorded and m >= 2:
        # The last row has no control step; repeat the previous one so every series has n rows.
        for arr in (run.q_measured, run.e, run.e_dot, run.s, run.w, run.effort, run.pulses):
            if np.isnan(arr[m - 1, 0]):
                arr[m - 1] = arr[m - 2]
    tb = case.table
    rec = RunRecord(
        t=np.arange(m) * dt,
        q_desired=_read_only(tb.q[:m]),
        q_true=run.q_true[:m],
        q_measured=run.q_measured[:m],
        error=tb.q[:m] - run.q_true[:m],
        e=run.e[:m],
        e_dot=run.e_dot[:m],
        s=run.s[:m],
        w=run.w[:m],
        effort=run.effort[:m],
        pulses=run.pulses[:m] if platform.is_rotary else None,
        pose_desired=_read_only(tb.pose[:m]),
        pose_true=run.pose_true[:m],
    )
    diverged = run.end not in (cr.END_OK, cr.END_COST_LIMIT)
    return RunResult(
        scenario=scenario,
        controller=controller,
        platform=platform,
        rate_hz=case.rate_hz,
        duration_s=(rows - 1) * dt,
        diverged=diverged,
        reason=run.reason,
        record=rec,
        wall_s=run.wall_s,
        aborted=run.end == cr.END_COST_LIMIT,
        cost=run.cost if not diverged else math.inf,
    )
