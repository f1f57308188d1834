"""Site benchmarking and fleet priors over HTTP (:mod:`backend.sites`).

* ``GET /api/v1/sites/kpis?start=&end=[&facility=]``: KPIs per site (and per zone) of ``[start, end)``.
* ``GET /api/v1/sites/ranking?start=&end=``: the sites ranked against their peers, with reasons.
* ``GET /api/v1/priors/pid?equipment_model=``: relay-tuned PID gains of an equipment model.
* ``GET /api/v1/priors/vpd?crop=&stage=[&start=&end=]``: hour-of-day VPD trajectory of the best cycles.
* ``GET /api/v1/priors/seasonal?climate_zone=``: monthly template of an IECC climate zone.

Errors (:mod:`backend.api.errors`): a bad window or parameter 422 (``BadQuery``), an unknown
facility, crop, stage, equipment model or climate zone 404 (``NotFound``).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, Query

from .. import sites
from .deps import EngineDep
from .ingest import StoreDep

router = APIRouter(prefix="/api/v1", tags=["sites"])

Start = Annotated[datetime, Query(description="window start (inclusive), ISO 8601, on a whole minute")]
End = Annotated[datetime, Query(description="window end (exclusive), ISO 8601, on a whole minute")]


@router.get("/sites/kpis", summary="KPIs per site and zone for a window")
def get_kpis(engine: EngineDep, store: StoreDep, start: Start, end: End,
             facility: Annotated[str | None, Query(description="one facility id; default: every facility")] = None
             ) -> dict:
    with engine.connect() as conn:
        return sites.clean(sites.kpis(conn, store, start=start, end=end, facility=facility))


@router.get("/sites/ranking", summary="Sites ranked against their peer groups, with the reasons")
def get_ranking(engine: EngineDep, store: StoreDep, start: Start, end: End) -> dict:
    with engine.connect() as conn:
        return sites.clean(sites.ranking(conn, store, start=start, end=end))


@router.get("/priors/pid", summary="PID gains of an equipment model, from the fleet's relay tuning")
def get_pid_prior(engine: EngineDep, store: StoreDep,
                  equipment_model: Annotated[str, Query(description="equipment template, e.g. rtu-10ton-gas")]) -> dict:
    with engine.connect() as conn:
        return sites.clean(sites.pid_prior(conn, store, equipment_model=equipment_model))


@router.get("/priors/vpd", summary="Hour-of-day VPD trajectory of a crop stage, from the fleet's best days")
def get_vpd_prior(engine: EngineDep, store: StoreDep,
                  crop: Annotated[str, Query(description="crop species, e.g. lettuce")],
                  stage: Annotated[str, Query(description="recipe stage name, e.g. vegetative")],
                  start: Annotated[datetime | None, Query(description="window start; default: the last 31 days of stored data")] = None,
                  end: Annotated[datetime | None, Query(description="window end; default: the end of stored data")] = None,
                  ) -> dict:
    with engine.connect() as conn:
        return sites.clean(sites.vpd_prior(conn, store, crop=crop, stage=stage, start=start, end=end))


@router.get("/priors/seasonal", summary="Monthly climate and HVAC-energy template of a climate zone")
def get_seasonal_prior(engine: EngineDep, store: StoreDep,
                       climate_zone: Annotated[str, Query(description="IECC climate zone, e.g. 3B")]) -> dict:
    with engine.connect() as conn:
        return sites.clean(sites.seasonal_prior(conn, store, climate_zone=climate_zone))
