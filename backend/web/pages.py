"""Page routes: each renders the shared layout around one page's skeleton; the page's ES module
(``static/js/<page>.js``) fills it from the API.

=================================================  ==================================================
``GET /``                                          redirects to ``/ui/fleet``
``GET /login``                                     log-in form (posts to ``/api/v1/auth/login``)
``GET /ui/fleet?start=&end=``                      every site: KPIs, rank, reasons, trends
``GET /ui/sites/{facility_id}?start=&end=``        one site: KPIs, zones, trends
``GET /ui/sites/{facility_id}/zones/{zone_key}``   one zone: T, RH, VPD, CO2 plots, coverage
``GET /ui/compare?site=A&site=B&start=&end=``      two or more sites side by side
``GET /ui/alarms?facility=&state=&source=...``     anomaly summary by category and the alarm list
=================================================  ==================================================

A missing ``start``/``end`` shows the last week of stored data (:func:`backend.web.data.page_window`);
a malformed one is answered 422 with the page and an error panel naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

import sqlalchemy as sa
from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse
from starlette.routing import NoMatchFound
from jinja2 import Environment, FileSystemLoader, select_autoescape

from ..api.deps import EngineDep
from ..db.models import Facility, Zone
from ..db.models_alarms import ANOMALY_CATEGORIES, DRIFT_CATEGORY
from .data import BadPageQuery, Window, page_window

router = APIRouter(include_in_schema=False)

TEMPLATES_DIR = Path(__file__).resolve().parent / "templates"
_env = Environment(loader=FileSystemLoader(TEMPLATES_DIR), autoescape=select_autoescape(["html"]),
                   trim_blocks=True, lstrip_blocks=True)
_env.filters["zip_self"] = lambda values: [(v, v) for v in values]  # options whose value is their text

#: Sent with every page: scripts, styles, images and requests from this server only (no CDN);
#: inline styles are allowed because uPlot positions its legend and cursor with them.
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
       "connect-src 'self'; font-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
       "frame-ancestors 'none'")


@dataclass(frozen=True)
class NavItem:
    label: str
    route: str  # the route's name; an entry whose route the app lacks is shown as unavailable


#: The main navigation, in order. Recipes, Approvals and the 3D view are pages other parts add
#: under these route names; until an app has them their entries are shown greyed out.
NAV: tuple[NavItem, ...] = (
    NavItem("Fleet", "web.fleet"),
    NavItem("Sites compare", "web.compare"),
    NavItem("Alarms", "web.alarms"),
    NavItem("Recipes", "web.recipes"),
    NavItem("Approvals", "web.approvals"),
    NavItem("3D view", "web.scene"),
)

#: Path of the users part's "who am I" route; the account area asks it when the app has it.
AUTH_ME = "/api/v1/auth/me"
SESSION_COOKIE = "canopy_session"


def _href(request: Request, route: str) -> str | None:
    """The path of the app's route named ``route``; None when the app has none."""
    try:
        return str(request.app.url_path_for(route))
    except NoMatchFound:
        return None


def _has_path(request: Request, path: str) -> bool:
    """Whether the app documents an API route at ``path`` (its OpenAPI document is built once)."""
    return path in request.app.openapi().get("paths", {})


def render(request: Request, template: str, *, title: str, current: str | None = None, status: int = 200,
           page_error: str | None = None, **ctx: Any) -> HTMLResponse:
    """The page ``template`` in the shared layout (navigation, account area, error panel)."""
    nav = [{"label": n.label, "href": _href(request, n.route), "current": n.route == current} for n in NAV]
    auth = _has_path(request, AUTH_ME)
    here = request.url.path + (f"?{request.url.query}" if request.url.query else "")
    html = _env.get_template(template).render(
        request=request, title=title, nav=nav, auth_available=auth,
        has_session=bool(request.cookies.get(SESSION_COOKIE)), login_href=f"/login?next={quote(here, safe='')}",
        page_error=page_error, **ctx)
    return HTMLResponse(html, status_code=status, headers={"Content-Security-Policy": CSP,
                                                           "X-Content-Type-Options": "nosniff",
                                                           "Referrer-Policy": "same-origin"})


def _window(engine, start: str | None, end: str | None, facility_id: str | None = None) -> tuple[Window | None, str | None]:
    with engine.connect() as conn:
        try:
            return page_window(conn, start, end, facility_id=facility_id), None
        except BadPageQuery as exc:
            return None, str(exc)


