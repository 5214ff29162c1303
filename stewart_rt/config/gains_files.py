"""Gain-set files: the shipped sets in ``stewart_rt/config/gains/``, user TOML files, and writing them.

The values and their checks live in :mod:`stewart_rt.core.gains`; this module only reads and writes.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w

from stewart_rt.core.gains import CONTROLLER_SECTIONS, Gains, GainsError, gains_from_mapping
from stewart_rt.core.geometry import Platform


def _shipped_dir():
    return resources.files("stewart_rt.config").joinpath("gains")


def shipped_sets() -> dict[str, Any]:
    """Shipped gain set name → resource path (stewart_rt/config/gains/*.toml)."""
    d = _shipped_dir()
    return {p.name[: -len(".toml")]: p for p in d.iterdir() if p.name.endswith(".toml")}


def read_gains_file(path: str | Path) -> Gains:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise GainsError(f"gains file {str(path)!r}: cannot read ({exc.strerror or exc})") from None
    return _parse(text, str(path))


def _parse(text: str, where: str) -> Gains:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise GainsError(f"gains file {where!r}: not valid TOML ({exc})") from None
    g = gains_from_mapping(data, where=Path(where).name)
    header = "\n".join(line for line in text.splitlines() if line.startswith("#"))
    return replace(g, source=header)


#: the shipped set each preset family prefers when two verified at the loop rate were tuned equally near it
_PREFERRED = {"thesis": "thesis-1000hz", "rotary": "rotary-500hz"}


def default_set_name(platform: Platform, rate_hz: float, pulse_period_s: float | None = None) -> str:
    """The shipped set for the platform (by preset name, else by actuator kind) verified at rate_hz
    (and, given, at the RC-servo frame ``pulse_period_s``).

    Each shipped set states the loop rates it was verified at (``verified_rate_hz``), a rotary one
    also its servo frames (``verified_pulse_period_s``); a rate or frame no set covers is refused
    with the ranges there are (discrete-time gains tuned at one rate are not, in general, stable at
    another — higher or lower; docs/control.md).
    """
    family = platform.name if platform.name in ("thesis", "rotary") else ("rotary" if platform.is_rotary else "thesis")
    sets = {n: _parse(p.read_text(), f"{n}.toml") for n, p in shipped_sets().items() if n.startswith(f"{family}-")}
    # only the "<family>-<N>hz" sets are defaults (not thesis, rotary-ideal-500hz, thesis-ap-1000hz, ...)
    sets = {n: g for n, g in sets.items() if g.min_rate_hz == 0.0 and n[len(family) + 1 : -2].isdigit()}
    if not sets:
        raise GainsError(f"no shipped gain set for platform {platform.name!r}")
    fits = [n for n, g in sets.items() if g.verified_at(rate_hz)]
    if pulse_period_s is not None:
        fits = [n for n in fits if sets[n].verified_at_pulse_period(pulse_period_s)]
    if not fits:

        def span(g: Gains) -> str:
            text = f"{g.verified_range[0]:g}–{g.verified_range[1]:g} Hz"
            if pulse_period_s is not None and g.frames_text is not None:
                text += f" with a {g.frames_text} servo frame"
            return text

        at = f"{rate_hz:g} Hz" + (f" with a {pulse_period_s * 1e3:g} ms servo frame" if pulse_period_s else "")
        ranges = ", ".join(f"{n} {span(g)}" for n, g in sorted(sets.items()))
        frame = f" --ensemble single --pulse-period {pulse_period_s:g}" if pulse_period_s else ""
        raise GainsError(
            f"no shipped {family} gain set is verified at {at} ({ranges}); "
            f"tune one: stewart-rt tune --rate {rate_hz:g}{frame} ..."
        )
    # the set tuned nearest the loop rate (ratio), the family's preferred set on a tie
    preferred = _PREFERRED.get(family)
    return min(fits, key=lambda n: (abs(math.log(sets[n].rate_hz / rate_hz)), n != preferred))


def load_gains(
    spec: str | Path | None, platform: Platform, rate_hz: float, pulse_period_s: float | None = None
) -> Gains:
    """A gain set: ``None`` (the shipped default for this platform and rate), a shipped name, or a file.

    ``pulse_period_s``: the RC-servo frame closed loop will run with on a rotary platform; given,
    the default is picked among the sets verified at it, and any set not verified at it is refused.
    Raises :class:`GainsError` for a missing set, a bad file, or the thesis set below 50 kHz.
    """
    frame = pulse_period_s if platform.is_rotary else None
    if spec is None:
        name = default_set_name(platform, rate_hz, frame)
        gains = _parse(shipped_sets()[name].read_text(), f"{name}.toml")
    elif str(spec) in shipped_sets():
        gains = _parse(shipped_sets()[str(spec)].read_text(), f"{spec}.toml")
    elif Path(spec).suffix == ".toml" or Path(spec).exists():
        gains = read_gains_file(spec)
    else:
        raise GainsError(
            f"gains: {str(spec)!r} is neither a file nor a shipped set ({', '.join(sorted(shipped_sets()))})"
        )
    gains.check_rate(rate_hz)
    if frame is not None:
        gains.check_pulse_period(frame)
    return gains


def write_gains_file(path: str | Path, gains: Gains, header_lines: list[str]) -> None:
    """Write a gains TOML (loadable by :func:`load_gains`) with ``#`` header lines first."""
    doc: dict[str, Any] = {
        "name": gains.name,
        "preset": gains.preset,
        "rate_hz": float(gains.rate_hz),
        "min_rate_hz": float(gains.min_rate_hz),
    }
    if gains.verified_rate_hz is not None:
        doc["verified_rate_hz"] = [float(x) for x in gains.verified_rate_hz]
    if gains.verified_pulse_period_s is not None:
        doc["verified_pulse_period_s"] = [float(x) for x in gains.verified_pulse_period_s]
    if gains.validation:
        doc["validation"] = gains.validation
    for ctl in CONTROLLER_SECTIONS:
        if ctl in gains.controllers:
            doc[ctl] = gains.controllers[ctl].to_toml_table()
    body = tomli_w.dumps(doc)
    head = "".join(f"# {line}\n" for line in header_lines)
    Path(path).write_text(head + body)
