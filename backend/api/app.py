"""The Canopy cloud service (FastAPI). ``create_app`` refuses to start on an unmigrated database."""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.responses import JSONResponse
from sqlalchemy.engine import Engine

from .. import __version__
from ..db import migrate
from ..db.engine import ping
from .alarms import router as alarms_router
from .catalog import router as catalog_router
from .deps import EngineDep
from .ingest import router as ingest_router
from .telemetry import router as telemetry_router


def create_app(engine: Engine, *, check_schema: bool = True) -> FastAPI:
    """Build the app around ``engine``.

    With ``check_schema`` (the default, and what ``canopy serve`` uses) the schema revision is
    checked before the app is returned: an unmigrated database raises
    :class:`backend.errors.DatabaseNotMigrated` whose message names ``canopy db upgrade``.
    """
    if check_schema:
        migrate.check_migrated(engine)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        yield
        engine.dispose()

    app = FastAPI(
        title="Canopy",
        version=__version__,
        summary="Digital twin and fleet analytics for controlled-environment agriculture",
        lifespan=lifespan,
    )
    app.state.engine = engine

    @app.get("/healthz", tags=["health"], summary="Service and database status")
    def healthz(engine: EngineDep) -> JSONResponse:
        db = ping(engine)
        if db["ok"]:
            try:
                db["revision"] = migrate.current_revision(engine)
                db["expected_revision"] = migrate.head_revision()
                db["migrated"] = db["revision"] == db["expected_revision"]
            except Exception as exc:  # noqa: BLE001 - health reports, never raises
                db.update(ok=False, error=f"{type(exc).__name__}: {exc}")
        healthy = db["ok"] and db.get("migrated", False)
        body = {"status": "ok" if healthy else "degraded", "version": __version__, "database": db}
        return JSONResponse(body, status_code=200 if healthy else 503)

    app.include_router(catalog_router)
    app.include_router(ingest_router)
    app.include_router(telemetry_router)
    app.include_router(alarms_router)
    return app
