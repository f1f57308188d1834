"""fleet.benchmark and fleet.priors against hand-computed values and independent closed forms."""

from __future__ import annotations

import math
from datetime import datetime, timezone

import numpy as np
import pytest
from scipy import stats

from fleet import benchmark as fb
from fleet import priors as fp
from twin.psychro import saturation_vapour_pressure_kpa
from twin.spec.facility import Tariff
from twin.spec.fleet import load_fleet

JUNE_1 = int(datetime(2025, 6, 1, tzinfo=timezone.utc).timestamp())


# ------------------------------------------------------------------------------ degree days


def test_degree_days_of_a_hand_example():
    t = [10.0, 20.0, 18.3, 25.0, float("nan")]
    assert fb.degree_days(t, base_c=18.3, kind="heating") == pytest.approx(8.3)
    assert fb.degree_days(t, base_c=18.3, kind="cooling") == pytest.approx(1.7 + 6.7)
    with pytest.raises(ValueError, match="'heating' or 'cooling'"):
        fb.degree_days(t, base_c=18.3, kind="warm")


@pytest.mark.parametrize(("mean", "amp", "base"), [(12.0, 10.0, 18.3), (25.0, 8.0, 18.3), (18.3, 5.0, 18.3)])
def test_degree_days_of_a_sinusoid_equal_the_closed_form(mean, amp, base):
    # T(d) = m + A sin(2π d / P): HDD over a period = A P/(2π) [c (π + 2 asin c) + 2 sqrt(1 - c²)],
    # c = (b - m)/A (integral of max(0, c - sin θ)); CDD the same with c -> -c
    p = 3600
    d = np.arange(p) + 0.5
    t = mean + amp * np.sin(2 * np.pi * d / p)

    def closed(c):
        return amp * p / (2 * np.pi) * (c * (np.pi + 2 * np.arcsin(c)) + 2 * np.sqrt(1 - c * c))

    c = (base - mean) / amp
    assert fb.degree_days(t, base_c=base, kind="heating") == pytest.approx(closed(c), rel=1e-4)
    assert fb.degree_days(t, base_c=base, kind="cooling") == pytest.approx(closed(-c), rel=1e-4)


@pytest.mark.parametrize("t_month", [-5.0, 5.0, 15.0, 18.3, 22.0, 30.0])
def test_erbs_degree_days_identity_and_the_gaussian_closed_form(t_month):
    n, sig_yr, base = 30, 8.0, 18.3
    hdd = fb.erbs_monthly_degree_days(t_month, sigma_yr_c=sig_yr, n_days=n, base_c=base, kind="heating")
    cdd = fb.erbs_monthly_degree_days(t_month, sigma_yr_c=sig_yr, n_days=n, base_c=base, kind="cooling")
    # HDD - CDD = Σ (base - T_d) = N (base - T_m) for any distribution of the daily means
    assert hdd - cdd == pytest.approx(n * (base - t_month), abs=1e-9)
    assert hdd >= 0 and cdd >= 0
    # the correlation's kernel is a logistic CDF of scale σ_m √N / (2a); a normal of the same standard
    # deviation gives E[max(0, b - T)] = s φ(z) + (b - m) Φ(z): within 5 % of N s of each other
    sigma_m = 1.45 - 0.0290 * t_month + 0.0664 * sig_yr
    s = sigma_m * math.sqrt(n) * math.pi / (2 * fb.ERBS_A * math.sqrt(3))
    z = (base - t_month) / s
    gauss = n * (s * stats.norm.pdf(z) + (base - t_month) * stats.norm.cdf(z))
    assert abs(hdd - gauss) <= 0.05 * n * s


def test_normal_degree_days_split_months_by_their_share_of_the_window():
    tm = np.array([5, 7, 10, 14, 18, 23, 26, 25, 21, 15, 9, 6], float)
    sig = float(np.std(tm))
    june = fb.erbs_monthly_degree_days(23.0, sigma_yr_c=sig, n_days=30, base_c=18.3, kind="cooling")
    july = fb.erbs_monthly_degree_days(26.0, sigma_yr_c=sig, n_days=31, base_c=18.3, kind="cooling")
    whole = fb.normal_degree_days(tm, start_s=JUNE_1, end_s=JUNE_1 + 30 * 86_400)
    assert whole["cdd"] == pytest.approx(june) and whole["days"] == 30
    half = fb.normal_degree_days(tm, start_s=JUNE_1 + 15 * 86_400, end_s=JUNE_1 + 45 * 86_400)
    assert half["cdd"] == pytest.approx(june / 2 + july * 15 / 31)
    with pytest.raises(ValueError, match="12 monthly values"):
        fb.normal_degree_days(tm[:11], start_s=JUNE_1, end_s=JUNE_1 + 86_400)


