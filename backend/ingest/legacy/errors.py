"""Errors of the legacy CSV import. Each names where the problem is: the file, its line and
column for an export, the key (and line) for a mapping file."""

from __future__ import annotations

from ..errors import IngestError


class LegacyCsvError(IngestError, ValueError):
    """A legacy controller export cannot be read as mapped: bad number, date or time, a missing
    column, conflicting overlapping rows. ``file``, ``line`` (1-based) and ``column`` (the
    header text) say where, when known."""

    def __init__(self, message: str, *, file: str | None = None, line: int | None = None,
                 column: str | None = None) -> None:
        super().__init__(message)
        self.file, self.line, self.column = file, line, column


class MappingError(IngestError, ValueError):
    """The mapping file (MAP.toml) is invalid or names a zone or point the facility lacks."""


def where(file: str, line: int | None = None, column: str | None = None, field: int | None = None) -> str:
    """``FILE: line N, column 'X' (field J)`` with the parts that are known."""
    out = str(file)
    parts = []
    if line is not None:
        parts.append(f"line {line}")
    if column is not None:
        parts.append(f"column {column!r}" + (f" (field {field})" if field is not None else ""))
    return out + (": " + ", ".join(parts) if parts else "")
