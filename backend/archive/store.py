"""Content-addressed object store for MCAP files.

An object's key is its SHA-256: ``sha256/<first 2 hex>/<remaining 62 hex>.mcap``. Objects are
immutable: :meth:`ObjectStore.put_file` never overwrites (a second put of the same content is a
no-op that reports ``created=False``), so the key is also the integrity check.

:class:`LocalStore` keeps objects in a folder. A put streams the source into a temporary file
inside ``<root>/tmp`` while hashing it, ``fsync``s it, then publishes it with ``os.link`` (which
fails instead of overwriting when the key already exists, atomically), removes the temporary
name and ``fsync``s the parent folder. A crash leaves at most a stray file in ``tmp/``, never a
half-written object under its key.

:class:`backend.archive.s3.S3Store` implements the same protocol on an S3-compatible server:
``put_file`` as a (multipart) upload with ``If-None-Match: *`` so an existing key is never
replaced, ``local_path`` as a verified download into a local cache folder (the raw-read path
memory-maps files and seeks through their chunk index), ``delete`` as ``DeleteObject``.
:func:`open_store` picks one of the two from the settings (``CANOPY_ARCHIVE_URL``).
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, Protocol, runtime_checkable
from urllib.parse import urlsplit

from ..errors import BackendError

if TYPE_CHECKING:
    from ..config import Settings

_HEX64 = re.compile(r"^[0-9a-f]{64}$")
COPY_BLOCK = 1 << 20
"""Read/write block size of streamed copies and hashes [bytes]."""


class ArchiveError(BackendError, OSError):
    """The archive could not store or find an object."""


class ArchiveIntegrityError(ArchiveError):
    """Content does not hash to the key it is stored or announced under."""


def check_sha256(sha256: str) -> str:
    """Check a lowercase hex SHA-256 digest (64 characters)."""
    if not isinstance(sha256, str) or not _HEX64.match(sha256):
        raise ArchiveError(f"sha256: expected 64 lowercase hex characters, found {sha256!r}")
    return sha256


def object_key(sha256: str) -> str:
    """The store key of content with digest ``sha256``: ``sha256/ab/cdef....mcap``."""
    check_sha256(sha256)
    return f"sha256/{sha256[:2]}/{sha256[2:]}.mcap"


def put_bytes(store: "ObjectStore", data: bytes, *, suffix: str = "") -> str:
    """Put ``data`` (a small document: an audit anchor, a what-if's series) into ``store`` through
    a temporary file (the stores take files); returns its SHA-256."""
    import tempfile

    sha = hashlib.sha256(data).hexdigest()
    with tempfile.NamedTemporaryFile("wb", suffix=suffix, delete=False) as fh:
        fh.write(data)
        tmp = Path(fh.name)
    try:
        store.put_file(tmp, sha256=sha, move=False)
    finally:
        tmp.unlink(missing_ok=True)
    return sha


def sha256_file(path: str | os.PathLike[str]) -> tuple[str, int]:
    """Stream-hash a file: ``(hex digest, size in bytes)``."""
    h = hashlib.sha256()
    n = 0
    with open(path, "rb") as f:
        while block := f.read(COPY_BLOCK):
            h.update(block)
            n += len(block)
    return h.hexdigest(), n


@dataclass(frozen=True, slots=True)
class PutResult:
    """Outcome of :meth:`ObjectStore.put_file`.

    Attributes
    ----------
    key : str
        Store key of the object.
    created : bool
        True when this call stored the object; False when it was already there.
    size : int
        Object size [bytes].
    """

    key: str
    created: bool
    size: int


@runtime_checkable
class ObjectStore(Protocol):
    """What the ingest pipeline and the query API need from an archive."""

    def put_file(self, src: Path, *, sha256: str, move: bool = False) -> PutResult:
        """Store the file ``src`` whose content hashes to ``sha256``; never overwrite."""
        ...

    def exists(self, sha256: str) -> bool:
        """Whether an object with this digest is stored."""
        ...

    def local_path(self, sha256: str) -> Path:
        """A local file holding the object (for memory-mapped, index-seeking reads)."""
        ...

    def open(self, sha256: str) -> BinaryIO:
        """A binary read stream of the object."""
        ...

    def delete(self, sha256: str) -> None:
        """Remove an object (used only to undo a put whose database transaction failed)."""
        ...

    def keys(self) -> Iterator[str]:
        """Every stored key, sorted."""
        ...


class LocalStore:
    """:class:`ObjectStore` in a local folder (the default archive, ``Settings.archive_path``).

    Parameters
    ----------
    root : path-like
        Archive folder; created when missing. Objects live under ``root/sha256/``, temporary
        files under ``root/tmp/`` (same file system, so publishing is a link, not a copy).
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root).expanduser().resolve()
        self.tmp_dir = self.root / "tmp"
        self.tmp_dir.mkdir(parents=True, exist_ok=True)
        (self.root / "sha256").mkdir(exist_ok=True)

    def __repr__(self) -> str:
        return f"LocalStore({str(self.root)!r})"

    def path_of(self, sha256: str) -> Path:
        """Where the object with this digest lives (whether or not it exists)."""
        return self.root / object_key(sha256)

    def temp_path(self, suffix: str = ".part") -> Path:
        """A fresh path in the store's temporary folder (for streamed uploads)."""
        return self.tmp_dir / f"{uuid.uuid4().hex}{suffix}"

    def exists(self, sha256: str) -> bool:
        return self.path_of(sha256).is_file()

    def local_path(self, sha256: str) -> Path:
        p = self.path_of(sha256)
        if not p.is_file():
            raise ArchiveError(f"archive {self.root}: expected object {object_key(sha256)}, found none")
        return p

    def open(self, sha256: str) -> BinaryIO:
        return open(self.local_path(sha256), "rb")

    def keys(self) -> Iterator[str]:
        base = self.root / "sha256"
        for p in sorted(base.glob("*/*.mcap")):
            yield p.relative_to(self.root).as_posix()

    def delete(self, sha256: str) -> None:
        p = self.path_of(sha256)
        try:
            p.unlink()
        except FileNotFoundError:
            return
        _fsync_dir(p.parent)

    def put_file(self, src: Path, *, sha256: str, move: bool = False) -> PutResult:
        """Store ``src`` under its digest.

        Parameters
        ----------
        src : Path
            File to store. With ``move`` it must already lie in :attr:`tmp_dir` (a streamed
            upload) and is consumed; otherwise it is copied and left alone.
        sha256 : str
            Expected digest; the content is re-hashed while copying (or, with ``move``,
            trusted from the streaming hash the caller computed while writing it).
        move : bool
            Publish ``src`` itself instead of a copy.

        Raises
        ------
        ArchiveIntegrityError
            The copied content does not hash to ``sha256``, or an existing object under that
            key has a different size.
        """
        check_sha256(sha256)
        dest = self.path_of(sha256)
        src = Path(src)
        if dest.is_file():
            size = src.stat().st_size
            if dest.stat().st_size != size:
                raise ArchiveIntegrityError(
                    f"archive object {object_key(sha256)}: expected {size} bytes (the new content), "
                    f"found {dest.stat().st_size} bytes stored"
                )
            if move:
                src.unlink(missing_ok=True)
            return PutResult(key=object_key(sha256), created=False, size=size)
        if move:
            if src.resolve().parent != self.tmp_dir:
                raise ArchiveError(f"put_file(move=True): expected a file in {self.tmp_dir}, found {src}")
            tmp = src
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            size = tmp.stat().st_size
        else:
            tmp = self.temp_path()
            h = hashlib.sha256()
            size = 0
            try:
                with open(src, "rb") as fin, open(tmp, "wb") as fout:
                    while block := fin.read(COPY_BLOCK):
                        h.update(block)
                        fout.write(block)
                        size += len(block)
                    fout.flush()
                    os.fsync(fout.fileno())
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            if h.hexdigest() != sha256:
                tmp.unlink(missing_ok=True)
                raise ArchiveIntegrityError(
                    f"put_file {src}: expected content with sha256 {sha256}, found {h.hexdigest()}"
                )
        dest.parent.mkdir(parents=True, exist_ok=True)
        created = _publish(tmp, dest)
        return PutResult(key=object_key(sha256), created=created, size=size)


