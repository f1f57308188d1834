"""``canopy fleet ...``: the simulated fleet from the command line.

``canopy fleet list --fleet FILE`` lists a fleet file's facilities; ``canopy fleet generate
--fleet FILE --days N --out DIR [--workers 2] [--facility ID ...] [--sample-period S] [--no-faults]`` writes one telemetry MCAP
file per facility (:func:`twin.fleetgen.generate_fleet`) with a progress bar per facility.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from twin.errors import TwinError

app = typer.Typer(help="The simulated fleet: fleet files and their telemetry.", no_args_is_help=True)
console = Console()
err_console = Console(stderr=True, soft_wrap=True)  # an error line stays one line (tests and scripts read it)


def _fail(exc: Exception) -> None:
    err_console.print(f"[red]error:[/red] {exc}")
    raise typer.Exit(2)


@app.command("list")
def list_(
    fleet: Path = typer.Option(..., "--fleet", help="fleet TOML file (datasets/fleets/*.toml)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """List a fleet's facilities: state, weather station, zones, points, crop, start."""
    from twin.spec.fleet import load_fleet

    try:
        fl = load_fleet(fleet)
    except TwinError as exc:
        _fail(exc)
    rows = [{"id": e.id, "state": e.facility.location.state, "weather_station": e.facility.weather_station,
             "climate_zone": e.facility.climate_zone, "kind": e.facility.kind, "zones": e.n_zones,
             "points": e.n_points, "crop": e.crop, "start_utc": e.start_utc.isoformat(), "source": e.source}
            for e in fl.entries]
    if as_json:
        print(json.dumps({"fleet": fl.name, "seed": fl.seed, "facilities": rows,
                          "total_points": fl.n_points}))
        return
    table = Table("id", "state", "station", "zones", "points", "crop", "start (UTC)", "source",
                  title=f"fleet {fl.name} ({len(rows)} facilities, {fl.n_points} points)")
    for r in rows:
        table.add_row(r["id"], r["state"], r["weather_station"], str(r["zones"]), str(r["points"]), r["crop"],
                      r["start_utc"][:16], r["source"])
    console.print(table)


@app.command()
def generate(
    fleet: Path = typer.Option(..., "--fleet", help="fleet TOML file"),
    days: float = typer.Option(..., "--days", help="simulated days of telemetry per facility [day]"),
    out: Path = typer.Option(..., "--out", help="output folder; one <facility>.mcap per facility"),
    workers: int = typer.Option(2, "--workers", help="worker processes (both cores by default)"),
    facility: list[str] = typer.Option([], "--facility", help="only these facility ids (repeatable)"),
    sample_period: float = typer.Option(1.0, "--sample-period",
                                        help="telemetry sample period [s], whole seconds 1..3600 (1 = 1 Hz)"),
    no_faults: bool = typer.Option(False, "--no-faults", help="fault-free run (every fault rate 0)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object instead of a table"),
) -> None:
    """Simulate each facility with its twin, sensors and faults and write its telemetry MCAP file."""
    import time

    from twin.fleetgen.generate import generate_fleet
    from twin.sensors.faults import FaultRates

    t0 = time.perf_counter()
    try:
        res = generate_fleet(fleet, days=days, out_dir=out, workers=workers, facilities=facility or None,
                             show_progress=not as_json, sample_period_s=sample_period,
                             rates=FaultRates.none() if no_faults else None)
    except TwinError as exc:
        _fail(exc)
    wall = time.perf_counter() - t0
    points = sum(r["points"] * r["samples"] for r in res)
    size = sum(r["bytes"] for r in res)
    summary = {"files": res, "wall_s": wall, "point_samples": points, "bytes": size,
               "points_per_s": points / wall if wall > 0 else 0.0,
               "bytes_per_point": size / points if points else 0.0}
    if as_json:
        print(json.dumps(summary))
        return
    table = Table("facility", "file", "MB", "wall s", title=f"{len(res)} files in {wall:.1f} s")
    for r in res:
        table.add_row(r["facility_id"], r["path"], f"{r['bytes'] / 1e6:.1f}", f"{r['wall_s']:.1f}")
    console.print(table)
    console.print(f"{points:.3g} point samples, {summary['points_per_s']:.3g} points/s, "
                  f"{summary['bytes_per_point']:.2f} bytes/point")
