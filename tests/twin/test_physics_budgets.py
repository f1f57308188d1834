"""Energy, water and CO2 budgets over a simulated week with all equipment active; accounting."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.errors import SimulationError, SpecError
from twin.physics import Adjacency, ZoneModel, ZoneParams, ZoneWeather, initial_state, simulate

DT = 10.0
WEEK = 7 * 8640


def week_weather(n_zones: int, seed: int = 3) -> ZoneWeather:
    rng = np.random.default_rng(seed)
    t = np.arange(WEEK) * DT
    day = 2 * np.pi * t / 86400.0
    t_out = 8.0 + 10.0 * np.sin(day - 2.0) + rng.normal(0, 0.3, WEEK)
    rh = np.clip(60.0 - 25.0 * np.sin(day - 2.0), 5.0, 100.0)
    wind = np.abs(3.0 + rng.normal(0, 1.0, WEEK))
    sun = np.clip(800.0 * np.sin(day - np.pi / 2), 0.0, None)
    solar = np.outer(sun, np.linspace(0.3, 0.7, n_zones))
    return ZoneWeather(t_out, rh, wind, solar)


def busy_params(n_zones: int) -> ZoneParams:
    return ZoneParams(
        n_zones,
        vent_area_m2=np.linspace(0.0, 20.0, n_zones),
        heat_kind=np.arange(n_zones) % 3,
        hum_kind=np.arange(n_zones) % 2,
        condensate_recovered=np.arange(n_zones) % 2,
        hvac_fan_power_w=600.0,
        circ_fan_power_w=np.arange(n_zones) * 100.0,
        volume_m3=np.linspace(400.0, 1600.0, n_zones),
    )


def busy_actions(n_zones: int, seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n_ctrl = WEEK // 30  # a new command every 5 min
    a = rng.uniform(0.0, 1.0, (n_ctrl, n_zones, 10))
    return a


@pytest.fixture(scope="module")
def week() -> object:
    nz = 4
    params = busy_params(nz)
    adj = Adjacency.build([(0, 1, 40.0), (1, 2, 25.0), (2, 3, 60.0), (0, 3, 10.0)], n_zones=nz)
    s0 = initial_state(params, t_air_c=22.0, rh_pct=65.0, co2_ppm=800.0, vwc_m3_m3=0.6)
    return simulate(params, week_weather(nz), busy_actions(nz), adjacency=adj, state=s0,
                    hold_steps=30, record_every=30)


def test_every_process_is_active(week: object) -> None:
    f = week.flows
    for name in ("q_heating_j", "q_dehum_j", "q_lights_air_j", "q_canopy_sensible_j", "q_fans_air_j",
                 "q_solar_mass_j", "q_canopy_latent_j", "el_cooling_j", "el_fans_j",
                 "m_transpiration_kg", "m_humidifier_kg", "m_condensate_kg", "m_dehum_kg",
                 "m_irrigation_kg", "m_drain_kg", "c_injected_kg", "c_uptake_gross_kg",
                 "c_respiration_kg"):
        assert np.all(np.abs(f[name]) > 0.0), name
    assert np.all(f["q_cooling_sensible_j"] < 0.0)
    assert np.any(f["q_humidifier_j"] < 0.0) and np.any(f["q_humidifier_j"] == 0.0)
    assert np.all(f["m_vent_vapour_kg"][:, 1:] != 0.0)
    assert np.any(f["fuel_heating_j"] > 0.0)
    assert np.all(np.abs(f["q_partition_j"]) > 0.0)


def test_heat_budget_closes(week: object) -> None:
    b = week.heat_budget()
    assert np.all(np.abs(b["residual_j"]) <= 1e-3 * b["throughput_j"])
    assert np.all(np.abs(b["residual_j"]) <= 1e-9 * b["throughput_j"])  # in fact to round-off
    assert np.all(np.abs(b["canopy_residual_j"]) <= 1e-9 * week.flows["q_canopy_latent_j"])
    # partitions move heat between zones without creating any
    assert abs(week.flows["q_partition_j"].sum()) <= 1e-9 * np.abs(week.flows["q_partition_j"]).sum()


def test_water_budget_closes(week: object) -> None:
    b = week.water_budget()
    assert np.all(np.abs(b["residual_kg"]) <= 1e-3 * b["throughput_kg"])
    assert np.all(np.abs(b["residual_kg"]) <= 1e-9 * b["throughput_kg"])


def test_co2_and_salt_budgets_close(week: object) -> None:
    b = week.co2_budget()
    assert np.all(np.abs(b["residual_kg"]) <= 1e-9 * b["throughput_kg"])
    f, s0, s1 = week.flows, week.state_start, week.state_end
    salt = s1[..., 5] - s0[..., 5] - (f["s_irrigation"] - f["s_drain"])
    assert np.all(np.abs(salt) <= 1e-9 * f["s_irrigation"])


def test_states_stay_physical(week: object) -> None:
    o = week.outputs
    assert np.all((o["t_air_c"] > -30) & (o["t_air_c"] < 60))
    # random humidifier commands in cold weather supersaturate; the excess condenses each step
    assert np.any(week.flows["m_surface_condensate_kg"] > 0.0)
    assert o["rh_pct"].max() < 105.0
    assert np.all(o["co2_ppm"] > 0.0)
    assert np.all(o["w_kg_kg"] > 0.0)
    assert np.all((o["vwc_m3_m3"] >= 0.1 - 1e-12) & (o["vwc_m3_m3"] <= 0.75 + 1e-12))


def test_energy_accounting_by_hand() -> None:
    """Lights, fans, resistance heating and a heat pump against hand-computed energies."""
    nz = 2
    params = ZoneParams(nz, heat_kind=np.array([2.0, 0.0]), heat_cap_w=10000.0,
                        heat_cap_slope_per_k=0.0, light_power_w=5000.0, fan_power_w=800.0,
                        heat_eta=0.45, cop_max=20.0, hvac_fan_power_w=300.0,
                        circ_fan_power_w=100.0)
    a = np.zeros((nz, 10))
    a[:, 0] = 0.5
    a[:, 5] = 0.8
    a[:, 8] = 0.5
    n = 360
    w = ZoneWeather.constant(n_steps=n, n_zones=nz, t_out_c=0.0, rh_out_pct=50.0)
    res = simulate(params, w, a, state=initial_state(params, t_air_c=20.0))
    e = res.energy_kwh()
    hours = n * DT / 3600.0
    np.testing.assert_allclose(e["lights_kwh"], 5.0 * 0.8 * hours, rtol=1e-12)
    np.testing.assert_allclose(e["fans_kwh"], (0.8 * 0.5**3 + 0.3 * 0.5 + 0.1) * hours, rtol=1e-12)
    np.testing.assert_allclose(res.flows["q_fans_air_j"], (300.0 * 0.5 + 100.0) * n * DT, rtol=1e-12)
    assert e["heating_thermal_kwh"][0, 0] == pytest.approx(5.0 * hours, rel=1e-12)
    assert e["heating_electric_kwh"][0, 0] == pytest.approx(5.0 * hours, rel=1e-12)
    # heat pump: COP = 0.45 * (T_air + 10 + 273.15) / (T_air + 10 - (T_out - 5)), T_air near 20
    ta = res["t_air_c"][0, :, 1]
    ta_start = np.concatenate([[20.0], ta[:-1]])
    cop = 0.45 * (ta_start + 283.15) / (ta_start + 15.0)
    el = np.sum(5000.0 / cop) * DT / 3.6e6
    assert e["heating_electric_kwh"][0, 1] == pytest.approx(el, rel=1e-9)
    assert 3.5 < e["heating_thermal_kwh"][0, 1] / e["heating_electric_kwh"][0, 1] < 5.0
    assert res["e_lights_kwh"][0, -1, 0] == pytest.approx(e["lights_kwh"][0, 0], rel=1e-12)


def test_dehumidifier_rejects_latent_plus_compressor_heat() -> None:
    params = ZoneParams(1, heat_cap_w=0.0, cool_cap_w=0.0, hum_cap_kg_s=0.0, lai=0.0,
                        crop_area_m2=0.0, light_power_w=0.0, ach_infiltration_per_h=0.0)
    a = np.zeros((1, 10))
    a[0, 2] = 1.0
    n = 360
    w = ZoneWeather.constant(n_steps=n, n_zones=1, t_out_c=26.7, rh_out_pct=60.0)
    res = simulate(params, w, a, state=initial_state(params, t_air_c=26.7, rh_pct=60.0))
    f = res.flows
    assert f["q_dehum_j"][0, 0] == pytest.approx(
        f["m_dehum_kg"][0, 0] * 2.45e6 + f["el_dehum_j"][0, 0], rel=1e-12)
    # first step at the AHAM rating point removes the rated 500 L/day
    params1 = params
    res1 = simulate(params1, w.slice(0, 1), a, state=initial_state(params, t_air_c=26.7, rh_pct=60.0))
    assert res1.flows["m_dehum_kg"][0, 0] == pytest.approx(500.0 / 86400.0 * DT, rel=1e-9)


def test_deterministic_and_batch_equals_single() -> None:
    nz = 3
    w = week_weather(nz).slice(0, 8640)
    rng = np.random.default_rng(1)
    acts = rng.uniform(0, 1, (288, nz, 10))
    p1 = busy_params(nz)
    p2 = busy_params(nz)
    p2.set("ua_envelope_w_k", 300.0)
    r1 = simulate(p1, w, acts, record_every=30)
    r1b = simulate(p1, w, acts, record_every=30)
    batch = ZoneParams.stack([p1, p2])
    for threads in ("serial", "parallel"):
        rb = simulate(batch, w, acts, record_every=30, threads=threads)
        for k, v in r1.outputs.items():
            assert np.array_equal(v, r1b.outputs[k])
            assert np.array_equal(v[0], rb.outputs[k][0])
        r2 = simulate(p2, w, acts, record_every=30)
        assert np.array_equal(r2["t_air_c"][0], rb["t_air_c"][1])


def test_advance_in_pieces_equals_one_run() -> None:
    nz = 2
    p = busy_params(nz)
    w = week_weather(nz).slice(0, 600)
    a = np.random.default_rng(2).uniform(0, 1, (nz, 10))
    one = ZoneModel(p)
    one.advance(a, w)
    pieces = ZoneModel(p)
    for i in range(0, 600, 60):
        pieces.advance(a, w.slice(i, i + 60))
    np.testing.assert_array_equal(one.state, pieces.state)
    np.testing.assert_allclose(one.acc, pieces.acc, rtol=1e-12, atol=1e-9)


def test_bad_inputs_are_rejected_with_expected_and_found() -> None:
    p = ZoneParams(2)
    m = ZoneModel(p)
    w = ZoneWeather.constant(n_steps=10, n_zones=2, t_out_c=10.0, rh_out_pct=50.0)
    with pytest.raises(SimulationError, match="expected shape"):
        m.advance(np.zeros((3, 10)), w)
    bad = np.zeros((2, 10))
    bad[1, 6] = 1.5
    with pytest.raises(SimulationError, match="vent_open"):
        m.advance(bad, w)
    with pytest.raises(SimulationError, match="solar_w_m2"):
        m.advance(np.zeros((2, 10)), ZoneWeather.constant(n_steps=10, n_zones=3, t_out_c=1.0, rh_out_pct=5.0))
    with pytest.raises(SpecError, match="did you mean 'volume_m3'"):
        ZoneParams(2, volume_m4=3.0)
    with pytest.raises(SpecError, match=r"cool_shr: expected a value in \[0.3, 1\]"):
        ZoneParams(2, cool_shr=1.2)
    with pytest.raises(SpecError, match="theta_wp <= theta_crit"):
        ZoneParams(1, theta_crit=0.9)
    with pytest.raises(SpecError, match="partition UA too large"):
        ZoneModel(ZoneParams(2, volume_m3=1.0), adjacency=Adjacency.build([(0, 1, 1e4)], n_zones=2))


@settings(max_examples=25, deadline=None)
@given(
    acts=st.lists(st.floats(0.0, 1.0), min_size=10, max_size=10),
    t_out=st.floats(-20.0, 45.0),
    rh_out=st.floats(5.0, 100.0),
    wind=st.floats(0.0, 15.0),
    sun=st.floats(0.0, 1000.0),
    t_in=st.floats(5.0, 35.0),
    rh_in=st.floats(10.0, 95.0),
    vwc=st.floats(0.05, 0.75),
)
def test_budgets_close_for_any_inputs(acts, t_out, rh_out, wind, sun, t_in, rh_in, vwc) -> None:
    params = busy_params(2)
    w = ZoneWeather.constant(n_steps=720, n_zones=2, t_out_c=t_out, rh_out_pct=rh_out,
                             wind_m_s=wind, solar_w_m2=sun)
    a = np.tile(np.array(acts), (2, 1))
    s0 = initial_state(params, t_air_c=t_in, rh_pct=rh_in, vwc_m3_m3=vwc)
    res = simulate(params, w, a, state=s0, adjacency=Adjacency.build([(0, 1, 30.0)], n_zones=2),
                   record_every=72)
    hb, wb, cb = res.heat_budget(), res.water_budget(), res.co2_budget()
    assert np.all(np.abs(hb["residual_j"]) <= 1e-9 * hb["throughput_j"] + 1e-6)
    assert np.all(np.abs(wb["residual_kg"]) <= 1e-9 * wb["throughput_kg"] + 1e-12)
    assert np.all(np.abs(cb["residual_kg"]) <= 1e-9 * cb["throughput_kg"] + 1e-12)
    for name, arr in res.outputs.items():
        assert np.all(np.isfinite(arr)), name
    assert np.all(res["co2_ppm"] >= 0.0) and np.all(res["w_kg_kg"] > 0.0)
    assert np.all(res["vwc_m3_m3"] >= min(vwc, 0.1) - 1e-12)
