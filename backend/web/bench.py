"""``canopy bench web``: how long the server takes to answer what each page asks for.

Runs against the database and archive the settings select (e.g. after ``canopy demo``), through
the real app in-process (``create_app`` over ASGI, no socket): for the window ``--from``/``--to``
it requests, one after the other, everything a page's modules request, and reports per page the
wall time of the whole set (``<page>_wall_s``; a browser sends them in parallel, so this is an
upper bound of the server's part) and the bytes answered (``<page>_bytes``), the requests the
server refused (``<page>_refused``: a page shows their message; named in the notes), the buckets a
zone plot draws (``zone_buckets``) and the resolution picked. Each set runs twice; the second
(``*_again_wall_s``) is what a repeated visit costs. Nothing is extrapolated.
"""

from __future__ import annotations

import time
from urllib.parse import quote, urlencode

import typer


def bench(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    start: str = typer.Option(..., "--from", help="window start, ISO 8601 (whole minute)"),
    end: str = typer.Option(..., "--to", help="window end (exclusive), ISO 8601"),
) -> None:
    """Wall time and size of the answers behind the Fleet, Site, Zone and Alarms pages."""
    from fastapi.testclient import TestClient

    from twin.figures import emit

    from ..api.app import create_app
    from ..db.engine import get_engine
    from .data import page_window

    engine = get_engine()
    win = urlencode({"start": start, "end": end})
    with engine.connect() as conn:
        w = page_window(conn, start, end)
    fig: dict = {"resolution": w.resolution}
    notes: list[str] = []
    with TestClient(create_app(engine)) as c:
        facilities = c.get("/api/v1/facilities").json()
        if not facilities:
            raise typer.BadParameter("no facility is registered: run `canopy demo` or ingest telemetry first")
        fac = facilities[0]["id"]
        zones = c.get(f"/api/v1/facilities/{quote(fac, safe='')}/zones").json()
        zid = zones[0]["id"] if zones else None
        sets = {
            "fleet": [f"/ui/fleet?{win}", f"/api/v1/sites/kpis?{win}", f"/api/v1/sites/ranking?{win}",
                      *[f"/ui/data/facilities/{quote(f['id'], safe='')}/trend?{win}" for f in facilities]],
            "site": [f"/ui/sites/{quote(fac, safe='')}?{win}", "/api/v1/facilities",
                     f"/api/v1/facilities/{quote(fac, safe='')}/zones",
                     f"/api/v1/sites/kpis?{win}&facility={quote(fac, safe='')}",
                     f"/ui/data/facilities/{quote(fac, safe='')}/trend?{win}"],
            "alarms": ["/ui/alarms", "/api/v1/anomalies/summary", "/api/v1/alarms?limit=200"],
        }
        if zid is not None:
            sets["zone"] = [f"/ui/sites/{quote(fac, safe='')}/zones/{quote(zones[0]['key'], safe='')}?{win}",
                            f"/ui/data/zones/{zid}/climate?{win}", f"/api/v1/zones/{zid}/coverage?{win}"]
        for name, urls in sets.items():
            for suffix in ("", "_again"):
                t0 = time.perf_counter()
                size = 0
                refused = []
                for u in urls:
                    r = c.get(u)
                    if r.status_code != 200:  # timed too: the page shows the refusal
                        refused.append(f"GET {u.split('?')[0]}: {r.status_code} {r.json().get('detail')}")
                    size += len(r.content)
                fig[f"{name}{suffix}_wall_s"] = time.perf_counter() - t0
            fig[f"{name}_bytes"] = size
            fig[f"{name}_requests"] = len(urls)
            fig[f"{name}_refused"] = len(refused)
            notes.extend(refused)
        if zid is not None:
            fig["zone_buckets"] = len(c.get(f"/ui/data/zones/{zid}/climate?{win}").json()["t"])
    fig["facilities"] = len(facilities)
    emit("canopy bench web", fig, json_out=json_out,
         notes=notes + [f"window {w.start:%Y-%m-%dT%H:%MZ} .. {w.end:%Y-%m-%dT%H:%MZ}; site and zone pages of {fac}; "
                "stored data of the configured database, in-process ASGI (no network)"])
