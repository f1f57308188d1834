"""twin.whatif: current vs proposed recipe on a small indoor facility (3 zones, hours to a day)."""

from __future__ import annotations

import numpy as np
import pytest

from twin.errors import SpecError
from twin.physics.facility import params_from_facility
from twin.sim.study import alarm_episodes
from twin.spec import Recipe, load_facility
from twin.spec.load import DATA_DIR
from twin.whatif import alarm_episodes_fast, confidence, format_table, guardrail_findings, run_whatif

START_S = 1_751_328_000.0  # 2025-07-01T00:00Z


@pytest.fixture(scope="module")
def fac():
    return load_facility(DATA_DIR / "small-indoor-farm.toml")


def _variant(rec: Recipe, **changes) -> Recipe:
    d = rec.model_dump(by_alias=True)
    for s in d["stages"]:
        for k, dv in changes.items():
            s[k] = round(s[k] + dv, 6)
    return Recipe.model_validate(d)


@pytest.fixture(scope="module")
def current(fac):
    return fac.recipes["lettuce-butterhead"]


@pytest.fixture(scope="module")
def ensemble(fac):
    ua = params_from_facility(fac).params.ua_envelope_w_k
    return [{"ua_envelope_w_k": (ua * 0.6).tolist()}, {"ua_envelope_w_k": (ua * 1.5).tolist()}]


@pytest.fixture(scope="module")
def higher_vpd(fac, current, ensemble):
    prop = _variant(current, vpd_day_kpa=0.25, vpd_night_kpa=0.2)
    seen: list[float] = []
    res = run_whatif(fac, prop, start_s=START_S, days=1.0, seed=5, ensemble=ensemble, progress=seen.append)
    return prop, res, seen


def test_higher_vpd_target_dries_the_proposed_arm(higher_vpd):
    _, res, seen = higher_vpd
    m = res.metrics
    assert len(res.zones) == 3  # every zone follows the lettuce recipe
    assert m["rh_mean_pct"]["diff"]["value"] < -1.0  # lower mean RH in the proposed arm
    assert m["vpd_mean_kpa"]["diff"]["value"] > 0.05
    # every member agrees on the direction of the change
    assert m["rh_mean_pct"]["diff"]["hi"] < 0.0
    assert m["lamp_kwh"]["diff"]["value"] == 0.0  # same light recipe
    assert res.batch["mode"] == "stacked-zones" and res.batch["zones_per_environment"] == 18
    assert seen and seen[-1] == pytest.approx(1.0) and all(0.0 <= f <= 1.0 for f in seen)
    assert np.all(np.diff(seen) >= 0)
    # the VPD change is reported, not counted as an L3 exceedance
    gr = res.guardrails
    fields = {f["field"] for f in gr["findings"]}
    assert {"vpd_day_kpa", "vpd_night_kpa"} <= fields and gr["exceeded"] == [] and gr["accepted_l3"]
    text = format_table(res.to_dict())
    assert "rh_mean_pct" in text and "confidence" in text


def test_ensemble_gives_bands_and_confidence(higher_vpd):
    _, res, _ = higher_vpd
    assert res.members == 3
    hv = res.metrics["hvac_kwh"]["current"]
    assert hv["lo"] < hv["hi"] and hv["lo"] <= hv["value"] <= hv["hi"]
    assert len(res.per_member["hvac_kwh"]["current"]) == 3
    c = res.confidence
    assert 0.0 <= c["score"] <= 1.0 and c["calibration_factor"] == 0.5  # no held-out errors given
    assert set(c["sign_agreement"]) == {"energy_cost", "vpd_sigma_kpa", "in_bounds_pct", "yield_proxy_kg"}


def test_reproducible(fac, higher_vpd, ensemble):
    prop, res, _ = higher_vpd
    again = run_whatif(fac, prop, start_s=START_S, days=1.0, seed=5, ensemble=ensemble)
    a, b = res.to_dict(), again.to_dict()
    a.pop("wall_s"), b.pop("wall_s")
    assert a == b
    other = run_whatif(fac, prop, start_s=START_S, days=1.0, seed=6, ensemble=ensemble)
    assert other.weather_sha256 != res.weather_sha256


