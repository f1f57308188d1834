"""``canopy edge run``: one facility's live edge agent from its spec file."""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Literal, Sequence

from twin.edge.agent import DEFAULT_BUFFER_BYTES, NS_PER_S, EdgeAgent
from twin.edge.config import zenoh_config
from twin.edge.sources import DiurnalSource
from twin.sensors.faults import draw_fault_schedule
from twin.sensors.measurement import point_infos
from twin.sensors.simulate import SensorSimulator
from twin.spec.load import load_facility

log = logging.getLogger("twin.edge.cli")


def build_agent(
    facility: str | os.PathLike[str],
    *,
    buffer_dir: str | os.PathLike[str],
    speed: float = 1.0,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: Literal["peer", "client"] = "peer",
    buffer_max_bytes: int = DEFAULT_BUFFER_BYTES,
    seed: int = 0,
    fault_horizon_days: float = 1.0,
    t0_ns: int | None = None,
) -> EdgeAgent:
    """An :class:`EdgeAgent` for a facility spec: its zones' Table I points, seeded sensor models
    and faults over ``fault_horizon_days`` [day] from ``t0_ns``, the zones' recipe, driven by
    :class:`twin.edge.sources.DiurnalSource` (until the simulation environment replaces it).
    """
    fac = load_facility(Path(facility))
    t0 = time.time_ns() // NS_PER_S * NS_PER_S if t0_ns is None else int(t0_ns)
    spec_points = {z.id: z.sensor_points() for z in fac.zones}
    end = t0 + int(fault_horizon_days * 86_400 * NS_PER_S)
    sensors, labels = {}, []
    for z, pts in spec_points.items():
        faults = draw_fault_schedule(zone_id=z, points=pts, start_ns=t0, end_ns=end, seed=seed)
        sensors[z] = SensorSimulator(pts, zone_id=z, seed=seed, faults=faults)
        labels += [f.to_label() for f in faults if f.points]
    recipe_ids = [z.recipe for z in fac.zones if z.recipe]
    recipe = fac.recipes.get(recipe_ids[0]) if recipe_ids else None
    return EdgeAgent(
        fac.id, {z: point_infos(p) for z, p in spec_points.items()}, DiurnalSource(spec_points),
        session_config=zenoh_config(mode=mode, listen=listen, connect=connect),
        buffer_dir=buffer_dir, buffer_max_bytes=buffer_max_bytes, speed=speed, t0_ns=t0,
        sensors=sensors, current_recipe=recipe, fault_labels=labels, seed=seed,
    )


def run_agent_cli(
    facility: str | os.PathLike[str],
    *,
    speed: float = 1.0,
    duration_s: float | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = ("tcp/127.0.0.1:7447",),
    mode: Literal["peer", "client"] = "peer",
    buffer_dir: str | os.PathLike[str] | None = None,
    buffer_max_bytes: int = DEFAULT_BUFFER_BYTES,
    seed: int = 0,
    stop_event: threading.Event | None = None,
) -> int:
    """Run one facility's edge agent until ``duration_s`` wall seconds, a stop event or Ctrl-C.

    Parameters mirror ``canopy edge run --facility FILE --speed 60 [--duration S] [--listen EP]
    [--connect EP] [--mode peer|client] [--buffer-dir DIR] [--buffer-max-bytes N] [--seed N]``.
    The default connects to a Zenoh router on ``tcp/127.0.0.1:7447``; with none there the agent
    runs and buffers all the same. ``buffer_dir`` defaults to ``./edge-buffer/<facility id>``.

    Returns
    -------
    int
        Process exit status (0).
    """
    if buffer_dir is None:
        fac_id = load_facility(Path(facility)).id
        buffer_dir = Path("edge-buffer") / fac_id
    agent = build_agent(
        facility, buffer_dir=buffer_dir, speed=speed, listen=listen, connect=connect, mode=mode,
        buffer_max_bytes=buffer_max_bytes, seed=seed,
    )
    log.info("edge agent %s: %d zones, %d points, speed %gx, buffer %s",
             agent.facility_id, len(agent.zones), sum(len(p) for p in agent.zones.values()),
             speed, buffer_dir)
    try:
        agent.run(duration_s=duration_s, stop_event=stop_event)
    except KeyboardInterrupt:
        log.info("edge agent %s: interrupted", agent.facility_id)
    finally:
        agent.close()
    log.info("edge agent %s: %d samples per zone, %d messages published, %d segments buffered",
             agent.facility_id, agent.samples_taken, agent.published, len(agent.buffer.segments))
    return 0
