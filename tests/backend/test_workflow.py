"""Recipes, growth cycles and the L4 approval rules, on the real database (rolled back per test).

Principals are built directly; what-if runs and calibrations (written by other parts of the
backend) are inserted as rows, which is what the approval rules read."""

from __future__ import annotations

import copy
import pytest

from backend import audit, recipes, workflow
from backend.db.models import Facility
from backend.db.models_twin import Calibration, WhatIfRun
from backend.errors import Conflict, NotFound
from backend.principal import AccessRefused, Principal

FAC = "wf-fac"
OTHER = "wf-other"
ANA = Principal("ana", {"agronomist": frozenset({FAC})})
BOB = Principal("bob", {"approver": frozenset({FAC})})
CAT = Principal("cat", {"agronomist": frozenset({FAC}), "approver": frozenset({FAC})})
EVE = Principal("eve", {"approver": frozenset({OTHER})})
FLEET = Principal("fay", {"fleet_manager": None})
NS = 10**9


def _facility(s, fid):
    s.add(Facility(id=fid, name=fid, kind="indoor", latitude_deg=36.0, longitude_deg=-115.0, elevation_m=600.0,
                   timezone="UTC", climate_zone="hot-dry"))
    s.flush()


@pytest.fixture
def s(db_session):
    _facility(db_session, FAC)
    _facility(db_session, OTHER)
    recipes.import_library(db_session, ANA)
    recipes.assign(db_session, BOB, FAC, "lettuce-butterhead", reason="commissioning")
    return db_session


def _cycles(s, n, *, documented=True):
    t0 = 1_700_000_000 * NS
    for i in range(n):
        c = recipes.start_cycle(s, ANA, FAC, started_ns=t0 + i * 100 * NS)
        if documented:
            recipes.complete_cycle(s, ANA, c.id, yield_g_m2=3000 + i, quality="A", notes="ok",
                                   ended_ns=t0 + i * 100 * NS + 50 * NS)
        else:
            c.ended_ns = t0 + i * 100 * NS + 50 * NS
            s.flush()


def _proposal_body(s, **stage1):
    body = copy.deepcopy(recipes.current_recipe(s, FAC).body)
    body["stages"][1].update(stage1 or {"vpd_day_kpa": 1.0})
    return body


def _run(s, p, *, status="done", calibration=None, twin=None):
    run = WhatIfRun(facility_id=p.facility_id, proposal_id=p.id,
                    calibration_id=None if calibration is None else calibration.id,
                    twin_version=workflow.current_twin_version() if twin is None else twin, seed=0,
                    start_ns=1_700_000_000 * NS, horizon_days=7.0, status=status, created_by="ana",
                    result={"band": {"t_mean_c": [20.0, 24.0]}, "confidence": {"score": 0.72}} if status == "done" else None,
                    error="solver diverged" if status == "failed" else None)
    s.add(run)
    s.flush()
    return run


def _calibrate(s, version):
    c = Calibration(facility_id=FAC, version=version, train_start_ns=1, train_end_ns=2, params={}, code_version="t")
    s.add(c)
    s.flush()
    return c


def _simulated(s, *, calibration=None, **stage1):
    p = workflow.propose(s, ANA, FAC, _proposal_body(s, **stage1))
    p.state = "simulating"  # what simulate() commits before it launches the run
    _run(s, p, calibration=calibration)
    workflow.sync_simulation(s, p)
    assert p.state == "simulated"
    return p


# ------------------------------------------------------------------------------- recipes


def test_versions_number_per_recipe_and_identical_body_is_not_stored_again(s):
    v1 = recipes.get_version(s, "lettuce-butterhead")
    assert v1.version == 1
    again = recipes.create_version(s, ANA, v1.body)
    assert not again.created and again.version.id == v1.id and "identical" in again.message
    body = copy.deepcopy(v1.body)
    body["stages"][0]["co2_ppm"] = 900
    v2 = recipes.create_version(s, ANA, body)
    assert v2.created and v2.version.version == 2
    assert [v.version for v in recipes.versions(s, "lettuce-butterhead")] == [1, 2]
    e = audit.entries(s, subject="recipe:lettuce-butterhead@2")[0]
    assert e.kind == "recipe.version_created" and e.payload["diff"][0]["path"] == "stages[0].co2_ppm"
    # importing the library again stores only what differs from each recipe's latest version
    again = {r.version.recipe_id: r for r in recipes.import_library(s, ANA)}
    assert [k for k, r in again.items() if r.created] == ["lettuce-butterhead"]
    assert again["lettuce-butterhead"].version.version == 3


