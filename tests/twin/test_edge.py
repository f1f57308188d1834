"""In-process tests of the edge agent: buffer policy, history bytes, guardrails, recipe cache.

These run on an isolated Zenoh session (no endpoints, no scouting: no sockets); the two-process
tests over loopback are in ``test_edge_live.py``.
"""

from __future__ import annotations

import copy
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest

from twin.edge import (
    EdgeAgent,
    EdgeBufferError,
    Guardrails,
    MultiAgentLauncher,
    RollingBuffer,
    build_agent,
    check_recipe,
)
from twin.errors import SimulationError
from twin.sensors import SensorSimulator, point_infos
from twin.spec.recipe import Recipe
from twin.spec.sensors import SensorCounts, sensor_points
from twin.telemetry.reader import open_telemetry
from twin.telemetry.schema import QUALITY_MISSING, PointInfo, decode_zone_sample, encode_zone_sample
from twin.telemetry.validate import check_file

NS = 1_000_000_000
T0 = 1_780_000_000 * NS


def recipe_dict(**stage_overrides: object) -> dict:
    stage = {
        "name": "grow", "duration_days": 30, "vpd_day_kpa": 0.9, "vpd_night_kpa": 0.6,
        "t_min_c": 20.0, "t_max_c": 24.0, "rh_min_pct": 55.0, "rh_max_pct": 80.0,
        "photoperiod_h": 16.0, "ppfd_umol_m2_s": 250.0, "co2_ppm": 900.0, "ec_ms_cm": 1.6,
        "irrigation": {"events_per_day": 6, "volume_l_m2": 1.0},
    }
    stage.update(stage_overrides)
    return {"id": "lettuce-a", "crop": "lettuce", "stages": [stage]}


class SineSource:
    """Deterministic test source: point j of zone z is 20 + j + sin(2π t / 600 s)."""

    def __init__(self, zones: dict[str, int]) -> None:
        self.n = zones
        self.recipes: list[Recipe] = []

    def next_sample(self, t_ns: int) -> dict[str, np.ndarray]:
        s = math.sin(2 * math.pi * (t_ns % (600 * NS)) / (600 * NS))
        return {z: 20.0 + np.arange(n) + s for z, n in self.n.items()}

    def apply_recipe(self, recipe: Recipe) -> None:
        self.recipes.append(recipe)


def catalogue(n: int) -> list[PointInfo]:
    return [PointInfo(index=i, name=f"p_{i}", quantity="air_t", unit="degC") for i in range(n)]


def make_agent(tmp: Path, *, max_bytes: int = 4 * 1024 * 1024, segment_bytes: int | None = None,
               zones: dict[str, int] | None = None, facility_id: str = "fac-a",
               catalogues: dict[str, list[PointInfo]] | None = None, **kw: object) -> tuple[EdgeAgent, SineSource]:
    zones = zones or {"z1": 8, "z2": 5}
    src = SineSource(zones)
    cats = catalogues or {z: catalogue(n) for z, n in zones.items()}
    agent = EdgeAgent(facility_id, cats, src, buffer_dir=tmp,
                      buffer_max_bytes=max_bytes, segment_bytes=segment_bytes, t0_ns=T0, **kw)  # type: ignore[arg-type]
    return agent, src


# ------------------------------------------------------------------ buffer and history


def test_buffer_history_is_byte_identical_with_continuous_sequences(tmp_path: Path) -> None:
    agent, _ = make_agent(tmp_path, max_bytes=1 << 20, segment_bytes=8192)
    sent: dict[str, list[bytes]] = {"z1": [], "z2": []}
    orig = agent.buffer.append

    def spy(zone_id, **kw):  # record what the agent publishes
        sent[zone_id].append(kw["message"])
        return orig(zone_id, **kw)

    agent.buffer.append = spy  # type: ignore[method-assign]
    for _ in range(600):
        agent.step()
    assert len(agent.buffer.segments) >= 3, "expected several closed segments"
    for z, n in (("z1", 8), ("z2", 5)):
        got = [m for _, m in agent.buffer.query(zone=z)]
        assert got == sent[z]
        samples = [decode_zone_sample(m) for m in got]
        assert [s.sequence for s in samples] == list(range(600))
        assert [s.t_ns for s in samples] == [T0 + i * NS for i in range(600)]
        # the message is what the telemetry encoder makes of the source's values
        assert got[7] == encode_zone_sample(facility_id="fac-a", zone_id=z, t_ns=T0 + 7 * NS, sequence=7,
                                            values=20.0 + np.arange(n) + math.sin(2 * math.pi * ((T0 + 7 * NS) % (600 * NS)) / (600 * NS)))
    sub = [decode_zone_sample(m).sequence for _, m in agent.buffer.query(zone="z1", start_ns=T0 + 100 * NS, end_ns=T0 + 250 * NS)]
    assert sub == list(range(100, 250))
    agent.close()
    for seg in agent.buffer.segments:
        assert [p for p in check_file(seg) if p.severity == "error"] == []


