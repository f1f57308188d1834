"""Spec models against hand-computed and published values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from twin.spec import (
    TABLE_I,
    Biquadratic,
    CropSpec,
    Dehumidifier,
    LEDFixture,
    RooftopUnit,
    SensorCounts,
    Stage,
    Tariff,
    sensor_points,
)
from twin.spec.load import load_templates
from twin.spec.recipe import Rule, parse_condition

# AHRI 210/240 cooling rating point: 19.4 °C (67 °F) indoor wet bulb, 35 °C (95 °F) outdoor.
AHRI_WB_C = (67.0 - 32.0) / 1.8
AHRI_OUT_C = (95.0 - 32.0) / 1.8


def test_biquadratic_hand_value_and_clipping():
    c = Biquadratic(a=1.0, b=2.0, c=3.0, d=4.0, e=5.0, f=6.0, x_min_c=0, x_max_c=10, y_min_c=0, y_max_c=10)
    # 1 + 2·2 + 3·4 + 4·3 + 5·9 + 6·6 = 110
    assert float(c(2.0, 3.0)) == pytest.approx(110.0)
    assert float(c(-5.0, 3.0)) == pytest.approx(float(c(0.0, 3.0)))
    assert float(c(2.0, 50.0)) == pytest.approx(float(c(2.0, 10.0)))
    with pytest.raises(ValidationError):
        Biquadratic(a=1.0, x_min_c=5, x_max_c=5)


def test_doe2_dx_curves_are_one_at_the_ahri_rating_point():
    tpl = load_templates()["rtu-10ton-gas"]
    rtu = RooftopUnit.model_validate({"id": "rtu", **tpl})
    assert float(rtu.cooling_capacity_ft(AHRI_WB_C, AHRI_OUT_C)) == pytest.approx(1.0, abs=0.005)
    assert float(rtu.cooling_eir_ft(AHRI_WB_C, AHRI_OUT_C)) == pytest.approx(1.0, abs=0.005)
    # hotter outdoor air: less capacity, lower COP (physics of vapour compression)
    assert rtu.cooling_capacity_w(t_in_wb_c=AHRI_WB_C, t_out_c=45.0) < rtu.rated_cooling_capacity_w
    assert rtu.cooling_cop(t_in_wb_c=AHRI_WB_C, t_out_c=45.0) < rtu.rated_cooling_cop


def test_heat_pump_heating_curves_near_one_at_rating_and_cut_out():
    tpl = load_templates()["split-5ton-heat-pump"]
    from twin.spec import Split

    hp = Split.model_validate({"id": "hp", **tpl})
    # AHRI heating rating: 21.1 °C indoor, 8.33 °C (47 °F) outdoor
    t47 = (47.0 - 32.0) / 1.8
    assert float(hp.heating_capacity_ft(21.1, t47)) == pytest.approx(1.0, abs=0.02)
    assert float(hp.heating_eir_ft(21.1, t47)) == pytest.approx(1.0, abs=0.02)
    assert float(hp.heating_capacity_w(t_in_c=21.0, t_out_c=-25.0)) == 0.0


def test_dehumidifier_heat_to_room_is_power_plus_latent_heat():
    d = Dehumidifier(id="d", capacity_l_day=239.0, power_w=2770.0)
    # 239 kg/day × 2.442 MJ/kg / 86400 s = 6755 W latent, released as sensible heat
    assert d.heat_to_room_w() == pytest.approx(2770.0 + 239.0 * 2.442e6 / 86400.0, rel=1e-9)
    assert Dehumidifier(id="d", capacity_l_day=239.0, power_w=2770.0, heat_rejected_w=9000.0).heat_to_room_w() == 9000.0


def test_led_photon_flux_matches_datasheet():
    led = LEDFixture(id="l", power_w=685.0, efficacy_umol_j=2.7, photoperiod_h=12.0, count=2)
    assert led.ppf_umol_s() == pytest.approx(2 * 1850.0, rel=0.01)  # datasheet PPF 1850 µmol/s


def test_hvac_gas_heating_cop_cannot_exceed_one():
    tpl = dict(load_templates()["rtu-10ton-gas"])
    tpl["rated_heating_cop"] = 1.5
    with pytest.raises(ValidationError, match="efficiency"):
        RooftopUnit.model_validate({"id": "rtu", **tpl})


def test_table_i_matches_the_paper():
    assert len(TABLE_I) == 13
    assert (TABLE_I["air_t"].accuracy, TABLE_I["air_t"].qty_min, TABLE_I["air_t"].qty_max) == (0.1, 2, 4)
    assert TABLE_I["air_rh"].accuracy == 1.5
    assert TABLE_I["co2"].accuracy == 50.0 and TABLE_I["co2"].qty_max == 2
    assert TABLE_I["vwc"].qty_min == 3 and TABLE_I["vwc"].qty_max == 8
    assert TABLE_I["power"].qty_max == 16 and TABLE_I["dp"].accuracy == 1.0


def test_sensor_points_names_stations_and_interfaces():
    counts = SensorCounts(air_t=3, air_rh=3, co2=2, ppfd=1, vwc=4, sub_ec=4, sub_t=4, sol_ec=2,
                          sol_ph=2, flow=1, dp=1, power=4, leaf_t=1)
    pts = sensor_points(counts)
    names = [p.point for p in pts]
    assert len(names) == 3 + 3 + 2 + 1 + 4 * 3 + 2 + 2 + 1 + 1 + 4 + 1
    assert len(set(names)) == len(names)
    assert {"air_t_1", "air_rh_3", "co2_2", "ppfd_1", "vwc_4", "sol_ec_2", "leaf_t_1"} <= set(names)
    by = {p.point: p for p in pts}
    assert by["air_t_2"].station == by["air_rh_2"].station != by["air_t_1"].station
    assert by["vwc_3"].station == by["sub_ec_3"].station == by["sub_t_3"].station
    assert by["sol_ec_1"].role == "supply" and by["sol_ec_2"].role == "drain"
    assert by["dp_1"].interface.protocol == "4-20 mA" and by["dp_1"].interface.scale_min == -50.0
    assert by["air_t_1"].unit == "degC" and by["co2_1"].unit == "ppm"
    assert sensor_points(counts) == pts  # stable


@pytest.mark.parametrize("kw", [{"air_t": 1, "air_rh": 1}, {"air_t": 5, "air_rh": 5}, {"vwc": 2}, {"air_rh": 3}])
def test_sensor_counts_outside_table_i_rejected(kw):
    with pytest.raises(ValidationError):
        SensorCounts(**kw)


def test_lai_piecewise_linear_and_cyclic():
    c = CropSpec(species="lettuce", cycle_days=35, lai_points=[(0, 0.1), (10, 0.5), (35, 3.0)])
    assert float(c.lai_at(5.0)) == pytest.approx(0.3)
    assert float(c.lai_at(22.5)) == pytest.approx(0.5 + 2.5 * 12.5 / 25)
    assert float(c.lai_at(35.0 + 5.0)) == pytest.approx(0.3)  # next cycle
    with pytest.raises(ValidationError, match="increasing"):
        CropSpec(species="x", cycle_days=35, lai_points=[(0, 0.1), (0, 0.5)])


def _stage(**kw):
    base = dict(name="s", duration_days=10, vpd_day_kpa=1.0, vpd_night_kpa=0.8, t_min_c=20, t_max_c=28,
                rh_min_pct=40, rh_max_pct=80, photoperiod_h=12, ppfd_umol_m2_s=500, co2_ppm=1000,
                ec_ms_cm=2.0, irrigation={"events_per_day": 4, "volume_l_m2": 0.4})
    base.update(kw)
    return Stage(**base)


def test_vpd_of_the_paper_example_point():
    # Tabulated saturation vapour pressure of water at 24 °C: 2.985 kPa (CRC Handbook / ASHRAE
    # Fundamentals ch. 1 Table 3) -> VPD at 55 % RH = 2.985 × 0.45 = 1.343 kPa.
    # Alduchov & Eskridge state a relative error below 0.384 % over -40..50 °C.
    assert Stage.vpd_for(t_c=24.0, rh_pct=55.0) == pytest.approx(2.985 * 0.45, rel=0.00384)
    # and at 25.5 °C (e_s 3.266 kPa tabulated) the RH with the same VPD is 100(1 - 1.343/3.266)
    rh = 100 * (1 - 2.985 * 0.45 / 3.266)
    assert Stage.vpd_for(t_c=25.5, rh_pct=rh) == pytest.approx(2.985 * 0.45, rel=0.00384)


def test_unreachable_vpd_rejected_with_range():
    with pytest.raises(ValidationError, match=r"not reachable.*expected within"):
        _stage(vpd_day_kpa=2.5, rh_min_pct=60)
    _stage()  # reachable


def test_rules_parse_and_guardrails():
    assert parse_condition("outdoor_t_c > 35 and hour >= 12") == [
        ("", "outdoor_t_c", ">", 35.0), ("and", "hour", ">=", 12.0)]
    Rule.model_validate({"if": "outdoor_t_c > 35", "then": {"light_scale": 0.8}})
    with pytest.raises(ValidationError, match="did you mean 'outdoor_t_c'"):
        Rule.model_validate({"if": "outdoor_temp_c > 35", "then": {"light_scale": 0.8}})
    with pytest.raises(ValidationError, match=r"t_offset_c expected within \[-2.0, 2.0\]; found 3"):
        Rule.model_validate({"if": "hour > 3", "then": {"t_offset_c": 3.0}})
    with pytest.raises(ValidationError, match="prohibited"):
        Rule.model_validate({"if": "hour > 3", "then": {"photoperiod_h": 10.0}})
    with pytest.raises(ValidationError, match="expected a condition"):
        Rule.model_validate({"if": "hour >", "then": {"light_scale": 1.0}})


def _periods(*items):
    return [dict(name=n, price_usd_kwh=p, start_hour=a, end_hour=b, days=d) for n, p, a, b, d in items]


def test_tariff_covers_every_hour_once_brute_force():
    t = Tariff(periods=_periods(("peak", 0.3, 13, 19, "weekday"), ("am", 0.1, 0, 13, "weekday"),
                                ("pm", 0.1, 19, 24, "weekday"), ("we", 0.08, 0, 24, "weekend")))
    for month in range(1, 13):
        for hour in range(24):
            assert t.price_usd_kwh(hour=hour, weekday=True, month=month) == (0.3 if 13 <= hour < 19 else 0.1)
            assert t.price_usd_kwh(hour=hour, weekday=False, month=month) == 0.08
    with pytest.raises(ValidationError, match="found 0"):
        Tariff(periods=_periods(("am", 0.1, 0, 13, "all")))
    with pytest.raises(ValidationError, match="found 2"):
        Tariff(periods=_periods(("a", 0.1, 0, 24, "all"), ("b", 0.2, 5, 6, "weekday")))


def test_tariff_month_restriction():
    t = Tariff(periods=[dict(name="summer", price_usd_kwh=0.2, start_hour=0, end_hour=24, months=[6, 7, 8]),
                        dict(name="rest", price_usd_kwh=0.1, start_hour=0, end_hour=24,
                             months=[1, 2, 3, 4, 5, 9, 10, 11, 12])])
    assert t.price_usd_kwh(hour=3, weekday=True, month=7) == 0.2
    assert t.price_usd_kwh(hour=3, weekday=False, month=12) == 0.1
    assert math.isclose(np.mean([t.price_usd_kwh(hour=0, weekday=True, month=m) for m in range(1, 13)]), 0.125)


@settings(max_examples=200, deadline=None)
@given(
    t_lo=st.floats(5, 35), dt=st.floats(0.5, 10), rh_lo=st.floats(10, 90), drh=st.floats(1, 10),
    vpd=st.floats(0.2, 3.0),
)
def test_vpd_feasibility_equals_analytic_interval(t_lo, dt, rh_lo, drh, vpd):
    """VPD rises with T and falls with RH, so over a T×RH box it spans exactly
    [VPD(t_min, rh_max), VPD(t_max, rh_min)]; a stage is valid iff its targets lie there."""
    t_hi, rh_hi = min(t_lo + dt, 40.0), min(rh_lo + drh, 100.0)
    lo = Stage.vpd_for(t_c=t_lo, rh_pct=rh_hi)
    hi = Stage.vpd_for(t_c=t_hi, rh_pct=rh_lo)
    margin = 0.002 * (hi - lo) + 1e-6  # the validator samples T on a 401-point grid
    kw = dict(t_min_c=t_lo, t_max_c=t_hi, rh_min_pct=rh_lo, rh_max_pct=rh_hi, vpd_day_kpa=vpd,
              vpd_night_kpa=vpd)
    if lo + margin < vpd < hi - margin:
        _stage(**kw)
    elif vpd < lo - 1e-9 or vpd > hi + 1e-9:
        with pytest.raises(ValidationError, match="not reachable"):
            _stage(**kw)
