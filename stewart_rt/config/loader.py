"""The one config loader: TOML files → typed, validated dataclasses. Errors name the key.

Edge module (reads files). Core modules take the resulting dataclasses and never import this.

A daemon config file has the tables ``[platform]``, ``[backend]``, ``[loop]``, ``[controller]``,
``[safety]``, ``[bus]`` and ``[log]``; every key is optional. ``[platform]`` either names a
shipped preset (``preset = "rotary"``) and overrides keys of it, or defines a platform in full.
"""

from __future__ import annotations

import math
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from stewart_rt.config.platform_table import platform_from_mapping
from stewart_rt.core.controllers import CONTROLLERS, FEEDBACK_CONTROLLERS
from stewart_rt.core.estimation import DEFAULT_TRACKER_CORRECTION_S
from stewart_rt.core.geometry import GeometryError, Platform
from stewart_rt.core.safety import SafetyConfig
from stewart_rt.core.tool import ToolFrame

PRESETS = ("rotary", "thesis")
#: The backend registry: the names ``[backend] kind`` takes. ``drivers.make_driver`` maps each to
#: its driver class (a test keeps the two equal); the CLI's ``--backend`` choices read this.
BACKENDS = ("sim", "maestro", "ssc32", "dynamixel")

#: The fastest loop the daemon accepts: the tick (≈50–100 µs) plus the simulated plant (up to
#: ≈300 µs) must fit in a period with room to spare on a small 2-core machine.
MAX_LOOP_RATE_HZ = 2000.0


class ConfigError(ValueError):
    """A config problem. The message starts with the dotted key that is wrong."""


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file, turning syntax errors into a one-line :class:`ConfigError`."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: malformed TOML: {exc}") from None


def preset_mapping(name: str) -> dict[str, Any]:
    """The parsed TOML of a shipped preset."""
    if name not in PRESETS:
        raise ConfigError(f"platform.preset: unknown preset {name!r} (expected one of {', '.join(PRESETS)})")
    text = resources.files("stewart_rt.config.presets").joinpath(f"{name}.toml").read_text()
    return tomllib.loads(text)


def load_preset(name: str) -> Platform:
    """A shipped platform preset (docs/conventions.md): ``rotary`` or ``thesis``."""
    return platform_from_table({"preset": name})


def platform_from_table(table: Mapping[str, Any], where: str = "platform", base_dir: Path | None = None) -> Platform:
    """Build a platform from a ``[platform]`` table: a preset with overrides, a file, or in full."""
    data = dict(table)
    if "file" in data:
        path = Path(data.pop("file"))
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        data = {**read_toml(path), **data}
    if "preset" in data:
        name = data.pop("preset")
        if not isinstance(name, str):
            raise ConfigError(f"{where}.preset: expected a string")
        try:
            data = {**preset_mapping(name), **data}
        except ConfigError as exc:
            raise ConfigError(str(exc).replace("platform.", f"{where}.", 1)) from None
    elif "name" not in data:
        # Not a full definition either: most likely a calibration meant to override a preset.
        given = ", ".join(sorted(data)) or "nothing"
        raise ConfigError(
            f'{where}: neither preset = "rotary" (or "thesis") nor a full platform definition (name, actuator, '
            f"radii, mass); found only {given}: add a preset for the calibration to override"
        )
    try:
        return platform_from_mapping(data, where)
    except GeometryError as exc:
        raise ConfigError(str(exc)) from None


def load_platform(path: str | Path) -> Platform:
    """A platform from a TOML file: either a platform definition or a daemon config's ``[platform]``."""
    data = read_toml(path)
    if "platform" in data:
        return platform_from_table(data["platform"], base_dir=Path(path).parent)
    return platform_from_table(data, where=str(path), base_dir=Path(path).parent)


# ---------------------------------------------------------------------------
# Daemon config sections. Defaults are what `stewart-rt run` does with no file.