def test_invalid_recipe_names_path_range_and_value(s):
    body = copy.deepcopy(recipes.get_version(s, "lettuce-butterhead").body)
    body["stages"][1]["vpd_day_kpa"] = 5.0
    with pytest.raises(recipes.RecipeInvalid) as e:
        recipes.create_version(s, ANA, body)
    msg = str(e.value)
    assert "stages[1].vpd_day_kpa" in msg and "0.2 <= x <= 3.0" in msg and "found 5.0" in msg
    assert len(recipes.versions(s, "lettuce-butterhead")) == 1


def test_diff_lists_fields_stages_and_rules(s):
    a = recipes.get_version(s, "lettuce-butterhead").body
    b = copy.deepcopy(a)
    b["stages"][1]["vpd_day_kpa"] = 1.0
    b["stages"][0]["irrigation"]["volume_l_m2"] = 0.2
    b["stages"].append(dict(b["stages"][1], name="finish"))
    conds = [r["if"] for r in a["rules"]]
    il, ip = conds.index("outdoor_t_c > 35"), conds.index("price_usd_kwh > 0.25")
    assert il < ip  # deleting ip leaves il's index as it was
    b["rules"][il]["then"]["light_scale"] = 0.7
    del b["rules"][ip]
    b["rules"].append({"if": "rh_pct > 85", "then": {"vent_max_fraction": 0.5}, "else": None})
    changes = recipes.diff(a, b)
    d = {c["path"]: c for c in changes if c["change"] != "rule_added"}
    assert d["stages[1].vpd_day_kpa"]["old"] == 0.9 and d["stages[1].vpd_day_kpa"]["new"] == 1.0
    assert d["stages[0].irrigation.volume_l_m2"]["new"] == 0.2
    assert d["stages[2]"]["change"] == "stage_added"
    assert d[f"rules[{il}].then.light_scale"] == {"path": f"rules[{il}].then.light_scale", "old": 0.8, "new": 0.7,
                                                  "change": "changed"}
    assert d[f"rules[{ip}]"]["change"] == "rule_removed" and d[f"rules[{ip}]"]["old"]["if"] == "price_usd_kwh > 0.25"
    assert any(c["change"] == "rule_added" and c["new"]["if"] == "rh_pct > 85" for c in changes)
    assert recipes.diff(a, a) == []
    assert [c["change"] for c in recipes.diff(b, a) if c["path"] == "stages[2]"] == ["stage_removed"]


def test_assign_and_current_recipe(s):
    assert recipes.current_recipe(s, FAC).recipe_id == "lettuce-butterhead"
    assert recipes.current_recipe(s, OTHER) is None
    with pytest.raises(AccessRefused, match="role approver required on facility 'wf-fac'"):
        recipes.assign(s, ANA, FAC, "cannabis-veg", reason="x")
    recipes.assign(s, BOB, FAC, "cannabis-veg", reason="new crop")
    assert recipes.current_recipe(s, FAC).recipe_id == "cannabis-veg"
    with pytest.raises(NotFound, match="no recipe 'nope'"):
        recipes.assign(s, BOB, FAC, "nope", reason="x")


def test_cycles_count_only_completed_documented_ones(s):
    _cycles(s, 2)
    _cycles(s, 1, documented=False)
    assert recipes.complete_cycles(s, FAC) == 2
    c = recipes.start_cycle(s, ANA, FAC, started_ns=2_000_000_000 * NS)
    with pytest.raises(Conflict, match="still running"):
        recipes.start_cycle(s, ANA, FAC)
    with pytest.raises(recipes.CycleError, match="yield_g_m2: expected a number within"):
        recipes.complete_cycle(s, ANA, c.id, yield_g_m2=-1, quality="A")
    with pytest.raises(recipes.CycleError, match="quality"):
        recipes.complete_cycle(s, ANA, c.id, yield_g_m2=10, quality=" ")
    recipes.complete_cycle(s, ANA, c.id, yield_g_m2=10, quality="B", ended_ns=2_000_000_001 * NS)
    assert recipes.complete_cycles(s, FAC) == 3
    with pytest.raises(AccessRefused):
        recipes.start_cycle(s, BOB, FAC)


# ------------------------------------------------------------------------------- propose


