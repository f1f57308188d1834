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
    paths: list[Path] = typer.Argument(..., exists=True, dir_okay=False, readable=True,
                                       help="facility spec TOML files (datasets/facilities/*.toml)"),
    replace: bool = typer.Option(False, "--replace", help="overwrite a facility registered from another spec"),
) -> None:
    """Validate facility specs and add them (zones and points) to the catalogue."""
    from sqlalchemy.orm import Session

    from .catalog import register_file
    from .db import migrate
    from .db.engine import get_engine

    engine = get_engine()
    migrate.check_migrated(engine)
    with Session(engine) as session:
        for path in paths:
            reg = register_file(session, path, replace=replace)
            state = "registered" if reg.created else "already registered"
            console.print(f"{path}: {state} [bold]{reg.facility_id}[/bold] ({reg.zones} zones, {reg.points} points)")
        session.commit()


@app.command("list")
def list_() -> None:
    """List registered facilities."""
    from sqlalchemy import func, select
    from sqlalchemy.orm import Session

    from .db import migrate
    from .db.engine import get_engine
    from .db.models import Facility, Point, Zone

    engine = get_engine()
    migrate.check_migrated(engine)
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
