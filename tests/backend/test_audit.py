"""The audit chain: append-only in the database, and verify() names every edited, moved or removed entry."""

from __future__ import annotations

import json

import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session

from backend import audit
from backend.archive.store import LocalStore
from backend.db import migrate
from backend.db.engine import make_engine


@pytest.fixture
def audit_engine(new_database):
    eng = make_engine(new_database())
    migrate.upgrade(eng)
    yield eng
    eng.dispose()


def _fill(eng, n=5):
    with Session(eng) as s, s.begin():
        for i in range(n):
            audit.append(s, actor="ana", kind="proposal.created", subject=f"proposal:{i + 1}",
                         payload={"i": i, "delta": {"vpd_day_kpa": [1.0, 1.1 + i / 10]}, "note": "élan"})


def _tamper(eng, sql, **kw):
    """What an attacker holding the database owner's role would do: disable the trigger, change rows."""
    with eng.begin() as c:
        c.execute(sa.text("ALTER TABLE audit_log DISABLE TRIGGER audit_log_no_update_delete"))
        c.execute(sa.text(sql), kw)
        c.execute(sa.text("ALTER TABLE audit_log ENABLE TRIGGER audit_log_no_update_delete"))


def _problems(eng, store=None):
    with Session(eng) as s:
        return audit.verify(s, store=store)


def test_chain_links_hashes_and_verifies(audit_engine):
    _fill(audit_engine)
    with Session(audit_engine) as s:
        rows = s.execute(sa.text("SELECT seq, prev_hash, hash FROM audit_log ORDER BY seq")).all()
    assert [r.seq for r in rows] == [1, 2, 3, 4, 5]
    assert rows[0].prev_hash == audit.GENESIS
    assert all(rows[i].prev_hash == rows[i - 1].hash for i in range(1, 5))
    rep = _problems(audit_engine)
    assert rep.ok and rep.entries == 5 and rep.head_seq == 5 and rep.head_hash == rows[-1].hash


def test_database_refuses_update_delete_truncate(audit_engine):
    _fill(audit_engine, 2)
    for sql in ("UPDATE audit_log SET actor = 'eve'", "DELETE FROM audit_log WHERE seq = 1", "TRUNCATE audit_log"):
        with pytest.raises(sa.exc.DBAPIError, match="append-only"):
            with audit_engine.begin() as c:
                c.execute(sa.text(sql))
    assert _problems(audit_engine).ok


def test_edited_entry_is_named(audit_engine):
    _fill(audit_engine)
    _tamper(audit_engine, "UPDATE audit_log SET payload = jsonb_set(payload, '{i}', '99') WHERE seq = 3")
    rep = _problems(audit_engine)
    assert not rep.ok and len(rep.problems) == 1
    assert rep.problems[0].startswith("entry 3 (proposal.created proposal:3) was edited")


def test_edited_entry_with_recomputed_hash_breaks_the_next_link(audit_engine):
    _fill(audit_engine)
    with Session(audit_engine) as s:
        e = s.get(audit.AuditEntry, 2)
        fields = dict(seq=2, t=e.t, actor="eve", kind=e.kind, subject=e.subject, payload=e.payload,
                      prev_hash=e.prev_hash)
    _tamper(audit_engine, "UPDATE audit_log SET actor = 'eve', hash = :h WHERE seq = 2", h=audit.entry_hash(**fields))
    rep = _problems(audit_engine)
    assert len(rep.problems) == 1 and "entry 3" in rep.problems[0] and "entry 2 was edited" in rep.problems[0]


def test_removed_entry_is_named(audit_engine):
    _fill(audit_engine)
    _tamper(audit_engine, "DELETE FROM audit_log WHERE seq = 4")
    rep = _problems(audit_engine)
    assert any(p.startswith("entry 4 removed") for p in rep.problems), rep.problems


def test_reordered_entries_are_named(audit_engine):
    _fill(audit_engine)
    _tamper(audit_engine, "UPDATE audit_log SET seq = -seq WHERE seq IN (2, 4)")
    _tamper(audit_engine, "UPDATE audit_log SET seq = CASE seq WHEN -2 THEN 4 ELSE 2 END WHERE seq < 0")
    rep = _problems(audit_engine)
    text = "\n".join(rep.problems)
    assert "entry 2 (proposal.created proposal:4) is out of order" in text
    assert "entry 4 (proposal.created proposal:2) is out of order" in text
    assert "moved: its content is entry 4's" in text


