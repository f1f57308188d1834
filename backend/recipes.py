"""Recipe versions, the recipe each facility runs, growth cycles, and the field-by-field diff.

- A **recipe version** (``recipe_versions``) is a validated :class:`twin.spec.Recipe` body, stored
  as its canonical JSON (``model_dump(by_alias=True, mode="json")``) with the SHA-256 of that JSON
  (keys sorted). Versions of one recipe id are numbered 1, 2, ... under a transaction-scoped
  advisory lock on the id, so two writers never take the same number. A body identical to the
  latest version's is not stored again: :func:`create_version` returns the latest version and
  ``created=False``.
- A facility's **current recipe** is the version of its latest ``facility_recipes`` row.
- A **growth cycle** (``growth_cycles``) is started on the facility's current version and
  completed with a documented outcome (yield [g/m²], quality, notes). L4 autonomy needs at least
  :data:`L4_MIN_CYCLES` completed cycles with a documented outcome (:func:`complete_cycles`).

Every function that writes takes the caller's :class:`backend.principal.Principal`, checks its
role and appends an audit entry (:mod:`backend.audit`) in the same transaction; nothing commits
here: the caller commits.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from pydantic import ValidationError
from sqlalchemy.orm import Session

from twin.spec.load import DEFAULT_RECIPES, format_validation_error
from twin.spec.recipe import Recipe

from . import audit
from .db.models import Facility
from .db.models_workflow import FacilityRecipe, GrowthCycle, RecipeVersion
from .errors import BackendError, Conflict, NotFound
from .principal import Principal

__all__ = ["L4_MIN_CYCLES", "RecipeInvalid", "CycleError", "StoredVersion", "validate_recipe", "canonical_body",
           "body_sha256", "create_version", "import_library", "get_version", "version_by_id", "list_recipes",
           "versions", "assign", "current_recipe", "facility_history", "diff", "start_cycle", "complete_cycle",
           "complete_cycles", "list_cycles"]

L4_MIN_CYCLES = 3
"""Completed growth cycles with documented outcomes a facility needs before L4 proposals can be
approved (paper, Section IV: L4 after several cycles of a facility's own operating record)."""

_LOCK_PREFIX = "canopy:recipe:"


class RecipeInvalid(BackendError, ValueError):
    """A recipe body does not validate; one line per error, each naming the field path, the
    allowed range and the value found (the API answers 422)."""


class CycleError(BackendError, ValueError):
    """A growth cycle cannot be started or completed as asked (422)."""


@dataclass(frozen=True)
class StoredVersion:
    """What :func:`create_version` did: the version, and whether it is new (``created``)."""

    version: RecipeVersion
    created: bool

    @property
    def message(self) -> str:
        v = self.version
        return (f"recipe {v.recipe_id} version {v.version} stored" if self.created else
                f"recipe {v.recipe_id}: identical to the latest version {v.version}; nothing stored")


# ------------------------------------------------------------------------------- validation


def validate_recipe(body: Any, *, source: str = "recipe") -> Recipe:
    """The :class:`Recipe` of ``body`` (a dict or a Recipe), or :class:`RecipeInvalid` with one
    line per error: ``path: message; allowed range; found value``."""
    if isinstance(body, Recipe):
        return body
    if not isinstance(body, dict):
        raise RecipeInvalid(f"{source}: expected a recipe object (JSON/TOML table), found {type(body).__name__}")
    try:
        return Recipe.model_validate(body)
    except ValidationError as exc:
        raise RecipeInvalid(format_validation_error(exc, root=Recipe, source=source)) from None


def canonical_body(recipe: Recipe | dict) -> dict:
    """The stored JSON form of a recipe (aliases ``if``/``else``, plain JSON types)."""
    r = validate_recipe(recipe)
    return json.loads(r.model_dump_json(by_alias=True))


def body_sha256(body: dict) -> str:
    """SHA-256 of the canonical JSON of ``body`` (keys sorted, no spaces)."""
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


# ------------------------------------------------------------------------------- versions


def _lock(session: Session, recipe_id: str) -> None:
    session.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext(:k))"), {"k": _LOCK_PREFIX + recipe_id})


