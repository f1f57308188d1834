"""Content-addressed MCAP archive: :class:`ObjectStore` protocol and :class:`LocalStore`."""

from .store import ArchiveError, ArchiveIntegrityError, LocalStore, ObjectStore, PutResult, object_key, sha256_file

__all__ = ["ArchiveError", "ArchiveIntegrityError", "LocalStore", "ObjectStore", "PutResult", "object_key",
           "sha256_file"]
