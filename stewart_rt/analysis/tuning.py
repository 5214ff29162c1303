"""Particle swarm gain tuning (eq. 3.67–3.69, Table 3.1) over a closed-loop scenario.

    V ← w V + c1 r1 (P_best − X) + c2 r2 (G_best − X)      (eq. 3.67)
    X ← X + V                                              (eq. 3.68)
    F = Σ_legs ∫|e| dt  (IAE, eq. 3.69 with unit weight)  or  Σ_legs ∫ t|e| dt (ITAE)

Several scenarios can be scored at once (their weighted costs add up), so one gain set has to
hold in all of them: a set tuned on the disturbance case alone may diverge on the nominal plant.

Table 3.1 defaults: swarm 20, 50 iterations, w = 1 damped by 0.9 per iteration, c1 = c2 = 1.5.
Deviations: the search runs over log10 of each gain (they span decades) inside bounds; a
particle that leaves the box is put back on its face with that velocity component zeroed; the
first particle starts at the given gains, so the result is never worse than the start. Each
evaluation stops as soon as its running cost passes the particle's own best (the cost only
grows with time, so this cannot change which particle wins) — most later runs stop early.

Own implementation rather than pyswarms (1.3.0, last release 2021): pyswarms has no per-iteration
inertia damping of Table 3.1 without subclassing, evaluates the whole swarm through one callback
(so it cannot pass each particle's best as an early-stop bound), and its multiprocessing pickles
the objective; the update itself is the few lines below.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from tqdm import tqdm

from stewart_rt.analysis.compiled_runner import (
    END_COST_LIMIT,
    END_OK,
    PreparedCase,
    ReferenceTable,
    prepare_case,
    run_case,
)
from stewart_rt.analysis.ensemble import default_workers, map_runs
from stewart_rt.analysis.simulation import precompute_references, run_closed_loop
from stewart_rt.core.controllers import make_controller
from stewart_rt.core.gains import ControllerGains
from stewart_rt.core.geometry import Platform

DIVERGED_COST = 1e6
_SCALARS = ("velocity_filter_hz", "adapt_rate", "payload_max_kg", "predict_ticks")


@dataclass(frozen=True)
class Dimension:
    """One searched gain: its ControllerGains field, bounds, and whether it is searched in log10."""

    name: str
    lo: float
    hi: float
    log: bool = True

    def to_unit(self, value: float) -> float:
        v = min(max(value, self.lo), self.hi)
        return math.log10(v) if self.log else v

    def from_unit(self, u: float) -> float:
        return 10.0**u if self.log else u

    @property
    def bounds(self) -> tuple[float, float]:
        return (math.log10(self.lo), math.log10(self.hi)) if self.log else (self.lo, self.hi)


#: settings a controller's gains table may carry that PSO does not search: ``tune`` keeps them at
#: the starting set's values (docs/control.md); ``robustness`` sweeps them when a set uses them
FIXED_SETTINGS: dict[str, tuple[str, ...]] = {"pb-sismc-ap": ("predict_disturbance_hz", "payload_initial_kg")}


def search_space(controller: str, platform: Platform) -> list[Dimension]:
    """The gains PSO searches for a controller, with bounds per actuator kind (scalar per gain)."""
    if platform.is_rotary:
        pid = [Dimension("kp", 10.0, 1e5), Dimension("kd", 1.0, 500.0), Dimension("ki", 10.0, 1e7)]
        st = [Dimension("k1", 1e-2, 1e3), Dimension("k2", 1.0, 1e7)]
        k3 = Dimension("k3", 1e-3, 1e3)
        pd = [Dimension("pd_kp", 10.0, 1e5), Dimension("pd_kd", 1.0, 500.0)]
        vf = Dimension("velocity_filter_hz", 5.0, 250.0)
    else:
        pid = [Dimension("kp", 1e2, 1e6), Dimension("kd", 10.0, 2e3), Dimension("ki", 1e3, 1e9)]
        st = [Dimension("k1", 1.0, 1e5), Dimension("k2", 1e3, 1e8)]
        k3 = Dimension("k3", 1.0, 1e5)
        pd = [Dimension("pd_kp", 1e2, 1e6), Dimension("pd_kd", 10.0, 2e3)]
        vf = Dimension("velocity_filter_hz", 20.0, 2000.0)
    semi = [Dimension("st_alpha", 0.01, 0.6, log=False), Dimension("st_gamma", 0.3, 1.9, log=False)]
    adaptive = [Dimension("adapt_rate", 1e-2, 1e4), Dimension("predict_ticks", 0.5, 1.5, log=False)]
    spaces = {
        "pd+": [*pd, vf],
        "pb-sismc-ap": [*pid, *st, *semi, vf, *adaptive],
        "pid-ct": [*pid, vf],
        "pb-ismc": [*pid, k3, vf],
        "pb-sismc": [*pid, *st, *semi, vf],
    }
    if controller not in spaces:
        raise ValueError(f"controller: {controller!r} has no gains to tune (tunable: {', '.join(spaces)})")
    return spaces[controller]


def gains_from_vector(space: list[Dimension], x: np.ndarray, base: ControllerGains) -> ControllerGains:
    kwargs = {}
    for d, u in zip(space, x, strict=True):
        v = d.from_unit(float(u))
        kwargs[d.name] = v if d.name in _SCALARS else np.full(6, v)
    return replace(base, **kwargs)


def vector_from_gains(space: list[Dimension], gains: ControllerGains) -> np.ndarray:
    out = []
    for d in space:
        v = getattr(gains, d.name)
        v = float(v) if d.name in _SCALARS else float(np.mean(v))
        if d.name == "velocity_filter_hz" and v == 0.0:
            v = d.hi
        out.append(d.to_unit(v if v > 0 or not d.log else d.lo))
    return np.array(out)


# ---------------------------------------------------------------------------
# Cost of one particle. Worker processes inherit the job through fork (no pickling of plants).


@dataclass
class TuneJob:
    """What one evaluation needs: the platform, and per scenario a plant factory and references."""

    platform: Platform
    cases: list[tuple[Callable[[], object], list, float]]  # plant factory, references, weight
    controller: str
    rate_hz: float
    duration_s: float
    cost: str
    base: ControllerGains
    space: list[Dimension]
    actuation_delay_s: float = 0.0
    prepared: list[tuple[PreparedCase, float]] = field(default_factory=list)  # engine "compiled": case, weight


_JOB: TuneJob | None = None


def _evaluate_compiled(job: TuneJob, x: np.ndarray, limit: float) -> float:
    """:func:`_evaluate` on the compiled runner: the prepared cases, one kernel call each."""
    gains = gains_from_vector(job.space, x, job.base)
    total = 0.0
    for case, weight in job.prepared:
        ctl = make_controller(job.controller, job.platform, gains, job.rate_hz)
        run = run_case(case, ctl, cost=job.cost, cost_limit=(limit - total) / weight, record=False)
        if run.end not in (END_OK, END_COST_LIMIT):
            return DIVERGED_COST
        total += weight * run.cost
        if run.end == END_COST_LIMIT:
            break
    return total


def _evaluate(x: np.ndarray, limit: float) -> float:
    job = _JOB
    assert job is not None
    if job.prepared:
        return _evaluate_compiled(job, x, limit)
    gains = gains_from_vector(job.space, x, job.base)
    total = 0.0
    for make_plant, references, weight in job.cases:
        ctl = make_controller(job.controller, job.platform, gains, job.rate_hz)
        result = run_closed_loop(
            job.platform,
            make_plant(),
            ctl,
            references,
            job.rate_hz,
            cost=job.cost,
            cost_limit=(limit - total) / weight,
            record=False,
            actuation_delay_s=job.actuation_delay_s,
        )
        if result.diverged:
            return DIVERGED_COST
        total += weight * result.cost
        if result.aborted:
            break
    return total


@dataclass
class TuneResult:
    gains: ControllerGains
    cost: float
    start_cost: float
    history: list[float]  # best cost after each iteration
    evaluations: int
    wall_s: float


def pso(
    evaluate_batch: Callable[[np.ndarray, np.ndarray], np.ndarray],
    bounds: np.ndarray,
    x0: np.ndarray | None = None,
    *,
    swarm: int = 20,
    iterations: int = 50,
    inertia: float = 1.0,
    inertia_damping: float = 0.9,
    c1: float = 1.5,
    c2: float = 1.5,
    seed: int = 0,
    on_iteration: Callable[[int, float], None] | None = None,
) -> tuple[np.ndarray, float, list[float]]:
    """Minimise with PSO (eq. 3.67–3.68). ``evaluate_batch(X, limits)`` returns costs (n,).

    ``bounds`` is (dims, 2). Returns (best x, best cost, best cost after each iteration).
    """
    rng = np.random.default_rng(seed)
    lo, hi = bounds[:, 0], bounds[:, 1]
    dims = lo.size
    X = rng.uniform(lo, hi, (swarm, dims))
    if x0 is not None:
        X[0] = np.clip(x0, lo, hi)
    V = rng.uniform(-1, 1, (swarm, dims)) * (hi - lo) * 0.1
    P = X.copy()
    p_cost = evaluate_batch(X, np.full(swarm, np.inf))
    g = int(np.argmin(p_cost))
    G, g_cost = P[g].copy(), float(p_cost[g])
    history = [g_cost]
    if on_iteration:
        on_iteration(0, g_cost)
    w = inertia
    for it in range(1, iterations):
        r1, r2 = rng.random((swarm, dims)), rng.random((swarm, dims))
        V = w * V + c1 * r1 * (P - X) + c2 * r2 * (G - X)
        X = X + V
        out = (X < lo) | (X > hi)
        X = np.clip(X, lo, hi)
        V[out] = 0.0
        cost = evaluate_batch(X, p_cost)
        better = cost < p_cost
        P[better], p_cost[better] = X[better], cost[better]
        g = int(np.argmin(p_cost))
        if p_cost[g] < g_cost:
            G, g_cost = P[g].copy(), float(p_cost[g])
        history.append(g_cost)
        w *= inertia_damping
        if on_iteration:
            on_iteration(it, g_cost)
    return G, g_cost, history


def tune(
    platform: Platform,
    cases: list[tuple[Callable[[], object], object, float]],
    controller: str,
    base: ControllerGains,
    *,
    rate_hz: float,
    duration_s: float,
    cost: str = "iae",
    swarm: int = 20,
    iterations: int = 50,
    seed: int = 0,
    jobs: int | None = None,
    progress: bool = True,
    actuation_delay_s: float = 0.0,
    engine: str = "compiled",
) -> TuneResult:
    """PSO over ``controller``'s gains; ``cases`` are (plant factory, trajectory, weight): weighted costs add.

    ``jobs`` workers (default: all cores) share the work of each iteration: threads over the
    compiled runner (``engine="compiled"``, each case's plant built and prepared once), or
    forked processes over the Python loop (``engine="python"``, a fresh plant per run).
    """
    if engine not in ("compiled", "python"):
        raise ValueError(f"engine: must be 'compiled' or 'python', got {engine!r}")
    global _JOB
    if cost not in ("iae", "itae"):
        raise ValueError(f"cost: must be 'iae' or 'itae', got {cost!r}")
    space = search_space(controller, platform)
    ref_cache: dict[int, list] = {}
    resolved = []
    for make_plant, trajectory, weight in cases:
        if id(trajectory) not in ref_cache:
            ref_cache[id(trajectory)] = precompute_references(platform, trajectory, rate_hz, duration_s)
        resolved.append((make_plant, ref_cache[id(trajectory)], float(weight)))
    t0 = time.perf_counter()
    prepared = []
    if engine == "compiled":
        tables: dict[int, ReferenceTable] = {}
        for make_plant, references, weight in resolved:
            if id(references) not in tables:
                tables[id(references)] = ReferenceTable.from_references(references)
            case = prepare_case(platform, make_plant(), tables[id(references)], rate_hz, actuation_delay_s)
            prepared.append((case, weight))
    _JOB = TuneJob(platform, resolved, controller, rate_hz, duration_s, cost, base, space, actuation_delay_s, prepared)
    bounds = np.array([d.bounds for d in space])
    x0 = vector_from_gains(space, base)
    jobs = max(1, jobs or default_workers())
    start_cost = _evaluate(x0, math.inf)
    n_evals = 0
    pool = mp.get_context("fork").Pool(jobs) if jobs > 1 and engine == "python" else None

    def batch(X: np.ndarray, limits: np.ndarray) -> np.ndarray:
        nonlocal n_evals
        n_evals += len(X)
        args = list(zip(X, limits, strict=True))
        if engine == "compiled":
            return np.array(map_runs(lambda i: _evaluate(*args[i]), len(args), jobs))
        if pool is None:
            return np.array([_evaluate(x, lim) for x, lim in args])
        return np.array(pool.starmap(_evaluate, args, chunksize=1))

    bar = None
    if progress:
        bar = tqdm(total=iterations, desc=f"PSO {controller}", unit="it")

    def on_iteration(it: int, best: float) -> None:
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"best {cost.upper()} {best:.4g}")

    try:
        G, g_cost, history = pso(
            batch, bounds, x0, swarm=swarm, iterations=iterations, seed=seed, on_iteration=on_iteration
        )
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
        if bar is not None:
            bar.close()
        _JOB = None
    return TuneResult(
        gains=gains_from_vector(space, G, base),
        cost=g_cost,
        start_cost=start_cost,
        history=history,
        evaluations=n_evals + 1,
        wall_s=time.perf_counter() - t0,
    )
