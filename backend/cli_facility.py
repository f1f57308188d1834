"""``canopy facility ...``: the catalogue of facilities."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(help="Facility catalogue: register specs, list what is registered.", no_args_is_help=True)
console = Console(soft_wrap=True)


@app.command()
def register(
    paths: list[Path] = typer.Argument(None, exists=True, dir_okay=False, readable=True, show_default=False,
                                       help="facility spec TOML files (datasets/facilities/*.toml; the equipment "
                                            "template and recipe libraries among them are skipped)"),
    fleet: list[Path] = typer.Option(None, "--fleet", exists=True, dir_okay=False, readable=True, show_default=False,
                                     help="fleet file (datasets/fleets/*.toml): register every facility it defines; "
                                          "repeatable"),
    replace: bool = typer.Option(False, "--replace", help="overwrite a facility registered from another spec"),
) -> None:
    """Validate facility specs and add them (zones and points) to the catalogue.

    Registering the same spec again is a no-op. Either every facility named is registered, or,
    on an invalid spec or a conflict, none is (exit status 2). Exit status 1 when the files named
    hold no facility at all.
    """
    from rich.markup import escape
    from sqlalchemy.orm import Session

    from .catalog import library_kind, register_file, register_fleet
    from .cli_common import checked_engine

    paths, fleet = list(paths or []), list(fleet or [])
    if not paths and not fleet:
        console.print("[red]error:[/red] expected facility spec files (datasets/facilities/*.toml) or "
                      "--fleet FILE (datasets/fleets/*.toml), found neither")
        raise typer.Exit(2)
    engine = checked_engine()
    done = 0

    def show(where: str, reg) -> None:
        state = "registered" if reg.created else "already registered"
        console.print(f"{escape(where)}: {state} [bold]{reg.facility_id}[/bold] ({reg.zones} zones, {reg.points} points)")

    with Session(engine) as session:
        for path in paths:
            kind = library_kind(path)
            if kind is not None:
                console.print(f"{escape(str(path))}: skipped: the {kind}, not a facility spec")
                continue
            show(str(path), register_file(session, path, replace=replace))
            done += 1
        for f in fleet:
            for reg in register_fleet(session, f, replace=replace):
                show(f"{f} (fleet)", reg)
                done += 1
        session.commit()
    if not done:
        console.print("[red]error:[/red] no facility spec among the files named; nothing registered")
        raise typer.Exit(1)


@app.command("list")
def list_() -> None:
    """List registered facilities."""
    from sqlalchemy import func, select
    from sqlalchemy.orm import Session

    from .cli_common import checked_engine
    from .db.models import Facility, Point, Zone

    engine = checked_engine()
    table = Table("id", "name", "kind", "climate zone", "zones", "points")
    with Session(engine) as s:
        rows = s.execute(
            select(Facility, func.count(func.distinct(Zone.id)), func.count(Point.id))
            .outerjoin(Zone, Zone.facility_id == Facility.id).outerjoin(Point, Point.zone_id == Zone.id)
            .group_by(Facility.id).order_by(Facility.id)
        ).all()
        for fac, nz, npts in rows:
            table.add_row(fac.id, fac.name, fac.kind, fac.climate_zone, str(nz), str(npts))
    console.print(table)
