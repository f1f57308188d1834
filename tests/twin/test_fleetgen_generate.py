"""One facility's generated telemetry file: valid MCAP, catalogue = spec points, fault labels =
injected faults and visible in the readings, readings within Table I accuracy of the twin's own
recorded state where no fault acts, and deterministic.

The twin's state is read straight from ``FacilityEnv.results()`` (not through the truth mapping),
so the unit conversions and the 10 s -> 1 s hold are checked independently.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from twin.fleetgen import generate_facility, simulate_facility
from twin.fleetgen.generate import facility_faults
from twin.sensors import FaultRates
from twin.sensors.measurement import point_infos
from twin.spec.fleet import load_fleet
from twin.telemetry import QUALITY_MISSING, QUALITY_OUT_OF_RANGE, check_file, open_telemetry

DEMO = Path(__file__).resolve().parents[2] / "datasets" / "fleets" / "demo-fleet.toml"
HOURS = 1.0
#: High rates so that one hour of three zones surely holds every kind of fault [1/day per zone].
RATES = FaultRates(rate_per_day={"drift": 24.0, "stuck": 24.0, "spike": 200.0, "dropout": 200.0,
                                 "failed_sensor": 24.0, "equipment_degradation": 24.0,
                                 "irrigation_anomaly": 24.0, "door_open": 48.0, "equipment_trip": 24.0},
                   duration_s={"drift": (600.0, 1200.0), "stuck": (60.0, 300.0), "spike": (1.0, 3.0),
                               "dropout": (5.0, 60.0), "failed_sensor": (120.0, 600.0),
                               "equipment_degradation": (600.0, 1800.0),
                               "irrigation_anomaly": (600.0, 1800.0), "door_open": (60.0, 600.0),
                               "equipment_trip": (300.0, 900.0)})


@pytest.fixture(scope="module")
def entry():
    return load_fleet(DEMO).entry("demo-oh-vertical")


@pytest.fixture(scope="module")
def generated(entry, tmp_path_factory):
    out = tmp_path_factory.mktemp("fleet")
    path = generate_facility(entry, days=HOURS / 24, out_dir=out, rates=RATES)
    return path


def test_file_passes_the_doctor_checks(generated):
    problems = check_file(generated, canopy="require")
    assert [str(p) for p in problems if p.severity == "error"] == []
    assert not list(generated.parent.glob("*.part"))


def test_catalogue_and_metadata_equal_the_spec(generated, entry):
    with open_telemetry(generated) as f:
        assert f.facility_id == entry.id
        assert f.metadata["fleet"] == "demo-fleet" and f.metadata["seed"] == str(entry.seed)
        assert f.zones == [z.id for z in entry.facility.zones]
        for z in entry.facility.zones:
            assert f.catalogues[z.id] == point_infos(z.sensor_points())
        assert f.spec_toml == entry.spec_toml
        b = f.read_zone_batch(f.zones[0])
    n = int(HOURS * 3600)
    assert b.t_ns.size == n
    assert b.t_ns[0] == int(entry.start_utc.timestamp()) * 10**9
    assert np.all(np.diff(b.t_ns) == 10**9)


def test_fault_labels_are_the_injected_faults(generated, entry):
    from twin.physics.facility import params_from_facility

    t0 = int(entry.start_utc.timestamp()) * 10**9
    drawn = facility_faults(entry, params_from_facility(entry.facility).params.as_dict(),
                            start_ns=t0, end_ns=t0 + int(HOURS * 3600) * 10**9, rates=RATES)
    want = sorted((f.fault_id, f.kind, f.zone_id, f.start_ns, f.end_ns, f.points) for fl in drawn.values() for f in fl)
    with open_telemetry(generated) as f:
        got = sorted((x.fault_id, x.kind, x.zone_id, x.start_ns, x.end_ns, tuple(x.points)) for x in f.faults)
    assert got == want
    kinds = {w[1] for w in want}
    assert {"dropout", "spike", "door_open"} <= kinds


def test_readings_show_the_faults_and_track_the_twin_elsewhere(generated, entry):
    run = simulate_facility(entry, days=HOURS / 24, rates=RATES)
    res = run.env.results()
    t_phys = np.asarray(res["time_s"])
    with open_telemetry(generated) as f:
        faults = f.faults
        for zi, z in enumerate(f.zones):
            b = f.read_zone_batch(z)
            cat = f.catalogues[z]
            t_s = b.t_ns // 10**9
            # the physics sample in force at each telemetry second (latest at or before it)
            k = np.searchsorted(t_phys, t_s + 1e-9, side="right") - 1
            ref = {"air_t": res["t_air_c"][k, zi], "air_rh": res["rh_pct"][k, zi], "co2": res["co2_ppm"][k, zi],
                   "vwc": 100.0 * res["vwc_m3_m3"][k, zi], "sub_ec": res["ec_ds_m"][k, zi],
                   "leaf_t": res["t_leaf_c"][k, zi], "ppfd": res["ppfd_umol_m2_s"][k, zi]}
            for j, p in enumerate(cat):
                faulted = np.zeros(t_s.size, dtype=bool)
                for lab in faults:
                    if lab.zone_id == z and p.name in lab.points:
                        win = (b.t_ns >= lab.start_ns) & (b.t_ns < lab.end_ns)
                        faulted |= win
                        if lab.kind == "dropout":
                            assert np.all(np.isnan(b.values[win, j]))
                            assert np.all(b.quality[win, j] & QUALITY_MISSING)
                clean = ~faulted & (b.quality[:, j] & QUALITY_OUT_OF_RANGE == 0)
                assert not np.any(np.isnan(b.values[~faulted, j])), p.name
                if p.quantity not in ref:
                    continue
                x = ref[p.quantity][clean]
                # bias + noise have total standard deviation a/2 (k = 2); 5 sigma = 2.5 a, plus
                # one quantisation step of the register (<= 1 unit for CO2, 0.1 for PPFD)
                a = p.accuracy * (np.abs(x) if p.accuracy_kind == "relative" else 1.0)
                err = np.abs(b.values[clean, j] - x)
                assert np.all(err <= 2.5 * a + 1.0 + 1e-6), (p.name, float(err.max()))
                # and readings scatter around the truth: mean error within the bias bound
                assert abs(float(np.mean(b.values[clean, j] - x))) <= 2.5 * float(np.mean(a)) + 1e-3


def test_same_seed_gives_the_same_file(entry, generated, tmp_path):
    again = generate_facility(entry, days=HOURS / 24, out_dir=tmp_path, rates=RATES)
    assert hashlib.sha256(again.read_bytes()).hexdigest() == hashlib.sha256(generated.read_bytes()).hexdigest()
    other = generate_facility(entry, days=HOURS / 24, out_dir=tmp_path / "s2", rates=RATES, seed=entry.seed + 1)
    with open_telemetry(generated) as a, open_telemetry(other) as b:
        z = a.zones[0]
        assert not np.array_equal(a.read_zone_batch(z).values, b.read_zone_batch(z).values, equal_nan=True)