def test_identical_proposal_gives_zero_difference(fac, current):
    res = run_whatif(fac, current, start_s=START_S, days=0.5, seed=1)
    for name, m in res.metrics.items():
        assert m["diff"]["value"] == 0.0, name
        assert m["current"]["value"] == m["proposed"]["value"], name
    assert res.guardrails["findings"] == [] and res.guardrails["accepted_l3"]
    assert res.confidence["score"] == 0.25  # no ensemble (0.5) x uncalibrated (0.5)


def _assert_same_series(a, b) -> None:
    """Both arms' series bit for bit (the nominal member of each arm)."""
    assert a is not None and b is not None
    np.testing.assert_array_equal(a["t_s"], b["t_s"])
    np.testing.assert_array_equal(a["count"], b["count"])
    for arm in ("current", "proposed"):
        for part in ("values", "power_w"):
            assert list(a["arms"][arm][part]) == list(b["arms"][arm][part])
            for k, x in a["arms"][arm][part].items():
                np.testing.assert_array_equal(x, b["arms"][arm][part][k], err_msg=f"{arm}.{part}.{k}")


def test_series_of_both_arms_cover_every_zone_and_the_horizon(fac, higher_vpd):
    prop, res, _ = higher_vpd
    s = res.series
    assert s["period_s"] == 900.0 and s["zones"] == [z.id for z in fac.zones]
    assert len(s["t_s"]) == 96 and s["t_s"][0] == START_S and np.all(np.diff(s["t_s"]) == 900.0)
    assert np.all(s["count"] == 15)  # fifteen 60 s control periods in each mean
    for arm in ("current", "proposed"):
        for k, x in (*s["arms"][arm]["values"].items(), *s["arms"][arm]["power_w"].items()):
            assert x.shape == (96, 3) and np.all(np.isfinite(x)), (arm, k)
        kwh = sum(x.sum() for x in s["arms"][arm]["power_w"].values()) * 900.0 / 3.6e6
        assert kwh == pytest.approx(res.metrics["total_kwh"][arm]["value"], rel=1e-9)  # energy conserved
        # after the 6 h start transient the metric leaves out, the series hold the metric's samples
        rh = s["arms"][arm]["values"]["air_rh"][24:]
        assert rh.mean() == pytest.approx(res.metrics["rh_mean_pct"][arm]["value"], rel=1e-9)
    assert "series" not in res.to_dict()
    d = s["arms"]["proposed"]["values"]["vpd_target"] - s["arms"]["current"]["values"]["vpd_target"]
    # the proposed arm follows its own targets: +0.25 kPa by day, +0.2 kPa by night
    assert d.min() == pytest.approx(0.2, abs=1e-9) and d.max() == pytest.approx(0.25, abs=1e-9)
    off = run_whatif(fac, prop, start_s=START_S, days=0.1, seed=5, series_period_s=None)
    assert off.series is None


@pytest.mark.slow
def test_stacked_batch_equals_one_environment_per_variant(fac, current, ensemble):
    prop = _variant(current, vpd_day_kpa=0.2)
    a = run_whatif(fac, prop, start_s=START_S, days=0.2, seed=2, ensemble=ensemble[:1])
    b = run_whatif(fac, prop, start_s=START_S, days=0.2, seed=2, ensemble=ensemble[:1], batch=False)
    assert a.batch["mode"] == "stacked-zones" and b.batch["mode"] == "per-variant"
    assert a.per_member == b.per_member
    _assert_same_series(a.series, b.series)


@pytest.mark.slow
def test_members_split_over_processes_give_the_same_numbers(fac, current, ensemble):
    prop = _variant(current, vpd_day_kpa=0.2)
    seen: list[float] = []
    a = run_whatif(fac, prop, start_s=START_S, days=0.1, seed=4, ensemble=ensemble)
    b = run_whatif(fac, prop, start_s=START_S, days=0.1, seed=4, ensemble=ensemble, workers=2, progress=seen.append)
    assert b.batch["processes"] == 2 and a.batch["processes"] == 1
    assert a.per_member == b.per_member and a.weather_sha256 == b.weather_sha256
    _assert_same_series(a.series, b.series)
    assert seen[-1] == pytest.approx(1.0)
    with pytest.raises(SpecError, match="workers: expected an integer >= 1, found 0"):
        run_whatif(fac, prop, start_s=START_S, days=0.1, seed=4, ensemble=ensemble, workers=0)


