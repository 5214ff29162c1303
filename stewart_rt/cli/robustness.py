"""`stewart-rt robustness`: gain, rate, delay, noise and plant-variant sweeps of one controller (docs/control.md).

Prints a table (or ``--json``), the gain margins, and with ``--plots DIR`` a heat map PNG.
"""

from __future__ import annotations

import argparse
import math

from stewart_rt.analysis.simulation import RunConditions, ScenarioError, default_rate_hz, load_scenario
from stewart_rt.cli.common import CliError, plots_folder, print_json
from stewart_rt.cli.run_conditions import add_pulse_period_arg
from stewart_rt.config.gains_files import load_gains
from stewart_rt.core.controllers import FEEDBACK_CONTROLLERS
from stewart_rt.core.gains import GainsError


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, metavar="NAME", help="a sim_plant scenario")
    p.add_argument("--controller", default="pb-sismc", metavar="NAME", help=" | ".join(FEEDBACK_CONTROLLERS))
    p.add_argument("--gains", default=None, metavar="FILE", help="gains TOML or shipped set name (default: shipped)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ", help="nominal loop rate (default 1000 / 500)")
    p.add_argument("--duration", type=float, default=4.0, metavar="S", help="seconds per case (default 4)")
    p.add_argument("--seed", type=int, default=0, help="plant noise seed (default 0)")
    p.add_argument(
        "--jobs", type=int, default=None, help="worker threads over the compiled runner (default: all cores)"
    )
    p.add_argument(
        "--sensors",
        choices=("scenario", "realistic"),
        default="scenario",
        help="the scenario's sensors or sim_plant.realistic_sensors in every case (default scenario)",
    )
    add_pulse_period_arg(p)
    p.add_argument("--plots", default=None, metavar="DIR", help="write <scenario>_<controller>_robustness.png here")
    p.add_argument("--json", action="store_true", help="print the JSON document (every case, legs, margins)")


def run(args: argparse.Namespace) -> int:
    from stewart_rt.analysis.robustness import robustness_table, run_robustness, write_heatmap
    from stewart_rt.config.loader import load_preset

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise CliError(str(exc)) from None
    if args.controller not in FEEDBACK_CONTROLLERS:
        raise CliError(f"--controller: must be one of {', '.join(FEEDBACK_CONTROLLERS)}, got {args.controller!r}")
    platform = load_preset(scenario.preset)
    rate = args.rate if args.rate is not None else default_rate_hz(platform)
    if not (math.isfinite(rate) and rate > 0 and math.isfinite(args.duration) and args.duration > 1.0):
        raise CliError("--rate must be > 0 and --duration > 1 s (the figure is max |e| after 1 s)")
    if args.jobs is not None and args.jobs < 1:
        raise CliError(f"--jobs: must be ≥ 1, got {args.jobs}")
    try:
        base = RunConditions(sensors=args.sensors, pulse_period_s=args.pulse_period)
        gains = load_gains(args.gains, platform, rate, pulse_period_s=base.servo_frame_s(platform))
        gains = gains.for_controller(args.controller)
    except (GainsError, ValueError) as exc:
        raise CliError(str(exc)) from None
    out = plots_folder(args.plots) if args.plots else None
    doc = run_robustness(
        platform,
        scenario,
        args.controller,
        gains,
        rate_hz=rate,
        duration_s=args.duration,
        seed=args.seed,
        jobs=args.jobs,
        base_conditions=base,
    )
    doc["gains"] = args.gains or "shipped default"
    if out is not None:
        path = out / f"{scenario.name}_{args.controller}_robustness.png"
        write_heatmap(doc, path)
        doc["plot"] = str(path)
    if args.json:
        print_json(doc)
    else:
        print(robustness_table(doc))
        print(f"{len(doc['cases'])} cases in {doc['wall_s']:.1f} s on {doc['jobs']} threads")
        if out is not None:
            print(f"wrote {doc['plot']}")
    return 0
