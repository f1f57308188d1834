"""Errors raised by the backend package; the API layer maps them to HTTP responses
(:mod:`backend.api.errors`)."""

from __future__ import annotations


class BackendError(Exception):
    """Base class of every error the backend raises on purpose."""


class DatabaseNotMigrated(BackendError, RuntimeError):
    """The database schema is missing or older than the code expects."""


class DatabaseUnavailable(BackendError, ConnectionError):
    """The database server could not be reached or started."""


class NotFound(BackendError, LookupError):
    """A facility, zone or point that the request names does not exist."""


class Conflict(BackendError, ValueError):
    """The request would duplicate or contradict stored data."""


class UnknownFacility(BackendError, LookupError):
    """A facility named inside a request's body (a file's channels, an alarm rule) is not in the
    catalogue (the API answers 422: the URL exists, the facility the body names does not)."""


class ConfigError(BackendError, ValueError):
    """A setting read from the environment is invalid; the message names the variable, the value
    found and what is allowed, one line per bad setting."""