_BUCKET = re.compile(r"^[a-z0-9][a-z0-9.-]{1,61}[a-z0-9]$")


def parse_archive_url(url: str) -> tuple[str, str]:
    """Split ``CANOPY_ARCHIVE_URL`` (``s3://<bucket>`` or ``s3://<bucket>/<prefix>``) into ``(bucket, prefix)``.

    Raises
    ------
    ArchiveError
        Another scheme, no bucket, an invalid bucket name, or a query/fragment/credentials part;
        the message names the variable and the value found.
    """
    what = f"CANOPY_ARCHIVE_URL: expected s3://<bucket> or s3://<bucket>/<prefix>, found {url!r}"
    parts = urlsplit(url.strip())
    if parts.scheme.lower() != "s3":
        scheme = f"scheme {parts.scheme + '://'!r}" if parts.scheme else "no scheme"
        raise ArchiveError(f"{what} ({scheme}; unset it for the local folder archive)")
    bucket = parts.netloc
    if not bucket:
        raise ArchiveError(f"{what} (no bucket name)")
    if "@" in bucket or ":" in bucket:
        raise ArchiveError(f"{what} (credentials or a port do not belong in the URL: use AWS_ACCESS_KEY_ID/"
                           "AWS_SECRET_ACCESS_KEY and CANOPY_S3_ENDPOINT_URL)")
    if not _BUCKET.match(bucket) or ".." in bucket:
        raise ArchiveError(f"{what} (bucket {bucket!r}: expected 3-63 lowercase letters, digits, '.' or '-', "
                           "starting and ending with a letter or digit)")
    if parts.query or parts.fragment:
        raise ArchiveError(f"{what} (no '?' or '#' part expected)")
    return bucket, parts.path.strip("/")


