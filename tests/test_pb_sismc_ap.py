"""pb-sismc-ap: margin under the one-tick delay, the linearised loop behind it, and what K1, K2 do (docs/control.md)."""

import dataclasses

import numpy as np
import pytest

from sim_plant.disturbances import MatchedSinusoid
from sim_plant.plant import Plant
from stewart_rt.analysis.loop_analysis import disturbance_gain, spectral_radius
from stewart_rt.analysis.simulation import THESIS_MAX_ERROR_M, load_scenario, precompute_references, run_closed_loop
from stewart_rt.config.gains_files import load_gains
from stewart_rt.config.loader import load_preset
from stewart_rt.core.controllers import CONTROLLERS, make_controller
from stewart_rt.core.trajectories import make_trajectory

RATE = 1000.0
TICK = 1.0 / RATE
PAYLOAD_KAPPA = 32.0 / 232.0  # the model's translational mass over the payload plant's


@pytest.fixture(scope="module")
def thesis():
    return load_preset("thesis")


@pytest.fixture(scope="module")
def refs(thesis):
    sc = load_scenario("thesis-nominal")
    return precompute_references(thesis, make_trajectory(sc.trajectory, thesis), RATE, 2.0)


def test_registered_beside_pb_sismc():
    assert "pb-sismc-ap" in CONTROLLERS and "pb-sismc" in CONTROLLERS


def test_linearised_loop_explains_the_delay_margin(thesis):
    sismc = load_gains("thesis-1000hz", thesis, RATE).for_controller("pb-sismc")
    ap = load_gains("thesis-ap-1000hz", thesis, RATE).for_controller("pb-sismc-ap")
    kappas = [PAYLOAD_KAPPA, 0.3, 0.5, 0.77, 1.0]  # payload … nominal (0.77: inertia ×1.3)
    # the thesis structure is stable with ideal timing and not with the one-tick delay
    assert spectral_radius(sismc, RATE, 1.0, delayed=False, predict=False) < 1.0
    assert all(spectral_radius(sismc, RATE, k, delayed=True, predict=False) > 1.0 for k in kappas)
    # the predictor makes the delayed loop stable over the whole mass range; without it, it is not
    assert all(spectral_radius(ap, RATE, k, delayed=True, predict=True) < 1.0 for k in kappas)
    assert spectral_radius(ap, RATE, 1.0, delayed=True, predict=False) > 1.0


def test_holds_the_nominal_scenario_under_the_one_tick_delay_where_pb_sismc_diverges(thesis, refs):
    sc = load_scenario("thesis-nominal")
    gains = load_gains("thesis-ap-1000hz", thesis, RATE)
    ap = run_closed_loop(
        thesis, sc.make_plant(thesis), make_controller("pb-sismc-ap", thesis, gains, RATE), refs, RATE,
        actuation_delay_s=TICK,
    )  # fmt: skip
    assert not ap.diverged
    after = ap.record.t >= 1.0
    worst = np.max(np.abs(ap.record.error[after]), axis=0)
    assert np.all(worst < np.array(THESIS_MAX_ERROR_M["thesis-nominal"]["pb-sismc"]))  # every leg beats Table 4.3
    # the sliding variable settles into a band around 0: inside the linear zone |s| ≤ φ = dt²K2/α
    g = gains.for_controller("pb-sismc-ap")
    phi = TICK**2 * g.k2 / g.st_alpha
    assert np.all(np.max(np.abs(ap.record.s[after]), axis=0) < phi)
    assert np.max(np.abs(ap.record.s[ap.record.t >= 1.5])) < 0.1 * np.max(np.abs(ap.record.s))
    sismc = run_closed_loop(
        thesis, sc.make_plant(thesis), make_controller("pb-sismc", thesis, load_gains(None, thesis, RATE), RATE),
        refs, RATE, actuation_delay_s=TICK,
    )  # fmt: skip
    assert sismc.diverged


def test_finding_k1_is_inert_and_k2_only_sets_the_linear_zone(thesis):
    """A measurement, not a wish: near the surface the semi-implicit step is r = w + γ s/dt, w⁺ = w + α s/dt.

    Under the payload and disturbance, with ideal timing and the shipped PB-SISMC set, K1 ×0.5 or
    ×2 and K2 ×2 leave every sample of the run unchanged, because |s| never leaves the linear zone
    (K1 acts only outside it, K2 only sets its width φ). So the super-twisting term does no work
    of its own there: what runs is a linear high-gain controller (docs/control.md).
    """
    sc = load_scenario("thesis-payload-disturbance")
    refs = precompute_references(thesis, make_trajectory(sc.trajectory, thesis), RATE, 1.5)
    base = load_gains("thesis-1000hz", thesis, RATE).for_controller("pb-sismc")

    def run(**scale):
        g = dataclasses.replace(base, **{k: getattr(base, k) * f for k, f in scale.items()})
        return run_closed_loop(thesis, sc.make_plant(thesis), make_controller("pb-sismc", thesis, g, RATE), refs, RATE)

    ref = run()
    phi = TICK**2 * base.k2[0] / base.st_alpha[0]
    assert np.max(np.abs(ref.record.s)) < phi  # never outside the linear zone
    for scale in ({"k1": 0.5}, {"k1": 2.0}, {"k2": 2.0}):
        np.testing.assert_array_equal(run(**scale).record.error, ref.record.error)


