"""Controller gain sets: the values per controller and their checks (files: stewart_rt.config.gains_files).

A gains TOML holds top-level metadata and one table per controller::

    name = "thesis-1000hz"
    preset = "thesis"          # the platform it was tuned on
    rate_hz = 1000.0           # the loop rate it was tuned at
    min_rate_hz = 0.0          # refuse below this rate (the thesis set: 50 kHz)
    verified_rate_hz = [1000.0, 1000.0]  # the loop rates it was checked at; refused outside
    verified_pulse_period_s = [0.003, 0.020]  # rotary sets: the RC-servo frames it was checked at
    [pb-sismc]
    kp = 3.0e4                 # a number, or a list of 6 (one per leg)
    ...

Units. Every gain acts in acceleration units and is multiplied by the nominal A_N (docs/control.md
deviation), except PD+ gains with ``pd_units = "force"`` (the thesis's Table 4.2 PD+ gains,
which eq. 3.12 applies directly as forces). Nominal PID: kp [1/s²], kd [1/s], ki [1/s³];
PD+: pd_kp [1/s²], pd_kd [1/s]; super-twisting: k1 [(m/s)^½/s], k2 [m/s³]; ISMC: k3 [m/s²]
(with m read as rad on rotary platforms); st_alpha ∈ (0, 1] (default 1/4) is the share of s/dt
the semi-implicit super-twisting adds to w per tick near the surface, st_gamma ∈ (0, 2)
(default 1) the share of s/dt it feeds back at once there (1 = deadbeat on the nominal model).
``velocity_filter_hz`` is the cut-off of the first-order filter on the backward-difference
velocity estimate (0 = raw difference). pb-sismc-ap also takes ``adapt_rate``, ``payload_max_kg``,
``payload_initial_kg`` (the payload mass the model starts from, kg; a declared payload),
``predict_ticks`` and ``predict_disturbance_hz`` (the cut-off of its predictor's disturbance
estimate, Hz; 0 = off, the shipped sets' value).
The thesis's C1 is not a gain here: it multiplies e − e(0) − ∫ė dt ≡ 0 (docs/control.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

GAIN_VECTORS = ("kp", "kd", "ki", "pd_kp", "pd_kd", "k1", "k2", "k3", "st_alpha", "st_gamma")
CONTROLLER_SECTIONS = ("pb-sismc", "pb-sismc-ap", "pb-ismc", "pid-ct", "pd+", "open-loop")
#: scalar gains besides velocity_filter_hz (pb-sismc-ap), with their defaults
SERVO_COMMANDS = ("measured", "reference")  # the angle an RC servo's command is built on
SCALAR_GAINS = ("adapt_rate", "payload_max_kg", "payload_initial_kg", "predict_ticks", "predict_disturbance_hz")
_SCALAR_DEFAULTS = {
    "adapt_rate": 0.0,
    "payload_max_kg": 0.0,
    "payload_initial_kg": 0.0,
    "predict_ticks": 1.0,
    "predict_disturbance_hz": 0.0,
}
THESIS_SET = "thesis"
THESIS_MIN_RATE_HZ = 50_000.0
#: relative slack on a verified rate range (a loop timed to 1 kHz ± 0.5 % is 1 kHz)
RATE_TOLERANCE = 0.005


class GainsError(ValueError):
    """A gains file or set that cannot be used; the message names the key or the reason."""


@dataclass(frozen=True)
class ControllerGains:
    """One controller's gains, per leg (6,), acceleration units unless ``pd_force_units``."""

    kp: np.ndarray = field(default_factory=lambda: np.zeros(6))
    kd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    ki: np.ndarray = field(default_factory=lambda: np.zeros(6))
    pd_kp: np.ndarray = field(default_factory=lambda: np.zeros(6))
    pd_kd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    k1: np.ndarray = field(default_factory=lambda: np.zeros(6))
    k2: np.ndarray = field(default_factory=lambda: np.zeros(6))
    k3: np.ndarray = field(default_factory=lambda: np.zeros(6))
    st_alpha: np.ndarray = field(default_factory=lambda: np.full(6, 0.25))
    st_gamma: np.ndarray = field(default_factory=lambda: np.ones(6))
    velocity_filter_hz: float = 0.0
    pd_force_units: bool = False
    # pb-sismc-ap only (docs/control.md, "Adaptive, delay-compensated PB-SISMC"):
    adapt_rate: float = 0.0  # γ_m of the payload-mass update m̂⁺ = m̂ + dt γ_m yᵀσ, kg²/(W·s)
    payload_max_kg: float = 0.0  # projection bound: m̂ ∈ [0, payload_max_kg]
    # m̂ at reset: a payload declared to the model (with adapt_rate 0 it stays), kg
    payload_initial_kg: float = 0.0
    predict_ticks: float = 1.0  # prediction horizon of the delay compensation, ticks (0 = none)
    # cut-off of the predictor's disturbance estimate δ̂ (measured minus commanded acceleration), Hz;
    # 0 = predict from the commanded accelerations alone, as if no disturbance acted
    predict_disturbance_hz: float = 0.0
    # RC servos: the angle the effort is added to, α_cmd = α_base + τ/k (docs/control.md,
    # "Servo command"): "measured" (α_meas) or "reference" (α_d: the servo keeps its own stiffness)
    servo_command: str = "measured"

    def packed(self) -> np.ndarray:
        """(10, 6) array in :data:`GAIN_VECTORS` order, for the compiled step."""
        return np.ascontiguousarray(np.stack([getattr(self, k) for k in GAIN_VECTORS]), dtype=np.float64)

    def to_toml_table(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k in GAIN_VECTORS:
            v = getattr(self, k)
            if (k == "st_alpha" and np.all(v == 0.25)) or (k == "st_gamma" and np.all(v == 1.0)):
                continue  # defaults
            if np.any(v != 0):
                out[k] = float(v[0]) if np.all(v == v[0]) else [float(x) for x in v]
        out["velocity_filter_hz"] = float(self.velocity_filter_hz)
        for k in SCALAR_GAINS:
            if getattr(self, k) != _SCALAR_DEFAULTS[k]:
                out[k] = float(getattr(self, k))
        if self.pd_force_units:
            out["pd_units"] = "force"
        if self.servo_command != "measured":
            out["servo_command"] = self.servo_command
        return out


@dataclass(frozen=True)
class Gains:
    """A named gain set: metadata plus one :class:`ControllerGains` per controller."""

    name: str
    preset: str
    rate_hz: float
    controllers: dict[str, ControllerGains]
    min_rate_hz: float = 0.0
    source: str = ""
    #: (lo, hi) loop rates the set was verified at; None: only its tuning rate (``rate_hz``)
    verified_rate_hz: tuple[float, float] | None = None
    #: what the tuner recorded: training and held-out validation figures (free-form table)
    validation: dict = field(default_factory=dict)
    #: (lo, hi) RC-servo pulse periods (s) a rotary set was verified at; None: no claim (refused
    #: for closed loop on an RC-servo board, whose frame changes what the loop can hold)
    verified_pulse_period_s: tuple[float, float] | None = None

    @property
    def verified_range(self) -> tuple[float, float]:
        return self.verified_rate_hz if self.verified_rate_hz is not None else (self.rate_hz, self.rate_hz)

    def verified_at(self, rate_hz: float) -> bool:
        lo, hi = self.verified_range
        return lo * (1 - RATE_TOLERANCE) <= rate_hz <= hi * (1 + RATE_TOLERANCE)

    def verified_at_pulse_period(self, pulse_period_s: float) -> bool:
        if self.verified_pulse_period_s is None:
            return False
        lo, hi = self.verified_pulse_period_s
        return lo * (1 - RATE_TOLERANCE) <= pulse_period_s <= hi * (1 + RATE_TOLERANCE)

    @property
    def frames_text(self) -> str | None:
        """The verified servo frames in words ("2–5 ms", "20 ms"), or None without a claim."""
        if self.verified_pulse_period_s is None:
            return None
        lo, hi = self.verified_pulse_period_s
        return f"{lo * 1e3:g} ms" if lo == hi else f"{lo * 1e3:g}–{hi * 1e3:g} ms"

    def check_pulse_period(self, pulse_period_s: float) -> None:
        """Refuse a rotary set at an RC-servo frame it was not verified at (docs/control.md, "Servo
        frame"): a servo takes one command a frame, so a set tuned with a 3 ms frame can oscillate
        with the Maestro's factory 20 ms."""
        if self.verified_at_pulse_period(pulse_period_s):
            return
        frames = self.frames_text
        claim = "states no servo frame it was verified at"
        if frames is not None:
            claim = f"was verified with a servo frame of {frames} only"
        raise GainsError(
            f"gains {self.name!r} {claim}; refusing them for closed loop with a {pulse_period_s * 1e3:g} ms "
            f"pulse period (set backend.pulse_period_s to a verified frame, or tune a set: "
            f"stewart-rt tune --ensemble single --pulse-period {pulse_period_s:g} ...)"
        )

    def for_controller(self, controller: str) -> ControllerGains:
        if controller == "open-loop":
            return self.controllers.get(controller, ControllerGains())
        if controller not in self.controllers:
            raise GainsError(
                f"gains {self.name!r}: no [{controller}] table (has {', '.join(sorted(self.controllers)) or 'none'})"
            )
        return self.controllers[controller]

    def check_rate(self, rate_hz: float) -> None:
        """Refuse a set below its minimum loop rate (the thesis set: 50 kHz) or outside the rates
        it was verified at (docs/control.md, "Rate-aware gains"): discrete-time gains tuned at one
        rate are not stable at another in general, higher or lower."""
        if rate_hz < self.min_rate_hz:
            raise GainsError(
                f"gains {self.name!r} are continuous-time and diverge below {self.min_rate_hz:g} Hz; "
                f"refusing them at {rate_hz:g} Hz (use a set tuned for this rate, e.g. the shipped default)"
            )
        if self.min_rate_hz == 0.0 and not self.verified_at(rate_hz):
            lo, hi = self.verified_range
            span = f"{lo:g} Hz" if lo == hi else f"{lo:g}–{hi:g} Hz"
            raise GainsError(
                f"gains {self.name!r} were tuned at {self.rate_hz:g} Hz and verified only at {span}; refusing them "
                f"at {rate_hz:g} Hz (tune a set for this rate: stewart-rt tune --rate {rate_hz:g} ...)"
            )

    def with_controller(self, controller: str, gains: ControllerGains) -> Gains:
        return replace(self, controllers={**self.controllers, controller: gains})


def _vector(where: str, value: Any) -> np.ndarray:
    if isinstance(value, bool):
        raise GainsError(f"{where}: expected a number or a list of 6 numbers, got {value!r}")
    if isinstance(value, int | float):
        v = np.full(6, float(value))
    elif isinstance(value, list) and len(value) == 6 and all(isinstance(x, int | float) for x in value):
        v = np.array(value, dtype=float)
    else:
        raise GainsError(f"{where}: expected a number or a list of 6 numbers, got {value!r}")
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise GainsError(f"{where}: gains must be finite and ≥ 0, got {value!r}")
    return v


def controller_gains_from_mapping(where: str, table: Any) -> ControllerGains:
    if not isinstance(table, dict):
        raise GainsError(f"{where}: expected a table")
    known = {f.name for f in fields(ControllerGains)} - {"pd_force_units"} | {"pd_units"}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in known:
            raise GainsError(f"{where}.{key}: unknown key (expected one of {', '.join(sorted(known))})")
        if key in GAIN_VECTORS:
            kwargs[key] = _vector(f"{where}.{key}", value)
            if key == "st_alpha" and np.any((kwargs[key] <= 0) | (kwargs[key] > 1)):
                raise GainsError(f"{where}.st_alpha: must lie in (0, 1], got {value!r}")
            if key == "st_gamma" and np.any((kwargs[key] <= 0) | (kwargs[key] >= 2)):
                raise GainsError(f"{where}.st_gamma: must lie in (0, 2), got {value!r}")
        elif key == "velocity_filter_hz" or key in SCALAR_GAINS:
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < math.inf:
                raise GainsError(f"{where}.{key}: expected a number ≥ 0, got {value!r}")
            if key == "predict_ticks" and value > 4:
                raise GainsError(f"{where}.predict_ticks: must lie in [0, 4], got {value!r}")
            kwargs[key] = float(value)
        elif key == "servo_command":
            if value not in SERVO_COMMANDS:
                raise GainsError(f"{where}.servo_command: must be 'measured' or 'reference', got {value!r}")
            kwargs[key] = value
        elif key == "pd_units":
            if value not in ("acceleration", "force"):
                raise GainsError(f"{where}.pd_units: must be 'acceleration' or 'force', got {value!r}")
            kwargs["pd_force_units"] = value == "force"
    initial, bound = kwargs.get("payload_initial_kg", 0.0), kwargs.get("payload_max_kg", 0.0)
    if initial > 0 and kwargs.get("adapt_rate", 0.0) > 0 and initial > bound:
        raise GainsError(f"{where}.payload_initial_kg: {initial:g} kg exceeds payload_max_kg = {bound:g} kg")
    return ControllerGains(**kwargs)


def _verified_range(data: dict[str, Any], key: str, where: str, unit: str) -> tuple[float, float] | None:
    """``key = [lo, hi]`` with 0 < lo ≤ hi, or None when the file makes no claim."""
    value = data.get(key)
    if value is None:
        return None
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(x, int | float) and not isinstance(x, bool) and x > 0 for x in value)
        or value[0] > value[1]
    ):
        raise GainsError(f"{where}.{key}: expected [lo, hi] with 0 < lo ≤ hi {unit}, got {value!r}")
    return (float(value[0]), float(value[1]))


