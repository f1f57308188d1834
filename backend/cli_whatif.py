"""``canopy whatif ...``: run a proposed recipe against the current one on a registered facility's twin."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import typer

from .cli_common import checked_engine, fail

app = typer.Typer(help="What-if runs: the current and a proposed recipe on a facility's (calibrated) twin.",
                  no_args_is_help=True)


def _read_recipe(path: Path) -> dict:
    """A recipe from TOML (a table, or the first ``[[recipes]]`` entry of a library file) or JSON."""
    raw = path.read_bytes()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(raw)
        else:
            data = tomllib.loads(raw.decode("utf-8"))
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise typer.BadParameter(f"expected a recipe in TOML or JSON, found unparseable data ({exc})",
                                 param_hint="--proposed") from None
    if isinstance(data, dict) and isinstance(data.get("recipes"), list):
        if len(data["recipes"]) != 1:
            raise typer.BadParameter(f"expected one recipe, found {len(data['recipes'])} [[recipes]] entries",
                                     param_hint="--proposed")
        data = data["recipes"][0]
    if not isinstance(data, dict):
        raise typer.BadParameter(f"expected a recipe object, found {type(data).__name__}", param_hint="--proposed")
    return data


@app.command()
def run(
    facility: str = typer.Option(..., "--facility", help="id of a registered facility"),
    proposed: Path = typer.Option(..., "--proposed", exists=True, dir_okay=False, readable=True,
                                  help="the proposed recipe, FILE.toml or FILE.json"),
    days: float = typer.Option(..., "--days", help="horizon (0, 365] [day]"),
    seed: int = typer.Option(0, "--seed", help="weather and forecast seed"),
    calibration: str = typer.Option("latest", "--calibration",
                                    help="'latest', a calibration id, or 'none' (the spec twin)"),
    created_by: str = typer.Option("cli", "--created-by"),
    json_out: bool = typer.Option(False, "--json", help="print the stored run as one JSON object"),
) -> None:
    """Run both arms now (progress on stderr) and print the KPI table with bands and the confidence."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from . import whatif as wi
    from .errors import NotFound

    cal: str | int | None
    if calibration == "none":
        cal = None
    elif calibration == "latest":
        cal = "latest"
    else:
        try:
            cal = int(calibration)
        except ValueError:
            raise typer.BadParameter(f"expected 'latest', 'none' or a calibration id, found {calibration!r}",
                                     param_hint="--calibration") from None
    recipe = _read_recipe(proposed)
    engine = checked_engine()
    try:
        run_id = wi.create_whatif(engine, facility, recipe, days=days, seed=seed, created_by=created_by,
                                  calibration=cal)
    except (wi.BadWhatIf, NotFound) as exc:
        fail(str(exc))
    err = Console(stderr=True)
    with Progress(TextColumn("what-if"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                  console=err, transient=True) as bar:
        task = bar.add_task("run", total=1.0)
        import threading

        done = threading.Event()

        def watch() -> None:
            from sqlalchemy.orm import Session

            while not done.wait(0.5):
                with Session(engine) as s:
                    bar.update(task, completed=wi.get_whatif(s, run_id).progress)

        t = threading.Thread(target=watch, daemon=True)
        t.start()
        try:
            wi.execute_whatif(engine, run_id)
        finally:
            done.set()
            t.join()
    _show(engine, run_id, json_out)


def _show(engine, run_id: int, json_out: bool) -> None:
    from sqlalchemy.orm import Session

    from twin.whatif import format_table

    from . import whatif as wi

    with Session(engine) as s:
        row = wi.run_row(wi.get_whatif(s, run_id))
    if json_out:
        print(json.dumps(row))
    else:
        typer.echo(f"what-if run {row['id']}: {row['status']} (twin {row['twin_version']}, calibration "
                   f"{row['calibration_id'] if row['calibration_id'] is not None else 'none'})")
        if row["result"]:
            typer.echo(format_table(row["result"]))
            ser = row["result"].get("series")
            if ser:
                typer.echo(f"time series: {ser['rows']} rows ({ser['period_s'] / 60:g}-min means of both arms, "
                           f"{len(ser['zones'])} zones), archive {ser['key']} ({ser['bytes'] / 1e6:.2f} MB); "
                           f"3D view: canopy view --facility {row['facility_id']} --whatif {row['id']}")
            elif row["status"] == "done":
                typer.echo(f"time series: none stored ({row['result'].get('series_error') or 'run before series were kept'})")
        if row["error"]:
            typer.echo(f"error: {row['error']}")
    if row["status"] == "failed":
        raise typer.Exit(1)


@app.command()
def show(run_id: int = typer.Argument(..., help="what-if run id"),
         json_out: bool = typer.Option(False, "--json", help="print the stored run as one JSON object")) -> None:
    """Print a stored run: status, progress, and its KPI table once done."""
    from .errors import NotFound

    engine = checked_engine()
    try:
        _show(engine, run_id, json_out)
    except NotFound as exc:
        fail(str(exc))


if __name__ == "__main__":
    app()