# ------------------------------------------------------------------------------ VPD KPIs


def test_vpd_error_and_sigma_by_hand():
    es = float(saturation_vapour_pressure_kpa(24.0))
    rh = np.array([50.0, 60.0, np.nan, 101.0])
    err = fb.vpd_error([24.0] * 4, rh, [1.0] * 4)
    assert err[0] == pytest.approx(es * 0.5 - 1.0) and err[1] == pytest.approx(es * 0.4 - 1.0)
    assert np.isnan(err[2]) and np.isnan(err[3])  # missing and out of the psychrometric domain
    # ±0.05 alternating: σ = 0.05, every minute in band, no excursion
    z = fb.ZoneSeries(zone="z", floor_area_m2=10.0, start_s=JUNE_1, air_t_c=np.full(120, 24.0),
                      rh_pct=100 * (1 - (1.0 + 0.05 * np.where(np.arange(120) % 2, -1, 1)) / es),
                      vpd_target_kpa=np.full(120, 1.0))
    k = fb.zone_kpis(z)
    assert k["vpd_sigma_kpa"] == pytest.approx(0.05, abs=1e-9) and k["vpd_in_band"] == 1.0
    assert k["excursions"] == 0 and k["recovery_min"] is None


def test_recovery_times_by_hand():
    i, o = 0.0, 0.3
    # 6 out, 20 in: recovers at once -> 6 min
    assert fb.recovery_times([i] * 3 + [o] * 6 + [i] * 20) == ([6], 0)
    # a 3-minute blip is not an excursion
    assert fb.recovery_times([o] * 3 + [i] * 20) == ([], 0)
    # 5 out, 10 in (too short a hold), 2 out, then 20 in: recovered at minute 17 from the start
    assert fb.recovery_times([o] * 5 + [i] * 10 + [o] * 2 + [i] * 20) == ([17], 0)
    # a missing minute breaks the hold: 6 out, 10 in, NaN, 15 in -> 6 + 10 + 1 = 17
    assert fb.recovery_times([o] * 6 + [i] * 10 + [math.nan] + [i] * 15) == ([17], 0)
    # not recovered before the end: censored
    assert fb.recovery_times([o] * 6 + [i] * 10) == ([], 1)
    # negative errors count the same
    assert fb.recovery_times([-o] * 8 + [i] * 15) == ([8], 0)


# ----------------------------------------------------------------------- energy and cost


def test_zone_energy_split_by_the_ct_wiring_with_gaps_filled():
    n = 60
    p_cool = np.full(n, 1200.0)
    p_cool[10:20] = np.nan                       # filled with the observed mean, 1200 W
    z = fb.ZoneSeries(zone="z", floor_area_m2=20.0, start_s=JUNE_1, air_t_c=np.full(n, np.nan),
                      rh_pct=np.full(n, np.nan),
                      power_w={"power_1": np.full(n, 600.0), "power_2": p_cool, "power_3": np.full(n, 300.0)},
                      circuits={"power_1": {"lights": 1.0}, "power_2": {"cooling": 1.0},
                                "power_3": {"fans": 0.5, "pump": 0.5}},
                      flow_l_min=np.full(n, 3.0), price_usd_kwh=np.full(n, 0.2), water_usd_m3=2.0)
    k = fb.zone_kpis(z)
    assert k["hvac_kwh"] == pytest.approx(1.2 + 0.3)  # cooling + the shared fans/pump panel
    assert k["hvac_includes_shared_panel"] is True
    assert k["energy_kwh"] == pytest.approx(0.6 + 1.2 + 0.3)
    assert k["energy_by_class_kwh"] == pytest.approx({"lights": 0.6, "cooling": 1.2, "shared_panel": 0.3})
    assert k["water_l_m2"] == pytest.approx(180.0 / 20)
    assert k["energy_cost_usd"] == pytest.approx(2.1 * 0.2 + 0.180 * 2.0)
    # without the wiring HVAC is unknown, not zero
    z.circuits = {}
    assert fb.zone_kpis(z)["hvac_kwh"] is None


