"""The audit chain: an append-only, hash-chained log of every proposal, run, decision, deployment
and autonomous action.

Each entry's ``hash`` is the SHA-256 of its canonical content: the JSON (keys sorted, no spaces,
UTF-8) of ``seq``, ``t`` (UTC, ISO 8601 with microseconds), ``actor``, ``kind``, ``subject``,
``payload`` and ``prev_hash``, where ``prev_hash`` is the previous entry's ``hash`` (64 zeros for
the first). Editing an entry changes its hash; re-computing the edited entry's hash breaks the next
entry's ``prev_hash``; removing or reordering entries breaks the sequence or the links; rewriting
the whole chain after an *anchor* contradicts the head hash the anchor wrote to the archive.

The database refuses UPDATE, DELETE and TRUNCATE on ``audit_log`` (trigger of migration
``0009_recipes_workflow``), so tampering needs the database owner to disable the trigger first;
:func:`verify` is what finds it afterwards. :func:`append` serialises writers with a
transaction-scoped advisory lock, so ``seq`` is gapless and the chain linear under concurrency.
An entry is written in the caller's transaction: if the action it records rolls back, so does
its audit entry.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session

from .archive.store import ObjectStore, object_key, put_bytes
from .db.models_workflow import AuditAnchor, AuditEntry
from .errors import BackendError

__all__ = ["GENESIS", "AuditError", "VerifyReport", "entry_hash", "append", "verify", "anchor", "entries"]

GENESIS = "0" * 64
"""``prev_hash`` of the first entry."""

_LOCK_KEY = "canopy:audit_log"
_KIND_CHARS = set("abcdefghijklmnopqrstuvwxyz0123456789._-")


class AuditError(BackendError, ValueError):
    """An audit entry could not be written as asked (bad kind, payload not JSON)."""


def _iso(t: datetime) -> str:
    return t.astimezone(timezone.utc).isoformat(timespec="microseconds")


def canonical(*, seq: int, t: datetime, actor: str, kind: str, subject: str, payload: Any, prev_hash: str) -> bytes:
    """The bytes an entry's hash is taken over."""
    doc = {"seq": int(seq), "t": _iso(t), "actor": actor, "kind": kind, "subject": subject,
           "payload": payload, "prev_hash": prev_hash}
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


def entry_hash(**fields: Any) -> str:
    """SHA-256 (hex) of :func:`canonical` of the entry's fields."""
    return hashlib.sha256(canonical(**fields)).hexdigest()


def _check_payload(payload: Any, where: str = "payload") -> None:
    if payload is None or isinstance(payload, (bool, int, str)):
        return
    if isinstance(payload, float):
        if not math.isfinite(payload):
            raise AuditError(f"{where}: expected a finite number, found {payload!r}")
        return
    if isinstance(payload, (list, tuple)):
        for i, v in enumerate(payload):
            _check_payload(v, f"{where}[{i}]")
        return
    if isinstance(payload, dict):
        for k, v in payload.items():
            if not isinstance(k, str):
                raise AuditError(f"{where}: expected string keys, found {k!r}")
            _check_payload(v, f"{where}.{k}")
        return
    raise AuditError(f"{where}: expected JSON (dict, list, str, number, bool, null), found {type(payload).__name__}")


