"""Every file of the MCAP conformance suite (../shared/conformance) ingests as foreign data.

The reference is each file's ``.json``: the records a correct streamed reader must see.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import sqlalchemy as sa

from backend.archive import LocalStore
from backend.ingest import ingest_file
from backend.ingest.scan import scan_mcap

CONFORMANCE = Path(__file__).resolve().parents[3] / "shared" / "conformance" / "mcap"
FILES = sorted(CONFORMANCE.glob("*/*.mcap"))

pytestmark = pytest.mark.skipif(not FILES, reason=f"conformance files not found under {CONFORMANCE}")


def expected(path: Path) -> dict:
    recs = json.loads(path.with_suffix(".json").read_text())["records"]
    data_end = next((i for i, r in enumerate(recs) if r["type"] == "DataEnd"), len(recs))
    body = recs[:data_end]

    def f(r):
        return dict(r["fields"])

    msgs = [(int(f(r)["channel_id"]), int(f(r)["log_time"]), int(f(r)["publish_time"]), int(f(r)["sequence"]),
             bytes(int(b) for b in f(r)["data"])) for r in body if r["type"] == "Message"]
    channels = {int(f(r)["id"]): f(r)["topic"] for r in body if r["type"] == "Channel"}
    return {
        "messages": msgs,
        "channels": channels,
        "attachments": sum(r["type"] == "Attachment" for r in body),
        "metadata": sum(r["type"] == "Metadata" for r in body),
    }


class _Collect:
    keep_attachments = frozenset()

    def __init__(self) -> None:
        self.msgs: list[tuple] = []

    def on_channel(self, ch, *, offset):
        pass

    def on_message(self, ch, msg, *, index, offset):
        self.msgs.append((msg.channel_id, msg.log_time, msg.publish_time, msg.sequence, bytes(msg.data)))

    def on_end(self, result):
        pass


def test_there_are_416_conformance_files():
    assert len(FILES) == 416


def test_scanner_sees_exactly_the_records_of_every_conformance_file():
    bad = []
    for p in FILES:
        exp = expected(p)
        h = _Collect()
        res = scan_mcap(p, h)
        got = {"messages": h.msgs, "channels": {c.id: c.topic for c in res.channels.values()},
               "attachments": res.attachment_count, "metadata": res.metadata_count}
        if got != exp:
            bad.append(p.name)
    assert bad == []


def test_every_conformance_file_ingests_as_foreign(committed_engine, tmp_path):
    store = LocalStore(tmp_path / "archive")
    statuses = {}
    for p in FILES:
        res = ingest_file(p, engine=committed_engine, store=store, source="cli")
        statuses[p.name] = res.status
        exp = expected(p)
        assert (res.kind, res.message_count, res.channel_count) == ("foreign", len(exp["messages"]),
                                                                     len(exp["channels"])), p.name
    assert statuses[FILES[0].name] == "ingested"
    with committed_engine.connect() as conn:
        n_obj = conn.execute(sa.text("SELECT count(*) FROM archive_objects WHERE kind = 'foreign'")).scalar()
        n_msgs = conn.execute(sa.text("SELECT coalesce(sum(message_count), 0) FROM archive_channels")).scalar()
        assert conn.execute(sa.text("SELECT count(*) FROM rollup_1m")).scalar() == 0
    ingested = [n for n, s in statuses.items() if s == "ingested"]
    assert n_obj == len(ingested) == len(list(store.keys()))
    by_name = {p.name: p for p in FILES}
    assert n_msgs == sum(len(expected(by_name[n])["messages"]) for n in ingested)
