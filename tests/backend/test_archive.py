"""The content-addressed local archive."""

from __future__ import annotations

import hashlib
import os

import pytest

from backend.archive import ArchiveError, ArchiveIntegrityError, LocalStore, ObjectStore, object_key, sha256_file


def _file(tmp_path, name: str, data: bytes):
    p = tmp_path / name
    p.write_bytes(data)
    return p, hashlib.sha256(data).hexdigest()


def test_layout_is_sha256_prefix_folders(tmp_path):
    digest = hashlib.sha256(b"x").hexdigest()
    assert object_key(digest) == f"sha256/{digest[:2]}/{digest[2:]}.mcap"
    store = LocalStore(tmp_path / "a")
    assert store.path_of(digest) == tmp_path / "a" / "sha256" / digest[:2] / f"{digest[2:]}.mcap"
    assert isinstance(store, ObjectStore)
    with pytest.raises(ArchiveError, match="expected 64 lowercase hex characters, found 'ABC'"):
        object_key("ABC")


def test_streamed_hash_matches_hashlib(tmp_path):
    data = os.urandom(3 * (1 << 20) + 17)  # spans several read blocks
    p, digest = _file(tmp_path, "big.bin", data)
    assert sha256_file(p) == (digest, len(data))


def test_put_copies_and_never_overwrites(tmp_path):
    store = LocalStore(tmp_path / "a")
    src, digest = _file(tmp_path, "f.mcap", b"hello mcap")
    r1 = store.put_file(src, sha256=digest)
    assert (r1.created, r1.size, r1.key) == (True, 10, object_key(digest))
    assert src.exists() and store.local_path(digest).read_bytes() == b"hello mcap"
    mtime = store.path_of(digest).stat().st_mtime_ns
    r2 = store.put_file(src, sha256=digest)
    assert r2.created is False
    assert store.path_of(digest).stat().st_mtime_ns == mtime
    assert list(store.keys()) == [object_key(digest)]
    assert list(store.tmp_dir.iterdir()) == []


def test_put_with_wrong_digest_stores_nothing(tmp_path):
    store = LocalStore(tmp_path / "a")
    src, _ = _file(tmp_path, "f.mcap", b"content")
    wrong = hashlib.sha256(b"other").hexdigest()
    with pytest.raises(ArchiveIntegrityError, match=f"expected content with sha256 {wrong}, found "):
        store.put_file(src, sha256=wrong)
    assert list(store.keys()) == [] and list(store.tmp_dir.iterdir()) == []


def test_existing_object_of_another_size_is_an_integrity_error(tmp_path):
    store = LocalStore(tmp_path / "a")
    src, digest = _file(tmp_path, "f.mcap", b"abc")
    store.path_of(digest).parent.mkdir(parents=True)
    store.path_of(digest).write_bytes(b"tampered!")
    with pytest.raises(ArchiveIntegrityError, match="expected 3 bytes .* found 9 bytes stored"):
        store.put_file(src, sha256=digest)
    assert store.path_of(digest).read_bytes() == b"tampered!"  # not overwritten


def test_move_publishes_the_upload_file_itself(tmp_path):
    store = LocalStore(tmp_path / "a")
    tmp = store.temp_path()
    tmp.write_bytes(b"uploaded bytes")
    digest = hashlib.sha256(b"uploaded bytes").hexdigest()
    ino = tmp.stat().st_ino
    r = store.put_file(tmp, sha256=digest, move=True)
    assert r.created and not tmp.exists()
    assert store.path_of(digest).stat().st_ino == ino  # linked, not copied
    again = store.temp_path()
    again.write_bytes(b"uploaded bytes")
    assert store.put_file(again, sha256=digest, move=True).created is False and not again.exists()
    outside, d2 = _file(tmp_path, "elsewhere.mcap", b"zz")
    with pytest.raises(ArchiveError, match="expected a file in"):
        store.put_file(outside, sha256=d2, move=True)


def test_open_delete_and_missing(tmp_path):
    store = LocalStore(tmp_path / "a")
    src, digest = _file(tmp_path, "f.mcap", b"data")
    store.put_file(src, sha256=digest)
    with store.open(digest) as f:
        assert f.read() == b"data"
    store.delete(digest)
    assert not store.exists(digest)
    store.delete(digest)  # idempotent
    with pytest.raises(ArchiveError, match="expected object sha256/"):
        store.local_path(digest)
