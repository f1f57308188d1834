"""Audit-log read route: one subject's entries, for a caller with a role on its facility.

=============================================  =====================================================
``GET /api/v1/audit?subject=proposal:ID``      the subject's entries, oldest first (``limit`` newest
                                               kept, 1..1000, default 200)
=============================================  =====================================================

Subjects and the facility whose roles may read them: ``proposal:<id>``, ``l3:<id>``,
``recommendation:<id>``, ``cycle:<id>`` (the row's facility) and ``facility:<id>``. Recipe versions
(``recipe:<id>@<v>``) belong to no facility: any logged-in user may read them. A subject of
another form is answered 422 naming the forms; an unknown row 404; a caller without a role on
the facility 403 with the rule.
"""

from __future__ import annotations

import re
from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse

from .. import audit
from ..db.models import Facility
from ..db.models_workflow import AutonomousAction, GrowthCycle, Proposal, Recommendation
from ..errors import NotFound
from ..principal import AccessRefused
from .deps import PrincipalDep, SessionDep

router = APIRouter(prefix="/api/v1", tags=["audit"])

SUBJECT = re.compile(r"(proposal|l3|recommendation|cycle):([1-9][0-9]{0,17})|facility:(.{1,64})|recipe:(.{1,140})")
_ROWS = {"proposal": Proposal, "l3": AutonomousAction, "recommendation": Recommendation, "cycle": GrowthCycle}



@router.get("/audit", summary="The audit trail of one subject")
def audit_trail(session: SessionDep, principal: PrincipalDep,
                subject: Annotated[str, Query(min_length=1, max_length=200)],
                limit: Annotated[int, Query(ge=1, le=1000)] = 200) -> dict:
    m = SUBJECT.fullmatch(subject)
    if m is None:
        return JSONResponse(status_code=422, content={
            "detail": f"subject: expected proposal:<id>, l3:<id>, recommendation:<id>, cycle:<id>, facility:<id> "
                      f"or recipe:<id>@<version>, found {subject!r}", "error": "BadSubject"})
    kind, num, fac, _recipe = m.groups()
    facility_id: str | None = None
    if kind is not None:
        row = session.get(_ROWS[kind], int(num))
        if row is None:
            raise NotFound(f"subject {subject!r}: no {kind} {num} is stored")
        facility_id = row.facility_id
    elif fac is not None:
        if session.get(Facility, fac) is None:
            raise NotFound(f"subject {subject!r}: unknown facility {fac!r}")
        facility_id = fac
    if facility_id is not None and not any(principal.has(r, facility_id)
                                           for r in ("agronomist", "approver", "fleet_manager")):
        raise AccessRefused(f"read the audit trail of {subject}: refused by rule 'a role on facility "
                            f"{facility_id!r} required': user {principal.name!r} holds none there")
    rows = list(reversed(audit.entries(session, subject=subject, limit=limit)))
    return {"subject": subject, "facility_id": facility_id,
            "entries": [{"seq": e.seq, "t": e.t.isoformat(), "actor": e.actor, "kind": e.kind, "payload": e.payload,
                         "hash": e.hash, "prev_hash": e.prev_hash} for e in rows]}
