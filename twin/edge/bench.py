"""``canopy bench edge``: CPU cost of many live agents in one process (target: 30 agents at 1 Hz,
1,800 points each, on at most one core).

The synthetic figure (:func:`twin.edge.workload.run_benchmark`, ``live_agents_*`` keys): each
agent has 30 zones of 60 Table I points (4 air T, 4 RH, 2 CO2, 2 PPFD, 8 VWC, 8 substrate
EC, 8 substrate T, 2 + 2 solution EC/pH, 4 flow, 1 dp, 13 power, 2 leaf T = 60), seeded sensor
models with faults, :class:`twin.edge.sources.DiurnalSource` true values, publication on a real
Zenoh session (isolated peer: nobody subscribes, so this measures the agent's side) and the
rolling MCAP buffer on disk (1 MiB segments, 128 KiB chunks, so zstd compression of chunks
runs during the measurement as it would in steady state). CPU time is the process's user + system time over the run
(``psutil.Process().cpu_times()``, all threads, Zenoh's included) divided by wall time.

The twin-driven figure (:func:`run_twin_benchmark`, ``twin_*`` keys) runs the agents of a fleet
file's facilities (default ``datasets/fleets/paper-fleet.toml``: the paper's 32 facilities, 10-30
zones and 300-1,800 Table I points each, 18,090 points in all) as ``canopy edge launch`` builds
them: each driven by its facility's twin under its controller
(:class:`twin.edge.sources.TwinSource`), with the facility's Table I points, seeded sensors and
faults, at 1 Hz real time on one isolated Zenoh session. The twin computes its physics in blocks
of :data:`twin.edge.sources.TWIN_BLOCK_S` (600) simulated seconds, so a run of seconds holds at
most one block per agent, at its first sample: the benchmark therefore computes each agent's
first block before the measured run, times each twin's next block after it
(``twin_physics_cpu_s_per_block``, process CPU, summed over the agents) and reports the steady state as the measured run's CPU rate (sampling,
sensors, encoding, publishing, buffering: ``twin_run_cpu_cores``) plus the physics amortised over
its block (``twin_physics_cpu_cores`` = sum of the block CPU / 600 s), ``twin_agents_cpu_cores``
= both.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import psutil
import typer

from twin.edge.agent import MultiAgentLauncher
from twin.edge.workload import run_benchmark
from twin.figures import emit


def run_twin_benchmark(*, seconds: float = 20.0, fleet: str | Path | None = None) -> dict[str, Any]:
    """The twin-driven figure: the fleet's facilities' agents, each driven by its twin, at 1 Hz.

    Returns
    -------
    dict
        ``twin_agents_cpu_cores`` (steady state: ``twin_run_cpu_cores + twin_physics_cpu_cores``),
        ``twin_run_cpu_cores`` (CPU s per wall s of the measured run, all threads),
        ``twin_physics_cpu_cores`` (the twins' block CPU amortised over the block's 600 s),
        ``twin_physics_cpu_s_per_block`` (sum over the agents), ``twin_n_agents``,
        ``twin_points`` (all agents), ``twin_points_per_s``, ``twin_wall_s``, ``twin_cpu_s``,
        ``twin_setup_s`` (building the twins: wall), ``twin_fleet``.
    """
    from twin.edge.cli import build_agent
    from twin.edge.sources import TWIN_BLOCK_S
    from twin.spec.fleet import load_fleet
    from twin.spec.load import DATA_DIR

    path = Path(fleet) if fleet is not None else DATA_DIR.parent / "fleets" / "paper-fleet.toml"
    fl = load_fleet(path)
    proc = psutil.Process()
    t0 = time.time_ns() // 1_000_000_000 * 1_000_000_000
    with tempfile.TemporaryDirectory(prefix="canopy-edge-twin-bench-") as d:
        w_setup = time.monotonic()
        agents = [build_agent(e.facility, buffer_dir=Path(d) / e.facility.id, t0_ns=t0, seed=e.seed, fleet=fl.name,
                              buffer_max_bytes=64 * 1024 * 1024) for e in fl.entries]
        setup = time.monotonic() - w_setup
        for a in agents:  # each twin's first block, before the measured run
            a.source.next_sample(a.t0_ns)
        launcher = MultiAgentLauncher(agents)
        try:
            launcher.start()
            c0 = proc.cpu_times()
            w0 = time.monotonic()
            launcher.run(duration_s=min(seconds, TWIN_BLOCK_S - 10.0))  # within the first block
            wall = time.monotonic() - w0
            c1 = proc.cpu_times()
            cpu = (c1.user - c0.user) + (c1.system - c0.system)
            points = sum(a.samples_taken * sum(len(p) for p in a.zones.values()) for a in agents)
            block_cpu = 0.0
            for a in agents:  # each twin's next block (600 s of physics, controller, truth mapping), timed
                c = time.process_time()
                a.source.next_sample(a.t0_ns + int(TWIN_BLOCK_S) * 1_000_000_000)
                block_cpu += time.process_time() - c
        finally:
            launcher.close()
    run_cores = cpu / wall
    physics_cores = block_cpu / TWIN_BLOCK_S
    return {
        "twin_agents_cpu_cores": run_cores + physics_cores,
        "twin_run_cpu_cores": run_cores,
        "twin_physics_cpu_cores": physics_cores,
        "twin_physics_cpu_s_per_block": block_cpu,
        "twin_n_agents": len(agents),
        "twin_points": sum(sum(len(p) for p in a.zones.values()) for a in agents),
        "twin_points_per_s": points / wall,
        "twin_wall_s": wall,
        "twin_cpu_s": cpu,
        "twin_setup_s": setup,
        "twin_fleet": path.name,
    }


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    seconds: float = typer.Option(20.0, "--seconds", help="wall seconds to run the agents"),
    agents: int = typer.Option(30, "--agents", help="number of agents"),
    zones: int = typer.Option(30, "--zones", help="zones per agent (60 points each)"),
    twin_fleet: Path = typer.Option(None, "--twin-fleet", help="fleet file of the twin-driven figure "
                                    "(default datasets/fleets/paper-fleet.toml: 32 facilities, 18,090 points)"),
    twin: bool = typer.Option(True, "--twin/--no-twin", help="also measure the twin-driven figure"),
) -> None:
    """Live agents: CPU cores used by AGENTS agents at 1 Hz with ZONES x 60 points each in one
    process, driven by the synthetic diurnal source (target: 30 agents x 1,800 points on at
    most one core); beside it the twin-driven figure (twin_*): the fleet's facilities' agents,
    each driven by its twin under its controller, at 1 Hz."""
    fig = run_benchmark(seconds=seconds, n_agents=agents, zones_per_agent=zones)
    notes = ["CPU = process user+system time (all threads, Zenoh's included) / wall time",
             "live_agents_*: synthetic diurnal source (no physics)"]
    if twin:
        fig.update(run_twin_benchmark(seconds=seconds, fleet=twin_fleet))
        notes.append("twin_*: each agent driven by its facility's twin; twin_agents_cpu_cores = the measured "
                     "run's rate + the twin's 600 s physics block CPU amortised over the block")
    emit("canopy bench edge", fig, json_out=json_out, notes=notes)