def test_propose_stores_diff_and_refuses_no_change_bad_values_and_other_recipes(s):
    p = workflow.propose(s, ANA, FAC, _proposal_body(s, vpd_day_kpa=1.0))
    assert p.state == "draft" and p.diff == [{"path": "stages[1].vpd_day_kpa", "old": 0.9, "new": 1.0,
                                              "change": "changed"}]
    assert p.base_version_id == recipes.current_recipe(s, FAC).id
    with pytest.raises(workflow.ProposalInvalid, match="must change something"):
        workflow.propose(s, ANA, FAC, recipes.current_recipe(s, FAC).body)
    with pytest.raises(workflow.ProposalInvalid, match=r"stages\[1\].co2_ppm.*found 5000"):
        workflow.propose(s, ANA, FAC, _proposal_body(s, co2_ppm=5000))
    with pytest.raises(workflow.ProposalInvalid, match="outside the recipe envelope.*co2_ppm expected <= 1500"):
        workflow.propose(s, ANA, FAC, _proposal_body(s, co2_ppm=1800))
    other = copy.deepcopy(recipes.get_version(s, "cannabis-veg").body)
    with pytest.raises(workflow.ProposalInvalid, match="proposed.id: expected .*'lettuce-butterhead'"):
        workflow.propose(s, ANA, FAC, other)
    with pytest.raises(AccessRefused, match="role agronomist required"):
        workflow.propose(s, BOB, FAC, _proposal_body(s))
    with pytest.raises(workflow.ProposalInvalid, match="runs no recipe"):
        workflow.propose(s, Principal("x", {"agronomist": None}), OTHER, _proposal_body(s))
    l3 = workflow.propose(s, ANA, FAC, _proposal_body(s, t_max_c=26.5), autonomy="L3")
    assert l3.autonomy == "L3"
    with pytest.raises(workflow.ProposalInvalid, match="L3 stage.*t_max_c expected within ±2.0"):
        workflow.propose(s, ANA, FAC, _proposal_body(s, t_max_c=28.0), autonomy="L3")


# ------------------------------------------------------------------------------- approve


def test_full_l4_approval_with_evidence_in_the_audit_trail(s):
    _cycles(s, 3)
    cal = _calibrate(s, 1)
    p = _simulated(s, calibration=cal)
    workflow.approve(s, BOB, p.id, "VPD raise matches the twin's band")
    assert p.state == "approved" and p.decided_by == "bob"
    kinds = [e.kind for e in reversed(audit.entries(s, subject=f"proposal:{p.id}"))]
    assert kinds == ["proposal.created", "proposal.simulated", "proposal.approved"]
    ev = audit.entries(s, subject=f"proposal:{p.id}", kind="proposal.approved")[0].payload
    assert ev["calibration_id"] == cal.id and ev["complete_cycles"] == 3 and ev["proposer"] == "ana"
    assert ev["twin_version"] == workflow.current_twin_version()
    assert audit.verify(s).ok


def test_self_approval_refused(s):
    _cycles(s, 3)
    p = workflow.propose(s, CAT, FAC, _proposal_body(s))
    p.state = "simulating"
    _run(s, p)
    workflow.sync_simulation(s, p)
    with pytest.raises(workflow.ApprovalRefused, match="rule 'no self-approval'"):
        workflow.approve(s, CAT, p.id, "looks fine")
    assert p.state == "simulated"
    workflow.approve(s, BOB, p.id, "looks fine")


def test_l4_refused_under_three_documented_cycles(s):
    _cycles(s, 2)
    _cycles(s, 2, documented=False)
    p = _simulated(s)
    with pytest.raises(workflow.ApprovalRefused, match=r"rule 'L4 eligibility'.*has 2 completed.*at least 3"):
        workflow.approve(s, BOB, p.id, "ok")
    _cycles(s, 1)
    workflow.approve(s, BOB, p.id, "ok")


def test_stale_whatif_after_recalibration_refused(s):
    _cycles(s, 3)
    cal1 = _calibrate(s, 1)
    p = _simulated(s, calibration=cal1)
    _calibrate(s, 2)
    with pytest.raises(workflow.ApprovalRefused, match=r"rule 'what-if on the current calibration'.*version 2"):
        workflow.approve(s, BOB, p.id, "ok")
    # re-simulating on the new calibration clears it
    p.state = "simulating"
    _run(s, p, calibration=workflow.current_calibration(s, FAC))
    workflow.sync_simulation(s, p)
    workflow.approve(s, BOB, p.id, "ok")


def test_whatif_missing_failed_or_on_other_twin_refused(s):
    _cycles(s, 3)
    p = workflow.propose(s, ANA, FAC, _proposal_body(s))
    p.state = "simulated"  # as if a run had been recorded and then removed
    with pytest.raises(workflow.ApprovalRefused, match="rule 'what-if required'"):
        workflow.approve(s, BOB, p.id, "ok")
    _run(s, p, status="running")
    with pytest.raises(workflow.ApprovalRefused, match="rule 'what-if done'.*'running'"):
        workflow.approve(s, BOB, p.id, "ok")
    _run(s, p, twin="0.0.0-old")
    with pytest.raises(workflow.ApprovalRefused, match="rule 'what-if on the current twin'.*0.0.0-old"):
        workflow.approve(s, BOB, p.id, "ok")


