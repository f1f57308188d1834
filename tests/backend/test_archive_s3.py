"""S3Store against a real S3-compatible HTTP server on 127.0.0.1 (moto's server, spoken to over HTTP).

Nothing is mocked in-process: the store's boto3 client signs and sends real requests to a server
thread listening on a loopback port, as it would to MinIO or AWS S3.
"""

from __future__ import annotations

import base64
import hashlib
import logging
import os
import socket
import threading
import time
import uuid
from pathlib import Path

import boto3
import numpy as np
import pytest
import sqlalchemy as sa
from botocore.config import Config
from sqlalchemy.orm import Session

from backend.archive import (
    ArchiveError,
    ArchiveIntegrityError,
    LocalStore,
    ObjectStore,
    S3Store,
    object_key,
    open_store,
    parse_archive_url,
)
from backend.config import Settings
from backend.db.models import Facility
from backend.ingest import ingest_file, synth
from backend.ingest.query import read_raw, resolve_point

pytestmark = pytest.mark.network

KEY_ID, SECRET = "canopy-test", "canopy-test-secret"
MIB = 1 << 20


@pytest.fixture(scope="module")
def s3_endpoint() -> str:
    """URL of a moto S3 server thread on a free loopback port."""
    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # no access log lines in the test output
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    try:
        yield f"http://{host}:{port}"
    finally:
        server.stop()


@pytest.fixture
def admin(s3_endpoint):
    """A plain boto3 client of the same server (to set up buckets and look behind the store's back)."""
    return boto3.client("s3", endpoint_url=s3_endpoint, region_name="us-east-1", aws_access_key_id=KEY_ID,
                        aws_secret_access_key=SECRET, config=Config(s3={"addressing_style": "path"}))


@pytest.fixture
def bucket(admin) -> str:
    name = f"canopy-{uuid.uuid4().hex[:12]}"
    admin.create_bucket(Bucket=name)
    return name


def make_store(endpoint: str, bucket: str, cache: Path, **kw) -> S3Store:
    kw.setdefault("access_key", KEY_ID)
    kw.setdefault("secret_key", SECRET)
    kw.setdefault("region", "us-east-1")
    return S3Store(bucket, endpoint_url=endpoint, cache_dir=cache, **kw)


@pytest.fixture
def store(s3_endpoint, bucket, tmp_path) -> S3Store:
    return make_store(s3_endpoint, bucket, tmp_path / "cache", prefix="fleet/archive")


def _file(tmp_path: Path, name: str, data: bytes) -> tuple[Path, str]:
    p = tmp_path / name
    p.write_bytes(data)
    return p, hashlib.sha256(data).hexdigest()


def _listing(admin, bucket: str) -> list[str]:
    return [o["Key"] for o in admin.list_objects_v2(Bucket=bucket).get("Contents", [])]


def test_put_then_read_back_through_a_fresh_cache(store, admin, bucket, s3_endpoint, tmp_path):
    data = os.urandom(200_000)
    src, digest = _file(tmp_path, "f.mcap", data)
    assert isinstance(store, ObjectStore)
    r = store.put_file(src, sha256=digest)
    assert (r.key, r.created, r.size) == (object_key(digest), True, len(data))
    assert src.read_bytes() == data  # without move the source stays
    # layout: the LocalStore key under the prefix, digest in the metadata, SHA-256 checksum sent
    assert _listing(admin, bucket) == [f"fleet/archive/{object_key(digest)}"]
    head = admin.head_object(Bucket=bucket, Key=f"fleet/archive/{object_key(digest)}", ChecksumMode="ENABLED")
    assert head["Metadata"] == {"sha256": digest} and head["ContentLength"] == len(data)
    assert head["ChecksumSHA256"] == base64.b64encode(bytes.fromhex(digest)).decode()
    assert store.exists(digest) and list(store.keys()) == [object_key(digest)]
    # another process (new store, empty cache) downloads, verifies and caches a copy
    other = make_store(s3_endpoint, bucket, tmp_path / "cache2", prefix="/fleet/archive/")
    p = other.local_path(digest)
    assert p == tmp_path / "cache2" / object_key(digest)
    assert hashlib.sha256(p.read_bytes()).hexdigest() == digest
    with other.open(digest) as f:
        assert f.read() == data
    assert list((tmp_path / "cache2" / "tmp").iterdir()) == []
    # a second read uses the cached copy: it survives the object's removal behind the store's back
    admin.delete_object(Bucket=bucket, Key=f"fleet/archive/{object_key(digest)}")
    assert other.local_path(digest).read_bytes() == data


