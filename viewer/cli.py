"""``canopy view``: the facility's 3D view in a browser (Viser).

``canopy view --facility FILE_OR_ID [--live | --run RUN_ID | --from T --to T | --twin-days N |
--whatif RUN_ID] [--port P] [--host H] [--api URL] [--token T] [--connect EP] [--listen EP] [--no-block]``

Exactly one data source:

``--twin-days N``
    simulate the facility with its twin for N days (:func:`viewer.twin_source.frames_from_twin`),
    no backend needed;
``--from T --to T``
    stored telemetry from the backend's HTTP API (``--api``) between two times (ISO 8601, e.g.
    ``2025-06-01T00:00Z``, or ns since the epoch), via :func:`viewer.client.fetch_frames`;
``--run RUN_ID``
    a stored simulated run (its whole time axis, or ``--from/--to`` of it);
``--live``
    the facility's live Zenoh telemetry (:class:`viewer.live.LiveFeed`);
``--whatif RUN_ID``
    a stored what-if run of the facility (``GET /api/v1/whatif/{id}/frames`` of ``--api``, with
    ``--token`` / ``CANOPY_TOKEN``): its current arm on the slider and its proposed arm in the
    what-if overlay, on from the start (``--whatif-display side-by-side`` or ``difference``).

``--no-block`` builds the view, prints its URL and what it loaded, and exits (scripts, checks).
"""

from __future__ import annotations

import os
from datetime import datetime, timezone
from typing import Optional

import typer

__all__ = ["app", "parse_time_ns", "view"]

app = typer.Typer(help="The facility's 3D view in a browser (Viser).", add_completion=False)

DEFAULT_API = "http://127.0.0.1:8000"
#: Zenoh endpoint of ``--live`` without ``--connect``/``--listen``: the local router, as ``canopy edge run``.
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
#: End of the window of ``--run`` without ``--from/--to``: 2100-01-01T00:00Z [ns].
RUN_WINDOW_END_NS = 4_102_444_800 * 10**9


def parse_time_ns(text: str, *, what: str) -> int:
    """ns since the epoch from ISO 8601 (naive = UTC) or an integer of ns."""
    s = text.strip()
    if s.lstrip("-").isdigit():
        v = int(s)
        if v < 0:
            raise typer.BadParameter(f"{what}: expected a time at or after 1970-01-01T00:00:00Z, found {text!r}")
        return v
    try:
        dt = datetime.fromisoformat(s.replace("Z", "+00:00"))
    except ValueError:
        raise typer.BadParameter(f"{what}: expected an ISO 8601 time (2025-06-01T00:00Z) or ns since the "
                                 f"epoch, found {text!r}") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return int(round(dt.timestamp() * 1e6)) * 1000


