"""MJCF generation: every shipped facility loads; geometry bookkeeping checked by hand."""

from __future__ import annotations

import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest

from twin.errors import SpecError
from twin.scene.facility import layout_from_facility
from twin.scene.layout import (
    Bench,
    LedFixtures,
    RoofVent,
    SceneLayout,
    Screen,
    SensorSite,
    ZoneLayout,
)
from twin.scene.light import LightModel
from twin.scene.mjcf import (
    GROUP_CANOPY,
    GROUP_GLAZING,
    GROUP_SCREEN,
    GROUP_STRUCTURE,
    build_scene,
    mjcf_xml,
)
from twin.spec import load_facility

FACILITIES = Path(__file__).resolve().parents[2] / "datasets" / "facilities"


def _facility_files() -> list[Path]:
    out = []
    for p in sorted(FACILITIES.glob("*.toml")):
        with open(p, "rb") as fh:
            if "zones" in tomllib.load(fh):
                out.append(p)
    return out


def test_the_four_required_example_facilities_exist():
    names = {p.stem for p in _facility_files()}
    assert len(names) >= 4
    assert {"glass-greenhouse", "small-indoor-farm"} <= names


@pytest.mark.parametrize("path", _facility_files(), ids=lambda p: p.stem)
def test_every_facility_generates_a_loadable_model(path):
    facility = load_facility(path)
    layout = layout_from_facility(facility)
    scene = build_scene(layout)
    m = scene.model
    # the XML alone compiles too (what the viewer will load)
    assert mujoco.MjModel.from_xml_string(mjcf_xml(layout)).ngeom == m.ngeom
    assert [z.name for z in layout.zones] == [z.id for z in facility.zones]
    for zone, spec in zip(layout.zones, facility.zones):
        g = spec.geometry
        assert zone.length_m == g.length_m and zone.width_m == g.width_m
        # one canopy plane per bench row and tier, for growing zones
        planes = [c for c in scene.canopy if layout.zones[c.zone_index] is zone]
        assert len(planes) == (g.benches * g.tiers if spec.crop is not None else 0)
        # one site per sensor point, named zone/point
        for p in spec.sensor_points():
            assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{spec.id}/{p.point}") >= 0
        # vent opening area and screens as specified
        vent_area = sum(e.count * e.area_m2 for e in spec.equipment_of("roof_vent"))
        assert sum(v.length_m * v.width_m for v in zone.vents) == pytest.approx(vent_area)
        assert len(zone.screens) == len(spec.equipment_of("screen"))
        # canopy area: planted fraction of the floor per tier (when the rows fit)
        if planes:
            area = sum(c.area_m2 for c in planes)
            want = spec.crop.planted_fraction * spec.floor_area_m2 * g.tiers
            assert area <= want * (1 + 1e-9)
            assert area >= 0.8 * want
    assert m.nu == len(scene.mechanisms) == sum(len(z.vents) + len(z.screens)
                                               for z in layout.zones)
    # geom groups as documented
    groups = {int(m.geom_group[i]) for i in scene.canopy_geom_ids}
    assert groups <= {GROUP_CANOPY}
    for i in range(m.ngeom):
        name = m.geom(i).name
        if name.endswith("/canopy"):
            assert m.geom_group[i] == GROUP_CANOPY
        if "/screen/" in name:
            assert m.geom_group[i] == GROUP_SCREEN
        if "/vent/" in name or "/roof/panel" in name:
            assert m.geom_group[i] == GROUP_GLAZING
    # a light model can be built and evaluated on it
    light = LightModel(scene, rays_per_zone=16, sky_points_per_zone=1, sky_rings=3,
                       sky_sectors=6)
    r = light.compute(zenith_deg=35.0, azimuth_deg=180.0, dni_w_m2=700.0, dhi_w_m2=100.0)
    assert np.all((r.beam_fraction >= 0) & (r.beam_fraction <= 1))
    kinds = np.array([z.kind for z in layout.zones])
    assert np.all(r.beam_fraction[kinds == "indoor"] == 0.0)


def test_led_ppfd_of_a_facility_is_its_photon_flux_over_canopy_area():
    facility = load_facility(FACILITIES / "small-indoor-farm.toml")
    scene = build_scene(layout_from_facility(facility))
    light = LightModel(scene, rays_per_zone=4)
    r = light.compute(zenith_deg=90.0, azimuth_deg=0.0, dni_w_m2=0.0, dhi_w_m2=0.0)
    for k, zone in enumerate(facility.zones):
        ppf = sum(e.ppf_umol_s() for e in zone.equipment_of("led"))
        assert r.led_ppfd_umol_m2_s[k] == pytest.approx(ppf * 0.9 / r.canopy_area_m2[k],
                                                        rel=1e-9)


def _zone(**kw):
    base = dict(name="z", x0_m=0.0, y0_m=0.0, length_m=20.0, width_m=10.0, height_m=5.0,
                kind="greenhouse", glazing_transmissivity=0.8, envelope_thickness_m=0.004)
    base.update(kw)
    return ZoneLayout(**base)