def test_buffer_rollover_drops_oldest_segment_and_logs_it(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    max_bytes = 64 * 1024
    agent, _ = make_agent(tmp_path, max_bytes=max_bytes, segment_bytes=8192, zones={"z1": 200})
    with caplog.at_level(logging.WARNING, logger="twin.edge.buffer"):
        for _ in range(1500):
            agent.step()
            assert agent.buffer.total_bytes <= max_bytes + 8192
    drops = [r for r in caplog.records if "dropped oldest buffer segment" in r.getMessage()]
    assert drops and len(drops) == len(agent.buffer.dropped_segments)
    first_dropped = agent.buffer.dropped_segments[0]
    assert first_dropped.name == "fac-a_00000000.mcap" and first_dropped.name in drops[0].getMessage()
    assert not first_dropped.exists()
    kept = sorted(p.name for p in tmp_path.glob("*.mcap"))
    assert kept == [p.name for p in agent.buffer.segments]
    # what remains is a contiguous tail of the sequence, ending at the last sample
    seqs = [decode_zone_sample(m).sequence for _, m in agent.buffer.query(zone="z1")]
    assert seqs == list(range(seqs[0], 1500)) and seqs[0] > 0
    agent.close()


def test_restart_adopts_segments_and_continues_sequences(tmp_path: Path) -> None:
    agent, _ = make_agent(tmp_path, segment_bytes=8192)
    for _ in range(50):
        agent.step()
    agent.close()
    (tmp_path / "fac-a_00000099.mcap.part").write_bytes(b"\x89MCAP0\r\n")  # a crash leftover
    again, _ = make_agent(tmp_path, segment_bytes=8192)
    assert again.sequence == {"z1": 50, "z2": 50}
    assert not (tmp_path / "fac-a_00000099.mcap.part").exists()
    again.step()
    seqs = [decode_zone_sample(m).sequence for _, m in again.buffer.query(zone="z2")]
    assert seqs == list(range(51))
    again.close()


def test_buffer_argument_checks(tmp_path: Path) -> None:
    with pytest.raises(EdgeBufferError, match="max_bytes: expected >="):
        RollingBuffer(tmp_path, facility_id="f", zones={"z": catalogue(2)}, max_bytes=100)
    with pytest.raises(EdgeBufferError, match="segment_bytes: expected within"):
        RollingBuffer(tmp_path, facility_id="f", zones={"z": catalogue(2)}, max_bytes=1 << 20, segment_bytes=1 << 20)
    b = RollingBuffer(tmp_path, facility_id="f", zones={"z": catalogue(2)}, max_bytes=1 << 20)
    with pytest.raises(EdgeBufferError, match="zone 'q': expected one of"):
        list(b.query(zone="q"))


def test_source_shape_errors_say_expected_and_found(tmp_path: Path) -> None:
    agent, src = make_agent(tmp_path)
    src.n["z1"] = 3
    with pytest.raises(SimulationError, match=r"zone 'z1': expected 8 values, found shape \(3,\)"):
        agent.step()
    agent.close()


# ------------------------------------------------------------------ sensors and faults in the agent


def test_agent_publishes_sensor_readings_and_writes_fault_labels(tmp_path: Path) -> None:
    from twin.sensors import Fault

    pts = sensor_points(SensorCounts(air_t=2, air_rh=2, co2=1, ppfd=0, vwc=0, sub_ec=0, sub_t=0, flow=0, power=0))
    fault = Fault(fault_id="d1", kind="dropout", zone_id="z1", start_ns=T0 + 10 * NS, end_ns=T0 + 20 * NS,
                  points=("co2_1",))
    sim = SensorSimulator(pts, zone_id="z1", seed=1, faults=[fault])
    agent, _ = make_agent(tmp_path, zones={"z1": len(pts)}, catalogues={"z1": point_infos(pts)},
                          sensors={"z1": sim}, fault_labels=[fault.to_label()])
    for _ in range(30):
        agent.step()
    live = [m for _, m in agent.buffer.query(zone="z1")]  # open segment: the published bytes
    agent.close()
    from_file = [m for _, m in agent.buffer.query(zone="z1")]  # closed segment, re-encoded
    assert from_file == live  # byte-identical, NaN dropouts and quality flags included
    msgs = [decode_zone_sample(m) for m in from_file]
    assert all(m.quality[4] == QUALITY_MISSING for m in msgs[10:20])
    co2 = np.array([m.values[4] for m in msgs])
    assert np.isnan(co2[10:20]).all() and not np.isnan(co2[:10]).any() and not np.isnan(co2[20:]).any()
    t_air = np.array([m.values[0] for m in msgs])
    assert np.allclose(t_air * 100, np.round(t_air * 100), atol=1e-3)  # Modbus 0.01 degC registers
    (seg,) = agent.buffer.segments
    tf = open_telemetry(seg)
    try:
        assert [f.fault_id for f in tf.faults] == ["d1"]
    finally:
        tf.close()


# ------------------------------------------------------------------ guardrails and recipes


def test_check_recipe_accepts_valid_and_rejects_with_reasons() -> None:
    ok = check_recipe(json.dumps(recipe_dict()).encode())
    assert ok.accepted and ok.reason == "ok" and ok.recipe_id == "lettuce-a"
    hot = check_recipe(recipe_dict(t_min_c=22.0, t_max_c=38.0))
    assert not hot.accepted and hot.recipe_id == "lettuce-a"
    assert "t_max_c expected <= 35.0" in hot.reason and "found 38.0" in hot.reason
    co2 = check_recipe(recipe_dict(co2_ppm=1800.0))
    assert not co2.accepted and "co2_ppm expected <= 1500.0" in co2.reason
    bad = check_recipe(b"{not json")
    assert not bad.accepted and bad.recipe_id is None and "unparseable" in bad.reason
    schema = check_recipe(recipe_dict(vpd_day_kpa=2.9))
    assert not schema.accepted and "invalid recipe" in schema.reason and "not reachable" in schema.reason
    ack = hot.ack(facility_id="fac-a", t_ns=5)
    assert ack == {"accepted": False, "reason": hot.reason, "recipe_id": "lettuce-a", "facility_id": "fac-a", "t_ns": 5}


def test_l3_guardrails_bound_changes_against_the_current_recipe() -> None:
    """Paper, Table "L3 Autonomy Guardrails": T ±2 °C, RH ±5 %, irrigation ±20 %, EC ±0.3."""
    cur = Recipe.model_validate(recipe_dict())
    g = Guardrails(autonomy="L3")
    assert check_recipe(recipe_dict(t_min_c=22.0, t_max_c=26.0), current=cur, guardrails=g).accepted
    r = check_recipe(recipe_dict(t_min_c=20.0, t_max_c=26.5), current=cur, guardrails=g)
    assert not r.accepted and "t_max_c expected within ±2.0 °C of 24.0, found 26.5" in r.reason
    d = recipe_dict()
    d["stages"][0]["irrigation"]["volume_l_m2"] = 1.25
    r = check_recipe(d, current=cur, guardrails=g)
    assert not r.accepted and "within ±20% of 1.0, found 1.25" in r.reason
    assert check_recipe(recipe_dict(ec_ms_cm=1.9), current=cur, guardrails=g).accepted
    assert not check_recipe(recipe_dict(ec_ms_cm=2.0), current=cur, guardrails=g).accepted
    r = check_recipe(recipe_dict(photoperiod_h=18.0), current=cur, guardrails=g)
    assert not r.accepted and "photoperiod may not be modified" in r.reason
    d = recipe_dict()
    d["stages"].append(copy.deepcopy(d["stages"][0]) | {"name": "finish"})
    r = check_recipe(d, current=cur, guardrails=g)
    assert not r.accepted and "growth stage transitions may not be modified" in r.reason
    # an approved (L4) recipe may change the plan, within the envelope
    assert check_recipe(d, current=cur, guardrails=Guardrails(autonomy="L4")).accepted


def test_accepted_recipe_is_applied_cached_and_resumed(tmp_path: Path) -> None:
    agent, src = make_agent(tmp_path)
    d = agent.receive_recipe(json.dumps(recipe_dict()))
    assert d.accepted and [r.id for r in src.recipes] == ["lettuce-a"]
    rej = agent.receive_recipe(recipe_dict(co2_ppm=1900.0))
    assert not rej.accepted and len(src.recipes) == 1 and agent.current_recipe.id == "lettuce-a"
    agent.close()
    again, src2 = make_agent(tmp_path)
    assert again.current_recipe is not None and again.current_recipe.id == "lettuce-a"
    assert [r.id for r in src2.recipes] == ["lettuce-a"]  # edge-first: resumes the cached recipe
    again.close()


# ------------------------------------------------------------------ clock and launcher


def test_accelerated_clock_and_shared_launcher(tmp_path: Path) -> None:
    agents = [make_agent(tmp_path / f"a{i}", speed=100.0, facility_id=f"fac-{i}")[0] for i in range(3)]
    with pytest.raises(SimulationError, match="distinct facility ids"):
        MultiAgentLauncher([agents[0], agents[0]])
    launcher = MultiAgentLauncher(agents)
    try:
        launcher.run(duration_s=0.5)
    finally:
        launcher.close()
    for a in agents:  # 100 simulated seconds per wall second, 1 s samples: due at 0, 10 ms, … 490 ms
        assert a.samples_taken == 50, a.samples_taken
        assert a.published == a.samples_taken * 2  # two zones, published even with no subscriber


def test_build_agent_from_a_facility_spec(tmp_path: Path) -> None:
    spec = Path(__file__).resolve().parents[2] / "datasets" / "facilities" / "small-indoor-farm.toml"
    if not spec.exists():
        pytest.skip("the shipped facility spec is not present")
    agent = build_agent(spec, buffer_dir=tmp_path, t0_ns=T0, seed=3)
    try:
        for _ in range(5):
            agent.step()
        n = {z: len(p) for z, p in agent.zones.items()}
        for z in agent.zones:
            msgs = [decode_zone_sample(m) for _, m in agent.buffer.query(zone=z)]
            assert len(msgs) == 5 and all(m.values.size == n[z] for m in msgs)
    finally:
        agent.close()


def test_benchmark_reports_cpu_per_wall_second() -> None:
    from twin.edge.workload import run_benchmark

    r = run_benchmark(seconds=1.0, n_agents=2, zones_per_agent=3)
    assert r["n_agents"] == 2 and r["points_per_agent"] == 180  # 3 zones x 60 Table I points
    assert 1 <= r["zone_samples"] // 6 <= 2  # 1 Hz for ~1 s, 2 agents x 3 zones
    # cpu_times ticks at 10 ms, so a 1 s run of 6 zones may measure 0; the rate is cpu / wall
    assert r["cpu_s"] >= 0.0 and r["live_agents_cpu_cores"] == pytest.approx(r["cpu_s"] / r["wall_s"])
    assert r["wall_s"] == pytest.approx(1.0, abs=0.5)
    assert r["buffer_bytes"] > 0


def test_twin_driven_benchmark_runs_the_fleets_twins_and_times_their_physics() -> None:
    from twin.edge.bench import run_twin_benchmark
    from twin.spec.fleet import load_fleet
    from twin.spec.load import DATA_DIR

    fl = load_fleet(DATA_DIR.parent / "fleets" / "demo-fleet.toml")
    r = run_twin_benchmark(seconds=1.0, fleet=DATA_DIR.parent / "fleets" / "demo-fleet.toml")  # small: fast
    assert r["twin_n_agents"] == len(fl.entries) and r["twin_fleet"] == "demo-fleet.toml"
    assert r["twin_points"] == sum(len(z.sensor_points()) for e in fl.entries for z in e.facility.zones)
    assert r["twin_physics_cpu_s_per_block"] > 0  # the twins' next 600 s block was computed and timed
    assert r["twin_physics_cpu_cores"] == pytest.approx(r["twin_physics_cpu_s_per_block"] / 600.0)
    assert r["twin_agents_cpu_cores"] == pytest.approx(r["twin_run_cpu_cores"] + r["twin_physics_cpu_cores"])
    assert r["twin_run_cpu_cores"] == pytest.approx(r["twin_cpu_s"] / r["twin_wall_s"])
    assert 1 <= r["twin_points_per_s"] * r["twin_wall_s"] / r["twin_points"] <= 2  # 1 Hz for ~1 s
