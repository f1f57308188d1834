"""``canopy audit ...``: read and verify the hash-chained audit log, anchor its head in the archive.

``canopy audit verify`` walks the whole chain and every anchor and names each entry that was
edited, moved or removed (exit status 1 when it finds any, 0 when the chain is intact).
``canopy audit anchor`` writes the head hash to the archive (the API server also does it every
``CANOPY_AUDIT_ANCHOR_S`` seconds). ``canopy audit log`` lists the latest entries.
"""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .cli_common import migrated_session

app = typer.Typer(help="The audit log: list entries, verify the hash chain, anchor its head in the archive.",
                  no_args_is_help=True)
console = Console(soft_wrap=True)


@app.command("verify")
def verify_cmd(as_json: bool = typer.Option(False, "--json", help="print the report as JSON")) -> None:
    """Verify the chain and the anchors; exit status 1 if any entry was edited, moved or removed."""
    from .archive.store import open_store
    from .audit import verify

    with migrated_session() as s:
        rep = verify(s, store=open_store())
    if as_json:
        console.print_json(json.dumps(rep.as_dict()))
    elif rep.ok:
        console.print(f"audit chain intact: {rep.entries} entries, head {rep.head_seq} "
                      f"{(rep.head_hash or '')[:16]}, {rep.anchors_checked} anchors agree")
    else:
        for p in rep.problems:
            console.print(f"[red]TAMPERED[/red] {escape(p)}")
        console.print(f"{len(rep.problems)} problems in {rep.entries} entries")
    if not rep.ok:
        raise typer.Exit(1)


@app.command("anchor")
def anchor_cmd() -> None:
    """Write the chain's head hash to the archive now."""
    from .archive.store import open_store
    from .audit import anchor

    with migrated_session() as s:
        a = anchor(s, open_store())
        s.commit()
        if a is None:
            console.print("nothing to anchor: the log is empty or its head is anchored already")
        else:
            console.print(f"anchored entry {a.seq} {a.head_hash[:16]} as {a.archive_key}")


@app.command("log")
def log_cmd(subject: str = typer.Option(None, "--subject", help="e.g. proposal:12"),
            kind: str = typer.Option(None, "--kind", help="kind or kind prefix, e.g. approval."),
            limit: int = typer.Option(50, "--limit", min=1, max=10_000),
            as_json: bool = typer.Option(False, "--json")) -> None:
    """The latest entries, newest first."""
    from .audit import entries

    with migrated_session() as s:
        rows = entries(s, subject=subject, kind=kind, limit=limit)
        out = [{"seq": e.seq, "t": e.t.isoformat(), "actor": e.actor, "kind": e.kind, "subject": e.subject,
                "payload": e.payload, "hash": e.hash} for e in rows]
    if as_json:
        console.print_json(json.dumps(out))
        return
    t = Table("seq", "time (UTC)", "actor", "kind", "subject", "hash")
    for e in out:
        t.add_row(str(e["seq"]), e["t"][:19], e["actor"], e["kind"], e["subject"], e["hash"][:12])
    console.print(t)
