"""Event-level metrics on hand-made detections and labels."""

from __future__ import annotations

import pytest

from fleet.anomaly.data import KIND_CATEGORY, FaultEvent
from fleet.anomaly.evaluate import GRACE_NS, MONTH_NS, evaluate, false_alarms_per_zone_month, match
from fleet.anomaly.types import Detection

H = 3600 * 10**9


def det(cat, s_h, e_h, zone="z1", fac="f1"):
    return Detection(facility_id=fac, zone_id=zone, category=cat, detector="t", start_ns=int(s_h * H),
                     end_ns=None if e_h is None else int(e_h * H), severity="warning", score=2.0, threshold=1.0,
                     points=("p",), top_points=(("p", 1.0),), explanation="x")


def lab(kind, s_h, e_h, zone="z1", fac="f1"):
    return FaultEvent(facility_id=fac, zone_id=zone, fault_id=f"{kind}-{s_h}", kind=kind,
                      category=KIND_CATEGORY[kind], start_ns=int(s_h * H), end_ns=int(e_h * H))


def test_perfect_detection():
    r = evaluate([det("sensor_drift", 11, 13)], [lab("drift", 10, 20)], zones=1, span_ns=MONTH_NS, data_end_ns=100 * H)
    assert (r["precision"], r["recall"], r["f1"]) == (1.0, 1.0, 1.0)
    assert r["drift_delay_h_median"] == 1.0
    assert r["false_alarms_per_zone_month"] == 0.0


def test_wrong_category_zone_or_facility_is_a_miss_and_a_false_positive():
    labels = [lab("drift", 10, 20)]
    for d in (det("environmental", 11, 12), det("sensor_drift", 11, 12, zone="z2"), det("sensor_drift", 11, 12, fac="f2")):
        r = evaluate([d], labels, zones=1, span_ns=MONTH_NS, data_end_ns=100 * H)
        assert (r["precision"], r["recall"], r["f1"]) == (0.0, 0.0, 0.0)
        assert r["false_positives"] == 1


def test_grace_after_the_label_end_counts_and_beyond_does_not():
    labels = [lab("door_open", 10, 10.1)]
    inside = det("environmental", 10.1 + 0.99 * GRACE_NS / H, 13)
    outside = det("environmental", 10.1 + 1.01 * GRACE_NS / H, 13)
    assert evaluate([inside], labels, zones=1, span_ns=MONTH_NS, data_end_ns=100 * H)["recall"] == 1.0
    assert evaluate([outside], labels, zones=1, span_ns=MONTH_NS, data_end_ns=100 * H)["recall"] == 0.0


def test_open_detection_runs_to_the_end_of_data_and_early_detection_has_zero_delay():
    labels = [lab("equipment_degradation", 50, 60)]
    r = evaluate([det("equipment_degradation", 40, None)], labels, zones=1, span_ns=MONTH_NS, data_end_ns=100 * H)
    assert r["recall"] == 1.0 and r["per_category"]["equipment_degradation"]["delay_h_median"] == 0.0


def test_mixed_counts_per_category_and_overall():
    labels = [lab("drift", 0, 10), lab("stuck", 20, 21), lab("irrigation_anomaly", 30, 40), lab("dropout", 50, 51)]
    dets = [det("sensor_drift", 2, 3), det("sensor_drift", 5, 6), det("irrigation", 70, 71), det("environmental", 80, 81)]
    r = evaluate(dets, labels, zones=2, span_ns=MONTH_NS, data_end_ns=100 * H)
    sd = r["per_category"]["sensor_drift"]
    assert (sd["labels"], sd["detected"], sd["detections"], sd["true_positives"]) == (2, 1, 2, 2)
    assert sd["precision"] == 1.0 and sd["recall"] == 0.5
    irr = r["per_category"]["irrigation"]
    assert (irr["precision"], irr["recall"]) == (0.0, 0.0)
    # overall: 3 scored labels (dropout is not scored), 1 detected; 4 detections, 2 true
    assert r["recall"] == pytest.approx(1 / 3) and r["precision"] == 0.5
    assert r["f1"] == pytest.approx(2 * 0.5 * (1 / 3) / (0.5 + 1 / 3))
    assert r["false_positives"] == 2
    assert r["false_alarms_per_zone_month"] == pytest.approx(1.0)  # 2 false alarms, 2 zones, 1 month
    assert r["per_kind"]["drift"] == {"labels": 1, "detected": 1}
    assert "dropout" not in r["per_kind"]


def test_undefined_scores_are_none_not_zero():
    r = evaluate([], [], zones=1, span_ns=MONTH_NS, data_end_ns=H)
    assert r["precision"] is None and r["recall"] is None and r["f1"] is None


def test_match_reports_the_earliest_detection_per_label():
    dets = [det("sensor_drift", 5, 6), det("sensor_drift", 3, 4)]
    tp, first = match(dets, [lab("drift", 2, 10)], data_end_ns=100 * H)
    assert tp == [True, True] and first == [1]


def test_false_alarm_rate_validates_its_input():
    assert false_alarms_per_zone_month(3, zones=3, span_ns=MONTH_NS) == 1.0
    with pytest.raises(ValueError):
        false_alarms_per_zone_month(1, zones=0, span_ns=MONTH_NS)
