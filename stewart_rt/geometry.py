"""Platform geometry, servo calibration and mass properties (SPEC §2, thesis eq. 1.1a/b).

Pure data: frozen dataclasses over numpy arrays, built from plain mappings. Reading TOML
files is the job of :mod:`stewart_rt.config`; this module never touches the file system.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

ActuatorKind = Literal["rotary", "prismatic"]

#: Anchor angles of SPEC §2, in degrees, legs 1..6 (α_b3 = 150°, not Table 2.1's 180°).
BASE_ANGLES_DEG = (30.0, 90.0, 150.0, 210.0, 270.0, 330.0)
PLATFORM_ANGLES_DEG = (15.0, 105.0, 135.0, 225.0, 255.0, 345.0)
#: Servo arm plane angles β_s, Table 2.2.
SERVO_BETA_DEG = (90.0, 270.0, 210.0, 30.0, 330.0, 150.0)


class GeometryError(ValueError):
    """A platform definition that is not physically meaningful; the message names the key."""


def anchors(radius_m: float, angles_deg: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """Anchor points r[cos α, sin α, 0] on a circle (eq. 1.1a/b). Returns (6, 3)."""
    a = np.radians(np.asarray(angles_deg, dtype=float))
    return np.stack([radius_m * np.cos(a), radius_m * np.sin(a), np.zeros_like(a)], axis=1)


def default_direction(leg_index: int) -> int:
    """Pulse direction of eq. 2.51: + for even leg numbers, − for odd (legs numbered from 1)."""
    return 1 if (leg_index + 1) % 2 == 0 else -1


@dataclass(frozen=True)
class ServoCalibration:
    """One servo's calibration (eq. 2.51): home pulse, rate, direction and limits.

    ``angle_min_rad``/``angle_max_rad`` are absolute arm angles α_s; ``None`` means "the
    angles the pulse range reaches", filled in by :func:`complete_calibration`.
    """

    pw0_us: float = 1500.0
    rate_us_per_rad: float = 2000.0 / math.pi
    direction: int = 1
    pulse_min_us: float = 500.0
    pulse_max_us: float = 2500.0
    angle_min_rad: float | None = None
    angle_max_rad: float | None = None

    def validate(self, where: str) -> None:
        for f in ("pw0_us", "rate_us_per_rad", "pulse_min_us", "pulse_max_us"):
            v = getattr(self, f)
            if not math.isfinite(v):
                raise GeometryError(f"{where}.{f}: must be a finite number, got {v!r}")
        if self.rate_us_per_rad <= 0:
            raise GeometryError(f"{where}.rate_us_per_rad: must be > 0, got {self.rate_us_per_rad}")
        if self.direction not in (-1, 1):
            raise GeometryError(f"{where}.direction: must be +1 or -1, got {self.direction}")
        if not self.pulse_min_us < self.pw0_us < self.pulse_max_us:
            raise GeometryError(
                f"{where}.pw0_us: must lie inside (pulse_min_us, pulse_max_us) = "
                f"({self.pulse_min_us}, {self.pulse_max_us}), got {self.pw0_us}"
            )
        if (
            self.angle_min_rad is not None
            and self.angle_max_rad is not None
            and not self.angle_min_rad < self.angle_max_rad
        ):
            raise GeometryError(f"{where}.angle_min_rad: must be below angle_max_rad")


@dataclass(frozen=True)
class MassProperties:
    """Moving-platform rigid body about its origin (COM at the origin, as eq. 2.62 assumes).

    ``leg_mass_kg`` and ``leg_inertia_kgm2`` are the optional Table 2.3 leg parts, used by the plant.
    """

    mass_kg: float
    inertia_kgm2: tuple[float, float, float]
    upper_leg_mass_kg: float = 0.0
    lower_leg_mass_kg: float = 0.0
    upper_leg_com_from_top_m: float = 0.0
    lower_leg_com_from_base_m: float = 0.0

    @property
    def inertia_matrix(self) -> np.ndarray:
        return np.diag(np.asarray(self.inertia_kgm2, dtype=float))


@dataclass(frozen=True)
class ServoModel:
    """An RC servo's mechanical model, used by the plant and by the effort → pulse map (SPEC §4–5).

    Defaults describe a standard-size metal-gear digital servo (Hitec HS-5645MG class at 6 V:
    12.1 kg·cm ≈ 1.19 N·m stall, 0.18 s/60° ≈ 5.8 rad/s no-load); stiffness is the stall torque
    reached at ≈ 5° of error, the deadband 2 µs, the pulse frame 3 ms (digital servo).
    """

    stall_torque_nm: float = 1.19
    no_load_speed_rad_s: float = 5.8
    stiffness_nm_per_rad: float = 13.6
    damping_nms_per_rad: float = 0.05
    arm_inertia_kgm2: float = 4.0e-5
    deadband_us: float = 2.0
    update_period_s: float = 0.003


@dataclass(frozen=True, eq=False)
class Platform:
    """A 6-DOF Stewart platform: anchors, actuators, calibration, mass (SPEC §2).

    ``home_height_m`` is h0, the base-to-platform-origin height at home. For rotary platforms
    it follows eq. 2.48 and is derived when not given.
    """

    name: str
    actuator: ActuatorKind
    base_anchors: np.ndarray
    platform_anchors: np.ndarray
    servo_beta_rad: np.ndarray
    arm_length_m: float
    rod_length_m: float
    home_height_m: float
    calibration: tuple[ServoCalibration, ...]
    mass: MassProperties
    servo: ServoModel = field(default_factory=ServoModel)
    leg_length_min_m: float = 0.0
    leg_length_max_m: float = math.inf
    max_actuator_effort: float = math.inf
    base_radius_m: float = 0.0
    platform_radius_m: float = 0.0

    @property
    def is_rotary(self) -> bool:
        return self.actuator == "rotary"

    @property
    def characteristic_length_m(self) -> float:
        """Length that scales angular Jacobian columns for the condition number (eq. 2.58)."""
        return self.platform_radius_m or float(np.linalg.norm(self.platform_anchors[0]))

    @property
    def home_absolute_position(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.home_height_m])

    @property
    def effort_limit(self) -> float:
        """Actuator effort bound: stall torque (N·m) for servos, ``max_actuator_effort`` (N) for legs."""
        return self.servo.stall_torque_nm if self.is_rotary else self.max_actuator_effort

    def with_calibration(self, calibration: tuple[ServoCalibration, ...]) -> Platform:
        return replace(self, calibration=calibration)


def home_height_rotary(
    base_anchors: np.ndarray, platform_anchors: np.ndarray, arm_length_m: float, rod_length_m: float
) -> float:
    """Home height h0 (eq. 2.48), the mean over legs (they agree for symmetric designs)."""
    d = platform_anchors - base_anchors
    inside = rod_length_m**2 + arm_length_m**2 - (d[:, 0] ** 2 + d[:, 1] ** 2)
    if np.any(inside <= 0):
        raise GeometryError("rod_length_m: rod and arm are too short to reach the platform anchors")
    h = np.sqrt(inside) - platform_anchors[:, 2] + base_anchors[:, 2]
    return float(np.mean(h))


def complete_calibration(
    calibration: tuple[ServoCalibration, ...], home_angles: np.ndarray
) -> tuple[ServoCalibration, ...]:
    """Fill missing angle limits with the angles the pulse range reaches (inverse of eq. 2.51)."""
    out = []
    for i, c in enumerate(calibration):
        a = home_angles[i] + c.direction * (c.pulse_min_us - c.pw0_us) / c.rate_us_per_rad
        b = home_angles[i] + c.direction * (c.pulse_max_us - c.pw0_us) / c.rate_us_per_rad
        lo, hi = min(a, b), max(a, b)
        out.append(
            replace(
                c,
                angle_min_rad=lo if c.angle_min_rad is None else c.angle_min_rad,
                angle_max_rad=hi if c.angle_max_rad is None else c.angle_max_rad,
            )
        )
        out[-1].validate(f"calibration[{i}]")
    return tuple(out)


# ---------------------------------------------------------------------------
# Building a Platform from a plain mapping (what TOML parses to), with errors naming the key.

_PLATFORM_KEYS = {
    "name",
    "actuator",
    "base_radius_m",
    "platform_radius_m",
    "base_angles_deg",
    "platform_angles_deg",
    "servo_beta_deg",
    "arm_length_m",
    "rod_length_m",
    "home_height_m",
    "leg_length_min_m",
    "leg_length_max_m",
    "max_actuator_effort",
    "mass",
    "servo",
    "calibration",
    "calibration_default",
}


def _number(where: str, v: Any, *, positive: bool = False, allow_inf: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise GeometryError(f"{where}: expected a number, got {type(v).__name__} {v!r}")
    x = float(v)
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise GeometryError(f"{where}: must be finite, got {v!r}")
    if positive and not x > 0:
        raise GeometryError(f"{where}: must be > 0, got {v!r}")
    return x


def _vector(where: str, v: Any, n: int) -> np.ndarray:
    if not isinstance(v, list | tuple) or len(v) != n:
        raise GeometryError(f"{where}: expected a list of {n} numbers, got {v!r}")
    return np.array([_number(f"{where}[{i}]", x) for i, x in enumerate(v)])


def _dataclass_from(cls: type, where: str, data: Any, base: Any = None) -> Any:
    if not isinstance(data, Mapping):
        raise GeometryError(f"{where}: expected a table, got {type(data).__name__}")
    names = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in names:
            raise GeometryError(f"{where}.{key}: unknown key (expected one of {', '.join(sorted(names))})")
        f = names[key]
        if f.type in ("int",) or key == "direction":
            if isinstance(value, bool) or not isinstance(value, int):
                raise GeometryError(f"{where}.{key}: expected an integer, got {value!r}")
            kwargs[key] = value
        elif "tuple" in str(f.type):
            kwargs[key] = tuple(_vector(f"{where}.{key}", value, 3))
        else:
            kwargs[key] = _number(f"{where}.{key}", value, allow_inf=True)
    try:
        return replace(base, **kwargs) if base is not None else cls(**kwargs)
    except TypeError as exc:
        raise GeometryError(f"{where}: {exc}") from None


def platform_from_mapping(data: Mapping[str, Any], where: str = "platform") -> Platform:
    """Build a :class:`Platform` from a mapping (a parsed TOML table). Errors name the key."""
    if not isinstance(data, Mapping):
        raise GeometryError(f"{where}: expected a table")
    for key in data:
        if key not in _PLATFORM_KEYS:
            raise GeometryError(f"{where}.{key}: unknown key (expected one of {', '.join(sorted(_PLATFORM_KEYS))})")
    for key in ("name", "actuator", "base_radius_m", "platform_radius_m", "mass"):
        if key not in data:
            raise GeometryError(f"{where}.{key}: missing")
    actuator = data["actuator"]
    if actuator not in ("rotary", "prismatic"):
        raise GeometryError(f"{where}.actuator: must be 'rotary' or 'prismatic', got {actuator!r}")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise GeometryError(f"{where}.name: must be a non-empty string")

    r_b = _number(f"{where}.base_radius_m", data["base_radius_m"], positive=True)
    r_p = _number(f"{where}.platform_radius_m", data["platform_radius_m"], positive=True)
    base = anchors(r_b, _vector(f"{where}.base_angles_deg", data.get("base_angles_deg", BASE_ANGLES_DEG), 6))
    plat = anchors(
        r_p, _vector(f"{where}.platform_angles_deg", data.get("platform_angles_deg", PLATFORM_ANGLES_DEG), 6)
    )
    beta = np.radians(_vector(f"{where}.servo_beta_deg", data.get("servo_beta_deg", SERVO_BETA_DEG), 6))

    rotary = actuator == "rotary"
    if rotary:
        for key in ("arm_length_m", "rod_length_m"):
            if key not in data:
                raise GeometryError(f"{where}.{key}: missing (required for a rotary platform)")
        r_m = _number(f"{where}.arm_length_m", data["arm_length_m"], positive=True)
        s = _number(f"{where}.rod_length_m", data["rod_length_m"], positive=True)
        h0 = (
            _number(f"{where}.home_height_m", data["home_height_m"], positive=True)
            if "home_height_m" in data
            else home_height_rotary(base, plat, r_m, s)
        )
    else:
        if "home_height_m" not in data:
            raise GeometryError(f"{where}.home_height_m: missing (required for a prismatic platform)")
        r_m = _number(f"{where}.arm_length_m", data.get("arm_length_m", 0.0))
        s = _number(f"{where}.rod_length_m", data.get("rod_length_m", 0.0))
        h0 = _number(f"{where}.home_height_m", data["home_height_m"], positive=True)

    mass = _dataclass_from(MassProperties, f"{where}.mass", data["mass"])
    if not mass.mass_kg > 0:
        raise GeometryError(f"{where}.mass.mass_kg: must be > 0")
    if min(mass.inertia_kgm2) <= 0:
        raise GeometryError(f"{where}.mass.inertia_kgm2: every entry must be > 0")
    servo = _dataclass_from(ServoModel, f"{where}.servo", data.get("servo", {}))
    for f in fields(ServoModel):
        if not getattr(servo, f.name) > 0 and f.name != "deadband_us":
            raise GeometryError(f"{where}.servo.{f.name}: must be > 0")

    default_cal = data.get("calibration_default", {})
    cal_list = data.get("calibration", [{} for _ in range(6)])
    if not isinstance(cal_list, list) or len(cal_list) != 6:
        raise GeometryError(f"{where}.calibration: expected an array of 6 tables (one per servo)")
    cals = []
    for i, entry in enumerate(cal_list):
        base_cal = _dataclass_from(
            ServoCalibration, f"{where}.calibration_default", default_cal, ServoCalibration(direction=1)
        )
        base_cal = replace(base_cal, direction=default_direction(i))
        if "direction" in default_cal:
            base_cal = replace(base_cal, direction=default_cal["direction"])
        c = _dataclass_from(ServoCalibration, f"{where}.calibration[{i}]", entry, base_cal)
        c.validate(f"{where}.calibration[{i}]")
        cals.append(c)

    leg_min = _number(f"{where}.leg_length_min_m", data.get("leg_length_min_m", 0.0))
    leg_max = _number(f"{where}.leg_length_max_m", data.get("leg_length_max_m", math.inf), allow_inf=True)
    if not leg_min < leg_max:
        raise GeometryError(f"{where}.leg_length_min_m: must be below leg_length_max_m")
    effort = _number(
        f"{where}.max_actuator_effort", data.get("max_actuator_effort", math.inf), positive=True, allow_inf=True
    )

    platform = Platform(
        name=name,
        actuator=actuator,
        base_anchors=base,
        platform_anchors=plat,
        servo_beta_rad=beta,
        arm_length_m=r_m,
        rod_length_m=s,
        home_height_m=h0,
        calibration=tuple(cals),
        mass=mass,
        servo=servo,
        leg_length_min_m=leg_min,
        leg_length_max_m=leg_max,
        max_actuator_effort=effort,
        base_radius_m=r_b,
        platform_radius_m=r_p,
    )
    if rotary:
        from stewart_rt.kinematics import home_servo_angles

        platform = platform.with_calibration(complete_calibration(platform.calibration, home_servo_angles(platform)))
    return platform
