"""The ``canopy`` command line.

The root app holds the service commands (``version``, ``serve``, ``demo``); every package
contributes its own sub-commands through the ``canopy.commands`` and ``canopy.bench`` entry-point
groups declared in ``pyproject.toml``, so this module does not import ``twin``, ``fleet`` or
``viewer`` directly.
"""

from __future__ import annotations

import os
import sys
from importlib.metadata import EntryPoint, entry_points

import typer
from rich.console import Console
from typer.core import TyperGroup

from . import __version__

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)

class _LazyGroup(TyperGroup):
    """A command group whose plugin sub-commands are imported only when used.

    Entry points are read at start (cheap); a plugin's module (which may import numba, torch,
    MuJoCo ...) is imported when its command runs or when a help screen lists it.
    """

    group: str = ""
    wrap_function: bool = False

    def _plugins(self) -> dict[str, EntryPoint]:
        return {ep.name: ep for ep in entry_points(group=self.group)} if self.group else {}

    def list_commands(self, ctx) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self._plugins()))

    def get_command(self, ctx, name: str):
        cmd = super().get_command(ctx, name)
        if cmd is not None:
            return cmd
        ep = self._plugins().get(name)
        if ep is None:
            return None
        obj = ep.load()
        if self.wrap_function:  # a bare function: make it a one-command typer app
            holder = typer.Typer()
            holder.command(name=name)(obj)
            obj = holder
        cmd = typer.main.get_command(obj)
        cmd.name = name
        self.add_command(cmd, name)
        return cmd


class _CommandsGroup(_LazyGroup):
    group = "canopy.commands"


class _BenchGroup(_LazyGroup):
    group = "canopy.bench"
    wrap_function = True


app = typer.Typer(
    cls=_CommandsGroup,
    name="canopy",
    help="Canopy: digital twin and fleet analytics for controlled-environment agriculture.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(cls=_BenchGroup, help="Benchmarks: each prints its figures (add --json for one JSON object).",
                        no_args_is_help=True)


@app.command()
def version() -> None:
    """Print the Canopy version."""
    console.print(f"canopy {__version__}")


class _Stopped(Exception):
    """A stop signal (SIGINT, SIGTERM, SIGHUP) reached ``canopy serve``."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _raise_stopped(signum: int, frame) -> None:
    raise _Stopped(signum)


@app.command()
def serve(
    host: str = typer.Option("127.0.0.1", help="address to bind"),
    port: int = typer.Option(8000, min=1, max=65535, help="TCP port"),
) -> None:
    """Run the HTTP API (OpenAPI docs at /docs). Refuses to start on an unmigrated database, and
    outside CANOPY_PROFILE=demo while an enabled demo user exists (demo: makes the demo users).

    On the embedded default, Ctrl-C, SIGTERM and SIGHUP stop the embedded PostgreSQL server too,
    unless other Canopy processes still use it, or it was already running (held by no Canopy
    process) before ``serve`` started: then it is left running and ``serve`` says so.
    """
    import signal

    import uvicorn

    from .api.app import create_app
    from .config import get_settings
    from .db import embedded
    from .db.engine import get_engine
    from .errors import BackendError

    settings = get_settings()
    pg_dir = None if settings.database_url else settings.pg_dir
    ours = True
    if pg_dir is not None:
        running, holders = embedded.server_state(pg_dir)
        ours = running is None or bool([p for p in holders if p != os.getpid()])
    # uvicorn handles SIGINT/SIGTERM itself while it serves, then restores these handlers and
    # raises the signal again: it arrives here as _Stopped, so the finally below always runs.
    # SIGHUP (not uvicorn's) asks a running server for the same graceful shutdown; one that is
    # ignored (nohup) stays ignored.
    server = None
    hup: list[int] = []

    def on_hup(signum: int, frame) -> None:
        if server is not None:
            hup.append(signum)
            server.should_exit = True
        else:
            raise _Stopped(signum)

    stop_signals = [signal.SIGINT, signal.SIGTERM]
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
        stop_signals.append(signal.SIGHUP)
    previous = {sig: signal.signal(sig, on_hup if sig == signal.SIGHUP else _raise_stopped) for sig in stop_signals}
    code = 0
    try:
        engine = get_engine()
        application = create_app(engine)
        _demo_guard(engine, settings.profile)
        server = uvicorn.Server(uvicorn.Config(application, host=host, port=port, log_level="info"))
        server.run()
        if hup:
            err_console.print("canopy serve: stopped by SIGHUP")
        elif not server.started:  # uvicorn logged why (e.g. the address is in use)
            err_console.print(f"[red]error:[/red] the HTTP server did not start on {host}:{port}")
            code = 1
    except BackendError as exc:
        err_console.print(f"[red]error:[/red] {exc}")
        code = 2
    except _Stopped as exc:
        err_console.print(f"canopy serve: stopped by {signal.Signals(exc.signum).name}")
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if pg_dir is not None:
            note = embedded.release(pg_dir, stop=ours)
            if note:
                err_console.print(note)
    if code:
        raise typer.Exit(code)


def _demo_guard(engine, profile: str) -> None:
    """``serve``'s users check: the demo profile (re)makes the demo users and prints their new
    passwords; any other profile refuses to start while an enabled demo user exists."""
    from sqlalchemy.orm import Session

    from .auth import check_no_demo_users, ensure_demo_users

    with Session(engine) as session:
        if profile == "demo":
            users = ensure_demo_users(session)
            session.commit()
            err_console.print("CANOPY_PROFILE=demo: demo users (passwords new at each start):")
            for name, password, role in users:
                err_console.print(f"  {name}  {password}  ({role}, every facility)", highlight=False)
        else:
            check_no_demo_users(session, profile)


@app.command()
def demo(
    home: str = typer.Option(None, help="data folder (default: $CANOPY_HOME or ./.canopy)"),
    fleet_hours: float = typer.Option(2.0, min=0.05, max=48, help="simulated hours of demo-fleet telemetry"),
    live_seconds: float = typer.Option(10.0, min=2, max=3600, help="wall seconds of the live ingest step"),
    no_serve: bool = typer.Option(False, "--no-serve", help="exit after printing the URLs instead of serving "
                                  "the web pages and the 3D view until Ctrl-C"),
) -> None:
    """Run everything that exists end to end on the embedded default, printing each step; then serve
    the web pages, the 3D view and the Rerun recording's path until Ctrl-C (unless --no-serve)."""
    from .demo import run_demo

    run_demo(home=home, console=console, fleet_hours=fleet_hours, live_seconds=live_seconds, serve=not no_serve)


app.add_typer(bench_app, name="bench")


def main() -> None:
    """Console-script entry point: domain errors become one red line and exit code 2."""
    from twin.errors import TwinError

    from rich.markup import escape

    from .errors import BackendError, ConfigError

    try:
        app()
    except ConfigError as exc:
        for line in str(exc).splitlines():
            err_console.print(f"[red]configuration error:[/red] {escape(line)}", soft_wrap=True)
        sys.exit(2)
    except (BackendError, TwinError) as exc:
        # soft_wrap: one line whatever the terminal width (a message keeps its own newlines);
        # escape: a message's own brackets ("[0, 80] m/s") are text, not markup
        err_console.print(f"[red]error:[/red] {escape(str(exc))}", soft_wrap=True)
        sys.exit(2)


if __name__ == "__main__":  # python -m backend.cli (the demo starts the 3D view this way)
    main()