def open_store(settings: Settings | None = None, *, archive_dir: str | os.PathLike[str] | None = None) -> ObjectStore:
    """The archive the settings describe.

    Parameters
    ----------
    settings : Settings, optional
        Default: :func:`backend.config.get_settings`.
    archive_dir : path-like, optional
        An explicit local folder (the CLI's ``--archive DIR``): a :class:`LocalStore` there,
        whatever ``CANOPY_ARCHIVE_URL`` says.

    Returns
    -------
    ObjectStore
        :class:`LocalStore` at ``Settings.archive_path`` when ``CANOPY_ARCHIVE_URL`` is unset
        (the default); otherwise a :class:`backend.archive.s3.S3Store` for the URL's bucket and
        prefix, with ``CANOPY_S3_ENDPOINT_URL``, ``CANOPY_S3_REGION``, the cache folder
        ``Settings.s3_cache_path`` (capped at ``CANOPY_S3_CACHE_MAX_GB``) and boto3's credential
        chain (``AWS_ACCESS_KEY_ID``, ...).
        Nothing is sent to the server here.

    Raises
    ------
    ArchiveError
        ``CANOPY_ARCHIVE_URL`` or ``CANOPY_S3_ENDPOINT_URL`` is malformed.
    """
    if settings is None:
        from ..config import get_settings

        settings = get_settings()
    if archive_dir is not None:
        return LocalStore(archive_dir)
    if settings.archive_url is None:
        return LocalStore(settings.archive_path)
    bucket, prefix = parse_archive_url(settings.archive_url)
    endpoint = settings.s3_endpoint_url
    if endpoint is not None:
        ep = urlsplit(endpoint)
        if ep.scheme not in ("http", "https") or not ep.netloc:
            raise ArchiveError(f"CANOPY_S3_ENDPOINT_URL: expected http(s)://host[:port], found {endpoint!r}")
    from .s3 import S3Store

    cap = settings.s3_cache_max_gb
    return S3Store(bucket, prefix=prefix, endpoint_url=endpoint, region=settings.s3_region,
                   cache_dir=settings.s3_cache_path, cache_max_bytes=None if cap is None else int(cap * 1e9))


def _publish(tmp: Path, dest: Path) -> bool:
    """Give ``tmp`` the name ``dest`` atomically without ever replacing an existing ``dest``."""
    try:
        os.link(tmp, dest)
    except FileExistsError:
        tmp.unlink(missing_ok=True)
        return False
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
            tmp.unlink(missing_ok=True)
            raise ArchiveError(f"archive: could not publish {dest}: {exc}") from exc
        # File systems without hard links: rename (atomic; the exists check above narrows the race).
        if dest.exists():
            tmp.unlink(missing_ok=True)
            return False
        os.replace(tmp, dest)
        _fsync_dir(dest.parent)
        return True
    tmp.unlink()
    _fsync_dir(dest.parent)
    return True


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