StartQ = Annotated[str | None, Query()]
EndQ = Annotated[str | None, Query()]


@router.get("/", name="web.home")
def home() -> RedirectResponse:
    return RedirectResponse("/ui/fleet", status_code=307)


@router.get("/login", name="web.login")
def login_page(request: Request, next: Annotated[str | None, Query()] = None) -> HTMLResponse:
    # Only a path on this server is followed after log-in (no open redirect): "/x", never "//host".
    target = next if next and next.startswith("/") and not next.startswith("//") and "\\" not in next else "/"
    return render(request, "login.html", title="Log in", next_path=target,
                  login_available=_has_path(request, "/api/v1/auth/login"))


@router.get("/ui/fleet", name="web.fleet")
def fleet_page(request: Request, engine: EngineDep, start: StartQ = None, end: EndQ = None) -> HTMLResponse:
    w, err = _window(engine, start, end)
    return render(request, "fleet.html", title="Fleet", current="web.fleet", window=w, page_error=err,
                  status=422 if err else 200)


@router.get("/ui/sites/{facility_id}", name="web.site")
def site_page(request: Request, facility_id: str, engine: EngineDep, start: StartQ = None, end: EndQ = None
              ) -> HTMLResponse:
    w, err = _window(engine, start, end, facility_id)
    return render(request, "site.html", title=f"Site {facility_id}", current="web.fleet", window=w,
                  facility_id=facility_id, page_error=err, status=422 if err else 200)


@router.get("/ui/sites/{facility_id}/zones/{zone_key}", name="web.zone")
def zone_page(request: Request, facility_id: str, zone_key: str, engine: EngineDep, start: StartQ = None,
              end: EndQ = None) -> HTMLResponse:
    with engine.connect() as conn:
        zone = conn.execute(sa.select(Zone.id, Zone.key, Zone.name, Zone.floor_area_m2, Zone.volume_m3)
                            .where(Zone.facility_id == facility_id, Zone.key == zone_key)).first()
    if zone is None:
        return render(request, "zone.html", title=f"Zone {zone_key}", current="web.fleet", window=None, zone=None,
                      facility_id=facility_id, zone_key=zone_key, status=404,
                      page_error=f"unknown zone {zone_key!r} of facility {facility_id!r}")
    w, err = _window(engine, start, end, facility_id)
    return render(request, "zone.html", title=f"Zone {zone.name} · {facility_id}", current="web.fleet", window=w,
                  zone=zone, facility_id=facility_id, zone_key=zone_key, page_error=err, status=422 if err else 200)


@router.get("/ui/compare", name="web.compare")
def compare_page(request: Request, engine: EngineDep, site: Annotated[list[str] | None, Query()] = None,
                 start: StartQ = None, end: EndQ = None) -> HTMLResponse:
    with engine.connect() as conn:
        facilities = conn.execute(sa.select(Facility.id, Facility.name).order_by(Facility.id)).all()
    chosen = list(dict.fromkeys(site or []))
    w, err = _window(engine, start, end)
    known = {f.id for f in facilities}
    unknown = [s for s in chosen if s not in known]
    if err is None and unknown:
        err = f"site: expected registered facility ids ({', '.join(sorted(known)) or 'none registered'}), found {', '.join(map(repr, unknown))}"
    return render(request, "compare.html", title="Sites compare", current="web.compare", window=w,
                  facilities=facilities, chosen=chosen, page_error=err, status=422 if err else 200)


#: The alarm list's filters, passed to ``GET /api/v1/alarms`` as given (the API validates them).
ALARM_FILTERS = ("facility", "zone", "state", "source", "category", "acknowledged", "start", "end", "limit")


@router.get("/ui/alarms", name="web.alarms")
def alarms_page(request: Request, engine: EngineDep) -> HTMLResponse:
    with engine.connect() as conn:
        facilities = conn.execute(sa.select(Facility.id, Facility.name).order_by(Facility.id)).all()
    filters = {k: request.query_params.get(k, "") for k in ALARM_FILTERS}
    return render(request, "alarms.html", title="Alarms", current="web.alarms", facilities=facilities,
                  categories=[*ANOMALY_CATEGORIES, DRIFT_CATEGORY], filters=filters)
