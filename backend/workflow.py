"""The L4 approval workflow: a recipe change is simulated on the facility's twin, approved by
someone else on that evidence, deployed to the edge, acknowledged, and can be rolled back.

States and transitions (anything else is refused with :class:`IllegalTransition`, naming the
proposal's state)::

    draft --simulate--> simulating --run done--> simulated --approve--> approved --deploy--> deployed
      ^                     |  run failed            |  \\--reject--> rejected                 |
      +---------------------+                        +--simulate (re-run)                  rollback
    draft --reject--> rejected                                                                  v
                                                                                          rolled_back

**Approval rules** (:func:`approve`; each refusal is :class:`ApprovalRefused` naming its rule):

1. ``role approver required`` on the proposal's facility;
2. ``no self-approval``: the approver is not the proposer;
3. ``reason required``: a non-empty reason;
4. ``state simulated`` (else :class:`IllegalTransition`);
5. ``L4 eligibility``: the facility has at least :data:`backend.recipes.L4_MIN_CYCLES` completed
   growth cycles with documented outcomes;
6. ``what-if required`` / ``what-if done``: the proposal's latest what-if run exists and is done;
7. ``what-if on the current twin``: its ``twin_version`` is :func:`current_twin_version`;
8. ``what-if on the current calibration``: its ``calibration_id`` is the facility's current
   calibration (the latest ``ready`` one); a recalibration after the run makes it stale;
9. ``base still current``: the facility still runs the version the proposal was made against.

**Deployment** publishes the recipe JSON on ``canopy/<facility>/recipe`` and waits for the
edge's acknowledgement on ``canopy/<facility>/ack`` (same facility and recipe id). Nothing is
written before the ack arrives, so an edge that does not answer leaves everything as it was;
a refusal is stored (the ack, its reason) and the proposal stays approved; an acceptance stores
the new recipe version, makes it the facility's current recipe and moves the proposal to
``deployed``, all in one transaction with its audit entry. :func:`send_to_edge` is the one
publish-and-wait path: rollback and the L3 changes of :mod:`backend.autonomy` use it too.

**Drift** (:func:`check_drift`): live KPIs outside the what-if band store one facility-level
alarm per deployment and KPI (``alarms.source = 'drift'``), published on the facility's alarm
key; the alarm names the proposal to roll back, and an accepted rollback clears it.

Every step appends an audit entry (:mod:`backend.audit`) in the transaction that makes it.
"""

from __future__ import annotations

import json
import logging
import queue
import time
from datetime import datetime, timezone
from typing import Any, Callable

import sqlalchemy as sa
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from twin.control.guardrails import Guardrails, check_recipe
from twin.telemetry.keyspace import ack_key, recipe_key

from . import audit
from .db.models_twin import Calibration, WhatIfRun
from .db.models_workflow import Proposal, RecipeVersion
from .errors import BackendError, Conflict, NotFound
from .principal import AccessRefused, Principal
from .recipes import (L4_MIN_CYCLES, RecipeInvalid, canonical_body, complete_cycles, current_recipe, diff,
                      record_assignment, store_version, validate_recipe, version_by_id)

log = logging.getLogger(__name__)

__all__ = ["IllegalTransition", "ApprovalRefused", "ProposalInvalid", "DeployError", "EdgeRefused", "NoAck",
           "current_twin_version", "propose", "simulate", "sync_simulation", "approve", "reject", "deploy",
           "rollback", "check_drift", "send_to_edge", "publish_and_wait", "get_proposal", "proposal_dict",
           "approval_queue", "latest_whatif",
           "current_calibration"]

DEPLOY_RESEND_S = 1.0
"""How often an unacknowledged recipe is published again while waiting [s] (a put made before
the edge's subscription is matched reaches nobody; the edge's decision is the same every time)."""


class IllegalTransition(Conflict):
    """The proposal's state does not allow the step (409); the message names the state."""


class ApprovalRefused(AccessRefused):
    """An approval rule refused the step (403); the message names the rule."""


class ProposalInvalid(BackendError, ValueError):
    """The proposed recipe is invalid, changes nothing or leaves the envelope (422)."""


class DeployError(BackendError, RuntimeError):
    """Deployment or rollback did not complete."""


class EdgeRefused(DeployError, Conflict):
    """The edge refused the recipe; the message carries the edge's reason (409)."""

    def __init__(self, message: str, ack: dict) -> None:
        super().__init__(message)
        self.ack = ack


