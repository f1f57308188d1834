"""Errors of the ingest path. Each names the record (kind, index, byte offset) and the check
that failed; :mod:`backend.api.errors` maps them to HTTP status codes. A file naming a facility
that is not registered raises :class:`backend.errors.UnknownFacility` (shared with the alarm rules)."""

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


class UnknownZone(IngestError, LookupError):
    """A Canopy file names a zone that is neither registered nor described by the file's spec."""


class CatalogueConflict(IngestError, ValueError):
    """A file's point catalogue contradicts the points already registered for the zone."""


class ClockSkew(IngestError, ValueError):
    """Log times of a Canopy channel lie in the future or step backwards beyond the tolerance."""