def test_second_put_uploads_nothing_and_reports_not_created(store, admin, bucket, tmp_path):
    src, digest = _file(tmp_path, "f.mcap", b"same bytes twice")
    assert store.put_file(src, sha256=digest).created is True
    key = f"fleet/archive/{object_key(digest)}"
    sent = []
    store.client.meta.events.register("before-send.s3.*", lambda request, **_: sent.append(request.method))
    r = store.put_file(src, sha256=digest)
    assert (r.created, r.size) == (False, 16)
    assert sent == ["HEAD"]  # nothing uploaded
    assert _listing(admin, bucket) == [key]


def test_existing_object_of_another_size_is_an_integrity_error(store, admin, bucket, tmp_path):
    src, digest = _file(tmp_path, "f.mcap", b"abc")
    admin.put_object(Bucket=bucket, Key=f"fleet/archive/{object_key(digest)}", Body=b"tampered!")
    with pytest.raises(ArchiveIntegrityError, match="expected 3 bytes .* found 9 bytes stored"):
        store.put_file(src, sha256=digest)


def test_concurrent_put_is_not_replaced(store, admin, bucket, tmp_path):
    """An object written between the store's HEAD and its upload: If-None-Match refuses, created=False."""
    src, digest = _file(tmp_path, "f.mcap", b"raced content")
    key = f"fleet/archive/{object_key(digest)}"
    real_head = store._head
    calls = []

    def head_then_race(sha):
        res = real_head(sha)
        if not calls:
            admin.put_object(Bucket=bucket, Key=key, Body=b"raced content", Metadata={"sha256": digest})
        calls.append(res)
        return res

    store._head = head_then_race
    r = store.put_file(src, sha256=digest)
    assert r.created is False and calls[0] is None and len(calls) == 2


def test_wrong_digest_is_refused_and_nothing_is_stored(store, admin, bucket, tmp_path):
    src, real = _file(tmp_path, "f.mcap", b"content")
    wrong = hashlib.sha256(b"other").hexdigest()
    with pytest.raises(ArchiveIntegrityError, match=f"expected content with sha256 {wrong}, found {real}"):
        store.put_file(src, sha256=wrong)
    assert _listing(admin, bucket) == [] and src.exists()
    with pytest.raises(ArchiveError, match="expected 64 lowercase hex characters"):
        store.put_file(src, sha256="ABC")


def test_move_consumes_a_temp_file_and_refuses_others(store, tmp_path):
    tmp = store.temp_path()
    assert tmp.parent == store.cache_dir / "tmp"
    tmp.write_bytes(b"uploaded bytes")
    digest = hashlib.sha256(b"uploaded bytes").hexdigest()
    assert store.put_file(tmp, sha256=digest, move=True).created and not tmp.exists()
    again = store.temp_path()
    again.write_bytes(b"uploaded bytes")
    assert store.put_file(again, sha256=digest, move=True).created is False and not again.exists()
    outside, d2 = _file(tmp_path, "elsewhere.mcap", b"zz")
    with pytest.raises(ArchiveError, match="expected a file in"):
        store.put_file(outside, sha256=d2, move=True)
    assert outside.exists() and not store.exists(d2)