class NoAck(DeployError, TimeoutError):
    """No acknowledgement from the edge within the timeout; nothing was changed (504)."""


# ------------------------------------------------------------------------------- helpers


def current_twin_version() -> str:
    """The code version a what-if run must carry to count as evidence: the package version, which
    ``backend.whatif`` stores as ``whatif_runs.twin_version`` (``models_registry.code_version()[0]``);
    a ``backend.whatif.twin_version()`` takes precedence where that module defines one."""
    try:
        from . import whatif  # noqa: PLC0415 - built in parallel; optional here
    except ImportError:
        whatif = None
    fn = getattr(whatif, "twin_version", None) if whatif is not None else None
    if callable(fn):
        return str(fn())
    if isinstance(fn, str):
        return fn
    from . import __version__

    return __version__


def _now() -> datetime:
    return datetime.now(timezone.utc)


def get_proposal(session: Session, proposal_id: int, *, lock: bool = False) -> Proposal:
    p = session.get(Proposal, proposal_id, with_for_update=lock)
    if p is None:
        raise NotFound(f"proposal {proposal_id}: not stored")
    return p


def _state(p: Proposal, allowed: tuple[str, ...], step: str) -> None:
    if p.state not in allowed:
        need = " or ".join(repr(s) for s in allowed)
        raise IllegalTransition(f"{step}: proposal {p.id} is {p.state!r}; {step} needs state {need}")


check_state = _state
"""``check_state(proposal, allowed_states, step)``: :class:`IllegalTransition` unless the state is allowed."""


def _refuse(rule: str, action: str, why: str) -> ApprovalRefused:
    return ApprovalRefused(f"{action}: refused by rule '{rule}': {why}")


def _audit(session: Session, actor: str, kind: str, p: Proposal, **payload: Any) -> None:
    audit.append(session, actor=actor, kind=kind, subject=f"proposal:{p.id}",
                 payload={"facility_id": p.facility_id, "state": p.state, **payload})


def latest_whatif(session: Session, proposal_id: int) -> WhatIfRun | None:
    return session.execute(sa.select(WhatIfRun).where(WhatIfRun.proposal_id == proposal_id)
                           .order_by(WhatIfRun.created_at.desc(), WhatIfRun.id.desc()).limit(1)).scalars().first()


def current_calibration(session: Session, facility_id: str) -> Calibration | None:
    """The facility's current calibration: its latest ``ready`` version."""
    return session.execute(sa.select(Calibration).where(Calibration.facility_id == facility_id,
                                                        Calibration.status == "ready")
                           .order_by(Calibration.version.desc()).limit(1)).scalars().first()


# ------------------------------------------------------------------------------- propose


def propose(session: Session, principal: Principal, facility_id: str, proposed: dict, *,
            autonomy: str = "L4", note: str = "") -> Proposal:
    """A draft proposal to change the facility's current recipe to ``proposed``.

    Agronomist on the facility. The base is the version the facility runs now; the proposed
    recipe must validate (:class:`backend.recipes.RecipeInvalid` names each field), keep the
    base's recipe id, change something, and stay within the recipe envelope the edge enforces
    (:func:`twin.control.guardrails.check_recipe`; for ``autonomy="L3"`` also the L3 change
    bounds against the base)."""
    principal.require("agronomist", facility_id, action=f"propose a recipe change on facility {facility_id!r}")
    if autonomy not in ("L2", "L3", "L4"):
        raise ProposalInvalid(f"autonomy: expected one of L2, L3, L4, found {autonomy!r}")
    base = current_recipe(session, facility_id)
    if base is None:
        raise ProposalInvalid(f"facility {facility_id!r} runs no recipe yet: assign one first "
                              f"(canopy recipe assign) before proposing changes to it")
    try:
        recipe = validate_recipe(proposed, source="proposed")
    except RecipeInvalid as exc:
        raise ProposalInvalid(str(exc)) from None
    if recipe.id != base.recipe_id:
        raise ProposalInvalid(f"proposed.id: expected the id of the recipe the facility runs, {base.recipe_id!r}; "
                              f"found {recipe.id!r}")
    body = canonical_body(recipe)
    changes = diff(base.body, body)
    if not changes:
        raise ProposalInvalid(f"proposed: identical to {base.recipe_id} version {base.version}, which facility "
                              f"{facility_id!r} runs now; a proposal must change something")
    g = Guardrails(autonomy="L3") if autonomy == "L3" else Guardrails()
    decision = check_recipe(body, current=validate_recipe(base.body), guardrails=g)
    if not decision.accepted:
        raise ProposalInvalid(f"proposed: outside the recipe envelope: {decision.reason}")
    p = Proposal(facility_id=facility_id, base_version_id=base.id, proposed=body, diff=changes, autonomy=autonomy,
                 state="draft", proposer=principal.name)
    session.add(p)
    session.flush()
    _audit(session, principal.name, "proposal.created", p, base=f"{base.recipe_id}@{base.version}",
           base_version_id=base.id, autonomy=autonomy, diff=changes, note=note)
    return p


