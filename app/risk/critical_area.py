"""The UA's critical area on the ground (JARUS SORA 2.5 Annex F), computed by the ``casex`` package.

The critical area is the ground a crashing aircraft makes lethal for a standing person: the glide-and-slide
footprint plus the person's own radius. SORA 2.5 uses it, with the population density, to set the intrinsic
ground risk class; this module only computes the area and never a GRC. The formulas are casex's (JARUS-QM,
CC BY 4.0): nothing is re-derived here. The scenario follows casex's reproduction of Annex F's iGRC table:
impact at the UA's maximum speed and 35 degrees (Annex F's glide scenario), Annex F's friction coefficient
and its coefficient of restitution for that angle, no fuel deflagration (battery UA).

Two figures are given: without the obstacle reduction (every metre of slide lethal: the conservative one,
and the one a report leads with) and with Annex F's reduction for obstacles, which applies only where the
ground is not open (the imagery's sheltering share says how open it is).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata

from app.errors import DomainError

IMPACT_ANGLE_DEG = 35  # Annex F's scenario angle for a glide impact (casex AnnexFParms.scenario_angles[1])
LIMITS = {"dimension_m": (0.05, 40.0), "speed_ms": (0.5, 250.0), "mass_kg": (0.01, 25_000.0)}
"""Accepted input ranges: Annex F's table spans 1-40 m characteristic dimension and up to 200 m/s."""


class CriticalAreaError(DomainError, ValueError):
    """UA figures that the critical-area model cannot use; the message says which and why."""


@dataclass(frozen=True)
class UaSpec:
    """What the model needs of the UA: characteristic dimension (wingspan, rotor diameter, or rotor tip to
    rotor tip for a multirotor), maximum speed and take-off mass."""

    dimension_m: float
    speed_ms: float
    mass_kg: float

    def validate(self) -> UaSpec:
        for name, (lo, hi) in LIMITS.items():
            value = getattr(self, name)
            if value is None or not lo <= float(value) <= hi:
                raise CriticalAreaError(f"UA {name.replace('_', ' ')} must be between {lo:g} and {hi:g}, "
                                        f"got {value}")
        return self


def casex_version() -> str:
    return metadata.version("casex")


def critical_area(spec: UaSpec) -> dict:
    """Critical area of ``spec`` (m^2) with casex's JARUS model, with and without obstacle reduction, and the
    inputs and scenario that produced it (JSON-ready; a fresh copy each call). Computed once per UA: every flight
    listing shows it, and casex (with matplotlib) is imported on first use only."""
    return copy.deepcopy(_critical_area(spec.validate()))


@lru_cache(maxsize=256)
def _critical_area(spec: UaSpec) -> dict:
    import casex

    afp = casex.AnnexFParms()
    aircraft = casex.AircraftSpecs(casex.enums.AircraftType.GENERIC, float(spec.dimension_m), float(spec.mass_kg))
    aircraft.set_friction_coefficient(afp.friction_coefficient)
    aircraft.set_fuel_type(casex.enums.FuelType.GASOLINE)
    aircraft.set_fuel_quantity(0)
    aircraft.set_coefficient_of_restitution(casex.AnnexFParms.CoR_from_impact_angle(IMPACT_ANGLE_DEG))
    model = casex.CriticalAreaModels()
    open_ground = model.critical_area(aircraft, float(spec.speed_ms), IMPACT_ANGLE_DEG, use_obstacle_reduction=False)
    with_obstacles = model.critical_area(aircraft, float(spec.speed_ms), IMPACT_ANGLE_DEG, use_obstacle_reduction=True)
    return {
        "inputs": {"dimension_m": float(spec.dimension_m), "speed_ms": float(spec.speed_ms),
                   "mass_kg": float(spec.mass_kg)},
        "critical_area_m2": float(open_ground[0]),
        "critical_area_with_obstacles_m2": float(with_obstacles[0]),
        "glide_distance_m": float(open_ground[5]),
        "slide_distance_m": float(open_ground[6]),
        "scenario": {"impact_angle_deg": IMPACT_ANGLE_DEG, "impact_speed_ms": float(spec.speed_ms),
                     "friction_coefficient": float(afp.friction_coefficient),
                     "coefficient_of_restitution": float(aircraft.coefficient_of_restitution),
                     "person_radius_m": float(casex.AnnexFParms.person_radius), "deflagration": False},
        "model": f"JARUS SORA 2.5 Annex F critical area model, casex {casex_version()} (JARUS-QM, CC BY 4.0)",
        "note": "the critical area alone; it is not a ground risk class. Without obstacle reduction every metre "
                "of the slide counts (conservative); the reduction applies only where obstacles are present.",
    }
