"""Errors raised by the twin package.

One base class, :class:`TwinError`; every subclass also derives from the matching built-in
so callers that only know ``ValueError`` still catch it. Messages say what was expected and
what was found. Only the API layer turns these into HTTP errors.
"""

from __future__ import annotations


class TwinError(Exception):
    """Base class of every error the twin package raises on purpose."""


class DomainError(TwinError, ValueError):
    """An input lies outside the domain where a model or correlation is valid."""


class SpecError(TwinError, ValueError):
    """A facility, zone, equipment, crop or recipe specification is invalid."""


class SimulationError(TwinError, RuntimeError):
    """A simulation could not proceed (bad action shape, diverged state, ...)."""