def test_multipart_upload_round_trip(s3_endpoint, bucket, admin, tmp_path):
    store = make_store(s3_endpoint, bucket, tmp_path / "cache", multipart_threshold=5 * MIB,
                       multipart_chunksize=5 * MIB)
    data = os.urandom(11 * MIB + 123)
    src, digest = _file(tmp_path, "big.mcap", data)
    sent = []
    store.client.meta.events.register("before-send.s3.*", lambda request, **_: sent.append(
        (request.method, request.url.split("?", 1)[-1][:8], request.headers.get("If-None-Match"),
         request.headers.get("x-amz-checksum-sha256") is not None)))
    assert store.put_file(src, sha256=digest).created
    parts = [s for s in sent if s[0] == "PUT"]
    assert len(parts) == 3 and all(p[3] for p in parts)  # three parts, each with its SHA-256
    assert sent[-1][:3] == ("POST", "uploadId", b"*")  # completed with If-None-Match: *
    head = admin.head_object(Bucket=bucket, Key=object_key(digest))
    assert head["ContentLength"] == len(data) and head["Metadata"] == {"sha256": digest}
    # a second multipart put of the same bytes from another store finds it (HEAD) and sends nothing
    other = make_store(s3_endpoint, bucket, tmp_path / "cache2", multipart_threshold=5 * MIB,
                       multipart_chunksize=5 * MIB)
    assert other.put_file(src, sha256=digest).created is False
    assert hashlib.sha256(other.local_path(digest).read_bytes()).hexdigest() == digest


def test_corrupt_download_is_detected_and_not_cached(store, admin, bucket, tmp_path):
    src, digest = _file(tmp_path, "f.mcap", b"the real bytes")
    admin.put_object(Bucket=bucket, Key=f"fleet/archive/{object_key(digest)}", Body=b"rotten bytes!!")
    with pytest.raises(ArchiveIntegrityError, match=f"expected content with sha256 {digest}, found "):
        store.local_path(digest)
    assert not store.cache_path(digest).exists() and list(store.tmp_dir.iterdir()) == []


def test_corrupt_cached_copy_is_replaced_by_a_fresh_download(store, tmp_path):
    data = os.urandom(50_000)
    src, digest = _file(tmp_path, "f.mcap", data)
    store.put_file(src, sha256=digest)
    p = store.local_path(digest)
    with open(p, "r+b") as f:  # bit rot in the cache: same size, new mtime
        f.seek(1000)
        f.write(b"\x00" * 8)
    os.utime(p, ns=(p.stat().st_atime_ns, p.stat().st_mtime_ns + 1_000_000))
    assert store.local_path(digest).read_bytes() == data
    # a new process re-hashes what it finds in the cache before trusting it
    p.write_bytes(b"truncated")
    fresh = S3Store(store.bucket, endpoint_url=store.endpoint_url, region="us-east-1", access_key=KEY_ID,
                    secret_key=SECRET, prefix="fleet/archive", cache_dir=store.cache_dir)
    assert fresh.local_path(digest).read_bytes() == data


def test_cache_keeps_within_its_cap_by_evicting_the_least_recently_read(s3_endpoint, bucket, tmp_path):
    store = make_store(s3_endpoint, bucket, tmp_path / "cache", cache_max_bytes=250_000)
    blobs = {}
    for i in range(3):
        src, digest = _file(tmp_path, f"f{i}.mcap", os.urandom(100_000))
        store.put_file(src, sha256=digest)
        blobs[i] = (digest, src.read_bytes())
    a, b, c = (blobs[i][0] for i in range(3))
    store.local_path(a)
    store.local_path(b)
    time.sleep(0.01)
    store.local_path(a)  # read again: b is now the least recently read
    assert store.local_path(c).read_bytes() == blobs[2][1]  # 300 kB > 250 kB: one copy must go
    cached = {p.parent.name + p.stem for p in (store.cache_dir / "sha256").glob("*/*.mcap")}
    assert cached == {a, c} and store.evicted == 1
    assert store.local_path(b).read_bytes() == blobs[1][1]  # evicted: downloaded and verified again
    assert store.evicted == 2
    tiny = make_store(s3_endpoint, bucket, tmp_path / "tiny", cache_max_bytes=1_000)
    assert tiny.local_path(a).read_bytes() == blobs[0][1]  # larger than the cap: still served
    assert [p.stem for p in (tiny.cache_dir / "sha256").glob("*/*.mcap")] == [a[2:]]
    with pytest.raises(ArchiveError, match="cache_max_bytes: expected a positive size"):
        make_store(s3_endpoint, bucket, tmp_path / "bad", cache_max_bytes=0)


