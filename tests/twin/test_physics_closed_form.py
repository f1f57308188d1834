"""Zone kernel against closed-form solutions (independent references, docs/physics.md)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from twin.physics import Adjacency, ZoneParams, ZoneWeather, initial_state, simulate

# independent constants for the references (ASHRAE 2017 ch. 1; CODATA)
R_DA = 287.042  # J/(kg K)
R_U = 8.314462618  # J/(mol K)
CP = 1006.0  # J/(kg K)
T_REF = 293.15  # K, the model's reference temperature for air density
M_CO2 = 0.044009  # kg/mol


def bare(n_zones: int = 1, **kw: float) -> ZoneParams:
    """A zone with every piece of equipment, crop, solar and couplings switched off."""
    base = dict(
        heat_cap_w=0.0, cool_cap_w=0.0, dh_cap_kg_s=0.0, dh_power_w=0.0, hum_cap_kg_s=0.0,
        co2_cap_kg_s=0.0, light_power_w=0.0, lai=0.0, crop_area_m2=0.0, sub_volume_m3=0.0,
        irr_flow_m3_s=0.0, ha_mass_w_k=0.0, ua_ground_w_k=0.0, ach_infiltration_per_h=0.0,
        ua_envelope_w_k=0.0, fan_flow_m3_s=0.0, vent_area_m2=0.0,
    )
    base.update(kw)
    return ZoneParams(n_zones, **base)


def zero_actions(n_zones: int = 1) -> np.ndarray:
    return np.zeros((n_zones, 10))


def test_unconditioned_zone_relaxes_with_c_over_ua() -> None:
    vol, ua, p = 500.0, 60.0, 101325.0
    params = bare(volume_m3=vol, ua_envelope_w_k=ua, p_atm_pa=p)
    c_air = p / (R_DA * T_REF) * vol * CP
    tau = c_air / ua  # s
    n = 3 * int(tau / 10.0)
    w = ZoneWeather.constant(n_steps=n, n_zones=1, t_out_c=5.0, rh_out_pct=50.0)
    st = initial_state(params, t_air_c=25.0, rh_pct=10.0)  # dry: no condensation
    res = simulate(params, w, zero_actions(), state=st)
    t = res.time_s
    expected = 5.0 + 20.0 * np.exp(-t / tau)
    got = res["t_air_c"][0, :, 0]
    np.testing.assert_allclose(got - 5.0, expected - 5.0, rtol=1e-5)


def test_two_node_solution_matches_matrix_exponential() -> None:
    vol, ua, h, cm, ug, tg = 400.0, 80.0, 900.0, 3.0e6, 30.0, 12.0
    params = bare(volume_m3=vol, ua_envelope_w_k=ua, ha_mass_w_k=h, c_mass_j_k=cm,
                  ua_ground_w_k=ug, t_ground_c=tg)
    ca = 101325.0 / (R_DA * T_REF) * vol * CP
    n = 6 * 360  # 6 h
    w = ZoneWeather.constant(n_steps=n, n_zones=1, t_out_c=0.0, rh_out_pct=50.0)
    st = initial_state(params, t_air_c=22.0, t_mass_c=18.0, rh_pct=10.0)
    res = simulate(params, w, zero_actions(), state=st, record_every=60)
    a = np.array([[-(ua + h) / ca, h / ca], [h / cm, -(h + ug) / cm]])
    b = np.array([ua * 0.0 / ca, ug * tg / cm])
    t_eq = np.linalg.solve(a, -b)
    x0 = np.array([22.0, 18.0])
    for i, t in enumerate(res.time_s):
        ref = t_eq + expm(a * t) @ (x0 - t_eq)
        assert res["t_air_c"][0, i, 0] == pytest.approx(ref[0], abs=2e-4)
        assert res["t_mass_c"][0, i, 0] == pytest.approx(ref[1], abs=2e-4)


def test_sealed_zone_co2_rises_at_injection_over_volume() -> None:
    vol, inj = 600.0, 1.5 / 3600.0  # m3, kg/s
    params = bare(volume_m3=vol, co2_cap_kg_s=inj)
    act = zero_actions()
    act[0, 4] = 1.0
    n = 360
    w = ZoneWeather.constant(n_steps=n, n_zones=1, t_out_c=20.0, rh_out_pct=50.0)
    res = simulate(params, w, act, state=initial_state(params, co2_ppm=400.0))
    mol_air = 101325.0 / (R_U * T_REF) * vol
    rate_ppm_s = inj / M_CO2 / mol_air * 1e6
    np.testing.assert_allclose(res["co2_ppm"][0, :, 0], 400.0 + rate_ppm_s * res.time_s, rtol=1e-10)
    # magnitude by hand: 1.5 kg/h = 0.568 mol/min into 600 m3 * 41.57 mol/m3 -> 22.8 ppm/min
    assert res["co2_ppm"][0, 5, 0] - 400.0 == pytest.approx(22.8, abs=0.05)


@pytest.mark.parametrize("ach", [0.5, 4.0, 30.0])
def test_ventilated_zone_co2_and_vapour_decay_with_ach(ach: float) -> None:
    vol = 800.0
    params = bare(volume_m3=vol, fan_flow_m3_s=ach * vol / 3600.0, co2_outdoor_ppm=420.0)
    act = zero_actions()
    act[0, 8] = 1.0  # fans at full speed
    n = int(3 * 3600 / ach / 10.0)
    w = ZoneWeather.constant(n_steps=n, n_zones=1, t_out_c=20.0, rh_out_pct=30.0)
    res = simulate(params, w, act, state=initial_state(params, t_air_c=20.0, rh_pct=80.0, co2_ppm=1200.0))
    decay = np.exp(-ach * res.time_s / 3600.0)
    np.testing.assert_allclose(res["co2_ppm"][0, :, 0] - 420.0, 780.0 * decay, rtol=1e-9)
    from twin.psychro import humidity_ratio_kg_per_kg

    w_in0 = humidity_ratio_kg_per_kg(20.0, 80.0)
    w_out = humidity_ratio_kg_per_kg(20.0, 30.0)
    np.testing.assert_allclose(res["w_kg_kg"][0, :, 0] - w_out, (w_in0 - w_out) * decay, rtol=1e-9)
    assert res["ach_per_h"][0, 0, 0] == pytest.approx(ach)


def test_co2_enrichment_steady_state_depends_on_volume_and_ach() -> None:
    """Paper lesson 3: excess CO2 = injection / (air exchange), scaled by room volume."""
    inj = 2.0 / 3600.0
    vols = np.array([300.0, 1200.0])
    ach = 1.0
    params = bare(2, volume_m3=vols, ach_infiltration_per_h=ach, co2_cap_kg_s=inj)
    act = zero_actions(2)
    act[:, 4] = 1.0
    n = int(12 * 3600 / 10)
    w = ZoneWeather.constant(n_steps=n, n_zones=2, t_out_c=20.0, rh_out_pct=50.0)
    res = simulate(params, w, act, state=initial_state(params, co2_ppm=420.0), record_every=n)
    mol_flow = 101325.0 / (R_U * T_REF) * vols * ach / 3600.0  # mol air / s exchanged
    excess = inj / M_CO2 / mol_flow * 1e6
    t = res.time_s[-1]
    ref = 420.0 + excess * (1.0 - np.exp(-ach * t / 3600.0))
    np.testing.assert_allclose(res["co2_ppm"][0, -1, :], ref, rtol=1e-9)
    assert excess[0] == pytest.approx(4.0 * excess[1])


def test_partition_exchange_between_two_zones() -> None:
    vols = np.array([300.0, 900.0])
    params = bare(2, volume_m3=vols)
    ua = 50.0
    adj = Adjacency.build([(0, 1, ua)], n_zones=2)
    c = 101325.0 / (R_DA * T_REF) * vols * CP
    rate = ua * (1.0 / c[0] + 1.0 / c[1])
    n = int(2.0 / rate / 10.0)
    w = ZoneWeather.constant(n_steps=n, n_zones=2, t_out_c=10.0, rh_out_pct=50.0)
    st = initial_state(params, t_air_c=np.array([30.0, 10.0]), rh_pct=10.0)
    res = simulate(params, w, zero_actions(2), state=st, adjacency=adj, record_every=10)
    ta = res["t_air_c"][0]
    # energy is conserved exactly; the difference decays as exp(-rate t) (explicit coupling: 1st order)
    np.testing.assert_allclose(c[0] * ta[:, 0] + c[1] * ta[:, 1], c[0] * 30.0 + c[1] * 10.0, rtol=1e-12)
    np.testing.assert_allclose(ta[:, 0] - ta[:, 1], 20.0 * np.exp(-rate * res.time_s), rtol=2e-3)


def test_substrate_dry_back_concentrates_ec() -> None:
    """Transpiration removes pure water: salt is conserved, EC * theta stays constant."""
    params = ZoneParams(
        1, heat_cap_w=0.0, cool_cap_w=0.0, dh_cap_kg_s=0.0, hum_cap_kg_s=0.0, co2_cap_kg_s=0.0,
        irr_flow_m3_s=1e-4, sub_volume_m3=1.5, theta_fc=0.75, theta_crit=0.3, theta_wp=0.1,
    )
    act = zero_actions()
    act[0, 5] = 1.0  # lights on: transpiration
    n = 6 * 360
    w = ZoneWeather.constant(n_steps=n, n_zones=1, t_out_c=20.0, rh_out_pct=50.0)
    st = initial_state(params, vwc_m3_m3=0.70, ec_ds_m=3.0)
    res = simulate(params, w, act, state=st, record_every=36)
    vwc, ec = res["vwc_m3_m3"][0, :, 0], res["ec_ds_m"][0, :, 0]
    assert np.all(np.diff(vwc) < 0)
    np.testing.assert_allclose(ec * vwc, 3.0 * 0.70, rtol=1e-12)
    lost = (0.70 - vwc[-1]) * 1.5 * 1000.0
    assert lost == pytest.approx(res.flows["m_transpiration_kg"][0, 0], rel=1e-9)
    # irrigation refills to container capacity and the excess drains at the mixed EC
    act[0, 9] = 1.0
    res2 = simulate(params, w, act, state=res.state_end, record_every=36)
    assert res2["vwc_m3_m3"][0, -1, 0] == pytest.approx(0.75)
    assert res2.flows["m_drain_kg"][0, 0] > 0.0


def test_supersaturated_cooling_condenses_and_releases_latent_heat() -> None:
    """Humid air cooled below its dew point: vapour falls to saturation, the latent heat warms it."""
    params = bare(volume_m3=500.0, ua_envelope_w_k=60.0)
    n = 3000
    w = ZoneWeather.constant(n_steps=n, n_zones=1, t_out_c=5.0, rh_out_pct=50.0)
    res = simulate(params, w, zero_actions(), state=initial_state(params, t_air_c=25.0, rh_pct=40.0),
                   record_every=100)
    from twin.psychro import humidity_ratio_kg_per_kg

    t_end = res["t_air_c"][0, -1, 0]
    w_sat = humidity_ratio_kg_per_kg(t_end, 100.0)
    assert res["w_kg_kg"][0, -1, 0] == pytest.approx(w_sat, rel=2e-3)
    assert res["rh_pct"][0, -1, 0] == pytest.approx(100.0, abs=0.3)
    f = res.flows
    assert f["q_surface_condensation_j"][0, 0] == pytest.approx(
        2.45e6 * f["m_surface_condensate_kg"][0, 0], rel=1e-12)
    # the condensed water equals the drop in vapour content (sealed zone)
    m_air = 101325.0 / (R_DA * T_REF) * 500.0
    dw = res.state_start[0, 0, 2] - res.state_end[0, 0, 2]
    assert f["m_surface_condensate_kg"][0, 0] == pytest.approx(m_air * dw, rel=1e-5)


def test_roof_vent_flow_wind_and_stack() -> None:
    """Boulard & Baille (1995): isothermal wind-driven decay, then the stack term alone."""
    vol, area, cd, cw, u = 2000.0, 40.0, 0.65, 0.09, 3.0
    params = bare(volume_m3=vol, vent_area_m2=area, vent_cd=cd, vent_cw=cw, vent_height_m=1.0)
    act = zero_actions()
    act[0, 6] = 0.5
    n = 360
    w = ZoneWeather.constant(n_steps=n, n_zones=1, t_out_c=20.0, rh_out_pct=50.0, wind_m_s=u)
    res = simulate(params, w, act, state=initial_state(params, t_air_c=20.0, co2_ppm=1000.0))
    q = 0.5 * area * cd / 2.0 * np.sqrt(cw) * u  # m3/s
    decay = np.exp(-q / vol * res.time_s)
    np.testing.assert_allclose(res["co2_ppm"][0, :, 0] - 420.0, 580.0 * decay, rtol=1e-9)
    # no wind, 10 K warmer inside: stack flow on the first step
    w2 = ZoneWeather.constant(n_steps=1, n_zones=1, t_out_c=10.0, rh_out_pct=50.0, wind_m_s=0.0)
    r2 = simulate(params, w2, act, state=initial_state(params, t_air_c=20.0, rh_pct=10.0))
    q2 = 0.5 * area * cd / 2.0 * np.sqrt(2 * 9.80665 * 10.0 / 288.15 * 1.0 / 4.0)
    assert r2["ach_per_h"][0, 0, 0] == pytest.approx(q2 / vol * 3600.0, rel=1e-12)
