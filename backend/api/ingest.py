"""Upload route: ``POST /api/v1/ingest/mcap`` and the archive index of a stored object.

The body is streamed to a temporary file in the archive's temporary folder while it is hashed
(never held in memory as a whole: ``<archive>/tmp/`` of a :class:`LocalStore`, ``<cache>/tmp/``
of an :class:`~backend.archive.s3.S3Store`), then :func:`backend.ingest.ingest_file` runs in a
worker thread and the store takes the file (``move=True``). Status codes:

=====  ======================================================================================
201    the file was new: archived, indexed, rolled up
200    the same bytes (sha256) were ingested before: nothing changed
400    ``EmptyFile``, ``TruncatedFile``, ``CorruptFile`` (framing, CRC, summary)
409    ``CatalogueConflict`` (the file's point catalogue contradicts registered points)
422    ``WrongSchema``, ``UnknownFacility``, ``UnknownZone``, ``ClockSkew``: a well-formed MCAP
       file whose content the catalogue cannot accept (422, not 404: the URL exists, the
       facility named *inside the body* does not)
415    a form upload (``multipart/form-data``, ``application/x-www-form-urlencoded``): the body
       must be the raw MCAP bytes; the message shows the ``curl --data-binary`` call
503    ``ArchiveError``: the archive could not store the file (e.g. the S3 endpoint is
       unreachable); nothing was committed
=====  ======================================================================================

Error bodies are ``{"detail": <message naming the record and check>, "error": <class name>}``
(:mod:`backend.api.errors` maps the errors to these codes).
"""

from __future__ import annotations

import hashlib
import os
from typing import Annotated, Literal

import sqlalchemy as sa
from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from pydantic import BaseModel

from ..archive.store import LocalStore, ObjectStore, open_store
from ..config import get_settings
from ..db.models_ingest import ArchiveChannel, ArchiveObject
from ..ingest.pipeline import ingest_file
from .deps import EngineDep

router = APIRouter(prefix="/api/v1", tags=["ingest"])


def get_store(request: Request) -> ObjectStore:
    """The app's archive: ``app.state.archive`` if set, else :func:`open_store` of the settings."""
    store = getattr(request.app.state, "archive", None)
    if store is None:
        store = open_store(get_settings())  # ArchiveError: 503 (backend.api.errors)
        request.app.state.archive = store
    return store


StoreDep = Annotated[ObjectStore, Depends(get_store)]


class IngestResponse(BaseModel):
    status: Literal["ingested", "already_ingested"]
    message: str
    sha256: str
    object_id: int
    kind: str
    facility_id: str | None
    size_bytes: int
    message_count: int
    channel_count: int
    zones: list[str]
    values_rolled_up: int
    overlap_samples_skipped: int
    rollup_rows: dict[str, int]
    events: int
    registered_zones: list[str]
    registered_points: int
    elapsed_s: float


class ErrorResponse(BaseModel):
    detail: str
    error: str


class ChannelPublic(BaseModel):
    channel_id: int
    topic: str
    message_encoding: str
    schema_name: str | None
    schema_encoding: str | None
    message_count: int
    start_ns: int | None
    end_ns: int | None
    zone_id: int | None


class ObjectPublic(BaseModel):
    id: int
    sha256: str
    facility_id: str | None
    kind: str
    source: str
    original_name: str | None
    size_bytes: int
    start_ns: int | None
    end_ns: int | None
    message_count: int
    channel_count: int
    channels: list[ChannelPublic]


_ERRORS = {
    400: {"model": ErrorResponse, "description": "empty, truncated or corrupt MCAP (framing, CRC, summary)"},
    409: {"model": ErrorResponse, "description": "point catalogue contradicts registered points"},
    415: {"model": ErrorResponse, "description": "a form upload (multipart/form-data): send the raw MCAP bytes"},
    422: {"model": ErrorResponse, "description": "wrong schema, unknown facility or zone, clock skew"},
    503: {"model": ErrorResponse, "description": "the archive (e.g. the S3 endpoint) could not store the file"},
}
_BODY = {"requestBody": {"required": True, "description": "the MCAP file, as raw bytes",
                         "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}}


@router.post(
    "/ingest/mcap", status_code=201, response_model=IngestResponse, summary="Upload an MCAP file",
    responses={200: {"model": IngestResponse, "description": "already ingested (same sha256): nothing changed"},
               201: {"description": "ingested"}, **_ERRORS},
    openapi_extra=_BODY,
)
async def upload_mcap(
    request: Request,
    engine: EngineDep,
    store: StoreDep,
    name: Annotated[str | None, Query(max_length=255, description="original file name, for the index")] = None,
):
    """Stream the body into the archive's temporary folder while hashing it, then verify, archive,
    index and roll it up in one transaction (see ``docs/ingest.md``)."""
    ctype = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if ctype.startswith("multipart/") or ctype == "application/x-www-form-urlencoded":
        url = f"{str(request.base_url).rstrip('/')}{request.url.path}?name=FILE.mcap"
        return JSONResponse({"detail": (
            f"request body: expected the raw MCAP bytes (Content-Type: application/octet-stream), found a "
            f"{ctype} form upload; send the file itself, e.g. curl --data-binary @FILE.mcap "
            f"-H 'Content-Type: application/octet-stream' '{url}'"), "error": "UnsupportedMediaType"},
            status_code=415)
    # Stores with a temporary folder (LocalStore, S3Store) take the streamed file itself; any other
    # ObjectStore gets a copy of a file streamed into the local archive's temporary folder.
    make_temp = getattr(store, "temp_path", None)
    move = callable(make_temp)
    tmp = make_temp() if move else LocalStore(get_settings().archive_path).temp_path()
    h = hashlib.sha256()
    try:
        with open(tmp, "wb") as f:
            async for block in request.stream():
                if block:
                    h.update(block)
                    f.write(block)
        result = await run_in_threadpool(
            ingest_file, tmp, engine=engine, store=store, source="upload", original_name=name or "upload.mcap",
            sha256=h.hexdigest(), move=move)
    finally:
        if tmp.exists():
            os.unlink(tmp)
    body = IngestResponse(message=result.summary(), **{k: getattr(result, k) for k in IngestResponse.model_fields
                                                        if k != "message"})
    return JSONResponse(body.model_dump(), status_code=201 if result.status == "ingested" else 200)


@router.get("/archive/objects/{sha256}", response_model=ObjectPublic, summary="Archive index of a stored object")
def get_object(sha256: str, engine: EngineDep) -> ObjectPublic:
    with engine.connect() as conn:
        o = conn.execute(sa.select(ArchiveObject).where(ArchiveObject.sha256 == sha256.lower())).first()
        if o is None:
            raise HTTPException(404, detail=f"no archive object with sha256 {sha256!r}")
        chans = conn.execute(sa.select(ArchiveChannel).where(ArchiveChannel.object_id == o.id)
                             .order_by(ArchiveChannel.channel_id)).all()
    return ObjectPublic(
        id=o.id, sha256=o.sha256, facility_id=o.facility_id, kind=o.kind, source=o.source,
        original_name=o.original_name, size_bytes=o.size_bytes, start_ns=o.start_ns, end_ns=o.end_ns,
        message_count=o.message_count, channel_count=o.channel_count,
        channels=[ChannelPublic(channel_id=c.channel_id, topic=c.topic, message_encoding=c.message_encoding,
                                schema_name=c.schema_name, schema_encoding=c.schema_encoding,
                                message_count=c.message_count, start_ns=c.start_ns, end_ns=c.end_ns,
                                zone_id=c.zone_id) for c in chans])
