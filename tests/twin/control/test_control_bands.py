"""A controller's band inside the recipe bounds (twin.control.bands), for the baseline and the
cascade: the setpoint box and switch points by hand, the nearest-VPD corner against a brute-force
grid, the night target near the RH maximum that the controllers used to regulate above the bound,
and a short closed-loop run held against the bounds."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from twin.control.bands import nearest_vpd_in_box, recipe_band_notes, zone_bands
from twin.control.policies import BaselinePolicy, CascadePolicy
from twin.control.relay import tune_loops
from twin.errors import SpecError
from twin.spec import load_facility

DATA = Path(__file__).resolve().parents[3] / "datasets" / "facilities"


def _vpd(t_c, rh_pct):
    """VPD [kPa] from the Magnus form of Alduchov & Eskridge (1996), written out here."""
    es = 0.61094 * np.exp(17.625 * np.asarray(t_c) / (np.asarray(t_c) + 243.04))
    return es * (1.0 - np.asarray(rh_pct) / 100.0)


@pytest.fixture(scope="module")
def nevada():
    return load_facility(DATA / "nevada-desert-40k.toml")


@pytest.fixture(scope="module")
def nevada_gains(nevada):
    return tune_loops(nevada, control_period_s=120.0)


def test_zone_bands_by_hand():
    # flower-early: T 21-28 degC, RH 45-65 %; deadbands 1.5 K / 3 %RH, on/off swing 1 K / 2 %RH
    lo_hi = (np.array([21.0]), np.array([28.0]), np.array([45.0]), np.array([65.0]))
    kw = {"db_t_k": 1.5, "db_rh_pct": 3.0, "swing_t_k": 1.0, "swing_rh_pct": 2.0}
    b = zone_bands(*lo_hi, symmetric=True, **kw)  # baseline: bounds less deadband + swing
    assert (b.t_lo[0], b.t_hi[0], b.rh_lo[0], b.rh_hi[0]) == (23.5, 25.5, 50.0, 60.0)
    assert (b.sw_t_lo[0], b.sw_t_hi[0], b.sw_rh_lo[0], b.sw_rh_hi[0]) == (22.0, 27.0, 47.0, 63.0)
    assert (b.db_t_k[0], b.db_rh_pct[0]) == (1.5, 3.0)
    c = zone_bands(*lo_hi, symmetric=False, **kw)  # cascade: less max(deadband, swing)
    assert (c.t_lo[0], c.t_hi[0], c.rh_lo[0], c.rh_hi[0]) == (22.5, 26.5, 48.0, 62.0)
    # its waiting loop only triggers the mode change: clipped into the bounds themselves
    assert (c.sw_t_lo[0], c.sw_t_hi[0], c.sw_rh_lo[0], c.sw_rh_hi[0]) == (21.0, 28.0, 45.0, 65.0)
    # the clone rooting stage spans 5 K: a ±2.5 K baseline band narrows to 5/2 - 1 = 1.5 K, its
    # setpoint box shrinks to the middle
    n = zone_bands(np.array([22.0]), np.array([27.0]), np.array([70.0]), np.array([90.0]),
                   db_t_k=2.5, db_rh_pct=5.0, swing_t_k=1.0, swing_rh_pct=2.0, symmetric=True)
    assert n.db_t_k[0] == 1.5 and n.t_lo[0] == n.t_hi[0] == 24.5
    assert n.db_rh_pct[0] == 5.0 and (n.rh_lo[0], n.rh_hi[0]) == (77.0, 83.0)


def test_nearest_vpd_corner_against_a_grid():
    box = (22.5, 26.5, 48.0, 62.0)
    tt, rr = np.meshgrid(np.linspace(box[0], box[1], 81), np.linspace(box[2], box[3], 141))
    for target in (0.7, 1.0, 2.0, 2.4):
        t, rh = nearest_vpd_in_box(np.array([target]), *(np.array([x]) for x in box))
        best = np.min(np.abs(_vpd(tt, rr) - target))
        assert abs(_vpd(t[0], rh[0]) - target) <= best + 1e-12, target
    # below the box's VPD range: the cold, humid corner; above it: the warm, dry one
    assert nearest_vpd_in_box(np.array([1.0]), *(np.array([x]) for x in box)) == (22.5, 62.0)
    assert nearest_vpd_in_box(np.array([2.4]), *(np.array([x]) for x in box)) == (26.5, 48.0)


def _night_obs(fac):
    """An observation with the flower rooms dark: 12:00 in Nevada (PDT) with the lights on at
    19:00 for 12 h."""
    from twin.sim import FacilityEnv

    env = FacilityEnv(fac, start_utc=datetime(2025, 7, 1, 19, tzinfo=timezone.utc), days=0.05,
                      seed=0, control_period_s=120.0, disturbances=[])
    obs, _ = env.reset(seed=0)
    return env, obs


@pytest.mark.parametrize("cls", [BaselinePolicy, CascadePolicy])
def test_night_target_near_the_rh_max_gives_a_band_inside_the_bounds(nevada, nevada_gains, cls):
    env, obs = _night_obs(nevada)
    pol = cls(nevada, gains=nevada_gains, zone_ids=env.zone_ids, control_period_s=120.0)
    pol.act(obs)
    tg = pol.targets
    flower = np.array([zid.startswith("flower") for zid in env.zone_ids])
    assert flower.any() and not tg.is_day[flower].any()
    # the condition of the defect: RH*(T) at the night VPD target, at the baseline's old nominal
    # point (middle of the bounds less 2 K), lies less than one deadband below the bound
    t_nom = 0.5 * (tg.t_min_c + tg.t_max_c) - 2.0
    es = 0.61094 * np.exp(17.625 * t_nom / (t_nom + 243.04))
    rh_star = 100.0 * (1.0 - tg.vpd_kpa / es)
    assert np.any(flower & (rh_star + pol.db_rh_pct > tg.rh_max_pct))
    t_sp, rh_sp = pol.t_sp, pol.rh_sp
    # setpoint ± deadband inside the bounds
    assert np.all(t_sp - pol.db_t_k >= tg.t_min_c - 1e-9)
    assert np.all(t_sp + pol.db_t_k <= tg.t_max_c + 1e-9)
    assert np.all(rh_sp - pol.db_rh_pct >= tg.rh_min_pct - 1e-9)
    assert np.all(rh_sp + pol.db_rh_pct <= tg.rh_max_pct + 1e-9)
    # every loop's switch point inside the bounds, in every mode of the cascade's hysteresis;
    # the baseline's (all regulating) at least the on/off swing inside them, the cascade's
    # running loop at its setpoint, its waiting loop at least max(deadband, swing) from it
    t_air = np.asarray(obs["t_air_c"], dtype=float)
    rh = np.asarray(obs["rh_pct"], dtype=float)
    modes = [(True, True), (True, False), (False, True), (False, False)]
    for mc, md in (modes if cls is CascadePolicy else [(False, False)]):
        if cls is CascadePolicy:
            pol._mode_cool = np.full(pol.n, mc)
            pol._mode_dehum = np.full(pol.n, md)
        sp = pol.switch_points(t_sp, rh_sp, t_air, rh, tg)
        h_t, h_rh = pol.swing_t_k, pol.swing_rh_pct
        if cls is BaselinePolicy:
            assert np.all(sp[:2] >= tg.t_min_c + h_t - 1e-9)
            assert np.all(sp[:2] <= tg.t_max_c - h_t + 1e-9)
            assert np.all(sp[2:] >= tg.rh_min_pct + h_rh - 1e-9)
            assert np.all(sp[2:] <= tg.rh_max_pct - h_rh + 1e-9)
        else:
            assert np.all(sp[:2] >= tg.t_min_c - 1e-9) and np.all(sp[:2] <= tg.t_max_c + 1e-9)
            assert np.all(sp[2:] >= tg.rh_min_pct - 1e-9)
            assert np.all(sp[2:] <= tg.rh_max_pct + 1e-9)
            run_t, run_rh = (sp[1] if mc else sp[0]), (sp[2] if md else sp[3])
            np.testing.assert_allclose(run_t, t_sp)
            np.testing.assert_allclose(run_rh, rh_sp)
            assert np.all(t_sp >= tg.t_min_c + h_t - 1e-9) and np.all(rh_sp <= tg.rh_max_pct - h_rh)
            gap_t = np.abs(sp[1] - sp[0])
            gap_rh = np.abs(sp[2] - sp[3])
            assert np.all(gap_t >= max(pol.db_t_k, h_t) - 1e-9), (mc, md)
            assert np.all(gap_rh >= max(pol.db_rh_pct, h_rh) - 1e-9), (mc, md)
        # heating below cooling, humidifying below dehumidifying: the loops cannot share a point
        assert np.all(sp[0] < sp[1]) and np.all(sp[3] < sp[2]), (mc, md)
    # where the box cannot meet the VPD target, the setpoint is the box point nearest to it
    b = pol.bands(tg)
    tt = np.linspace(b.t_lo, b.t_hi, 41)
    rr = np.linspace(b.rh_lo, b.rh_hi, 81)
    grid = np.abs(_vpd(tt[:, None, :], rr[None, :, :]) - tg.vpd_kpa).min(axis=(0, 1))
    err = np.abs(_vpd(t_sp, rh_sp) - tg.vpd_kpa)
    if cls is CascadePolicy:
        assert np.all(err <= grid + 1e-6)
    assert np.all((t_sp >= b.t_lo - 1e-9) & (t_sp <= b.t_hi + 1e-9))


def test_cascade_humidity_loops_wait_on_the_far_side(nevada, nevada_gains):
    """The cascade's hysteresis: while dehumidifying the humidifier waits 2 deadbands *below*
    RH*, while humidifying the dehumidifier waits 2 deadbands *above* it (as heating waits below
    T* while cooling), clipped to the bounds."""
    env, obs = _night_obs(nevada)
    pol = CascadePolicy(nevada, gains=nevada_gains, zone_ids=env.zone_ids, control_period_s=120.0)
    pol.act(obs)
    tg = pol.targets
    t_air = np.asarray(obs["t_air_c"], dtype=float)
    rh = np.asarray(obs["rh_pct"], dtype=float)
    w = 2.0 * pol.db_rh_pct
    pol._mode_cool, pol._mode_dehum = np.full(pol.n, True), np.full(pol.n, True)
    sp = pol.switch_points(pol.t_sp, pol.rh_sp, t_air, rh, tg)
    np.testing.assert_allclose(sp[2], pol.rh_sp)
    np.testing.assert_allclose(sp[3], np.maximum(pol.rh_sp - w, tg.rh_min_pct))
    pol._mode_dehum = np.full(pol.n, False)
    sp = pol.switch_points(pol.t_sp, pol.rh_sp, t_air, rh, tg)
    np.testing.assert_allclose(sp[3], pol.rh_sp)
    np.testing.assert_allclose(sp[2], np.minimum(pol.rh_sp + w, tg.rh_max_pct))


def test_a_band_wider_than_a_stage_is_narrowed_and_said(nevada, nevada_gains):
    pol = BaselinePolicy(nevada, gains=nevada_gains, control_period_s=120.0, deadbands=(4.0, 8.0))
    notes = " | ".join(pol.band_notes)
    # flower-early spans 7 K: ±4 K + 1 K swing does not fit, ±2.5 K does
    assert "recipe 'cannabis-flower' stage 'flower-early': T bounds [21, 28] span 7 K" in notes
    assert "'flower-a-01'" in notes
    assert "narrowed to ± 2.5 K" in notes
    assert "stage 'rooting'" in notes and "narrowed to ± 1.5 K" in notes
    default = " | ".join(BaselinePolicy(nevada, gains=nevada_gains,
                                        control_period_s=120.0).band_notes)
    assert "narrowed" not in default  # every shipped stage holds the default band
    # ... but the flower-early night target (1.0 kPa) lies outside the baseline's setpoint box
    # T 23.5-25.5 degC x RH 50-60 %: its nearest corner 23.5 degC / 60 % has
    # VPD = 0.61094 exp(17.625 * 23.5 / 266.54) * 0.4 = 1.156 kPa
    assert ("stage 'flower-early': the night VPD target 1 kPa lies outside what the baseline "
            "controller's setpoint box (T [23.5, 25.5] degC x RH [50, 60] %)") in default
    assert "it holds 23.5 degC / 60 % (VPD 1.156 kPa)" in default


def test_a_stage_narrower_than_the_swing_is_refused(nevada):
    rec = nevada.recipes["cannabis-clone"]
    st = rec.stages[0].model_copy(update={"t_min_c": 24.0, "t_max_c": 25.5})
    fac = nevada.model_copy(update={"recipes": {**nevada.recipes, "cannabis-clone": rec.model_copy(
        update={"stages": [st, *rec.stages[1:]]})}})
    ids = [z.id for z in fac.zones]
    with pytest.raises(SpecError, match=r"recipe 'cannabis-clone' stage 'rooting': T bounds "
                                        r"\[24, 25.5\] span 1.5 K, narrower than"):
        recipe_band_notes(fac, ids, db_t_k=1.5, db_rh_pct=3.0, swing_t_k=1.0, swing_rh_pct=2.0,
                          symmetric=True, controller="baseline")


@pytest.mark.parametrize("controller, min_in_bounds, max_dark_rh_above", [
    # before the band rule (commit b7fe443): baseline 80.0 % in bounds, RH above its maximum in
    # 40 % of the dark samples; cascade 84.9 % and 26 % (docs/control.md)
    ("baseline", 85.0, 30.0),
    ("cascade", 90.0, 18.0),
])
def test_a_short_run_spends_more_time_in_bounds(nevada, nevada_gains, controller, min_in_bounds,
                                                max_dark_rh_above):
    """Two summer days of the Nevada facility: time within the recipe bounds, and at night the
    RH held below its maximum, counted against the bounds the runtime gave each sample."""
    from twin.sim.study import run_episode

    r = run_episode(nevada, controller=controller, gains=nevada_gains,
                    start=datetime(2025, 7, 1, tzinfo=timezone.utc), days=2.0,
                    control_period_s=120.0, disturbances=[], precool=True)
    T, RH, b = r.extra["t_air_c"], r.extra["rh_pct"], r.extra["bounds"]
    warm = (r.time_s - r.time_s[0]) > 6 * 3600.0
    inside = (T >= b[:, 0]) & (T <= b[:, 1]) & (RH >= b[:, 2]) & (RH <= b[:, 3])
    assert 100.0 * inside[warm].mean() >= min_in_bounds
    dark = r.actions[..., 5] <= 0.0  # lights off
    above = (RH > b[:, 3])[warm][dark[warm]]
    assert 100.0 * above.mean() <= max_dark_rh_above
