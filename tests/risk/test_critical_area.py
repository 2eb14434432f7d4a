"""The UA critical area (app.risk.critical_area) against casex and the figures Annex F publishes."""

from __future__ import annotations

import casex
import pytest

from app.risk.critical_area import IMPACT_ANGLE_DEG, CriticalAreaError, UaSpec, critical_area


def casex_direct(width: float, speed: float, mass: float, obstacles: bool) -> float:
    """casex's own iGRC-table recipe (casex.AnnexFTables.iGRC_tables, 35 degree column), called directly."""
    afp = casex.AnnexFParms()
    aircraft = casex.AircraftSpecs(casex.enums.AircraftType.GENERIC, width, mass)
    aircraft.set_friction_coefficient(afp.friction_coefficient)
    aircraft.set_fuel_quantity(0)
    aircraft.set_coefficient_of_restitution(casex.AnnexFParms.CoR_from_impact_angle(35))
    return casex.CriticalAreaModels().critical_area(aircraft, speed, 35, use_obstacle_reduction=obstacles)[0]


@pytest.mark.parametrize("column", range(5))
def test_annex_f_reference_aircraft(column):
    """Annex F's five reference UA (1 m / 25 m/s / 3 kg ... 40 m / 200 m/s): our figures are casex's, and with
    obstacle reduction they land within 40 % of the critical areas Annex F's iGRC table is built on
    (8, 80, 800, 8 000, 43 000 m^2; the table rounds them up into classes)."""
    ref = casex.AnnexFParms().CA_parms[column]
    out = critical_area(UaSpec(ref.wingspan, ref.cruise_speed, ref.mass))
    assert out["critical_area_m2"] == pytest.approx(casex_direct(ref.wingspan, ref.cruise_speed, ref.mass, False))
    assert out["critical_area_with_obstacles_m2"] == pytest.approx(
        casex_direct(ref.wingspan, ref.cruise_speed, ref.mass, True))
    assert out["critical_area_with_obstacles_m2"] <= out["critical_area_m2"]  # the reduction never adds area
    assert 0.6 * ref.critical_area_target <= out["critical_area_with_obstacles_m2"] <= 1.4 * ref.critical_area_target
    assert out["scenario"]["impact_angle_deg"] == IMPACT_ANGLE_DEG and out["inputs"]["mass_kg"] == ref.mass
    assert "casex" in out["model"] and "not a ground risk class" in out["note"]


def test_faster_and_larger_aircraft_make_more_critical_area():
    base = critical_area(UaSpec(2.0, 20.0, 10.0))["critical_area_m2"]
    assert critical_area(UaSpec(2.0, 40.0, 10.0))["critical_area_m2"] > base
    assert critical_area(UaSpec(4.0, 20.0, 10.0))["critical_area_m2"] > base


@pytest.mark.parametrize("spec, field", [(UaSpec(0, 20, 10), "dimension"), (UaSpec(1, 1000, 10), "speed"),
                                         (UaSpec(1, 20, -1), "mass"), (UaSpec(80, 20, 10), "dimension")])
def test_out_of_range_aircraft_are_refused_by_name(spec, field):
    with pytest.raises(CriticalAreaError, match=field):
        critical_area(spec)
