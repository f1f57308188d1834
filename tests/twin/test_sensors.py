"""Tests of the sensor measurement model, fault injection and the cross-sensor check.

References are closed forms computed here by hand (accuracy a with coverage factor k = 2 gives
u = a/2, noise variance (1 - f) u^2, a 95.45 % two-sided normal coverage at ±2u, ADC steps
span/(2**bits - 1)), never the code's own output.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from twin.errors import DomainError
from twin.sensors import (
    Z_THRESHOLD,
    Fault,
    FaultInjector,
    FaultRates,
    SensorSimulator,
    ZoneSensors,
    accuracy_to_sigma,
    cross_sensor_check,
    disturbance_series,
    draw_fault_schedule,
    faults_to_json,
    peer_groups,
    point_infos,
    true_vector,
)
from twin.spec.sensors import TABLE_I, Interface, SensorCounts, sensor_points
from twin.telemetry.schema import QUALITY_MISSING, QUALITY_OUT_OF_RANGE, FaultLabel

NS = 1_000_000_000
T0 = 1_780_000_000 * NS  # 2026-05-28, an arbitrary epoch time [ns]


def _points(**counts: object) -> list:
    zero = {q: 0 for q in TABLE_I}
    return sensor_points(SensorCounts(**(zero | counts)))  # type: ignore[arg-type]


def _climate_points() -> list:
    return _points(air_t=3, air_rh=3, co2=2, ppfd=1, vwc=3, sub_ec=3, sub_t=3, flow=1, dp=1, power=4)


def _true(points: list, m: int) -> np.ndarray:
    states = {
        "air_t": 24.0, "air_rh": 65.0, "co2": 800.0, "ppfd": 600.0, "vwc": 45.0, "sub_ec": 2.5,
        "sub_t": 21.0, "flow": 120.0, "dp": 5.0, "power": 20000.0,
    }
    return np.broadcast_to(true_vector(points, states), (m, len(points))).copy()


# ------------------------------------------------------------------ noise, bias, quantisation


def test_accuracy_to_sigma_is_half_the_stated_accuracy() -> None:
    assert np.allclose(accuracy_to_sigma([0.1, 1.5, 50.0]), [0.05, 0.75, 25.0])
    assert np.allclose(accuracy_to_sigma(0.3, coverage_factor=3.0), 0.1)
    with pytest.raises(DomainError, match="expected accuracy >= 0"):
        accuracy_to_sigma(-1.0)


def test_noise_sigma_matches_table_i_accuracy_within_sampling_error() -> None:
    pts = _points(air_t=4, air_rh=4, co2=2, ppfd=2)
    zs = ZoneSensors(pts, zone_id="z", seed=11)
    m = 20_000
    truth = true_vector(pts, {"air_t": 24.0, "air_rh": 60.0, "co2": 900.0, "ppfd": 1000.0})
    raw = zs.sense(np.broadcast_to(truth, (m, len(pts))))
    sd = raw.std(axis=0, ddof=1)
    # hand: u = a / 2, noise share 1 - f = 0.5 of the variance
    expect = {"air_t": 0.1 / 2 * math.sqrt(0.5), "air_rh": 1.5 / 2 * math.sqrt(0.5),
              "co2": 50.0 / 2 * math.sqrt(0.5), "ppfd": 0.05 * 1000.0 / 2 * math.sqrt(0.5)}
    for i, p in enumerate(pts):
        rel_err = abs(sd[i] / expect[p.quantity] - 1.0)
        assert rel_err < 4 / math.sqrt(2 * m), (p.point, sd[i], expect[p.quantity])
    # the bias is fixed: the mean minus truth of each sensor is its bias, not zero-mean noise
    assert np.allclose(raw.mean(axis=0) - truth, zs.bias_abs + zs.bias_rel * truth, atol=4 * sd.max() / math.sqrt(m) + 1e-12)


def test_total_error_coverage_over_a_population_is_95_percent() -> None:
    """Over many sensors, |reading - truth| <= accuracy for ~95.45 % (k = 2, normal)."""
    pts = _points(air_t=4, air_rh=4)
    inside = []
    for z in range(400):
        zs = ZoneSensors(pts, zone_id=f"zone-{z}", seed=5)
        truth = true_vector(pts, {"air_t": 22.0, "air_rh": 55.0})
        err = zs.sense(np.broadcast_to(truth, (50, len(pts)))) - truth
        acc = np.array([p.accuracy for p in pts])
        inside.append(np.abs(err) <= acc)
    frac = float(np.mean(inside))
    assert abs(frac - 0.9545) < 0.02, frac


def test_co_located_sensors_have_independent_noise_and_bias() -> None:
    pts = _points(air_t=4, air_rh=4)
    zs = ZoneSensors(pts, zone_id="z", seed=2)
    raw = zs.sense(np.broadcast_to(true_vector(pts, {"air_t": 20.0, "air_rh": 50.0}), (20_000, len(pts))))
    noise = raw - raw.mean(axis=0)
    r = np.corrcoef(noise[:, :4].T)
    off = r[~np.eye(4, dtype=bool)]
    assert np.all(np.abs(off) < 0.05)  # 1/sqrt(20000) = 0.007
    assert len(set(np.round(zs.bias_abs[:4], 12))) == 4  # one bias per sensor


def test_modbus_register_quantisation_step_is_exact() -> None:
    pts = _points(air_t=2, air_rh=2, co2=1)
    zs = ZoneSensors(pts, zone_id="z", seed=3)
    y, q = zs.measure(np.broadcast_to(true_vector(pts, {"air_t": 23.456789, "air_rh": 61.2345, "co2": 612.7}), (500, len(pts))))
    counts_t = y[:, :2] * 100.0  # int16 register x100 -> 0.01 degC
    assert np.max(np.abs(counts_t - np.round(counts_t))) < 1e-9
    counts_rh = y[:, 2:4] * 100.0
    assert np.max(np.abs(counts_rh - np.round(counts_rh))) < 1e-9
    assert np.array_equal(y[:, 4], np.round(y[:, 4]))  # 1 ppm
    assert not q.any()
    # the register's int16 range saturates: 32767 x 0.01 = 327.67 degC
    y2, q2 = zs.digitise(np.array([[400.0, 0.0, 0.0, 0.0, 0.0]]))
    assert y2[0, 0] == pytest.approx(327.67) and q2[0, 0] == QUALITY_OUT_OF_RANGE and q2[0, 1] == 0


@pytest.mark.parametrize("bits", [12, 16])
def test_4_20_ma_adc_step_over_the_transmitter_span(bits: int) -> None:
    iface = Interface(protocol="4-20 mA", scale_min=-50.0, scale_max=50.0)
    pts = _points(dp=1, interfaces={"dp": iface})
    dp = [p for p in pts if p.quantity == "dp"]
    zs = ZoneSensors(dp, zone_id="z", seed=4, adc_bits=bits)
    step = 100.0 / (2**bits - 1)  # hand: span / (codes - 1)
    assert zs.step[0] == pytest.approx(step, rel=1e-15)
    y, q = zs.measure(np.linspace(-40, 40, 2001)[:, None])
    codes = (y[:, 0] + 50.0) / step
    assert np.max(np.abs(codes - np.round(codes))) < 1e-6
    assert np.unique(np.round(np.diff(np.unique(y[:, 0])) / step)).min() >= 1
    # over-range saturates at the span ends with the OUT_OF_RANGE flag
    y2, q2 = zs.digitise(np.array([[-80.0], [80.0], [0.0]]))
    assert y2[:, 0].tolist()[:2] == [-50.0, 50.0]
    assert q2[:, 0].tolist() == [QUALITY_OUT_OF_RANGE, QUALITY_OUT_OF_RANGE, 0]


def test_point_catalogue_from_spec_points() -> None:
    pts = _climate_points()
    cat = point_infos(pts)
    assert [c.index for c in cat] == list(range(len(pts)))
    assert cat[0].name == "air_t_1" and cat[0].accuracy == 0.1 and cat[0].accuracy_kind == "absolute"
    ppfd = next(c for c in cat if c.quantity == "ppfd")
    assert ppfd.accuracy_kind == "relative" and ppfd.accuracy == 0.05
    dp = next(c for c in cat if c.quantity == "dp")
    assert dp.interface == "4-20 mA -50..50 Pa"


def test_true_vector_roles_and_missing_state() -> None:
    pts = _points(sol_ec=2, sol_ph=2)
    sol = [p for p in pts if p.quantity in ("sol_ec", "sol_ph")]
    v = true_vector(sol, {"sol_ec_supply": 2.0, "sol_ec_drain": 2.6, "sol_ph": 5.8})
    assert v.tolist() == [2.0, 2.6, 5.8, 5.8]
    with pytest.raises(DomainError, match="no true state for point 'sol_ec_1'"):
        true_vector(sol, {"sol_ph": 5.8})


# ------------------------------------------------------------------ determinism


def _run(seed: int) -> tuple[np.ndarray, list[dict]]:
    pts = _climate_points()
    faults = draw_fault_schedule(zone_id="z1", points=pts, start_ns=T0, end_ns=T0 + 86_400 * NS, seed=seed)
    sim = SensorSimulator(pts, zone_id="z1", seed=seed, faults=faults)
    t = T0 + np.arange(0, 86_400, 60, dtype=np.int64) * NS
    y, _ = sim.read(t, _true(pts, t.size))
    return y, faults_to_json(faults)


def test_same_seed_same_readings_and_faults_other_seed_differs() -> None:
    y1, f1 = _run(7)
    y2, f2 = _run(7)
    y3, f3 = _run(8)
    assert np.array_equal(y1, y2, equal_nan=True) and f1 == f2
    assert not np.array_equal(y1, y3, equal_nan=True)
    assert f1 != f3


# ------------------------------------------------------------------ faults


def _fault_case(kind: str, params: dict, point: str = "air_t_2") -> tuple:
    pts = _climate_points()
    names = [p.point for p in pts]
    t = T0 + np.arange(0, 4 * 3600, 10, dtype=np.int64) * NS
    start, end = T0 + 3600 * NS, T0 + 2 * 3600 * NS
    f = Fault(fault_id="f1", kind=kind, zone_id="z", start_ns=start, end_ns=end, points=(point,), params=params)
    clean = SensorSimulator(pts, zone_id="z", seed=9).read(t, _true(pts, t.size))
    dirty = SensorSimulator(pts, zone_id="z", seed=9, faults=[f]).read(t, _true(pts, t.size))
    window = (t >= start) & (t < end)
    labelled = np.zeros((t.size, len(pts)), dtype=bool)
    labelled[np.ix_(window, [names.index(point)])] = True
    changed = ~((clean[0] == dirty[0]) | (np.isnan(clean[0]) & np.isnan(dirty[0])))
    return clean, dirty, changed, labelled, window, names.index(point)


@pytest.mark.parametrize(
    ("kind", "params"),
    [
        ("drift", {"rate_per_day": 2.4, "unit": "degC"}),
        ("stuck", {"hold": "first"}),
        ("spike", {"amplitude": 3.0, "unit": "degC"}),
        ("dropout", {}),
        ("failed_sensor", {"fail_value": -20.0, "unit": "degC"}),
    ],
)
def test_each_sensor_fault_changes_exactly_the_labelled_points_and_window(kind: str, params: dict) -> None:
    clean, dirty, changed, labelled, window, j = _fault_case(kind, params)
    assert not np.any(changed & ~labelled), "a reading outside the label changed"
    assert np.array_equal(dirty[1][~labelled], clean[1][~labelled])
    inside = changed[window, j]
    if kind == "drift":  # zero at the start, then ramps: 2.4 degC/day x 1 h = 0.1 degC at the end
        assert inside[-100:].all()
        d = dirty[0][window, j] - clean[0][window, j]
        assert d[-1] == pytest.approx(2.4 * (3600 - 10) / 86_400, abs=0.011)
    elif kind == "stuck":  # holds the first value of the window (which itself is unchanged)
        assert inside[1:].mean() > 0.9
        assert np.all(dirty[0][window, j] == dirty[0][window, j][0])
    else:
        assert inside.all()
    if kind == "dropout":
        assert np.isnan(dirty[0][window, j]).all()
        assert np.all(dirty[1][window, j] == QUALITY_MISSING)
    if kind == "failed_sensor":
        assert np.all(dirty[0][window, j] == -20.0)


def test_streaming_one_sample_at_a_time_equals_block() -> None:
    pts = _climate_points()
    faults = draw_fault_schedule(
        zone_id="z", points=pts, start_ns=T0, end_ns=T0 + 3600 * NS, seed=1,
        rates=FaultRates(rate_per_day={"stuck": 200.0, "drift": 200.0, "spike": 500.0}),
    )
    assert {f.kind for f in faults} >= {"stuck", "drift", "spike"}
    t = T0 + np.arange(0, 3600, 5, dtype=np.int64) * NS
    raw = np.random.default_rng(0).normal(size=(t.size, len(pts)))
    inj_block = FaultInjector(faults, [p.point for p in pts])
    inj_stream = FaultInjector(faults, [p.point for p in pts])
    block = inj_block.apply(t, raw)
    stream = np.stack([inj_stream.apply(int(tt), r) for tt, r in zip(t, raw)])
    assert np.array_equal(block, stream, equal_nan=True)


def test_drawn_schedule_labels_explain_every_change() -> None:
    pts = _climate_points()
    day = 86_400 * NS
    rates = FaultRates(rate_per_day={k: 20.0 for k in ("drift", "stuck", "spike", "dropout", "failed_sensor")})
    faults = draw_fault_schedule(zone_id="z", points=pts, start_ns=T0, end_ns=T0 + day, seed=3, rates=rates)
    kinds = {f.kind for f in faults}
    assert kinds == {"drift", "stuck", "spike", "dropout", "failed_sensor"}
    names = [p.point for p in pts]
    t = T0 + np.arange(0, 86_400, 30, dtype=np.int64) * NS
    clean = SensorSimulator(pts, zone_id="z", seed=4).read(t, _true(pts, t.size))[0]
    dirty = SensorSimulator(pts, zone_id="z", seed=4, faults=faults).read(t, _true(pts, t.size))[0]
    changed = ~((clean == dirty) | (np.isnan(clean) & np.isnan(dirty)))
    allowed = np.zeros_like(changed)
    for f in faults:
        assert (f.start_ns - T0) % (1 * NS) == 0 and T0 <= f.start_ns < f.end_ns <= T0 + day
        for p in f.points:
            allowed[(t >= f.start_ns) & (t < f.end_ns), names.index(p)] = True
    assert changed.any() and not np.any(changed & ~allowed)
    # sensor faults never overlap on one point
    for p in names:
        w = sorted((f.start_ns, f.end_ns) for f in faults if p in f.points)
        assert all(a[1] <= b[0] for a, b in zip(w, w[1:]))
    # failed sensors only where a co-located peer exists
    grouped = {names[i] for idx in peer_groups(pts).values() for i in idx}
    assert all(f.points[0] in grouped for f in faults if f.kind == "failed_sensor")


def test_disturbance_series_windows_and_degradation_ramp() -> None:
    start, end = T0 + 100 * NS, T0 + 200 * NS
    faults = [
        Fault(fault_id="d", kind="equipment_degradation", zone_id="z", start_ns=start, end_ns=end,
              params={"target": "cop", "equipment": "hvac", "final_multiplier": 0.6}),
        Fault(fault_id="o", kind="door_open", zone_id="z", start_ns=T0 + 150 * NS, end_ns=T0 + 160 * NS),
        Fault(fault_id="i", kind="irrigation_anomaly", zone_id="z", start_ns=start, end_ns=end,
              params={"mode": "clogged", "volume_multiplier": 0.5}),
        Fault(fault_id="t", kind="equipment_trip", zone_id="z", start_ns=T0 + 10 * NS, end_ns=T0 + 20 * NS,
              params={"equipment": "hvac"}),
    ]
    t = T0 + np.arange(0, 300, dtype=np.int64) * NS
    d = disturbance_series(t, faults)
    w = (t >= start) & (t < end)
    assert np.all(d.cop_multiplier[~w] == 1.0) and np.all(d.capacity_multiplier == 1.0)
    assert d.cop_multiplier[t == T0 + 150 * NS][0] == pytest.approx(1 - 0.4 * 0.5)  # half-way
    assert np.all(np.diff(d.cop_multiplier[w]) < 0)
    assert np.array_equal(d.irrigation_multiplier, np.where(w, 0.5, 1.0))
    assert np.array_equal(d.door_open, (t >= T0 + 150 * NS) & (t < T0 + 160 * NS))
    assert d.equipment_trip.sum() == 10


def test_fault_labels_are_json_and_telemetry_fault_labels() -> None:
    from twin.telemetry.reader import open_telemetry
    from twin.telemetry.writer import TelemetryWriter

    pts = _climate_points()
    faults = draw_fault_schedule(zone_id="z1", points=pts, start_ns=T0, end_ns=T0 + 2 * 86_400 * NS, seed=21)
    assert faults, "expected at least one fault in two days at the default rates"
    js = faults_to_json(faults)
    assert set(js[0]) == {"fault_id", "kind", "zone_id", "start_ns", "end_ns", "points", "params"}
    for f, d in zip(faults, js):
        lab = FaultLabel.from_json(f.to_label().to_json())
        assert (lab.fault_id, lab.kind, lab.start_ns, lab.end_ns, list(lab.points), lab.params) == (
            d["fault_id"], d["kind"], d["start_ns"], d["end_ns"], d["points"], d["params"])
    buf = io.BytesIO()
    with TelemetryWriter(buf, facility_id="fac", fleet="", seed=21, generator_version="test") as w:
        w.add_zone("z1", point_infos(pts))
        w.write("z1", T0, np.zeros(len(pts)))
        for f in faults:
            w.add_fault(f.to_label())
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "f.mcap"
        p.write_bytes(buf.getvalue())
        tf = open_telemetry(p)
        try:
            assert sorted(x.fault_id for x in tf.faults) == sorted(f.fault_id for f in faults)
        finally:
            tf.close()


def test_fault_validation_messages() -> None:
    with pytest.raises(DomainError, match="expected one of"):
        Fault(fault_id="x", kind="gremlin", zone_id="z", start_ns=0, end_ns=1, points=("a_1",))
    with pytest.raises(DomainError, match="expected points for sensor faults"):
        Fault(fault_id="x", kind="drift", zone_id="z", start_ns=0, end_ns=1)
    with pytest.raises(DomainError, match="start_ns < end_ns"):
        Fault(fault_id="x", kind="door_open", zone_id="z", start_ns=5, end_ns=5)


# ------------------------------------------------------------------ cross-sensor check


def test_cross_check_hand_computed_example() -> None:
    assert Z_THRESHOLD == 2.5  # paper, Section II-A
    r = cross_sensor_check(np.array([24.0, 24.1, 25.0]), sigma=0.05)
    assert r.median == pytest.approx(24.1)
    assert np.allclose(r.z, [-2.0, 0.0, 18.0])
    assert r.flagged.tolist() == [False, False, True]
    assert r.aggregate == pytest.approx(24.05) and r.n_used == 2
    # two sensors that disagree cannot say which is wrong: both flagged, no aggregate
    r2 = cross_sensor_check(np.array([20.0, 21.0]), sigma=0.05)
    assert r2.flagged.all() and np.isnan(r2.aggregate)
    # a missing reading is ignored, not flagged
    r3 = cross_sensor_check(np.array([20.0, np.nan, 20.02]), sigma=0.05)
    assert not r3.flagged.any() and r3.aggregate == pytest.approx(20.01) and r3.n_used == 2
    with pytest.raises(DomainError, match="k >= 2"):
        cross_sensor_check(np.array([1.0]), sigma=1.0)


def test_sample_z_score_could_never_reach_2_5_with_table_i_group_sizes() -> None:
    """Samuelson's bound (k-1)/sqrt(k): why the scale is the stated uncertainty."""
    for k in range(2, 9):
        x = np.zeros(k)
        x[-1] = 1e6
        z = (x - x.mean()) / x.std(ddof=1)
        assert np.max(np.abs(z)) <= (k - 1) / math.sqrt(k) + 1e-9 < 2.5
        flags = cross_sensor_check(x, sigma=1.0).flagged
        assert flags[-1] and flags[0] == (k == 2)  # k = 2: both flagged, the rule cannot tell


