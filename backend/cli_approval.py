"""``canopy approval ...``: the L4 queue and the steps of a proposal.

Identity as ``canopy recipe`` (``--token`` / ``CANOPY_TOKEN``). Deploy and rollback reach the
edge over Zenoh with the ``CANOPY_ZENOH_*`` settings (``CANOPY_ZENOH_CONNECT`` names the
router or edge) and wait for its acknowledgement.

- ``canopy approval queue``: simulated proposals you may approve, with what blocks each
- ``canopy approval show ID``: diff, what-if, state and the audit trail
- ``canopy approval simulate ID --days N [--seed S]``
- ``canopy approval approve ID --reason TEXT`` / ``reject ID --reason TEXT``
- ``canopy approval deploy ID [--timeout S]`` / ``rollback ID --reason TEXT [--timeout S]``
- ``canopy approval drift ID [--json]``: live KPIs since deployment against the what-if band; a KPI
  outside stores a drift alarm (one per proposal and KPI), published on ``canopy/<facility>/alarm``
  when a ``CANOPY_ZENOH_*`` endpoint is set, and prints the rollback command; exit status 1 then
"""

from __future__ import annotations

import json
from typing import Any, Callable

import typer
from rich.markup import escape
from rich.table import Table

from .cli_recipe import TokenOpt, console, session_and_principal

app = typer.Typer(help="The L4 approval queue: simulate, approve, reject, deploy and roll back proposals.",
                  no_args_is_help=True)


@app.command("queue")
def queue_cmd(as_json: bool = typer.Option(False, "--json"), token: str = TokenOpt) -> None:
    """Simulated proposals in your scope."""
    from . import workflow

    with session_and_principal(token) as (s, p):
        q = workflow.approval_queue(s, p)
    if as_json:
        console.print_json(json.dumps(q, default=str))
        return
    if not q:
        console.print("the approval queue is empty")
        return
    t = Table("id", "facility", "proposer", "changes", "what-if", "blocked by")
    for d in q:
        w = d["whatif"]
        t.add_row(str(d["id"]), d["facility_id"], d["proposer"], str(len(d["diff"])),
                  "-" if w is None else f"{w['id']} {w['status']}", escape(d["blocked_by"] or "ready to approve"))
    console.print(t)


@app.command("show")
def show_cmd(proposal_id: int, as_json: bool = typer.Option(False, "--json"), token: str = TokenOpt) -> None:
    """A proposal with its diff, latest what-if and audit trail."""
    from . import recipes, workflow

    with session_and_principal(token) as (s, p):
        prop = workflow.get_proposal(s, proposal_id)
        workflow.sync_simulation(s, prop)
        s.commit()
        d = workflow.proposal_dict(s, prop)
    if as_json:
        console.print_json(json.dumps(d, default=str))
        return
    console.print(f"proposal {d['id']} on {d['facility_id']}: [bold]{d['state']}[/bold] ({d['autonomy']}), "
                  f"by {d['proposer']}, against {d['base']['recipe_id']}@{d['base']['version']}")
    for line in recipes.format_diff(d["diff"]):
        console.print(escape(line))
    if d["whatif"]:
        w = d["whatif"]
        console.print(f"what-if {w['id']}: {w['status']}, twin {w['twin_version']}, calibration {w['calibration_id']}")
    if d["error"]:
        console.print(f"[yellow]last error:[/yellow] {escape(d['error'])}")
    for e in d["audit"]:
        console.print(f"  {e['seq']:>5} {e['t'][:19]} {e['actor']:<12} {e['kind']}")


@app.command("simulate")
def simulate_cmd(proposal_id: int, days: float = typer.Option(..., "--days", min=0.01, max=366),
                 seed: int = typer.Option(0, "--seed", min=0), token: str = TokenOpt) -> None:
    """Run the proposal on the facility's twin (waits for the run)."""
    from . import workflow

    from twin.whatif import format_table

    with session_and_principal(token, engine_too=True) as (s, p, engine):
        prop = workflow.simulate(engine, p, proposal_id, days=days, seed=seed)
        run = workflow.latest_whatif(s, proposal_id)
        if run is not None and run.status == "done" and run.result:
            console.print(f"what-if run {run.id} ({run.horizon_days:g} days, calibration "
                          f"{run.calibration_id or 'none: the spec twin'}):", highlight=False)
            console.print(escape(format_table(run.result)), highlight=False)
    console.print(f"proposal {proposal_id}: {prop.state}" + (f" ({escape(prop.error)})" if prop.error else ""))
    if prop.state == "draft":
        raise typer.Exit(1)


