"""Content-addressed MCAP archive in an S3-compatible object store (AWS S3, MinIO, Ceph RGW, ...).

:class:`S3Store` implements :class:`backend.archive.store.ObjectStore` with the key layout of
:class:`~backend.archive.store.LocalStore` (``<prefix>sha256/<2 hex>/<62 hex>.mcap``), so a
folder archive can be copied into a bucket as it is (``aws s3 sync archive/sha256
s3://bucket/prefix/sha256``) and read back by either store.

Writes
    :meth:`S3Store.put_file` hashes the local file first and refuses it when it does not hash to
    the announced digest. A ``HEAD`` finds an existing object (same size: ``created=False``,
    nothing is sent). Otherwise the file is uploaded with ``If-None-Match: *``, so an object
    written by a concurrent put between the ``HEAD`` and the upload is never replaced (the server
    answers 412 and the put reports ``created=False``). Files below ``multipart_threshold`` go
    in one ``PutObject`` that carries the SHA-256 of the whole file (``x-amz-checksum-sha256``):
    servers that support flexible checksums (AWS S3, MinIO) reject the body when it does not
    hash to it. Larger files go as a multipart upload whose parts each carry their own SHA-256
    (S3 has no whole-object SHA-256 for multipart uploads). Either way the digest is stored as
    user metadata ``sha256``.

Reads
    Readers memory-map files and seek through their MCAP chunk index, so
    :meth:`S3Store.local_path` returns a local copy: the first call downloads the object into
    ``<cache_dir>/tmp/`` (ranged, parallel GETs for large objects), verifies its SHA-256 against
    the key, and publishes it under ``<cache_dir>/sha256/...`` with an atomic rename. A copy that
    does not hash to its key is removed and reported (:class:`ArchiveIntegrityError`). A cached
    copy is re-hashed once per process (and again whenever its size or modification time
    changes); a copy that fails that check is replaced by a fresh download.

Errors
    Every botocore/s3transfer error becomes :class:`ArchiveError` whose message names the
    operation, the bucket and key, the endpoint and the S3 error code (``NoSuchBucket``,
    ``AccessDenied``, ``EndpointConnectionError``, ...). Connections time out after
    ``connect_timeout`` seconds, reads after ``read_timeout``, and each request is tried at most
    ``max_attempts`` times, so an unreachable endpoint fails within seconds.
"""

from __future__ import annotations

import base64
import os
import re
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import boto3
from boto3.s3.transfer import TransferConfig, create_transfer_manager
from botocore.config import Config
from boto3.exceptions import Boto3Error
from botocore.exceptions import BotoCoreError, ClientError
from s3transfer import exceptions as s3t_errors

from .store import ArchiveError, ArchiveIntegrityError, PutResult, check_sha256, object_key, sha256_file

_KEY = re.compile(r"^sha256/[0-9a-f]{2}/[0-9a-f]{62}\.mcap$")
_NOT_FOUND = {"404", "NoSuchKey", "NotFound"}
_PRECONDITION = {"412", "PreconditionFailed"}
_CONFLICT = {"409", "ConditionalRequestConflict"}
_BAD_DIGEST = {"BadDigest", "InvalidDigest", "XAmzContentSHA256Mismatch", "XAmzContentChecksumMismatch"}
MIB = 1 << 20
_S3_ERRORS = (ClientError, BotoCoreError, Boto3Error, s3t_errors.RetriesExceededError, s3t_errors.S3UploadFailedError,
              s3t_errors.S3DownloadFailedError)
"""What boto3, botocore and s3transfer raise for a failed request or transfer."""


def _error_code(exc: BaseException) -> str:
    """The S3 error code of a botocore exception (``NoSuchBucket``, ``404``, ...), else its class name."""
    if isinstance(exc, ClientError):
        err = exc.response.get("Error", {})
        code = str(err.get("Code") or exc.response.get("ResponseMetadata", {}).get("HTTPStatusCode") or "")
        return code or type(exc).__name__
    return type(exc).__name__


def _client_error(exc: BaseException) -> BaseException:
    """The botocore error behind an s3transfer/boto3 wrapper (or ``exc`` itself)."""
    seen = exc
    while not isinstance(seen, (ClientError, BotoCoreError)):
        nxt = getattr(seen, "last_exception", None) or seen.__cause__ or seen.__context__
        if nxt is None:
            return exc
        seen = nxt
    return seen


