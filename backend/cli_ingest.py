"""``canopy ingest FILE|DIR ...``: ingest MCAP files into the archive and the database.

A folder is searched recursively for ``*.mcap``. Each file gets one result line; a bad file is
reported with its precise message and the others still run. Exit status: 0 when every file was
ingested or already ingested, 2 when any was rejected or when no MCAP file was found.

A file whose facility is not in the catalogue is rejected unless ``--register`` is given: then the
facility is registered from the spec the file carries (its ``facility.toml`` attachment, written
by ``canopy fleet generate`` and the edge gateway) and the file ingested.

``canopy ingest --csv FILE... --facility ID --map MAP.toml`` imports legacy climate-computer CSV
exports instead (:mod:`backend.ingest.legacy`): they become one telemetry MCAP file of the
registered facility, which goes through the same pipeline. ``--suggest-map`` prints a mapping
derived from the exports' headers and the facility's catalogue instead of importing.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

app = typer.Typer(help="Ingest MCAP files (upload path without HTTP).", add_completion=False,
                  context_settings={"allow_interspersed_args": True})
console = Console(soft_wrap=True)


def collect(paths: list[Path], *, suffix: str = ".mcap", what: str = "an MCAP file",
            holding: str = "*.mcap files") -> list[Path]:
    """Files named, plus the files ending in ``suffix`` (any case) under folders named (sorted),
    without duplicates (by resolved path, first naming kept).

    A folder holding no such file is an error naming it (nothing to do is not success).
    """
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() == suffix)
            if not found:
                raise typer.BadParameter(f"{p}: expected a folder holding {holding} (searched recursively), "
                                         "found none")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise typer.BadParameter(f"{p}: expected {what} or a folder, found nothing there")
    uniq: dict[Path, Path] = {}
    for p in out:
        uniq.setdefault(p.resolve(), p)
    return list(uniq.values())


class RegisterError(Exception):
    """``--register`` could not register a file's facility from its attachment."""


def register_from_attachment(path: Path, engine) -> str:
    """Register the facility of the telemetry file ``path`` from its ``facility.toml`` attachment
    (committed on its own, before the file is ingested); a one-line account.

    Raises :class:`RegisterError` naming the file and what was missing or invalid.
    """
    from sqlalchemy.exc import IntegrityError
    from sqlalchemy.orm import Session

    from twin.errors import TwinError
    from twin.telemetry.reader import open_telemetry
    from twin.telemetry.writer import SPEC_ATTACHMENT_NAME

    from .catalog import register_spec_toml
    from .errors import BackendError

    try:
        with open_telemetry(path) as tf:
            facility, spec = tf.facility_id, tf.spec_toml
    except (TwinError, OSError) as exc:
        raise RegisterError(f"--register: cannot read the facility spec of {path}: {exc}") from None
    if spec is None:
        raise RegisterError(f"--register: {path} names facility {facility!r} but carries no {SPEC_ATTACHMENT_NAME} "
                            "attachment; register the facility with `canopy facility register SPEC.toml`")
    try:
        with Session(engine) as session:
            reg = register_spec_toml(session, spec, source=f"{path}: {SPEC_ATTACHMENT_NAME} attachment",
                                     expected_id=facility)
            session.commit()
    except IntegrityError:  # another process registered it meanwhile: the ingest that follows checks it
        return f"{path}: {facility} registered meanwhile by another process"
    except (TwinError, BackendError) as exc:
        raise RegisterError(f"--register: {exc}") from None
    state = "registered" if reg.created else "already registered"
    return f"{path}: {state} {reg.facility_id} ({reg.zones} zones, {reg.points} points) from its {SPEC_ATTACHMENT_NAME}"


def collect_csv(paths: list[Path]) -> list[Path]:
    """CSV exports named, plus ``*.csv`` under folders named (sorted), without duplicates."""
    return collect(paths, suffix=".csv", what="a CSV export", holding="*.csv exports")


def _ingest_csv(paths: list[Path], *, facility: str | None, map_path: Path | None, suggest: bool,
                archive: Path | None, mcap_out: Path | None) -> None:
    """``--csv``: import (or, with ``--suggest-map``, suggest a mapping for) legacy CSV exports."""
    from rich.markup import escape

    from .archive.store import ArchiveError, open_store
    from .cli_common import checked_engine
    from .errors import BackendError, ConfigError

    def fail(msg: str) -> None:
        console.print(f"[red]error:[/red] {escape(msg)}; nothing imported")
        raise typer.Exit(2)

    if not paths:
        fail("--csv: expected CSV export files or folders, found none")
    if facility is None:
        fail("--csv: expected --facility ID (a registered facility), found none")
    if not suggest and map_path is None:
        fail("--csv: expected --map MAP.toml (or --suggest-map to print one), found neither")
    if map_path is not None and not map_path.is_file():
        fail(f"--map: expected a mapping file, found nothing at {map_path}")
    try:
        files = collect_csv(paths)
    except typer.BadParameter as exc:
        fail(str(exc.message))
    try:
        engine = checked_engine()
        from .ingest.legacy import import_csv, load_catalogue, suggest_map

        if suggest:
            typer.echo(suggest_map(files, load_catalogue(engine, facility)), nl=False)
            return
        store = open_store(archive_dir=archive)
        res = import_csv(files, facility_id=facility, map_path=map_path, engine=engine, store=store,
                         mcap_out=mcap_out)
    except ConfigError:
        raise
    except ArchiveError as exc:
        console.print(f"[red]error:[/red] {type(exc).__name__}: {escape(str(exc))}; nothing was stored")
        raise typer.Exit(2) from None
    except BackendError as exc:
        console.print(f"[red]rejected[/red] {type(exc).__name__}: {escape(str(exc))}; nothing imported")
        raise typer.Exit(2) from None
    for line in res.summary_lines():
        console.print(escape(line))
    mark = "[green]ok[/green]" if res.status == "ingested" else "[yellow]nothing new[/yellow]"
    console.print(f"{mark} {len(files)} CSV files of {escape(facility)}: {res.status}")


