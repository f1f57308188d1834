"""``canopy archive check``: is the configured MCAP archive usable (and create its S3 bucket)."""

from __future__ import annotations

import time

import typer
from rich.console import Console

app = typer.Typer(help="MCAP archive: the local folder or the S3-compatible store.", no_args_is_help=True,
                  add_completion=False)
console = Console(soft_wrap=True)


@app.callback()
def archive() -> None:
    """MCAP archive: the local folder or the S3-compatible store (``CANOPY_ARCHIVE_URL``)."""


@app.command()
def check(
    create_bucket: bool = typer.Option(False, "--create-bucket", help="create the S3 bucket when it is missing"),
    wait: float = typer.Option(0.0, min=0.0, max=600.0, help="retry for up to this many seconds while the "
                               "store is unreachable (a server that is still starting)"),
) -> None:
    """Print which archive the settings select and check that it is reachable (exit 2 when not)."""
    from rich.markup import escape

    from .archive.store import ArchiveError, LocalStore, open_store

    try:
        store = open_store()
    except ArchiveError as exc:
        console.print(f"[red]error:[/red] {escape(str(exc))}")
        raise typer.Exit(2) from None
    if isinstance(store, LocalStore):
        console.print(f"archive: local folder {store.root}")
        return
    deadline = time.monotonic() + wait
    while True:
        try:
            created = store.check(create=create_bucket)
            break
        except ArchiveError as exc:
            if time.monotonic() >= deadline or "expected an existing bucket" in str(exc):
                console.print(f"[red]error:[/red] {escape(str(exc))}")
                raise typer.Exit(2) from None
            time.sleep(1.0)
    what = "created" if created else "reachable"
    console.print(f"archive: {store.url} at {store.endpoint}: bucket {what}; read cache {store.cache_dir}")
