"""Vent and screen mechanisms: travel times measured in simulation, geometry, commands."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.errors import DomainError
from twin.scene.layout import RoofVent, SceneLayout, Screen, ZoneLayout
from twin.scene.mechanisms import Mechanisms
from twin.scene.mjcf import build_scene

H, T_ENV = 5.0, 0.004


def _scene(vents=(), screens=()):
    zone = ZoneLayout(name="gh", x0_m=0.0, y0_m=0.0, length_m=20.0, width_m=10.0, height_m=H,
                      kind="greenhouse", glazing_transmissivity=0.8, envelope_thickness_m=T_ENV,
                      vents=vents, screens=screens)
    return build_scene(SceneLayout(name="m", zones=(zone,)))


def _crossing_times(mech, name, *, levels, dt=0.1, horizon=400.0):
    """Simulated times at which the position first passes each level (rising or falling)."""
    start = mech.positions()[name]
    out, t = {}, 0.0
    while t < horizon and len(out) < len(levels):
        mech.advance(dt)
        t += dt
        p = mech.positions()[name]
        for lv in levels:
            if lv not in out and (p - lv) * (start - lv) <= 0:
                out[lv] = t
    return out


@pytest.mark.parametrize("kind, travel", [("vent", 60.0), ("vent", 150.0), ("screen", 120.0),
                                          ("screen", 300.0)])
def test_full_stroke_takes_the_spec_travel_time(kind, travel):
    if kind == "vent":
        scene = _scene(vents=(RoofVent(name="v", x_m=10.0, y_m=4.0, length_m=8.0, width_m=1.0,
                                       max_angle_deg=45.0, travel_time_s=travel),))
        name = "gh/vent/v"
    else:
        scene = _scene(screens=(Screen(name="s", transmissivity=0.5, travel_time_s=travel),))
        name = "gh/screen/s"
    mech = Mechanisms(scene)
    mech.command(**{kind: 1.0})
    t = _crossing_times(mech, name, levels=(0.25, 0.5, 0.999))
    assert t[0.999] == pytest.approx(travel, rel=0.05)
    # rate-limited, not exponential: the midpoint comes at half the travel time
    assert t[0.5] == pytest.approx(travel / 2, rel=0.05)
    assert t[0.25] == pytest.approx(travel / 4, rel=0.05)
    # and back: closing takes the same time
    mech.command(**{kind: 0.0})
    t = _crossing_times(mech, name, levels=(0.001,))
    assert t[0.001] == pytest.approx(travel, rel=0.05)


def test_vent_angle_is_degrees_in_mjcf_and_lifts_the_flap():
    chord = 1.5
    scene = _scene(vents=(RoofVent(name="v", x_m=10.0, y_m=4.0, length_m=6.0, width_m=chord,
                                   max_angle_deg=30.0, travel_time_s=20.0),))
    mech = Mechanisms(scene)
    mech.command(vent=1.0)
    mech.advance(40.0)
    m, d = scene.model, mech.data
    j = m.joint("gh/vent/v/hinge")
    assert d.qpos[j.qposadr[0]] == pytest.approx(math.radians(30.0), abs=1e-4)
    # flap centre: hinge at roof mid-plane, half a chord out along the tilted flap
    z_hinge = H + T_ENV / 2
    flap = d.geom("gh/vent/v/flap")
    assert flap.xpos[2] == pytest.approx(z_hinge + chord / 2 * math.sin(math.radians(30.0)),
                                         abs=1e-4)
    assert flap.xpos[1] == pytest.approx(4.0 + chord / 2 * math.cos(math.radians(30.0)), abs=1e-4)


def test_screen_slides_over_the_zone():
    scene = _scene(screens=(Screen(name="s", transmissivity=0.5, travel_time_s=10.0),))
    mech = Mechanisms(scene)
    panel = mech.data.geom("gh/screen/s/panel")
    mech.advance(0.0)
    assert panel.xpos[0] == pytest.approx(-10.0)  # stowed west of the zone
    mech.command(screen=0.25)
    mech.advance(20.0)
    assert panel.xpos[0] == pytest.approx(-10.0 + 0.25 * 20.0, abs=1e-3)
    assert mech.positions()["gh/screen/s"] == pytest.approx(0.25, abs=1e-4)


def test_at_rest_advances_without_stepping():
    scene = _scene(screens=(Screen(name="s", transmissivity=0.5, travel_time_s=10.0),))
    mech = Mechanisms(scene)
    assert mech.at_rest()
    assert mech.advance(3600.0) == 0.0
    mech.command(screen=1.0)
    stepped = mech.advance(3600.0)
    assert 10.0 <= stepped < 20.0  # it stops stepping once settled
    assert mech.positions()["gh/screen/s"] == pytest.approx(1.0, abs=1e-3)


def test_zone_vent_opening_is_area_weighted():
    vents = (RoofVent(name="big", x_m=10.0, y_m=2.0, length_m=8.0, width_m=1.0,
                      travel_time_s=10.0),
             RoofVent(name="small", x_m=10.0, y_m=6.0, length_m=2.0, width_m=1.0,
                      travel_time_s=10.0))
    mech = Mechanisms(_scene(vents=vents))
    mech.command(vent={"gh/vent/big": 1.0, "gh/vent/small": 0.0})
    mech.advance(30.0)
    assert mech.zone_positions("vent")[0] == pytest.approx(8.0 / 10.0, abs=1e-3)
    assert mech.zone_positions("screen")[0] == 0.0
    mech.command(vent={"gh": 0.5})  # a zone name sets every vent of the zone
    mech.advance(30.0)
    np.testing.assert_allclose(list(mech.positions().values()), [0.5, 0.5], atol=1e-3)


def test_commands_are_checked():
    mech = Mechanisms(_scene(vents=(RoofVent(name="v", x_m=10.0, y_m=4.0, length_m=6.0,
                                             width_m=1.0),)))
    with pytest.raises(DomainError, match=r"expected in \[0, 1\], found 1.5"):
        mech.command(vent=1.5)
    with pytest.raises(DomainError, match="did you mean 'gh/vent/v'"):
        mech.command(vent={"gh/vent/w": 0.5})
    with pytest.raises(DomainError, match="expected >= 0"):
        mech.advance(-1.0)
