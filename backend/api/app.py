"""The Canopy cloud service (FastAPI). ``create_app`` refuses to start on an unmigrated database."""

from __future__ import annotations

import asyncio
import logging
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DataError

from .. import __version__
from ..db import migrate
from ..db.engine import ping
from .alarms import router as alarms_router
from .anomalies import router as anomalies_router
from .auth import router as auth_router
from .catalog import router as catalog_router
from .deps import EngineDep
from .errors import install as install_error_handlers
from .frames import router as frames_router
from .ingest import router as ingest_router
from .sites import router as sites_router
from .models import router as models_router
from .telemetry import router as telemetry_router
from .whatif import router as whatif_router
from .workflow import router as workflow_router
from .audit import router as audit_router
from .. import web

log = logging.getLogger(__name__)

#: Swagger UI's script, stylesheet and icon, served locally (``static/swagger-ui/README.md``).
STATIC_DIR = Path(__file__).resolve().parent / "static"


async def _anchor_audit(app: FastAPI, engine: Engine) -> None:
    """Every ``CANOPY_AUDIT_ANCHOR_S`` seconds (the settings; 0: never) write the audit log's head
    hash to the archive (:func:`backend.audit.anchor`), in a worker thread; a failure is logged and
    retried at the next period."""
    from ..config import get_settings

    period = get_settings().audit_anchor_s
    if not period:
        return

    def once() -> None:
        from sqlalchemy.orm import Session

        from ..archive.store import open_store
        from ..audit import anchor

        store = getattr(app.state, "archive", None) or open_store()
        with Session(engine) as s, s.begin():
            a = anchor(s, store)
            if a is not None:
                log.info("audit head %d anchored as %s", a.seq, a.archive_key)

    while True:
        await asyncio.sleep(period)
        try:
            await asyncio.to_thread(once)
        except Exception:  # noqa: BLE001 - the next period tries again; the API keeps serving
            log.exception("anchoring the audit log failed")


def create_app(engine: Engine, *, check_schema: bool = True, anomaly_detect: Any = None, anomaly_model: Any = None,
               alarm_session: Any = None) -> FastAPI:
    """Build the app around ``engine``.

    ``anomaly_detect`` is the detector ``POST /api/v1/facilities/{id}/anomalies/detect`` runs
    (a callable ``zones -> detections``; default ``fleet.anomaly.detect.detect_facility`` with
    ``anomaly_model``, a model or its path); ``alarm_session`` a Zenoh session on which new and
    extended anomaly alarms are published (``canopy/<facility>/alarm``; None: not published).

    With ``check_schema`` (the default, and what ``canopy serve`` uses) the schema revision is
    checked before the app is returned: an unmigrated database raises
    :class:`backend.errors.DatabaseNotMigrated` whose message names ``canopy db upgrade``.
    """
    if check_schema:
        migrate.check_migrated(engine)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        anchoring = asyncio.create_task(_anchor_audit(app, engine))
        yield
        anchoring.cancel()
        jobs = getattr(app.state, "model_jobs", None)
        if jobs is not None:
            jobs.shutdown()
        engine.dispose()

    app = FastAPI(
        title="Canopy",
        version=__version__,
        summary="Digital twin and fleet analytics for controlled-environment agriculture",
        lifespan=lifespan,
        docs_url=None,  # served below from local assets instead of a CDN
        redoc_url=None,  # ReDoc would load its script from a CDN; /docs is the documentation
    )
    app.state.engine = engine
    app.state.anomaly_detect = anomaly_detect
    app.state.anomaly_model = anomaly_model
    app.state.alarm_session = alarm_session
    install_error_handlers(app)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url, title=f"{app.title} API",
            swagger_js_url="/static/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url="/static/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/static/swagger-ui/favicon-32x32.png",
            oauth2_redirect_url=app.swagger_ui_oauth2_redirect_url)

    @app.get(app.swagger_ui_oauth2_redirect_url, include_in_schema=False)
    def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.exception_handler(DataError)
    async def data_error(request: Request, exc: DataError) -> JSONResponse:
        # A request value PostgreSQL cannot hold in its column (an id beyond the integer range...)
        # is the client's error, not the server's: 422 with the database's own words.
        reason = " ".join(str(getattr(exc, "orig", exc)).split()) or type(exc).__name__
        return JSONResponse({"detail": f"a value in the request is out of range for the database: {reason}",
                             "error": "DataError"}, status_code=422)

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
    app.include_router(frames_router)
    app.include_router(alarms_router)
    app.include_router(anomalies_router)
    app.include_router(sites_router)
    app.include_router(models_router)
    app.include_router(auth_router)
    app.include_router(whatif_router)
    app.include_router(workflow_router)
    app.include_router(audit_router)
    web.install(app)  # the web pages at / and /ui/... (backend/web, docs/viewer.md "Web pages")
    return app
