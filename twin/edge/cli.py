"""``canopy edge run`` and ``canopy edge launch``: live edge agents from facility specs.

``canopy edge run --facility FILE --speed 60 [--duration S] [--connect EP] [--listen EP]
[--mode peer|client] [--buffer-dir DIR] [--buffer-max-bytes N] [--seed N] [--source twin|diurnal]``
runs one facility's agent; ``canopy edge launch --fleet FILE [--facility ID ...]`` (or
``--spec FILE ...``) runs many agents in one process on one Zenoh session
(:class:`twin.edge.agent.MultiAgentLauncher`). Agents are driven by the facility's twin
(:class:`twin.edge.sources.TwinSource`) unless ``--source diurnal``.

At a speed other than 1 an agent is a *simulated run*: it declares its timebase to the cloud
(:mod:`twin.telemetry.timebase`) and buffers under ``<buffer dir>/simulated``, so that the real edge's
buffer, history and recipe cache in ``<buffer dir>`` never hold simulated samples (a later
real-time run would otherwise serve them as history for backfill).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Literal, Sequence

import typer

from twin.edge.agent import DEFAULT_BUFFER_BYTES, NS_PER_S, EdgeAgent, MultiAgentLauncher
from twin.edge.sources import DiurnalSource, TwinSource
from twin.telemetry.keyspace import zenoh_config
from twin.telemetry.timebase import MAX_SPEED, TimebaseError, check_speed
from twin.sensors.faults import draw_fault_schedule
from twin.sensors.measurement import point_infos
from twin.sensors.simulate import SensorSimulator
from twin.errors import SpecError
from twin.spec.load import load_facility

log = logging.getLogger("twin.edge.cli")
SIMULATED_SUBDIR = "simulated"
"""Sub-folder of the buffer folder that holds a simulated run's buffer and recipe cache."""


def run_buffer_dir(buffer_dir: str | os.PathLike[str], speed: float) -> Path:
    """The buffer folder of an agent at ``speed``: ``buffer_dir`` in real time, else its
    ``simulated`` sub-folder."""
    return Path(buffer_dir) if speed == 1.0 else Path(buffer_dir) / SIMULATED_SUBDIR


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
    source: Literal["twin", "diurnal"] = "twin",
    fleet: str = "",
) -> EdgeAgent:
    """An :class:`EdgeAgent` for a facility (spec file or :class:`twin.spec.Facility`): its zones'
    Table I points, seeded sensor models and faults over ``fault_horizon_days`` [day] from
    ``t0_ns``, the zones' recipe, driven by the facility's twin under its controller
    (:class:`twin.edge.sources.TwinSource`) or, with ``source="diurnal"``, by
    :class:`twin.edge.sources.DiurnalSource`.
    """
    fac = facility if not isinstance(facility, (str, os.PathLike)) else load_facility(Path(facility))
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
    if source == "twin":
        src = TwinSource(fac, t0_ns=t0, seed=seed)
    elif source == "diurnal":
        src = DiurnalSource(spec_points)
    else:
        raise SpecError(f"source: expected 'twin' or 'diurnal', found {source!r}")
    return EdgeAgent(
        fac.id, {z: point_infos(p) for z, p in spec_points.items()}, src, fleet=fleet,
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
    source: Literal["twin", "diurnal"] = "twin",
) -> int:
    """Run one facility's edge agent until ``duration_s`` wall seconds, a stop event or Ctrl-C.

    Parameters mirror ``canopy edge run --facility FILE --speed 60 [--duration S] [--listen EP]
    [--connect EP] [--mode peer|client] [--buffer-dir DIR] [--buffer-max-bytes N] [--seed N]
    [--source twin|diurnal]``.
    The default connects to a Zenoh router on ``tcp/127.0.0.1:7447``; with none there the agent
    runs and buffers all the same. ``buffer_dir`` defaults to ``./edge-buffer/<facility id>``;
    at a speed other than 1 the agent buffers in its ``simulated`` sub-folder.

    Returns
    -------
    int
        Process exit status (0).
    """
    if buffer_dir is None:
        fac_id = load_facility(Path(facility)).id
        buffer_dir = Path("edge-buffer") / fac_id
    buffer_dir = run_buffer_dir(buffer_dir, speed)
    agent = build_agent(
        facility, buffer_dir=buffer_dir, speed=speed, listen=listen, connect=connect, mode=mode,
        buffer_max_bytes=buffer_max_bytes, seed=seed, source=source,
    )
    log.info("edge agent %s: %d zones, %d points, speed %gx, buffer %s%s",
             agent.facility_id, len(agent.zones), sum(len(p) for p in agent.zones.values()),
             speed, buffer_dir, f", simulated run {agent.run_id} (declared to the cloud)" if agent.simulated else
             ", real time")
    try:
        agent.run(duration_s=duration_s, stop_event=stop_event)
    except KeyboardInterrupt:
        log.info("edge agent %s: interrupted", agent.facility_id)
    finally:
        agent.close()
    log.info("edge agent %s: %d samples per zone, %d messages published, %d segments buffered",
             agent.facility_id, agent.samples_taken, agent.published, len(agent.buffer.segments))
    return 0


