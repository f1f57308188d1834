"""``canopy export``: recordings of a facility's telemetry for other tools.

``canopy export rerun --facility ID --from T --to T --out OUT.rrd [--api URL | --mcap FILE ...]
[--spec FACILITY.toml] [--resolution auto|raw|1m|15m|1h] [--serve]``

Reads the facility's frames from the backend's HTTP API (``GET /api/v1/facilities/{id}/frames``,
default ``http://127.0.0.1:8000``, or ``CANOPY_API_URL``) or from MCAP telemetry files
(``--mcap``, repeatable), writes a Rerun recording (:func:`viewer.recording.write_rrd`) and with
``--serve`` serves it in Rerun's web viewer on 127.0.0.1 until interrupted (when the installed
``rerun`` CLI is built with its web viewer).
"""

from __future__ import annotations

import os
import subprocess
from datetime import datetime, timezone
from pathlib import Path

import typer

app = typer.Typer(help="Export a facility's telemetry as recordings for other tools (Rerun).",
                  no_args_is_help=True)

DEFAULT_API = "http://127.0.0.1:8000"


@app.callback()
def _group() -> None:
    """Export a facility's telemetry as recordings for other tools (Rerun)."""


def parse_time(value: str, option: str) -> int:
    """ISO 8601 date-time (no offset: UTC) to ns since the Unix epoch; BadParameter naming ``option``."""
    try:
        dt = datetime.fromisoformat(value.strip())
    except ValueError:
        raise typer.BadParameter(f"expected an ISO 8601 date-time such as 2025-06-02T00:00:00Z, found {value!r}",
                                 param_hint=option) from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    delta = dt - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * 10**9 + delta.microseconds * 1000


def rerun_cli_path() -> Path:
    """The ``rerun`` executable the installed rerun-sdk ships."""
    import rerun_cli

    return Path(rerun_cli.__file__).resolve().parent / "rerun"


def web_viewer_available() -> tuple[bool, str]:
    """Whether the installed ``rerun`` CLI bundles the web viewer (its ``--version`` lists the
    ``web_viewer`` feature), and the version line."""
    exe = rerun_cli_path()
    if not exe.is_file():
        return False, f"no rerun executable at {exe}"
    out = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=30,
                         env={**os.environ, "RERUN_ANALYTICS": "0"})
    line = (out.stdout or out.stderr).strip().splitlines()[0] if (out.stdout or out.stderr).strip() else ""
    feats = line.split("(", 1)[1].split(")", 1)[0].split() if "(" in line else []
    return "web_viewer" in feats, line


@app.command("rerun")
def rerun_cmd(
    facility: str = typer.Option(..., "--facility", help="facility id"),
    start: str = typer.Option(..., "--from", help="window start, ISO 8601 (no offset: UTC)"),
    end: str = typer.Option(..., "--to", help="window end (exclusive), ISO 8601"),
    out: Path = typer.Option(..., "--out", help="recording to write, ending in .rrd"),
    api: str = typer.Option(None, "--api", help=f"Canopy API base URL (default $CANOPY_API_URL or {DEFAULT_API})"),
    mcap: list[Path] = typer.Option(None, "--mcap", help="read these MCAP telemetry files instead of the API"),
    spec: Path = typer.Option(None, "--spec", help="facility TOML: zone layout, power per equipment class, "
                                                   "VPD targets (MCAP files carry theirs)"),
    resolution: str = typer.Option("auto", help="auto | raw | 1m | 15m | 1h (API only)"),
    run: str = typer.Option(None, "--run", help="a simulated run's id (API only)"),
    serve: bool = typer.Option(False, "--serve", help="then serve the recording in Rerun's web viewer on 127.0.0.1"),
    web_port: int = typer.Option(9090, "--web-port", min=1, max=65535, help="web viewer port (--serve)"),
) -> None:
    """Write a facility's zone telemetry over [--from, --to) as a Rerun recording."""
    from .client import FramesError, fetch_frames, frames_from_mcap
    from .recording import write_rrd

    s_ns, e_ns = parse_time(start, "--from"), parse_time(end, "--to")
    if e_ns <= s_ns:
        raise typer.BadParameter(f"expected a time after --from {start}, found {end}", param_hint="--to")
    if out.suffix != ".rrd":
        raise typer.BadParameter(f"expected a file name ending in .rrd, found {str(out)!r}", param_hint="--out")
    if mcap and (api is not None or run is not None):
        raise typer.BadParameter("give either --mcap files or --api/--run, found both", param_hint="--mcap")
    fac_spec = None
    if spec is not None:
        from twin.errors import SpecError
        from twin.spec.load import load_facility

        try:
            fac_spec = load_facility(spec)
        except (SpecError, OSError) as exc:
            raise typer.BadParameter(str(exc), param_hint="--spec") from None
    try:
        if mcap:
            frames = frames_from_mcap(mcap, spec=fac_spec, start_ns=s_ns, end_ns=e_ns)
            if frames.facility_id != facility:
                raise typer.BadParameter(f"expected files of facility {facility!r}, found {frames.facility_id!r}",
                                         param_hint="--mcap")
        else:
            url = api or os.environ.get("CANOPY_API_URL") or DEFAULT_API
            frames = fetch_frames(url, facility, s_ns, e_ns, resolution=resolution, run=run, spec=fac_spec)
    except FramesError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    try:
        summary = write_rrd(frames, out, spec=fac_spec)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--out") from None
    n_series = sum(1 for k in summary.samples if not k.endswith("/box"))
    typer.echo(f"wrote {summary.path} ({summary.size_bytes / 2**20:.1f} MiB): {frames.n} times x "
               f"{len(frames.zone_ids)} zones, {n_series} series, {len(frames.alarms)} alarms")
    if serve:
        ok, version = web_viewer_available()
        if not ok:
            typer.echo(f"--serve: the installed rerun CLI ({version}) does not bundle the web viewer; open the "
                       f"recording with the native viewer instead: rerun {summary.path}", err=True)
            raise typer.Exit(3)
        grpc_port = _free_port()
        typer.echo(f"serving the web viewer on http://127.0.0.1:{web_port} (recording on gRPC port {grpc_port}; "
                   "Ctrl-C stops it)")
        cmd = [str(rerun_cli_path()), str(summary.path), "--web-viewer", "--bind", "127.0.0.1",
               "--web-viewer-port", str(web_port), "--port", str(grpc_port)]
        proc = subprocess.Popen(cmd, env={**os.environ, "RERUN_ANALYTICS": "0", "BROWSER": "true"})
        try:
            proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


if __name__ == "__main__":
    app()
