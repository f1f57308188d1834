"""``canopy db ...``: database set-up and status."""

from __future__ import annotations

import typer
from rich.console import Console

app = typer.Typer(help="Database: migrations and status.", no_args_is_help=True)
console = Console()


@app.command()
def upgrade(revision: str = typer.Argument("head", help="target revision")) -> None:
    """Apply schema migrations (starts the embedded PostgreSQL server when DATABASE_URL is unset)."""
    from .db import migrate
    from .db.engine import get_engine

    engine = get_engine()
    before, after = migrate.upgrade(engine, revision)
    if before == after:
        console.print(f"database already at revision [bold]{after}[/bold]")
    else:
        console.print(f"database upgraded: {before or '(empty)'} -> [bold]{after}[/bold]")


@app.command()
def status() -> None:
    """Show which server Canopy uses and the schema revision."""
    from .db import migrate
    from .db.engine import get_engine, ping

    engine = get_engine()
    info = ping(engine)
    console.print(f"url: {engine.url.render_as_string(hide_password=True)}")
    if not info["ok"]:
        console.print(f"[red]unreachable:[/red] {' '.join(str(info['error']).split())}")
        raise typer.Exit(1)
    current, head = migrate.current_revision(engine), migrate.head_revision()
    console.print(f"server: PostgreSQL {info['server_version']}")
    console.print(f"schema: {current or '(none)'} (code expects {head})")
    if current != head:
        console.print("run [bold]canopy db upgrade[/bold]")
        raise typer.Exit(1)


@app.command()
def stop() -> None:
    """Stop the embedded PostgreSQL server, unless Canopy processes still use it."""
    from .config import get_settings
    from .db import embedded

    settings = get_settings()
    if settings.database_url:
        console.print("[red]error:[/red] DATABASE_URL is set: Canopy does not start or stop that server; "
                      "unset it to manage the embedded one")
        raise typer.Exit(2)
    note = embedded.stop_unheld(settings.pg_dir)
    console.print(note)
    if "left running" in note:
        raise typer.Exit(1)