def test_the_predictors_disturbance_estimate_cuts_a_matched_disturbance_as_the_linear_loop_predicts(thesis, refs):
    """From commanded accelerations alone the predictor assumes no disturbance acts: under one, the
    controller's e is off the true error by about ½h²δ, and the loop regulates the wrong thing.
    ``predict_disturbance_hz`` adds δ̂ (measured less commanded acceleration, low-passed) to the
    prediction; on the nominal plant, at the shipped gains, the linear one-leg loop predicts how much
    that cuts a 20 rad/s matched disturbance, and the nonlinear run agrees (docs/control.md)."""
    base = load_gains("thesis-ap-1000hz", thesis, RATE).for_controller("pb-sismc-ap")
    results = {}
    for hz in (0.0, 30.0):
        g = dataclasses.replace(base, predict_disturbance_hz=hz)
        plant = Plant(thesis, actuator_disturbance=MatchedSinusoid(0.0, 1e4, 20.0))
        run = run_closed_loop(thesis, plant, make_controller("pb-sismc-ap", thesis, g, RATE), refs, RATE,
                              actuation_delay_s=TICK)  # fmt: skip
        assert not run.diverged
        after = run.record.t >= 1.0
        true = np.max(np.abs(run.record.error[after]))
        seen_gap = np.max(np.abs(run.record.e[after] - run.record.error[after]))
        results[hz] = (true, seen_gap, disturbance_gain(g, RATE, 1.0, 20.0))
    (true0, gap0, lin0), (true30, gap30, lin30) = results[0.0], results[30.0]
    assert gap0 > 0.25 * true0  # without δ̂ the controller does not see a third of its error
    assert gap30 < 0.2 * gap0
    assert lin0 / lin30 > 5.0
    assert 0.7 < (true0 / true30) / (lin0 / lin30) < 1.4  # the linear loop's prediction holds
    # why no shipped set uses it yet: at these gains δ̂ makes the payload's loop (κ = 0.138) unstable
    assert spectral_radius(dataclasses.replace(base, predict_disturbance_hz=30.0), RATE, PAYLOAD_KAPPA) > 1.0
    assert spectral_radius(base, RATE, PAYLOAD_KAPPA) < 1.0


def test_a_declared_payload_with_the_disturbance_estimate_meets_the_thesis_under_the_delay_but_not_off_centre(thesis):
    """The required disturbance figure (every leg under the thesis's worst, 2.3e-3 m) under the
    one-tick delay: reached when the model is told the payload (m̂ = 200 kg from reset, no
    adaptation) and the prediction carries δ̂ — at the shipped gains, which never saw this case.
    What limits it is that knowledge: the same payload 5 cm above where it is declared diverges
    (docs/control.md, "What the prediction did not know")."""
    sc = load_scenario("thesis-payload-disturbance")
    refs = precompute_references(thesis, make_trajectory(sc.trajectory, thesis), RATE, 3.0)
    base = load_gains("thesis-ap-1000hz", thesis, RATE).for_controller("pb-sismc-ap")
    told = dataclasses.replace(base, payload_initial_kg=200.0, adapt_rate=0.0, predict_disturbance_hz=100.0)

    def run(gains, variants=()):
        ctl = make_controller("pb-sismc-ap", thesis, gains, RATE)
        plant = sc.make_plant(thesis, variants=variants)
        out = run_closed_loop(thesis, plant, ctl, refs, RATE, actuation_delay_s=TICK, engine="compiled")
        return out, ctl

    known, ctl = run(told)
    assert ctl.payload_estimate_kg == 200.0
    assert not known.diverged
    after = known.record.t >= 1.0
    worst = np.max(np.abs(known.record.error[after]), axis=0)
    assert np.all(worst < max(THESIS_MAX_ERROR_M["thesis-payload-disturbance"]["pb-sismc"]))
    shipped, _ = run(base)
    assert np.max(np.abs(shipped.record.error[shipped.record.t >= 1.0])) > 10 * worst.max()
    off_centre, _ = run(told, variants=("payload-com-high",))
    assert off_centre.diverged


def test_finding_under_the_delay_k2_does_work_only_by_destabilising(thesis):
    """With the declared-payload set under the disturbance, s settles into a band around 0 well inside
    the linear zone; K2 ×0.1 (zone still wider than |s| after the start) changes nothing after 1 s, and
    K2 ×0.01, where the super-twisting law does act, diverges (docs/control.md, "The super-twisting
    term is inert")."""
    sc = load_scenario("thesis-payload-disturbance")
    refs = precompute_references(thesis, make_trajectory(sc.trajectory, thesis), RATE, 2.0)
    told = dataclasses.replace(
        load_gains("thesis-ap-1000hz", thesis, RATE).for_controller("pb-sismc-ap"),
        payload_initial_kg=200.0, adapt_rate=0.0, predict_disturbance_hz=100.0,
    )  # fmt: skip

    def run(k2_scale):
        g = dataclasses.replace(told, k2=told.k2 * k2_scale)
        ctl = make_controller("pb-sismc-ap", thesis, g, RATE)
        return run_closed_loop(
            thesis, sc.make_plant(thesis), ctl, refs, RATE, actuation_delay_s=TICK, engine="compiled"
        )

    ref = run(1.0)
    after = ref.record.t >= 1.0
    phi = TICK**2 * told.k2[0] / told.st_alpha[0]
    assert np.max(np.abs(ref.record.s[after])) < 0.1 * phi
    worst = np.max(np.abs(ref.record.error[after]))
    narrower = run(0.1)  # only the first milliseconds' |s| leaves the zone: the same after 1 s
    assert abs(np.max(np.abs(narrower.record.error[after])) - worst) < 0.01 * worst
    assert run(0.01).diverged