def launch_agents_cli(
    *,
    fleet: str | os.PathLike[str] | None = None,
    facilities: Sequence[str] = (),
    specs: Sequence[str | os.PathLike[str]] = (),
    speed: float = 1.0,
    duration_s: float | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = ("tcp/127.0.0.1:7447",),
    mode: Literal["peer", "client"] = "peer",
    buffer_root: str | os.PathLike[str] = "edge-buffer",
    buffer_max_bytes: int = DEFAULT_BUFFER_BYTES,
    source: Literal["twin", "diurnal"] = "twin",
    stop_event: threading.Event | None = None,
) -> int:
    """Run many agents in one process (one Zenoh session, one timer loop): the facilities of a
    fleet file (all, or the ids in ``facilities``) and/or spec files ``specs``. Each agent
    buffers under ``<buffer_root>/<facility id>``; fleet facilities use their fleet seed.
    """
    todo: list[tuple[object, int, str]] = []
    if fleet is not None:
        from twin.spec.fleet import load_fleet

        fl = load_fleet(fleet)
        entries = [fl.entry(f) for f in facilities] if facilities else list(fl.entries)
        todo += [(e.facility, e.seed, fl.name) for e in entries]
    elif facilities:
        raise SpecError("--facility selects facilities of --fleet; expected --fleet FILE, found none")
    todo += [(load_facility(Path(p)), 0, "") for p in specs]
    if not todo:
        raise SpecError("expected --fleet FILE or --spec FILE, found neither")
    t0 = time.time_ns() // NS_PER_S * NS_PER_S
    agents = [build_agent(fac, buffer_dir=run_buffer_dir(Path(buffer_root) / fac.id, speed), speed=speed,
                          buffer_max_bytes=buffer_max_bytes,
                          seed=seed, t0_ns=t0, source=source, fleet=name)  # type: ignore[arg-type]
              for fac, seed, name in todo]
    launcher = MultiAgentLauncher(agents, session_config=zenoh_config(mode=mode, listen=listen, connect=connect))
    log.info("launching %d agents, %d points, speed %gx", len(agents),
             sum(sum(len(p) for p in a.zones.values()) for a in agents), speed)
    try:
        launcher.run(duration_s=duration_s, stop_event=stop_event)
    except KeyboardInterrupt:
        log.info("launcher interrupted")
    finally:
        launcher.close()
    for a in agents:
        log.info("edge agent %s: %d samples per zone, %d messages published", a.facility_id, a.samples_taken,
                 a.published)
    return 0


app = typer.Typer(help="Live edge agents: the twin, sensors, Zenoh telemetry, local buffer, recipes.",
                  no_args_is_help=True)


def _check_speed(speed: float) -> None:
    try:
        check_speed(speed)
    except TimebaseError:
        raise SpecError(f"--speed: expected a number in (0, {MAX_SPEED:g}] simulated seconds per wall second "
                        f"(1 = real time), found {speed:g}") from None


