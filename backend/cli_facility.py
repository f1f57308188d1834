"""``canopy facility ...``: the catalogue of facilities."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(help="Facility catalogue: register specs, list what is registered, size equipment.", no_args_is_help=True)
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


@app.command()
def sizing(
    path: Path = typer.Argument(..., help="facility spec TOML file (datasets/facilities/*.toml)", show_default=False),
    as_json: bool = typer.Option(False, "--json", help="one JSON object instead of the tables"),
) -> None:
    """Size every zone's equipment to its design loads (twin.physics.sizing) and check what is installed.

    Design conditions come from a year of the twin's weather for the site (cooling 0.4 %, heating 99.6 %);
    per zone the design duties, the capacity required with the margin, the installed capacity at the design
    condition and OK / UNDERSIZED. Exit status 1 when a zone is undersized, 2 on a missing or invalid spec.
    """
    import json
    import math

    from rich.markup import escape

    from twin.physics.sizing import size_facility
    from twin.spec import load_facility

    if not path.is_file():
        console.print(f"[red]error:[/red] facility spec {escape(str(path))}: expected a TOML file, found "
                      f"{'a directory' if path.exists() else 'no such file'}", soft_wrap=True)
        raise typer.Exit(2)
    fac = load_facility(path)  # SpecError -> one red line, exit 2 (backend.cli.main)
    res = size_facility(fac)
    zones = res["zones"]
    d = res["design"]
    ok = all(z.ok for z in zones)
    if as_json:
        def clean(x):
            if isinstance(x, float) and not math.isfinite(x):
                return None
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, list):
                return [clean(v) for v in x]
            return x

        design = {"station": d.station, "pressure_kpa": d.p_kpa, "source": d.source,
                  "ghi_design_w_m2": d.ghi_design_w_m2,
                  **{k: {"t_c": p.t_c, "w_kg_kg": p.w_kg_kg, "dew_point_c": p.dew_point_c(d.p_kpa),
                         "wind_m_s": p.wind_m_s}
                     for k, p in (("cooling", d.cooling), ("dehumidification", d.dehumidification),
                                  ("heating", d.heating))}}
        typer.echo(json.dumps(clean({"facility": fac.id, "status": "OK" if ok else "UNDERSIZED",
                                     "design": design, "zones": [z.to_dict() for z in zones]})))
    else:
        console.print(f"[bold]{escape(fac.id)}[/bold] design conditions ({escape(d.station)}): cooling "
                      f"{d.cooling.t_c:.1f} C / dew point {d.cooling.dew_point_c(d.p_kpa):.1f} C; "
                      f"dehumidification dew point {d.dehumidification.dew_point_c(d.p_kpa):.1f} C at "
                      f"{d.dehumidification.t_c:.1f} C; heating {d.heating.t_c:.1f} C")
        table = Table("zone", "check", "design case", "duty", "required", "installed", "margin", "unit", "status")
        for z in zones:
            if not z.checks:
                table.add_row(z.zone_id, "-", escape("; ".join(z.notes)), "", "", "", "", "", "n/a")
            for c in z.checks:
                scale, unit = (1e-3, "kW") if c.unit == "W" else (1.0, c.unit)
                margin = "" if math.isinf(c.margin) else f"{c.margin * 100:+.0f} %"
                table.add_row(z.zone_id, c.name, escape(c.case), f"{c.duty * scale:.1f}",
                              f"{c.required * scale:.1f}", f"{c.installed * scale:.1f}", margin, unit,
                              "OK" if c.ok else "[red]UNDERSIZED[/red]")
        Console(width=max(console.width, 150)).print(table)  # wide enough for one row per check
        n_bad = sum(not z.ok for z in zones)
        console.print("every zone covers its design loads" if ok else f"[red]{n_bad} zone(s) undersized[/red]")
    if not ok:
        raise typer.Exit(1)
