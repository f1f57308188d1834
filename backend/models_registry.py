"""The model registry: versioned model files in the archive, described in ``model_registry``.

:func:`register` stores a model file in the content-addressed archive (:mod:`backend.archive.store`,
keyed by its SHA-256) and adds a row with the next version of its kind; :func:`list_models`,
:func:`get_model` and :func:`load_model` read them back (``version=None``: the latest ``ready``
version). Every kind registers through the same function; :data:`LOADERS` says how a kind's file
becomes a model object (:func:`register_loader` adds one), so the serving path can load any
registered version of a known kind. ``zone_response`` is the fleet's shared model
(:mod:`fleet.models.zone_response`); ``anomaly_autoencoder`` loads with
``fleet.anomaly``'s ``FleetAutoencoder.load`` where that module exists.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any, Callable

import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from . import __version__
from .archive.store import ObjectStore, object_key, sha256_file
from .db.models_registry import STATUSES, ModelVersion
from .errors import BackendError, NotFound

__all__ = ["BadModelRequest", "LOADERS", "register", "register_loader", "list_models", "get_model", "load_model",
           "code_version", "set_status"]

KIND_RE = re.compile(r"^[a-z][a-z0-9_]{0,63}$")


class BadModelRequest(BackendError, ValueError):
    """A registry or training request with an invalid field (the message names it and what is allowed)."""


def _load_zone_response(path: Path) -> Any:
    from fleet.models.zone_response import ZoneResponseModel

    return ZoneResponseModel.load(path)


def _load_autoencoder(path: Path) -> Any:
    from fleet.anomaly.model import FleetAutoencoder

    return FleetAutoencoder.load(path)


#: kind -> function(path of the model file) -> model object
LOADERS: dict[str, Callable[[Path], Any]] = {"zone_response": _load_zone_response,
                                             "anomaly_autoencoder": _load_autoencoder}


def register_loader(kind: str, load: Callable[[Path], Any]) -> None:
    """Teach the registry to load files of ``kind`` (``load(path) -> model``)."""
    _check_kind(kind)
    LOADERS[kind] = load


def _check_kind(kind: object) -> str:
    if not isinstance(kind, str) or not KIND_RE.match(kind):
        raise BadModelRequest(f"kind: expected lowercase letters, digits and '_' (1-64, a letter first), found {kind!r}")
    return kind


def code_version() -> tuple[str, str | None]:
    """(package version, git commit of the source tree or None where it is not a git checkout)."""
    commit = None
    root = Path(__file__).resolve().parents[1]
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if out.returncode == 0 and re.fullmatch(r"[0-9a-f]{40}", out.stdout.strip()):
            commit = out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return __version__, commit


def _row(m: ModelVersion) -> dict:
    return {"id": m.id, "kind": m.kind, "version": m.version, "created_at": m.created_at.isoformat(),
            "data_start_ns": m.data_start_ns, "data_end_ns": m.data_end_ns, "facilities": list(m.facilities),
            "seed": m.seed, "params": dict(m.params), "metrics": dict(m.metrics), "code_version": m.code_version,
            "git_commit": m.git_commit, "weights_sha256": m.weights_sha256, "archive_key": m.archive_key,
            "size_bytes": m.size_bytes, "status": m.status}


def register(engine: Engine, store: ObjectStore, *, kind: str, path: str | os.PathLike[str],
             seed: int | None = None, metrics: dict | None = None, params: dict | None = None,
             facilities: list[str] | None = None, data_start_ns: int | None = None,
             data_end_ns: int | None = None) -> dict:
    """Archive the model file at ``path`` and add it as the next version of ``kind``; returns the row.

    The version is ``max(version of kind) + 1`` under a transaction-scoped advisory lock on the
    kind, so concurrent registrations of one kind get distinct, increasing versions."""
    _check_kind(kind)
    p = Path(path)
    if not p.is_file():
        raise BadModelRequest(f"path: expected a model file, found {str(p)!r} (not a file)")
    if data_start_ns is not None and data_end_ns is not None and data_end_ns < data_start_ns:
        raise BadModelRequest(f"data_end_ns: expected >= data_start_ns ({data_start_ns}), found {data_end_ns}")
    sha, size = sha256_file(p)
    store.put_file(p, sha256=sha, move=False)
    pkg, commit = code_version()
    with Session(engine) as s, s.begin():
        s.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext(:k))"), {"k": "model_registry:" + kind})
        last = s.execute(sa.select(sa.func.max(ModelVersion.version)).where(ModelVersion.kind == kind)).scalar()
        m = ModelVersion(kind=kind, version=(last or 0) + 1, data_start_ns=data_start_ns, data_end_ns=data_end_ns,
                         facilities=list(facilities or []), seed=seed, params=dict(params or {}),
                         metrics=dict(metrics or {}), code_version=pkg, git_commit=commit, weights_sha256=sha,
                         archive_key=object_key(sha), size_bytes=size, status="ready")
        s.add(m)
        s.flush()
        s.refresh(m)
        return _row(m)


def list_models(engine: Engine, *, kind: str | None = None) -> list[dict]:
    """Every registered version (of ``kind``), by kind then version."""
    q = sa.select(ModelVersion).order_by(ModelVersion.kind, ModelVersion.version)
    if kind is not None:
        q = q.where(ModelVersion.kind == _check_kind(kind))
    with Session(engine) as s:
        return [_row(m) for m in s.execute(q).scalars()]


def get_model(engine: Engine, kind: str, version: int | None = None) -> dict:
    """The row of ``kind`` ``version`` (None: the latest ``ready`` one); :class:`NotFound` if none."""
    _check_kind(kind)
    q = sa.select(ModelVersion).where(ModelVersion.kind == kind)
    if version is None:
        q = q.where(ModelVersion.status == "ready").order_by(ModelVersion.version.desc()).limit(1)
    else:
        if not isinstance(version, int) or isinstance(version, bool) or version < 1:
            raise BadModelRequest(f"version: expected an integer >= 1, found {version!r}")
        q = q.where(ModelVersion.version == version)
    with Session(engine) as s:
        m = s.execute(q).scalars().first()
        if m is None:
            what = "no ready version" if version is None else f"no version {version}"
            raise NotFound(f"model {kind!r}: {what} in the registry")
        return _row(m)


def set_status(engine: Engine, kind: str, version: int, status: str) -> dict:
    """Mark a version ``ready`` or ``retired``."""
    if status not in STATUSES:
        raise BadModelRequest(f"status: expected one of {list(STATUSES)}, found {status!r}")
    row = get_model(engine, kind, version)
    with Session(engine) as s, s.begin():
        m = s.get(ModelVersion, row["id"])
        m.status = status
        s.flush()
        return _row(m)


def load_model(engine: Engine, store: ObjectStore, kind: str, version: int | None = None) -> tuple[Any, dict]:
    """The model object of ``kind`` ``version`` (default: latest ready) and its row. The file is
    read from the archive and its SHA-256 checked against the row before it is loaded."""
    row = get_model(engine, kind, version)
    load = LOADERS.get(kind)
    if load is None:
        raise BadModelRequest(f"kind {kind!r}: no loader; expected one of {sorted(LOADERS)}")
    src = store.local_path(row["weights_sha256"])
    with tempfile.TemporaryDirectory(prefix="canopy-model-") as d:
        tmp = Path(d) / "model.bin"
        shutil.copyfile(src, tmp)
        sha, _ = sha256_file(tmp)
        if sha != row["weights_sha256"]:
            from .archive.store import ArchiveIntegrityError

            raise ArchiveIntegrityError(f"model {kind} v{row['version']}: archived file hashes to {sha}, "
                                        f"expected {row['weights_sha256']}")
        return load(tmp), row


