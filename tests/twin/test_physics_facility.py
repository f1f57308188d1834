"""params_from_facility against the shipped facility specs; every facility runs and conserves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.physics import ZoneModel, ZoneWeather, initial_state, simulate
from twin.physics.facility import leaf_boundary_resistance_s_m, params_from_facility
from twin.spec import load_facility

ROOT = Path(__file__).resolve().parents[2]
FACILITIES = sorted(
    p for p in (ROOT / "datasets" / "facilities").glob("*.toml")
    if p.stem not in ("equipment-templates", "recipes")
)


def test_there_are_facilities() -> None:
    assert len(FACILITIES) >= 4


def test_leaf_boundary_resistance_by_hand() -> None:
    # l = 0.05 m, u = 0.1 m/s, dT = 1 K: 1174*sqrt(0.05) / (0.05 + 2.07)**0.25
    assert leaf_boundary_resistance_s_m(0.05) == pytest.approx(262.51 / 1.20667, rel=1e-3)


@pytest.mark.parametrize("path", FACILITIES, ids=lambda p: p.stem)
def test_mapping_matches_the_spec(path: Path) -> None:
    fac = load_facility(path)
    fp = params_from_facility(fac)
    p = fp.params
    assert fp.zone_ids == [z.id for z in fac.zones]
    for i, z in enumerate(fac.zones):
        env = z.envelope
        # a glazed cover is the kernel's cover node (its own convection and FIR), not UA
        ua = env.wall_area_m2 * env.wall_u_w_m2k + env.roof_area_m2 * env.roof_u_w_m2k
        assert p.ua_envelope_w_k[i] == pytest.approx(ua)
        assert p.cover_area_m2[i] == env.glazing_area_m2
        assert p.volume_m3[i] == z.volume_m3
        leds = [e for e in z.equipment if e.type == "led"]
        assert p.light_power_w[i] == pytest.approx(sum(e.count * e.power_w for e in leds))
        hvac = [e for e in z.equipment if e.type in ("heat_pump", "rooftop_unit", "split", "chilled_water")]
        assert p.hvac_fan_power_w[i] == pytest.approx(sum(e.count * e.fan_power_w for e in hvac))
        assert p.cool_cap_w[i] == pytest.approx(sum(e.count * e.rated_cooling_capacity_w for e in hvac))
        hps = [e for e in z.equipment if e.type in ("heat_pump", "rooftop_unit", "split")
               and e.heating_source == "heat_pump" and e.rated_heating_capacity_w > 0]
        if hps and p.heat_kind[i] == 0:
            # the kernel's Carnot-fraction COP at the AHRI heating point reproduces the rating
            t_sink = 21.1 + 10.0
            cop = p.heat_eta[i] * (t_sink + 273.15) / (t_sink - (8.33 - 5.0))
            rated = np.average([e.rated_heating_cop for e in hps],
                               weights=[e.count * e.rated_heating_capacity_w for e in hps])
            assert cop == pytest.approx(rated, rel=1e-9)
    for e, a in enumerate(fac.adjacency):
        assert fp.adjacency.ua_w_k[e] == pytest.approx(a.area_m2 * a.u_w_m2k)
    # elevation sets the pressure (ISA): Nevada/Illinois sites are above sea level
    assert np.all(p.p_atm_pa < 101325.0 + 1e-6) or fac.location.elevation_m < 0


@pytest.mark.parametrize("path", FACILITIES, ids=lambda p: p.stem)
def test_each_facility_runs_a_day_and_conserves(path: Path) -> None:
    fp = params_from_facility(load_facility(path))
    nz = len(fp.zone_ids)
    n = 8640
    rng = np.random.default_rng(0)
    t = np.arange(n) * 10.0
    sun = np.clip(700.0 * np.sin(2 * np.pi * t / 86400.0 - np.pi / 2), 0.0, None)
    solar = np.outer(sun, (fp.params.glazing_solar_frac > 0) * 0.6)
    w = ZoneWeather(10.0 + 8.0 * np.sin(2 * np.pi * t / 86400.0), np.full(n, 50.0),
                    np.full(n, 2.0), solar)
    acts = rng.uniform(0.0, 0.6, (96, nz, 10))
    st = initial_state(fp.params, t_air_c=21.0, rh_pct=65.0, co2_ppm=600.0)
    res = simulate(fp.params, w, acts, adjacency=fp.adjacency, state=st, record_every=90)
    for name, arr in res.outputs.items():
        assert np.all(np.isfinite(arr)), name
    hb, wb, cb = res.heat_budget(), res.water_budget(), res.co2_budget()
    assert np.all(np.abs(hb["residual_j"]) <= 1e-3 * hb["throughput_j"])
    assert np.all(np.abs(wb["residual_kg"]) <= 1e-3 * wb["throughput_kg"])
    assert np.all(np.abs(cb["residual_kg"]) <= 1e-3 * cb["throughput_kg"] + 1e-12)
    # deterministic: a second model from the same inputs gives identical states
    m = ZoneModel(fp.params, adjacency=fp.adjacency, state=st)
    m.advance(acts, w)
    np.testing.assert_array_equal(m.state, res.state_end)


def test_operating_envelope_mapping_from_the_spec() -> None:
    """Supply airflow gives the heating rise and coil span; the heating source its T_supply."""
    # Illinois flower room: chilled-water AHU 140.7 kW cooling / 120 kW hot-water heating, 7.5 m3/s
    fdir = ROOT / "datasets" / "facilities"
    fac = load_facility(fdir / "illinois-continental-120k.toml")
    p = params_from_facility(fac).params
    p_pa = 101325.0 * (1.0 - 2.25577e-5 * fac.location.elevation_m) ** 5.25588  # ASHRAE eq. 3
    rho_cp = p_pa / (8.314462618 / 0.028966 * 293.15) * 1006.0
    assert p.cool_coil_span_k[0] == pytest.approx(140_700.0 / (rho_cp * 7.5), rel=1e-4)
    assert p.heat_supply_rise_k[0] == pytest.approx(120_000.0 / (rho_cp * 7.5), rel=1e-4)
    assert p.heat_supply_max_c[0] == 80.0  # hot-water coil
    # glass greenhouse compartments: boiler pipe rails at max_water_c = 80 degC, rated at 20 degC
    gh = params_from_facility(load_facility(fdir / "glass-greenhouse.toml"))
    assert gh.params.heat_supply_max_c[0] == 80.0
    assert gh.params.heat_supply_rise_k[0] == pytest.approx(60.0)
    # small indoor farm: split heat pumps -> 55 degC supply air
    small = load_facility(fdir / "small-indoor-farm.toml")
    sf = params_from_facility(small)
    assert np.all(sf.params.heat_supply_max_c == 55.0)
    assert np.all(sf.params.hvac_curves == 1.0)
    lin = params_from_facility(small, hvac_model="linear")
    assert np.all(lin.params.hvac_curves == 0.0)
