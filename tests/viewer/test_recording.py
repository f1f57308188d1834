"""Rerun recordings of Frames (read back with the SDK's RrdReader), Frames from MCAP files, and
``canopy export rerun``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from twin.spec.load import load_facility
from viewer.blueprint import PANEL_QUANTITIES
from viewer.cli_export import app
from viewer.client import FramesError, frames_from_mcap, vpd_targets
from viewer.frames import AlarmMark, Frames
from viewer.recording import power_by_class, write_rrd, zone_boxes
from viewer.sample_files import SAMPLE_POINTS, write_sample_telemetry

os.environ.setdefault("RERUN_ANALYTICS", "0")

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "datasets" / "facilities" / "small-indoor-farm.toml"
T0 = 1_748_822_400 * 10**9  # 2025-06-02T00:00:00Z


def read_rrd(path: Path) -> tuple[dict[str, int], dict[str, int], int]:
    """Temporal rows and static rows per entity path, and the number of blueprints."""
    from rerun.chunk import RrdReader

    r = RrdReader(path)
    temporal: dict[str, int] = {}
    static: dict[str, int] = {}
    for ch in r.stream():
        d = static if ch.is_static else temporal
        d[ch.entity_path] = d.get(ch.entity_path, 0) + ch.num_rows
    return temporal, static, len(r.blueprints())


def small_frames() -> Frames:
    n = 50
    t = T0 + np.arange(n, dtype=np.int64) * 60 * 10**9
    rng = np.random.default_rng(1)
    air_t = 24 + rng.normal(0, 1, (n, 2))
    air_t[10:15, 1] = np.nan  # a gap: not sent
    vpd = np.full((n, 2), 1.1)
    return Frames(facility_id="fac", t_ns=t, zone_ids=["z1", "z2"],
                  values={"air_t": air_t, "vpd": vpd, "power": np.full((n, 2), 300.0)},
                  units={"air_t": "degC", "vpd": "kPa", "power": "W"},
                  points={("z1", "power_1"): np.full(n, 100.0), ("z1", "power_2"): np.full(n, 200.0),
                          ("z2", "power_1"): np.full(n, 300.0)},
                  vpd_target_kpa=np.where(np.arange(2) == 0, 1.0, np.nan) * np.ones((n, 1)),
                  alarms=[AlarmMark(T0 + 5 * 60 * 10**9, "z2", "threshold:air_t", "critical", "too hot"),
                          AlarmMark(T0, None, "anomaly", "warning", "odd")])


def test_rrd_holds_the_entity_paths_and_sample_counts(tmp_path):
    fr = small_frames()
    s = write_rrd(fr, tmp_path / "out.rrd")
    assert s.path.is_file() and s.size_bytes == s.path.stat().st_size
    temporal, static, n_bp = read_rrd(s.path)
    z = "/facility/fac/zone"
    assert temporal[f"{z}/z1/air_t"] == 50 and temporal[f"{z}/z2/air_t"] == 45  # NaN samples left out
    assert temporal[f"{z}/z1/vpd"] == 50
    assert temporal[f"{z}/z1/vpd_target"] == 50 and f"{z}/z2/vpd_target" not in temporal  # unknown target
    assert temporal[f"{z}/z1/power/power_1"] == 50 and temporal[f"{z}/z1/power/power_2"] == 50
    assert temporal[f"{z}/z1/energy/power_2"] == 50
    assert temporal[f"{z}/z1/box"] == 50  # colour over time
    assert static[f"{z}/z1/box"] >= 1 and static[f"{z}/z2/box"] >= 1
    assert temporal["/facility/fac/alarms"] == 2
    assert n_bp == 1
    assert s.samples[f"{z}/z2/air_t"] == 45


def test_energy_integrates_power_held_to_the_next_time(tmp_path):
    from rerun.chunk import RrdReader

    fr = small_frames()
    s = write_rrd(fr, tmp_path / "e.rrd")
    vals = []
    for ch in RrdReader(s.path).stream():
        if ch.entity_path == "/facility/fac/zone/z1/energy/power_2" and not ch.is_static:
            rb = ch.to_record_batch()
            col = [c for c in rb.schema.names if c.endswith("scalars")][0]
            vals += [x[0] for x in rb.column(col).to_pylist()]
    assert len(vals) == 50
    # 200 W for 49 minutes = 200 * 49 * 60 J = 0.16333 kWh
    assert vals[0] == 0.0 and vals[-1] == pytest.approx(200 * 49 * 60 / 3.6e6)


def test_bad_output_paths_are_refused(tmp_path):
    with pytest.raises(ValueError, match="ending in .rrd"):
        write_rrd(small_frames(), tmp_path / "out.txt")
    with pytest.raises(ValueError, match="existing folder"):
        write_rrd(small_frames(), tmp_path / "missing" / "out.rrd")


def test_frames_from_mcap_match_the_file(tmp_path):
    path = tmp_path / "a.mcap"
    written = write_sample_telemetry(path, facility_id="fac", zones=["z2", "z1"], t0_ns=T0, n=120, nan_every=5)
    fr = frames_from_mcap(path)
    assert fr.zone_ids == ["z1", "z2"] and fr.n == 120
    for z, (t, v) in written.items():
        assert np.array_equal(fr.t_ns, t)
        for i, (name, *_rest) in enumerate(SAMPLE_POINTS):
            np.testing.assert_array_equal(fr.points[(z, name)], v[:, i].astype(np.float64))
    t, v = written["z1"]
    np.testing.assert_allclose(fr.values["air_t"][:, 0], np.nanmean(v[:, :2].astype(float), axis=1), rtol=1e-12)
    assert fr.quality["air_t"].dtype == np.uint8
    window = frames_from_mcap([path], start_ns=T0 + 600 * 10**9, end_ns=T0 + 1200 * 10**9)
    assert window.n == 60 and window.t_ns[0] == T0 + 600 * 10**9


def test_frames_from_mcap_refuses_mixed_facilities_and_missing_files(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_sample_telemetry(a, facility_id="f1", zones=["z"], t0_ns=T0, n=5)
    write_sample_telemetry(b, facility_id="f2", zones=["z"], t0_ns=T0, n=5)
    with pytest.raises(FramesError, match="expected files of one facility 'f1', found 'f2'"):
        frames_from_mcap([a, b])
    with pytest.raises(FramesError, match="no file at"):
        frames_from_mcap([tmp_path / "none.mcap"])
    with pytest.raises(FramesError, match="at least one"):
        frames_from_mcap([])


def test_vpd_targets_follow_the_recipe_day_and_night():
    spec = load_facility(SMALL)
    zones = [z.id for z in spec.zones]
    t = T0 + np.arange(0, 24 * 3600, 600, dtype=np.int64) * 10**9
    tgt = vpd_targets(spec, zones, t, cycle_start_ns=T0)
    assert tgt.shape == (t.size, len(zones))
    for j, z in enumerate(spec.zones):
        if z.recipe is None:
            assert np.isnan(tgt[:, j]).all()
            continue
        rec = spec.recipes[z.recipe]
        stage = rec.stage_at(z.crop.day_at_start % rec.cycle_days)
        allowed = {stage.vpd_day_kpa, stage.vpd_night_kpa}
        assert set(np.unique(tgt[:, j])) <= allowed
        if stage.vpd_day_kpa != stage.vpd_night_kpa and 0 < stage.photoperiod_h < 24:
            day_share = np.mean(tgt[:, j] == stage.vpd_day_kpa)
            assert day_share == pytest.approx(stage.photoperiod_h / 24, abs=0.01)


def test_zone_boxes_from_the_twin_layout_and_power_per_class():
    spec = load_facility(SMALL)
    zones = [z.id for z in spec.zones]
    boxes = zone_boxes(zones + ["extra"], spec)
    from twin.scene.facility import layout_from_facility

    zl = {z.name: z for z in layout_from_facility(spec).zones}
    c, h = boxes[zones[0]]
    assert h == pytest.approx((zl[zones[0]].length_m / 2, zl[zones[0]].width_m / 2, zl[zones[0]].height_m / 2))
    assert "extra" in boxes  # not in the spec: placed on the grid
    n = 4
    fr = Frames(facility_id=spec.id, t_ns=T0 + np.arange(n), zone_ids=zones, values={},
                points={(zones[1], f"power_{k}"): np.full(n, 100.0 * k) for k in range(1, 9)})
    by_class = power_by_class(fr, zones[1], spec)
    assert set(by_class) <= {"lights", "cooling", "heating", "dehum", "humidifier", "fans", "pump"}
    total = sum(v[0] for v in by_class.values())
    assert total == pytest.approx(sum(100.0 * k for k in range(1, 9)))  # every clamp's reading is shared out
    assert set(power_by_class(fr, zones[1])) == {f"power_{k}" for k in range(1, 9)}  # no spec: per circuit


def test_export_cli_writes_a_recording_from_mcap(tmp_path):
    path = tmp_path / "a.mcap"
    write_sample_telemetry(path, facility_id="fac", zones=["z1"], t0_ns=T0, n=60)
    out = tmp_path / "o.rrd"
    r = CliRunner().invoke(app, ["rerun", "--facility", "fac", "--from", "2025-06-02T00:00:00Z",
                                 "--to", "2025-06-02T01:00:00Z", "--out", str(out), "--mcap", str(path)])
    assert r.exit_code == 0, r.output
    assert "60 times x 1 zones" in r.output
    temporal, _, _ = read_rrd(out)
    assert temporal["/facility/fac/zone/z1/air_t"] == 60


@pytest.mark.parametrize("args, message", [
    (["--from", "yesterday"], "expected an ISO 8601 date-time"),
    (["--to", "2025-06-01T00:00:00Z"], "expected a time after --from"),
    (["--out", "o.txt"], "ending in .rrd"),
    (["--facility", "other"], "expected files of facility 'other', found 'fac'"),
])
def test_export_cli_names_the_bad_option(tmp_path, args, message):
    path = tmp_path / "a.mcap"
    write_sample_telemetry(path, facility_id="fac", zones=["z1"], t0_ns=T0, n=5)
    base = {"--facility": "fac", "--from": "2025-06-02T00:00:00Z", "--to": "2025-06-02T01:00:00Z",
            "--out": str(tmp_path / "o.rrd")}
    base.update(dict(zip(args[::2], args[1::2])))
    argv = ["rerun", *[x for kv in base.items() for x in kv], "--mcap", str(path)]
    r = CliRunner().invoke(app, argv)
    assert r.exit_code == 2
    assert message in " ".join(r.output.split())
    assert not (tmp_path / "o.rrd").exists()


def test_blueprint_has_the_3d_view_a_panel_per_quantity_and_the_alarm_log(tmp_path):
    from rerun.chunk import RrdReader

    s = write_rrd(small_frames(), tmp_path / "bp.rrd")
    r = RrdReader(s.path)
    views = set()
    for ch in r.stream(store=r.blueprints()[0]):
        rb = ch.to_record_batch()
        if "ViewBlueprint:class_identifier" in rb.schema.names:
            views.add((rb.column("ViewBlueprint:class_identifier").to_pylist()[0][0],
                       rb.column("ViewBlueprint:display_name").to_pylist()[0][0]))
    titles = dict(PANEL_QUANTITIES)
    assert views == {("3D", "Facility"), ("TextLog", "Alarms"), ("TimeSeries", titles["air_t"]),
                     ("TimeSeries", titles["vpd"]), ("TimeSeries", titles["power"]),
                     ("TimeSeries", titles["energy"])}