#: the line rate each serial backend uses when ``backend.baud`` is unset. Maestro: its fastest
#: rate at every pulse period (200000 needs periods of 10 ms or more on a Mini). SSC-32: the
#: board ships at 9600, too slow for a loop (a group move takes 52 ms), so the project expects
#: it set to 115200. Dynamixel: X-series servos ship at 57600; the project expects 1 Mbaud.
DEFAULT_BAUD = {"maestro": 115200, "ssc32": 115200, "dynamixel": 1_000_000}
#: the RC-servo pulse period each backend assumes when ``backend.pulse_period_s`` is unset. A
#: Maestro or SSC-32 leaves the factory at 20 ms; the simulator models digital servos on a board
#: set to 3 ms, the frame the shipped rotary gains are tuned and verified at (docs/drivers.md has
#: what 10 and 20 ms cost the closed loop).
DEFAULT_PULSE_PERIOD_S = {"maestro": 0.020, "ssc32": 0.020, "sim": 0.003}
#: the backends that drive RC servos with pulses, one a frame (the sim models such servos)
RC_SERVO_BACKENDS = ("maestro", "ssc32", "sim")


@dataclass(frozen=True)
class BackendConfig:
    """Which driver talks to the platform."""

    kind: str = "sim"  # sim | maestro | ssc32 | dynamixel
    port: str | None = None
    baud: int | None = None  # unset: the backend's default (DEFAULT_BAUD; see baud_rate)
    protocol: str = "compact"  # compact | pololu (Maestro only)
    device_number: int = 12
    channels: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    feedback_channels: tuple[int, ...] = ()  # Maestro analog inputs wired to servo pots, leg order
    feedback_counts_at_pulse_min: float = 0.0  # pot reading (0..1023) where the servo sits at pulse_min_us
    feedback_counts_at_pulse_max: float = 1023.0  # pot reading where the servo sits at pulse_max_us
    error_poll_divider: int = 50
    write_timeout_s: float = 0.05
    reconnect_backoff_s: tuple[float, float] = (0.1, 2.0)  # first, max
    sim_seed: int = 0
    sim_substeps: int = 4
    multi_target: bool | None = (
        None  # Maestro Set Multiple Targets (0x9F): unset = as the board has it; false = 0x84 only
    )
    board: str | None = None  # Maestro model: micro6 | mini12 | mini18 | mini24; unset = from the USB product ID
    pulse_period_s: float | None = None  # RC servo pulse period; unset: DEFAULT_PULSE_PERIOD_S
    servo_ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6)  # Dynamixel IDs in leg order
    servo_model: str = "xm430-w350"  # Dynamixel control table (drivers/dynamixel_tables.py)
    servo_ticks_at_home: tuple[int, ...] = (2048, 2048, 2048, 2048, 2048, 2048)  # Dynamixel position at α0
    servo_directions: tuple[int, ...] = (1, 1, 1, 1, 1, 1)  # +1: ticks grow with α; -1: mounted mirrored

    @property
    def servo_pulse_period_s(self) -> float:
        """``pulse_period_s``, or the backend's default when it is unset."""
        if self.pulse_period_s is not None:
            return self.pulse_period_s
        return DEFAULT_PULSE_PERIOD_S.get(self.kind, 0.020)

    @property
    def baud_rate(self) -> int:
        """``baud``, or the backend's default line rate when it is unset."""
        return self.baud if self.baud is not None else DEFAULT_BAUD.get(self.kind, 115200)