@app.command()
def view(
    facility: str = typer.Option(..., "--facility", help="facility TOML file or shipped facility id"),
    live: bool = typer.Option(False, "--live", help="follow the facility's live Zenoh telemetry"),
    run: Optional[str] = typer.Option(None, "--run", help="show a stored simulated run (an accelerated edge's)"),
    start: Optional[str] = typer.Option(None, "--from", help="start time (ISO 8601 or ns)"),
    end: Optional[str] = typer.Option(None, "--to", help="end time (ISO 8601 or ns), exclusive"),
    twin_days: Optional[float] = typer.Option(None, "--twin-days", help="simulate N days with the twin (no backend)"),
    whatif: Optional[int] = typer.Option(None, "--whatif", help="show a stored what-if run: current vs proposed"),
    whatif_display: str = typer.Option("side-by-side", "--whatif-display",
                                       help="what-if overlay at the start: side-by-side or difference"),
    token: Optional[str] = typer.Option(None, "--token", envvar="CANOPY_TOKEN",
                                        help="API token for --whatif (canopy user token); default $CANOPY_TOKEN"),
    seed: int = typer.Option(0, "--seed", help="weather/sensor seed of --twin-days"),
    period_s: float = typer.Option(60.0, "--period", help="frame period of --twin-days in seconds, a multiple of 10"),
    port: int = typer.Option(8080, "--port", help="TCP port of the view (0: any free port)"),
    host: str = typer.Option("127.0.0.1", "--host", help="address to listen on"),
    api: str = typer.Option(None, "--api", help=f"backend URL (default $CANOPY_API_URL, else {DEFAULT_API})"),
    connect: list[str] = typer.Option(None, "--connect", help="Zenoh endpoint to dial (repeatable, --live; default tcp/127.0.0.1:7447 when no --listen)"),
    listen: list[str] = typer.Option(None, "--listen", help="Zenoh endpoint to listen on (repeatable, --live)"),
    mode: str = typer.Option("peer", "--mode", help="Zenoh session mode of --live: peer or client"),
    no_block: bool = typer.Option(False, "--no-block", help="build the view, print its URL and exit"),
    rerun_out: Optional[str] = typer.Option(None, "--rerun", help="also write the frames shown as a Rerun recording (.rrd)"),
    env_map: bool = typer.Option(True, "--env-map/--no-env-map", help="image-based lighting (off: faster on "
                                 "software WebGL, e.g. a browser without a GPU)"),
) -> None:
    """Open the 3D view of a facility: zones coloured by VPD deviation, sensors by quality,
    equipment by power, alarms as markers; a time slider, play/pause, zone readouts and charts."""
    from viewer.app import FacilityView, load_facility_spec

    sources = [n for n, on in (("--live", live), ("--run", run is not None),
                               ("--from/--to", (start is not None or end is not None) and run is None),
                               ("--twin-days", twin_days is not None), ("--whatif", whatif is not None)) if on]
    if len(sources) != 1:
        raise typer.BadParameter(f"source: expected exactly one of --live, --run, --from/--to, --twin-days, "
                                 f"--whatif; found {sources or 'none'}")
    displays = {"side-by-side": "side by side", "difference": "difference"}
    if whatif_display not in displays:
        raise typer.BadParameter(f"--whatif-display: expected side-by-side or difference, found {whatif_display!r}")
    if not 0 <= port <= 65535:
        raise typer.BadParameter(f"--port: expected an integer in [0, 65535], found {port}")
    if mode not in ("peer", "client"):
        raise typer.BadParameter(f"--mode: expected peer or client, found {mode!r}")
    wants_api = run is not None or start is not None or end is not None or whatif is not None
    fac = load_facility_spec(facility, api=(api or os.environ.get("CANOPY_API_URL") or DEFAULT_API)
                             if wants_api else None)
    frames = compare = None
    overlay = note = None
    if whatif is not None:
        from viewer.client import FramesError, fetch_whatif_frames

        url = api or os.environ.get("CANOPY_API_URL") or DEFAULT_API
        try:
            frames, compare, info = fetch_whatif_frames(url, whatif, token=token, facility_id=fac.id, spec=fac)
        except FramesError as exc:
            raise typer.BadParameter(str(exc), param_hint="--whatif") from None
        overlay = displays[whatif_display]
        rec = info.get("recipes", {})
        note = (f"what-if run {whatif}: current {rec.get('current')} vs proposed {rec.get('proposed')} "
                f"({info.get('period_s', 0) / 60:g}-min means)")
        typer.echo(f"{note}; series sha256 {info.get('series_sha256')}")
    elif twin_days is not None:
        if not 0 < twin_days <= 30:
            raise typer.BadParameter(f"--twin-days: expected in (0, 30] day, found {twin_days}")
        from viewer.twin_source import frames_from_twin

        typer.echo(f"simulating {fac.id} ({len(fac.zones)} zones) for {twin_days:g} day with the twin ...")
        frames = frames_from_twin(fac, days=twin_days, seed=seed, period_s=period_s)
    elif run is not None or start is not None or end is not None:
        if run is not None and start is None and end is None:
            s_ns, e_ns = 0, RUN_WINDOW_END_NS  # a run's whole (simulated) time axis
        else:
            if start is None or end is None:
                raise typer.BadParameter(f"--from/--to: expected both, found --from {start!r} --to {end!r}")
            s_ns, e_ns = parse_time_ns(start, what="--from"), parse_time_ns(end, what="--to")
            if e_ns <= s_ns:
                raise typer.BadParameter(f"--to: expected after --from ({start}), found {end}")
        from viewer.client import FramesError, fetch_frames

        url = api or os.environ.get("CANOPY_API_URL") or DEFAULT_API
        try:
            frames = fetch_frames(url, fac.id, s_ns, e_ns, run=run, spec=fac)
        except FramesError as exc:
            raise typer.BadParameter(str(exc), param_hint="--api") from None
        if frames.n == 0:
            raise typer.BadParameter(f"source: expected telemetry for {fac.id} in the window, found none")
    if rerun_out is not None:
        if frames is None:
            raise typer.BadParameter("--rerun: expected a recorded source (--from/--to, --run, --twin-days or "
                                     "--whatif), found --live")
        from viewer.recording import write_rrd

        rec = write_rrd(frames, rerun_out, spec=fac)
        typer.echo(f"wrote {rec.path} ({sum(rec.samples.values())} samples, {rec.size_bytes / 1e6:.1f} MB)")
    v = FacilityView(fac, frames, port=port, host=host, compare=compare, env_map=env_map, overlay=overlay, note=note)
    feed = None
    if live:
        from viewer.live import LiveFeed

        if not connect and not listen:
            connect = [DEFAULT_CONNECT]  # the router edges and live workers meet at (docs/edge.md)
        feed = LiveFeed(v, connect=connect, listen=listen or (), mode=mode)  # type: ignore[arg-type]
    what = "live telemetry" if live else f"{frames.n} frames"
    typer.echo(f"{fac.id}: {len(v.zone_ids)} zones, {v.scene.n_sensors} sensors, {what}; "
               f"scene built in {v.scene_build_s:.3f} s")
    typer.echo(f"open {v.url}")
    if no_block:
        if feed is not None:
            feed.close()
        v.stop()
        return
    try:
        v.block()
    finally:
        if feed is not None:
            feed.close()


if __name__ == "__main__":
    app()