def _decide(decide: Callable[..., Any], done: str, proposal_id: int, reason: str, token: str | None) -> None:
    """``decide(session, principal, proposal_id, reason)`` (workflow.approve or reject), committed;
    then says the proposal is ``done``."""
    with session_and_principal(token) as (s, p):
        decide(s, p, proposal_id, reason)
        s.commit()
    console.print(f"proposal {proposal_id} {done}")


@app.command("approve")
def approve_cmd(proposal_id: int, reason: str = typer.Option(..., "--reason"), token: str = TokenOpt) -> None:
    """Approve a simulated proposal (every approval rule must hold)."""
    from . import workflow

    _decide(workflow.approve, "approved", proposal_id, reason, token)


@app.command("reject")
def reject_cmd(proposal_id: int, reason: str = typer.Option(..., "--reason"), token: str = TokenOpt) -> None:
    """Reject a draft or simulated proposal."""
    from . import workflow

    _decide(workflow.reject, "rejected", proposal_id, reason, token)


@app.command("deploy")
def deploy_cmd(proposal_id: int, timeout: float = typer.Option(10.0, "--timeout", min=0.1, max=120),
               token: str = TokenOpt) -> None:
    """Send an approved proposal to the edge and wait for its acknowledgement."""
    from . import workflow

    with session_and_principal(token, engine_too=True) as (_s, p, engine):
        prop = workflow.deploy(engine, p, proposal_id, timeout_s=timeout)
    console.print(f"proposal {proposal_id} deployed; the edge accepted {prop.ack.get('recipe_id')}")


@app.command("rollback")
def rollback_cmd(proposal_id: int, reason: str = typer.Option(..., "--reason"),
                 timeout: float = typer.Option(10.0, "--timeout", min=0.1, max=120), token: str = TokenOpt) -> None:
    """Re-deploy the base version of a deployed proposal."""
    from . import workflow

    with session_and_principal(token, engine_too=True) as (_s, p, engine):
        workflow.rollback(engine, p, proposal_id, reason, timeout_s=timeout)
    console.print(f"proposal {proposal_id} rolled back")


if __name__ == "__main__":
    app()


@app.command("drift")
def drift_cmd(proposal_id: int, as_json: bool = typer.Option(False, "--json"), token: str = TokenOpt) -> None:
    """Compare a deployed proposal's live KPIs with its what-if band; store and publish drift alarms."""
    from . import workflow

    with session_and_principal(token, engine_too=True) as (s, p, engine):
        prop = workflow.get_proposal(s, proposal_id)
        if not any(p.has(r, prop.facility_id) for r in ("agronomist", "approver", "fleet_manager")):
            p.require("approver", prop.facility_id, action=f"check drift of proposal {proposal_id}")
        res = workflow.check_drift(engine, proposal_id)
    if as_json:
        console.print_json(json.dumps(res, default=str))
    else:
        t = Table("KPI", "live", "predicted band", "")
        out = {o["kpi"] for o in res["outside"]}
        for k, (lo, hi) in res["band"].items():
            v = res["kpis"].get(k)
            t.add_row(k, "-" if v is None else f"{v:.4g}", f"[{lo:.4g}, {hi:.4g}]",
                      "[red]outside[/red]" if k in out else ("no data" if v is None else "within"))
        console.print(f"proposal {proposal_id}: {res['kpis'].get('minutes', 0)} minutes since deployment "
                      f"(what-if {res['whatif_id']})")
        console.print(t)
        for a in res["alarms"]:
            new = "new" if a["id"] in res["raised"] else f"already raised, {a['repeat_count']} repeats"
            console.print(f"drift alarm {a['id']} ({a['severity']}, {new}): {escape(a['explanation'])}",
                          highlight=False)
        if res["alarms"]:
            console.print(f"published {res['published']} alarm(s) on canopy/{escape(prop.facility_id)}/alarm")
            console.print(f"roll back: canopy approval rollback {proposal_id} --reason TEXT", highlight=False)
        else:
            console.print("within the predicted band: no drift")
    if res["outside"]:
        raise typer.Exit(1)
