"""``canopy demo``: everything that exists, end to end, on the embedded default.

Each step prints what it did; a failing step stops the demo with its error (exit code 2 from the
CLI). Later capabilities add their steps here.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
from rich.console import Console

from .config import Settings


def _step(console: Console, title: str) -> None:
    console.rule(f"[bold]{title}")


def _serve_once(app, console: Console) -> dict:
    """Run the API on a loopback port in a thread, query /healthz, stop it."""
    import socket

    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20
        while not server.started:
            if time.monotonic() > deadline or not thread.is_alive():
                raise RuntimeError("the API server did not start within 20 s")
            time.sleep(0.05)
        base = f"http://127.0.0.1:{port}"
        health = httpx.get(f"{base}/healthz", timeout=10).json()
        facilities = httpx.get(f"{base}/api/v1/facilities", timeout=10).json()
        docs = httpx.get(f"{base}/openapi.json", timeout=10).json()
        console.print(f"GET {base}/healthz -> {health['status']} (PostgreSQL {health['database'].get('server_version')}, "
                      f"schema {health['database'].get('revision')})")
        console.print(f"GET {base}/api/v1/facilities -> {len(facilities)} facilities")
        console.print(f"OpenAPI: {len(docs['paths'])} paths documented at {base}/docs")
        return health
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def shipped_facilities() -> list[Path]:
    """The example facility specs in ``datasets/facilities`` (libraries of templates/recipes excluded)."""
    from twin.spec.load import DATA_DIR

    return sorted(p for p in DATA_DIR.glob("*.toml") if p.stem not in {"equipment-templates", "recipes"})


def run_demo(*, home: str | None = None, console: Console | None = None) -> dict:
    """Run the demo; return a summary dict (used by the tests)."""
    console = console or Console()
    settings = Settings(home=Path(home)) if home else Settings()
    summary: dict = {}

    from .db import migrate
    from .db.engine import database_url, make_engine

    _step(console, "1. database")
    url = database_url(settings)
    engine = make_engine(url)
    before, after = migrate.upgrade(engine)
    where = "embedded PostgreSQL under " + str(settings.pg_dir) if not settings.database_url else "DATABASE_URL"
    console.print(f"{where}: schema {before or '(empty)'} -> {after}")
    summary["revision"] = after

    _step(console, "2. facility catalogue")
    from sqlalchemy.orm import Session

    from .catalog import register_file

    registered = []
    with Session(engine) as session:
        for path in shipped_facilities():
            reg = register_file(session, path, replace=True)
            registered.append(reg)
            console.print(f"{path.name}: {reg.facility_id} ({reg.zones} zones, {reg.points} points)")
        session.commit()
    summary["facilities"] = {r.facility_id: {"zones": r.zones, "points": r.points} for r in registered}

    _step(console, "3. psychrometrics (paper eqs. 1, 2, 5)")
    from twin import psychro

    vpd = float(psychro.vpd_air_kpa(24.0, 55.0))
    rh = float(psychro.rh_for_vpd(25.5, vpd))
    console.print(f"24.0 °C / 55 % RH -> VPD {vpd:.3f} kPa; the same VPD at 25.5 °C needs {rh:.1f} % RH "
                  "(the paper's text says 52 %; its equations give this value)")
    summary["paper_point"] = {"vpd_kpa": vpd, "rh_at_25_5_pct": rh}

    _step(console, "4. API")
    from .api.app import create_app

    summary["health"] = _serve_once(create_app(engine), console)

    engine.dispose()
    console.rule("[green]demo finished")
    return summary