def test_roof_panels_and_vent_openings_tile_the_roof():
    vents = (RoofVent(name="a", x_m=5.0, y_m=2.0, length_m=6.0, width_m=1.0),
             RoofVent(name="b", x_m=14.0, y_m=6.0, length_m=4.0, width_m=1.5))
    scene = build_scene(SceneLayout(name="r", zones=(_zone(vents=vents),)))
    m = scene.model
    t = 0.004
    panels = [i for i in range(m.ngeom) if "/roof/panel" in m.geom(i).name]
    panel_area = sum(4 * m.geom_size[i, 0] * m.geom_size[i, 1] for i in panels)
    hole_area = 6.0 * 1.0 + 4.0 * 1.5
    assert panel_area + hole_area == pytest.approx((20.0 + 2 * t) * (10.0 + 2 * t), rel=1e-12)
    # no panel overlaps a vent opening
    for i in panels:
        cx, cy = m.geom_pos[i, :2]
        hx, hy = m.geom_size[i, :2]
        for v in vents:
            x0, x1, y0, y1 = v.opening()
            assert not (cx - hx < x1 - 1e-9 and x0 < cx + hx - 1e-9
                        and cy - hy < y1 - 1e-9 and y0 < cy + hy - 1e-9)


def test_indoor_zone_is_an_opaque_box_with_named_sites():
    zone = _zone(kind="indoor", glazing_transmissivity=0.0, envelope_thickness_m=0.05,
                 sensors=(SensorSite(name="air_t_1", x_m=1.0, y_m=2.0, z_m=1.5),))
    scene = build_scene(SceneLayout(name="i", zones=(zone,)))
    m = scene.model
    for name in ("z/roof", "z/wall/south", "z/wall/north", "z/wall/west", "z/wall/east",
                 "z/floor"):
        gid = m.geom(name).id
        assert m.geom_group[gid] == GROUP_STRUCTURE and scene.geom_tau[gid] == 0.0
    np.testing.assert_allclose(m.site("z/air_t_1").pos, [1.0, 2.0, 1.5])


@pytest.mark.parametrize(
    "zone, message",
    [
        (dict(benches=(Bench(name="b", x_m=19.0, y_m=5.0, length_m=4.0, width_m=1.0,
                             canopy_height_m=1.0),)), "footprint expected inside the zone"),
        (dict(vents=(RoofVent(name="v", x_m=10.0, y_m=9.5, length_m=4.0, width_m=1.0),)),
         "opening expected inside the roof"),
        (dict(vents=(RoofVent(name="v", x_m=10.0, y_m=2.0, length_m=4.0, width_m=1.0),
                     RoofVent(name="w", x_m=11.0, y_m=2.5, length_m=4.0, width_m=1.0))),
         "not to overlap vent 'v'"),
        (dict(screens=(Screen(name="s", transmissivity=1.5),)),
         r"transmissivity expected in \[0, 1\], found 1.5"),
        (dict(kind="indoor", screens=(Screen(name="s", transmissivity=0.5),)),
         "only in greenhouses"),
        (dict(benches=(Bench(name="b", x_m=10.0, y_m=5.0, length_m=4.0, width_m=1.0,
                             canopy_height_m=4.9),),
              screens=(Screen(name="s", transmissivity=0.5, drop_m=0.3),)),
         "expected below 4.700 m"),
        (dict(benches=(Bench(name="b", x_m=10.0, y_m=5.0, length_m=4.0, width_m=1.0,
                             canopy_height_m=1.0,
                             leds=LedFixtures(count=1, power_w=100.0,
                                              efficacy_umol_per_j=9.0)),)),
         r"efficacy_umol_per_j expected in \(0, 5\]"),
    ],
)
def test_layout_errors_name_field_and_range(zone, message):
    with pytest.raises(SpecError, match=message):
        build_scene(SceneLayout(name="bad", zones=(_zone(**zone),)))


def test_overlapping_zones_are_rejected():
    a = _zone(name="a")
    b = _zone(name="b", x0_m=20.0)  # touching interiors: the walls would overlap
    with pytest.raises(SpecError, match="envelope expected clear of zone 'a'"):
        build_scene(SceneLayout(name="bad", zones=(a, b)))


def test_rack_spacing_must_hold_fixture_slab():
    leds = LedFixtures(count=1, power_w=100.0, efficacy_umol_per_j=2.5, body="slab", gap_m=0.3)
    rack = Bench(name="r", x_m=10.0, y_m=5.0, length_m=4.0, width_m=1.0, canopy_height_m=0.5,
                 tiers=3, tier_spacing_m=0.35, leds=leds)
    with pytest.raises(SpecError, match="tier_spacing_m expected > 0.400 m"):
        build_scene(SceneLayout(name="bad", zones=(_zone(benches=(rack,)),)))


def test_adjacent_greenhouse_compartments_share_one_partition():
    facility = load_facility(FACILITIES / "glass-greenhouse.toml")
    layout = layout_from_facility(facility)
    walls = [(z.name, z.open_sides) for z in layout.zones if z.kind == "greenhouse"]
    # compartments stacked north of each other: every later one leaves its south wall out
    assert walls[0][1] == ()
    assert all(sides == ("south",) for _, sides in walls[1:])