def test_cache_cap_comes_from_the_settings(tmp_path):
    s = open_store(Settings(archive_url="s3://canopy-cap/p", s3_endpoint_url="http://127.0.0.1:9", s3_cache_dir=tmp_path,
                            s3_cache_max_gb=2.5))
    assert isinstance(s, S3Store) and s.cache_max_bytes == 2_500_000_000
    assert open_store(Settings(archive_url="s3://canopy-cap", s3_cache_dir=tmp_path)).cache_max_bytes is None


def test_missing_object_and_idempotent_delete(store, tmp_path):
    src, digest = _file(tmp_path, "f.mcap", b"data")
    with pytest.raises(ArchiveError, match=f"expected object {object_key(digest)}, found none"):
        store.local_path(digest)
    store.put_file(src, sha256=digest)
    store.local_path(digest)
    store.delete(digest)
    assert not store.exists(digest) and not store.cache_path(digest).exists()
    store.delete(digest)  # idempotent
    with pytest.raises(ArchiveError, match="found none"):
        store.open(digest)


def test_keys_are_sorted_paginated_and_limited_to_the_prefix(s3_endpoint, bucket, admin, tmp_path):
    store = make_store(s3_endpoint, bucket, tmp_path / "cache", prefix="p", page_size=3)
    digests = []
    for i in range(8):
        src, d = _file(tmp_path, f"{i}.mcap", f"object {i}".encode())
        store.put_file(src, sha256=d)
        digests.append(d)
    admin.put_object(Bucket=bucket, Key="p/sha256/not-a-key.txt", Body=b"x")  # foreign files are skipped
    admin.put_object(Bucket=bucket, Key=f"other/{object_key(digests[0])}", Body=b"x")  # other prefix
    pages = []
    store.client.meta.events.register("after-call.s3.ListObjectsV2", lambda parsed, **_: pages.append(
        parsed.get("KeyCount")))
    assert list(store.keys()) == sorted(object_key(d) for d in digests)
    assert pages == [3, 3, 3]  # 9 keys under the prefix, 3 per page
    with pytest.raises(ArchiveError, match="page_size: expected 1 to 1000 keys, found 0"):
        make_store(s3_endpoint, bucket, tmp_path / "c", page_size=0)


def test_missing_bucket_names_bucket_endpoint_and_code(s3_endpoint, tmp_path):
    store = make_store(s3_endpoint, "canopy-no-such-bucket", tmp_path / "cache")
    src, digest = _file(tmp_path, "f.mcap", b"data")
    t0 = time.monotonic()
    with pytest.raises(ArchiveError, match=rf"s3://canopy-no-such-bucket/sha256/.* at {s3_endpoint}: "
                                           r"S3 error NoSuchBucket"):
        store.put_file(src, sha256=digest)
    with pytest.raises(ArchiveError, match=rf"ListObjectsV2 s3://canopy-no-such-bucket/sha256/ at {s3_endpoint}: "
                                           r"S3 error NoSuchBucket"):
        list(store.keys())
    with pytest.raises(ArchiveError, match=rf"bucket 'canopy-no-such-bucket' at {s3_endpoint}: "
                                           r"expected an existing bucket, found none"):
        store.check()
    assert time.monotonic() - t0 < 10


