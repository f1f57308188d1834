"""The 3D scene: built from the twin's layout for every shipped facility, coloured by VPD deviation,
sensors by quality flag, equipment by power, clicks resolved to zones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.scene import layout_from_facility
from twin.spec import load_facility
from twin.telemetry.schema import QUALITY_DEVICE_FAULT, QUALITY_STALE
from viewer.scene3d import (
    DRY_COLOR,
    HUMID_COLOR,
    NEUTRAL_COLOR,
    NO_DATA_COLOR,
    QUALITY_OK_COLOR,
    FacilityScene,
    Snapshot,
    power_colors,
    quality_colors,
    vpd_colors,
)

pytestmark = pytest.mark.network  # a Viser server on a loopback port

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted(p for p in (ROOT / "datasets" / "facilities").glob("*.toml")
                 if p.stem not in ("equipment-templates", "recipes"))


@pytest.fixture(scope="module")
def server():
    import viser

    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_vpd_colors_diverge_around_the_target():
    c = vpd_colors(np.array([1.8, 0.4, 1.0, np.nan, 1.25]), np.array([1.0, 1.0, 1.0, 1.0, 1.0]))
    assert (c[0] == DRY_COLOR).all()  # 0.8 kPa above target: saturated dry red
    assert (c[1] == HUMID_COLOR).all()  # 0.6 kPa below: saturated humid blue
    assert (c[2] == NEUTRAL_COLOR).all()
    assert (c[3] == NO_DATA_COLOR).all()
    assert c[4][0] > c[4][2] and not (c[4] == DRY_COLOR).all()  # half way to dry


def test_quality_and_power_colors():
    q = quality_colors(np.array([0, QUALITY_STALE, QUALITY_STALE | QUALITY_DEVICE_FAULT], dtype=np.uint8))
    assert tuple(q[0]) == QUALITY_OK_COLOR
    assert tuple(q[1]) == (255, 171, 0)
    assert tuple(q[2]) == (213, 0, 0)  # the worst flag wins
    p = power_colors(np.array([0.0, 500.0, 1000.0, np.nan]), np.array([1000.0] * 4))
    assert (p[0] == p[3]).all() and p[0][0] < 100  # off and unknown: dark grey
    assert p[2][0] == 255 and p[1][0] < p[2][0]  # brighter with power


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_scene_builds_for_shipped_facilities(server, path):
    fac = load_facility(path)
    lay = layout_from_facility(fac)
    sc = FacilityScene(server, fac, root=f"/t-{path.stem}")
    try:
        assert sc.zone_ids == [z.id for z in fac.zones]
        assert sc.zones.batched_positions.shape == (len(fac.zones), 3)
        assert sc.n_sensors == sum(len(z.sensor_points()) for z in fac.zones)
        assert sc.n_canopy_planes == sum(b.tiers for z in lay.zones for b in z.benches)
        assert sc.n_vents == sum(len(z.vents) for z in lay.zones)
        assert sc.n_screens == sum(len(z.screens) for z in lay.zones)
        assert sc.n_equipment == sum(len(z.equipment) for z in lay.zones)
        # the zone boxes are the layout's interiors
        z0 = lay.zones[0]
        np.testing.assert_allclose(sc.zones.batched_scales[0], [z0.length_m, z0.width_m, z0.height_m], rtol=1e-6)
    finally:
        sc.remove()


def test_thirty_zone_facility_colours_follow_vpd_deviation(server):
    fac = load_facility(ROOT / "datasets/facilities/illinois-continental-120k.toml")
    sc = FacilityScene(server, fac, root="/t-color")
    try:
        nz = len(sc.zone_ids)
        assert nz == 30
        vpd = np.full(nz, 1.0)
        vpd[3] = 2.0  # dry
        vpd[4] = 0.3  # humid
        vpd[5] = np.nan
        qual = {"air_t": np.zeros(nz, np.uint8)}
        qual["air_t"][7] = QUALITY_DEVICE_FAULT
        snap = Snapshot(t_ns=0, values={"vpd": vpd, "power": np.arange(nz, dtype=float)},
                        vpd_target_kpa=np.full(nz, 1.0), quality=qual,
                        power_peak_w=np.full(nz, float(nz - 1)), alarm_zones=[sc.zone_ids[2]])
        sc.update(snap)
        colors = np.asarray(sc.zones.batched_colors)
        assert (colors[3] == DRY_COLOR).all()
        assert (colors[4] == HUMID_COLOR).all()
        assert (colors[5] == NO_DATA_COLOR).all()
        assert (colors[0] == NEUTRAL_COLOR).all()
        assert (np.asarray(sc.floors.batched_colors) == colors).all()
        sens = np.asarray(sc.sensors.colors)
        faulty = (sc.sensor_zone == 7) & (sc.sensor_quantity == "air_t")
        assert faulty.any() and (sens[faulty] == (213, 0, 0)).all()
        ok = (sc.sensor_zone == 8) & (sc.sensor_quantity == "air_t")
        assert (sens[ok] == QUALITY_OK_COLOR).all()
        other = sc.sensor_quantity == "co2"  # no quality given for co2: unknown grey
        assert (sens[other] == (200, 200, 200)).all()
        scales = np.asarray(sc.alarms.batched_scales)
        assert scales[2] > 0 and np.count_nonzero(scales) == 1
        eq = np.asarray(sc.equipment.batched_colors)
        first = sc.equip_zone == 0
        last = sc.equip_zone == nz - 1
        assert (eq[first][:, 0] < 100).all() and (eq[last][:, 0] == 255).all()
    finally:
        sc.remove()


def test_click_ray_picks_the_zone_it_enters(server):
    fac = load_facility(ROOT / "datasets/facilities/small-indoor-farm.toml")
    sc = FacilityScene(server, fac, root="/t-ray", offset_m=(100.0, 0.0, 0.0))
    try:
        for k, z in enumerate(sc.layout.zones):
            cx, cy = z.x0_m + z.length_m / 2 + 100.0, z.y0_m + z.width_m / 2
            assert sc.zone_at_ray((cx, cy, 50.0), (0.0, 0.0, -1.0)) == sc.zone_ids[k]
        assert sc.zone_at_ray((0.0, 0.0, 50.0), (0.0, 0.0, -1.0)) is None  # west of the shifted copy
        assert sc.zone_at_ray((100.0, -50.0, 1.0), (0.0, -1.0, 0.0)) is None  # pointing away
    finally:
        sc.remove()
