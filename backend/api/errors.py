"""The one map from the backend's domain errors to HTTP responses.

A route lets a domain error (:class:`backend.errors.BackendError` subclasses listed in
:data:`HTTP_STATUS`) propagate; the handlers :func:`install` registers answer it with the status
of its class and the body ``{"detail": <the error's message>, "error": <class name>}``. Errors
not listed (a database that cannot be reached, a programming error) are not handled here.

=====  ============================================================================================
400    ``EmptyFile``, ``TruncatedFile``, ``CorruptFile`` (an upload that is not a valid MCAP file)
401    ``AuthenticationFailed``, ``NotAuthenticated`` (bad log-in, no, expired or closed session, unknown
       or revoked token); the answer carries ``WWW-Authenticate: Bearer``
403    ``AccessRefused`` (the principal's roles or scopes do not allow it; the message names the rule),
       ``ApprovalRefused`` and ``L3Refused`` (an approval rule or an L3 guardrail; the message names it)
404    ``NotFound`` (a facility, zone, point, alarm or rule the URL or a query filter names)
409    ``CatalogueConflict``, ``DuplicateRule``, ``AlreadyAcknowledged`` (``Conflict``)
422    ``WrongSchema``, ``UnknownFacility``, ``UnknownZone``, ``ClockSkew``, ``BadQuery``, ``BadRule``,
       ``BadDetection``, ``BadWindow``, ``BadModelRequest``, ``BadUserInput``: the URL exists, what the body or a parameter
       names or holds cannot be accepted
409    ``IllegalTransition`` (the proposal's state does not allow the step), ``EdgeRefused`` (the edge
       refused the recipe; the message carries its reason)
422    ``RecipeInvalid``, ``CycleError``, ``ProposalInvalid``, ``L3Invalid``, ``RecommendationInvalid``
500    ``DetectorOutputError`` (the anomaly detector returned a detection that cannot be stored);
       nothing was stored
504    ``NoAck`` (the edge did not acknowledge a deployment in time; nothing changed)
503    ``DeployError`` (no Zenoh endpoint to reach the edge), ``ArchiveError`` (the archive could not store or read an object), ``DetectorUnavailable``
       (the anomaly detector or its model cannot be loaded); nothing was committed
=====  ============================================================================================
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from ..alarms import AlreadyAcknowledged, BadRule, DuplicateRule
from ..anomaly.data import BadWindow
from ..anomaly.service import DetectorOutputError, DetectorUnavailable
from ..anomaly.store import BadDetection
from ..archive.store import ArchiveError
from ..auth import AuthenticationFailed, BadUserInput
from ..errors import BackendError, Conflict, NotFound, UnknownFacility
from ..ingest.errors import (CatalogueConflict, ClockSkew, CorruptFile, EmptyFile, IngestError, TruncatedFile,
                             UnknownZone, WrongSchema)
from ..ingest.query import BadQuery
from ..models_registry import BadModelRequest
from ..principal import AccessRefused
from ..autonomy import L3Invalid
from ..recipes import CycleError, RecipeInvalid
from ..recommendations import RecommendationInvalid
from ..workflow import DeployError, EdgeRefused, NoAck, ProposalInvalid

#: HTTP status of each error class (most specific class first).
HTTP_STATUS: tuple[tuple[type[BackendError], int], ...] = (
    (AuthenticationFailed, 401),
    (AccessRefused, 403),
    (BadUserInput, 422),
    (RecipeInvalid, 422),
    (CycleError, 422),
    (ProposalInvalid, 422),
    (L3Invalid, 422),
    (RecommendationInvalid, 422),
    (EdgeRefused, 409),
    (NoAck, 504),
    (DeployError, 503),
    (EmptyFile, 400),
    (TruncatedFile, 400),
    (CorruptFile, 400),
    (WrongSchema, 422),
    (UnknownFacility, 422),
    (UnknownZone, 422),
    (ClockSkew, 422),
    (CatalogueConflict, 409),
    (BadQuery, 422),
    (IngestError, 400),
    (BadRule, 422),
    (BadDetection, 422),
    (BadWindow, 422),
    (DetectorOutputError, 500),
    (DetectorUnavailable, 503),
    (BadModelRequest, 422),
    (DuplicateRule, 409),
    (AlreadyAcknowledged, 409),
    (NotFound, 404),
    (Conflict, 409),
    (ArchiveError, 503),
)


def http_status(exc: BackendError) -> int:
    """The HTTP status code the API answers for ``exc`` (500 for a class not in :data:`HTTP_STATUS`)."""
    for cls, code in HTTP_STATUS:
        if isinstance(exc, cls):
            return code
    return 500


def error_response(exc: BackendError) -> JSONResponse:
    """``{"detail", "error"}`` with the status of ``exc``'s class (a 401 says ``WWW-Authenticate: Bearer``)."""
    code = http_status(exc)
    headers = {"WWW-Authenticate": 'Bearer realm="canopy"'} if code == 401 else None
    return JSONResponse({"detail": str(exc), "error": type(exc).__name__}, status_code=code, headers=headers)


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, BackendError)
    return error_response(exc)


def install(app: FastAPI) -> None:
    """Register the handler for every class of :data:`HTTP_STATUS` on ``app``."""
    for cls, _code in HTTP_STATUS:
        app.add_exception_handler(cls, _handle)