def _latest(session: Session, recipe_id: str) -> RecipeVersion | None:
    return session.execute(sa.select(RecipeVersion).where(RecipeVersion.recipe_id == recipe_id)
                           .order_by(RecipeVersion.version.desc()).limit(1)).scalars().first()


def store_version(session: Session, body: Recipe | dict, *, actor: str, reason: str = "",
                  proposal_id: int | None = None) -> StoredVersion:
    """:func:`create_version` without the role check (the workflow's deploy calls it for the
    approver it has already checked)."""
    recipe = validate_recipe(body)
    canon = canonical_body(recipe)
    sha = body_sha256(canon)
    _lock(session, recipe.id)
    latest = _latest(session, recipe.id)
    if latest is not None and latest.body_sha256 == sha:
        return StoredVersion(latest, False)
    v = RecipeVersion(recipe_id=recipe.id, version=1 if latest is None else latest.version + 1, crop=recipe.crop,
                      body=canon, body_sha256=sha, created_by=actor)
    session.add(v)
    session.flush()
    payload: dict[str, Any] = {"recipe_id": v.recipe_id, "version": v.version, "body_sha256": sha,
                               "previous_version": None if latest is None else latest.version,
                               "diff": [] if latest is None else diff(latest.body, canon), "reason": reason}
    if proposal_id is not None:
        payload["proposal_id"] = proposal_id
    audit.append(session, actor=actor, kind="recipe.version_created",
                 subject=f"recipe:{v.recipe_id}@{v.version}", payload=payload)
    return StoredVersion(v, True)


def create_version(session: Session, principal: Principal, body: Recipe | dict, *, reason: str = "") -> StoredVersion:
    """Store ``body`` as the next version of its recipe id (agronomist on any facility).

    An identical body to the latest version returns that version with ``created=False``."""
    principal.require("agronomist", None, action="create a recipe version")
    return store_version(session, body, actor=principal.name, reason=reason)


