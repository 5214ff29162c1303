"""`stewart-rt simulate`: a controller in closed loop against a sim_plant scenario (docs/control.md–7).

Per-leg errors are in metres: leg length on the thesis preset, arc length at the servo arm tip
(r_m·e_α) on the rotary preset. ``--controller all`` prints the max |e| table beside the
thesis's Tables 4.3–4.5.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from sim_plant.scenarios import SCENARIOS
from stewart_rt.analysis.simulation import (
    ALL_CONTROLLERS,
    THESIS_MAX_ERROR_M,
    THESIS_TABLE,
    ScenarioError,
    default_rate_hz,
    load_scenario,
    precompute_references,
    run_closed_loop,
)
from stewart_rt.cli.common import CliError, plots_folder, print_json
from stewart_rt.cli.run_conditions import add_run_condition_args, run_conditions_from_args
from stewart_rt.config.gains_files import load_gains
from stewart_rt.core.controllers import CONTROLLER_HELP, CONTROLLERS, make_controller
from stewart_rt.core.gains import GainsError


def register(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, metavar="NAME", help="a sim_plant scenario: " + ", ".join(SCENARIOS))
    p.add_argument(
        "--controller",
        default="pb-sismc",
        metavar="NAME",
        help=f"{' | '.join(CONTROLLERS)} | all (default pb-sismc)",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        metavar="HZ",
        help=f"loop rate (default 1000 thesis, 500 rotary; at most {MAX_SIMULATE_RATE_HZ:g})",
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="seconds (default: the scenario's)")
    p.add_argument("--gains", default=None, metavar="FILE", help="gains TOML or shipped set name (default: shipped)")
    p.add_argument("--plots", default=None, metavar="DIR", help="write thesis-style PNG figures here")
    p.add_argument("--seed", type=int, default=0, help="plant noise seed (default 0)")
    add_run_condition_args(p)
    p.add_argument(
        "--engine",
        choices=("compiled", "python"),
        default="compiled",
        help="closed loop as one numba kernel (default) or the readable Python loop (same results)",
    )
    p.add_argument(
        "--json", action="store_true", help="print the docs/interfaces.md JSON (a list for --controller all)"
    )
    p.add_argument(
        "--log", metavar="FILE.mcap", help="write the run as an MCAP log (the daemon's format, docs/logs.md)"
    )


#: The thesis's continuous-time gains need 50 kHz; twice that is the most a run may ask for.
MAX_SIMULATE_RATE_HZ = 100_000.0
#: A run keeps its references and results per tick (≈1 kB each): this bounds it to a few GB.
MAX_SIMULATE_TICKS = 2_000_000


def _fmt(x) -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.3g}"


def run(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise CliError(str(exc)) from None
    from stewart_rt.config.loader import load_preset

    platform = load_preset(scenario.preset)
    rate = args.rate if args.rate is not None else default_rate_hz(platform)
    if not (math.isfinite(rate) and 0 < rate <= MAX_SIMULATE_RATE_HZ):
        raise CliError(f"--rate: must be above 0 and at most {MAX_SIMULATE_RATE_HZ:g} Hz, got {rate:g}")
    duration = args.duration if args.duration is not None else float(scenario.duration_s)
    if not (math.isfinite(duration) and duration > 0):
        raise CliError(f"--duration: must be a positive number of seconds, got {args.duration}")
    if rate * duration > MAX_SIMULATE_TICKS:
        raise CliError(
            f"--rate × --duration: {rate * duration:.3g} ticks, more than the {MAX_SIMULATE_TICKS:.3g} a run may hold "
            f"in memory; shorten --duration or lower --rate"
        )
    kinds = list(ALL_CONTROLLERS) if args.controller == "all" else [args.controller]
    for k in kinds:
        if k not in CONTROLLERS:
            raise CliError(f"--controller: unknown {k!r} (expected {', '.join(CONTROLLERS)} or all)")
    conditions = run_conditions_from_args(args, rate)
    # closed loop is held to the servo frame its gains were verified at, as the daemon is
    frame = conditions.servo_frame_s(platform) if any(k != "open-loop" for k in kinds) else None
    try:
        gains = load_gains(args.gains, platform, rate, pulse_period_s=frame)
        controllers = [make_controller(k, platform, gains, rate) for k in kinds]
    except GainsError as exc:
        raise CliError(str(exc)) from None
    from stewart_rt.core.trajectories import make_trajectory

    refs = precompute_references(platform, make_trajectory(scenario.trajectory, platform), rate, duration)
    bad = next((k for k, r in enumerate(refs) if not r.reachable), None)
    if bad is not None:
        raise CliError(f"trajectory {scenario.trajectory!r} is unreachable at t = {bad / rate:.3f} s")

    # a tracker and sensor offsets live in the Python loop only (same results otherwise)
    engine = "python" if conditions.needs_python_loop else args.engine
    results = []
    try:
        for ctl in controllers:
            plant = conditions.make_plant(scenario, platform)
            results.append(
                run_closed_loop(
                    platform,
                    plant,
                    ctl,
                    refs,
                    rate,
                    scenario=scenario.name,
                    actuation_delay_s=conditions.actuation_delay_s,
                    engine=engine,
                    tracker_fusion=conditions.make_fusion(platform, rate) if ctl.requires_feedback else None,
                )
            )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.plots:
        out = plots_folder(args.plots)
        paths = [p for r in results for p in write_plots(r, out)]
    else:
        paths = []
    if args.log:
        from stewart_rt.analysis.sim_export import write_simulation_logs

        try:
            paths += write_simulation_logs(results, args.log)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    docs = [r.metrics_json() | conditions.describe(platform) | {"engine": engine} for r in results]
    if args.json:
        print_json(docs[0] if len(docs) == 1 else docs)
    else:
        unit = "arc at the servo arm tip, m" if platform.is_rotary else "leg length, m"
        print(f"scenario {scenario.name} on {platform.name}, {rate:g} Hz, {duration:g} s (errors: {unit})")
        print(conditions.label())
        if len(results) == 1:
            _print_one(docs[0], results[0])
        else:
            print(comparison_table(scenario.name, docs))
        for p in paths:
            print(f"wrote {p}")
    return 0


def _print_one(doc: dict, result) -> None:
    if doc["diverged"]:
        print(f"DIVERGED: {result.reason}")
    print(f"controller {doc['controller']} ({CONTROLLER_HELP[doc['controller']]}), simulated in {doc['wall_s']:.2f} s")
    cols = [
        ("max|e| t≥1s", "max_abs_error_after_1s_m"),
        ("RMS e", "rms_error_m"),
        ("IAE", "iae_m_s"),
        ("ITAE", "itae_m_s2"),
        ("effort TV/s", "effort_tv_per_s"),
        ("HF>50Hz", "effort_hf_fraction"),
    ]
    if doc["pulse_tv_us_per_s"] is not None:
        cols.append(("pulse TV µs/s", "pulse_tv_us_per_s"))
    print("leg " + "".join(f"{c[0]:>14}" for c in cols))
    for i in range(6):
        print(f"{i + 1:>3} " + "".join(f"{_fmt(doc[c[1]][i]):>14}" for c in cols))
    pe = doc["max_pose_error_after_1s"]
    rot = pe["rotation_rad"]
    deg = f" ({math.degrees(rot):.3g}°)" if rot is not None else ""
    print(f"max pose error after 1 s: {_fmt(pe['position_m'])} m, {_fmt(rot)} rad{deg}")


def comparison_table(scenario: str, docs: list[dict]) -> str:
    """Markdown: max |e| per leg for each controller, beside the thesis's Table 4.3–4.5 rows."""
    lines = [
        "| controller | "
        + " | ".join(f"leg {i}" for i in range(1, 7))
        + " | pose m | pose rad | HF>50Hz (mean) | diverged |",
        "|---|" + "---|" * 10,
    ]
    for d in docs:
        m = d["max_abs_error_after_1s_m"]
        hf = [x for x in d["effort_hf_fraction"] if x is not None]
        pe = d["max_pose_error_after_1s"]
        lines.append(
            f"| {d['controller']} | "
            + " | ".join(_fmt(x) for x in m)
            + f" | {_fmt(pe['position_m'])} | {_fmt(pe['rotation_rad'])}"
            + f" | {_fmt(float(np.mean(hf)) if hf else None)} | {'yes' if d['diverged'] else 'no'} |"
        )
    if scenario in THESIS_MAX_ERROR_M:
        for ctl, vals in THESIS_MAX_ERROR_M[scenario].items():
            lines.append(
                f"| thesis {ctl} (Table {THESIS_TABLE[scenario]}) | " + " | ".join(_fmt(x) for x in vals) + " | | | | |"
            )
    return "\n".join(lines)