def test_drifting_sensor_is_flagged_and_median_stays_within_accuracy() -> None:
    pts = _points(air_t=3, air_rh=3)
    t = T0 + np.arange(0, 2 * 86_400, 60, dtype=np.int64) * NS
    drift = Fault(fault_id="d", kind="drift", zone_id="z", start_ns=int(t[0]), end_ns=int(t[-1]) + 1,
                  points=("air_t_3",), params={"rate_per_day": 0.5, "unit": "degC"})
    sim = SensorSimulator(pts, zone_id="z", seed=12, faults=[drift])
    truth = 24.0 + 2.0 * np.sin(2 * np.pi * (t - T0) / (86_400 * NS))
    true = np.stack([truth] * 3 + [np.full(t.size, 60.0)] * 3, axis=1)
    y, _ = sim.read(t, true)
    g = peer_groups(pts)["air_t"]
    res = cross_sensor_check(y[:, g], sigma=sim.sensors.standard_uncertainty(y[:, g], columns=g))
    drift_c = 0.5 * (t - T0) / (86_400 * NS)
    # flagged once the drift is well past 2.5 u (u = 0.05 degC) plus the bias spread
    late = drift_c > 0.3
    assert res.flagged[late, 2].all()
    # before the drift matters, flags come only from bias + noise (a few % at |z| > 2.5)
    early = drift_c < 0.02
    assert res.flagged[early, 2].mean() < 0.15
    assert res.flagged[:, :2].mean() < 0.05  # the healthy sensors are kept
    # the aggregate stays within the Table I accuracy (0.1 degC) at least as often as a healthy
    # sensor does (each healthy reading is within it ~95 % of the time by construction)
    err = np.abs(res.aggregate - truth)
    healthy = np.mean(np.abs(y[:, g[:2]] - truth[:, None]) <= 0.1)
    assert np.mean(err <= 0.1) >= max(0.98, healthy) and err.max() < 0.2
    # without the check, the plain mean would have left the accuracy band
    assert np.any(np.abs(y[:, g].mean(axis=1) - truth) > 0.1)
