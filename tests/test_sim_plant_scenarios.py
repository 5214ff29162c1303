"""The named scenarios of docs/control.md build the plants they describe."""

import math

import numpy as np
import pytest

from sim_plant import thesis_leg_disturbance
from sim_plant.scenarios import SCENARIOS, make_scenario
from stewart_rt.config.loader import load_preset
from stewart_rt.core import kinematics as kin

G = 9.81


def test_every_spec_scenario_exists_with_its_preset_and_trajectory():
    expected = {
        "thesis-nominal": ("thesis", "thesis-4.1"),
        "thesis-payload": ("thesis", "thesis-4.1"),
        "thesis-payload-disturbance": ("thesis", "thesis-4.1"),
        "probe-nominal": ("rotary", "fig-2.12"),
        "probe-contact": ("rotary", "fig-2.12"),
        "probe-pivot": ("rotary", "pivot-pitch-15"),
    }
    assert {name: (s.preset, s.trajectory) for name, s in SCENARIOS.items()} == expected
    assert all(s.duration_s == 10.0 for name, s in SCENARIOS.items() if name != "probe-pivot")
    assert SCENARIOS["probe-pivot"].duration_s == 4.0  # 1 s at home, the pivot, and its settling


def test_an_unknown_scenario_names_the_valid_ones():
    with pytest.raises(ValueError, match=r"unknown name 'thesis-nominl'.*thesis-nominal, thesis-payload"):
        make_scenario("thesis-nominl")


def test_a_scenario_refuses_the_wrong_kind_of_platform(rotary):
    with pytest.raises(ValueError, match="needs a prismatic platform"):
        make_scenario("thesis-nominal").make_plant(rotary)


def test_thesis_payload_adds_200_kg_to_the_plant_only(thesis):
    nominal = make_scenario("thesis-nominal").make_plant(thesis)
    loaded = make_scenario("thesis-payload").make_plant(thesis)
    assert loaded.model.body.mass_kg == pytest.approx(thesis.mass.mass_kg + 200.0)
    assert nominal.model.body.mass_kg == pytest.approx(thesis.mass.mass_kg)
    assert thesis.mass.mass_kg == 32.0  # the controller's platform is untouched
    u = kin.leg_jacobian(thesis, np.zeros(6))[:, :3]
    extra = loaded.static_efforts(np.zeros(6)) - nominal.static_efforts(np.zeros(6))
    assert np.sum(extra[:, None] * u, axis=0)[2] == pytest.approx(200.0 * G)


def test_thesis_payload_disturbance_pushes_every_leg_with_the_thesis_force(thesis):
    plant = make_scenario("thesis-payload-disturbance").make_plant(thesis)
    t = 0.3
    plant.reset(np.zeros(6))
    hold = plant.static_efforts()
    # Cancel the disturbance at t = 0 and check the plant is in equilibrium: it feels exactly that force.
    plant.apply(efforts=hold - thesis_leg_disturbance(0.0))
    twist_dot, _ = plant.accelerations()
    np.testing.assert_allclose(twist_dot, 0.0, atol=1e-8)
    assert thesis_leg_disturbance(t)[0] == pytest.approx(1e4 * (2 + 18 * math.sin(20 * t)))


def test_probe_contact_has_the_contact_force_and_a_stiffness_error(rotary):
    nominal = make_scenario("probe-nominal").make_plant(rotary)
    contact = make_scenario("probe-contact").make_plant(rotary)
    k = rotary.servo.stiffness_nm_per_rad
    np.testing.assert_allclose(nominal.model.servo_stiffness, k)
    np.testing.assert_allclose(contact.model.servo_stiffness, k * np.array([1.1, 0.9] * 3))
    for plant in (nominal, contact):
        plant.reset(np.zeros(6))
        for _ in range(200):
            plant.step(1e-3)
    assert contact.state().pose[2] < nominal.state().pose[2] - 1e-4  # the probe is pushed back


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_each_scenario_plant_starts_in_equilibrium_unless_something_pushes_it(name):
    scenario = make_scenario(name)
    plant = scenario.make_plant(load_preset(scenario.preset), seed=1)
    plant.reset(np.zeros(6))
    for _ in range(10):
        plant.step(1e-3)
    moved = np.max(np.abs(plant.state().pose))
    pushed = scenario.actuator_disturbance is not None or scenario.external_wrench is not None
    assert (moved > 1e-5) if pushed else (moved < 1e-10)
