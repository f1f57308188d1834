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
