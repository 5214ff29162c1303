"""The named evaluation scenarios of docs/control.md (thesis Chapter 4), as plant set-ups.

A scenario names its preset and its trajectory (resolved by ``stewart_rt.core.trajectories``) and
builds the plant the controller runs against. Only the plant changes between scenarios: the
controller keeps the nominal model (32 kg on the thesis preset, the shipped servo figures).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

from stewart_rt.core.geometry import Platform

from .bodies import Payload
from .disturbances import AxialForce, MatchedSinusoid, probe_contact_wrench, thesis_leg_disturbance
from .plant import Plant
from .sensors import SensorConfig

#: Named plant variants (model errors the controller does not know), combinable on any scenario:
#: name → what it changes in the plant. docs/sim_plant.md.
PLANT_VARIANTS: dict[str, str] = {
    "leg-masses": "the preset's Table 2.3 leg masses and inertias on in the plant (prismatic preset)",
    "payload-com-high": "the payload's centre of mass 5 cm above the platform origin (without a payload: "
    "the platform's own centre of mass)",
    "inertia-error": "the platform's inertia ×1.3",
}
PAYLOAD_COM_HIGH_M = 0.05
INERTIA_ERROR_SCALE = 1.3


def parse_plant_variants(spec: str | Iterable[str] | None) -> tuple[str, ...]:
    """``"leg-masses,inertia-error"`` (or a list) → the variant names, checked, in a stable order."""
    if spec is None:
        return ()
    names = [n.strip() for n in (spec.split(",") if isinstance(spec, str) else spec) if n.strip()]
    for n in names:
        if n not in PLANT_VARIANTS:
            raise ValueError(f"plant variant: unknown {n!r} (expected one of {', '.join(PLANT_VARIANTS)})")
    return tuple(v for v in PLANT_VARIANTS if v in names)


#: ±10 % servo stiffness error of probe-contact, per servo (legs 1..6): the controller believes k.
PROBE_CONTACT_STIFFNESS_SCALE = (1.1, 0.9, 1.1, 0.9, 1.1, 0.9)


@dataclass(frozen=True)
class Scenario:
    """One evaluation scenario: what the plant is, and what the platform is asked to do."""

    name: str
    preset: str  # "thesis" | "rotary"
    trajectory: str  # a stewart_rt.core.trajectories name
    description: str
    duration_s: float = 10.0
    payload: Payload | None = None
    actuator_disturbance: MatchedSinusoid | None = None
    external_wrench: AxialForce | None = None
    servo_stiffness_scale: tuple[float, ...] | None = None

    def make_plant(
        self,
        platform: Platform,
        seed: int = 0,
        sensors: SensorConfig | None = None,
        variants: Iterable[str] = (),
        **options,
    ) -> Plant:
        """The plant for this scenario on ``platform`` (normally ``load_preset(self.preset)``).

        ``variants`` are names from :data:`PLANT_VARIANTS`; ``options`` go to :class:`Plant`
        (e.g. ``physics_dt``, ``servo_calibration``).
        """
        variants = parse_plant_variants(list(variants))
        payload = self.payload
        if "leg-masses" in variants:
            options.setdefault("leg_masses", True)
        if "payload-com-high" in variants:
            high = (0.0, 0.0, PAYLOAD_COM_HIGH_M)
            if payload is not None:
                payload = replace(payload, offset_m=high)
            else:
                options.setdefault("body_com_offset_m", high)
        if "inertia-error" in variants:
            options.setdefault("inertia_scale", INERTIA_ERROR_SCALE)
        wanted = "rotary" if self.preset == "rotary" else "prismatic"
        if platform.actuator != wanted:
            raise ValueError(
                f"scenario {self.name}: needs a {wanted} platform (preset {self.preset!r}), "
                f"got {platform.name!r} ({platform.actuator})"
            )
        servo_model = None
        if self.servo_stiffness_scale is not None:
            k = platform.servo.stiffness_nm_per_rad
            servo_model = [replace(platform.servo, stiffness_nm_per_rad=k * s) for s in self.servo_stiffness_scale]
        return Plant(
            platform,
            seed=seed,
            payload=payload,
            actuator_disturbance=self.actuator_disturbance,
            external_wrench=self.external_wrench,
            servo_model=options.pop("servo_model", servo_model),
            sensors=sensors,
            **options,
        )


_THESIS_PAYLOAD = Payload(mass_kg=200.0)  # a point mass at the platform centre

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("thesis-nominal", "thesis", "thesis-4.1", "eq. 4.1 on the nominal 32 kg platform (Table 4.3)"),
        Scenario(
            "thesis-payload",
            "thesis",
            "thesis-4.1",
            "+200 kg at the platform centre, plant only; the controller keeps 32 kg (Table 4.4)",
            payload=_THESIS_PAYLOAD,
        ),
        Scenario(
            "thesis-payload-disturbance",
            "thesis",
            "thesis-4.1",
            "the payload plus 1e4·(2 + 18 sin 20t) N on every leg (Table 4.5)",
            payload=_THESIS_PAYLOAD,
            actuator_disturbance=thesis_leg_disturbance,
        ),
        Scenario(
            "probe-nominal",
            "rotary",
            "fig-2.12",
            "Fig. 2.12 motion with the ultrasound probe mounted (its mass is in the rotary preset)",
        ),
        Scenario(
            "probe-contact",
            "rotary",
            "fig-2.12",
            "probe contact 5 + 3 sin(2π·0.25 t) N along the probe axis, servo stiffness ±10 %",
            external_wrench=probe_contact_wrench,
            servo_stiffness_scale=PROBE_CONTACT_STIFFNESS_SCALE,
        ),
        Scenario(
            "probe-pivot",
            "rotary",
            "pivot-pitch-15",
            "a 15° pitch pivot about the probe tip after 1 s at home, in contact as probe-contact is",
            duration_s=4.0,
            external_wrench=probe_contact_wrench,
            servo_stiffness_scale=PROBE_CONTACT_STIFFNESS_SCALE,
        ),
    )
}


def make_scenario(name: str) -> Scenario:
    """A scenario by name; an unknown name is a ValueError listing the valid ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"scenario: unknown name {name!r} (expected one of {', '.join(SCENARIOS)})") from None
