"""Content-addressed MCAP archive: :class:`ObjectStore` protocol, :class:`LocalStore`, :class:`S3Store`.

:func:`open_store` returns the archive the settings describe. ``S3Store`` is imported on first
use (``from backend.archive import S3Store``), so boto3 loads only where an S3 archive is used.
"""

from typing import TYPE_CHECKING, Any

from .store import (
    ArchiveError,
    ArchiveIntegrityError,
    LocalStore,
    ObjectStore,
    PutResult,
    object_key,
    open_store,
    parse_archive_url,
    put_bytes,
    sha256_file,
)

if TYPE_CHECKING:
    from .s3 import S3Store

__all__ = ["ArchiveError", "ArchiveIntegrityError", "LocalStore", "ObjectStore", "PutResult", "S3Store", "object_key",
           "open_store", "parse_archive_url", "put_bytes", "sha256_file"]


def __getattr__(name: str) -> Any:
    if name == "S3Store":
        from .s3 import S3Store

        return S3Store
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