@pytest.fixture
def denying_endpoint():
    """An HTTP server on 127.0.0.1 that answers every request like S3 does to a key without rights."""
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    body = (b'<?xml version="1.0" encoding="UTF-8"?>\n<Error><Code>AccessDenied</Code>'
            b"<Message>Access Denied</Message><RequestId>1</RequestId></Error>")

    class Deny(BaseHTTPRequestHandler):
        def _deny(self):
            n = int(self.headers.get("Content-Length") or 0)
            if n:
                self.rfile.read(n)
            self.send_response(403)
            self.send_header("Content-Type", "application/xml")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)

        do_GET = do_PUT = do_POST = do_DELETE = do_HEAD = _deny

        def log_message(self, *args):
            pass

    srv = ThreadingHTTPServer(("127.0.0.1", 0), Deny)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()
        th.join(5)


def test_access_denied_is_an_archive_error_with_the_s3_code(denying_endpoint, tmp_path):
    store = make_store(denying_endpoint, "canopy-archive", tmp_path / "cache")
    digest = hashlib.sha256(b"x").hexdigest()
    with pytest.raises(ArchiveError, match=rf"ListObjectsV2 s3://canopy-archive/sha256/ at {denying_endpoint}: "
                                           r"S3 error AccessDenied"):
        list(store.keys())
    with pytest.raises(ArchiveError, match=rf"HeadObject s3://canopy-archive/{object_key(digest)} at "
                                           rf"{denying_endpoint}: S3 error 403"):
        store.exists(digest)
    with pytest.raises(ArchiveError, match=r"DeleteObject .* S3 error AccessDenied"):
        store.delete(digest)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_endpoint_fails_within_seconds(tmp_path):
    endpoint = f"http://127.0.0.1:{_free_port()}"  # nothing listens there
    store = make_store(endpoint, "canopy-archive", tmp_path / "cache")
    src, digest = _file(tmp_path, "f.mcap", b"data")
    t0 = time.monotonic()
    with pytest.raises(ArchiveError, match=rf"s3://canopy-archive/sha256/.* at {endpoint}: "
                                           r"S3 error EndpointConnectionError"):
        store.put_file(src, sha256=digest)
    assert time.monotonic() - t0 < 10


def test_silent_server_times_out(tmp_path):
    """A server that accepts connections and never answers: the read timeout bounds each try."""
    lsock = socket.socket()
    lsock.bind(("127.0.0.1", 0))
    lsock.listen(16)
    held, stop = [], threading.Event()

    def accept():
        lsock.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(lsock.accept()[0])
            except OSError:
                continue

    th = threading.Thread(target=accept, daemon=True)
    th.start()
    endpoint = f"http://127.0.0.1:{lsock.getsockname()[1]}"
    try:
        store = make_store(endpoint, "canopy-archive", tmp_path / "cache", read_timeout=0.5, max_attempts=2)
        t0 = time.monotonic()
        with pytest.raises(ArchiveError, match=rf"HeadObject s3://canopy-archive/sha256/.* at {endpoint}: "
                                               r"S3 error ReadTimeoutError"):
            store.exists(hashlib.sha256(b"x").hexdigest())
        assert time.monotonic() - t0 < 8
    finally:
        stop.set()
        th.join(2)
        for c in held:
            c.close()
        lsock.close()


# -- configuration ---------------------------------------------------------------------------


@pytest.mark.parametrize("url, expect", [
    ("s3://canopy-archive", ("canopy-archive", "")),
    ("s3://canopy-archive/", ("canopy-archive", "")),
    ("s3://canopy.archive-1/fleet/raw/", ("canopy.archive-1", "fleet/raw")),
    ("S3://canopy/x", ("canopy", "x")),
])
def test_archive_url_parses(url, expect):
    assert parse_archive_url(url) == expect


