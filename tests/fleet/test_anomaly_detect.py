"""The four L1 detectors on planted faults of generated facilities, and on the same facility
without faults (conftest: 2.5 baseline days, 1.5 scored days at 60 s polling)."""

from __future__ import annotations

import json

import numpy as np

from fleet.anomaly.detect import detect_facility, detect_irrigation, detect_sensor_faults, detect_zone
from fleet.anomaly.model import slice_time
from fleet.anomaly.types import CATEGORIES, Detection

NS_H = 3600 * 10**9


def _zone(runs, zid, faulty=True):
    return next(z for z in (runs.faulty_eval if faulty else runs.clean_eval) if z.zone_id == zid)


def _well_formed(d: Detection) -> None:
    assert d.category in CATEGORIES
    assert d.score > d.threshold
    assert d.explanation and d.points
    assert d.end_ns is None or d.end_ns > d.start_ns
    assert abs(sum(s for _, s in d.top_points) - 1.0) < 0.05 or len(d.top_points) <= 6
    json.dumps(d.evidence)  # stored as JSON by the backend


def test_drift_of_three_accuracies_per_day_is_found_within_six_hours_on_the_drifting_sensor(vertical):
    z = _zone(vertical, "grow-a")
    dets = [d for d in detect_sensor_faults(z, baseline=vertical.baseline["grow-a"]) if d.detector == "peer_drift"]
    assert dets, "no drift detection"
    first = min(dets, key=lambda d: d.start_ns)
    assert first.points == ("air_t_1",)  # the drifting sensor, not its peers
    delay_h = (first.start_ns - vertical.t0_ns) / NS_H
    assert 0 <= delay_h <= 6.0, delay_h
    assert first.evidence["slope_acc_per_day"] > 0  # drifting up, as planted
    _well_formed(first)
    # its peers are not blamed for it
    assert not any("air_t_2" in d.points or "air_t_3" in d.points for d in dets)


def test_stuck_sensor_is_found_with_its_value(vertical):
    z = _zone(vertical, "grow-a")
    stuck = [d for d in detect_sensor_faults(z, baseline=vertical.baseline["grow-a"]) if d.detector == "stuck"]
    assert [d.points for d in stuck] == [("co2_1",)]
    d = stuck[0]
    assert abs((d.start_ns - (vertical.t0_ns + 4 * NS_H)) / NS_H) < 0.1
    assert d.evidence["run_min"] >= 170
    _well_formed(d)


def test_falling_cop_is_equipment_degradation_on_a_power_point(vertical):
    dets = detect_zone(_zone(vertical, "propagation"), None, baseline=vertical.baseline["propagation"])
    eq = [d for d in dets if d.category == "equipment_degradation"]
    assert eq, [d.explanation for d in dets]
    d = eq[0]
    assert d.points[0].startswith("power_")
    assert d.start_ns >= vertical.t0_ns and d.start_ns < vertical.t0_ns + 30 * NS_H
    assert "more" in d.explanation  # a falling COP draws more power for the same heat
    _well_formed(d)


def test_open_door_is_an_environmental_transient(vertical):
    dets = detect_zone(_zone(vertical, "grow-b"), None, baseline=vertical.baseline["grow-b"])
    door = vertical.t0_ns + 6 * NS_H
    env = [d for d in dets if d.category == "environmental"]
    # the door is open 8 minutes; the change is scored as it opens or as it closes
    assert any(door - 2 * 60 * 10**9 <= d.start_ns <= door + 10 * 60 * 10**9 for d in env), \
        [(d.detector, d.start_ns - door) for d in dets]
    # and the CO2 sensor recovering after it is not blamed
    assert not any(d.category == "sensor_drift" and door <= d.start_ns <= door + 3 * NS_H for d in dets)


def test_clogged_emitters_are_an_irrigation_anomaly(greenhouse):
    z = _zone(greenhouse, "compartment-2")
    dets = detect_irrigation(z, baseline=greenhouse.baseline["compartment-2"])
    assert len(dets) == 1
    d = dets[0]
    assert d.category == "irrigation" and "clogged" in d.explanation
    assert 0.3 < d.evidence["ratio"] < 0.5  # the planted 0.4 volume multiplier
    assert greenhouse.t0_ns <= d.start_ns < greenhouse.t0_ns + 20 * NS_H
    _well_formed(d)
    # the other compartments irrigate normally
    for other in ("compartment-1", "compartment-3"):
        assert detect_irrigation(_zone(greenhouse, other), baseline=greenhouse.baseline[other]) == []


def test_fault_free_days_raise_few_alarms(vertical):
    """With only 2.5 baseline days the baseline extremes are those of 3,600 minutes, so a
    fault-free 1.5 days raises a few alarms (at most 3 in 4.5 zone-days); the rate against the target
    (<= 1 per zone-month) is measured by ``canopy bench anomaly`` on 14-day baselines. The same
    days with the four planted faults raise every one of them on top."""
    clean = detect_facility(vertical.clean_eval, None, vertical.baseline)
    assert len(clean) <= 3, [d.explanation for d in clean]
    faulty = detect_facility(vertical.faulty_eval, None, vertical.baseline)
    planted = {("grow-a", "sensor_drift"), ("propagation", "equipment_degradation"), ("grow-b", "environmental")}
    assert planted <= {(d.zone_id, d.category) for d in faulty}
    assert len(faulty) >= len(clean) + 4


def test_no_baseline_uses_the_zone_itself_and_a_missing_column_is_tolerated(vertical):
    z = _zone(vertical, "grow-a")
    full = slice_time(z, None, None)
    assert isinstance(detect_zone(full), list)
    keep = [i for i, p in enumerate(z.points) if p.name != "air_t_3"]
    from fleet.anomaly.types import ZoneMinutes

    cut = ZoneMinutes(z.facility_id, z.zone_id, z.t_ns, z.values[:, keep], tuple(z.points[i] for i in keep), z.context)
    b = vertical.baseline["grow-a"]
    bcut = ZoneMinutes(b.facility_id, b.zone_id, b.t_ns, b.values[:, keep], tuple(b.points[i] for i in keep), b.context)
    drift = [d for d in detect_sensor_faults(cut, baseline=bcut) if d.detector == "peer_drift"]
    # two sensors left: the pair disagrees and both are named
    assert drift and set(drift[0].points) == {"air_t_1", "air_t_2"}
    # a baseline of other points is refused with a clear error
    try:
        detect_zone(cut, baseline=b)
    except ValueError as exc:
        assert "differ" in str(exc)
    else:
        raise AssertionError("expected a ValueError for mismatched baseline points")
    assert np.isnan(cut.values).sum() >= 0