# ------------------------------------------------------------------------------- simulate


def sync_simulation(session: Session, p: Proposal) -> Proposal:
    """Move a ``simulating`` proposal on from its latest what-if run: done → ``simulated``,
    failed → ``draft`` with the run's error; queued or running: unchanged."""
    if p.state != "simulating":
        return p
    # the run's own last step and any reader (GET /proposals/{id}, `canopy approval show`) may
    # both get here: the row lock makes the second wait and then find the state moved on, so the
    # transition (and its audit entry) happens once
    session.flush()
    session.refresh(p, with_for_update=True)
    if p.state != "simulating":
        return p
    run = latest_whatif(session, p.id)
    if run is None or run.status in ("queued", "running"):
        return p
    if run.status == "done":
        p.state, p.error, p.updated_at = "simulated", None, _now()
        _audit(session, run.created_by, "proposal.simulated", p, whatif_id=run.id, calibration_id=run.calibration_id,
               twin_version=run.twin_version, seed=run.seed, horizon_days=run.horizon_days)
    else:
        p.state, p.error, p.updated_at = "draft", f"what-if run {run.id} failed: {run.error or 'no error text'}", _now()
        _audit(session, run.created_by, "proposal.simulation_failed", p, whatif_id=run.id, error=p.error)
    session.flush()
    return p


def simulate(engine: Engine, principal: Principal, proposal_id: int, *, days: float, seed: int = 0,
             start_ns: int | None = None, calibration: str = "latest") -> Proposal:
    """Run the proposal on the facility's twin (:func:`backend.whatif.launch_whatif`).

    Agronomist on the facility; from ``draft`` (or ``simulated``, to re-run after a
    recalibration). The state is ``simulating`` while the run goes; a run that is done moves it
    to ``simulated``, a failed run (or one that could not start) back to ``draft`` with the
    error stored in ``proposals.error``. Returns the proposal (detached, refreshed)."""
    if isinstance(days, bool) or not isinstance(days, (int, float)) or not 0 < days <= 366:
        raise ProposalInvalid(f"days: expected a horizon within (0, 366] days, found {days!r}")
    with Session(engine, expire_on_commit=False) as s, s.begin():
        p = get_proposal(s, proposal_id, lock=True)
        principal.require("agronomist", p.facility_id, action=f"simulate proposal {p.id}")
        _state(p, ("draft", "simulated"), "simulate")
        p.state, p.error, p.updated_at = "simulating", None, _now()
        _audit(s, principal.name, "proposal.simulating", p, days=days, seed=seed, calibration=calibration)
        facility_id, proposed = p.facility_id, dict(p.proposed)
    error: str | None = None
    try:
        from .whatif import launch_whatif  # noqa: PLC0415 - heavy (the twin); built in parallel

        launch_whatif(engine, facility_id, proposed, proposal_id=proposal_id, days=days, seed=seed,
                      start_ns=start_ns, created_by=principal.name, calibration=calibration)
    except Exception as exc:  # noqa: BLE001 - any failure to run returns the proposal to draft, with why
        log.exception("what-if of proposal %s failed", proposal_id)
        error = f"what-if could not run: {type(exc).__name__}: {exc}"
    with Session(engine, expire_on_commit=False) as s, s.begin():
        p = get_proposal(s, proposal_id, lock=True)
        if error is not None and p.state == "simulating":
            p.state, p.error, p.updated_at = "draft", error, _now()
            _audit(s, principal.name, "proposal.simulation_failed", p, error=error)
        else:
            sync_simulation(s, p)
    return p


# ------------------------------------------------------------------------------- decide