def import_library(session: Session, principal: Principal, path: str | Path = DEFAULT_RECIPES) -> list[StoredVersion]:
    """Store every recipe of a TOML library (``[[recipes]]`` tables, e.g.
    ``datasets/facilities/recipes.toml``); unchanged recipes are not stored again."""
    import tomllib

    principal.require("agronomist", None, action="import a recipe library")
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RecipeInvalid(f"{path}: cannot read the recipe library ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise RecipeInvalid(f"{path}: not valid TOML ({exc})") from None
    raw = data.get("recipes")
    if not isinstance(raw, list) or not raw:
        raise RecipeInvalid(f"{path}: expected [[recipes]] tables, found {sorted(data) or 'none'}")
    recipes = [validate_recipe(r, source=f"{path}: recipes[{i}]") for i, r in enumerate(raw)]
    seen: set[str] = set()
    for i, r in enumerate(recipes):
        if r.id in seen:
            raise RecipeInvalid(f"{path}: recipes[{i}].id: expected a unique id; found {r.id!r} again")
        seen.add(r.id)
    return [store_version(session, r, actor=principal.name, reason=f"imported from {path.name}") for r in recipes]


def get_version(session: Session, recipe_id: str, version: int | None = None) -> RecipeVersion:
    """A stored version (the latest when ``version`` is None); :class:`NotFound` names what is missing."""
    if version is None:
        v = _latest(session, recipe_id)
    else:
        v = session.execute(sa.select(RecipeVersion).where(RecipeVersion.recipe_id == recipe_id,
                                                           RecipeVersion.version == version)).scalars().first()
    if v is None:
        known = versions(session, recipe_id)
        what = (f"recipe {recipe_id!r} has versions {[k.version for k in known]}" if known
                else f"no recipe {recipe_id!r} is stored")
        raise NotFound(f"recipe {recipe_id!r} version {version if version is not None else 'latest'}: {what}")
    return v


def version_by_id(session: Session, version_id: int) -> RecipeVersion:
    v = session.get(RecipeVersion, version_id)
    if v is None:
        raise NotFound(f"recipe version id {version_id}: not stored")
    return v


def list_recipes(session: Session) -> list[dict]:
    """One row per recipe id: ``{recipe_id, crop, latest_version, versions, updated_at}``."""
    q = (sa.select(RecipeVersion.recipe_id, sa.func.max(RecipeVersion.version), sa.func.count(),
                   sa.func.max(RecipeVersion.created_at), sa.func.min(RecipeVersion.crop))
         .group_by(RecipeVersion.recipe_id).order_by(RecipeVersion.recipe_id))
    return [{"recipe_id": r[0], "latest_version": r[1], "versions": r[2], "updated_at": r[3].isoformat(),
             "crop": r[4]} for r in session.execute(q)]


def versions(session: Session, recipe_id: str) -> list[RecipeVersion]:
    return list(session.execute(sa.select(RecipeVersion).where(RecipeVersion.recipe_id == recipe_id)
                                .order_by(RecipeVersion.version)).scalars())


def version_dict(v: RecipeVersion, *, body: bool = True) -> dict:
    d = {"id": v.id, "recipe_id": v.recipe_id, "version": v.version, "crop": v.crop, "body_sha256": v.body_sha256,
         "created_by": v.created_by, "created_at": v.created_at.isoformat() if v.created_at else None}
    if body:
        d["body"] = v.body
    return d


# ------------------------------------------------------------------------------- facilities


def _facility(session: Session, facility_id: str) -> Facility:
    f = session.get(Facility, facility_id)
    if f is None:
        raise NotFound(f"facility {facility_id!r}: not in the catalogue")
    return f


def record_assignment(session: Session, facility_id: str, version: RecipeVersion, *, actor: str, reason: str,
                      kind: str = "recipe.assigned", payload: dict | None = None) -> FacilityRecipe:
    """Make ``version`` the facility's current recipe (a new ``facility_recipes`` row) and audit it."""
    row = FacilityRecipe(facility_id=facility_id, recipe_version_id=version.id, assigned_by=actor, reason=reason)
    session.add(row)
    session.flush()
    if kind:
        audit.append(session, actor=actor, kind=kind, subject=f"facility:{facility_id}",
                     payload={"recipe_id": version.recipe_id, "version": version.version,
                              "recipe_version_id": version.id, "reason": reason, **(payload or {})})
    return row


def assign(session: Session, principal: Principal, facility_id: str, recipe_id: str, version: int | None = None,
           *, reason: str) -> FacilityRecipe:
    """Set the facility's recipe directly (approver on the facility; a commissioning step:
    changes to a running recipe go through :mod:`backend.workflow`). ``reason`` is required."""
    principal.require("approver", facility_id, action=f"assign a recipe to facility {facility_id!r}")
    _facility(session, facility_id)
    if not isinstance(reason, str) or not reason.strip():
        raise RecipeInvalid("reason: expected a non-empty reason for the assignment, found an empty one")
    v = get_version(session, recipe_id, version)
    return record_assignment(session, facility_id, v, actor=principal.name, reason=reason.strip())


def current_assignment(session: Session, facility_id: str) -> FacilityRecipe | None:
    return session.execute(sa.select(FacilityRecipe).where(FacilityRecipe.facility_id == facility_id)
                           .order_by(FacilityRecipe.id.desc()).limit(1)).scalars().first()


def current_recipe(session: Session, facility_id: str) -> RecipeVersion | None:
    """The version the facility runs now (its latest ``facility_recipes`` row), or None."""
    a = current_assignment(session, facility_id)
    return None if a is None else session.get(RecipeVersion, a.recipe_version_id)


def facility_history(session: Session, facility_id: str) -> list[dict]:
    rows = session.execute(sa.select(FacilityRecipe, RecipeVersion)
                           .join(RecipeVersion, RecipeVersion.id == FacilityRecipe.recipe_version_id)
                           .where(FacilityRecipe.facility_id == facility_id).order_by(FacilityRecipe.id)).all()
    return [{"assigned_at": a.assigned_at.isoformat(), "assigned_by": a.assigned_by, "reason": a.reason,
             "recipe_id": v.recipe_id, "version": v.version, "recipe_version_id": v.id} for a, v in rows]


# ------------------------------------------------------------------------------- diff


def _walk_diff(old: Any, new: Any, path: str, out: list[dict]) -> None:
    if isinstance(old, dict) and isinstance(new, dict):
        for k in sorted(set(old) | set(new), key=str):
            p = f"{path}.{k}" if path else str(k)
            if k not in old:
                if new[k] is not None:
                    out.append({"path": p, "old": None, "new": new[k], "change": "added"})
            elif k not in new:
                if old[k] is not None:
                    out.append({"path": p, "old": old[k], "new": None, "change": "removed"})
            else:
                _walk_diff(old[k], new[k], p, out)
        return
    if isinstance(old, list) and isinstance(new, list) and path.rsplit(".", 1)[-1] == "stages":
        for i in range(max(len(old), len(new))):
            p = f"{path}[{i}]"
            if i >= len(old):
                out.append({"path": p, "old": None, "new": new[i], "change": "stage_added"})
            elif i >= len(new):
                out.append({"path": p, "old": old[i], "new": None, "change": "stage_removed"})
            else:
                _walk_diff(old[i], new[i], p, out)
        return
    if isinstance(old, list) and isinstance(new, list) and path.rsplit(".", 1)[-1] == "rules":
        _rules_diff(old, new, path, out)
        return
    if _differs(old, new):
        out.append({"path": path, "old": old, "new": new, "change": "changed"})


def _differs(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) \
            and not isinstance(b, bool):
        return not math.isclose(float(a), float(b), rel_tol=0.0, abs_tol=1e-12)
    return a != b


def _rules_diff(old: list, new: list, path: str, out: list[dict]) -> None:
    """Rules are matched by their condition (``if``): same condition = the same rule changed."""
    def key(r: Any) -> Any:
        return r.get("if") if isinstance(r, dict) else json.dumps(r, sort_keys=True)

    old_by = {key(r): i for i, r in enumerate(old)}
    matched: set[int] = set()
    for j, r in enumerate(new):
        i = old_by.get(key(r))
        if i is None or i in matched:
            out.append({"path": f"{path}[{j}]", "old": None, "new": r, "change": "rule_added"})
            continue
        matched.add(i)
        _walk_diff(old[i], r, f"{path}[{j}]", out)
    for i, r in enumerate(old):
        if i not in matched:
            out.append({"path": f"{path}[{i}]", "old": r, "new": None, "change": "rule_removed"})


def diff(a: Recipe | dict | RecipeVersion, b: Recipe | dict | RecipeVersion) -> list[dict]:
    """Field-by-field changes from ``a`` to ``b``: ``[{path, old, new, change}]``.

    ``path`` is like ``stages[1].vpd_day_kpa`` or ``stages[0].irrigation.volume_l_m2``; stages
    are compared by position (``change`` ``stage_added`` / ``stage_removed`` for the whole
    stage), rules by their condition (``rules[2]`` ``rule_added`` / ``rule_removed``, or the
    changed actions ``rules[0].then.light_scale``); other changes are ``changed`` (or
    ``added`` / ``removed`` for an optional key)."""
    def body(x: Any) -> dict:
        if isinstance(x, RecipeVersion):
            return x.body
        if isinstance(x, Recipe):
            return canonical_body(x)
        if isinstance(x, dict):
            return x
        raise TypeError(f"diff: expected a recipe (dict, Recipe or RecipeVersion), found {type(x).__name__}")

    out: list[dict] = []
    _walk_diff(body(a), body(b), "", out)
    return out


def format_diff(changes: list[dict]) -> list[str]:
    """One line per change, for the CLI: ``stages[1].vpd_day_kpa: 0.9 -> 1.0``."""
    lines = []
    for c in changes:
        if c["change"] in ("stage_added", "rule_added"):
            lines.append(f"+ {c['path']}: {json.dumps(c['new'], sort_keys=True)}")
        elif c["change"] in ("stage_removed", "rule_removed"):
            lines.append(f"- {c['path']}: {json.dumps(c['old'], sort_keys=True)}")
        else:
            lines.append(f"  {c['path']}: {json.dumps(c['old'])} -> {json.dumps(c['new'])}")
    return lines


# ------------------------------------------------------------------------------- cycles


def start_cycle(session: Session, principal: Principal, facility_id: str, *, started_ns: int | None = None) -> GrowthCycle:
    """Start a growth cycle on the facility's current recipe (agronomist on the facility)."""
    principal.require("agronomist", facility_id, action=f"start a growth cycle on facility {facility_id!r}")
    _facility(session, facility_id)
    t = time.time_ns() if started_ns is None else started_ns
    if not isinstance(t, int) or isinstance(t, bool) or t <= 0:
        raise CycleError(f"started_ns: expected a positive integer [ns since the Unix epoch], found {started_ns!r}")
    running = session.execute(sa.select(GrowthCycle).where(GrowthCycle.facility_id == facility_id,
                                                           GrowthCycle.ended_ns.is_(None))).scalars().first()
    if running is not None:
        raise Conflict(f"facility {facility_id!r}: cycle {running.id} is still running; complete it first")
    cur = current_recipe(session, facility_id)
    c = GrowthCycle(facility_id=facility_id, recipe_version_id=None if cur is None else cur.id, started_ns=t)
    session.add(c)
    session.flush()
    audit.append(session, actor=principal.name, kind="cycle.started", subject=f"cycle:{c.id}",
                 payload={"facility_id": facility_id, "started_ns": t,
                          "recipe": None if cur is None else f"{cur.recipe_id}@{cur.version}"})
    return c


def _check_outcome(yield_g_m2: Any, quality: Any, notes: Any) -> dict:
    if isinstance(yield_g_m2, bool) or not isinstance(yield_g_m2, (int, float)) or not math.isfinite(yield_g_m2) \
            or not 0 <= yield_g_m2 <= 100_000:
        raise CycleError(f"yield_g_m2: expected a number within [0, 100000] g/m², found {yield_g_m2!r}")
    if not isinstance(quality, str) or not quality.strip() or len(quality) > 200:
        raise CycleError(f"quality: expected a grade or description of 1 to 200 characters, found {quality!r}")
    if not isinstance(notes, str) or len(notes) > 10_000:
        raise CycleError(f"notes: expected text of at most 10000 characters, found {type(notes).__name__}")
    return {"yield_g_m2": float(yield_g_m2), "quality": quality.strip(), "notes": notes}


def complete_cycle(session: Session, principal: Principal, cycle_id: int, *, yield_g_m2: float, quality: str,
                   notes: str = "", ended_ns: int | None = None) -> GrowthCycle:
    """Complete a running cycle with its documented outcome (agronomist on its facility)."""
    c = session.get(GrowthCycle, cycle_id, with_for_update=True)
    if c is None:
        raise NotFound(f"growth cycle {cycle_id}: not stored")
    principal.require("agronomist", c.facility_id, action=f"complete growth cycle {cycle_id}")
    if c.ended_ns is not None:
        raise Conflict(f"growth cycle {cycle_id} is already completed")
    outcome = _check_outcome(yield_g_m2, quality, notes)
    t = time.time_ns() if ended_ns is None else ended_ns
    if not isinstance(t, int) or isinstance(t, bool) or t <= c.started_ns:
        raise CycleError(f"ended_ns: expected an integer after the cycle's start {c.started_ns} ns, found {ended_ns!r}")
    c.ended_ns, c.outcome = t, outcome
    session.flush()
    audit.append(session, actor=principal.name, kind="cycle.completed", subject=f"cycle:{c.id}",
                 payload={"facility_id": c.facility_id, "started_ns": c.started_ns, "ended_ns": t, **outcome})
    return c


def complete_cycles(session: Session, facility_id: str) -> int:
    """Completed cycles of the facility with a documented (non-empty) outcome."""
    return int(session.execute(sa.select(sa.func.count()).select_from(GrowthCycle).where(
        GrowthCycle.facility_id == facility_id, GrowthCycle.ended_ns.is_not(None),
        GrowthCycle.outcome != sa.cast({}, GrowthCycle.outcome.type))).scalar_one())


def list_cycles(session: Session, facility_id: str) -> list[dict]:
    rows = session.execute(sa.select(GrowthCycle).where(GrowthCycle.facility_id == facility_id)
                           .order_by(GrowthCycle.started_ns)).scalars()
    return [{"id": c.id, "facility_id": c.facility_id, "recipe_version_id": c.recipe_version_id,
             "started_ns": c.started_ns, "ended_ns": c.ended_ns, "outcome": c.outcome} for c in rows]