@pytest.mark.parametrize("url, why", [
    ("gs://canopy/x", r"scheme 'gs://'"),
    ("/data/archive", r"no scheme"),
    ("s3:///prefix", r"no bucket name"),
    ("s3://", r"no bucket name"),
    ("s3://Canopy_Archive", r"bucket 'Canopy_Archive': expected 3-63 lowercase"),
    ("s3://ab", r"bucket 'ab': expected 3-63"),
    ("s3://key:secret@canopy", r"credentials or a port do not belong"),
    ("s3://canopy?region=x", r"no '\?' or '#' part"),
])
def test_archive_url_errors_name_the_variable_and_the_value(url, why):
    with pytest.raises(ArchiveError, match=rf"^CANOPY_ARCHIVE_URL: expected s3://<bucket> or "
                                           rf"s3://<bucket>/<prefix>, found '{url.replace('?', '.')}' \(.*{why}"):
        parse_archive_url(url)


def test_open_store_picks_local_or_s3_from_the_settings(tmp_path, monkeypatch):
    monkeypatch.delenv("CANOPY_ARCHIVE_URL", raising=False)
    local = open_store(Settings(home=tmp_path))
    assert isinstance(local, LocalStore) and local.root == tmp_path / "archive"
    assert open_store(Settings(home=tmp_path, archive_url=""), archive_dir=tmp_path / "x").root == tmp_path / "x"
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", KEY_ID)
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", SECRET)
    monkeypatch.setenv("CANOPY_ARCHIVE_URL", "s3://canopy-archive/fleet")
    monkeypatch.setenv("CANOPY_S3_ENDPOINT_URL", "http://objectstore:9000")
    monkeypatch.setenv("CANOPY_S3_REGION", "eu-central-1")
    s = Settings(home=tmp_path)
    store = open_store(s)
    assert isinstance(store, S3Store)
    assert (store.bucket, store.prefix, store.endpoint_url, store.region) == (
        "canopy-archive", "fleet/", "http://objectstore:9000", "eu-central-1")
    assert store.cache_dir == tmp_path / "s3-cache" and store.s3_key("a" * 64).startswith("fleet/sha256/aa/")
    # an explicit --archive folder wins over the URL
    assert isinstance(open_store(s, archive_dir=tmp_path / "a"), LocalStore)
    monkeypatch.setenv("CANOPY_S3_ENDPOINT_URL", "objectstore:9000")
    with pytest.raises(ArchiveError, match=r"CANOPY_S3_ENDPOINT_URL: expected http\(s\)://host\[:port\], "
                                           r"found 'objectstore:9000'"):
        open_store(Settings(home=tmp_path))
    monkeypatch.setenv("CANOPY_ARCHIVE_URL", "file:///srv/archive")
    with pytest.raises(ArchiveError, match=r"CANOPY_ARCHIVE_URL: .* found 'file:///srv/archive'"):
        open_store(Settings(home=tmp_path))