def approval_check(session: Session, principal: Principal, p: Proposal, reason: str) -> dict:
    """Check every approval rule (module docstring) and return the evidence they were checked on;
    the first failing rule raises."""
    action = f"approve proposal {p.id}"
    principal.require("approver", p.facility_id, action=action)
    if principal.name == p.proposer:
        raise _refuse("no self-approval", action, f"{principal.name!r} proposed it; another approver must decide")
    _require_reason(action, reason)
    _state(p, ("simulated",), "approve")
    cycles = complete_cycles(session, p.facility_id)
    if cycles < L4_MIN_CYCLES:
        raise _refuse("L4 eligibility", action, f"facility {p.facility_id!r} has {cycles} completed growth cycle(s) "
                      f"with documented outcomes; L4 needs at least {L4_MIN_CYCLES}")
    run = latest_whatif(session, p.id)
    if run is None:
        raise _refuse("what-if required", action, f"proposal {p.id} has no what-if run; simulate it first")
    if run.status != "done":
        raise _refuse("what-if done", action, f"the latest what-if run {run.id} is {run.status!r}, expected 'done'")
    tv = current_twin_version()
    if run.twin_version != tv:
        raise _refuse("what-if on the current twin", action, f"what-if run {run.id} ran twin {run.twin_version!r}, "
                      f"the current twin is {tv!r}; simulate again")
    cal = current_calibration(session, p.facility_id)
    cal_id = None if cal is None else cal.id
    if run.calibration_id != cal_id:
        used = "the uncalibrated twin" if run.calibration_id is None else f"calibration id {run.calibration_id}"
        now = "none" if cal is None else f"version {cal.version} (id {cal.id})"
        raise _refuse("what-if on the current calibration", action,
                      f"what-if run {run.id} used {used}; the facility's current calibration is {now}: "
                      f"the evidence is stale, simulate again")
    _check_base(session, p, action, advice="; propose again against the current version")
    return {"whatif_id": run.id, "calibration_id": cal_id, "calibration_version": None if cal is None else cal.version,
            "twin_version": tv, "complete_cycles": cycles, "base_version_id": p.base_version_id}


def _require_reason(action: str, reason: Any, what: str = "decision") -> None:
    """The ``reason required`` rule: a non-empty reason for the ``what`` (decision, rollback)."""
    if not isinstance(reason, str) or not reason.strip():
        raise _refuse("reason required", action, f"expected a non-empty reason for the {what}, found an empty one")


def _check_base(session: Session, p: Proposal, action: str, *, advice: str = "") -> None:
    """The ``base still current`` rule: the facility still runs the version ``p`` was made against."""
    cur = current_recipe(session, p.facility_id)
    if cur is None or cur.id != p.base_version_id:
        base = session.get(RecipeVersion, p.base_version_id)
        now = "none" if cur is None else f"{cur.recipe_id}@{cur.version}"
        raise _refuse("base still current", action,
                      f"the proposal changes {base.recipe_id}@{base.version}, the facility now runs {now}{advice}")


def _decide(session: Session, principal: Principal, p: Proposal, state: str, reason: str,
            **evidence: Any) -> Proposal:
    """Record the decision (``state`` approved or rejected) by ``principal`` with its reason, and
    its audit entry ``proposal.<state>`` (with the evidence it was decided on)."""
    p.state, p.decided_by, p.decision_reason, p.updated_at = state, principal.name, reason.strip(), _now()
    session.flush()
    _audit(session, principal.name, f"proposal.{state}", p, reason=reason.strip(), proposer=p.proposer, **evidence)
    return p


def approve(session: Session, principal: Principal, proposal_id: int, reason: str) -> Proposal:
    """Approve a simulated proposal when every rule holds (module docstring)."""
    p = get_proposal(session, proposal_id, lock=True)
    evidence = approval_check(session, principal, p, reason)
    return _decide(session, principal, p, "approved", reason, **evidence)


def reject(session: Session, principal: Principal, proposal_id: int, reason: str) -> Proposal:
    """Reject a draft or simulated proposal (approver on the facility, with a reason)."""
    p = get_proposal(session, proposal_id, lock=True)
    action = f"reject proposal {p.id}"
    principal.require("approver", p.facility_id, action=action)
    _require_reason(action, reason)
    _state(p, ("draft", "simulated"), "reject")
    return _decide(session, principal, p, "rejected", reason)


# ------------------------------------------------------------------------------- deploy


