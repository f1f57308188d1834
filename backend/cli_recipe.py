"""``canopy recipe ...``: recipe versions, facility assignment, proposals and growth cycles.

Identity: ``--token`` or ``CANOPY_TOKEN`` (an API token from ``canopy user token``; its user's
roles decide what is allowed, :func:`backend.auth.token_principal`). Every refusal prints the
rule that refused it and exits with status 2; nothing is stored then.

- ``canopy recipe import [PATH]``: store every recipe of a TOML library (default
  ``datasets/facilities/recipes.toml``); unchanged recipes are not stored again
- ``canopy recipe list`` / ``show RECIPE [--version N]`` / ``diff RECIPE FROM TO``
- ``canopy recipe assign FACILITY RECIPE [--version N] --reason TEXT``
- ``canopy recipe propose FACILITY (FILE | --set stages[1].vpd_day_kpa=1.0 ...)``: a draft proposal
- ``canopy recipe cycle start FACILITY`` / ``cycle complete ID --yield G_M2 --quality Q [--notes]``
- ``canopy recipe l3 apply FACILITY PARAMETER VALUE --reason TEXT --confidence C [--zone Z] [--timeout S]``:
  an L3 setpoint change inside the guardrails, logged, then the effective recipe published to the
  facility's edge (``CANOPY_ZENOH_*``); prints the edge's answer (acked, refused with its reason,
  no answer within the timeout, not sent) and exits 1 unless acked
- ``canopy recipe l3 undo ID [--reason TEXT] [--timeout S]`` / ``l3 list FACILITY [--json]``
"""

from __future__ import annotations

import json
import os
import re
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .cli_common import fail, migrated_session

app = typer.Typer(help="Recipe versions, facility assignments, proposals and growth cycles.", no_args_is_help=True)
cycle_app = typer.Typer(help="Start and complete growth cycles (L4 needs 3 with documented outcomes).",
                        no_args_is_help=True)
app.add_typer(cycle_app, name="cycle")
l3_app = typer.Typer(help="L3 setpoint changes inside the guardrails, published to the edge; undo; list.",
                     no_args_is_help=True)
app.add_typer(l3_app, name="l3")
console = Console(soft_wrap=True)

TokenOpt = typer.Option(None, "--token", envvar="CANOPY_TOKEN", show_envvar=True,
                        help="API token (canopy user token); default $CANOPY_TOKEN")


@contextmanager
def session_and_principal(token: str | None, *, engine_too: bool = False) -> Iterator[Any]:
    """``(session, principal[, engine])`` for a CLI command; errors print and exit 2."""
    if not token:
        fail("no identity: pass --token or set CANOPY_TOKEN to an API token (canopy user token NAME --name N)")
    from .auth import token_principal

    with migrated_session() as s:
        principal = token_principal(s, token)
        s.commit()
        yield (s, principal, s.get_bind()) if engine_too else (s, principal)


def _print_json(obj: Any) -> None:
    console.print_json(json.dumps(obj, default=str))


@app.command("import")
def import_cmd(path: Path = typer.Argument(None, help="TOML library; default datasets/facilities/recipes.toml"),
               token: str = TokenOpt) -> None:
    """Store every recipe of a TOML library as a new version (unchanged ones are skipped)."""
    from . import recipes

    with session_and_principal(token) as (s, p):
        out = recipes.import_library(s, p, path) if path else recipes.import_library(s, p)
        s.commit()
        for sv in out:
            console.print(escape(sv.message))


@app.command("list")
def list_cmd(as_json: bool = typer.Option(False, "--json"), token: str = TokenOpt) -> None:
    """Recipe ids with their latest version."""
    from . import recipes

    with session_and_principal(token) as (s, _p):
        rows = recipes.list_recipes(s)
    if as_json:
        _print_json(rows)
        return
    t = Table("recipe", "crop", "latest", "versions", "updated")
    for r in rows:
        t.add_row(r["recipe_id"], r["crop"], str(r["latest_version"]), str(r["versions"]), r["updated_at"][:19])
    console.print(t)


@app.command("show")
def show_cmd(recipe_id: str, version: int = typer.Option(None, "--version", min=1), token: str = TokenOpt) -> None:
    """Print one version (default the latest) as JSON."""
    from . import recipes

    with session_and_principal(token) as (s, _p):
        _print_json(recipes.version_dict(recipes.get_version(s, recipe_id, version)))


@app.command("diff")
def diff_cmd(recipe_id: str, from_version: int = typer.Argument(..., min=1), to_version: int = typer.Argument(..., min=1),
             as_json: bool = typer.Option(False, "--json"), token: str = TokenOpt) -> None:
    """Field-by-field changes between two versions."""
    from . import recipes

    with session_and_principal(token) as (s, _p):
        d = recipes.diff(recipes.get_version(s, recipe_id, from_version), recipes.get_version(s, recipe_id, to_version))
    if as_json:
        _print_json(d)
    elif not d:
        console.print("no differences")
    else:
        for line in recipes.format_diff(d):
            console.print(escape(line))


