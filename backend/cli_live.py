"""``canopy ingest-live run``: the live ingest service (Zenoh subscriber, optional MQTT bridge).

Subscribes to ``canopy/*/*/telemetry`` on a Zenoh session with explicit endpoints (scouting off),
commits the samples to PostgreSQL every flush and folds them into the rollups, archives MCAP segments, backfills gaps from
the edges' history queryables (see ``docs/ingest.md``, "Live ingest"). With ``--mqtt`` the same
messages are also taken from an MQTT broker. Runs until ``--duration`` seconds or Ctrl-C, then
flushes, archives the open segments and prints the counters.
"""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path

import typer
from rich.console import Console

app = typer.Typer(help="Live ingest of Zenoh (and MQTT) telemetry into rollups and the archive.",
                  add_completion=False, no_args_is_help=True)
console = Console(soft_wrap=True)
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


@app.callback()
def main() -> None:
    """Live ingest of Zenoh (and MQTT) telemetry into rollups and the archive."""


@app.command()
def run(
    connect: list[str] = typer.Option(None, "--connect", help=f"Zenoh endpoint to dial (repeatable; default "
                                                              f"{DEFAULT_ROUTER} when no --listen is given)"),
    listen: list[str] = typer.Option(None, "--listen", help="Zenoh endpoint to listen on (repeatable)"),
    mode: str = typer.Option("peer", help="Zenoh session mode: peer or client"),
    mqtt: str = typer.Option(None, "--mqtt", help="also ingest from this MQTT broker, HOST[:PORT]"),
    duration: float = typer.Option(None, "--duration", help="stop after this many seconds (default: run until Ctrl-C)"),
    flush_interval: float = typer.Option(0.5, help="flush period, seconds"),
    segment_seconds: float = typer.Option(600.0, help="MCAP segment length, seconds of wall time"),
    fold_interval: float = typer.Option(30.0, help="seconds between folds of committed samples into the rollups"),
    archive: Path = typer.Option(None, help="local archive folder (default: $CANOPY_ARCHIVE_URL, else "
                                 "$CANOPY_ARCHIVE_DIR or $CANOPY_HOME/archive)"),
    json_out: bool = typer.Option(False, "--json", help="print the final counters as one JSON object"),
    facility: list[str] = typer.Option(None, "--facility", help="ingest only this facility (repeatable): this "
                                       "worker's share of the key space; default every facility"),
) -> None:
    """Run the live ingest until --duration or Ctrl-C; print the counters."""
    from twin.telemetry.keyspace import zenoh_config

    from .archive.store import open_store
    from .cli_common import checked_engine
    from .errors import BackendError
    from .ingest.live.ingest import LiveIngest
    from .ingest.mqtt_bridge import MqttBridge, parse_hostport

    if mode not in ("peer", "client"):
        raise typer.BadParameter(f"--mode: expected peer or client, found {mode!r}")
    if duration is not None and not duration > 0:
        raise typer.BadParameter(f"--duration: expected > 0 s, found {duration}")
    connect = list(connect or [])
    listen = list(listen or [])
    if not connect and not listen:
        connect = [DEFAULT_ROUTER]
    try:
        host_port = parse_hostport(mqtt) if mqtt else None
        engine = checked_engine()
        store = open_store(archive_dir=archive)
    except BackendError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    try:
        ing = LiveIngest(engine, store, session_config=zenoh_config(mode=mode, connect=connect, listen=listen),
                         flush_interval_s=flush_interval, segment_seconds=segment_seconds,
                         fold_interval_s=fold_interval, facilities=facility or None)
    except BackendError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    stop = threading.Event()
    prev = signal.signal(signal.SIGINT, lambda *_: stop.set())
    bridge = None
    try:
        ing.start()
        if host_port is not None:
            bridge = MqttBridge(host_port[0], host_port[1], sink=ing, topics=ing.mqtt_topics)
            bridge.start()
        console.print(f"live ingest: zenoh connect={connect} listen={listen} keys={ing.key_exprs}"
                      + (f", mqtt {host_port[0]}:{host_port[1]}" if host_port else ""), style="dim")
        stop.wait(duration)
    except BackendError as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    finally:
        signal.signal(signal.SIGINT, prev)
        if bridge is not None:
            bridge.stop()
        ing.stop()
    s = ing.summary()
    if json_out:
        typer.echo(json.dumps(s))
        return
    for k, v in s.items():
        console.print(f"{k}: {v}")


@app.command()
def router(
    listen: list[str] = typer.Option(None, "--listen", help="endpoint to listen on (repeatable; default "
                                     f"{DEFAULT_ROUTER.replace('127.0.0.1', '0.0.0.0')})"),
    connect: list[str] = typer.Option(None, "--connect", help="another router to dial (repeatable)"),
    duration: float = typer.Option(None, "--duration", help="stop after this many seconds (default: until Ctrl-C)"),
) -> None:
    """Run a Zenoh router (the library's router mode, for hosts without ``zenohd``): edges and
    live-ingest workers connect to it in client mode, and workers split the key space with
    ``run --facility``."""
    import zenoh

    from twin.telemetry.keyspace import zenoh_config

    if duration is not None and not duration > 0:
        raise typer.BadParameter(f"--duration: expected > 0 s, found {duration}")
    listen = list(listen or [DEFAULT_ROUTER.replace("127.0.0.1", "0.0.0.0")])
    try:
        session = zenoh.open(zenoh_config(mode="router", listen=listen, connect=list(connect or [])))
    except zenoh.ZError as exc:
        console.print(f"[red]error:[/red] Zenoh router on {listen}: {exc}")
        raise typer.Exit(2) from None
    stop = threading.Event()
    prev = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        console.print(f"zenoh router: listening on {listen}" + (f", connected to {list(connect)}" if connect else ""),
                      style="dim")
        stop.wait(duration)
    finally:
        signal.signal(signal.SIGINT, prev)
        session.close()