@dataclass(frozen=True)
class LoopConfig:
    """The fixed-rate loop."""

    rate_hz: float = 500.0
    realtime: bool = True  # request SCHED_FIFO and mlockall when permitted
    fifo_priority: int = 80
    # The loop spins, holding the GIL, for the last spin_margin_s of each wait: 0.2 ms rather than
    # 0.5 ms gives the bus's threads the GIL for longer (docs/zenoh.md, "Measuring latency").
    spin_margin_s: float = 0.0002
    overrun_fault_count: int = 25  # consecutive overruns that trip a fault
    cpu: int | None = None  # pin the loop thread to this CPU (sched_setaffinity); None = unpinned
    # How the loop waits between ticks: "sleep" (until spin_margin_s before the deadline), or
    # "spin" (a short rest after the tick, then awake with the GIL let go): a late wake-up lands
    # early in the period, not at the deadline. "spin" needs ``cpu``: a CPU of its own
    # (docs/architecture.md, "The GIL").
    wait: str = "sleep"


@dataclass(frozen=True)
class ControllerConfig:
    """Controller choice, gains and the built-in trajectory."""

    kind: str = "pb-sismc"  # a name of core.controllers.CONTROLLERS
    gains: str | None = None  # a gains TOML path or a shipped set name; None = shipped default
    trajectory: str = "hold"
    # s over which tracker poses correct the board's actuator readings (core.estimation.TrackerFusion);
    # 0: the readings alone, a tracker closing the loop only on a board without them
    tracker_correction_s: float = DEFAULT_TRACKER_CORRECTION_S


@dataclass(frozen=True)
class BusConfig:
    """Zenoh: keys live under ``stewart/<name>/``."""

    enabled: bool = True
    name: str = "stewart"
    zenoh_config: str | None = None  # a full Zenoh JSON5 config file
    listen: str | None = None  # e.g. "tcp/127.0.0.1:7447"; None = peer on loopback, any port
    connect: tuple[str, ...] = ()
    telemetry_rate_hz: float | None = None  # None = every tick
    pose_feedback_max_age_s: float = 0.05


@dataclass(frozen=True)
class LogConfig:
    """MCAP recording and the live Rerun view."""

    mcap: str | None = None
    rerun: str = "off"  # off | spawn | connect[=ADDR] | FILE.rrd
    chunk_size_bytes: int = 32768
    rotate_size_bytes: int | None = None
    rotate_duration_s: float | None = None
    rerun_3d_rate_hz: float = 30.0


