"""Zone minutes from MCAP equal a direct per-minute computation; fault labels and their
categories; the generator's sample period, planted faults and fault-free rates."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fleet.anomaly.data import KIND_CATEGORY, fault_labels_from_mcap, minute_means, zone_minutes_from_mcap
from fleet.anomaly.types import CATEGORIES, MINUTE_NS
from twin.errors import SpecError
from twin.fleetgen import generate_facility
from twin.sensors import FaultRates
from twin.sensors.faults import Fault
from twin.spec.fleet import load_fleet
from twin.telemetry import open_telemetry

DEMO = Path(__file__).resolve().parents[2] / "datasets" / "fleets" / "demo-fleet.toml"
#: Enough dropouts and spikes in 40 minutes to put NaN samples into many minutes [1/day per zone].
BUSY = FaultRates(rate_per_day={"dropout": 600.0, "spike": 300.0}, duration_s={"dropout": (5.0, 90.0)})


@pytest.fixture(scope="module")
def one_hz(tmp_path_factory):
    entry = load_fleet(DEMO).entry("demo-oh-vertical")
    return generate_facility(entry, days=40 / 1440, out_dir=tmp_path_factory.mktemp("1hz"), rates=BUSY)


def test_zone_minutes_equal_a_direct_computation(one_hz):
    zs = zone_minutes_from_mcap(one_hz)
    with open_telemetry(one_hz) as f:
        assert [z.zone_id for z in zs] == f.zones
        for z in zs:
            t, v = f.read_zone(z.zone_id)
            assert np.isnan(v).any()  # the dropouts are there
            assert z.t_ns[0] == (t[0] // MINUTE_NS) * MINUTE_NS and z.t_ns.size == 40
            for i, m in enumerate(z.t_ns):
                sel = (t >= m) & (t < m + MINUTE_NS)
                for j in range(v.shape[1]):
                    x = v[sel, j].astype(np.float64)
                    x = x[~np.isnan(x)]
                    want = x.sum() / x.size if x.size else math.nan
                    got = z.values[i, j]
                    assert (math.isnan(want) and math.isnan(got)) or got == pytest.approx(want, rel=1e-12, abs=1e-12)
            cat = f.catalogues[z.zone_id]
            assert [p.name for p in z.points] == [p.name for p in cat]
            assert [p.accuracy for p in z.points] == [p.accuracy for p in cat]
    roles = {p.name: p.role for p in zs[0].points}
    assert roles["sol_ec_1"] == "supply" and roles["sol_ec_2"] == "drain" and roles["air_t_1"] == ""
    assert {"hour_sin", "outdoor_t_c", "lights_on"} <= set(zs[0].context)


def test_time_limits_and_minute_means_edge_cases(one_hz):
    zs = zone_minutes_from_mcap(one_hz)
    lo = int(zs[0].t_ns[10]) + 30 * 10**9
    part = zone_minutes_from_mcap(one_hz, start_ns=lo, end_ns=int(zs[0].t_ns[20]), weather=False)
    assert part[0].t_ns[0] == zs[0].t_ns[10] and part[0].t_ns[-1] == zs[0].t_ns[19]
    np.testing.assert_array_equal(part[0].values[1:], zs[0].values[11:20])
    assert part[0].context.keys() == {"hour_sin", "hour_cos", "ppfd", "lights_on"}
    with pytest.raises(ValueError):
        zone_minutes_from_mcap(one_hz, start_ns=10, end_ns=5)
    out = minute_means(np.array([0, 30, 61, 200], dtype=np.int64) * 10**9,
                       np.array([[1.0], [np.nan], [3.0], [5.0]]), m0=0, n=4)
    np.testing.assert_array_equal(out[:, 0], [1.0, 3.0, np.nan, 5.0])


def test_fault_labels_carry_categories(one_hz):
    labs = fault_labels_from_mcap(one_hz)
    assert labs and all(lab.facility_id == "demo-oh-vertical" for lab in labs)
    assert {lab.kind for lab in labs} == {"dropout", "spike"}
    assert all(lab.category == KIND_CATEGORY[lab.kind] for lab in labs)
    assert set(KIND_CATEGORY) == {"drift", "stuck", "spike", "dropout", "failed_sensor", "equipment_degradation",
                                  "irrigation_anomaly", "door_open", "equipment_trip"}
    assert {c for c in KIND_CATEGORY.values() if c} == set(CATEGORIES)


def test_sixty_second_polling_planted_faults_and_fault_free_rates(tmp_path):
    entry = load_fleet(DEMO).entry("demo-oh-vertical")
    t0 = int(entry.start_utc.timestamp()) * 10**9 + 3600 * 10**9
    drift = Fault(fault_id="grow-a-drift-x", kind="drift", zone_id="grow-a", start_ns=t0, end_ns=t0 + 7200 * 10**9,
                  points=("air_t_1",), params={"rate_per_day": 24.0, "unit": "degC"})
    p = generate_facility(entry, days=0.25, out_dir=tmp_path, sample_period_s=60, rates=FaultRates.none(),
                          extra_faults={"grow-a": [drift]})
    with open_telemetry(p) as f:
        t, v = f.read_zone("grow-a")
        assert t.size == 360 and np.all(np.diff(t) == 60 * 10**9)
        assert [lab.fault_id for lab in f.faults] == ["grow-a-drift-x"]
        d = v[:, 0].astype(float) - v[:, 1].astype(float)  # air_t_1 - air_t_2
        inside = (t >= t0 + 3600 * 10**9) & (t < t0 + 7200 * 10**9)  # second hour of the drift: > 1 degC
        assert np.median(d[inside]) > 0.9 and abs(np.median(d[t < t0])) < 0.3
    with pytest.raises(SpecError, match="sample_period_s"):
        generate_facility(entry, days=0.1, out_dir=tmp_path, sample_period_s=1.5)
    with pytest.raises(SpecError, match="not in facility"):
        generate_facility(entry, days=0.1, out_dir=tmp_path, extra_faults={"nope": [drift]})
    with pytest.raises(SpecError, match="outside"):
        late = Fault(fault_id="late", kind="door_open", zone_id="grow-a", start_ns=t0 + 86400 * 10**9,
                     end_ns=t0 + 86460 * 10**9)
        generate_facility(entry, days=0.1, out_dir=tmp_path, extra_faults={"grow-a": [late]})
    assert all(r == 0 for r in FaultRates.none().rate_per_day.values())