def test_cli_archive_check_creates_the_bucket(s3_endpoint, admin, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from backend.cli import app
    from backend.config import get_settings

    name = f"canopy-{uuid.uuid4().hex[:12]}"
    for k, v in {"CANOPY_HOME": str(tmp_path), "CANOPY_ARCHIVE_URL": f"s3://{name}/fleet",
                 "CANOPY_S3_ENDPOINT_URL": s3_endpoint, "AWS_ACCESS_KEY_ID": KEY_ID,
                 "AWS_SECRET_ACCESS_KEY": SECRET}.items():
        monkeypatch.setenv(k, v)
    get_settings.cache_clear()
    try:
        missing = CliRunner().invoke(app, ["archive", "check"])
        created = CliRunner().invoke(app, ["archive", "check", "--create-bucket"])
        again = CliRunner().invoke(app, ["archive", "check", "--create-bucket"])
    finally:
        get_settings.cache_clear()
    assert missing.exit_code == 2 and f"bucket '{name}' at {s3_endpoint}: expected an existing bucket" in missing.output
    assert created.exit_code == 0, created.output
    assert f"archive: s3://{name}/fleet/ at {s3_endpoint}: bucket created" in created.output
    assert again.exit_code == 0 and "bucket reachable" in again.output
    assert name in [b["Name"] for b in admin.list_buckets()["Buckets"]]


# -- end to end ------------------------------------------------------------------------------

T0 = 1_780_000_020 * 10**9
FAC = "gh-1"


def test_ingest_into_s3_then_raw_read_through_the_local_cache(committed_engine, s3_endpoint, bucket, admin, tmp_path):
    with Session(committed_engine) as s:
        s.add(Facility(id=FAC, name="G", kind="greenhouse", latitude_deg=0.0, longitude_deg=0.0, elevation_m=0.0,
                       timezone="UTC", climate_zone="x"))
        s.commit()
    written = synth.write_file(tmp_path / "a.mcap", facility_id=FAC, zones={"bay-1": 3}, t0_ns=T0, n_samples=600,
                               spec=synth.spec_toml({"bay-1": (500.0, 2500.0)}), seed=4, chunk_size=16 * 1024)
    store = make_store(s3_endpoint, bucket, tmp_path / "cache", prefix="canopy")
    res = ingest_file(tmp_path / "a.mcap", engine=committed_engine, store=store, source="cli")
    assert res.status == "ingested" and res.values_rolled_up == 1800
    assert _listing(admin, bucket) == [f"canopy/{object_key(res.sha256)}"]
    again = ingest_file(tmp_path / "a.mcap", engine=committed_engine, store=store, source="cli")
    assert again.status == "already_ingested"
    # a reader with an empty cache (another API process) downloads the object once, then reads it
    reader = make_store(s3_endpoint, bucket, tmp_path / "reader-cache", prefix="canopy")
    assert not reader.cache_path(res.sha256).exists()
    with committed_engine.connect() as conn:
        zone_id = conn.execute(sa.text("SELECT id FROM zones WHERE key = 'bay-1'")).scalar()
        name = conn.execute(sa.text("SELECT name FROM points WHERE zone_id = :z AND index = 2"),
                            {"z": zone_id}).scalar()
        point = resolve_point(conn, f"{FAC}/bay-1/{name}")
        raw = read_raw(conn, reader, point, start_ns=T0 + 100 * 10**9, end_ns=T0 + 400 * 10**9)
    z = written["bay-1"]
    sel = (z.t_ns >= T0 + 100 * 10**9) & (z.t_ns < T0 + 400 * 10**9)
    assert raw["t_ns"].tolist() == z.t_ns[sel].tolist()
    np.testing.assert_array_equal(raw["value"], z.values[sel, 2])
    assert reader.cache_path(res.sha256).is_file()
    assert hashlib.sha256(reader.cache_path(res.sha256).read_bytes()).hexdigest() == res.sha256


def test_failed_ingest_removes_the_object_it_uploaded(committed_engine, s3_endpoint, bucket, admin, tmp_path):
    with Session(committed_engine) as s:
        s.add(Facility(id=FAC, name="G", kind="greenhouse", latitude_deg=0.0, longitude_deg=0.0, elevation_m=0.0,
                       timezone="UTC", climate_zone="x"))
        s.commit()
    synth.write_file(tmp_path / "a.mcap", facility_id=FAC, zones={"bay-1": 2}, t0_ns=T0, n_samples=60,
                     spec=synth.spec_toml({"bay-1": (500.0, 2500.0)}), seed=1)
    store = make_store(s3_endpoint, bucket, tmp_path / "cache")

    def fail(stage):
        if stage == "stored":
            raise RuntimeError("injected failure after the upload")

    with pytest.raises(RuntimeError, match="injected"):
        ingest_file(tmp_path / "a.mcap", engine=committed_engine, store=store, on_stage=fail)
    assert _listing(admin, bucket) == []
    with committed_engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM archive_objects")).scalar() == 0


def _facility(engine) -> None:
    with Session(engine) as s:
        s.add(Facility(id=FAC, name="G", kind="greenhouse", latitude_deg=0.0, longitude_deg=0.0, elevation_m=0.0,
                       timezone="UTC", climate_zone="x"))
        s.commit()


def test_http_upload_streams_into_the_cache_tmp_and_moves_into_s3(committed_engine, s3_endpoint, bucket, admin,
                                                                  tmp_path):
    from fastapi.testclient import TestClient

    from backend.api.app import create_app

    _facility(committed_engine)
    p = tmp_path / "a.mcap"
    synth.write_file(p, facility_id=FAC, zones={"bay-1": 2}, t0_ns=T0, n_samples=120,
                     spec=synth.spec_toml({"bay-1": (500.0, 2500.0)}), seed=3)
    store = make_store(s3_endpoint, bucket, tmp_path / "cache")
    app = create_app(committed_engine)
    app.state.archive = store
    with TestClient(app) as c:
        r = c.post("/api/v1/ingest/mcap", params={"name": "a.mcap"}, content=p.read_bytes(),
                   headers={"content-type": "application/octet-stream"})
        assert r.status_code == 201, r.text
        sha = r.json()["sha256"]
        assert _listing(admin, bucket) == [object_key(sha)]
        assert list(store.tmp_dir.iterdir()) == []  # the streamed file was consumed
        assert c.post("/api/v1/ingest/mcap", content=p.read_bytes()).status_code == 200
        # an archive that cannot store the file: 503, nothing committed, no temp file left
        down = make_store(f"http://127.0.0.1:{_free_port()}", "canopy-archive", tmp_path / "cache-down")
        app.state.archive = down
        q = tmp_path / "b.mcap"
        synth.write_file(q, facility_id=FAC, zones={"bay-1": 2}, t0_ns=T0 + 10**13, n_samples=60,
                         spec=synth.spec_toml({"bay-1": (500.0, 2500.0)}), seed=4)
        r = c.post("/api/v1/ingest/mcap", content=q.read_bytes())
        assert r.status_code == 503, r.text
        assert r.json()["error"] == "ArchiveError" and "S3 error EndpointConnectionError" in r.json()["detail"]
        assert list(down.tmp_dir.iterdir()) == []
    with committed_engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM archive_objects")).scalar() == 1


def test_cli_ingest_stops_with_one_line_when_the_archive_is_unreachable(committed_engine, db_url, tmp_path,
                                                                        monkeypatch):
    from typer.testing import CliRunner

    from backend.cli import app
    from backend.config import get_settings

    _facility(committed_engine)
    synth.write_file(tmp_path / "a.mcap", facility_id=FAC, zones={"bay-1": 2}, t0_ns=T0, n_samples=60,
                     spec=synth.spec_toml({"bay-1": (500.0, 2500.0)}), seed=1)
    endpoint = f"http://127.0.0.1:{_free_port()}"
    for k, v in {"DATABASE_URL": db_url, "CANOPY_HOME": str(tmp_path / "home"),
                 "CANOPY_ARCHIVE_URL": "s3://canopy-archive", "CANOPY_S3_ENDPOINT_URL": endpoint,
                 "AWS_ACCESS_KEY_ID": KEY_ID, "AWS_SECRET_ACCESS_KEY": SECRET}.items():
        monkeypatch.setenv(k, v)
    get_settings.cache_clear()
    try:
        r = CliRunner().invoke(app, ["ingest", str(tmp_path / "a.mcap")])
    finally:
        get_settings.cache_clear()
    assert r.exit_code == 2, r.output
    out = " ".join(r.output.split())
    assert "ArchiveError: HeadObject s3://canopy-archive/sha256/" in out, out
    assert f"at {endpoint}: S3 error EndpointConnectionError" in out, out
    assert "stopped after 0 of 1 files; nothing of a.mcap was stored" in out
    with committed_engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM archive_objects")).scalar() == 0