@dataclass(frozen=True)
class Config:
    """A whole daemon configuration."""

    platform: Platform = field(default_factory=lambda: load_preset("rotary"))
    backend: BackendConfig = field(default_factory=BackendConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    log: LogConfig = field(default_factory=LogConfig)
    tool: ToolFrame = field(default_factory=ToolFrame)  # the probe tip, from the platform frame
    source: str | None = None  # the file it came from, if any
    raw: Mapping[str, Any] = field(default_factory=dict)  # the parsed TOML, for logs and queries

    @property
    def closed_loop_servo_frame_s(self) -> float | None:
        """The RC-servo frame closed loop runs with (the gains must be verified at it), or None
        when closed loop cannot run on RC pulses: a prismatic platform, a board without them
        (Dynamixel), the open-loop controller, or a board without pots and no bus for a tracker."""
        if not (self.platform.is_rotary and self.backend.kind in RC_SERVO_BACKENDS):
            return None
        if self.controller.kind not in FEEDBACK_CONTROLLERS:
            return None
        no_feedback = self.backend.kind != "sim" and not self.backend.feedback_channels
        if no_feedback and not self.bus.enabled:
            return None  # open loop for good: nothing can ever close it
        return self.backend.servo_pulse_period_s


def _coerce(where: str, tp: Any, value: Any) -> Any:
    """Check and convert one TOML value against a dataclass field type."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(where, inner[0], value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if math.isnan(value):
            raise ConfigError(f"{where}: must not be NaN")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{where}[{i}]", args[0], v) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(f"{where}[{i}]", a, v) for i, (a, v) in enumerate(zip(args, value, strict=True)))
    raise ConfigError(f"{where}: unsupported type {tp!r}")  # pragma: no cover - a programming error


def section_from_mapping(cls: type, data: Any, where: str, base: Any = None) -> Any:
    """Build (or override ``base`` of) a config dataclass from a TOML table, naming bad keys."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in names:
            raise ConfigError(f"{where}.{key}: unknown key (expected one of {', '.join(sorted(names))})")
        kwargs[key] = _coerce(f"{where}.{key}", hints[key], value)
    obj = replace(base, **kwargs) if base is not None else cls(**kwargs)
    _validate_section(obj, where)
    return obj


def _validate_section(obj: Any, where: str) -> None:
    choices = {
        (BackendConfig, "kind"): BACKENDS,
        (BackendConfig, "protocol"): ("compact", "pololu"),
        (ControllerConfig, "kind"): tuple(CONTROLLERS),
        (SafetyConfig, "estop_mode"): ("hold", "relax"),
        (LoopConfig, "wait"): ("sleep", "spin"),
    }
    for (cls, key), allowed in choices.items():
        if isinstance(obj, cls) and getattr(obj, key) not in allowed:
            raise ConfigError(f"{where}.{key}: must be one of {', '.join(allowed)}, got {getattr(obj, key)!r}")
    positive = {
        LoopConfig: ("rate_hz", "spin_margin_s"),
        BackendConfig: ("baud", "error_poll_divider", "write_timeout_s", "sim_substeps", "pulse_period_s"),
        SafetyConfig: (
            "condition_number_max",
            "max_linear_speed_m_s",
            "max_angular_speed_rad_s",
            "max_linear_accel_m_s2",
            "max_angular_accel_rad_s2",
            "watchdog_hold_s",
            "watchdog_home_s",
            "setpoint_max_age_s",
        ),
        LogConfig: ("chunk_size_bytes", "rerun_3d_rate_hz"),
    }
    for cls, keys in positive.items():
        if isinstance(obj, cls):
            for key in keys:
                v = getattr(obj, key)
                if v is None and key in ("baud", "pulse_period_s"):
                    continue  # unset: the backend's default
                if not (v > 0 and math.isfinite(v)):
                    raise ConfigError(f"{where}.{key}: must be a positive finite number, got {v!r}")
    if isinstance(obj, ControllerConfig) and not (
        math.isfinite(obj.tracker_correction_s) and obj.tracker_correction_s >= 0
    ):
        raise ConfigError(f"{where}.tracker_correction_s: must be 0 (off) or a positive number of seconds")
    if isinstance(obj, LoopConfig) and obj.rate_hz > MAX_LOOP_RATE_HZ:
        raise ConfigError(f"{where}.rate_hz: at most {MAX_LOOP_RATE_HZ:g} Hz, got {obj.rate_hz:g}")
    if isinstance(obj, LoopConfig) and obj.cpu is not None and obj.cpu < 0:
        raise ConfigError(f"{where}.cpu: a CPU number (0, 1, ...), got {obj.cpu}")
    if isinstance(obj, LoopConfig) and obj.wait == "spin" and obj.cpu is None:
        raise ConfigError(
            f'{where}.wait: "spin" needs {where}.cpu (a CPU of its own): a loop that never sleeps would starve '
            "every other process on a CPU it shares"
        )
    if isinstance(obj, SafetyConfig):
        for i, (lo, hi) in enumerate(zip(obj.envelope_min, obj.envelope_max, strict=True)):
            if not lo < hi:
                raise ConfigError(f"{where}.envelope_min[{i}]: must be below envelope_max[{i}]")
        if obj.watchdog_home_s < obj.watchdog_hold_s:
            raise ConfigError(f"{where}.watchdog_home_s: must not be shorter than watchdog_hold_s")
    if isinstance(obj, BackendConfig) and len(obj.channels) != 6:
        raise ConfigError(f"{where}.channels: expected 6 channel numbers, got {len(obj.channels)}")
    if isinstance(obj, BackendConfig) and obj.feedback_channels and len(obj.feedback_channels) != 6:
        raise ConfigError(f"{where}.feedback_channels: expected 0 or 6 channel numbers")
    if isinstance(obj, BackendConfig):
        boards = ("micro6", "mini12", "mini18", "mini24")
        if obj.board is not None and obj.board not in boards:
            raise ConfigError(f"{where}.board: must be one of {', '.join(boards)} (or unset), got {obj.board!r}")
        for key in ("servo_ids", "servo_ticks_at_home", "servo_directions"):
            if len(getattr(obj, key)) != 6:
                raise ConfigError(f"{where}.{key}: expected 6 values, got {len(getattr(obj, key))}")
        if any(d not in (1, -1) for d in obj.servo_directions):
            raise ConfigError(f"{where}.servo_directions: each must be 1 or -1, got {list(obj.servo_directions)}")


_SECTIONS = {
    "backend": BackendConfig,
    "loop": LoopConfig,
    "controller": ControllerConfig,
    "safety": SafetyConfig,
    "bus": BusConfig,
    "log": LogConfig,
    "tool": ToolFrame,
}


def config_from_mapping(data: Mapping[str, Any], source: str | None = None, base_dir: Path | None = None) -> Config:
    """Build a :class:`Config` from a parsed daemon TOML."""
    allowed = {"platform", *_SECTIONS}
    for key in data:
        if key not in allowed:
            raise ConfigError(f"{key}: unknown table (expected one of {', '.join(sorted(allowed))})")
    kwargs: dict[str, Any] = {"source": source, "raw": dict(data)}
    if "platform" in data:
        if not isinstance(data["platform"], Mapping):
            raise ConfigError("platform: expected a table")
        kwargs["platform"] = platform_from_table(data["platform"], base_dir=base_dir)
    for name, cls in _SECTIONS.items():
        if name in data:
            kwargs[name] = section_from_mapping(cls, data[name], name)
    return Config(**kwargs)


def load_config(path: str | Path | None = None) -> Config:
    """Load a daemon config file; ``None`` gives the built-in default (sim, rotary, home)."""
    if path is None:
        return Config()
    return config_from_mapping(read_toml(path), source=str(path), base_dir=Path(path).parent)


def with_overrides(config: Config, **sections: Mapping[str, Any]) -> Config:
    """Apply CLI overrides, e.g. ``with_overrides(cfg, loop={"rate_hz": 1000})``. Values are checked."""
    updates: dict[str, Any] = {}
    for name, values in sections.items():
        values = {k: v for k, v in values.items() if v is not None}
        if not values:
            continue
        if name == "platform":
            updates["platform"] = platform_from_table(values)
            continue
        cls = _SECTIONS[name]
        current = getattr(config, name)
        updates[name] = section_from_mapping(cls, values, name, base=current)
    return replace(config, **updates) if updates else config


def to_plain(obj: Any) -> Any:
    """A JSON/TOML-friendly view of config dataclasses (for logs, queries and metadata)."""
    if isinstance(obj, Platform):
        return {
            "name": obj.name,
            "actuator": obj.actuator,
            "base_radius_m": obj.base_radius_m,
            "platform_radius_m": obj.platform_radius_m,
            "arm_length_m": obj.arm_length_m,
            "rod_length_m": obj.rod_length_m,
            "home_height_m": obj.home_height_m,
            "calibration": [to_plain(c) for c in obj.calibration],
            "mass": to_plain(obj.mass),
            "servo": to_plain(obj.servo),
        }
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in fields(obj) if f.name != "raw"}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Mapping):
        return {k: to_plain(v) for k, v in obj.items()}
    return obj


__all__ = [
    "DEFAULT_BAUD",
    "MAX_LOOP_RATE_HZ",
    "PRESETS",
    "BackendConfig",
    "BusConfig",
    "Config",
    "ConfigError",
    "ControllerConfig",
    "LogConfig",
    "LoopConfig",
    "SafetyConfig",
    "config_from_mapping",
    "load_config",
    "load_platform",
    "load_preset",
    "platform_from_table",
    "section_from_mapping",
    "to_plain",
    "with_overrides",
]