@app.command("assign")
def assign_cmd(facility_id: str, recipe_id: str, version: int = typer.Option(None, "--version", min=1),
               reason: str = typer.Option(..., "--reason"), token: str = TokenOpt) -> None:
    """Make a version the facility's current recipe (approver; commissioning, not changes)."""
    from . import recipes

    with session_and_principal(token) as (s, p):
        recipes.assign(s, p, facility_id, recipe_id, version, reason=reason)
        s.commit()
        v = recipes.current_recipe(s, facility_id)
        console.print(f"facility {facility_id} runs {v.recipe_id}@{v.version}")


_SET = re.compile(r"^(stages\[(\d+)\]\.[a-z_][a-z0-9_]*(?:\.[a-z_][a-z0-9_]*)?)=(.+)$")


def apply_sets(body: dict, sets: list[str]) -> dict:
    """Apply ``stages[i].field=value`` (value JSON: a number, string, ...) to a copy of ``body``."""
    import copy

    out = copy.deepcopy(body)
    for item in sets:
        m = _SET.match(item)
        if m is None:
            raise typer.BadParameter(f"--set: expected 'stages[i].field=value', found {item!r}")
        path, idx, raw = m.group(1), int(m.group(2)), m.group(3)
        try:
            value = json.loads(raw)
        except ValueError:
            value = raw
        if idx >= len(out["stages"]):
            raise typer.BadParameter(f"--set {item}: stage index expected within [0, {len(out['stages']) - 1}]")
        node = out["stages"][idx]
        keys = path.split("].", 1)[1].split(".")
        for k in keys[:-1]:
            if not isinstance(node.get(k), dict):
                raise typer.BadParameter(f"--set {item}: the recipe has no field {path!r}")
            node = node[k]
        if keys[-1] not in node:
            raise typer.BadParameter(f"--set {item}: the recipe has no field {path!r}")
        node[keys[-1]] = value
    return out


