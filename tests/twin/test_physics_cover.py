"""The greenhouse cover node: long-wave exchange, convection, condensation, conservation.

Independent references: the Stefan-Boltzmann closed form, the Lewis-analogy closed form from
twin.psychro's humidity ratio, Vanthoor's (2011) 6.4e-9 h (e_a - e_s) condensation flux, a
steady state solved by scipy from the full T^4 balances (the kernel linearises them per step),
Berdahl & Martin's clear-sky emissivity by hand, and the energy and water budgets.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import fsolve

from twin import psychro
from twin.physics import kernel as K
from twin.physics import ZoneModel, ZoneParams, ZoneWeather, initial_state, simulate
from twin.physics.layout import ACTION_NAMES, FLOW_NAMES
from twin.weather.sky import cloud_fraction, sky_temperature_c

SIGMA = 5.670374419e-8  # CODATA 2018
T0 = 273.15


def test_fir_matches_stefan_boltzmann_closed_form():
    # 1 m2 canopy (eps 1) at 20 degC facing a cover (eps 0.85) at 5 degC, view 0.6
    r = K.fir_w(1.0, 1.0, 0.85, 0.6, 20.0, 5.0)
    assert r == pytest.approx(0.85 * 0.6 * SIGMA * (293.15 ** 4 - 278.15 ** 4), rel=1e-12)
    assert r == pytest.approx(40.5, abs=0.1)  # 0.51 * (418.7 - 339.4) W/m2
    assert K.fir_w(2.0, 1.0, 1.0, 1.0, -3.0, -3.0) == 0.0
    # the conductance reproduces the T^4 flux exactly at its own temperatures, both signs
    for t1, t2 in ((20.0, 5.0), (-10.0, 30.0), (0.0, -40.0)):
        g = K.fir_conductance_w_k(3.0 * 0.85, t1, t2)
        assert g * (t1 - t2) == pytest.approx(K.fir_w(3.0, 1.0, 0.85, 1.0, t1, t2), rel=1e-12)


def test_condensation_zero_above_dew_point_and_lewis_closed_form_below():
    p = 101325.0
    t_air, rh = 18.0, 85.0
    w = float(psychro.humidity_ratio_kg_per_kg(t_air, rh, p_kpa=p / 1000.0))
    td = float(psychro.dew_point_c(t_air, rh))
    h_a = 3.0 * 1000.0  # h A [W/K]: 3 W/m2K on 1000 m2 of glass
    # cover at or above the dew point: nothing condenses
    g = K.lewis_vapour_conductance_kg_s(h_a)
    assert K.cover_condensation_kg_s(g, w, td + 0.01, p) == 0.0
    assert K.cover_condensation_kg_s(g, w, 25.0, p) == 0.0
    assert K.cover_condensation_kg_s(0.0, w, 2.0, p) == 0.0
    # below: h A / (c_p Le^(2/3)) (W_a - W_s(T_c)), Le = 0.865 (Incropera Tables A.4, A.8)
    t_c = 6.0
    ws = float(psychro.humidity_ratio_kg_per_kg(t_c, 100.0, p_kpa=p / 1000.0))
    m = K.cover_condensation_kg_s(g, w, t_c, p)
    assert m == pytest.approx(h_a / (1006.0 * 0.865 ** (2 / 3)) * (w - ws), rel=1e-3)
    # Vanthoor (2011) eq. 8.43-8.44: 6.4e-9 h A (e_a - e_s(T_c)) [kg/s], the same physics
    e_a = rh / 100.0 * float(psychro.saturation_vapour_pressure_kpa(t_air)) * 1000.0
    e_s = float(psychro.saturation_vapour_pressure_kpa(t_c)) * 1000.0
    assert m == pytest.approx(6.4e-9 * h_a * (e_a - e_s), rel=0.08)


def _cover_zone(**kw):
    base = dict(floor_area_m2=1000.0, volume_m3=6000.0, cover_area_m2=1210.0, ua_envelope_w_k=0.0,
                ach_infiltration_per_h=0.0, vent_area_m2=0.0, crop_area_m2=0.0, lai=0.0,
                sub_volume_m3=0.0, c_mass_j_k=2.0e5, ha_mass_w_k=2500.0, ua_ground_w_k=500.0,
                t_ground_c=15.0, circ_fan_power_w=0.0, hvac_fan_power_w=0.0, light_power_w=0.0)
    base.update(kw)
    return ZoneParams(1, **base)


@pytest.mark.parametrize("h_in_scale, h_out_scale", [(1.0, 1.0), (1.0, 1.7), (1.4, 1.0), (0.6, 0.5)])
def test_steady_state_matches_the_nonlinear_balances_solved_independently(h_in_scale, h_out_scale):
    """No sun, no heating, dry air (no condensation): after a long run the kernel's air, mass
    and cover temperatures solve the three full T^4 heat balances (scipy), and over the last
    hour the cover's flows sum to its storage (about 0). ``cover_h_in_scale`` and
    ``cover_h_out_scale`` multiply Vanthoor's 1.86 |dT|^0.33 and 2.8 + 1.2 u in the reference
    balances as well."""
    p = _cover_zone(cover_h_in_scale=h_in_scale, cover_h_out_scale=h_out_scale)
    t_out, t_sky, u = 0.0, -18.0, 3.0
    n = 8640 * 2
    w = ZoneWeather(np.full(n, t_out), np.full(n, 5.0), np.full(n, u), np.zeros((n, 1)),
                    np.full(n, t_sky))
    m = ZoneModel(p, state=initial_state(p, t_air_c=10.0, rh_pct=5.0))
    m.advance(np.zeros((1, 10)), w)
    ta, tm, tc = m.state[0, 0, 0], m.state[0, 0, 1], m.state[0, 0, 7]
    a_c, fl, eps = 1210.0, 1000.0, 0.85

    def res(x):
        a, ms, c = x
        hin = h_in_scale * 1.86 * abs(a - c) ** 0.33 * a_c
        fir_mc = fl * eps * SIGMA * ((ms + T0) ** 4 - (c + T0) ** 4)
        return [2500.0 * (ms - a) + hin * (c - a),
                500.0 * (15.0 - ms) + 2500.0 * (a - ms) - fir_mc,
                hin * (a - c) + fir_mc + h_out_scale * (2.8 + 1.2 * u) * a_c * (t_out - c)
                - fl * eps * SIGMA * ((c + T0) ** 4 - (t_sky + T0) ** 4)]

    ref = fsolve(res, [5.0, 8.0, 0.0], xtol=1e-12)
    assert np.max(np.abs(res(ref))) < 1e-6
    assert [ta, tm, tc] == pytest.approx(list(ref), abs=1e-4)
    # a clear sky pulls the cover below the outdoor air (the reason covers condense and frost
    # on clear nights); the sealed air lies between the cover and the ground-warmed floor
    assert t_sky < tc < t_out and tc < ta < tm < 15.0
    acc0 = m.acc.copy()
    st0 = m.state.copy()
    m.advance(np.zeros((1, 10)), w.slice(0, 360))
    f = {k: m.acc[0, 0, i] - acc0[0, 0, i] for i, k in enumerate(FLOW_NAMES)}
    cover_in = (-f["q_cover_to_air_j"] + f["q_cover_outside_j"] + f["q_cover_sky_j"]
                + f["q_cover_fir_mass_j"] + f["q_cover_fir_canopy_j"] + f["q_cover_condensation_j"])
    storage = a_c * 8736.0 * (m.state[0, 0, 7] - st0[0, 0, 7])
    assert cover_in == pytest.approx(storage, abs=1e-6 * abs(f["q_cover_sky_j"]))
    # the cover's outside convection over that hour is the scaled correlation at its temperature
    assert f["q_cover_outside_j"] == pytest.approx(
        h_out_scale * (2.8 + 1.2 * u) * a_c * (t_out - m.state[0, 0, 7]) * 3600.0, rel=1e-6)


def _greenhouse_week(screen: float = 0.5, h_in_scale: float = 1.0, h_out_scale: float = 1.0):
    """A planted greenhouse zone with sun, lamps, vents, heating and a screen, humid air."""
    p = _cover_zone(cover_h_in_scale=h_in_scale, cover_h_out_scale=h_out_scale,crop_area_m2=1000.0, lai=2.5, sub_volume_m3=13.0, c_mass_j_k=2.0e8,
                    ua_envelope_w_k=300.0, vent_area_m2=50.0, ach_infiltration_per_h=0.3,
                    light_power_w=50000.0, heat_cap_w=3.0e5, heat_kind=1.0, heat_eta=0.9,
                    heat_supply_max_c=80.0, heat_supply_rise_k=60.0, screen_under_cover=1.0,
                    hum_cap_kg_s=0.01)
    n = 3 * 8640
    t = np.arange(n) * 10.0
    day = 2 * np.pi * t / 86400.0
    rng = np.random.default_rng(1)
    t_out = 2.0 + 5.0 * np.sin(day - 2.0)
    w = ZoneWeather(t_out, np.full(n, 90.0), np.abs(4.0 + rng.normal(0, 1, n)),
                    np.clip(300.0 * np.sin(day - np.pi / 2), 0, None)[:, None],
                    t_out - 12.0 - 4.0 * np.cos(day))
    a = np.zeros((n // 30, 1, 10))
    rng2 = np.random.default_rng(2)
    for name in ("heat_frac", "light_frac", "vent_open", "irrigation_frac", "humid_frac"):
        a[:, 0, ACTION_NAMES.index(name)] = rng2.uniform(0, 1, n // 30)
    a[:, 0, ACTION_NAMES.index("screen_pos")] = screen
    s0 = initial_state(p, t_air_c=18.0, rh_pct=85.0, t_cover_c=5.0)
    return simulate(p, w, a, state=s0, hold_steps=30, record_every=30)


@pytest.mark.parametrize("h_in_scale, h_out_scale", [(1.0, 1.0), (1.0, 0.4), (2.5, 2.5), (0.4, 1.0)])
def test_energy_and_water_budgets_close_with_the_cover_node(h_in_scale, h_out_scale):
    res = _greenhouse_week(h_in_scale=h_in_scale, h_out_scale=h_out_scale)
    f = res.flows
    assert f["m_cover_condensate_kg"][0, 0] > 0.0  # the cold cover condenses the humid air
    assert f["q_cover_condensation_j"][0, 0] == pytest.approx(
        2.45e6 * f["m_cover_condensate_kg"][0, 0], rel=0.02)
    assert f["q_cover_sky_j"][0, 0] < 0.0 and f["q_cover_fir_canopy_j"][0, 0] > 0.0
    hb, wb = res.heat_budget(), res.water_budget()
    assert abs(hb["residual_j"][0, 0]) <= 1e-9 * hb["throughput_j"][0, 0]
    assert abs(hb["canopy_residual_j"][0, 0]) <= 1e-9 * f["q_canopy_latent_j"][0, 0]
    assert abs(wb["residual_kg"][0, 0]) <= 1e-9 * wb["throughput_kg"][0, 0]


def test_one_step_conserves_energy_to_round_off():
    p = _cover_zone(crop_area_m2=1000.0, lai=2.0, sub_volume_m3=13.0)
    s0 = initial_state(p, t_air_c=20.0, rh_pct=90.0, t_mass_c=17.0, t_cover_c=3.0)
    w = ZoneWeather(np.array([-2.0]), np.array([80.0]), np.array([5.0]), np.zeros((1, 1)),
                    np.array([-20.0]))
    res = simulate(p, w, np.zeros((1, 10)), state=s0)
    hb = res.heat_budget()
    assert res.flows["m_cover_condensate_kg"][0, 0] > 0.0
    assert abs(hb["residual_j"][0, 0]) <= 1e-12 * hb["throughput_j"][0, 0]


def test_closed_screen_shields_the_cover():
    open_, closed = _greenhouse_week(0.0), _greenhouse_week(1.0)
    assert (closed.flows["m_cover_condensate_kg"][0, 0]
            < 0.85 * open_.flows["m_cover_condensate_kg"][0, 0])
    assert (abs(closed.flows["q_cover_fir_mass_j"][0, 0])
            < 0.3 * abs(open_.flows["q_cover_fir_mass_j"][0, 0]))


def test_zones_without_a_cover_ignore_the_sky():
    p = ZoneParams(2, vent_area_m2=10.0, lai=2.0)
    n = 720
    base = ZoneWeather.constant(n_steps=n, n_zones=2, t_out_c=5.0, rh_out_pct=70.0,
                                wind_m_s=3.0, solar_w_m2=200.0)
    a = np.full((2, 10), 0.5)
    r1 = simulate(p, base, a)
    r2 = simulate(p, ZoneWeather(base.t_out_c, base.rh_out_pct, base.wind_m_s, base.solar_w_m2,
                                 np.full(n, -40.0)), a)
    for k in r1.outputs:
        assert np.array_equal(r1.outputs[k], r2.outputs[k]), k
    assert np.array_equal(r1.state_end[..., 7], r1.state_end[..., 0])
    assert np.all(r1.flows["q_cover_sky_j"] == 0.0)


def test_sky_temperature_formulas():
    # Berdahl & Martin (1984) by hand: T 10 degC, RH 50 % -> Td = 0.06 degC
    td = float(psychro.dew_point_c(10.0, 50.0))
    eps = 0.711 + 0.56 * td / 100 + 0.73 * (td / 100) ** 2
    assert float(sky_temperature_c(10.0, 50.0)) == pytest.approx(eps ** 0.25 * 283.15 - T0, abs=1e-9)
    assert float(sky_temperature_c(10.0, 50.0)) == pytest.approx(-13.1, abs=0.1)
    # overcast: clouds at the air temperature (Crawford & Duchon 1999)
    assert float(sky_temperature_c(10.0, 50.0, 1.0)) == pytest.approx(10.0, abs=1e-9)
    c = cloud_fraction(np.array([0.0, 400.0, 0.0, 100.0, 0.0]), np.array([0.0, 800.0, 0.0, 800.0, 0.0]))
    assert c == pytest.approx([0.5, 0.5, 0.6875, 0.875, 0.875])
    assert np.all(cloud_fraction(np.zeros(3), np.zeros(3)) == 0.0)


def test_facility_greenhouse_gets_a_cover_node():
    from pathlib import Path

    from twin.physics.facility import params_from_facility
    from twin.spec import load_facility

    fac = load_facility(Path(__file__).resolve().parents[2] / "datasets" / "facilities"
                        / "glass-greenhouse.toml")
    fp = params_from_facility(fac)
    glazed = [i for i, z in enumerate(fac.zones) if z.envelope.glazing_area_m2 > 0]
    assert glazed
    for i, z in enumerate(fac.zones):
        env = z.envelope
        assert fp.params.cover_area_m2[i] == env.glazing_area_m2
        if i not in glazed:
            assert fp.params.ua_envelope_w_k[i] == pytest.approx(env.ua_outdoor_w_k())
            continue
        assert fp.params.ua_envelope_w_k[i] == pytest.approx(
            env.wall_area_m2 * env.wall_u_w_m2k + env.roof_area_m2 * env.roof_u_w_m2k)


@pytest.mark.parametrize("h_in_scale", [1.0, 1.5])
def test_closed_screen_puts_its_air_exchange_in_series(h_in_scale):
    """One step under a fully closed screen: the condensation equals the series of the screen's
    air passage (k |dT/2|^0.66, Katzin 2020) with the top compartment's Lewis-analogy flux to
    the cover (times ``cover_h_in_scale``), recomputed here from the published coefficients."""
    p = _cover_zone(screen_under_cover=1.0, cover_h_in_scale=h_in_scale)
    ta, tc, rh = 20.0, 4.0, 90.0
    s0 = initial_state(p, t_air_c=ta, rh_pct=rh, t_mass_c=20.0, t_cover_c=tc)
    w = ZoneWeather(np.array([0.0]), np.array([80.0]), np.array([2.0]), np.zeros((1, 1)),
                    np.array([-15.0]))
    a = np.zeros((1, 10))
    a[0, ACTION_NAMES.index("screen_pos")] = 1.0
    res = simulate(p, w, a, state=s0)
    w0 = s0[0, 0, 2]
    ws = float(psychro.humidity_ratio_kg_per_kg(tc, 100.0))
    rho = 101325.0 / (287.055 * 293.15)
    d = 0.5 * (ta - tc)
    g_thr = rho * 5e-4 * d ** 0.66 * 1000.0  # kg/s of dry air through the screen
    g_top = h_in_scale * 1.86 * d ** 0.33 * 1210.0 / (1006.0 * 0.865 ** (2 / 3))
    m_ref = g_thr * g_top / (g_thr + g_top) * (w0 - ws)
    assert res.flows["m_cover_condensate_kg"][0, 0] / 10.0 == pytest.approx(m_ref, rel=1e-3)
    g_open = h_in_scale * 1.86 * (ta - tc) ** 0.33 * 1210.0 / (1006.0 * 0.865 ** (2 / 3))
    assert m_ref < 0.5 * g_open * (w0 - ws)  # the screen more than halves it


@settings(max_examples=20, deadline=None)
@given(
    acts=st.lists(st.floats(0.0, 1.0), min_size=10, max_size=10),
    t_out=st.floats(-25.0, 45.0),
    sky_dep=st.floats(0.0, 30.0),
    rh_out=st.floats(5.0, 100.0),
    wind=st.floats(0.0, 15.0),
    sun=st.floats(0.0, 1000.0),
    t_in=st.floats(5.0, 35.0),
    t_cov=st.floats(-20.0, 40.0),
    rh_in=st.floats(10.0, 99.0),
    lai=st.floats(0.0, 6.0),
)
def test_cover_budgets_close_for_any_inputs(acts, t_out, sky_dep, rh_out, wind, sun, t_in, t_cov,
                                            rh_in, lai):
    p = _cover_zone(crop_area_m2=1000.0, lai=lai, sub_volume_m3=13.0, vent_area_m2=40.0,
                    ach_infiltration_per_h=0.5, screen_under_cover=1.0, light_power_w=3e4)
    n = 360
    w = ZoneWeather(np.full(n, t_out), np.full(n, rh_out), np.full(n, wind), np.full((n, 1), sun),
                    np.full(n, t_out - sky_dep))
    s0 = initial_state(p, t_air_c=t_in, rh_pct=rh_in, t_cover_c=t_cov)
    res = simulate(p, w, np.array(acts)[None], state=s0, record_every=36)
    hb, wb = res.heat_budget(), res.water_budget()
    assert abs(hb["residual_j"][0, 0]) <= 1e-9 * hb["throughput_j"][0, 0] + 1e-6
    assert abs(wb["residual_kg"][0, 0]) <= 1e-9 * wb["throughput_kg"][0, 0] + 1e-12
    assert np.all(np.isfinite(res.state_end))
    assert t_out - sky_dep - 1.0 < res.state_end[0, 0, 7] < max(t_in, t_cov, t_out, 40.0) + 60.0
