"""Errors raised by :mod:`twin.telemetry`.

Both derive from :class:`twin.errors.TwinError` and from the matching built-in, so callers that
only know ``ValueError`` / ``OSError`` still catch them. Messages say what was expected and what
was found, and name the record and byte offset when one is known.
"""

from __future__ import annotations

from twin.errors import TwinError


class TelemetryError(TwinError):
    """Base class of every error the telemetry package raises on purpose."""


class TelemetryFormatError(TelemetryError, ValueError):
    """Bytes or a file do not follow the Canopy telemetry format (or the MCAP format)."""


class RecordOverrun(TelemetryFormatError):
    """A field of an MCAP record body runs past the end of its record (or of its container)."""


class ChunkError(TelemetryFormatError):
    """A Chunk record's compressed records cannot be turned into its stated records.

    Attributes
    ----------
    check : {"chunk_decompress", "chunk_size", "chunk_crc"}
        Which step failed: the decoder (the decoder's exception is ``__cause__``), the
        uncompressed size, or the CRC of the uncompressed records.
    expected, found : int or None
        Stated and actual size [bytes] (``chunk_size``) or CRC (``chunk_crc``).
    """

    def __init__(self, message: str, *, check: str, expected: int | None = None, found: int | None = None) -> None:
        super().__init__(message)
        self.check = check
        self.expected = expected
        self.found = found
