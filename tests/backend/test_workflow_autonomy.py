"""L3 autonomous changes inside the paper's guardrails (logged, undone) and L2 recommendations
(accept into a draft proposal, dismiss raising the threshold of similar ones, schedule, why)."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import pytest

from backend import audit, autonomy, recipes, recommendations as l2, workflow
from backend.db.models import Facility
from backend.errors import Conflict
from backend.principal import AccessRefused, Principal

FAC = "l3-fac"
ANA = Principal("ana", {"agronomist": frozenset({FAC})})
BOB = Principal("bob", {"approver": frozenset({FAC})})
EVE = Principal("eve", {"agronomist": frozenset({"elsewhere"})})


@pytest.fixture
def s(db_session):
    db_session.add(Facility(id=FAC, name=FAC, kind="indoor", latitude_deg=36.0, longitude_deg=-115.0,
                            elevation_m=600.0, timezone="UTC", climate_zone="hot-dry"))
    db_session.flush()
    recipes.import_library(db_session, ANA)
    recipes.assign(db_session, BOB, FAC, "lettuce-butterhead", reason="commissioning")
    return db_session


# ------------------------------------------------------------------------------- L3


@pytest.mark.parametrize("parameter,value,words", [
    ("stages[1].t_max_c", 27.5, "t_max_c expected within ±2.0 °C of 25.0, found 27.5"),
    ("stages[1].rh_min_pct", 44.0, "rh_min_pct expected within ±5.0 % of 50.0, found 44.0"),
    ("stages[0].ec_ms_cm", 1.4, "ec_ms_cm expected within ±0.3 mS/cm of 1.0, found 1.4"),
    ("stages[1].photoperiod_h", 17.0, "photoperiod may never be modified"),
    ("stages[0].duration_days", 12.0, "growth-stage transitions may never be modified"),
])
def test_l3_outside_guardrails_refused_and_nothing_logged(s, parameter, value, words):
    with pytest.raises(autonomy.L3Refused, match="rule 'L3 guardrails'") as e:
        autonomy.apply_l3(s, "system", FAC, parameter, value, reason="heat wave", confidence=0.9)
    assert words in str(e.value)
    assert autonomy.list_actions(s, FAC) == [] and audit.entries(s, kind="l3.") == []


def test_l3_irrigation_bound_is_relative_to_the_recipe(s):
    # cannabis-veg irrigates 0.4 L/m² per event: ±20 % is [0.32, 0.48]
    recipes.assign(s, BOB, FAC, "cannabis-veg", reason="crop change")
    a = autonomy.apply_l3(s, "system", FAC, "irrigation.volume_l_m2", 0.47, reason="dry", confidence=0.7)
    assert (a.parameter, a.old_value, a.new_value) == ("stages[0].irrigation.volume_l_m2", 0.4, 0.47)
    with pytest.raises(autonomy.L3Refused, match=r"within ±20% of 0.4, found 0.5"):
        autonomy.apply_l3(s, "system", FAC, "irrigation.volume_l_m2", 0.5, reason="drier", confidence=0.7)


def test_l3_in_guardrail_change_is_logged_and_undone(s):
    a = autonomy.apply_l3(s, "system", FAC, "stages[1].t_max_c", 26.5, reason="cooling saturated", confidence=0.8,
                          zone_id="z1")
    assert (a.old_value, a.new_value, a.reason, a.confidence) == (25.0, 26.5, "cooling saturated", 0.8)
    b = autonomy.apply_l3(s, ANA, FAC, "stages[1].t_max_c", 26.0, reason="step back", confidence=0.6, zone_id="z1")
    assert b.old_value == 26.5
    e = audit.entries(s, kind="l3.setpoint_changed")
    assert [x.payload["new"] for x in e] == [26.0, 26.5] and e[0].actor == "ana" and e[1].actor == "system"
    with pytest.raises(Conflict, match=f"changed again by action {b.id}"):
        autonomy.undo_l3(s, "system", a.id)
    autonomy.undo_l3(s, ANA, b.id, reason="operator")
    assert autonomy.effective_value(s, FAC, "stages[1].t_max_c", 25.0, "z1") == 26.5
    autonomy.undo_l3(s, "system", a.id)
    assert autonomy.effective_value(s, FAC, "stages[1].t_max_c", 25.0, "z1") == 25.0
    with pytest.raises(Conflict, match="already undone"):
        autonomy.undo_l3(s, "system", a.id)
    assert [x.payload["restored"] for x in audit.entries(s, kind="l3.undone")] == [25.0, 26.5]
    assert audit.verify(s).ok


def test_l3_validates_request_and_role(s):
    with pytest.raises(autonomy.L3Invalid, match="confidence: expected a number within \\[0, 1\\], found 1.5"):
        autonomy.apply_l3(s, "system", FAC, "t_max_c", 25.5, reason="x", confidence=1.5)
    with pytest.raises(autonomy.L3Invalid, match="reason"):
        autonomy.apply_l3(s, "system", FAC, "t_max_c", 25.5, reason=" ", confidence=0.5)
    with pytest.raises(autonomy.L3Invalid, match="expected one of t_min_c"):
        autonomy.apply_l3(s, "system", FAC, "co2_ppm", 900, reason="x", confidence=0.5)
    with pytest.raises(AccessRefused, match="role agronomist required on facility 'l3-fac'"):
        autonomy.apply_l3(s, EVE, FAC, "t_max_c", 25.5, reason="x", confidence=0.5)


# ------------------------------------------------------------------------------- L2


def _rec(s, value, confidence, parameter="stages[1].vpd_day_kpa"):
    return l2.recommend(s, FAC, {"parameter": parameter, "value": value}, confidence,
                        {"analogous_cycles": 4, "whatif_id": None, "fleet_prior": "0.95-1.05 kPa in 12 sites"})


def test_dismissals_lower_the_rate_of_similar_recommendations(s):
    confidences = [0.55, 0.65, 0.75, 0.85, 0.95]
    before = [_rec(s, 1.0, c) for c in confidences]
    assert sum(not r.suppressed for r in before) == 5
    for r in before[:3]:
        l2.dismiss(s, ANA, r.recommendation.id, "not this season")
    assert l2.threshold(s, FAC, "stages[1].vpd_day_kpa:up") == pytest.approx(0.8)
    after = [_rec(s, 1.0, c) for c in confidences]
    assert [r.confidence for r in (a.recommendation for a in after) if r] == [0.85, 0.95]
    assert "below 0.80" in after[0].reason
    # the other direction (and other parameters) are not affected
    assert not _rec(s, 0.8, 0.55).suppressed
    assert not _rec(s, 26.0, 0.55, "stages[1].t_max_c").suppressed


def test_accept_makes_a_draft_l2_proposal_and_why_explains(s):
    r = _rec(s, 1.0, 0.7).recommendation
    p = l2.accept(s, ANA, r.id)
    assert p.state == "draft" and p.autonomy == "L2" and p.diff[0]["path"] == "stages[1].vpd_day_kpa"
    assert r.status == "accepted" and r.proposal_id == p.id
    with pytest.raises(workflow.IllegalTransition, match="is 'accepted'"):
        l2.dismiss(s, ANA, r.id)
    w = l2.why(s, r.id)
    assert "based on 4 analogous cycle(s)" in w["why"] and any("fleet prior" in x for x in w["why"])
    r2 = _rec(s, 1.05, 0.7).recommendation
    l2.schedule(s, ANA, r2.id, datetime.now(timezone.utc) + timedelta(days=3))
    assert r2.status == "scheduled"
    with pytest.raises(l2.RecommendationInvalid, match="when: expected a future time"):
        l2.schedule(s, ANA, r2.id, datetime.now(timezone.utc) - timedelta(days=1))
    with pytest.raises(l2.RecommendationInvalid, match="change.value: stages\\[1\\].vpd_day_kpa is already 0.9"):
        _rec(s, 0.9, 0.9)
    with pytest.raises(l2.RecommendationInvalid, match="evidence.analogous_cycles"):
        l2.recommend(s, FAC, {"parameter": "stages[1].vpd_day_kpa", "value": 1.0}, 0.9, {"analogous_cycles": -1})
    kinds = [e.kind for e in reversed(audit.entries(s, kind="l2."))]
    assert kinds == ["l2.recommended", "l2.accepted", "l2.recommended", "l2.scheduled"]
