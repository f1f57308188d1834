"""The web pages: a shared layout (``templates/base.html``), the log-in page and the fleet
manager's pages (Fleet, Site, Zone, Compare, Alarms), served by :func:`install` on the API's app.

Pages are rendered on the server with Jinja2 (layout, navigation, forms, the window to show) and
filled in the browser by small ES modules (``static/js/``) that read the JSON API (``/api/v1``) and
the page-data routes of :mod:`backend.web.data`, and draw plots with the vendored uPlot
(``static/vendor/uplot/``). Nothing is loaded from another origin: the pages are sent with a
``Content-Security-Policy`` allowing only this server (``docs/viewer.md``, "Web pages").
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from .data import router as data_router
from .pages import router as pages_router
from .pages_workflow import router as workflow_pages_router

#: Stylesheet, page modules and vendored libraries, served at ``/ui/static``.
STATIC_DIR = Path(__file__).resolve().parent / "static"


def install(app: FastAPI) -> None:
    """Serve the pages, their page-data routes and their static files on ``app``."""
    app.mount("/ui/static", StaticFiles(directory=STATIC_DIR), name="web-static")
    app.include_router(pages_router)
    app.include_router(workflow_pages_router)
    app.include_router(data_router)
