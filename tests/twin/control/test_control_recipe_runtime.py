"""Recipe runtime: rule parser, rule combination, stage schedule, day/night, irrigation."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from twin.control.recipe_runtime import (
    CompiledRule,
    RecipeRuntime,
    combine_actions,
    compile_condition,
    nominal_setpoints,
)
from twin.errors import SpecError
from twin.spec import Rule, load_facility

DATA = Path(__file__).resolve().parents[3] / "datasets" / "facilities"


@pytest.fixture(scope="module")
def florida():
    return load_facility(DATA / "florida-subtropical.toml")


@pytest.fixture(scope="module")
def nevada():
    return load_facility(DATA / "nevada-desert-40k.toml")


def _env(**kw):
    base = {k: np.array([0.0]) for k in ("outdoor_t_c", "price_usd_kwh", "rh_pct", "hour")}
    base.update({k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in kw.items()})
    return base


def test_comparisons_and_precedence():
    # "and" binds tighter than "or": a or (b and c)
    e = compile_condition("outdoor_t_c > 35 or price_usd_kwh > 0.2 and rh_pct < 50")
    t = np.array([36.0, 20.0, 20.0, 20.0])
    p = np.array([0.0, 0.3, 0.3, 0.1])
    rh = np.array([90.0, 40.0, 60.0, 40.0])
    got = e.evaluate({"outdoor_t_c": t, "price_usd_kwh": p, "rh_pct": rh})
    expect = (t > 35) | ((p > 0.2) & (rh < 50))
    assert got.tolist() == expect.tolist() == [True, True, False, False]
    # parentheses override it
    e2 = compile_condition("(outdoor_t_c > 35 or price_usd_kwh > 0.2) and rh_pct < 50")
    assert e2.evaluate({"outdoor_t_c": t, "price_usd_kwh": p, "rh_pct": rh}).tolist() == [
        False, True, False, False]
    assert e.names == frozenset({"outdoor_t_c", "price_usd_kwh", "rh_pct"})


@pytest.mark.parametrize(("text", "value", "expect"), [
    ("hour >= 13", 13.0, True), ("hour >= 13", 12.99, False), ("hour <= 13", 13.0, True),
    ("hour < 13", 13.0, False), ("hour == 13", 13.0, True), ("hour != 13", 13.0, False),
    ("13 > hour", 12.0, True), ("not hour > 12", 12.5, False), ("hour > -1.5e1", -14.0, True),
])
def test_every_operator(text, value, expect):
    assert bool(compile_condition(text).evaluate({"hour": value})) is expect


@pytest.mark.parametrize("bad", [
    "__import__('os').system('true') > 0",  # not a whitelisted name, and no calls exist
    "outdoor_temp > 35",                     # unknown variable
    "outdoor_t_c >",                         # missing operand
    "outdoor_t_c > 35 and",                  # dangling joiner
    "(outdoor_t_c > 35",                     # unbalanced
    "outdoor_t_c > 35)",                     # trailing input
    "outdoor_t_c + 1 > 35",                  # arithmetic is not in the grammar
    "",
])
def test_bad_conditions_raise(bad):
    with pytest.raises(SpecError):
        compile_condition(bad)


def test_rules_fire_as_written_and_combine():
    r1 = CompiledRule.from_rule(Rule.model_validate({"if": "outdoor_t_c > 35",
                                                     "then": {"light_scale": 0.8}}))
    r2 = CompiledRule.from_rule(Rule.model_validate(
        {"if": "price_usd_kwh > 0.25", "then": {"light_scale": 0.9},
         "else": {"light_scale": 1.0}}))
    r3 = CompiledRule.from_rule(Rule.model_validate(
        {"if": "outdoor_t_c > 30", "then": {"t_offset_c": 1.5, "co2_setpoint_ppm": 900}}))
    r4 = CompiledRule.from_rule(Rule.model_validate(
        {"if": "outdoor_t_c > 30", "then": {"t_offset_c": 1.5, "co2_setpoint_ppm": 700}}))
    v = {"outdoor_t_c": np.array([36.0, 36.0, 20.0, 32.0]),
         "price_usd_kwh": np.array([0.3, 0.1, 0.3, 0.1])}
    out = combine_actions([r1, r2, r3, r4], v, n=4)
    # scales multiply: 0.8*0.9, 0.8*1.0, 1.0*0.9, 1.0*1.0
    assert out["light_scale"] == pytest.approx([0.72, 0.8, 0.9, 1.0])
    # offsets add and are clipped to the +-2 K guardrail; set-points: last rule wins
    assert out["t_offset_c"] == pytest.approx([2.0, 2.0, 0.0, 2.0])
    assert out["co2_setpoint_ppm"][[0, 1, 3]] == pytest.approx([700, 700, 700])
    assert np.isnan(out["co2_setpoint_ppm"][2])


def _obs(t: datetime, n: int, tz: str, **kw):
    lt = t.astimezone(ZoneInfo(tz))
    obs = {"time_s": t.timestamp(), "local_hour": lt.hour + lt.minute / 60.0,
           "t_out_c": 25.0, "rh_out_pct": 50.0, "ghi_w_m2": 0.0, "price_usd_kwh": 0.08,
           "t_air_c": np.full(n, 22.0), "rh_pct": np.full(n, 60.0),
           "vpd_air_kpa": np.full(n, 1.0), "co2_ppm": np.full(n, 800.0),
           "ppfd_umol_m2_s": np.zeros(n), "vwc_m3_m3": np.full(n, 0.6)}
    obs.update(kw)
    return obs


def test_day_night_and_stage_follow_the_recipe(nevada):
    rt = RecipeRuntime(nevada, lights_on_local_h=19.0)
    tz = nevada.location.time_zone
    start = datetime(2025, 7, 1, 7, 0, tzinfo=timezone.utc)  # 00:00 local (PDT, UTC-7)
    n = rt.n_zones
    rt.reset(start_s=start.timestamp())
    zones = [nevada.zone(z) for z in rt.zone_ids]
    for hours in (0.5, 6.0, 12.5, 18.0, 20.0, 23.5, 24.0 * 20 + 3.0, 24.0 * 45 + 10.0):
        t = datetime.fromtimestamp(start.timestamp() + hours * 3600.0, tz=timezone.utc)
        tg = rt.targets(_obs(t, n, tz))
        local_h = (hours % 24.0)
        for i, z in enumerate(zones):
            rec = nevada.recipes[z.recipe]
            day = (z.crop.day_at_start + hours / 24.0) % rec.cycle_days
            st = rec.stage_at(day)  # the spec's own stage lookup as the reference
            assert rec.stages[tg.stage[i]].name == st.name
            is_day = ((local_h - 19.0) % 24.0) < st.photoperiod_h
            assert bool(tg.is_day[i]) is is_day, (z.id, hours)
            vpd = st.vpd_day_kpa if is_day else st.vpd_night_kpa
            assert tg.vpd_kpa[i] == pytest.approx(vpd)
            assert tg.t_min_c[i] == pytest.approx(st.t_min_c)
            assert bool(tg.light_frac[i] > 0) is is_day
            assert bool(np.isnan(tg.co2_ppm[i])) is (not is_day)


def test_flower_rule_offsets_the_bounds_only_when_hot_and_on_peak(nevada):
    # cannabis-flower: if outdoor_t_c > 38 and price_usd_kwh > 0.2 then t_offset 1, rh_offset -2
    rt = RecipeRuntime(nevada)
    tz = nevada.location.time_zone
    t = datetime(2025, 7, 1, 22, 0, tzinfo=timezone.utc)
    n = rt.n_zones
    flower = np.array([nevada.zone(z).recipe == "cannabis-flower" for z in rt.zone_ids])
    base = rt.targets(_obs(t, n, tz, t_out_c=30.0, price_usd_kwh=0.28))
    rt2 = RecipeRuntime(nevada)
    hot = rt2.targets(_obs(t, n, tz, t_out_c=40.0, price_usd_kwh=0.28))
    assert np.allclose(hot.t_min_c[flower] - base.t_min_c[flower], 1.0)
    assert np.allclose(hot.rh_max_pct[flower] - base.rh_max_pct[flower], -2.0)
    assert np.allclose(hot.t_min_c[~flower], base.t_min_c[~flower])
    rt3 = RecipeRuntime(nevada)
    cheap = rt3.targets(_obs(t, n, tz, t_out_c=40.0, price_usd_kwh=0.075))
    assert np.allclose(cheap.t_min_c, base.t_min_c)


def test_lettuce_light_rule_scales_the_light(florida):
    rt = RecipeRuntime(florida, lights_on_local_h=19.0)
    tz = florida.location.time_zone
    t = datetime(2025, 7, 2, 2, 0, tzinfo=timezone.utc)  # 22:00 local: lights on
    n = rt.n_zones
    ref = rt.targets(_obs(t, n, tz, t_out_c=25.0, price_usd_kwh=0.08))
    rt2 = RecipeRuntime(florida, lights_on_local_h=19.0)
    hot = rt2.targets(_obs(t, n, tz, t_out_c=36.0, price_usd_kwh=0.3))
    on = ref.light_frac > 0
    assert on.any()
    # ppfd fraction x 0.8 (outdoor > 35) x 0.9 (price > 0.25)
    assert hot.light_frac[on] == pytest.approx(ref.light_frac[on] * 0.72)


def test_irrigation_volume_over_a_day(nevada):
    period = 60.0
    rt = RecipeRuntime(nevada, control_period_s=period)
    tz = nevada.location.time_zone
    start = datetime(2025, 7, 1, 7, 0, tzinfo=timezone.utc)
    n = rt.n_zones
    rt.reset(start_s=start.timestamp())
    open_s = np.zeros(n)
    for k in range(1440):
        t = datetime.fromtimestamp(start.timestamp() + k * period, tz=timezone.utc)
        open_s += rt.targets(_obs(t, n, tz)).irrigation_frac * period
    for i, zid in enumerate(rt.zone_ids):
        z = nevada.zone(zid)
        rec = nevada.recipes[z.recipe]
        st = rec.stage_at(z.crop.day_at_start + 0.5)
        sch = st.irrigation
        canopy = z.floor_area_m2 * z.crop.planted_fraction * z.geometry.tiers
        flow_l_s = sum(e.count * e.valves * e.flow_l_min_per_valve / 60.0
                       for e in z.equipment if e.type == "irrigation")
        expect = sch.events_per_day * sch.volume_l_m2 * canopy / flow_l_s
        assert open_s[i] == pytest.approx(expect, rel=1e-6), zid


def test_nominal_setpoints_meet_the_vpd(nevada):
    rt = RecipeRuntime(nevada)
    tg = rt.targets(_obs(datetime(2025, 7, 2, 4, tzinfo=timezone.utc), rt.n_zones,
                         nevada.location.time_zone))
    t_sp, rh_sp = nominal_setpoints(tg)
    es = 0.61094 * np.exp(17.625 * t_sp / (t_sp + 243.04))
    vpd = es * (1 - rh_sp / 100)
    inside = (rh_sp > tg.rh_min_pct) & (rh_sp < tg.rh_max_pct)
    assert inside.any()
    assert vpd[inside] == pytest.approx(tg.vpd_kpa[inside], abs=1e-9)
    assert np.all((t_sp >= tg.t_min_c) & (t_sp <= tg.t_max_c))


def test_zone_without_recipe_raises(florida):
    fac = florida.model_copy(update={"zones": [florida.zones[0].model_copy(
        update={"recipe": None, "crop": None})]})
    with pytest.raises(SpecError):
        RecipeRuntime(fac)
