"""The live agent driven by the twin (``TwinSource``): values = an independent run of the same
environment and controller, held for 1 s samples across blocks and episodes; recipes change the
controller; telemetry reaches a real Zenoh subscriber on loopback.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from twin.control.select import make_controller
from twin.edge.cli import build_agent
from twin.edge.sources import TWIN_BLOCK_S, TwinSource
from twin.errors import SimulationError
from twin.sim.env import FacilityEnv
from twin.spec.load import load_facility
from twin.telemetry.schema import decode_zone_sample

SPEC = Path(__file__).resolve().parents[2] / "datasets" / "facilities" / "small-indoor-farm.toml"
NS = 1_000_000_000
T0 = 1_748_736_000 * NS  # 2025-06-01T00:00:00Z


@pytest.fixture(scope="module")
def fac():
    return load_facility(SPEC)


@pytest.fixture(scope="module")
def reference(fac):
    """The same environment and controller run by hand for 30 control periods."""
    t0 = T0 / NS
    env = FacilityEnv(fac, start_utc=t0 - 60.0, days=(1800.0 + 60.0) / 86_400, seed=5, record_every_s=10.0,
                      control_period_s=60.0)
    obs, _ = env.reset()
    pol = make_controller(env)
    for _ in range(env.n_control):
        obs, *_ = env.step(pol.act(obs))
    return env.results()


def test_values_are_the_twin_state_held_for_one_second_samples(fac, reference):
    # the same episode length: the generated weather depends on it
    src = TwinSource(fac, t0_ns=T0, seed=5, episode_days=1800.0 / 86_400)
    t_phys = reference["time_s"]
    zones = [z.id for z in fac.zones]
    checked = 0
    for k in range(0, 1500, 7):  # crosses the 600 s block boundaries
        t = T0 + k * NS
        got = src.next_sample(t)
        i = int(np.searchsorted(t_phys, t / NS + 1e-9, side="right")) - 1
        assert t_phys[i] <= t / NS < t_phys[i] + 10.0
        for zi, z in enumerate(zones):
            pts = list(src.points[z])
            col = {p.point: j for j, p in enumerate(pts)}
            assert got[z][col["air_t_1"]] == pytest.approx(reference["t_air_c"][i, zi], abs=1e-9)
            assert got[z][col["air_rh_2"]] == pytest.approx(reference["rh_pct"][i, zi], abs=1e-9)
            assert got[z][col["co2_1"]] == pytest.approx(reference["co2_ppm"][i, zi], abs=1e-9)
            if "vwc_1" in col:
                assert got[z][col["vwc_1"]] == pytest.approx(100.0 * reference["vwc_m3_m3"][i, zi], abs=1e-9)
            # all CT clamps together measure the zone's electric power: the energy meters' increment
            if i > 0:
                e = sum(reference[k][:, zi] for k in ("e_lights_kwh", "e_cooling_kwh", "e_dehum_kwh",
                                                     "e_humidifier_kwh", "e_fans_kwh", "e_pump_kwh",
                                                     "e_heating_kwh"))
                p_ref = (e[i] - e[i - 1]) * 3.6e6 / 10.0
                p = sum(got[z][j] for n, j in col.items() if n.startswith("power_"))
                assert p == pytest.approx(p_ref, rel=1e-9, abs=1e-6)
            checked += 1
    assert checked > 600
    assert TWIN_BLOCK_S == 600.0


def test_episodes_chain_without_a_jump(fac):
    src = TwinSource(fac, t0_ns=T0, seed=5, episode_days=0.02)  # 1728 s episodes
    col = [p.point for p in src.points["grow-a"]].index("air_t_1")
    t = [src.next_sample(T0 + k * NS)["grow-a"][col] for k in range(1700, 1760)]
    assert np.max(np.abs(np.diff(t))) < 0.3  # K per second: no restart transient at 1728 s
    with pytest.raises(SimulationError, match="before the start"):
        src.next_sample(T0 - NS)


def test_recipe_for_the_crop_changes_the_controller(fac):
    base = TwinSource(fac, t0_ns=T0, seed=5)
    rich = TwinSource(fac, t0_ns=T0, seed=5)
    rec = next(iter(fac.recipes.values()))
    stages = [s.model_copy(update={"co2_ppm": 1500.0}) for s in rec.stages]
    rich.apply_recipe(rec.model_copy(update={"id": "lettuce-co2-1500", "stages": stages}))
    assert rich.recipe_log == ["lettuce-co2-1500"]
    col = [p.point for p in base.points["grow-a"]].index("co2_1")
    t = T0 + 3000 * NS
    assert rich.next_sample(t)["grow-a"][col] > base.next_sample(t)["grow-a"][col] + 100.0
    with pytest.raises(SimulationError, match="expected a crop among"):
        rich.apply_recipe(rec.model_copy(update={"id": "tomato-x", "crop": "tomato"}))


def test_build_agent_uses_the_twin_by_default(fac, tmp_path):
    agent = build_agent(SPEC, buffer_dir=tmp_path, t0_ns=T0, seed=5)
    try:
        assert isinstance(agent.source, TwinSource)
        for _ in range(3):
            agent.step()
        z = "grow-a"
        col = [p.name for p in agent.zones[z]].index("air_t_1")
        truth = agent.source.next_sample(T0)[z][col]
        msgs = [decode_zone_sample(m) for _, m in agent.buffer.query(zone=z)]
        assert len(msgs) == 3
        assert abs(float(msgs[0].values[col]) - truth) < 2.5 * 0.1 + 0.01  # Table I: ±0.1 K
    finally:
        agent.close()


@pytest.mark.network
def test_twin_telemetry_reaches_a_zenoh_subscriber(tmp_path, free_port):
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    port = free_port()
    agent = build_agent(SPEC, buffer_dir=tmp_path, t0_ns=T0, seed=5, speed=20.0,
                        listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    got: list = []
    agent.start()
    sess = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        sub = sess.declare_subscriber(f"canopy/{agent.facility_id}/grow-a/telemetry",
                                      lambda smp: got.append(decode_zone_sample(smp.payload.to_bytes())))
        time.sleep(1.0)  # let the subscription propagate
        agent.run(duration_s=1.5)
        time.sleep(0.3)
        sub.undeclare()
    finally:
        sess.close()
        agent.close()
    assert len(got) >= 5
    seqs = [g.sequence for g in got]
    assert np.all(np.diff(seqs) == 1)
    assert all(g.values.size == len(agent.zones["grow-a"]) for g in got)


def test_writer_first_sequence_and_buffer_segments_continue_the_numbers(tmp_path):
    from twin.edge.buffer import EdgeBufferError, RollingBuffer
    from twin.telemetry import TelemetryFormatError, TelemetryWriter, open_telemetry
    from twin.telemetry.schema import PointInfo

    pts = [PointInfo(index=i, name=f"p_{i}", quantity="x", unit="1") for i in range(50)]
    with TelemetryWriter(tmp_path / "w.mcap", facility_id="f", fleet="", seed=0, generator_version="t") as w:
        w.add_zone("z", pts, first_sequence=41)
        w.write_block("z", T0 + np.arange(3) * NS, np.zeros((3, 50), dtype=np.float32))
        with pytest.raises(TelemetryFormatError, match="first_sequence: expected an integer >= 0, found -1"):
            w.add_zone("y", pts, first_sequence=-1)
    with open_telemetry(tmp_path / "w.mcap") as f:
        assert f.read_zone_batch("z").sequence.tolist() == [41, 42, 43]

    buf = RollingBuffer(tmp_path / "buf", facility_id="f", zones={"z": pts}, max_bytes=1 << 22, segment_bytes=40_000)
    rng = np.random.default_rng(0)
    for k in range(600):
        v = rng.standard_normal(50).astype(np.float32)
        buf.append("z", t_ns=T0 + k * NS, sequence=k, values=v, quality=np.zeros(50, dtype=np.uint8), message=b"x" * 200)
    with pytest.raises(EdgeBufferError, match="expected the next sequence number 600, found 602"):
        buf.append("z", t_ns=T0 + 600 * NS, sequence=602, values=v, quality=np.zeros(50, dtype=np.uint8), message=b"x")
    buf.close()
    seqs = []
    for seg in buf.segments:
        with open_telemetry(seg) as f:
            seqs += f.read_zone_batch("z").sequence.tolist()
    assert len(buf.segments) >= 2
    assert seqs == list(range(600))
