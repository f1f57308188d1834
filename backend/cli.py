"""The ``canopy`` command line.

The root app holds the service commands (``version``, ``serve``, ``demo``); every package
contributes its own sub-commands through the ``canopy.commands`` and ``canopy.bench`` entry-point
groups declared in ``pyproject.toml``, so this module does not import ``twin``, ``fleet`` or
``viewer`` directly.
"""

from __future__ import annotations

import sys
from importlib.metadata import entry_points

import typer
from rich.console import Console

from . import __version__

console = Console(soft_wrap=True)
err_console = Console(stderr=True)

app = typer.Typer(
    name="canopy",
    help="Canopy: digital twin and fleet analytics for controlled-environment agriculture.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(help="Benchmarks: each prints its figures (add --json for one JSON object).",
                        no_args_is_help=True)


@app.command()
def version() -> None:
    """Print the Canopy version."""
    console.print(f"canopy {__version__}")


@app.command()
def serve(
    host: str = typer.Option("127.0.0.1", help="address to bind"),
    port: int = typer.Option(8000, min=1, max=65535, help="TCP port"),
) -> None:
    """Run the HTTP API (OpenAPI docs at /docs). Refuses to start on an unmigrated database."""
    import uvicorn

    from .api.app import create_app
    from .db.engine import get_engine
    from .errors import BackendError

    try:
        application = create_app(get_engine())
    except BackendError as exc:
        err_console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from exc
    uvicorn.run(application, host=host, port=port, log_level="info")


@app.command()
def demo(
    home: str = typer.Option(None, help="data folder (default: $CANOPY_HOME or ./.canopy)"),
) -> None:
    """Run everything that exists end to end on the embedded default, printing each step."""
    from .demo import run_demo

    run_demo(home=home, console=console)


def _mount_plugins() -> None:
    for ep in sorted(entry_points(group="canopy.commands"), key=lambda e: e.name):
        app.add_typer(ep.load(), name=ep.name)
    benches = sorted(entry_points(group="canopy.bench"), key=lambda e: e.name)
    for ep in benches:
        bench_app.command(name=ep.name)(ep.load())
    if benches:
        app.add_typer(bench_app, name="bench")


_mount_plugins()


def main() -> None:
    """Console-script entry point: domain errors become one red line and exit code 2."""
    from twin.errors import TwinError

    from .errors import BackendError

    try:
        app()
    except (BackendError, TwinError) as exc:
        err_console.print(f"[red]error:[/red] {exc}")
        sys.exit(2)