def _open_zenoh():
    from .anomaly.publish import session_from_settings

    zs = session_from_settings()
    if zs is None:
        raise DeployError("no Zenoh endpoint configured to reach the edge: set CANOPY_ZENOH_CONNECT "
                          "(e.g. '[\"tcp/127.0.0.1:7447\"]') or CANOPY_ZENOH_LISTEN")
    return zs


def publish_and_wait(zenoh_session: Any, facility_id: str, body: dict, *, timeout_s: float) -> dict | None:
    """Publish ``body`` on ``canopy/<facility>/recipe`` (again every :data:`DEPLOY_RESEND_S`
    until answered) and return the first ack of that facility and recipe id, or None."""
    if not isinstance(timeout_s, (int, float)) or not 0 < timeout_s <= 600:
        raise ValueError(f"timeout_s: expected within (0, 600] s, found {timeout_s!r}")
    acks: queue.Queue = queue.Queue()
    rid = body["id"]

    def on_ack(sample: Any) -> None:
        try:
            a = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            log.warning("%s: ignored an ack that is not JSON", facility_id)
            return
        if isinstance(a, dict) and a.get("facility_id") == facility_id and a.get("recipe_id") == rid \
                and isinstance(a.get("accepted"), bool):
            acks.put(a)

    sub = zenoh_session.declare_subscriber(ack_key(facility_id), on_ack)
    try:
        payload = json.dumps(body).encode()
        end = time.monotonic() + timeout_s
        while True:
            zenoh_session.put(recipe_key(facility_id), payload)
            left = end - time.monotonic()
            if left <= 0:
                return None
            try:
                return acks.get(timeout=min(DEPLOY_RESEND_S, left))
            except queue.Empty:
                if time.monotonic() >= end:
                    return None
    finally:
        sub.undeclare()


def send_to_edge(zenoh_session: Any, facility_id: str, body: dict, timeout_s: float) -> dict | None:
    """Publish a recipe to the facility's edge and wait for its ack (:func:`publish_and_wait`);
    the ack, or None when none came within ``timeout_s``. ``zenoh_session`` None: one is opened
    from the settings (:class:`DeployError` when none is configured) and closed afterwards.

    The one way a recipe reaches an edge: :func:`deploy`, :func:`rollback` and the L3 changes
    of :mod:`backend.autonomy` all send through it."""
    own = zenoh_session is None
    zs = _open_zenoh() if own else zenoh_session
    try:
        return publish_and_wait(zs, facility_id, body, timeout_s=timeout_s)
    finally:
        if own:
            zs.close()


def _send_and_record(engine: Engine, proposal_id: int, *, step: str, state: str, facility_id: str, body: dict,
                     zenoh_session: Any, timeout_s: float, ack_on: str,
                     refused: Callable[[Session, Proposal, dict], None],
                     accepted: Callable[[Session, Proposal, dict], None]) -> Proposal:
    """Send ``body`` to the facility's edge and record its answer (:func:`deploy`, :func:`rollback`).

    No ack within ``timeout_s`` → :class:`NoAck` (``ack_on``: where it was awaited, for the
    message), nothing changed. Else, in one transaction with the proposal locked and still in
    ``state``: ``refused(session, proposal, ack)`` then :class:`EdgeRefused` with the edge's
    reason (raised after the commit, so the refusal is stored), or ``accepted(session, proposal, ack)``."""
    ack = send_to_edge(zenoh_session, facility_id, body, timeout_s)
    if ack is None:
        raise NoAck(f"{step} proposal {proposal_id}: no acknowledgement from facility {facility_id!r}'s edge{ack_on} "
                    f"within {timeout_s} s; nothing was changed")
    with Session(engine, expire_on_commit=False) as s, s.begin():
        p = get_proposal(s, proposal_id, lock=True)
        _state(p, (state,), step)
        if not ack["accepted"]:
            refused(s, p, ack)
            error = EdgeRefused(f"{step} proposal {proposal_id}: facility {facility_id!r}'s edge refused recipe "
                                f"{body['id']}: {ack.get('reason')}", ack)
        else:
            error = None
            accepted(s, p, ack)
    if error is not None:
        raise error
    return p


