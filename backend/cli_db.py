"""``canopy db ...``: database set-up and status."""

from __future__ import annotations

import typer
from rich.console import Console

app = typer.Typer(help="Database: migrations and status.", no_args_is_help=True)
console = Console(soft_wrap=True)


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
    import sqlalchemy as sa
    from rich.markup import escape

    from .db import migrate
    from .db.engine import get_engine

    engine = get_engine()
    console.print(f"url: {engine.url.render_as_string(hide_password=True)}")
    try:
        with engine.connect() as conn:
            version = conn.execute(sa.text("SHOW server_version")).scalar()
    except sa.exc.SQLAlchemyError as exc:  # the driver's own words, on one line
        reason = " ".join(str(getattr(exc, "orig", None) or exc).split())
        console.print(f"[red]unreachable:[/red] {type(getattr(exc, 'orig', None) or exc).__name__}: {escape(reason)}")
        raise typer.Exit(1) from None
    current, head = migrate.current_revision(engine), migrate.head_revision()
    console.print(f"server: PostgreSQL {version}")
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