def read_recipe_file(path: Path) -> dict:
    """A recipe from JSON or TOML (a recipe table, or a library with one ``[[recipes]]``)."""
    import tomllib

    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise typer.BadParameter(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except ValueError as exc:
        raise typer.BadParameter(f"{path}: not valid {'JSON' if path.suffix == '.json' else 'TOML'} ({exc})") from None
    if isinstance(data, dict) and isinstance(data.get("recipes"), list):
        if len(data["recipes"]) != 1:
            raise typer.BadParameter(f"{path}: expected one recipe, found {len(data['recipes'])}")
        data = data["recipes"][0]
    if not isinstance(data, dict):
        raise typer.BadParameter(f"{path}: expected a recipe object, found {type(data).__name__}")
    return data


@app.command("propose")
def propose_cmd(facility_id: str, file: Path = typer.Argument(None, help="proposed recipe (JSON or TOML)"),
                set_: list[str] = typer.Option([], "--set", help="change the current recipe: stages[1].vpd_day_kpa=1.0"),
                autonomy: str = typer.Option("L4", "--autonomy", help="L2, L3 or L4"),
                note: str = typer.Option("", "--note"), token: str = TokenOpt) -> None:
    """Propose a change to the facility's current recipe (a draft; then canopy approval simulate)."""
    from . import recipes, workflow

    if (file is None) == (not set_):
        raise typer.BadParameter("give either FILE or --set (not both, not neither)")
    with session_and_principal(token) as (s, p):
        if file is not None:
            body = read_recipe_file(file)
        else:
            cur = recipes.current_recipe(s, facility_id)
            if cur is None:
                raise typer.BadParameter(f"facility {facility_id!r} runs no recipe to change")
            body = apply_sets(cur.body, set_)
        prop = workflow.propose(s, p, facility_id, body, autonomy=autonomy, note=note)
        s.commit()
        console.print(f"proposal {prop.id} (draft) on {facility_id}:")
        for line in recipes.format_diff(prop.diff):
            console.print(escape(line))


@cycle_app.command("start")
def cycle_start(facility_id: str, token: str = TokenOpt) -> None:
    """Start a growth cycle on the facility's current recipe."""
    from . import recipes

    with session_and_principal(token) as (s, p):
        c = recipes.start_cycle(s, p, facility_id)
        s.commit()
        console.print(f"cycle {c.id} started on {facility_id}")


@cycle_app.command("complete")
def cycle_complete(cycle_id: int, yield_g_m2: float = typer.Option(..., "--yield", help="yield [g/m²]"),
                   quality: str = typer.Option(..., "--quality"), notes: str = typer.Option("", "--notes"),
                   token: str = TokenOpt) -> None:
    """Complete a cycle with its documented outcome."""
    from . import recipes

    with session_and_principal(token) as (s, p):
        c = recipes.complete_cycle(s, p, cycle_id, yield_g_m2=yield_g_m2, quality=quality, notes=notes)
        s.commit()
        n = recipes.complete_cycles(s, c.facility_id)
        console.print(f"cycle {c.id} completed; {c.facility_id} has {n} documented cycle(s) "
                      f"(L4 needs {recipes.L4_MIN_CYCLES})")


def _edge_line(what: str, e: dict | None) -> tuple[str, bool]:
    """One line saying what the edge answered, and whether it took the recipe."""
    if e is None or e.get("status") is None:
        return f"{what}: not published", False
    st = e["status"]
    if st == "acked":
        return f"{what}: the edge accepted {e.get('recipe_id')}", True
    if st == "refused":
        return f"{what}: the edge REFUSED {e.get('recipe_id')}: {e.get('reason')}", False
    if st == "pending":
        return f"{what}: sent, no answer recorded yet", False
    return f"{what}: {'NO ANSWER' if st == 'no_ack' else 'not sent'}: {e.get('detail')}", False


def _report_l3(d: dict, what: str, edge_field: str, as_json: bool) -> None:
    """Print an L3 action (JSON or one line with the edge's answer); exit 1 unless the edge took it."""
    line, ok = _edge_line(what, d[edge_field])
    if as_json:
        _print_json(d)
    else:
        console.print(escape(line), highlight=False)
    if not ok:
        raise typer.Exit(1)


@l3_app.command("apply")
def l3_apply_cmd(facility_id: str, parameter: str = typer.Argument(..., help="e.g. t_max_c or stages[1].t_max_c"),
                 value: float = typer.Argument(...), reason: str = typer.Option(..., "--reason"),
                 confidence: float = typer.Option(..., "--confidence", min=0, max=1),
                 zone: str = typer.Option(None, "--zone", help="a zone key (logged only: the edge takes one "
                                                               "recipe per facility)"),
                 timeout: float = typer.Option(10.0, "--timeout", min=0.1, max=120),
                 as_json: bool = typer.Option(False, "--json"), token: str = TokenOpt) -> None:
    """Change one setpoint within the L3 guardrails and publish the effective recipe to the edge."""
    from . import autonomy

    with session_and_principal(token, engine_too=True) as (_s, p, engine):
        a = autonomy.apply_and_publish(engine, p, facility_id, parameter, value, reason=reason,
                                       confidence=confidence, zone_id=zone, timeout_s=timeout)
    _report_l3(autonomy.action_dict(a), f"L3 action {a.id} {a.parameter} {a.old_value:g} -> {a.new_value:g} logged",
               "edge", as_json)


@l3_app.command("undo")
def l3_undo_cmd(action_id: int, reason: str = typer.Option("", "--reason"),
                timeout: float = typer.Option(10.0, "--timeout", min=0.1, max=120),
                as_json: bool = typer.Option(False, "--json"), token: str = TokenOpt) -> None:
    """Undo an L3 change and publish the effective recipe without it to the edge."""
    from . import autonomy

    with session_and_principal(token, engine_too=True) as (_s, p, engine):
        a = autonomy.undo_and_publish(engine, p, action_id, reason=reason, timeout_s=timeout)
    state = "undone" if a.undone_at is not None else "NOT undone (the edge still runs it)"
    _report_l3(autonomy.action_dict(a), f"L3 action {a.id} {a.parameter} {state}, back to {a.old_value:g}",
               "undo_edge", as_json)


@l3_app.command("list")
def l3_list_cmd(facility_id: str, as_json: bool = typer.Option(False, "--json"), token: str = TokenOpt) -> None:
    """The facility's L3 changes, newest first, with the edge's answer to each."""
    from . import autonomy

    with session_and_principal(token) as (s, p):
        if not any(p.has(r, facility_id) for r in ("agronomist", "approver", "fleet_manager")):
            p.require("agronomist", facility_id, action=f"read facility {facility_id!r}'s L3 actions")
        rows = [autonomy.action_dict(a) for a in autonomy.list_actions(s, facility_id)]
    if as_json:
        _print_json(rows)
        return
    t = Table("id", "t", "zone", "parameter", "old", "new", "edge", "undone", "undo edge")
    for d in rows:
        t.add_row(str(d["id"]), d["t"][:19], d["zone_id"] or "-", d["parameter"], f"{d['old_value']:g}",
                  f"{d['new_value']:g}", escape(str(d["edge"]["status"] or "-")
                                                + (f": {d['edge']['reason']}" if d["edge"].get("reason")
                                                   and d["edge"]["status"] == "refused" else "")),
                  (d["undone_at"] or "")[:19], escape(str((d["undo_edge"] or {}).get("status") or "")))
    console.print(t)


if __name__ == "__main__":
    os.environ.setdefault("COLUMNS", "160")
    app()