class S3Store:
    """:class:`~backend.archive.store.ObjectStore` in a bucket of an S3-compatible server.

    Parameters
    ----------
    bucket : str
        Bucket name. Puts and reads never create it; :meth:`check` with ``create=True`` does.
    endpoint_url : str, optional
        Server URL, e.g. ``http://objectstore:9000`` (MinIO); None = AWS S3 of ``region``.
        With an endpoint, requests use path-style addressing (``<endpoint>/<bucket>/<key>``),
        which MinIO and most self-hosted servers expect.
    region : str, optional
        Signing region; None = boto3's own resolution (``AWS_REGION``, ``AWS_DEFAULT_REGION``,
        ``~/.aws/config``), else ``us-east-1``.
    access_key, secret_key : str, optional
        Credentials; None = boto3's chain (``AWS_ACCESS_KEY_ID``/``AWS_SECRET_ACCESS_KEY``,
        shared credentials file, instance role, ...).
    prefix : str
        Key prefix inside the bucket (``"canopy/archive"`` stores ``canopy/archive/sha256/...``).
    cache_dir : path-like
        Local folder for downloaded copies (``sha256/...``) and temporary files (``tmp/``);
        created when missing. Nothing in it is needed after the process exits.
    connect_timeout, read_timeout : float
        Socket timeouts of each request [s].
    max_attempts : int
        Tries per request, including the first (botocore ``standard`` retry mode: connection
        errors, timeouts, throttling and 5xx answers are retried with jittered back-off).
    multipart_threshold, multipart_chunksize : int
        Files of at least ``multipart_threshold`` bytes are uploaded and downloaded in parts of
        ``multipart_chunksize`` bytes (S3 requires parts of at least 5 MiB).
    max_concurrency : int
        Parallel part transfers of one upload or download.
    page_size : int
        Keys asked for per ``ListObjectsV2`` page (at most 1000, the S3 maximum).
    cache_max_bytes : int, optional
        Largest total size of the cached copies [bytes]; None = unbounded. After each download
        the least recently read copies are removed until the cache fits (never the copy being
        returned, so one object larger than the limit is still served). Reads mark a copy used
        by its access time, which this store sets itself (``relatime`` mounts do not keep it).
    """

    def __init__(
        self,
        bucket: str,
        *,
        endpoint_url: str | None = None,
        region: str | None = None,
        access_key: str | None = None,
        secret_key: str | None = None,
        prefix: str = "",
        cache_dir: str | os.PathLike[str],
        connect_timeout: float = 5.0,
        read_timeout: float = 30.0,
        max_attempts: int = 3,
        multipart_threshold: int = 64 * MIB,
        multipart_chunksize: int = 16 * MIB,
        max_concurrency: int = 4,
        page_size: int = 1000,
        cache_max_bytes: int | None = None,
    ) -> None:
        if not isinstance(bucket, str) or not bucket:
            raise ArchiveError(f"S3 bucket: expected a bucket name, found {bucket!r}")
        if (access_key is None) != (secret_key is None):
            raise ArchiveError("S3 credentials: expected both access_key and secret_key or neither, found only "
                               + ("access_key" if access_key is not None else "secret_key"))
        if cache_max_bytes is not None and not cache_max_bytes > 0:
            raise ArchiveError(f"S3 cache_max_bytes: expected a positive size or None, found {cache_max_bytes}")
        if not 1 <= page_size <= 1000:
            raise ArchiveError(f"S3 page_size: expected 1 to 1000 keys, found {page_size}")
        if max_attempts < 1:
            raise ArchiveError(f"S3 max_attempts: expected at least 1, found {max_attempts}")
        if multipart_chunksize < 5 * MIB:
            raise ArchiveError(f"S3 multipart_chunksize: expected at least 5 MiB (S3's smallest part), "
                               f"found {multipart_chunksize} bytes")
        self.bucket = bucket
        self.prefix = f"{prefix.strip('/')}/" if prefix.strip("/") else ""
        self.endpoint_url = endpoint_url
        self.cache_dir = Path(cache_dir).expanduser().resolve()
        self.tmp_dir = self.cache_dir / "tmp"
        self.tmp_dir.mkdir(parents=True, exist_ok=True)
        self.page_size = page_size
        self.cache_max_bytes = cache_max_bytes
        self.evicted = 0
        """Cached copies this store removed to keep the cache within ``cache_max_bytes``."""
        session = boto3.session.Session(aws_access_key_id=access_key, aws_secret_access_key=secret_key,
                                        region_name=region)
        self.region = region or session.region_name or "us-east-1"
        config = Config(
            connect_timeout=connect_timeout,
            read_timeout=read_timeout,
            retries={"max_attempts": max_attempts, "mode": "standard"},
            s3={"addressing_style": "path" if endpoint_url else "auto"},
            max_pool_connections=max(10, max_concurrency + 2),
        )
        try:
            self.client = session.client("s3", endpoint_url=endpoint_url, region_name=self.region, config=config)
        except (BotoCoreError, ValueError) as exc:
            raise ArchiveError(f"S3 bucket {bucket!r} at {self.endpoint}: cannot create a client: "
                               f"{type(exc).__name__}: {exc}") from exc
        # Multipart uploads are completed with If-None-Match: * as well (s3transfer does not pass it).
        self.client.meta.events.register("before-parameter-build.s3.CompleteMultipartUpload", _if_none_match)
        self.transfer_config = TransferConfig(
            multipart_threshold=multipart_threshold, multipart_chunksize=multipart_chunksize,
            max_concurrency=max_concurrency, use_threads=max_concurrency > 1, preferred_transfer_client="classic")
        self._verified: dict[str, tuple[int, int]] = {}
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"S3Store({self.url!r}, endpoint={self.endpoint!r})"

    @property
    def url(self) -> str:
        """``s3://<bucket>/<prefix>``."""
        return f"s3://{self.bucket}/{self.prefix}"

    @property
    def endpoint(self) -> str:
        """The server the client talks to (for messages)."""
        return self.endpoint_url or f"AWS S3 {self.region}"

    # -- keys and paths ------------------------------------------------------------------------

    def s3_key(self, sha256: str) -> str:
        """The object's key in the bucket: ``<prefix>sha256/ab/cdef....mcap``."""
        return self.prefix + object_key(sha256)

    def cache_path(self, sha256: str) -> Path:
        """Where the local copy of this object lives (whether or not it was downloaded)."""
        return self.cache_dir / object_key(sha256)

    def temp_path(self, suffix: str = ".part") -> Path:
        """A fresh path in ``<cache_dir>/tmp/`` (for streamed uploads, then ``put_file(move=True)``)."""
        return self.tmp_dir / f"{uuid.uuid4().hex}{suffix}"

    def _error(self, op: str, key: str | None, exc: BaseException) -> ArchiveError:
        inner = _client_error(exc)
        code = _error_code(inner)
        where = f"s3://{self.bucket}/{key}" if key is not None else f"bucket {self.bucket!r}"
        detail = str(inner)
        if code == "NoCredentialsError":
            detail += " (set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY)"
        cls = ArchiveIntegrityError if code in _BAD_DIGEST else ArchiveError
        return cls(f"{op} {where} at {self.endpoint}: S3 error {code}: {detail}")

    # -- ObjectStore ---------------------------------------------------------------------------

    def check(self, *, create: bool = False) -> bool:
        """Fail early with :class:`ArchiveError` unless the bucket exists and is reachable.

        Parameters
        ----------
        create : bool
            Create the bucket when it does not exist (in :attr:`region`).

        Returns
        -------
        bool
            True when this call created the bucket.
        """
        try:
            self.client.head_bucket(Bucket=self.bucket)
            return False
        except ClientError as exc:
            code = _error_code(exc)
            if not (code in _NOT_FOUND or code == "NoSuchBucket"):
                raise self._error("HeadBucket", None, exc) from exc
            if not create:
                raise ArchiveError(f"S3 bucket {self.bucket!r} at {self.endpoint}: expected an existing bucket, "
                                   f"found none (HeadBucket answered {code})") from exc
        except _S3_ERRORS as exc:
            raise self._error("HeadBucket", None, exc) from exc
        args: dict[str, Any] = {"Bucket": self.bucket}
        if self.region != "us-east-1":
            args["CreateBucketConfiguration"] = {"LocationConstraint": self.region}
        try:
            self.client.create_bucket(**args)
        except ClientError as exc:
            if _error_code(exc) in {"BucketAlreadyOwnedByYou", "BucketAlreadyExists"}:
                return False
            raise self._error("CreateBucket", None, exc) from exc
        except _S3_ERRORS as exc:
            raise self._error("CreateBucket", None, exc) from exc
        return True

    def _head(self, sha256: str) -> dict[str, Any] | None:
        key = self.s3_key(sha256)
        try:
            return self.client.head_object(Bucket=self.bucket, Key=key)
        except ClientError as exc:
            if _error_code(exc) in _NOT_FOUND:
                return None
            raise self._error("HeadObject", key, exc) from exc
        except BotoCoreError as exc:
            raise self._error("HeadObject", key, exc) from exc

    def exists(self, sha256: str) -> bool:
        return self._head(sha256) is not None

    def _existing(self, sha256: str, head: dict[str, Any], size: int) -> None:
        """Check an object found under the key against the content announced for it."""
        stored = int(head["ContentLength"])
        if stored != size:
            raise ArchiveIntegrityError(
                f"archive object s3://{self.bucket}/{self.s3_key(sha256)}: expected {size} bytes (the new content), "
                f"found {stored} bytes stored")
        meta = (head.get("Metadata") or {}).get("sha256")
        if meta is not None and meta != sha256:
            raise ArchiveIntegrityError(
                f"archive object s3://{self.bucket}/{self.s3_key(sha256)}: expected metadata sha256 {sha256}, "
                f"found {meta}")

    def put_file(self, src: Path, *, sha256: str, move: bool = False) -> PutResult:
        """Upload ``src`` under its digest unless an object is already stored there.

        Parameters
        ----------
        src : Path
            File to store. With ``move`` it must lie in :attr:`tmp_dir` (a streamed upload, see
            :meth:`temp_path`) and is deleted once the object is stored (or found stored).
        sha256 : str
            Expected digest; ``src`` is hashed before anything is sent.
        move : bool
            Consume ``src``.

        Raises
        ------
        ArchiveIntegrityError
            ``src`` does not hash to ``sha256``; an existing object under that key has a
            different size or ``sha256`` metadata; the server computed another checksum.
        ArchiveError
            Any S3 or connection error (bucket, key, endpoint and S3 error code in the message).
        """
        check_sha256(sha256)
        src = Path(src)
        key = self.s3_key(sha256)
        if move and src.resolve().parent != self.tmp_dir:
            raise ArchiveError(f"put_file(move=True): expected a file in {self.tmp_dir}, found {src}")
        try:
            digest, size = sha256_file(src)
        except OSError as exc:
            raise ArchiveError(f"put_file {src}: cannot read the file: {exc}") from exc
        if digest != sha256:
            raise ArchiveIntegrityError(f"put_file {src}: expected content with sha256 {sha256}, found {digest}")
        head = self._head(sha256)
        if head is not None:
            self._existing(sha256, head, size)
            created = False
        else:
            created = self._upload(src, key, sha256, size)
        if move:
            src.unlink(missing_ok=True)
        return PutResult(key=object_key(sha256), created=created, size=size)

    def _upload(self, src: Path, key: str, sha256: str, size: int) -> bool:
        """Upload without replacing; True when this call created the object."""
        meta = {"sha256": sha256}
        try:
            if size < self.transfer_config.multipart_threshold:
                with open(src, "rb") as body:
                    self.client.put_object(
                        Bucket=self.bucket, Key=key, Body=body, ContentLength=size, Metadata=meta,
                        ContentType="application/octet-stream", IfNoneMatch="*", ChecksumAlgorithm="SHA256",
                        ChecksumSHA256=base64.b64encode(bytes.fromhex(sha256)).decode("ascii"))
            else:
                with create_transfer_manager(self.client, self.transfer_config) as tm:
                    tm.upload(str(src), self.bucket, key, extra_args={
                        "Metadata": meta, "ContentType": "application/octet-stream",
                        "ChecksumAlgorithm": "SHA256"}).result()
        except _S3_ERRORS as exc:
            code = _error_code(_client_error(exc))
            if code in _PRECONDITION or code in _CONFLICT:
                # Stored by a concurrent put since our HEAD (If-None-Match: * refused to replace it).
                head = self._head(sha256)
                if head is not None:
                    self._existing(sha256, head, size)
                    return False
            raise self._error("PutObject" if size < self.transfer_config.multipart_threshold
                              else "multipart upload", key, exc) from exc
        return True

    def local_path(self, sha256: str) -> Path:
        """A verified local copy of the object (downloaded into :attr:`cache_dir` on first use).

        Raises
        ------
        ArchiveError
            No such object, or an S3/connection error.
        ArchiveIntegrityError
            The downloaded bytes do not hash to ``sha256`` (the bad copy is removed).
        """
        check_sha256(sha256)
        dest = self.cache_path(sha256)
        if dest.is_file() and self._cached_ok(sha256, dest):
            self._mark_used(dest)
            return dest
        key = self.s3_key(sha256)
        tmp = self.temp_path(".download")
        try:
            with create_transfer_manager(self.client, self.transfer_config) as tm:
                tm.download(self.bucket, key, str(tmp)).result()
        except _S3_ERRORS as exc:
            tmp.unlink(missing_ok=True)
            if _error_code(_client_error(exc)) in _NOT_FOUND:
                raise ArchiveError(f"archive {self.url} at {self.endpoint}: expected object {object_key(sha256)}, "
                                   "found none") from exc
            raise self._error("GetObject", key, exc) from exc
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        digest, size = sha256_file(tmp)
        if digest != sha256:
            tmp.unlink(missing_ok=True)
            raise ArchiveIntegrityError(
                f"download of s3://{self.bucket}/{key} from {self.endpoint}: expected content with sha256 {sha256}, "
                f"found {digest} ({size} bytes); the copy was discarded")
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, dest)
        st = dest.stat()
        with self._lock:
            self._verified[sha256] = (st.st_size, st.st_mtime_ns)
        self._mark_used(dest)
        self._evict(keep=dest)
        return dest

    @staticmethod
    def _mark_used(path: Path) -> None:
        """Set the copy's access time to now (its modification time, part of the verified stamp, stays)."""
        try:
            st = path.stat()
            os.utime(path, ns=(time.time_ns(), st.st_mtime_ns))
        except FileNotFoundError:
            pass

    def _evict(self, *, keep: Path) -> None:
        """Remove the least recently read cached copies until they fit ``cache_max_bytes``."""
        if self.cache_max_bytes is None:
            return
        copies = []
        for p in (self.cache_dir / "sha256").glob("*/*.mcap"):
            try:
                st = p.stat()
            except FileNotFoundError:  # removed by another process sharing the cache
                continue
            copies.append((st.st_atime_ns, st.st_size, p))
        total = sum(size for _, size, _ in copies)
        for _, size, p in sorted(copies):
            if total <= self.cache_max_bytes:
                break
            if p == keep:
                continue
            p.unlink(missing_ok=True)  # a reader that has it open keeps reading it (POSIX)
            total -= size
            self.evicted += 1
            with self._lock:
                self._verified.pop(p.parent.name + p.stem, None)

    def _cached_ok(self, sha256: str, path: Path) -> bool:
        """Whether a cached copy may be used: verified in this process and unchanged, or re-hashed now."""
        try:
            st = path.stat()
        except FileNotFoundError:
            return False
        stamp = (st.st_size, st.st_mtime_ns)
        with self._lock:
            if self._verified.get(sha256) == stamp:
                return True
        if sha256_file(path)[0] == sha256:
            with self._lock:
                self._verified[sha256] = stamp
            return True
        path.unlink(missing_ok=True)  # corrupt: replaced by a fresh download
        with self._lock:
            self._verified.pop(sha256, None)
        return False

    def open(self, sha256: str) -> BinaryIO:
        return open(self.local_path(sha256), "rb")

    def delete(self, sha256: str) -> None:
        """Remove the object and its cached copy; deleting a missing object is no error."""
        key = self.s3_key(sha256)
        try:
            self.client.delete_object(Bucket=self.bucket, Key=key)
        except ClientError as exc:
            if _error_code(exc) not in _NOT_FOUND:
                raise self._error("DeleteObject", key, exc) from exc
        except BotoCoreError as exc:
            raise self._error("DeleteObject", key, exc) from exc
        self.cache_path(sha256).unlink(missing_ok=True)
        with self._lock:
            self._verified.pop(sha256, None)

    def keys(self) -> Iterator[str]:
        """Every stored key (``sha256/ab/....mcap``, without the prefix), sorted, page by page."""
        base = self.prefix + "sha256/"
        pages = self.client.get_paginator("list_objects_v2").paginate(
            Bucket=self.bucket, Prefix=base, PaginationConfig={"PageSize": self.page_size})
        try:
            for page in pages:
                for obj in page.get("Contents", ()):
                    k = obj["Key"][len(self.prefix):]
                    if _KEY.match(k):
                        yield k
        except _S3_ERRORS as exc:
            raise self._error("ListObjectsV2", base, exc) from exc


def _if_none_match(params: dict[str, Any], **_: Any) -> None:
    params.setdefault("IfNoneMatch", "*")