def test_anchor_detects_removed_tail_and_rewrite(audit_engine, tmp_path):
    store = LocalStore(tmp_path / "archive")
    _fill(audit_engine, 3)
    with Session(audit_engine) as s, s.begin():
        a = audit.anchor(s, store)
        assert a is not None and a.seq == 3
        assert audit.anchor(s, store) is None  # head already anchored
        key, head = a.archive_key, a.head_hash
    with store.open(audit._sha_of_key(key)) as fh:
        doc = json.loads(fh.read())
    assert doc["seq"] == 3 and doc["head_hash"] == head
    assert _problems(audit_engine, store).ok
    # removing the last entry leaves a valid-looking chain; only the anchor can tell
    _tamper(audit_engine, "DELETE FROM audit_log WHERE seq = 3")
    rep = _problems(audit_engine, store)
    assert len(rep.problems) == 1 and "names entry 3, which is missing" in rep.problems[0]


def test_append_validates_and_rolls_back_with_its_transaction(audit_engine):
    with Session(audit_engine) as s:
        with pytest.raises(audit.AuditError, match="kind: expected a dotted lower-case"):
            audit.append(s, actor="ana", kind="Proposal Created", subject="proposal:1")
        with pytest.raises(audit.AuditError, match=r"payload\.x: expected a finite number"):
            audit.append(s, actor="ana", kind="proposal.created", subject="proposal:1", payload={"x": float("nan")})
    with Session(audit_engine) as s:
        audit.append(s, actor="ana", kind="proposal.created", subject="proposal:1")
        s.rollback()
    with Session(audit_engine) as s, s.begin():
        e = audit.append(s, actor="ana", kind="proposal.created", subject="proposal:1")
        assert e.seq == 1  # the rolled-back entry left no gap


def test_cli_verify_reports_tampering_with_exit_status(audit_engine, monkeypatch, tmp_path):
    from typer.testing import CliRunner

    from backend.cli_audit import app
    from backend.config import get_settings
    from backend.db.engine import get_engine

    monkeypatch.setenv("DATABASE_URL", audit_engine.url.render_as_string(hide_password=False))
    monkeypatch.setenv("CANOPY_ARCHIVE_DIR", str(tmp_path / "archive"))
    get_settings.cache_clear()
    if hasattr(get_engine, "cache_clear"):
        get_engine.cache_clear()
    try:
        _fill(audit_engine, 3)
        r = CliRunner().invoke(app, ["verify"])
        assert r.exit_code == 0 and "audit chain intact: 3 entries" in r.output
        r = CliRunner().invoke(app, ["anchor"])
        assert r.exit_code == 0 and "anchored entry 3" in r.output
        _tamper(audit_engine, "UPDATE audit_log SET subject = 'proposal:9' WHERE seq = 2")
        r = CliRunner().invoke(app, ["verify", "--json"])
        assert r.exit_code == 1
        rep = json.loads(r.output)
        assert rep["ok"] is False and rep["problems"][0].startswith("entry 2 (proposal.created proposal:9) was edited")
    finally:
        get_settings.cache_clear()
        if hasattr(get_engine, "cache_clear"):
            get_engine.cache_clear()


def test_api_server_anchors_the_head_periodically(audit_engine, monkeypatch, tmp_path, wait_for):
    from fastapi.testclient import TestClient

    from backend.api.app import create_app
    from backend.config import get_settings

    _fill(audit_engine, 2)
    monkeypatch.setenv("CANOPY_AUDIT_ANCHOR_S", "0.2")
    get_settings.cache_clear()
    try:
        app = create_app(audit_engine)
        app.state.archive = LocalStore(tmp_path / "archive")
        with TestClient(app):  # the lifespan runs the anchoring task while the app serves
            def anchored() -> bool:
                with Session(audit_engine) as s:
                    return s.execute(sa.text("SELECT count(*) FROM audit_anchors")).scalar_one() == 1
            assert wait_for(anchored, 15)
        rep = _problems(audit_engine, app.state.archive)
        assert rep.ok and rep.anchors_checked == 1
    finally:
        get_settings.cache_clear()