def test_failed_run_returns_to_draft_with_the_error(s):
    p = workflow.propose(s, ANA, FAC, _proposal_body(s))
    p.state = "simulating"
    run = _run(s, p, status="failed")
    workflow.sync_simulation(s, p)
    assert p.state == "draft" and f"what-if run {run.id} failed: solver diverged" == p.error


def test_wrong_role_scope_reason_and_changed_base_refused(s):
    _cycles(s, 3)
    p = _simulated(s)
    with pytest.raises(AccessRefused, match="role approver required on facility 'wf-fac'"):
        workflow.approve(s, ANA, p.id, "ok")
    with pytest.raises(AccessRefused, match="user 'eve' holds approver \\(wf-other\\)"):
        workflow.approve(s, EVE, p.id, "ok")
    with pytest.raises(AccessRefused):
        workflow.approve(s, FLEET, p.id, "ok")
    with pytest.raises(workflow.ApprovalRefused, match="rule 'reason required'"):
        workflow.approve(s, BOB, p.id, "  ")
    recipes.assign(s, BOB, FAC, "cannabis-veg", reason="switched crop")
    with pytest.raises(workflow.ApprovalRefused, match="rule 'base still current'.*now runs cannabis-veg@1"):
        workflow.approve(s, BOB, p.id, "ok")
    assert p.state == "simulated"


def test_illegal_transitions_name_the_state(s):
    _cycles(s, 3)
    p = workflow.propose(s, ANA, FAC, _proposal_body(s))
    with pytest.raises(workflow.IllegalTransition, match=f"proposal {p.id} is 'draft'; approve needs state 'simulated'"):
        workflow.approve(s, BOB, p.id, "ok")
    workflow.reject(s, BOB, p.id, "not now")
    assert p.state == "rejected"
    with pytest.raises(workflow.IllegalTransition, match="is 'rejected'; reject needs"):
        workflow.reject(s, BOB, p.id, "again")
    with pytest.raises(workflow.IllegalTransition, match="is 'rejected'"):
        workflow.approve(s, BOB, p.id, "ok")
    with pytest.raises(workflow.ApprovalRefused, match="reason required"):
        workflow.reject(s, BOB, _simulated(s).id, "")


def test_queue_shows_simulated_proposals_in_scope_with_blocking_rule(s):
    _cycles(s, 2)
    p = _simulated(s)
    q = workflow.approval_queue(s, BOB)
    assert [d["id"] for d in q] == [p.id]
    assert q[0]["diff"][0]["path"] == "stages[1].vpd_day_kpa" and "L4 eligibility" in q[0]["blocked_by"]
    assert q[0]["whatif"]["status"] == "done" and q[0]["confidence"] == 0.72
    assert workflow.approval_queue(s, EVE) == [] and workflow.approval_queue(s, ANA) == []
    _cycles(s, 1)
    assert workflow.approval_queue(s, BOB)[0]["blocked_by"] is None
    d = workflow.proposal_dict(s, p)
    assert [e["kind"] for e in d["audit"]] == ["proposal.created", "proposal.simulated"]


def test_two_concurrent_syncs_move_a_finished_simulation_on_once(committed_engine):
    """The what-if's background task and a page polling GET /proposals/{id} both sync the same
    finished run: the proposal becomes ``simulated`` once, with one audit entry (a reader that
    read ``simulating`` before the other committed waits for the row lock, then finds it done)."""
    import threading

    import sqlalchemy as sa
    from sqlalchemy.orm import Session

    with Session(committed_engine) as s0, s0.begin():
        _facility(s0, FAC)
        recipes.import_library(s0, ANA)
        recipes.assign(s0, BOB, FAC, "lettuce-butterhead", reason="commissioning")
        p = workflow.propose(s0, ANA, FAC, _proposal_body(s0))
        p.state = "simulating"
        _run(s0, p)
        pid = p.id
    a = Session(committed_engine)
    pa = workflow.get_proposal(a, pid)
    workflow.sync_simulation(a, pa)  # holds the row lock until a commits
    assert pa.state == "simulated"
    seen: dict = {}

    def reader():
        with Session(committed_engine) as b:
            pb = workflow.get_proposal(b, pid)
            seen["read"] = pb.state  # read before a committed
            workflow.sync_simulation(b, pb)
            b.commit()
            seen["after"] = pb.state

    t = threading.Thread(target=reader)
    t.start()
    t.join(timeout=1.0)
    assert t.is_alive(), "the second sync did not wait for the first one's row lock"
    a.commit()
    a.close()
    t.join(timeout=30)
    assert not t.is_alive() and seen == {"read": "simulating", "after": "simulated"}
    with committed_engine.connect() as c:
        n = c.execute(sa.text("SELECT count(*) FROM audit_log WHERE kind = 'proposal.simulated' "
                              "AND subject = :s"), {"s": f"proposal:{pid}"}).scalar()
    assert n == 1