def append(session: Session, *, actor: str, kind: str, subject: str, payload: dict | None = None,
           t: datetime | None = None) -> AuditEntry:
    """Append one entry in ``session``'s transaction (flushed, not committed); returns it.

    ``kind`` is a dotted lower-case name (``proposal.created``, ``approval.approved``,
    ``l3.setpoint_changed``); ``subject`` names what it is about (``proposal:12``)."""
    if not kind or set(kind) - _KIND_CHARS or len(kind) > 64:
        raise AuditError(f"kind: expected a dotted lower-case name of at most 64 characters, found {kind!r}")
    if not actor or len(actor) > 64:
        raise AuditError(f"actor: expected a name of 1 to 64 characters, found {actor!r}")
    if not subject or len(subject) > 200:
        raise AuditError(f"subject: expected 1 to 200 characters, found {subject!r}")
    payload = {} if payload is None else payload
    if not isinstance(payload, dict):
        raise AuditError(f"payload: expected a JSON object, found {type(payload).__name__}")
    _check_payload(payload)
    # round-trip through JSON so the hash is taken over what JSONB gives back (tuples -> lists)
    payload = json.loads(json.dumps(payload, allow_nan=False))
    session.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext(:k))"), {"k": _LOCK_KEY})
    head = session.execute(sa.select(AuditEntry.seq, AuditEntry.hash).order_by(AuditEntry.seq.desc()).limit(1)).first()
    seq = 1 if head is None else head.seq + 1
    prev = GENESIS if head is None else head.hash
    t = (t or datetime.now(timezone.utc)).astimezone(timezone.utc)  # microseconds: what timestamptz keeps
    h = entry_hash(seq=seq, t=t, actor=actor, kind=kind, subject=subject, payload=payload, prev_hash=prev)
    e = AuditEntry(seq=seq, t=t, actor=actor, kind=kind, subject=subject, payload=payload, prev_hash=prev, hash=h)
    session.add(e)
    session.flush()
    return e


@dataclass
class VerifyReport:
    """What :func:`verify` found: ``ok`` when the chain is intact (and agrees with every anchor)."""

    entries: int
    head_seq: int | None
    head_hash: str | None
    anchors_checked: int
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        return {"ok": self.ok, "entries": self.entries, "head_seq": self.head_seq, "head_hash": self.head_hash,
                "anchors_checked": self.anchors_checked, "problems": list(self.problems)}


def verify(session: Session, *, store: ObjectStore | None = None) -> VerifyReport:
    """Walk the chain in ``seq`` order and name every entry that was edited, reordered or removed.

    Checks, per entry: ``seq`` follows the previous one (a gap: entries removed); ``prev_hash`` is
    the previous entry's hash (else an entry was removed or the order changed); the stored hash is
    the hash of the stored content (else the entry was edited; if it matches the content under the
    position its ``prev_hash`` links it to, the entry was moved). Then every anchor: the entry at
    the anchor's ``seq`` must exist and carry the anchored head hash (a rewrite of the chain or
    removed trailing entries contradict it); with ``store``, the anchor file in the archive must
    exist and say the same."""
    rows = session.execute(sa.select(AuditEntry).order_by(AuditEntry.seq)).scalars().all()
    problems: list[str] = []
    by_hash = {r.hash: r for r in rows}
    prev_seq, prev_hash = 0, GENESIS
    for r in rows:
        fields = dict(t=r.t, actor=r.actor, kind=r.kind, subject=r.subject, payload=r.payload, prev_hash=r.prev_hash)
        if r.seq != prev_seq + 1:
            if r.seq > prev_seq + 1:
                gap = f"{prev_seq + 1}" if r.seq == prev_seq + 2 else f"{prev_seq + 1}..{r.seq - 1}"
                problems.append(f"entry {gap} removed: the chain jumps from seq {prev_seq} to {r.seq}")
        if r.prev_hash != prev_hash:
            linked = by_hash.get(r.prev_hash)
            if r.prev_hash == GENESIS or linked is not None:
                was = 1 if r.prev_hash == GENESIS else linked.seq + 1
                problems.append(f"entry {r.seq} ({r.kind} {r.subject}) is out of order: it was written after "
                                f"{'the start' if was == 1 else f'entry {was - 1}'}, as seq {was}")
            elif r.seq == prev_seq + 1:
                problems.append(f"entry {r.seq} ({r.kind} {r.subject}): prev_hash does not match entry {prev_seq}'s "
                                f"hash: entry {prev_seq} was edited (its hash recomputed) or an entry before "
                                f"{r.seq} was removed")
        if entry_hash(seq=r.seq, **fields) != r.hash:
            moved = None
            if r.prev_hash == GENESIS:
                moved = 1
            elif r.prev_hash in by_hash:
                moved = by_hash[r.prev_hash].seq + 1
            if moved is not None and moved != r.seq and entry_hash(seq=moved, **fields) == r.hash:
                problems.append(f"entry {r.seq} ({r.kind} {r.subject}) was moved: its content is entry {moved}'s")
            else:
                problems.append(f"entry {r.seq} ({r.kind} {r.subject}) was edited: its content no longer "
                                f"hashes to its recorded hash {r.hash[:12]}…")
        prev_seq, prev_hash = r.seq, r.hash
    anchors = session.execute(sa.select(AuditAnchor).order_by(AuditAnchor.id)).scalars().all()
    by_seq = {r.seq: r for r in rows}
    for a in anchors:
        r = by_seq.get(a.seq)
        if r is None:
            problems.append(f"anchor {a.id} ({_iso(a.t)}) names entry {a.seq}, which is missing: "
                            f"entries up to {a.seq} were removed")
        elif r.hash != a.head_hash:
            problems.append(f"anchor {a.id} ({_iso(a.t)}) recorded hash {a.head_hash[:12]}… for entry {a.seq}, "
                            f"found {r.hash[:12]}…: the chain up to entry {a.seq} was rewritten")
        if store is not None:
            sha = _sha_of_key(a.archive_key)
            try:
                with store.open(sha) as fh:
                    doc = json.loads(fh.read())
            except Exception as exc:  # noqa: BLE001 - any failure to read the anchor is a finding
                problems.append(f"anchor {a.id}: its archive file {a.archive_key} cannot be read ({exc})")
                continue
            if doc.get("seq") != a.seq or doc.get("head_hash") != a.head_hash:
                problems.append(f"anchor {a.id}: the archive file says seq {doc.get('seq')} hash "
                                f"{str(doc.get('head_hash'))[:12]}…, the database row says seq {a.seq} "
                                f"hash {a.head_hash[:12]}…")
    head = rows[-1] if rows else None
    return VerifyReport(len(rows), head.seq if head else None, head.hash if head else None, len(anchors), problems)