def _logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


@app.command()
def run(
    facility: Path = typer.Option(..., "--facility", help="facility spec TOML"),
    speed: float = typer.Option(1.0, "--speed", help="simulated seconds per wall second"),
    duration: float = typer.Option(None, "--duration", help="wall seconds to run (default: until Ctrl-C)"),
    connect: list[str] = typer.Option(["tcp/127.0.0.1:7447"], "--connect", help="Zenoh endpoint to connect to"),
    listen: list[str] = typer.Option([], "--listen", help="Zenoh endpoint to listen on"),
    mode: str = typer.Option("peer", "--mode", help="Zenoh mode: peer or client"),
    buffer_dir: Path = typer.Option(None, "--buffer-dir", help="rolling buffer folder (default ./edge-buffer/<id>)"),
    buffer_max_bytes: int = typer.Option(DEFAULT_BUFFER_BYTES, "--buffer-max-bytes", help="buffer bound [bytes]"),
    seed: int = typer.Option(0, "--seed", help="seed of weather, sensors and faults"),
    source: str = typer.Option("twin", "--source", help="twin (the facility's twin) or diurnal (synthetic)"),
    verbose: bool = typer.Option(True, "--verbose/--quiet", help="log progress"),
) -> None:
    """Run one facility's edge agent (twin, controller, sensors) publishing over Zenoh."""
    _logging(verbose)
    if mode not in ("peer", "client") or source not in ("twin", "diurnal"):
        raise SpecError(f"--mode: expected peer or client, found {mode!r}; --source: expected twin or diurnal, "
                        f"found {source!r}")
    _check_speed(speed)
    run_agent_cli(facility, speed=speed, duration_s=duration, listen=listen, connect=connect,
                  mode=mode, buffer_dir=buffer_dir, buffer_max_bytes=buffer_max_bytes, seed=seed,  # type: ignore[arg-type]
                  source=source)  # type: ignore[arg-type]


@app.command()
def launch(
    fleet: Path = typer.Option(None, "--fleet", help="fleet TOML file: its facilities"),
    facility: list[str] = typer.Option([], "--facility", help="only these facility ids of --fleet"),
    spec: list[Path] = typer.Option([], "--spec", help="facility spec TOML (repeatable)"),
    speed: float = typer.Option(1.0, "--speed", help="simulated seconds per wall second"),
    duration: float = typer.Option(None, "--duration", help="wall seconds to run (default: until Ctrl-C)"),
    connect: list[str] = typer.Option(["tcp/127.0.0.1:7447"], "--connect", help="Zenoh endpoint to connect to"),
    listen: list[str] = typer.Option([], "--listen", help="Zenoh endpoint to listen on"),
    mode: str = typer.Option("peer", "--mode", help="Zenoh mode: peer or client"),
    buffer_root: Path = typer.Option(Path("edge-buffer"), "--buffer-root", help="buffers under ROOT/<facility>"),
    buffer_max_bytes: int = typer.Option(DEFAULT_BUFFER_BYTES, "--buffer-max-bytes", help="bound per agent [bytes]"),
    source: str = typer.Option("twin", "--source", help="twin or diurnal"),
    verbose: bool = typer.Option(True, "--verbose/--quiet", help="log progress"),
) -> None:
    """Run many facilities' agents in one process (one Zenoh session, one timer loop)."""
    _logging(verbose)
    if mode not in ("peer", "client") or source not in ("twin", "diurnal"):
        raise SpecError(f"--mode: expected peer or client, found {mode!r}; --source: expected twin or diurnal, "
                        f"found {source!r}")
    _check_speed(speed)
    launch_agents_cli(fleet=fleet, facilities=facility, specs=spec, speed=speed, duration_s=duration,
                      listen=listen, connect=connect, mode=mode, buffer_root=buffer_root,  # type: ignore[arg-type]
                      buffer_max_bytes=buffer_max_bytes, source=source)  # type: ignore[arg-type]