@app.callback(invoke_without_command=True)
def ingest(
    paths: list[Path] = typer.Argument(None, show_default=False,
                                       help="MCAP files or folders (searched for *.mcap); with --csv, CSV exports "
                                            "or folders (searched for *.csv)"),
    archive: Path = typer.Option(None, help="local archive folder (default: $CANOPY_ARCHIVE_URL, else "
                                 "$CANOPY_ARCHIVE_DIR or $CANOPY_HOME/archive)"),
    register: bool = typer.Option(False, "--register", help="register a facility missing from the catalogue from "
                                  "the spec attached to its file (facility.toml) instead of rejecting the file"),
    csv: bool = typer.Option(False, "--csv", help="the paths are legacy climate-computer CSV exports (one file per "
                             "month, any order): convert them with --map into one telemetry file of --facility and "
                             "ingest that (docs/ingest.md, \"Legacy controller exports\")"),
    facility: str = typer.Option(None, "--facility", help="--csv: the registered facility the exports belong to"),
    map_path: Path = typer.Option(None, "--map", help="--csv: the mapping file (MAP.toml)"),
    suggest_map: bool = typer.Option(False, "--suggest-map", help="--csv: print a mapping derived from the "
                                     "exports' headers and the facility's catalogue instead of importing"),
    mcap_out: Path = typer.Option(None, "--mcap-out", help="--csv: also keep the telemetry MCAP file written, here"),
) -> None:
    """Verify, archive, index and roll up each file; print one line per file."""
    from rich.markup import escape

    if csv or suggest_map:
        _ingest_csv(list(paths or []), facility=facility, map_path=map_path, suggest=suggest_map, archive=archive,
                    mcap_out=mcap_out)
        return
    if facility is not None or map_path is not None or mcap_out is not None:
        console.print("[red]error:[/red] --facility, --map and --mcap-out go with --csv (legacy CSV exports); "
                      "nothing ingested")
        raise typer.Exit(2)
    if not paths:
        console.print("[red]error:[/red] expected MCAP files or folders (or --csv with CSV exports), found none; "
                      "nothing ingested")
        raise typer.Exit(2)

    from .archive.store import ArchiveError, open_store
    from .cli_common import checked_engine
    from .errors import BackendError, ConfigError, UnknownFacility
    from .ingest.errors import IngestError
    from .ingest.pipeline import ingest_file

    try:
        files = collect(paths)
    except typer.BadParameter as exc:
        console.print(f"[red]error:[/red] {escape(str(exc.message))}; nothing ingested")
        raise typer.Exit(2) from None
    try:
        engine = checked_engine()
        store = open_store(archive_dir=archive)
    except ConfigError:
        raise  # the console script's handler prints it as a configuration error
    except BackendError as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}")
        raise typer.Exit(2) from exc
    failed = 0
    done = 0
    total_bytes = sum(p.stat().st_size for p in files)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, transient=False) as progress:
        task = progress.add_task(f"ingest {len(files)} files, {total_bytes / 1e6:.1f} MB", total=len(files))
        for p in files:
            try:
                try:
                    res = ingest_file(p, engine=engine, store=store, source="cli", original_name=p.name)
                except UnknownFacility as exc:
                    if not register:
                        raise UnknownFacility(
                            f"{exc}: `canopy ingest --register` registers it from the spec attached to the file, "
                            "`canopy facility register --fleet FLEET.toml` every facility of a fleet") from None
                    note = register_from_attachment(p, engine)
                    progress.console.print(f"[cyan]registered[/cyan] {escape(note)}")
                    res = ingest_file(p, engine=engine, store=store, source="cli", original_name=p.name)
                mark = "[green]ok[/green]" if res.status == "ingested" else "[yellow]dup[/yellow]"
                progress.console.print(f"{mark} {p}: {res.summary()}")
            except (IngestError, UnknownFacility, RegisterError) as exc:
                failed += 1
                progress.console.print(f"[red]rejected[/red] {p}: {type(exc).__name__}: {escape(str(exc))}")
            except ArchiveError as exc:  # the store, not the file: the next files would fail alike
                console.print(f"[red]error:[/red] {p}: {type(exc).__name__}: {escape(str(exc))}")
                console.print(f"stopped after {done} of {len(files)} files; nothing of {p.name} was stored")
                raise typer.Exit(2) from None
            done += 1
            progress.advance(task)
    console.print(f"{len(files) - failed} of {len(files)} files ingested or already present, {failed} rejected")
    if failed:
        raise typer.Exit(2)