def _sha_of_key(key: str) -> str:
    """The digest of an archive key ``sha256/ab/cdef....mcap`` (:func:`object_key`)."""
    parts = key.split("/")
    return (parts[-2] + parts[-1].split(".", 1)[0]) if len(parts) >= 3 else key


def anchor(session: Session, store: ObjectStore) -> AuditAnchor | None:
    """Write the current head (seq, hash, time) to the archive as a small JSON file and record it in
    ``audit_anchors``; ``None`` when the log is empty or the head is already anchored."""
    head = session.execute(sa.select(AuditEntry).order_by(AuditEntry.seq.desc()).limit(1)).scalars().first()
    if head is None:
        return None
    last = session.execute(sa.select(AuditAnchor).order_by(AuditAnchor.id.desc()).limit(1)).scalars().first()
    if last is not None and last.seq == head.seq and last.head_hash == head.hash:
        return None
    doc = {"kind": "canopy.audit.anchor", "seq": head.seq, "head_hash": head.hash, "t": _iso(head.t),
           "anchored_at": _iso(datetime.now(timezone.utc))}
    data = json.dumps(doc, sort_keys=True).encode()
    sha = put_bytes(store, data, suffix=".json")
    a = AuditAnchor(seq=head.seq, head_hash=head.hash, archive_key=object_key(sha))
    session.add(a)
    session.flush()
    return a


def entries(session: Session, *, subject: str | None = None, kind: str | None = None,
            limit: int = 100) -> list[AuditEntry]:
    """The latest entries (newest first), optionally of one subject (``proposal:12``) or kind prefix."""
    q = sa.select(AuditEntry).order_by(AuditEntry.seq.desc()).limit(limit)
    if subject is not None:
        q = q.where(AuditEntry.subject == subject)
    if kind is not None:
        q = q.where(AuditEntry.kind.startswith(kind))
    return list(session.execute(q).scalars())
