"""The whole L4 path with every real part: a registered facility, its recipe library, three
documented cycles, an agronomist's proposal run through the twin (the real what-if), approval by
a second user, deployment to a live edge agent over Zenoh on 127.0.0.1 and its ack, then the audit
chain verified. The approval rules one by one are in test_workflow.py."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from sqlalchemy.orm import Session

from backend import audit, recipes, workflow
from backend.catalog import register_file
from backend.db.models_twin import WhatIfRun
from backend.principal import Principal

DATA = Path(__file__).resolve().parents[2] / "datasets" / "facilities"
FAC = "small-indoor-farm"
ANA = Principal("ana-flow", {"agronomist": frozenset({FAC})})
BOB = Principal("bob-flow", {"approver": frozenset({FAC})})
NS = 10**9
START_NS = 1_751_328_000 * NS


@pytest.mark.slow  # ~10 s: a real what-if (0.2 day) and a Zenoh round trip
@pytest.mark.network
def test_propose_simulate_approve_deploy_ack(committed_engine, edge_link):
    eng = committed_engine
    with Session(eng) as s, s.begin():
        register_file(s, DATA / f"{FAC}.toml")
        recipes.import_library(s, ANA)
        recipes.assign(s, BOB, FAC, "lettuce-butterhead", reason="commissioning")
        for i in range(3):
            c = recipes.start_cycle(s, ANA, FAC, started_ns=START_NS - (3 - i) * 40 * 86_400 * NS)
            recipes.complete_cycle(s, ANA, c.id, yield_g_m2=2800 + 50 * i, quality="A",
                                   ended_ns=START_NS - (3 - i) * 40 * 86_400 * NS + 35 * 86_400 * NS)
        base = copy.deepcopy(recipes.current_recipe(s, FAC).body)
    proposed = copy.deepcopy(base)
    for st in proposed["stages"]:
        st["vpd_day_kpa"] = round(st["vpd_day_kpa"] + 0.15, 3)
    with Session(eng, expire_on_commit=False) as s, s.begin():
        p = workflow.propose(s, ANA, FAC, proposed)
    assert [c["path"] for c in p.diff] == [f"stages[{i}].vpd_day_kpa" for i in range(len(base["stages"]))]

    p = workflow.simulate(eng, ANA, p.id, days=0.2, seed=1, start_ns=START_NS)  # latest calibration: none yet, the spec twin
    assert p.state == "simulated", p.error
    with Session(eng) as s:
        run = workflow.latest_whatif(s, p.id)
        assert run.status == "done" and run.created_by == ANA.name
        rh = run.result["metrics"]["rh_mean_pct"]["diff"]["value"]
    assert rh < 0  # a higher VPD target: drier air in the proposed arm

    with Session(eng) as s, s.begin(), pytest.raises(workflow.ApprovalRefused, match="no self-approval"):
        workflow.approve(s, Principal(ANA.name, {"agronomist": frozenset({FAC}), "approver": frozenset({FAC})}),
                         p.id, "mine")
    with Session(eng, expire_on_commit=False) as s, s.begin():
        p = workflow.approve(s, BOB, p.id, "drier air at equal energy in the twin")
    assert p.state == "approved"

    with edge_link(FAC, recipes.validate_recipe(base), t0_ns=START_NS) as (_agent, src, cloud, _port):
        p = workflow.deploy(eng, BOB, p.id, zenoh_session=cloud, timeout_s=10)
    assert p.state == "deployed" and p.ack["accepted"] is True
    # the edge applied its cached recipe at start, then the deployed one
    assert [r.stages[0].vpd_day_kpa for r in src.applied][-1] == proposed["stages"][0]["vpd_day_kpa"]
    with Session(eng) as s:
        cur = recipes.current_recipe(s, FAC)
        assert cur.body["stages"][0]["vpd_day_kpa"] == proposed["stages"][0]["vpd_day_kpa"] and cur.version == 2
        kinds = [e.kind for e in reversed(audit.entries(s, subject=f"proposal:{p.id}"))]
        assert kinds == ["proposal.created", "proposal.simulating", "proposal.simulated", "proposal.approved",
                         "proposal.deployed"], kinds
        assert audit.verify(s).ok
        assert s.get(WhatIfRun, run.id).proposal_id == p.id