_FIGURES = (
    ("sliding_surface", "s", "sliding surface s", "Figs 4.5–4.10"),
    ("control_effort", "effort", "control effort", "Figs 4.11–4.16"),
    ("tracking_error", "error_m", "tracking error, m", "Figs 4.29–4.34"),
)


def write_plots(result, out: Path) -> list[Path]:
    """PNGs in the manner of thesis Figs 4.5–4.69 for one run: 6 legs per figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = result.record
    rotary = result.platform.is_rotary
    q_unit, effort_unit = ("rad", "N·m") if rotary else ("m", "N")
    q_name = "servo angle" if rotary else "leg length"
    series = {"s": r.s, "effort": r.effort, "error_m": result.error_m}
    y_labels = {"s": f"s, {q_unit}/s", "effort": f"effort, {effort_unit}", "error_m": "error, m"}
    stem = f"{result.scenario or 'run'}_{result.controller}"
    written = []

    def six(title: str):
        fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
        fig.suptitle(f"{title} — {result.controller}, {result.scenario}, {result.rate_hz:g} Hz")
        return fig, axes.ravel()

    for key, attr, label, ref in _FIGURES:
        fig, axes = six(f"{label} ({ref})")
        for i, ax in enumerate(axes):
            ax.plot(r.t, series[attr][:, i], lw=0.8)
            ax.set_title(f"leg {i + 1}", fontsize=9)
            ax.grid(alpha=0.3)
            ax.set_ylabel(y_labels[attr], fontsize=8)
        for ax in axes[-2:]:
            ax.set_xlabel("t, s")
        written.append(_save(fig, out / f"{stem}_{key}.png"))

    fig, axes = six("leg response: desired vs actual (Figs 4.17–4.28)")
    for i, ax in enumerate(axes):
        ax.plot(r.t, r.q_desired[:, i], lw=1.2, label="desired")
        ax.plot(r.t, r.q_true[:, i], lw=0.8, ls="--", label="actual")
        ax.set_title(f"leg {i + 1}", fontsize=9)
        ax.set_ylabel(f"{q_name}, {q_unit}", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes[-2:]:
        ax.set_xlabel("t, s")
    axes[0].legend(fontsize=8)
    written.append(_save(fig, out / f"{stem}_leg_response.png"))

    fig, axes = six("phase portrait e vs ė (controller's estimates)")
    for i, ax in enumerate(axes):
        ax.plot(r.e[:, i], r.e_dot[:, i], lw=0.6)
        ax.set_title(f"leg {i + 1}", fontsize=9)
        ax.set_xlabel(f"e, {q_unit}", fontsize=8)
        ax.set_ylabel(f"ė, {q_unit}/s", fontsize=8)
        ax.grid(alpha=0.3)
    written.append(_save(fig, out / f"{stem}_phase_portrait.png"))
    return written


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
