"""Ray-cast light against analytic answers (closed-form geometry, view factors, products)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.errors import DomainError
from twin.scene.layout import (
    Bench,
    EquipmentBody,
    LedFixtures,
    SceneLayout,
    Screen,
    ZoneLayout,
)
from twin.scene.light import LightModel, cosine_hemisphere, sun_vector
from twin.scene.mechanisms import Mechanisms
from twin.scene.mjcf import build_scene

L, W, H = 20.0, 10.0, 5.0
CANOPY_Z = 1.0


def _zone(*, tau=1.0, screens=(), equipment=(), benches=None, name="gh", x0=0.0, kind="greenhouse"):
    if benches is None:
        benches = (Bench(name="b", x_m=L / 2, y_m=W / 2, length_m=18.0, width_m=8.0,
                         canopy_height_m=CANOPY_Z),)
    return ZoneLayout(name=name, x0_m=x0, y0_m=0.0, length_m=L, width_m=W, height_m=H,
                      kind=kind, glazing_transmissivity=tau if kind == "greenhouse" else 0.0,
                      envelope_thickness_m=0.004, benches=benches, screens=screens,
                      equipment=equipment)


def _light(*zones, **kw):
    scene = build_scene(SceneLayout(name="t", zones=tuple(zones)))
    mech = Mechanisms(scene)
    return scene, mech, LightModel(scene, mech.data, **kw)


def test_sun_vector_convention():
    # pvlib convention: azimuth clockwise from north; scene x east, y north, z up
    np.testing.assert_allclose(sun_vector(0.0, 123.0), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(sun_vector(90.0, 90.0), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(sun_vector(90.0, 180.0), [0, -1, 0], atol=1e-12)
    s = math.sin(math.radians(30))
    np.testing.assert_allclose(sun_vector(30.0, 270.0), [-s, 0, math.cos(math.radians(30))],
                               atol=1e-12)


def test_cosine_hemisphere_integrates_cos_and_cos2():
    d = cosine_hemisphere(30, 60)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.all(d[:, 2] > 0)
    # with cosine weighting, mean of cos(theta) is (1/pi) int cos^2 dw = 2/3
    assert np.mean(d[:, 2]) == pytest.approx(2.0 / 3.0, rel=1e-3)
    # and the weights are isotropic in azimuth
    assert abs(np.mean(d[:, 0])) < 1e-9 and abs(np.mean(d[:, 1])) < 1e-9


@pytest.mark.parametrize("zenith, azimuth", [(0.0, 0.0), (30.0, 135.0), (60.0, 250.0),
                                             (75.0, 10.0)])
def test_unshaded_plane_gets_full_beam(zenith, azimuth):
    *_, light = _light(_zone(tau=1.0))
    r = light.compute(zenith_deg=zenith, azimuth_deg=azimuth, dni_w_m2=800.0, dhi_w_m2=100.0)
    assert r.beam_fraction[0] == pytest.approx(1.0, abs=1e-12)
    assert r.direct_w_m2[0] == pytest.approx(800.0 * math.cos(math.radians(zenith)), rel=1e-12)
    assert r.sky_view[0] == pytest.approx(1.0, abs=1e-12)
    assert r.diffuse_w_m2[0] == pytest.approx(100.0, rel=1e-12)


def test_sun_below_horizon_gives_no_beam():
    *_, light = _light(_zone(tau=1.0))
    r = light.compute(zenith_deg=95.0, azimuth_deg=0.0, dni_w_m2=0.0, dhi_w_m2=0.0)
    assert r.beam_fraction[0] == 0.0 and r.direct_w_m2[0] == 0.0


def test_glazing_transmits_its_tau_once_from_above():
    *_, light = _light(_zone(tau=0.8))
    r = light.compute(zenith_deg=0.0, azimuth_deg=0.0, dni_w_m2=1000.0, dhi_w_m2=0.0)
    assert r.beam_fraction[0] == pytest.approx(0.8, abs=1e-12)
    assert r.direct_w_m2[0] == pytest.approx(800.0, rel=1e-12)


def test_sky_view_of_a_closed_glass_box_is_tau():
    # every direction leaves the box through exactly one glass surface
    # (edge rays through a wall/roof corner cross two; 4 mm glass makes that < 0.5 %)
    *_, light = _light(_zone(tau=0.7), sky_rings=12, sky_sectors=24)
    assert light.sky_view()[0] == pytest.approx(0.7, rel=5e-3)


def test_half_closed_opaque_screen_gives_half_at_zenith():
    scene, mech, light = _light(
        _zone(tau=1.0, screens=(Screen(name="bo", transmissivity=0.0, travel_time_s=30.0),),
              benches=(Bench(name="b", x_m=L / 2, y_m=W / 2, length_m=L, width_m=8.0,
                             canopy_height_m=CANOPY_Z),)),
        rays_per_zone=2000,
    )
    mech.command(screen=0.5)
    mech.advance(60.0)
    assert mech.positions()["gh/screen/bo"] == pytest.approx(0.5, abs=1e-3)
    r = light.compute(zenith_deg=0.0, azimuth_deg=0.0, dni_w_m2=1000.0, dhi_w_m2=0.0)
    assert r.beam_fraction[0] == pytest.approx(0.5, abs=0.02)


def test_half_closed_screen_shadow_moves_with_the_sun():
    # sun in the east at zenith theta: a canopy point at x is shaded when the ray reaches the
    # screen plane (height z_s) west of the screen edge x = L/2: x + (z_s - h) tan(theta) < L/2
    drop, theta = 0.3, 40.0
    scene, mech, light = _light(
        _zone(tau=1.0, screens=(Screen(name="bo", transmissivity=0.0, travel_time_s=30.0,
                                       drop_m=drop),),
              benches=(Bench(name="b", x_m=L / 2, y_m=W / 2, length_m=16.0, width_m=2.0,
                             canopy_height_m=CANOPY_Z),)),
        rays_per_zone=3000,
    )
    mech.command(screen=0.5)
    mech.advance(60.0)
    shift = (H - drop - CANOPY_Z) * math.tan(math.radians(theta))
    x0, x1 = L / 2 - 8.0, L / 2 + 8.0
    lit = (x1 - max(x0, L / 2 - shift)) / (x1 - x0)
    r = light.compute(zenith_deg=theta, azimuth_deg=90.0, dni_w_m2=1000.0, dhi_w_m2=0.0)
    assert lit == pytest.approx(0.6940, abs=1e-3)  # the hand number: (18 - 6.895) / 16
    assert r.beam_fraction[0] == pytest.approx(lit, abs=0.01)


@pytest.mark.parametrize("tau_screen", [0.0, 0.25, 0.8])
def test_closed_screen_of_tau_gives_tau(tau_screen):
    scene, mech, light = _light(
        _zone(tau=1.0, screens=(Screen(name="s", transmissivity=tau_screen, travel_time_s=20.0),)))
    mech.command(screen=1.0)
    mech.advance(40.0)
    r = light.compute(zenith_deg=0.0, azimuth_deg=0.0, dni_w_m2=1000.0, dhi_w_m2=0.0)
    assert r.beam_fraction[0] == pytest.approx(tau_screen, abs=1e-9)


def test_layers_multiply_glazing_and_two_screens():
    screens = (Screen(name="thermal", transmissivity=0.8, travel_time_s=20.0, drop_m=0.2),
               Screen(name="shade", transmissivity=0.5, travel_time_s=20.0, drop_m=0.4))
    scene, mech, light = _light(_zone(tau=0.9, screens=screens))
    mech.command(screen=1.0)
    mech.advance(40.0)
    r = light.compute(zenith_deg=0.0, azimuth_deg=0.0, dni_w_m2=1000.0, dhi_w_m2=0.0)
    assert r.beam_fraction[0] == pytest.approx(0.9 * 0.8 * 0.5, abs=1e-9)


def test_retracted_screen_does_not_shade_its_neighbour():
    # zone "b" lies west of zone "a"; a's stowed screen overhangs b's roof and must not count
    a = _zone(tau=1.0, name="a", x0=L + 1.0,
              screens=(Screen(name="bo", transmissivity=0.0, travel_time_s=20.0),))
    b = _zone(tau=1.0, name="b", x0=0.0)
    *_, light = _light(a, b)
    r = light.compute(zenith_deg=0.0, azimuth_deg=0.0, dni_w_m2=1000.0, dhi_w_m2=0.0)
    np.testing.assert_allclose(r.beam_fraction, [1.0, 1.0], atol=1e-12)


@pytest.mark.parametrize("theta", [30.0, 45.0, 60.0])
def test_wall_shadow_length_is_h_tan_zenith(theta):
    # an opaque 3 m wall along y at x = 2 m; sun in the west; the bench east of the wall is
    # shaded over (h_wall - h_canopy) * tan(zenith)
    wall = EquipmentBody(name="wall", x_m=2.0, y_m=W / 2, z_m=1.5, size_m=(0.05, W - 0.2, 3.0))
    bench = Bench(name="b", x_m=2.1 + 4.0, y_m=W / 2, length_m=8.0, width_m=2.0,
                  canopy_height_m=CANOPY_Z)
    *_, light = _light(_zone(tau=1.0, equipment=(wall,), benches=(bench,)), rays_per_zone=4000)
    shadow = (3.0 - CANOPY_Z) * math.tan(math.radians(theta))
    # the bench starts 0.075 m east of the wall's east face
    expected = 1.0 - min(max(shadow - 0.075, 0.0), 8.0) / 8.0
    r = light.compute(zenith_deg=theta, azimuth_deg=270.0, dni_w_m2=900.0, dhi_w_m2=0.0)
    assert r.beam_fraction[0] == pytest.approx(expected, abs=0.015)
    # sun in the east: the wall is behind the bench, nothing shaded
    r = light.compute(zenith_deg=theta, azimuth_deg=90.0, dni_w_m2=900.0, dhi_w_m2=0.0)
    assert r.beam_fraction[0] == pytest.approx(1.0, abs=1e-12)


def _corner_view_factor(a: float, b: float, c: float) -> float:
    """View factor from a horizontal differential element to a parallel a x b rectangle at
    height c whose corner lies above the element (Howell, catalog of configuration factors,
    case B-3)."""
    x, y = a / c, b / c
    return (x / math.sqrt(1 + x * x) * math.atan(y / math.sqrt(1 + x * x))
            + y / math.sqrt(1 + y * y) * math.atan(x / math.sqrt(1 + y * y))) / (2 * math.pi)


def test_sky_view_under_a_closed_opaque_screen_matches_view_factor():
    small = Bench(name="b", x_m=L / 2, y_m=W / 2, length_m=0.2, width_m=0.2,
                  canopy_height_m=CANOPY_Z)
    scene, mech, light = _light(
        _zone(tau=1.0, benches=(small,),
              screens=(Screen(name="bo", transmissivity=0.0, travel_time_s=20.0),)),
        rays_per_zone=1, sky_points_per_zone=1, sky_rings=60, sky_sectors=120,
    )
    mech.command(screen=1.0)
    mech.advance(40.0)
    c = H - 0.3 - CANOPY_Z - 1e-3  # screen drop 0.3 m, origin lifted 1 mm
    f_screen = 4.0 * _corner_view_factor(L / 2, W / 2, c)
    assert f_screen == pytest.approx(0.7812, abs=1e-3)  # the hand number for this box
    assert light.sky_view()[0] == pytest.approx(1.0 - f_screen, abs=0.01)


def test_closed_indoor_zone_gets_no_sun_and_matches_a_traced_opaque_box():
    indoor = _zone(name="in", kind="indoor", x0=0.0)
    opaque_gh = _zone(name="gh0", tau=0.0, x0=L + 1.0)  # traced: glazing of transmissivity 0
    *_, light = _light(indoor, opaque_gh)
    r = light.compute(zenith_deg=20.0, azimuth_deg=180.0, dni_w_m2=900.0, dhi_w_m2=100.0)
    np.testing.assert_array_equal(r.beam_fraction, [0.0, 0.0])
    np.testing.assert_array_equal(r.diffuse_w_m2, [0.0, 0.0])


def test_led_ppfd_is_photon_flux_over_canopy_area():
    leds = LedFixtures(count=10, power_w=600.0, efficacy_umol_per_j=2.5, capture_fraction=0.9,
                       uniformity=0.8, body="none")
    bench = Bench(name="b", x_m=L / 2, y_m=W / 2, length_m=18.0, width_m=8.0,
                  canopy_height_m=CANOPY_Z, leds=leds)
    *_, light = _light(_zone(tau=1.0, benches=(bench,)))
    r = light.compute(zenith_deg=0.0, azimuth_deg=0.0, dni_w_m2=0.0, dhi_w_m2=0.0,
                      led_dimming=0.5)
    # 10 x 600 W x 2.5 umol/J x 0.9 / 144 m2 = 93.75 umol/m2/s at full output
    assert r.led_ppfd_umol_m2_s[0] == pytest.approx(0.5 * 93.75, rel=1e-12)
    assert r.led_ppfd_min_umol_m2_s[0] == pytest.approx(0.8 * 0.5 * 93.75, rel=1e-12)
    assert r.canopy_area_m2[0] == pytest.approx(144.0)


def test_rack_tiers_shade_each_other_and_get_their_own_leds():
    leds = LedFixtures(count=4, power_w=320.0, efficacy_umol_per_j=2.8, body="slab")
    rack = Bench(name="r", x_m=L / 2, y_m=W / 2, length_m=10.0, width_m=1.2,
                 canopy_height_m=0.5, tiers=3, tier_spacing_m=1.0, leds=leds)
    *_, light = _light(_zone(tau=1.0, benches=(rack,)))
    t = light.point_beam_transmittance(zenith_deg=0.0, azimuth_deg=0.0)
    # vertical sun: every tier is under its own fixture slab; no point is lit
    np.testing.assert_array_equal(t, 0.0)
    r = light.compute(zenith_deg=0.0, azimuth_deg=0.0, dni_w_m2=0.0, dhi_w_m2=0.0)
    assert r.led_ppfd_umol_m2_s[0] == pytest.approx(4 * 320 * 2.8 * 0.9 / 12.0, rel=1e-12)
    assert r.canopy_area_m2[0] == pytest.approx(3 * 12.0)


def test_sky_view_cache_follows_mechanisms():
    scene, mech, light = _light(
        _zone(tau=1.0, screens=(Screen(name="bo", transmissivity=0.0, travel_time_s=20.0),)))
    open_view = light.sky_view()[0]
    mech.command(screen=1.0)
    mech.advance(40.0)
    assert light.sky_view()[0] < open_view - 0.3


def test_inputs_are_checked():
    *_, light = _light(_zone(tau=1.0))
    with pytest.raises(DomainError, match="expected >= 0"):
        light.compute(zenith_deg=10.0, azimuth_deg=0.0, dni_w_m2=-1.0, dhi_w_m2=0.0)
    with pytest.raises(DomainError, match=r"led_dimming expected in \[0, 1\]"):
        light.compute(zenith_deg=10.0, azimuth_deg=0.0, dni_w_m2=1.0, dhi_w_m2=0.0,
                      led_dimming=1.5)


def test_open_vent_lets_the_beam_through_its_opening():
    from twin.scene.layout import RoofVent

    vent = RoofVent(name="v", x_m=L / 2, y_m=4.5, length_m=8.0, width_m=1.0, max_angle_deg=90.0,
                    travel_time_s=10.0)
    bench = Bench(name="b", x_m=L / 2, y_m=5.0, length_m=8.0, width_m=1.0,
                  canopy_height_m=CANOPY_Z)
    zone = ZoneLayout(name="gh", x0_m=0.0, y0_m=0.0, length_m=L, width_m=W, height_m=H,
                      kind="greenhouse", glazing_transmissivity=0.5, envelope_thickness_m=0.004,
                      benches=(bench,), vents=(vent,))
    scene, mech, light = _light(zone)
    closed = light.compute(zenith_deg=0.0, azimuth_deg=0.0, dni_w_m2=1000.0, dhi_w_m2=100.0)
    assert closed.beam_fraction[0] == pytest.approx(0.5, abs=1e-12)  # through the flap glass
    mech.command(vent=1.0)
    mech.advance(20.0)
    opened = light.compute(zenith_deg=0.0, azimuth_deg=0.0, dni_w_m2=1000.0, dhi_w_m2=100.0)
    # the flap stands vertical on its hinge line: the whole opening is clear
    assert opened.beam_fraction[0] == pytest.approx(1.0, abs=1e-12)
    # the diffuse view of the zone improves too, and was refreshed because the vent moved
    assert opened.sky_view[0] > closed.sky_view[0]