def deploy(engine: Engine, principal: Principal, proposal_id: int, *, zenoh_session: Any = None,
           timeout_s: float = 10.0) -> Proposal:
    """Send an approved proposal's recipe to the facility's edge and record the outcome.

    Approver on the facility; state ``approved``; the facility must still run the base version.
    Accepted → a new recipe version (or the identical stored one), the facility's current
    recipe, state ``deployed``, the ack stored. Refused → :class:`EdgeRefused` with the edge's
    reason, the ack and reason stored, state still ``approved``. No ack within ``timeout_s`` →
    :class:`NoAck`, nothing changed. ``zenoh_session`` None: one is opened from the settings."""
    with Session(engine) as s:
        p = get_proposal(s, proposal_id)
        principal.require("approver", p.facility_id, action=f"deploy proposal {p.id}")
        _state(p, ("approved",), "deploy")
        _check_base(s, p, f"deploy proposal {p.id}")
        facility_id, body = p.facility_id, dict(p.proposed)

    def refused(s: Session, p: Proposal, ack: dict) -> None:
        p.ack, p.error, p.updated_at = ack, f"edge refused: {ack.get('reason')}", _now()
        _audit(s, principal.name, "proposal.deploy_refused", p, ack=ack, reason=ack.get("reason"))

    def accepted(s: Session, p: Proposal, ack: dict) -> None:
        # the edge runs this recipe now (its ack says so): record it even if another assignment
        # landed while we waited, and say so in the audit entry
        cur = current_recipe(s, facility_id)
        meanwhile = None if cur is None or cur.id == p.base_version_id else f"{cur.recipe_id}@{cur.version}"
        sv = store_version(s, body, actor=principal.name, reason=f"proposal {p.id}", proposal_id=p.id)
        record_assignment(s, facility_id, sv.version, actor=principal.name, reason=f"deployed proposal {p.id}",
                          kind="")
        p.state, p.ack, p.error, p.deployed_version_id, p.updated_at = "deployed", ack, None, sv.version.id, _now()
        _audit(s, principal.name, "proposal.deployed", p, ack=ack, recipe_version_id=sv.version.id,
               recipe=f"{sv.version.recipe_id}@{sv.version.version}", approved_by=p.decided_by,
               replaced_meanwhile=meanwhile)

    return _send_and_record(engine, proposal_id, step="deploy", state="approved", facility_id=facility_id, body=body,
                            zenoh_session=zenoh_session, timeout_s=timeout_s, ack_on=f" on {ack_key(facility_id)}",
                            refused=refused, accepted=accepted)


def rollback(engine: Engine, principal: Principal, proposal_id: int, reason: str, *, zenoh_session: Any = None,
             timeout_s: float = 10.0) -> Proposal:
    """Re-deploy a deployed proposal's base version the same way as :func:`deploy` (approver on
    the facility, with a reason; the facility must still run the deployed version)."""
    with Session(engine) as s:
        p = get_proposal(s, proposal_id)
        action = f"roll back proposal {p.id}"
        principal.require("approver", p.facility_id, action=action)
        _require_reason(action, reason, "rollback")
        _state(p, ("deployed",), "rollback")
        cur = current_recipe(s, p.facility_id)
        if cur is None or cur.id != p.deployed_version_id:
            raise IllegalTransition(f"rollback: facility {p.facility_id!r} no longer runs proposal {p.id}'s version "
                                    f"(it runs {None if cur is None else f'{cur.recipe_id}@{cur.version}'})")
        base = version_by_id(s, p.base_version_id)
        facility_id, body, base_id = p.facility_id, dict(base.body), base.id

    def refused(s: Session, p: Proposal, ack: dict) -> None:
        p.error, p.updated_at = f"edge refused the rollback: {ack.get('reason')}", _now()
        _audit(s, principal.name, "proposal.rollback_refused", p, ack=ack, reason=reason.strip())

    def accepted(s: Session, p: Proposal, ack: dict) -> None:
        base = version_by_id(s, base_id)
        record_assignment(s, facility_id, base, actor=principal.name, reason=f"rolled back proposal {p.id}: "
                          f"{reason.strip()}", kind="")
        p.state, p.error, p.updated_at = "rolled_back", None, _now()
        from .drift import clear_drift_alarms  # noqa: PLC0415

        cleared = clear_drift_alarms(s, p.id, now_ns=time.time_ns())
        _audit(s, principal.name, "proposal.rolled_back", p, ack=ack, reason=reason.strip(),
               recipe=f"{base.recipe_id}@{base.version}", recipe_version_id=base.id, drift_alarms_cleared=cleared)

    return _send_and_record(engine, proposal_id, step="rollback", state="deployed", facility_id=facility_id,
                            body=body, zenoh_session=zenoh_session, timeout_s=timeout_s, ack_on="",
                            refused=refused, accepted=accepted)


