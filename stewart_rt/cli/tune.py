"""`stewart-rt tune`: PSO gain tuning (eq. 3.67–3.69, Table 3.1) over a scenario; writes a gains TOML.

The TOML starts from ``--gains`` (default: the shipped set for the preset and rate), replaces
the tuned controller's table, and records the command that made it in its header, so
``simulate --gains FILE`` and ``run --config`` load it directly.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from sim_plant.scenarios import SCENARIOS
from stewart_rt.analysis.simulation import (
    THESIS_MAX_ERROR_M,
    RunConditions,
    ScenarioError,
    default_rate_hz,
    load_scenario,
)
from stewart_rt.cli.common import CliError, print_json
from stewart_rt.cli.run_conditions import add_run_condition_args, run_conditions_from_args
from stewart_rt.config.gains_files import load_gains, write_gains_file
from stewart_rt.core.controllers import FEEDBACK_CONTROLLERS
from stewart_rt.core.gains import GAIN_VECTORS, Gains, GainsError

TUNABLE = FEEDBACK_CONTROLLERS


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario",
        required=True,
        metavar="NAME[,NAME...]",
        help="sim_plant scenario(s) to score on, comma separated; with several, their costs add (all on one preset): "
        + ", ".join(SCENARIOS),
    )
    p.add_argument("--controller", default="pb-sismc", metavar="NAME", help=f"{' | '.join(TUNABLE)} | all")
    p.add_argument("--rate", type=float, default=None, metavar="HZ", help="loop rate (default 1000 thesis, 500 rotary)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="seconds of scenario per evaluation")
    p.add_argument("--cost", choices=("iae", "itae"), default="iae", help="fitness: IAE (eq. 3.69) or ITAE")
    p.add_argument(
        "--weights",
        choices=("thesis", "equal"),
        default="thesis",
        help="per-scenario cost weights: 1/(the thesis's mean PB-SISMC max |e|) for thesis scenarios (so each "
        "counts relative to the figure to beat), 1 otherwise; or all equal",
    )
    p.add_argument("--swarm", type=int, default=20, help="particles (Table 3.1: 20)")
    p.add_argument("--iterations", type=int, default=50, help="iterations (Table 3.1: 50)")
    p.add_argument("--seed", type=int, default=0, help="PSO and plant seed (default 0)")
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="worker threads over the compiled runner (default: all cores)",
    )
    p.add_argument("--gains", default=None, metavar="FILE", help="starting gains (default: the shipped set)")
    p.add_argument("--out", required=True, metavar="FILE", help="gains TOML to write")
    p.add_argument(
        "--ensemble",
        choices=("robust", "single"),
        default="robust",
        help="robust (default): worst case over the training ensemble (delay 0 and 1 tick, rate ±10 %%, "
        "inertia ×1.3, 1 µm noise), then a held-out validation ensemble reported and recorded; single: the "
        "weighted IAE/ITAE of each scenario under the timing options below",
    )
    add_run_condition_args(p, sensors_both=True)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print a JSON summary")


def run(args: argparse.Namespace) -> int:
    from stewart_rt.analysis.tuning import tune
    from stewart_rt.config.loader import load_preset
    from stewart_rt.core.trajectories import make_trajectory

    try:
        scenarios = [load_scenario(n.strip()) for n in args.scenario.split(",") if n.strip()]
    except ScenarioError as exc:
        raise CliError(str(exc)) from None
    if not scenarios:
        raise CliError("--scenario: give at least one name")
    if len({s.preset for s in scenarios}) != 1:
        raise CliError("--scenario: all scenarios must be on the same preset")
    scenario = scenarios[0]
    for name, v, lo in (("--swarm", args.swarm, 2), ("--iterations", args.iterations, 1)):
        if v < lo:
            raise CliError(f"{name}: must be ≥ {lo}, got {v}")
    if args.jobs is not None and args.jobs < 1:
        raise CliError(f"--jobs: must be ≥ 1, got {args.jobs}")
    kinds = list(TUNABLE) if args.controller == "all" else [args.controller]
    if any(k not in TUNABLE for k in kinds):
        raise CliError(f"--controller: must be one of {', '.join(TUNABLE)} or all, got {args.controller!r}")
    platform = load_preset(scenario.preset)
    rate = args.rate if args.rate is not None else default_rate_hz(platform)
    duration = args.duration if args.duration is not None else float(min(s.duration_s for s in scenarios))
    if not (math.isfinite(rate) and rate > 0 and math.isfinite(duration) and duration > 0):
        raise CliError("--rate and --duration: must be positive numbers")
    out = Path(args.out)
    if not out.parent.exists():
        raise CliError(f"--out: folder {str(out.parent)!r} does not exist")
    try:
        start = load_gains(args.gains, platform, rate)
    except GainsError as exc:
        raise CliError(str(exc)) from None

    if run_conditions_from_args(args, rate).needs_python_loop:
        raise CliError("--tracker and --position-offset: tune runs the compiled loop, which lacks them; use simulate")
    if args.ensemble == "robust":
        if args.pulse_period is not None:
            raise CliError("--pulse-period: the robust ensemble runs the servo model's frame; use --ensemble single")
        return _run_robust(args, platform, scenarios, kinds, start, rate, duration, out)
    kinds_sensors = ["scenario", "realistic"] if args.sensors == "both" else [args.sensors]
    sensor_sets = {k: run_conditions_from_args(args, rate, sensors=k) for k in kinds_sensors}
    delay = next(iter(sensor_sets.values())).actuation_delay_s

    def plant_factory(sc, conditions):
        return lambda: conditions.make_plant(sc, platform)

    trajectories = {}
    cases = []
    for sc in scenarios:
        traj = trajectories.setdefault(sc.trajectory, make_trajectory(sc.trajectory, platform))
        weight = 1.0
        if args.weights == "thesis" and sc.name in THESIS_MAX_ERROR_M:
            weight = 1.0 / float(np.mean(THESIS_MAX_ERROR_M[sc.name]["pb-sismc"]))
        for conditions in sensor_sets.values():
            cases.append((plant_factory(sc, conditions), traj, weight))
    scenario_label = ",".join(s.name for s in scenarios)

    gains = Gains(out.stem, platform.name, rate, dict(start.controllers), 0.0)
    summary = []
    for kind in kinds:
        base = start.controllers.get(kind)
        if base is None:
            from stewart_rt.core.gains import ControllerGains

            base = ControllerGains()
        result = tune(
            platform,
            cases,
            kind,
            base,
            rate_hz=rate,
            duration_s=duration,
            cost=args.cost,
            swarm=args.swarm,
            iterations=args.iterations,
            seed=args.seed,
            jobs=args.jobs,
            progress=not args.no_progress,
            actuation_delay_s=delay,
        )
        gains = gains.with_controller(kind, result.gains)
        summary.append(
            {
                "controller": kind,
                "start_cost": result.start_cost,
                "best_cost": result.cost,
                "history": result.history,
                "evaluations": result.evaluations,
                "wall_s": result.wall_s,
                "gains": {k: float(getattr(result.gains, k).mean()) for k in GAIN_VECTORS}
                | {"velocity_filter_hz": result.gains.velocity_filter_hz},
            }
        )
        if not args.json:
            print(
                f"{kind}: {args.cost.upper()} {result.start_cost:.4g} → {result.cost:.4g} "
                f"({result.evaluations} runs, {result.wall_s:.1f} s)",
                file=sys.stderr,
            )
    frame = next(iter(sensor_sets.values())).servo_frame_s(platform)
    gains = Gains(
        out.stem,
        platform.name,
        rate,
        gains.controllers,
        0.0,
        verified_pulse_period_s=None if frame is None else (frame, frame),
    )
    header = [
        f"Tuned by PSO (eq. 3.67–3.69) on {scenario_label}, {rate:g} Hz, {duration:g} s, cost {args.cost.upper()},"
        f" weights {args.weights}, swarm {args.swarm}, {args.iterations} iterations, seed {args.seed},"
        f" sensors {args.sensors}, actuation delay {delay:g} s.",
        "Made by: stewart-rt tune " + " ".join(shlex.quote(a) for a in _argv_after("tune")),
        f"On {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}; start gains: {start.name}.",
    ]
    header += [f"{s['controller']}: {args.cost.upper()} {s['start_cost']:.4g} -> {s['best_cost']:.4g}" for s in summary]
    write_gains_file(out, gains, header)
    if args.json:
        print_json({"out": str(out), "scenario": scenario_label, "rate_hz": rate, "results": summary})
    else:
        print(f"wrote {out}")
    return 0


def _run_robust(args, platform, scenarios, kinds, start, rate, duration, out) -> int:
    """Worst-case PSO over the training ensemble; the held-out validation ensemble scored once."""
    from stewart_rt.analysis.robust_tuning import (
        robust_tune,
        score_cases,
        training_ensemble,
        validation_ensemble,
    )
    from stewart_rt.core.gains import ControllerGains

    train = training_ensemble(scenarios, rate, seed=args.seed)
    held_out = validation_ensemble(scenarios, rate, seed=args.seed + 1)
    frame = RunConditions().servo_frame_s(platform)  # the robust ensemble runs the servo model's
    gains = Gains(
        out.stem,
        platform.name,
        rate,
        dict(start.controllers),
        0.0,
        verified_rate_hz=(0.9 * rate, 1.1 * rate),
        verified_pulse_period_s=None if frame is None else (frame, frame),
    )
    summary = []
    validation: dict = {}
    for kind in kinds:
        base = start.controllers.get(kind) or ControllerGains()
        result = robust_tune(
            platform, train, kind, base, duration_s=duration, swarm=args.swarm, iterations=args.iterations,
            seed=args.seed, jobs=args.jobs,
        )  # fmt: skip
        gains = gains.with_controller(kind, result.gains)
        scored = score_cases(platform, kind, result.gains, held_out, duration)
        worst_val = max(c["worst_ratio"] for c in scored)
        validation[kind] = {
            "training_cases": len(train),
            "training_worst_ratio": result.train_cost,
            "validation_cases": [c["case"] for c in scored],
            "validation_worst_ratio": [c["worst_ratio"] for c in scored],
            "validation_diverged": [c["diverged"] for c in scored],
            "duration_s": duration,
        }
        summary.append(
            {
                "controller": kind,
                "start_cost": result.start_cost,
                "best_cost": result.train_cost,
                "validation_worst_ratio": worst_val,
                "validation": scored,
                "history": result.history,
                "evaluations": result.evaluations,
                "wall_s": result.wall_s,
            }
        )
        if not args.json:
            print(
                f"{kind}: worst training ratio {result.start_cost:.4g} → {result.train_cost:.4g}; held-out "
                f"validation worst {worst_val:.4g} ({result.evaluations} candidates, {result.wall_s:.1f} s)",
                file=sys.stderr,
            )
    from dataclasses import replace

    gains = replace(gains, validation=validation)
    label = ",".join(s.name for s in scenarios)
    header = [
        f"Tuned by worst-case PSO (eq. 3.67–3.68) on the training ensemble of {label}: one-tick delay and ideal "
        f"timing, rate ×0.9/×1.1, inertia ×1.3, 1 µm noise; {rate:g} Hz, {duration:g} s, swarm {args.swarm}, "
        f"{args.iterations} iterations, seed {args.seed}. Cost: worst over cases and legs of max |e| after 1 s "
        "over the thesis's PB-SISMC figure.",
        "Held out (never seen by the tuner): leg-masses, payload-com-high, 10 µm noise, one-tick delay; "
        "figures in [validation].",
        "Made by: stewart-rt tune " + " ".join(shlex.quote(a) for a in _argv_after("tune")),
        f"On {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}; start gains: {start.name}.",
    ]
    write_gains_file(out, gains, header)
    if args.json:
        print_json({"out": str(out), "scenario": label, "rate_hz": rate, "results": summary})
    else:
        print(f"wrote {out}")
    return 0


def _argv_after(command: str) -> list[str]:
    argv = sys.argv[1:]
    return argv[argv.index(command) + 1 :] if command in argv else argv