def test_guardrail_findings_name_the_exceeded_fields(current):
    prop = _variant(current, t_max_c=3.0, rh_min_pct=-4.0)
    d = prop.model_dump(by_alias=True)
    d["stages"][1]["irrigation"]["volume_l_m2"] = 0.5  # from 0: beyond ±20 %
    gr = guardrail_findings(Recipe.model_validate(d), current)
    assert not gr["accepted_l3"] and "t_max_c" in gr["reason"]
    assert "seedling.t_max_c" in gr["exceeded"] and "grow-out.t_max_c" in gr["exceeded"]
    assert "grow-out.irrigation.volume_l_m2" in gr["exceeded"]
    assert not any("rh_min_pct" in e for e in gr["exceeded"])  # 4 % is within ±5 %
    assert any(f["field"] == "rh_min_pct" and not f["exceeds"] for f in gr["findings"])


def test_bad_inputs(fac, current):
    ok = dict(start_s=START_S, days=0.1, seed=0)
    other = Recipe.model_validate({**current.model_dump(by_alias=True), "crop": "basil"})
    with pytest.raises(SpecError, match=r"proposed.crop.*'basil'"):
        run_whatif(fac, other, current=current, **ok)
    with pytest.raises(SpecError, match=r"proposed.crop.*'basil'"):
        run_whatif(fac, other, **ok)  # its id is the current recipe's
    basil = Recipe.model_validate({**current.model_dump(by_alias=True), "id": "basil-x", "crop": "basil"})
    with pytest.raises(SpecError, match=r"proposed.crop: expected a crop grown at .*'lettuce'.*found 'basil'"):
        run_whatif(fac, basil, **ok)
    with pytest.raises(SpecError, match=r"zones: .*'nope'"):
        run_whatif(fac, current, zones=["nope"], **ok)
    for days in (0, -1, 366, float("nan")):
        with pytest.raises(SpecError, match=r"days: expected within \(0, 365\]"):
            run_whatif(fac, current, start_s=START_S, days=days, seed=0)
    with pytest.raises(SpecError, match="seed"):
        run_whatif(fac, current, start_s=START_S, days=0.1, seed=-1)
    for bad in (90.0, 0.0, 172_800.0, True):
        with pytest.raises(SpecError, match=r"series_period_s: expected a multiple of 60 s in \[60, 86400\]"):
            run_whatif(fac, current, series_period_s=bad, **ok)
    with pytest.raises(SpecError, match=r"params: unknown twin parameter 'ua_envelope'.*ua_envelope_w_k"):
        run_whatif(fac, current, params={"ua_envelope": [1.0, 2.0, 3.0]}, **ok)
    with pytest.raises(SpecError, match=r"ensemble\[0\].ua_envelope_w_k: expected 3 per-zone values"):
        run_whatif(fac, current, ensemble=[{"ua_envelope_w_k": [1.0, 2.0]}], **ok)


def test_alarm_episodes_fast_counts_like_the_study():
    rng = np.random.default_rng(0)
    bad = rng.random((500, 7)) < 0.8
    bad[:, 3] = True
    bad[:, 4] = False
    want = [alarm_episodes(bad[:, [z]], delay_steps=10) for z in range(7)]
    assert alarm_episodes_fast(bad, delay_steps=10).tolist() == want
    assert want[3] == 1 and want[4] == 0


def test_confidence_definition():
    scales = dict.fromkeys(("energy_cost", "vpd_sigma_kpa", "in_bounds_pct", "yield_proxy_kg"), 1.0)
    diffs = {"energy_cost": np.array([1.0, 2.0, -1.0, 0.5]), "vpd_sigma_kpa": np.array([-0.1] * 4),
             "in_bounds_pct": np.zeros(4), "yield_proxy_kg": np.array([0.2, 0.1, 0.3, 0.4])}
    c = confidence(diffs, scales, heldout_rmse={"t_air_c": 0.5, "rh_pct": 2.0})
    assert c["sign_agreement"]["energy_cost"] == 0.75 and c["sign_agreement"]["in_bounds_pct"] == 1.0
    assert c["calibration_factor"] == pytest.approx(0.6)  # 1 - max(0.5/2, 2/5)
    assert c["score"] == pytest.approx(0.75 * 0.6)