def gains_from_mapping(data: dict[str, Any], where: str = "gains") -> Gains:
    meta = {"name", "preset", "rate_hz", "min_rate_hz", "verified_rate_hz", "verified_pulse_period_s", "validation"}
    controllers: dict[str, ControllerGains] = {}
    for key, value in data.items():
        if key in meta:
            continue
        if key not in CONTROLLER_SECTIONS:
            raise GainsError(
                f"{where}.{key}: unknown key (expected {', '.join(sorted(meta))} or a controller table "
                f"[{'], ['.join(CONTROLLER_SECTIONS)}])"
            )
        controllers[key] = controller_gains_from_mapping(f"{where}.{key}", value)
    for key in ("name", "preset", "rate_hz"):
        if key not in data:
            raise GainsError(f"{where}.{key}: missing")
    rate = data["rate_hz"]
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0:
        raise GainsError(f"{where}.rate_hz: expected a positive number, got {rate!r}")
    min_rate = data.get("min_rate_hz", 0.0)
    if isinstance(min_rate, bool) or not isinstance(min_rate, int | float) or min_rate < 0:
        raise GainsError(f"{where}.min_rate_hz: expected a number ≥ 0, got {min_rate!r}")
    verified = _verified_range(data, "verified_rate_hz", where, "Hz")
    frames = _verified_range(data, "verified_pulse_period_s", where, "s")
    validation = data.get("validation", {})
    if not isinstance(validation, dict):
        raise GainsError(f"{where}.validation: expected a table")
    return Gains(
        str(data["name"]),
        str(data["preset"]),
        float(rate),
        controllers,
        float(min_rate),
        verified_rate_hz=verified,
        validation=validation,
        verified_pulse_period_s=frames,
    )
