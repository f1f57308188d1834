"""Cloud ingest: verify, archive, index and roll up MCAP files (see ``docs/ingest.md``)."""

from .errors import (
    CatalogueConflict,
    ClockSkew,
    CorruptFile,
    EmptyFile,
    IngestError,
    TruncatedFile,
    UnknownZone,
    WrongSchema,
)
from .pipeline import IngestPolicy, IngestResult, ingest_file

__all__ = ["CatalogueConflict", "ClockSkew", "CorruptFile", "EmptyFile", "IngestError", "IngestPolicy",
           "IngestResult", "TruncatedFile", "UnknownZone", "WrongSchema", "ingest_file"]