# ------------------------------------------------------------------------------- drift


def check_drift(engine: Engine, proposal_id: int, *, now_ns: int | None = None, zenoh_session: Any = None,
                publish: bool = True) -> dict:
    """Compare the live climate since deployment with the what-if's predicted band.

    Reads the facility's stored 1-minute rollups since the deployment (air temperature, RH and
    VPD points, by ``points.quantity``) and the what-if result's ``band`` (see
    :func:`predicted_band`). A KPI outside its band records the drift on the proposal
    (``proposals.drift`` with ``offers_rollback = true``), an audit entry
    ``proposal.drift_detected`` and a facility-level alarm per KPI (``source = 'drift'``,
    :func:`backend.drift.store_drift_alarms`: one per proposal and KPI, repeats folded in), all
    in one transaction; new alarms (and ones whose severity rose) are then published on the
    facility's alarm key (:func:`twin.telemetry.keyspace.alarm_key`) with ``zenoh_session``, or
    one opened from the ``CANOPY_ZENOH_*`` settings when None and ``publish`` (best effort: the
    stored alarm is the record). The result is returned either way, with ``alarms`` (the
    stored drift alarms of this check, as ``GET /api/v1/alarms`` lists them), ``raised`` (ids
    of the new ones) and ``published`` (puts made)."""
    from .alarms import get_alarm  # noqa: PLC0415
    from .drift import live_kpis, predicted_band, store_drift_alarms  # noqa: PLC0415

    with Session(engine, expire_on_commit=False) as s, s.begin():
        p = get_proposal(s, proposal_id, lock=True)
        _state(p, ("deployed",), "check drift")
        deployed_at = _deployed_at(s, p)
        run = s.execute(sa.select(WhatIfRun).where(WhatIfRun.proposal_id == p.id, WhatIfRun.status == "done")
                        .order_by(WhatIfRun.created_at.desc(), WhatIfRun.id.desc()).limit(1)).scalars().first()
        if run is None:
            raise ProposalInvalid(f"check drift: proposal {p.id} has no completed what-if run to compare with")
        band = predicted_band(run.result or {})
        kpis = live_kpis(s, p.facility_id, start_ns=deployed_at, end_ns=now_ns)
        outside = []
        for k, (lo, hi) in band.items():
            v = kpis.get(k)
            if v is not None and not lo <= v <= hi:
                outside.append({"kpi": k, "live": v, "band": [lo, hi]})
        checked_ns = time.time_ns() if now_ns is None else int(now_ns)
        result = {"checked_at": _now().isoformat(), "since_ns": deployed_at, "whatif_id": run.id, "kpis": kpis,
                  "band": {k: list(v) for k, v in band.items()}, "outside": outside,
                  "offers_rollback": bool(outside)}
        p.drift = result
        events: list[tuple[str, int]] = []
        if outside:
            events = store_drift_alarms(s, proposal_id=p.id, facility_id=p.facility_id, whatif_id=run.id,
                                        since_ns=deployed_at, checked_ns=max(checked_ns, deployed_at + 1),
                                        outside=outside)
            _audit(s, "system", "proposal.drift_detected", p, **result, alarms=[i for _e, i in events])
        from .db.models_alarms import Alarm  # noqa: PLC0415

        ids = s.execute(sa.select(Alarm.id).where(Alarm.source == "drift", Alarm.proposal_id == p.id,
                                                  Alarm.kpi.in_([o["kpi"] for o in outside]))
                        .order_by(Alarm.id)).scalars().all() if outside else []
        conn = s.connection()
        alarms = [get_alarm(conn, i) for i in ids]
        by_id = {a["id"]: a for a in alarms}
    result = {**result, "alarms": alarms, "raised": [i for e, i in events if e == "raised"],
              "published": _publish_alarms(zenoh_session, [(e, by_id[i]) for e, i in events], publish)}
    return result


def _publish_alarms(zenoh_session: Any, items: list[tuple[str, dict]], publish: bool) -> int:
    """Put drift alarms on their facility's alarm key like anomaly alarms (best effort)."""
    from .anomaly.publish import publish_alarms, session_from_settings  # noqa: PLC0415

    if not items or (zenoh_session is None and not publish):
        return 0
    own = zenoh_session is None
    try:
        zs = session_from_settings() if own else zenoh_session
    except Exception as exc:  # noqa: BLE001 - the stored alarm is the record; the put is a notification
        log.warning("drift alarms %s: no Zenoh session to publish them: %s", [a["id"] for _e, a in items], exc)
        return 0
    try:
        return publish_alarms(zs, items)
    finally:
        if own and zs is not None:
            zs.close()


