"""Shared options of `simulate`, `tune` and `robustness`: timing, sensors and plant variants.

Default timing is the daemon's: the effort computed from the sample at t_k reaches the plant one
tick later (``--actuation-delay tick``). ``--ideal-timing`` is the idealised timing of the
thesis's comparison (zero delay, zero extra latency); results say which one they used.
"""

from __future__ import annotations

import argparse
import math

from sim_plant.scenarios import PLANT_VARIANTS
from stewart_rt.analysis.simulation import DEFAULT_ACTUATION_DELAY, RunConditions, TrackerSpec, parse_delay
from stewart_rt.cli.common import CliError


def add_run_condition_args(p: argparse.ArgumentParser, *, sensors_both: bool = False) -> None:
    g = p.add_argument_group("timing, sensors and plant")
    g.add_argument(
        "--actuation-delay",
        default=DEFAULT_ACTUATION_DELAY,
        metavar="tick|Nticks|SECONDS",
        help="when the effort computed from the sample at t_k reaches the plant (default: one tick, as on the daemon)",
    )
    g.add_argument(
        "--measurement-latency",
        default="0",
        metavar="tick|Nticks|SECONDS",
        help="extra sensor latency on top of the sensors' own (default 0)",
    )
    g.add_argument(
        "--ideal-timing",
        action="store_true",
        help="zero actuation delay and no extra latency: the thesis's idealised comparison",
    )
    choices = ("scenario", "realistic", "both") if sensors_both else ("scenario", "realistic")
    g.add_argument(
        "--sensors",
        choices=choices,
        default="scenario",
        help="the scenario's sensors, or sim_plant.realistic_sensors (encoder / potentiometer noise, latency)"
        + (", or both (each case scored twice)" if sensors_both else ""),
    )
    g.add_argument(
        "--position-noise", type=float, default=None, metavar="STD", help="position noise rms, m or rad (overrides)"
    )
    g.add_argument(
        "--plant-variant",
        default="",
        metavar="NAME[,NAME...]",
        help=f"model errors in the plant only: {', '.join(PLANT_VARIANTS)} (comma-separated to combine)",
    )
    g.add_argument(
        "--position-offset",
        type=float,
        default=None,
        metavar="STD",
        help="a constant calibration error per actuator sensor, rms, m or rad (drawn per --seed)",
    )
    g.add_argument(
        "--tracker",
        default=None,
        metavar="HZ,LATENCY,NOISE_M,NOISE_RAD[,CORRECTION_S]",
        help="an external pose tracker whose poses correct the actuator readings, as on the daemon "
        "(e.g. 120,0.01,1e-4,8.7e-4; the Python loop)",
    )
    add_pulse_period_arg(g)


def add_pulse_period_arg(p) -> None:
    """``--pulse-period S``: a rotary plant's RC-servo frame (simulate, tune, robustness)."""
    p.add_argument(
        "--pulse-period",
        type=float,
        default=None,
        metavar="S",
        help="rotary only: the RC-servo pulse frame, s (default the servo model's 0.003; a Maestro ships at 0.020)",
    )


def run_conditions_from_args(args: argparse.Namespace, rate_hz: float, sensors: str | None = None) -> RunConditions:
    """The :class:`RunConditions` the options ask for at ``rate_hz``, or a one-line CliError."""
    try:
        delay = 0.0 if args.ideal_timing else parse_delay(args.actuation_delay, rate_hz)
        latency = 0.0 if args.ideal_timing else parse_delay(args.measurement_latency, rate_hz, "--measurement-latency")
        noise = args.position_noise
        if noise is not None and not (math.isfinite(noise) and noise >= 0):
            raise ValueError(f"--position-noise: must be a number ≥ 0, got {noise}")
        return RunConditions(
            actuation_delay_s=delay,
            measurement_latency_s=latency,
            sensors=sensors or args.sensors,
            position_noise_std=noise,
            plant_variants=tuple(v for v in args.plant_variant.split(",") if v.strip()),
            seed=args.seed,
            pulse_period_s=args.pulse_period,
            tracker=None if args.tracker is None else TrackerSpec.parse(args.tracker),
            position_offset_std=args.position_offset,
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