def test_hourly_grid_gives_the_minute_grids_sums_and_leaves_recovery_out():
    """The same zone on minutes and as hourly means: energy, cost, water, minutes and downtime are
    conserved by averaging (each a mean times its duration); recovery needs minutes."""
    rng = np.random.default_rng(4)
    n = 6 * 60
    p = 800.0 + 400.0 * rng.random(n)
    f = 2.0 + rng.random(n)
    price = np.repeat([0.1, 0.1, 0.3, 0.3, 0.1, 0.2], 60)  # constant within each hour
    err = np.where(np.arange(n) % 60 < 20, 0.3, 0.0)  # 20 out-of-band minutes an hour: excursions
    t = np.full(n, 24.0)
    rh = 100.0 * (1 - (1.0 + err) / saturation_vapour_pressure_kpa(24.0))  # VPD = 1.0 + err
    present = np.ones(n, bool)
    present[120:180] = False  # a whole hour without data
    for a in (p, f, t, rh):
        a[120:180] = np.nan

    def zone(step: int, k: int) -> fb.ZoneSeries:
        import warnings

        m = lambda a: np.nanmean(a.reshape(-1, k), axis=1) if k > 1 else a  # noqa: E731
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the hour without data: its mean is NaN
            return fb.ZoneSeries(zone="z", floor_area_m2=10.0, start_s=JUNE_1, air_t_c=m(t), rh_pct=m(rh),
                                 power_w={"power_1": m(p)}, circuits={"power_1": {"cooling": 1.0}},
                                 flow_l_min=m(f), present=present.reshape(-1, k).any(axis=1),
                                 vpd_target_kpa=np.full(n // k, 1.0), price_usd_kwh=price[::k], water_usd_m3=1.5,
                                 step_s=step)

    mk, hk = fb.zone_kpis(zone(60, 1)), fb.zone_kpis(zone(3600, 60))
    fill = np.where(np.isnan(p), np.nanmean(p), p)  # the minute grid's fill, by hand
    assert mk["energy_kwh"] == pytest.approx(fill.sum() * 60 / 3.6e6, rel=1e-12)
    assert hk["energy_kwh"] == pytest.approx(mk["energy_kwh"], rel=1e-12)
    assert hk["energy_cost_usd"] == pytest.approx(mk["energy_cost_usd"], rel=1e-12)
    assert hk["water_l"] == pytest.approx(mk["water_l"], rel=1e-12)
    assert hk["minutes"] == mk["minutes"] == n and hk["minutes_with_data"] == mk["minutes_with_data"] == n - 60
    assert hk["downtime"] == pytest.approx(mk["downtime"]) and hk["step_s"] == 3600
    assert hk["vpd_minutes"] == mk["vpd_minutes"] == n - 60
    # minutes: 5 hours of a 20-minute excursion each; hourly means sit at +0.1 kPa, in band
    assert mk["excursions"] == 5 and mk["vpd_in_band"] == pytest.approx(2 / 3)
    assert hk["vpd_in_band"] == 1.0 and hk["vpd_sigma_kpa"] == pytest.approx(0.0, abs=1e-3)
    assert hk["recovery_min"] is None and hk["excursions"] is None and hk["recovery_times_min"] == []
    site = fb.site_kpis(fb.SiteInfo("s", "indoor", "3B", "lettuce"), [hk])
    assert site["recovery_min"] is None and any(x.startswith("recovery_min: needs minute data") for x in site["notes"])
    assert site["energy_kwh_m2"] == pytest.approx(mk["energy_kwh"] / 10.0)


def test_tariff_prices_follow_local_time_of_use():
    tariff = Tariff(periods=[
        {"name": "peak", "price_usd_kwh": 0.3, "start_hour": 13, "end_hour": 19, "days": "weekday"},
        {"name": "off-am", "price_usd_kwh": 0.1, "start_hour": 0, "end_hour": 13, "days": "weekday"},
        {"name": "off-pm", "price_usd_kwh": 0.1, "start_hour": 19, "end_hour": 24, "days": "weekday"},
        {"name": "weekend", "price_usd_kwh": 0.05, "start_hour": 0, "end_hour": 24, "days": "weekend"}])
    # Monday 2 June 2025 00:00 UTC = Sunday 17:00 in Los Angeles (PDT, UTC-7)
    start = int(datetime(2025, 6, 2, tzinfo=timezone.utc).timestamp())
    p = fb.tariff_prices(tariff, start_s=start, n_minutes=24 * 60, time_zone="America/Los_Angeles")
    assert p[0] == 0.05 and p[7 * 60 - 1] == 0.05                 # Sunday until 24:00 local
    assert p[7 * 60] == 0.1                                       # Monday 00:00 local
    assert p[20 * 60] == 0.3 and p[20 * 60 - 1] == 0.1            # 13:00 local = 20:00 UTC
    assert p[(26 - 24) * 60] == 0.05 and np.sum(p == 0.3) == 4 * 60   # 13-17 local within this UTC day


def test_vpd_targets_follow_stage_and_light_period():
    fleet = load_fleet("datasets/fleets/demo-fleet.toml")
    rec = fleet.entry("demo-oh-vertical").facility.recipes["lettuce-butterhead"]  # seedling 10 d, then grow-out
    tz = "UTC"
    start = JUNE_1
    target, names = fb.vpd_targets(rec, day_at_start=9.5, cycle_start_s=start, start_s=start, n_minutes=1440,
                                   time_zone=tz, lights_on_local_h=19.0)
    seed, grow = rec.stages
    # 00:00-12:00 UTC = day 9.5-10 (seedling); lights on 19:00 for 18 h -> on 00:00-13:00
    assert names[0] == "seedling" and names[719] == "seedling" and names[720] == "grow-out"
    assert target[0] == seed.vpd_day_kpa
    # grow-out has 16 h of light from 19:00: on until 11:00, so 12:00-19:00 is night
    assert target[12 * 60] == grow.vpd_night_kpa and target[19 * 60] == grow.vpd_day_kpa


# ------------------------------------------------------------------------- peers, ranking


def _infos():
    return [fb.SiteInfo("a", "indoor", "3B", "lettuce"), fb.SiteInfo("b", "indoor", "3B", "lettuce"),
            fb.SiteInfo("c", "indoor", "3B", "lettuce"), fb.SiteInfo("d", "indoor", "3B", "lettuce"),
            fb.SiteInfo("e", "vertical_farm", "5A", "lettuce"), fb.SiteInfo("f", "greenhouse", "5A", "tomato")]


def test_peer_groups_fall_back_to_coarser_levels():
    g = fb.peer_groups(_infos())
    assert g["a"].level == "climate zone, facility type and crop" and g["a"].peers == ("b", "c", "d")
    assert g["e"].level == "facility type and crop" and g["e"].peers == ("a", "b", "c", "d")
    assert g["f"].level == "whole fleet" and g["f"].peers == ("a", "b", "c", "d", "e")
    assert fb.peer_groups([fb.SiteInfo("x", "indoor", "3B", None)])["x"].peers == ()


def test_ranking_names_the_kpi_the_peers_and_the_gap_of_the_site_behind():
    base = {"hvac_kwh_m2_per_1000dd": 300.0, "energy_cost_usd_m2": 10.0, "water_l_m2": 50.0, "vpd_sigma_kpa": 0.08,
            "vpd_in_band": 0.9, "recovery_min": 20.0, "alarms_per_zone_month": 1.0, "downtime": 0.01}
    k = {s: dict(base) for s in "abcdef"}
    k["b"]["hvac_kwh_m2_per_1000dd"] = 280.0
    k["c"]["hvac_kwh_m2_per_1000dd"] = 320.0
    k["d"]["hvac_kwh_m2_per_1000dd"] = 414.0     # 38 % above the median 300 of a, b, c
    k["d"]["vpd_in_band"] = 0.72                 # 20 % below 0.9
    k["a"]["vpd_sigma_kpa"] = 0.07               # a little better than its peers
    rows = {r["facility_id"]: r for r in fb.rank_sites(k, _infos())}
    d = rows["d"]
    assert d["behind_on"] == ["hvac_kwh_m2_per_1000dd", "vpd_in_band"]
    assert d["reasons"][0] == ("d: HVAC energy 414 kWh/m² per 1000 degree days is 38 % above its peer median 300 "
                               "(3 peers by climate zone, facility type and crop: a, b, c)")
    assert d["reasons"][1].startswith("d: VPD time in band 0.72 fraction is 20 % below its peer median 0.9")
    assert rows["d"]["rank"] == 6 and rows["a"]["rank"] == 1
    assert rows["b"]["reasons"] == [] and rows["b"]["score"] < 0.01
    # a zero peer median: the gap is infinite and said so
    k["d"]["alarms_per_zone_month"], k["a"]["alarms_per_zone_month"] = 3.0, 0.0
    k["b"]["alarms_per_zone_month"] = k["c"]["alarms_per_zone_month"] = 0.0
    d = {r["facility_id"]: r for r in fb.rank_sites(k, _infos())}["d"]
    (c,) = [c for c in d["comparisons"] if c["kpi"] == "alarms_per_zone_month"]
    assert c["gap"] is None and c["gap_infinite"] and d["behind_on"][0] == "alarms_per_zone_month"


def test_site_kpis_pool_zones_by_area_and_minutes():
    z1 = {"floor_area_m2": 100.0, "metered": True, "hvac_kwh": 50.0, "energy_kwh": 80.0, "hvac_includes_shared_panel": False,
          "energy_cost_usd": 8.0, "water_l": 1000.0, "vpd_minutes": 100, "vpd_sum": 10.0, "vpd_sq_sum": 2.0,
          "vpd_in_band_minutes": 90, "recovery_times_min": [10, 30], "excursions": 2, "recovery_censored": 0,
          "minutes": 1440, "minutes_with_data": 1440, "alarms": 1}
    z2 = dict(z1, floor_area_m2=300.0, hvac_kwh=150.0, vpd_sum=-10.0, vpd_in_band_minutes=50,
              recovery_times_min=[20], minutes_with_data=720, alarms=0)
    s = fb.site_kpis(fb.SiteInfo("s", "indoor", "3B", "lettuce", hdd=10.0, cdd=40.0), [z1, z2])
    assert s["hvac_kwh_m2"] == pytest.approx(200 / 400) and s["hvac_kwh_m2_per_1000dd"] == pytest.approx(0.5 / 50 * 1000)
    assert s["vpd_sigma_kpa"] == pytest.approx(math.sqrt(4.0 / 200 - 0.0)) and s["vpd_in_band"] == pytest.approx(0.7)
    assert s["recovery_min"] == 20.0 and s["downtime"] == pytest.approx(0.25)
    assert s["alarms_per_zone_month"] == pytest.approx(1 / (2 * 1 / 30)) and s["energy_per_gram"] is None


# ---------------------------------------------------------------------------------- priors


def test_loop_equipment_takes_the_largest_unit_and_pid_aggregation():
    fleet = load_fleet("datasets/fleets/demo-fleet.toml")
    z = fleet.entry("demo-nv-flower").facility.zones[0]
    assert fp.loop_equipment(z) == {"heat": "rtu-10ton-gas", "cool": "rtu-10ton-gas", "dehum": "dehu-500pt"}
    recs = [{"facility_id": f, "zone": "z", "loop": "cool", "equipment_model": "m", "kp": kp, "ti_s": 100.0,
             "td_s": 0.0, "tu_s": 60.0, "tuned": ok} for f, kp, ok in
            [("a", 0.1, True), ("b", 0.2, True), ("c", 0.4, True), ("d", 9.0, False)]]
    agg = fp.aggregate_pid(recs)["m"]["cool"]
    assert agg["kp"] == pytest.approx({"median": 0.2, "q25": 0.15, "q75": 0.3, "min": 0.1, "max": 0.4})
    assert agg["zones"] == 3 and agg["untuned_zones"] == 1 and agg["facilities"] == ["a", "b", "c"]
    none = fp.aggregate_pid([dict(recs[3])])["m"]["cool"]
    assert none["available"] is False and "fallback" in none["reason"]


def test_vpd_prior_selects_the_top_quartile_and_weights_by_time_in_band():
    def day(i, in_band, sigma, level, stage="veg", coverage=1.0):
        return {"facility_id": "f", "zone": f"z{i}", "date": "2025-06-01", "crop": "basil", "stage": stage,
                "coverage": coverage, "in_band": in_band, "sigma_kpa": sigma, "profile_kpa": [level] * 24,
                "target_kpa": [1.0] * 24}
    days = [day(1, 0.9, 0.05, 1.0), day(2, 0.9, 0.04, 1.2), day(3, 0.5, 0.2, 2.0), day(4, 0.95, 0.1, 0.8),
            day(5, 0.99, 0.01, 5.0, coverage=0.5), day(6, 0.99, 0.01, 5.0, stage="bloom"),
            day(7, 0.8, 0.1, 1.1), day(8, 0.7, 0.1, 1.1)]
    best, n = fp.select_best_days(days, crop="basil", stage="veg")
    # candidates: z1, z2, z3, z4, z7, z8 (z5 covers 50 %, z6 is another stage); top 25 % = 2
    assert n == 6 and [d["zone"] for d in best] == ["z4", "z2"]
    p = fp.vpd_prior(days, crop="basil", stage="veg")
    assert p["hour_of_day_vpd_kpa"][0] == pytest.approx((0.95 * 0.8 + 0.9 * 1.2) / (0.95 + 0.9))
    assert fp.vpd_prior(days, crop="kale", stage="veg")["available"] is False
    gone = fp.vpd_prior(days, crop="basil", stage="harvest")
    assert gone["available"] is False and "stages with data: ['bloom', 'veg']" in gone["reason"]