def _deployed_at(s: Session, p: Proposal) -> int:
    e = s.execute(sa.select(audit.AuditEntry).where(audit.AuditEntry.subject == f"proposal:{p.id}",
                                                    audit.AuditEntry.kind == "proposal.deployed")
                  .order_by(audit.AuditEntry.seq.desc()).limit(1)).scalars().first()
    t = e.t if e is not None else p.updated_at
    return int(t.timestamp() * 1e9)


# ------------------------------------------------------------------------------- read


def proposal_dict(session: Session, p: Proposal, *, trail: bool = True) -> dict:
    """The proposal with its diff, latest what-if and (``trail``) its audit entries, oldest first."""
    run = latest_whatif(session, p.id)
    base = session.get(RecipeVersion, p.base_version_id)
    d = {"id": p.id, "facility_id": p.facility_id, "state": p.state, "autonomy": p.autonomy, "proposer": p.proposer,
         "base": {"recipe_id": base.recipe_id, "version": base.version, "id": base.id},
         "deployed_version_id": p.deployed_version_id, "diff": p.diff, "proposed": p.proposed,
         "created_at": p.created_at.isoformat(), "updated_at": p.updated_at.isoformat(),
         "decided_by": p.decided_by, "decision_reason": p.decision_reason, "ack": p.ack, "error": p.error,
         "drift": p.drift,
         "whatif": None if run is None else {
             "id": run.id, "status": run.status, "calibration_id": run.calibration_id,
             "twin_version": run.twin_version, "seed": run.seed, "horizon_days": run.horizon_days,
             "result": run.result, "error": run.error}}
    if trail:
        d["audit"] = [{"seq": e.seq, "t": e.t.isoformat(), "actor": e.actor, "kind": e.kind, "payload": e.payload,
                       "hash": e.hash} for e in reversed(audit.entries(session, subject=f"proposal:{p.id}", limit=1000))]
    return d


def list_proposals(session: Session, principal: Principal, *, facility_id: str | None = None,
                   state: str | None = None) -> list[Proposal]:
    q = sa.select(Proposal).order_by(Proposal.id)
    if facility_id is not None:
        q = q.where(Proposal.facility_id == facility_id)
    if state is not None:
        q = q.where(Proposal.state == state)
    return [p for p in session.execute(q).scalars() if _can_read(principal, p.facility_id)]


def _can_read(principal: Principal, facility_id: str) -> bool:
    return any(principal.has(r, facility_id) for r in ("agronomist", "approver", "fleet_manager"))


def approval_queue(session: Session, principal: Principal) -> list[dict]:
    """Simulated proposals the principal may approve (approver on their facility), with diff,
    evidence (what-if, cycles, calibration) and a confidence: the recommendation's for an
    L2-originated proposal, else the what-if result's ``confidence.score`` (``twin.whatif``). Each item says which rules would refuse it now (``blocked_by``)."""
    from .db.models_workflow import Recommendation

    out = []
    for p in session.execute(sa.select(Proposal).where(Proposal.state == "simulated")
                             .order_by(Proposal.updated_at)).scalars():
        if not principal.has("approver", p.facility_id):
            continue
        d = proposal_dict(session, p, trail=False)
        rec = session.execute(sa.select(Recommendation).where(Recommendation.proposal_id == p.id)).scalars().first()
        res = (d["whatif"] or {}).get("result") or {}
        c = res.get("confidence")
        twin_conf = c.get("score") if isinstance(c, dict) else c
        twin_conf = twin_conf if isinstance(twin_conf, (int, float)) and not isinstance(twin_conf, bool) else None
        d["confidence"] = rec.confidence if rec is not None else twin_conf
        d["evidence"] = {"complete_cycles": complete_cycles(session, p.facility_id),
                         "recommendation": None if rec is None else rec.evidence}
        try:
            approval_check(session, principal, p, "queue check")  # reads only
            d["blocked_by"] = None
        except (AccessRefused, IllegalTransition) as exc:
            d["blocked_by"] = str(exc)
        out.append(d)
    return out
