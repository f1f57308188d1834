"""Robustness of the zone physics on every shipped facility under any admissible command sequence.

For each facility in ``datasets/facilities/`` (not the templates or recipes), three simulated
days at the 10 s step in hot and in cold weather, with all-zero, all-one, seeded random 5-min
commands and seeded random bang-bang (0/1) commands, must keep the state finite and inside the
physical bounds of ``docs/physics.md`` ("Operating envelopes and physical bounds"), and the heat,
water and CO2 budgets must close. Closed-form checks of the envelopes and a regression of the
NaN seen on the Illinois site (air above its boiling point) follow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.physics import (
    ZoneModel,
    ZoneParams,
    ZoneWeather,
    initial_state,
    simulate,
)
from twin.physics.workload import _actions, _weather
from twin.physics.facility import params_from_facility
from twin.spec import load_facility
from twin.spec.load import DATA_DIR

DT = 10.0
DAYS = 3
N = int(DAYS * 86400 / DT)
HOLD = 30  # a new command every 5 min
RHO_CP = 101325.0 / (8.314462618 / 0.028966 * 293.15) * 1006.0  # J/(m3 K), kernel reference state
FACILITIES = sorted(
    p for p in Path(DATA_DIR).glob("*.toml") if p.stem not in ("equipment-templates", "recipes")
)
BUDGET_TOL = 1e-9
T_MIN_C = -60.0  # coldest admissible outdoor temperature (weather check) [degC]
RH_MAX_PCT = 105.0  # transient supersaturation bound, docs/physics.md [%]
LEAF_EXCESS_K = 80.0  # |T_leaf - T_air| bound, docs/physics.md [K]
ENVELOPE_FLAGS = ("heat_limited_s", "cool_limited_s", "light_derated_s", "dehum_cutout_s")


def es_pa(t_c: np.ndarray) -> np.ndarray:
    """Magnus saturation vapour pressure [Pa], paper eq. 1 (written out independently)."""
    return 610.94 * np.exp(17.625 * t_c / (t_c + 243.04))


def weather(kind: str, fac: object, n: int, seed: int) -> ZoneWeather:
    """Hot (desert summer) or cold (continental winter) diurnal weather with gusty wind.

    Solar is the irradiance transmitted into each zone: GHI x glazing transmissivity x glazed
    share of the floor (0 for windowless rooms).
    """
    rng = np.random.default_rng(seed)
    day = 2.0 * np.pi * np.arange(n) * DT / 86400.0
    if kind == "hot":
        t_out = 37.0 + 8.0 * np.sin(day - 2.0)  # 29-45 degC
        rh = np.clip(25.0 - 15.0 * np.sin(day - 2.0), 5.0, 100.0)
        peak = 1000.0
    else:
        t_out = -22.0 + 8.0 * np.sin(day - 2.0)  # -30 .. -14 degC
        rh = np.clip(80.0 - 10.0 * np.sin(day - 2.0), 5.0, 100.0)
        peak = 350.0
    wind = np.clip(rng.gamma(2.0, 2.0, n), 0.0, 25.0)
    ghi = np.clip(peak * np.sin(day - np.pi / 2.0), 0.0, None)
    share = np.array([
        min(z.envelope.glazing_area_m2 / z.floor_area_m2, 1.0) * z.envelope.glazing_transmissivity
        for z in fac.zones
    ])
    return ZoneWeather(t_out, rh, wind, np.outer(ghi, share))


def action_sets(n_zones: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    n_ctrl = N // HOLD
    return {
        "zero": np.zeros((n_ctrl, n_zones, 10)),
        "one": np.ones((n_ctrl, n_zones, 10)),
        "random": rng.uniform(0.0, 1.0, (n_ctrl, n_zones, 10)),
        "bang": (rng.uniform(0.0, 1.0, (n_ctrl, n_zones, 10)) < 0.5).astype(float),
    }


def check_bounds(res: object, p: ZoneParams, w: ZoneWeather, label: str) -> None:
    """Assert the documented physical bounds on the recorded samples and the end state."""
    o = res.outputs
    for name, arr in o.items():
        assert np.all(np.isfinite(arr)), f"{label}: {name} not finite"
    assert np.all(np.isfinite(res.state_end)), f"{label}: end state not finite"
    ta, tm, tl = o["t_air_c"][0], o["t_mass_c"][0], o["t_leaf_c"][0]
    p_atm = np.asarray(p.p_atm_pa)
    t_lo = min(float(w.t_out_c.min()), float(np.min(p.t_ground_c)), float(np.min(p.t_adp_c)))
    # (1) air and mass temperatures stay below the boiling point at the zone pressure and above
    #     the coldest sink less a wet-bulb depression allowance of 30 K; the canopy stays within
    #     LEAF_EXCESS_K of the air (dry canopy: r_b R_n / (2 rho c_p) at <= 1000 W/m2)
    for name, t in (("t_air_c", ta), ("t_mass_c", tm)):
        assert np.all(es_pa(t) < p_atm), f"{label}: {name} reached boiling ({t.max():.1f} degC)"
        assert t.min() > max(t_lo - 30.0, T_MIN_C), f"{label}: {name} too cold ({t.min():.1f})"
    assert np.abs(tl - ta).max() <= LEAF_EXCESS_K, f"{label}: leaf {np.abs(tl - ta).max():.1f} K"
    assert np.all(res.flows["above_boiling_s"] == 0.0)
    # (2) humidity ratio >= 0 and RH <= RH_MAX_PCT: vapour above saturation condenses in the
    #     next step, so a step's sources and cooling can leave a transient excess
    assert o["w_kg_kg"].min() >= 0.0, f"{label}: negative humidity ratio"
    assert o["rh_pct"].max() <= RH_MAX_PCT, f"{label}: RH {o['rh_pct'].max():.2f} %"
    # (3) CO2 mole fraction inside (0, 1e6) ppm
    assert o["co2_ppm"].min() >= 0.0 and o["co2_ppm"].max() < 1e6, f"{label}: CO2 out of range"
    # (4) substrate water in [0, theta_fc], salt >= 0
    fc = np.asarray(p.theta_fc)
    has_sub = np.asarray(p.sub_volume_m3) > 0
    vwc = o["vwc_m3_m3"][0]
    assert vwc.min() >= 0.0 and np.all(vwc[:, has_sub] <= fc[has_sub] + 1e-12), f"{label}: vwc"
    assert res.state_end[..., 5].min() >= -1e-12, f"{label}: negative salt"
    # (5) energy meters never run backwards (water_use_l may: recovered condensate counts negative)
    for name in [k for k in o if k.startswith("e_")]:
        assert np.all(np.diff(o[name], axis=1) >= -1e-9), f"{label}: {name} decreased"


def check_budgets(res: object, label: str) -> None:
    for budget, key in ((res.heat_budget(), "j"), (res.water_budget(), "kg"),
                        (res.co2_budget(), "kg")):
        rel = np.abs(budget[f"residual_{key}"]) / np.maximum(budget[f"throughput_{key}"], 1e-300)
        assert rel.max() < BUDGET_TOL, f"{label}: {key} budget residual {rel.max():.2e}"


@pytest.mark.parametrize("path", FACILITIES, ids=[p.stem for p in FACILITIES])
def test_shipped_facility_stays_finite_bounded_and_conserves(path: Path) -> None:
    fac = load_facility(path)
    fp = params_from_facility(fac)
    p = fp.params
    for k, kind in enumerate(("hot", "cold")):
        w = weather(kind, fac, N, seed=11 + k)
        t0 = 24.0 if kind == "hot" else 18.0
        for name, act in action_sets(p.n_zones, seed=17 + k).items():
            s0 = initial_state(p, t_air_c=t0, rh_pct=70.0, co2_ppm=900.0)
            res = simulate(p, w, act, adjacency=fp.adjacency, state=s0, hold_steps=HOLD,
                           record_every=HOLD)
            label = f"{path.stem}/{kind}/{name}"
            check_bounds(res, p, w, label)
            check_budgets(res, label)
            flags = sum(float(res.flows[f].sum()) for f in ENVELOPE_FLAGS)
            if name == "zero":  # nothing commanded: no envelope flag may be raised
                assert flags == 0.0, label
            if (kind, name) == ("hot", "one"):  # the runaway case: held at an envelope
                assert flags > 0.0, label


def test_illinois_benchmark_actions_no_longer_go_nan() -> None:
    """Regression: the bench's seeded commands on the Illinois site went NaN after ~4,700 steps
    (air above its Magnus boiling point gave a negative saturation humidity ratio)."""
    fp = params_from_facility(load_facility(Path(DATA_DIR) / "illinois-continental-120k.toml"))
    p = fp.params
    n = 7200  # 20 h
    m = ZoneModel(p, adjacency=fp.adjacency, state=initial_state(p, t_air_c=22.0))
    out, st = m.advance(_actions(n, p.n_zones, 2), _weather(n, p.n_zones, 1), hold_steps=HOLD,
                        record_every=HOLD)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(st))
    assert np.all(es_pa(st[..., 0]) < p.p_atm_pa)
    # the runaway rooms were caught by the envelopes, not by a clamp on the state
    f = m.flows()
    assert f["light_derated_s"].max() > 0.0 or f["heat_limited_s"].max() > 0.0


# --- closed-form checks of each envelope on a single adiabatic zone ---------------------------
def bare(**kw: float) -> ZoneParams:
    base = dict(
        ua_envelope_w_k=0.0, ua_ground_w_k=0.0, ha_mass_w_k=0.0, ach_infiltration_per_h=0.0,
        heat_cap_w=0.0, cool_cap_w=0.0, dh_cap_kg_s=0.0, dh_power_w=0.0, hum_cap_kg_s=0.0,
        hum_power_w=0.0, co2_cap_kg_s=0.0, light_power_w=0.0, lai=0.0, crop_area_m2=0.0,
        sub_volume_m3=0.0, fan_flow_m3_s=0.0, irr_flow_m3_s=0.0, volume_m3=1000.0,
    )
    base.update(kw)
    return ZoneParams(1, **base)


def const_weather(n: int, t_out: float = 10.0) -> ZoneWeather:
    return ZoneWeather.constant(n_steps=n, n_zones=1, t_out_c=t_out, rh_out_pct=50.0)


def one_action(ch: int, n_steps: int) -> np.ndarray:
    a = np.zeros((1, 1, 10))
    a[0, 0, ch] = 1.0
    return a


def test_heating_supply_limit_is_a_geometric_approach_to_t_supply() -> None:
    """Explicit delivery G (T_sup - T) with G = cap/rise: T_sup - T_n = (1 - G dt/C)^n (T_sup - T_0)
    once the limit binds; below it the room warms at cap/C exactly."""
    vol, cap, rise, tsup = 1000.0, 50_000.0, 12.0, 55.0
    p = bare(volume_m3=vol, heat_cap_w=cap, heat_supply_rise_k=rise, heat_supply_max_c=tsup,
             heat_kind=2.0, heat_cap_slope_per_k=0.0)
    c_air = RHO_CP * vol
    n = 2000
    res = simulate(p, const_weather(n), one_action(0, n), state=initial_state(p, t_air_c=20.0))
    t = res["t_air_c"][0, :, 0]
    # reference sequence by brute force, independently of the kernel
    ref = np.empty(n)
    x = 20.0
    for i in range(n):
        x = x + DT / c_air * min(cap, cap / rise * max(tsup - x, 0.0))
        ref[i] = x
    np.testing.assert_allclose(t, ref, rtol=1e-11, atol=1e-9)
    assert t.max() <= tsup
    assert tsup - t[-1] < 1e-3
    lim = res.flows["heat_limited_s"][0, 0]
    # binds from the first step whose start temperature exceeds tsup - rise
    first = int(np.argmax(np.concatenate([[20.0], t[:-1]]) > tsup - rise))
    assert lim == pytest.approx((n - first) * DT)


def test_coil_cannot_cool_air_below_its_apparatus_dew_point() -> None:
    """Dry air, full cooling: sensible <= cap/span (T - T_ADP) -> T falls geometrically to T_ADP."""
    vol, cap, span, tadp = 1000.0, 60_000.0, 15.0, 8.0
    p = bare(volume_m3=vol, cool_cap_w=cap, cool_coil_span_k=span, t_adp_c=tadp,
             cool_cap_slope_per_k=0.0, cool_shr=0.7)
    c_air = RHO_CP * vol
    n = 3000
    s0 = initial_state(p, t_air_c=30.0, rh_pct=5.0)  # dew point far below T_ADP: dry coil
    res = simulate(p, const_weather(n, t_out=35.0), one_action(1, n), state=s0)
    t = res["t_air_c"][0, :, 0]
    ref = np.empty(n)
    x = 30.0
    for i in range(n):
        x = x - DT / c_air * min(cap, cap / span * max(x - tadp, 0.0))
        ref[i] = x
    np.testing.assert_allclose(t, ref, rtol=1e-11, atol=1e-9)
    assert t.min() >= tadp
    assert t[-1] - tadp < 1e-3
    assert res.flows["q_cooling_latent_j"][0, 0] == 0.0
    # electric energy follows the delivered (limited) heat, not the command
    assert res.flows["q_cooling_total_j"][0, 0] == pytest.approx(c_air * (30.0 - t[-1]), rel=1e-9)


def test_led_foldback_steady_state_balances_envelope_loss() -> None:
    """Lights at full in a room with UA only: P (1 - (T - T_max)/10 K) = UA (T - T_out)."""
    vol, pw, ua, tmax, tout = 500.0, 40_000.0, 400.0, 40.0, 20.0
    p = bare(volume_m3=vol, light_power_w=pw, light_t_max_c=tmax, ua_envelope_w_k=ua)
    n = 20_000
    res = simulate(p, const_weather(n, t_out=tout), one_action(5, n),
                   state=initial_state(p, t_air_c=20.0), record_every=n)
    t_star = (pw * (1.0 + tmax / 10.0) + ua * tout) / (pw / 10.0 + ua)
    assert res["t_air_c"][0, -1, 0] == pytest.approx(t_star, abs=1e-6)
    assert tmax < t_star < tmax + 10.0
    # without foldback the same room would settle at T_out + P/UA = 120 degC
    assert res.flows["light_derated_s"][0, 0] > 0.0


def test_dehumidifier_cuts_out_above_its_room_limit() -> None:
    """Above dh_t_max_c + 5 K the dehumidifier draws no power and removes no water."""
    p = bare(dh_cap_kg_s=0.01, dh_power_w=5000.0, dh_t_max_c=35.0)
    n = 360
    hot = simulate(p, const_weather(n, t_out=45.0), one_action(2, n),
                   state=initial_state(p, t_air_c=45.0, t_mass_c=45.0, rh_pct=60.0))
    assert hot.flows["el_dehum_j"][0, 0] == 0.0 and hot.flows["m_dehum_kg"][0, 0] == 0.0
    assert hot.flows["dehum_cutout_s"][0, 0] == pytest.approx(n * DT)
    half = simulate(p, const_weather(1, t_out=37.5), one_action(2, 1),
                    state=initial_state(p, t_air_c=37.5, rh_pct=60.0))
    assert half.flows["el_dehum_j"][0, 0] == pytest.approx(0.5 * 5000.0 * DT, rel=1e-12)


def test_air_above_boiling_point_stays_finite_and_is_flagged() -> None:
    """A zone starting above its (Magnus) boiling point cools through it without NaN."""
    p = bare(ua_envelope_w_k=200.0, volume_m3=200.0)
    # Magnus boiling point at 101325 Pa: e_s(T) = p  ->  T = 243.04 L / (17.625 - L)
    lnr = np.log(101325.0 / 610.94)
    t_boil = 243.04 * lnr / (17.625 - lnr)
    n = 600
    s0 = initial_state(p, t_air_c=20.0)  # then set outside twin.psychro's validity range
    s0[..., [0, 1, 6]] = t_boil + 5.0
    s0[..., 2] = 0.2  # humid: condenses once the air is below its boiling point [kg/kg]
    res = simulate(p, const_weather(n, t_out=20.0), np.zeros((1, 1, 10)), state=s0)
    assert np.all(np.isfinite(res.state_end))
    t = res["t_air_c"][0, :, 0]
    assert t[0] > t_boil and t[-1] < t_boil
    # flagged exactly for the steps that started above the boiling point
    starts = np.concatenate([[t_boil + 5.0], t[:-1]])
    assert res.flows["above_boiling_s"][0, 0] == pytest.approx(np.sum(starts > t_boil) * DT)
    assert res.flows["m_surface_condensate_kg"][0, 0] > 0.0  # condensed after cooling through
    assert res["w_kg_kg"][0, -1, 0] <= 0.621945 * es_pa(t[-1]) / (101325.0 - es_pa(t[-1])) * 1.05
    check_budgets(res, "boiling")


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), hot=st.booleans(),
       levels=st.lists(st.sampled_from([0.0, 0.05, 0.5, 0.95, 1.0]), min_size=10, max_size=10))
def test_any_held_command_keeps_small_farm_bounded(seed: int, hot: bool,
                                                   levels: list[float]) -> None:
    """Hypothesis: any constant command vector (mixing extremes), 3 days, hot or cold weather."""
    fac = load_facility(Path(DATA_DIR) / "small-indoor-farm.toml")
    fp = params_from_facility(fac)
    p = fp.params
    w = weather("hot" if hot else "cold", fac, N, seed=seed % 1000)
    act = np.broadcast_to(np.array(levels), (1, p.n_zones, 10)).copy()
    res = simulate(p, w, act, adjacency=fp.adjacency, state=initial_state(p, t_air_c=21.0),
                   record_every=HOLD)
    check_bounds(res, p, w, f"hypothesis {levels}")
    check_budgets(res, "hypothesis")
