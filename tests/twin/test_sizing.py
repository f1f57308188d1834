"""Equipment sizing (twin.physics.sizing) against a hand calculation, and over every shipped zone."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from twin.errors import SpecError
from twin.physics.sizing import DesignConditions, DesignPoint, design_conditions, size_facility, size_zone
from twin.spec import load_facility

DATA = Path(__file__).resolve().parents[2] / "datasets" / "facilities"
SHIPPED = sorted(p for p in DATA.glob("*.toml") if p.stem not in ("equipment-templates", "recipes"))

# A stated design condition (not the generated weather), so the hand calculation below is exact.
DESIGN = DesignConditions(
    station="test", p_kpa=93.6,
    cooling=DesignPoint(t_c=40.0, w_kg_kg=0.008, wind_m_s=0.0),
    dehumidification=DesignPoint(t_c=30.0, w_kg_kg=0.012, wind_m_s=0.0),
    heating=DesignPoint(t_c=0.0, w_kg_kg=0.003, wind_m_s=0.0),
    ghi_design_w_m2=0.0, source="stated for the test",
)


def _es_pa(t_c: float) -> float:
    """Magnus saturation vapour pressure, Alduchov & Eskridge (1996): 610.94 exp(17.625 t/(t+243.04))."""
    return 610.94 * math.exp(17.625 * t_c / (t_c + 243.04))


def _wet_bulb_c(t_c: float, w: float, p_pa: float) -> float:
    """Thermodynamic wet-bulb by bisection of ASHRAE Fundamentals 2017 ch. 1 eq. 33."""
    lo, hi = -20.0, t_c
    for _ in range(200):
        ts = 0.5 * (lo + hi)
        es = _es_pa(ts)
        ws = 0.621945 * es / (p_pa - es)
        w_of_ts = ((2501.0 - 2.326 * ts) * ws - 1.006 * (t_c - ts)) / (2501.0 + 1.86 * t_c - 4.186 * ts)
        lo, hi = (ts, hi) if w_of_ts < w else (lo, ts)
    return 0.5 * (lo + hi)


def test_flower_room_cooling_case_by_hand():
    """Nevada flower room 1, lights on, 'flush' stage (T band 19-26 C -> 22.5 C, VPD 1.4 kPa),
    outdoor 40 C / W 0.008, no wind; every number written out."""
    fac = load_facility(DATA / "nevada-desert-40k.toml")
    res = size_zone(fac, "flower-a-01", design=DESIGN)
    case = res.loads["cooling: flush/day, LAI 4.5"]
    # site pressure, ASHRAE Fundamentals 2017 ch. 1 eq. 3 at 664 m
    p = 101325.0 * (1.0 - 2.25577e-5 * 664.0) ** 5.2559
    rho = p / (8.314462618 / 0.028966 * 293.15)  # dry air at the kernel's 20 C reference [kg/m3]
    rho_cp = rho * 1006.0
    t_in, t_out, vpd = 22.5, 40.0, 1400.0
    # envelope: walls 157.5 m2 x 0.34 + roof 250 m2 x 0.18 = 98.55 W/K
    q_env = (157.5 * 0.34 + 250.0 * 0.18) * (t_out - t_in)
    # infiltration 0.2 ACH of 1125 m3: rho cp V ACH / 3600 dT
    q_inf = rho_cp * 1125.0 * 0.2 / 3600.0 * (t_out - t_in)
    lamps = 95 * 685.0
    fans = 5 * 2200.0 + 6 * 75.0  # RTU indoor fans + HAF fans
    assert case["envelope_w"] == pytest.approx(q_env, rel=1e-9)
    assert q_env == pytest.approx(1724.6, abs=0.1)
    assert case["infiltration_sensible_w"] == pytest.approx(q_inf, rel=1e-9)
    assert case["lamps_w"] == lamps == 65075.0
    assert case["fans_w"] == pytest.approx(fans)
    # transpiration: Penman-Monteith (FAO-56 eq. 3) with Stanghellini resistances, LAI 4.5 peak
    crop, lai = 250.0 * 0.7, 4.5
    f_abs = (1.0 - 0.07) * (1.0 - math.exp(-0.7 * lai))
    rn = lamps * 2.7 * 0.9 / 4.8 * f_abs / crop  # PAR photons -> W absorbed per m2 ground
    r_b = 1174.0 * math.sqrt(0.05) / (0.05 * 1.0 + 207.0 * 0.1 ** 2) ** 0.25
    r_a, r_c = r_b / (2 * lai), 100.0 * (rn + 4.30) / (rn + 0.54) / (2 * lai)
    es = _es_pa(t_in)
    delta = es * 17.625 * 243.04 / (t_in + 243.04) ** 2
    gamma = 1006.0 * p / (0.621945 * 2.45e6)
    le = (delta * rn + rho_cp * vpd / r_a) / (delta + gamma * (1.0 + r_c / r_a))
    e_tr = le * crop / 2.45e6  # kg/s
    assert case["transpiration_kg_h"] == pytest.approx(e_tr * 3600.0, rel=1e-9)
    assert 60.0 < e_tr * 3600.0 < 110.0  # ~85 kg/h: 5 L/m2 canopy over a 12 h day
    e_a = es - vpd
    w_in = 0.621945 * e_a / (p - e_a)
    m_inf = rho * 1125.0 * 0.2 / 3600.0 * (0.008 - w_in)
    s0 = lamps + fans + q_env + q_inf - e_tr * 2.45e6
    l0 = e_tr + m_inf
    assert case["sensible_gain_w"] == pytest.approx(s0, rel=1e-9)
    assert case["vapour_gain_kg_h"] == pytest.approx(l0 * 3600.0, rel=1e-9)
    # coil (SHR 0.75) and dehumidifiers (AHAM 26.7 C / 60 % rating, derated by the vapour-pressure
    # excess over a 5 C coil) solve SHR Q = S0 + D h_d, (1 - SHR) Q / lambda + D = L0
    factor = (e_a - _es_pa(5.0)) / (0.6 * _es_pa(26.7) - _es_pa(5.0))
    m_unit = 239.0 / 86400.0 * factor
    h_d = 2.45e6 + 2770.0 / m_unit
    lat = 0.25 / (0.75 * 2.45e6)
    d = (l0 - lat * s0) / (1.0 + lat * h_d)
    q_c = (s0 + d * h_d) / 0.75
    assert case["dehumidifier_kg_h"] == pytest.approx(d * 3600.0, rel=1e-9)
    assert case["coil_total_w"] == pytest.approx(q_c, rel=1e-9)
    assert case["dehumidifier_available_kg_h"] == pytest.approx(17 * m_unit * 3600.0, rel=1e-9)
    # installed coil: 5 x 35.17 kW x DOE-2 capacity curve at the indoor wet-bulb, 40 C outdoor
    twb = _wet_bulb_c(t_in, w_in, p)
    assert case["indoor_wet_bulb_c"] == pytest.approx(twb, abs=1e-4)
    cc = (0.942587793 + 0.009543347 * twb + 0.000683770 * twb ** 2 - 0.011042676 * 40.0
          + 0.000005249 * 40.0 ** 2 - 0.000009720 * twb * 40.0)
    assert case["coil_available_w"] == pytest.approx(5 * 35170.0 * cc, rel=1e-6)
    span = 35170.0 / (rho_cp * 1.89)  # rated capacity / heat-capacity flow of the coil air [K]
    sens = min(0.75 * 5 * 35170.0 * cc, 5 * 35170.0 / span * (t_in - 10.0))
    assert case["coil_sensible_available_w"] == pytest.approx(sens, rel=1e-6)


def test_flower_room_heating_by_hand():
    """Heating design: no internal gains; envelope + infiltration to 0 C outdoor, slab to a 15 C
    ground, at the warmest night/day setpoint (flower-early day: 24.5 C)."""
    fac = load_facility(DATA / "nevada-desert-40k.toml")
    res = size_zone(fac, "flower-a-01", design=DESIGN)
    heat = next(c for c in res.checks if c.name == "heating")
    p = 101325.0 * (1.0 - 2.25577e-5 * 664.0) ** 5.2559
    rho_cp = p / (8.314462618 / 0.028966 * 293.15) * 1006.0
    t_in = 24.5
    loss = (98.55 + rho_cp * 1125.0 * 0.2 / 3600.0) * t_in + 0.3 * 250.0 * (t_in - 15.0)
    assert heat.case == "heating: flower-early/day"
    assert heat.duty == pytest.approx(loss, rel=1e-9)
    assert heat.required == pytest.approx(1.15 * loss, rel=1e-9)
    assert heat.installed == pytest.approx(5 * 36600.0)  # gas furnaces, flat curve
    assert heat.ok


def test_undersized_zone_is_reported():
    """The pre-sizing equipment (3 RTUs, 3 dehumidifiers) cannot carry the flower room."""
    import tomllib

    from twin.spec.load import facility_from_dict

    raw = tomllib.loads((DATA / "nevada-desert-40k.toml").read_text())
    for eq in raw["zones"][0]["equipment"]:
        if eq["id"] in ("rtu", "dehu", "econ"):
            eq["count"] = 3
    fac = facility_from_dict(raw)
    res = size_zone(fac, "flower-a-01", design=DESIGN)
    bad = {c.name for c in res.checks if not c.ok}
    assert bad == {"cooling_sensible", "dehumidification"}
    assert not res.ok and res.to_dict()["status"] == "UNDERSIZED"


def test_design_percentiles_of_the_generated_year():
    """0.4 % of the 8760 hours lie above the cooling design dry-bulb, 0.4 % below the heating one."""
    from datetime import datetime, timezone

    from twin.weather.normals import generate_weather

    d = design_conditions("NV-las-vegas")
    ws = generate_weather(station="NV-las-vegas", start=datetime(2025, 1, 1, tzinfo=timezone.utc),
                          days=365, seed=0, step_s=3600.0)
    t = np.asarray(ws.t_air_c)
    assert t.size == 8760
    assert abs(int(np.sum(t > d.cooling.t_c)) - 35) <= 1  # 0.4 % of 8760 = 35 h
    assert abs(int(np.sum(t < d.heating.t_c)) - 35) <= 1
    # Las Vegas: ASHRAE 2017 0.4 % cooling 42.6 C, 99.6 % heating -1.1 C (McCarran); the
    # generator from monthly normals lands within a few kelvin
    assert 38.0 < d.cooling.t_c < 45.0
    assert -4.0 < d.heating.t_c < 4.0
    assert d.cooling.dew_point_c(d.p_kpa) < d.dehumidification.dew_point_c(d.p_kpa)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_zone_covers_its_design_loads(path):
    fac = load_facility(path)
    res = size_facility(fac)
    for z in res["zones"]:
        zone = fac.zone(z.zone_id)
        if not zone.conditioned:
            continue
        names = {c.name for c in z.checks}
        assert "heating" in names and names & {"cooling_sensible", "ventilation"}, z.zone_id
        bad = [(c.name, c.case, round(c.required), round(c.installed)) for c in z.checks if not c.ok]
        assert not bad, f"{fac.id}/{z.zone_id} undersized: {bad}"


def test_unknown_margin_key_is_refused():
    fac = load_facility(DATA / "florida-subtropical.toml")
    with pytest.raises(SpecError, match="margins"):
        size_zone(fac, "grow-01", design=DESIGN, margins={"cooling_margin": 0.2})
