"""The synthetic live-agent workload: many agents in one process, driven by
:class:`twin.edge.sources.DiurnalSource` (``canopy bench edge`` and ``canopy bench fleet``).

Each agent has zones of 60 Table I points (:data:`BENCH_COUNTS`), seeded sensor models with
faults, publication on a real Zenoh session (isolated peer: nobody subscribes, so this measures
the agent's side) and the rolling MCAP buffer on disk (1 MiB segments, 128 KiB chunks, so zstd
compression of chunks runs during the measurement as it would in steady state). CPU time is the
process's user + system time over the run (``psutil.Process().cpu_times()``, all threads,
Zenoh's included) divided by wall time.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

from twin.edge.agent import EdgeAgent, MultiAgentLauncher
from twin.edge.sources import DiurnalSource
from twin.sensors.faults import draw_fault_schedule
from twin.sensors.measurement import point_infos
from twin.sensors.simulate import SensorSimulator
from twin.spec.sensors import SensorCounts, sensor_points

__all__ = ["BENCH_COUNTS", "make_agents", "run_benchmark"]

BENCH_COUNTS = dict(air_t=4, air_rh=4, co2=2, ppfd=2, vwc=8, sub_ec=8, sub_t=8, sol_ec=2,
                    sol_ph=2, flow=4, dp=1, power=13, leaf_t=2)


def make_agents(
    *, n_agents: int, zones_per_agent: int, buffer_root: Path, speed: float = 1.0, seed: int = 0
) -> list[EdgeAgent]:
    """``n_agents`` synthetic agents of ``zones_per_agent`` zones of 60 points each."""
    pts = sensor_points(SensorCounts(**BENCH_COUNTS))  # type: ignore[arg-type]
    t0 = time.time_ns() // 1_000_000_000 * 1_000_000_000
    agents = []
    for a in range(n_agents):
        fid = f"bench-{a:03d}"
        zones = {f"z{z:02d}": pts for z in range(zones_per_agent)}
        sensors = {
            z: SensorSimulator(p, zone_id=z, seed=seed + a, faults=draw_fault_schedule(
                zone_id=z, points=p, start_ns=t0, end_ns=t0 + 86_400 * 1_000_000_000, seed=seed + a))
            for z, p in zones.items()
        }
        agents.append(EdgeAgent(
            fid, {z: point_infos(p) for z, p in zones.items()}, DiurnalSource(zones),
            buffer_dir=buffer_root / fid, buffer_max_bytes=64 * 1024 * 1024,
            segment_bytes=1024 * 1024, speed=speed,
            t0_ns=t0, sensors=sensors, seed=seed + a,
        ))
    return agents


def run_benchmark(*, seconds: float = 20.0, n_agents: int = 30, zones_per_agent: int = 30) -> dict[str, Any]:
    """Run ``n_agents`` agents at 1 Hz for ``seconds`` of wall time and measure CPU.

    Returns
    -------
    dict
        ``live_agents_cpu_cores`` (CPU seconds per wall second, all threads),
        ``n_agents``, ``points_per_agent``, ``wall_s``, ``cpu_s``, ``zone_samples``,
        ``points_per_s``, ``close_cpu_s`` (closing the buffers: last chunks, summaries; not
        in the rate), ``buffer_bytes`` (segments on disk after close; each segment carries
        ~0.3 MB of point catalogues in its channel records and summary, so short runs are
        dominated by it).
    """
    proc = psutil.Process()
    with tempfile.TemporaryDirectory(prefix="canopy-edge-bench-") as d:
        agents = make_agents(n_agents=n_agents, zones_per_agent=zones_per_agent, buffer_root=Path(d))
        launcher = MultiAgentLauncher(agents)
        try:
            launcher.start()
            c0 = proc.cpu_times()
            w0 = time.monotonic()
            launcher.run(duration_s=seconds)
            wall = time.monotonic() - w0
            c1 = proc.cpu_times()
            cpu = (c1.user - c0.user) + (c1.system - c0.system)
            samples = sum(a.samples_taken for a in agents)
            points = sum(a.samples_taken * sum(len(p) for p in a.zones.values()) for a in agents)
        finally:
            launcher.close()
        c2 = proc.cpu_times()
        close_cpu = (c2.user - c1.user) + (c2.system - c1.system)
        buffered = sum(f.stat().st_size for f in Path(d).rglob("*.mcap"))
    return {
        "live_agents_cpu_cores": cpu / wall,
        "n_agents": n_agents,
        "points_per_agent": zones_per_agent * sum(BENCH_COUNTS.values()),
        "wall_s": wall,
        "cpu_s": cpu,
        "zone_samples": samples * zones_per_agent,
        "points_per_s": points / wall,
        "close_cpu_s": close_cpu,
        "buffer_bytes": buffered,
    }
