"""The shipped example facilities: they load and are physically consistent."""

from __future__ import annotations

import pytest

from twin.spec import Facility, load_facility
from twin.spec.load import DATA_DIR
from twin.weather import station_normals

SQFT_M2 = 0.09290304  # exact (international foot)
FILES = sorted(p for p in DATA_DIR.glob("*.toml") if p.stem not in ("equipment-templates", "recipes"))


@pytest.fixture(scope="module")
def facilities() -> dict[str, Facility]:
    return {p.stem: load_facility(p) for p in FILES}


def test_required_facilities_present(facilities):
    assert {"small-indoor-farm", "nevada-desert-40k", "illinois-continental-120k", "glass-greenhouse",
            "florida-subtropical"} <= set(facilities)


def test_paper_case_study_areas(facilities):
    nv, il = facilities["nevada-desert-40k"], facilities["illinois-continental-120k"]
    assert nv.floor_area_m2 == pytest.approx(40_000 * SQFT_M2, rel=0.01)
    assert il.floor_area_m2 == pytest.approx(120_000 * SQFT_M2, rel=0.01)
    assert 12 <= len(nv.zones) <= 20 and 25 <= len(il.zones) <= 35
    assert 2 <= len(facilities["small-indoor-farm"].zones) <= 4
    assert nv.location.state == "NV" and il.location.state == "IL"


def test_hvac_families(facilities):
    nv_types = {e.type for z in facilities["nevada-desert-40k"].zones for e in z.equipment}
    assert {"rooftop_unit", "split", "dehumidifier", "led"} <= nv_types
    il_types = {e.type for z in facilities["illinois-continental-120k"].zones for e in z.equipment}
    assert "chilled_water" in il_types or "heat_pump" in il_types


def test_greenhouse_has_vents_screens_and_pipe_heating(facilities):
    gh = facilities["glass-greenhouse"]
    for z in (z for z in gh.zones if z.kind == "greenhouse"):
        kinds = {(e.type, getattr(e, "kind", None)) for e in z.equipment}
        assert ("roof_vent", None) in kinds and ("boiler_pipe_heating", None) in kinds
        assert ("screen", "thermal") in kinds and ("screen", "blackout") in kinds
        assert 0 < z.envelope.glazing_transmissivity < 1 and z.envelope.glazing_area_m2 > z.floor_area_m2


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_weather_station_exists_and_matches_location(path):
    fac = load_facility(path)
    nm = station_normals(fac.weather_station)
    assert nm.state == fac.location.state
    assert abs(nm.latitude_deg - fac.location.latitude_deg) < 1.0
    assert abs(nm.longitude_deg - fac.location.longitude_deg) < 1.0


def test_lights_reach_recipe_ppfd(facilities):
    """PPF × 0.9 utilisation / canopy area must reach the recipe's highest PPFD (±30 %)."""
    for fac in facilities.values():
        for z in fac.zones:
            if z.recipe is None:
                continue
            target = max(s.ppfd_umol_m2_s for s in fac.recipes[z.recipe].stages)
            canopy = z.floor_area_m2 * z.crop.planted_fraction * z.geometry.tiers
            ppf = sum(e.ppf_umol_s() for e in z.equipment_of("led"))
            assert 0.95 * target <= 0.9 * ppf / canopy <= 1.3 * target, (fac.id, z.id)


def test_indoor_cooling_covers_light_heat(facilities):
    """Energy balance of a sealed room: HVAC sensible capacity must exceed the LED power."""
    for fac in facilities.values():
        for z in fac.zones:
            if z.kind != "indoor":
                continue
            leds = sum(e.power_w * e.count for e in z.equipment_of("led"))
            sensible = sum(e.rated_cooling_capacity_w * e.count * e.sensible_heat_ratio
                           for e in z.equipment_of("hvac"))
            assert sensible >= leds, (fac.id, z.id, sensible, leds)


def test_sensor_points_unique_and_in_table_i(facilities):
    for fac in facilities.values():
        for z in fac.zones:
            pts = z.sensor_points()
            assert len({p.point for p in pts}) == len(pts)
            assert sum(p.quantity == "air_t" for p in pts) >= 2


def test_adjacent_zones_touch(facilities):
    """Adjacent zones' footprints share an edge (geometry agrees with the adjacency list)."""
    for fac in facilities.values():
        for adj in fac.adjacency:
            a, b = fac.zone(adj.zone_a).geometry, fac.zone(adj.zone_b).geometry
            ax = (a.origin_x_m, a.origin_x_m + a.length_m); bx = (b.origin_x_m, b.origin_x_m + b.length_m)
            ay = (a.origin_y_m, a.origin_y_m + a.width_m); by = (b.origin_y_m, b.origin_y_m + b.width_m)
            touch_x = min(abs(ax[1] - bx[0]), abs(bx[1] - ax[0])) < 0.01 and min(ay[1], by[1]) > max(ay[0], by[0])
            touch_y = min(abs(ay[1] - by[0]), abs(by[1] - ay[0])) < 0.01 and min(ax[1], bx[1]) > max(ax[0], bx[0])
            assert touch_x or touch_y, (fac.id, adj.zone_a, adj.zone_b)


def test_point_counts_in_the_papers_range(facilities):
    """Paper, Sec. II: a 10-30 zone facility generates 300-1,800 data points."""
    for fac in facilities.values():
        if 10 <= len(fac.zones) <= 30:
            n = sum(len(z.sensor_points()) for z in fac.zones)
            assert 300 <= n <= 1800, (fac.id, n)
