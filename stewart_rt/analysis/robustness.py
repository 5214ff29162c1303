"""Robustness sweeps of one controller and gain set on one scenario (docs/control.md, "Robustness").

Every case runs with the daemon's timing (the effort computed from the sample at t_k reaches the
plant one tick later) and the scenario's sensors, and changes one thing:

- ``gain``: each tuned gain ×0.5, 0.7, 0.8, 0.9, 1.1, 1.25, 1.4, 2 on its own, and so are a set's
  ``predict_disturbance_hz`` and ``payload_initial_kg`` when it uses them (the latter is the
  margin of a declared payload: how far the declaration may be off);
- ``rate``: the loop rate ×0.5, 0.9, 1.1, 2 with the same gains (the gain file's rate check is
  bypassed on purpose: this measures what it guards against);
- ``delay``: actuation delay 0, 0.5, 1, 2 ticks;
- ``noise``: position noise rms 0, 1e-6, 1e-5 (m on legs, rad on servos);
- ``variant``: each :data:`sim_plant.scenarios.PLANT_VARIANTS` (leg masses only on legs).

A case *meets the target* when, after 1 s, every leg is at or under its target: the thesis's
PB-SISMC figure leg by leg on ``thesis-nominal`` (Table 4.3), the thesis's worst leg on the payload
scenarios (Tables 4.4–4.5), 1 mm of arc at the servo arm tip otherwise. The *gain margin* of a
gain is the range of factors, contiguous around ×1, over which every case meets the target.
Cases run in parallel threads: the compiled closed loop releases the GIL while it runs. (Forked
processes deadlocked when the caller already ran threads, Zenoh's or numba's, as a test does.)
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from sim_plant.scenarios import PLANT_VARIANTS
from stewart_rt.analysis.simulation import THESIS_MAX_ERROR_M, RunConditions, precompute_references, run_closed_loop
from stewart_rt.analysis.tuning import FIXED_SETTINGS, search_space
from stewart_rt.core.controllers import make_controller
from stewart_rt.core.gains import ControllerGains
from stewart_rt.core.geometry import Platform
from stewart_rt.core.trajectories import make_trajectory

GAIN_FACTORS = (0.5, 0.7, 0.8, 0.9, 1.1, 1.25, 1.4, 2.0)
RATE_FACTORS = (0.5, 0.9, 1.1, 2.0)
DELAY_TICKS = (0.0, 0.5, 1.0, 2.0)
NOISE_STD = (0.0, 1e-6, 1e-5)
ROTARY_TARGET_M = 1e-3


def target_m(scenario_name: str) -> np.ndarray:
    """Per-leg target after 1 s, m (see the module docstring)."""
    thesis = THESIS_MAX_ERROR_M.get(scenario_name, {}).get("pb-sismc")
    if thesis is None:
        return np.full(6, ROTARY_TARGET_M)
    if scenario_name == "thesis-nominal":
        return np.array(thesis)
    return np.full(6, max(thesis))


@dataclass(frozen=True)
class Case:
    group: str  # "nominal" | "gain" | "rate" | "delay" | "noise" | "variant"
    parameter: str  # the gain's name, "rate", "delay_ticks", "position_noise_std", the variant
    value: float | str  # the factor, ticks, rms, or the variant name
    gains: ControllerGains
    rate_hz: float
    conditions: RunConditions

    @property
    def label(self) -> str:
        v = self.value
        if self.group == "gain" or self.group == "rate":
            return f"{self.parameter} ×{v:g}"
        if self.group == "delay":
            return f"delay {v:g} ticks"
        if self.group == "noise":
            return f"noise {v:g}"
        return str(v) if self.group == "variant" else "nominal"


def build_cases(
    platform: Platform,
    controller: str,
    gains: ControllerGains,
    rate_hz: float,
    seed: int = 0,
    base_conditions: RunConditions | None = None,
) -> list[Case]:
    """The sweep; every case is ``base_conditions`` (sensors, servo frame; default: the scenario's
    sensors) with the one-tick delay at its rate and its one change."""
    tick = 1.0 / rate_hz
    base = replace(base_conditions or RunConditions(), actuation_delay_s=tick, seed=seed)
    cases = [Case("nominal", "", 1.0, gains, rate_hz, base)]
    names = [d.name for d in search_space(controller, platform)] if controller != "open-loop" else []
    names += [n for n in FIXED_SETTINGS.get(controller, ()) if getattr(gains, n) > 0]
    for name in names:
        for f in GAIN_FACTORS:
            v = getattr(gains, name)
            scaled = v * f if isinstance(v, np.ndarray) else float(v) * f
            cases.append(Case("gain", name, f, replace(gains, **{name: scaled}), rate_hz, base))
    for f in RATE_FACTORS:
        r = rate_hz * f
        cases.append(Case("rate", "rate", f, gains, r, replace(base, actuation_delay_s=1.0 / r)))
    for n in DELAY_TICKS:
        cases.append(Case("delay", "delay_ticks", n, gains, rate_hz, replace(base, actuation_delay_s=n * tick)))
    for s in NOISE_STD:
        cases.append(Case("noise", "position_noise_std", s, gains, rate_hz, replace(base, position_noise_std=s)))
    for v in PLANT_VARIANTS:
        if v == "leg-masses" and platform.is_rotary:
            continue
        cases.append(Case("variant", "plant_variant", v, gains, rate_hz, replace(base, plant_variants=(v,))))
    return cases


@dataclass
class _Job:
    platform: Platform
    scenario: object
    controller: str
    duration_s: float
    cases: list[Case]
    refs: dict[float, list]


_JOB: _Job | None = None


def _run_case(index: int) -> dict:
    job = _JOB
    assert job is not None
    case = job.cases[index]
    target = target_m(job.scenario.name)
    t0 = time.perf_counter()
    try:
        ctl = make_controller(job.controller, job.platform, case.gains, case.rate_hz)
        plant = case.conditions.make_plant(job.scenario, job.platform)
        r = run_closed_loop(
            job.platform,
            plant,
            ctl,
            job.refs[case.rate_hz],
            case.rate_hz,
            scenario=job.scenario.name,
            actuation_delay_s=case.conditions.actuation_delay_s,
            engine="compiled",
        )
        diverged, reason = r.diverged, r.reason
        after = r.record.t >= 1.0 - 1e-12
        err = np.max(np.abs(r.error_m[after]), axis=0) if (not diverged and np.any(after)) else None
    except (ValueError, ArithmeticError) as exc:
        diverged, reason, err = True, str(exc), None
    if err is not None and not np.all(np.isfinite(err)):
        err, diverged = None, True
    legs = None if err is None else [float(x) for x in err]
    ratio = None if err is None else float(np.max(err / target))
    return {
        "group": case.group,
        "parameter": case.parameter,
        "value": case.value,
        "label": case.label,
        "rate_hz": case.rate_hz,
        "actuation_delay_s": case.conditions.actuation_delay_s,
        "position_noise_std": case.conditions.position_noise_std,
        "plant_variants": list(case.conditions.plant_variants),
        "diverged": bool(diverged),
        "reason": reason if diverged else "",
        "max_abs_error_after_1s_m": legs,
        "worst_ratio_to_target": ratio,
        "meets_target": bool(ratio is not None and ratio <= 1.0),
        "wall_s": time.perf_counter() - t0,
    }


def gain_margins(results: list[dict]) -> dict[str, list[float] | None]:
    """Per gain: [lowest, highest] factor, contiguous around ×1, with every case meeting the target.

    ``None`` when ×1 itself misses the target; a bound equal to ×1 means the first step already misses.
    """
    nominal = next(r for r in results if r["group"] == "nominal")
    out: dict[str, list[float] | None] = {}
    for name in dict.fromkeys(r["parameter"] for r in results if r["group"] == "gain"):
        if not nominal["meets_target"]:
            out[name] = None
            continue
        rows = sorted(
            (r["value"], r["meets_target"]) for r in results if r["group"] == "gain" and r["parameter"] == name
        )
        lo = hi = 1.0
        for f, ok in sorted((x for x in rows if x[0] < 1), reverse=True):
            if not ok:
                break
            lo = f
        for f, ok in (x for x in rows if x[0] > 1):
            if not ok:
                break
            hi = f
        out[name] = [lo, hi]
    return out


def run_robustness(
    platform: Platform,
    scenario,
    controller: str,
    gains: ControllerGains,
    *,
    rate_hz: float,
    duration_s: float = 4.0,
    seed: int = 0,
    jobs: int | None = None,
    base_conditions: RunConditions | None = None,
) -> dict:
    """All cases of :func:`build_cases`, in ``jobs`` threads (default: all cores). Returns the JSON document."""
    global _JOB
    cases = build_cases(platform, controller, gains, rate_hz, seed, base_conditions)
    traj = make_trajectory(scenario.trajectory, platform)
    refs = {r: precompute_references(platform, traj, r, duration_s) for r in sorted({c.rate_hz for c in cases})}
    _JOB = _Job(platform, scenario, controller, duration_s, cases, refs)
    t0 = time.perf_counter()
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(cases)))
    try:
        if jobs == 1:
            results = [_run_case(i) for i in range(len(cases))]
        else:
            with ThreadPoolExecutor(jobs) as pool:
                results = list(pool.map(_run_case, range(len(cases))))
    finally:
        _JOB = None
    return {
        "scenario": scenario.name,
        "controller": controller,
        "rate_hz": rate_hz,
        "duration_s": duration_s,
        "timing": "one-tick actuation delay unless the case says otherwise",
        "sensors": (base_conditions or RunConditions()).sensors,
        "pulse_period_s": (base_conditions or RunConditions()).servo_frame_s(platform),
        "target_m": [float(x) for x in target_m(scenario.name)],
        "cases": results,
        "gain_margins": gain_margins(results),
        "wall_s": time.perf_counter() - t0,
        "jobs": jobs,
    }


def _fmt(x) -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.3g}"


def robustness_table(doc: dict) -> str:
    """Markdown: one row per case, then the gain margins."""
    lines = [
        f"robustness of {doc['controller']} on {doc['scenario']} at {doc['rate_hz']:g} Hz, {doc['duration_s']:g} s, "
        f"{doc['timing']}, sensors {doc.get('sensors', 'scenario')}"
        + (f", {doc['pulse_period_s'] * 1e3:g} ms servo frame" if doc.get("pulse_period_s") else "")
        + f"; target per leg {', '.join(_fmt(x) for x in doc['target_m'])} m",
        "",
        "| case | worst leg m | worst/target | meets target | diverged |",
        "|---|---|---|---|---|",
    ]
    for r in doc["cases"]:
        legs = r["max_abs_error_after_1s_m"]
        lines.append(
            f"| {r['label']} | {_fmt(max(legs) if legs else None)} | {_fmt(r['worst_ratio_to_target'])} | "
            f"{'yes' if r['meets_target'] else 'no'} | {'yes' if r['diverged'] else 'no'} |"
        )
    lines += ["", "| gain | margin (factors keeping the target) |", "|---|---|"]
    for name, m in doc["gain_margins"].items():
        lines.append(f"| {name} | {'none (×1 misses)' if m is None else f'×{m[0]:g} … ×{m[1]:g}'} |")
    return "\n".join(lines)


def write_heatmap(doc: dict, path) -> None:
    """PNG: log10(worst leg / target) per gain and factor, and per rate / delay / noise / variant case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gains = list(doc["gain_margins"])
    grid = np.full((max(len(gains), 1), len(GAIN_FACTORS)), np.nan)
    div = np.zeros_like(grid, dtype=bool)
    for r in doc["cases"]:
        if r["group"] == "gain":
            i, j = gains.index(r["parameter"]), GAIN_FACTORS.index(r["value"])
            div[i, j] = r["diverged"]
            grid[i, j] = math.log10(r["worst_ratio_to_target"]) if r["worst_ratio_to_target"] else np.nan
    others = ["rate", "delay", "noise", "variant"]
    rows = [[r for r in doc["cases"] if r["group"] == g] for g in others]
    width = max(len(x) for x in rows)
    grid2 = np.full((len(others), width), np.nan)
    labels2 = [[""] * width for _ in others]
    for i, rs in enumerate(rows):
        for j, r in enumerate(rs):
            grid2[i, j] = math.log10(r["worst_ratio_to_target"]) if r["worst_ratio_to_target"] else np.nan
            labels2[i][j] = r["label"].replace("position_noise_std", "noise") + ("\nDIVERGED" if r["diverged"] else "")
    fig, axes = plt.subplots(2, 1, figsize=(10, 3 + 0.45 * len(gains) + 2.2), height_ratios=[max(len(gains), 1), 4])
    vmin, vmax = -2.0, 2.0
    cmap = plt.get_cmap("RdYlGn_r").with_extremes(bad="black")
    for ax, g, title in ((axes[0], grid, "each gain × factor"), (axes[1], grid2, "rate, delay, noise, plant variant")):
        im = ax.imshow(g, cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
        ax.set_title(f"{doc['controller']} on {doc['scenario']}: log10(worst leg / target), {title} (black: diverged)",
                     fontsize=9)  # fmt: skip
    axes[0].set_yticks(range(len(gains)), gains, fontsize=8)
    axes[0].set_xticks(range(len(GAIN_FACTORS)), [f"×{f:g}" for f in GAIN_FACTORS], fontsize=8)
    for i in range(len(gains)):
        for j in range(len(GAIN_FACTORS)):
            if div[i, j]:
                axes[0].text(j, i, "div", ha="center", va="center", color="white", fontsize=7)
    axes[1].set_yticks(range(len(others)), others, fontsize=8)
    axes[1].set_xticks([])
    for i in range(len(others)):
        for j in range(width):
            if not labels2[i][j]:  # no such case in this row: blank, not "diverged"
                axes[1].add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, color="white"))
            else:
                axes[1].text(j, i, labels2[i][j], ha="center", va="center", fontsize=6,
                             color="white" if np.isnan(grid2[i, j]) else "black")  # fmt: skip
    fig.colorbar(im, ax=axes, shrink=0.6, label="log10(worst/target); ≤ 0 meets it")
    fig.savefig(path, dpi=90)
    plt.close(fig)
