"""Errors of the ingest path. Each names the record (kind, index, byte offset) and the check
that failed; :mod:`backend.api.ingest` maps them to HTTP status codes (see ``HTTP_STATUS``)."""

from __future__ import annotations

from ..errors import BackendError


class IngestError(BackendError):
    """Base class of every error the ingest path raises on purpose."""


class EmptyFile(IngestError, ValueError):
    """The input has zero bytes."""


class CorruptFile(IngestError, ValueError):
    """The bytes are not a valid MCAP file: bad magic, CRC mismatch, unparseable record,
    inconsistent summary."""


class TruncatedFile(CorruptFile):
    """The file ends inside a record or before the Footer and trailing magic."""


class WrongSchema(IngestError, ValueError):
    """A Canopy telemetry channel does not follow the Canopy schema or point catalogue."""


class UnknownFacility(IngestError, LookupError):
    """A Canopy file names a facility that is not in the catalogue."""


class UnknownZone(IngestError, LookupError):
    """A Canopy file names a zone that is neither registered nor described by the file's spec."""


class CatalogueConflict(IngestError, ValueError):
    """A file's point catalogue contradicts the points already registered for the zone."""


class ClockSkew(IngestError, ValueError):
    """Log times of a Canopy channel lie in the future or step backwards beyond the tolerance."""


#: HTTP status of each error class (most specific class first).
HTTP_STATUS: tuple[tuple[type[IngestError], int], ...] = (
    (EmptyFile, 400),
    (TruncatedFile, 400),
    (CorruptFile, 400),
    (WrongSchema, 422),
    (UnknownFacility, 422),
    (UnknownZone, 422),
    (ClockSkew, 422),
    (CatalogueConflict, 409),
)


def http_status(exc: IngestError) -> int:
    """The HTTP status code the API answers for ``exc``."""
    for cls, code in HTTP_STATUS:
        if isinstance(exc, cls):
            return code
    return 400
