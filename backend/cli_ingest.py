"""``canopy ingest FILE|DIR ...``: ingest MCAP files into the archive and the database.

A folder is searched recursively for ``*.mcap``. Each file gets one result line; a bad file is
reported with its precise message and the others still run. Exit status: 0 when every file was
ingested or already ingested, 2 when any was rejected.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

app = typer.Typer(help="Ingest MCAP files (upload path without HTTP).", add_completion=False,
                  context_settings={"allow_interspersed_args": True})
console = Console(soft_wrap=True)


def collect(paths: list[Path]) -> list[Path]:
    """Files named, plus ``*.mcap`` under folders named (sorted), without duplicates."""
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            out.extend(sorted(q for q in p.rglob("*.mcap") if q.is_file()))
        elif p.is_file():
            out.append(p)
        else:
            raise typer.BadParameter(f"{p}: expected an MCAP file or a folder, found nothing there")
    seen: set[Path] = set()
    uniq = []
    for p in out:
        r = p.resolve()
        if r not in seen:
            seen.add(r)
            uniq.append(p)
    return uniq


@app.callback(invoke_without_command=True)
def ingest(
    paths: list[Path] = typer.Argument(..., help="MCAP files or folders (searched for *.mcap)"),
    archive: Path = typer.Option(None, help="local archive folder (default: $CANOPY_ARCHIVE_URL, else "
                                 "$CANOPY_ARCHIVE_DIR or $CANOPY_HOME/archive)"),
) -> None:
    """Verify, archive, index and roll up each file; print one line per file."""
    from rich.markup import escape

    from .archive.store import ArchiveError, open_store
    from .db import migrate
    from .db.engine import get_engine
    from .errors import BackendError
    from .ingest.errors import IngestError
    from .ingest.pipeline import ingest_file

    files = collect(paths)
    try:
        engine = get_engine()
        migrate.check_migrated(engine)
        store = open_store(archive_dir=archive)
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
                res = ingest_file(p, engine=engine, store=store, source="cli", original_name=p.name)
                mark = "[green]ok[/green]" if res.status == "ingested" else "[yellow]dup[/yellow]"
                progress.console.print(f"{mark} {p}: {res.summary()}")
            except IngestError as exc:
                failed += 1
                progress.console.print(f"[red]rejected[/red] {p}: {type(exc).__name__}: {exc}")
            except ArchiveError as exc:  # the store, not the file: the next files would fail alike
                console.print(f"[red]error:[/red] {p}: {type(exc).__name__}: {escape(str(exc))}")
                console.print(f"stopped after {done} of {len(files)} files; nothing of {p.name} was stored")
                raise typer.Exit(2) from None
            done += 1
            progress.advance(task)
    console.print(f"{len(files) - failed} of {len(files)} files ingested or already present, {failed} rejected")
    if failed:
        raise typer.Exit(2)
