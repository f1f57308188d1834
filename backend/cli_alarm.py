"""``canopy alarm ...``: threshold alarm rules, anomaly detection, the alarms both found, acknowledgement.

Alarms are evaluated on the 1-minute rollups after each ingest; ``canopy alarm evaluate``
evaluates stored telemetry again (e.g. history ingested before a rule existed). ``canopy alarm
detect`` runs the L1 anomaly detectors on a facility's stored minutes and stores what they find
as anomaly alarms (``backend.anomaly``). ``canopy alarm list`` lists every kind, with the
facility-level drift alarms of ``canopy approval drift`` (and the rollback each offers). Errors a user
can cause (invalid rule, unknown id, bad window) print one red line and exit with status 2.
"""

from __future__ import annotations

import json
from datetime import datetime, timezone

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .cli_common import iso_time, migrated_engine

app = typer.Typer(help="Alarms: threshold rules, anomaly detection, the alarms they found, acknowledgement.",
                  no_args_is_help=True)
console = Console(soft_wrap=True)


def _ns(text: str | None, name: str) -> int | None:
    if text is None:
        return None
    dt = iso_time(text, name, example="2026-05-28T20:00:00Z")
    delta = dt - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * 10**9 + delta.microseconds * 1000


def _num(v: float | None) -> str:
    return "" if v is None else f"{v:g}"


@app.command("rule-add")
def rule_add(
    name: str = typer.Argument(..., help="unique rule name"),
    quantity: str = typer.Option(..., help="points.quantity to watch, e.g. air_t, air_rh, air_temperature"),
    unit: str = typer.Option(..., help="unit of the limits; must equal the points' unit, e.g. degC"),
    low: float = typer.Option(None, help="alarm when the 1-minute mean is below this [unit]"),
    high: float = typer.Option(None, help="alarm when the 1-minute mean is above this [unit]"),
    delay: int = typer.Option(600, help="seconds the condition must hold before an alarm starts"),
    severity: str = typer.Option("warning", help="warning | critical"),
    facility: str = typer.Option(None, help="only this facility (default: every facility)"),
    zone: str = typer.Option(None, help="only zones with this key (default: every zone)"),
    point: str = typer.Option(None, help="only points with this name (default: every point of the quantity)"),
    disabled: bool = typer.Option(False, "--disabled", help="store the rule without evaluating it"),
) -> None:
    """Add a threshold rule (checked against the catalogue: facility, unit of the selected points)."""
    from . import alarms as al

    spec = al.RuleSpec(name=name, quantity=quantity, unit=unit, low=low, high=high, delay_s=delay,
                       severity=severity, facility_id=facility, zone_key=zone, point_name=point, enabled=not disabled)
    with migrated_engine() as engine, engine.begin() as conn:
        r = al.create_rule(conn, spec)
    console.print(f"rule {r['id']} [bold]{escape(r['name'])}[/bold]: {escape(r['quantity'])} outside "
                  f"[{_num(r['low']) or '-inf'}, {_num(r['high']) or '+inf'}] {r['unit']} for {r['delay_s']} s "
                  f"({r['severity']}); selects {r['matched_points']} registered points")


@app.command("rule-list")
def rule_list(as_json: bool = typer.Option(False, "--json", help="print a JSON list")) -> None:
    """List alarm rules."""
    from . import alarms as al

    with migrated_engine() as engine, engine.connect() as conn:
        rules = al.list_rules(conn)
    if as_json:
        print(json.dumps(rules, default=str))
        return
    table = Table("id", "name", "facility", "zone", "quantity", "point", "low", "high", "unit", "delay s",
                  "severity", "enabled")
    for r in rules:
        table.add_row(str(r["id"]), r["name"], r["facility_id"] or "*", r["zone_key"] or "*", r["quantity"],
                      r["point_name"] or "*", _num(r["low"]), _num(r["high"]), r["unit"], str(r["delay_s"]),
                      r["severity"], "yes" if r["enabled"] else "no")
    console.print(table)


@app.command("rule-delete")
def rule_delete(rule_id: int = typer.Argument(..., help="rule id (see rule-list)")) -> None:
    """Delete a rule and the alarms it found."""
    from . import alarms as al

    with migrated_engine() as engine, engine.begin() as conn:
        al.delete_rule(conn, rule_id)
    console.print(f"rule {rule_id} deleted")


@app.command("list")
def list_(
    facility: str = typer.Option(None, help="facility id"),
    zone: int = typer.Option(None, help="zone id"),
    state: str = typer.Option(None, help="active | cleared"),
    source: str = typer.Option(None, help="rule | anomaly | drift"),
    category: str = typer.Option(None, help="anomaly category: sensor_drift | equipment_degradation | "
                                            "environmental | irrigation; recipe_drift for drift alarms"),
    start: str = typer.Option(None, help="alarms going on at or after this ISO 8601 time"),
    end: str = typer.Option(None, help="alarms starting before this ISO 8601 time"),
    limit: int = typer.Option(1000, min=1, max=10_000, help="at most this many"),
    as_json: bool = typer.Option(False, "--json", help="print a JSON list"),
) -> None:
    """List alarms, newest first."""
    from . import alarms as al

    if state not in (None, "active", "cleared"):
        raise typer.BadParameter(f"expected 'active' or 'cleared', found {state!r}", param_hint="--state")
    s_ns, e_ns = _ns(start, "--start"), _ns(end, "--end")
    with migrated_engine() as engine, engine.connect() as conn:
        rows = al.list_alarms(conn, facility_id=facility, zone_id=zone, state=state, start_ns=s_ns, end_ns=e_ns,
                              limit=limit, source=source, category=category)
    if as_json:
        print(json.dumps(rows, default=str))
        return
    colour = {"critical": "red", "warning": "yellow"}
    for a in rows:
        ack = f", acknowledged by {a['ack_by']}" if a["ack_by"] else ""
        sev = f"[{colour.get(a['severity'], 'white')}]{a['severity']}[/]"
        if a["source"] == "anomaly":
            _print_anomaly(a, sev, ack)
            continue
        if a["source"] == "drift":
            _print_drift(a, sev, ack)
            continue
        console.print(f"{a['id']} {sev} {escape(repr(a['rule_name']))} {escape(a['point'])}: "
                      f"{a['limit_crossed']} {_num(a['limit_value'])} {a['unit']}, peak "
                      f"{a['peak']:.4g} {a['unit']}, {a['start']} .. {a['end'] or 'now'} ({a['state']}{ack})",
                      highlight=False)
    console.print(f"{len(rows)} alarms")


def _print_anomaly(a: dict, sev: str, ack: str) -> None:
    repeats = f", {a['repeat_count']} repeats" if a["repeat_count"] else ""
    console.print(f"{a['id']} {sev} anomaly {a['category']} ({escape(a['detector'])}) "
                  f"{escape(a['facility_id'])}/{escape(a['zone_key'])} {escape('[' + ', '.join(a['points']) + ']')}: "
                  f"score {a['score']:.4g} > {a['threshold']:.4g}, {a['start']} .. {a['end'] or 'now'} "
                  f"({a['state']}{repeats}{ack}): {escape(a['explanation'] or '')}", highlight=False)


def _print_drift(a: dict, sev: str, ack: str) -> None:
    ev = a["evidence"] or {}
    lo, hi = ev.get("predicted_band") or (float("nan"), float("nan"))
    repeats = f", {a['repeat_count']} repeats" if a["repeat_count"] else ""
    offer = f"; roll back: {a['rollback']['cli']}" if a.get("rollback") else ""
    console.print(f"{a['id']} {sev} drift {escape(a['facility_id'])} (facility) proposal {a['proposal_id']} "
                  f"({a['proposal_state']}): {a['kpi']} {ev.get('live', float('nan')):.4g} {ev.get('unit', '')} "
                  f"outside [{lo:.4g}, {hi:.4g}], {a['start']} .. {a['end'] or 'now'} ({a['state']}{repeats}{ack})"
                  f"{escape(offer)}", highlight=False)


@app.command()
def detect(
    facility: str = typer.Option(..., help="facility id"),
    from_: str = typer.Option(None, "--from", help="window start, ISO 8601 (default: --to minus 24 h)"),
    to: str = typer.Option(None, "--to", help="window end, ISO 8601, exclusive (default: end of stored coverage)"),
    model: str = typer.Option(None, help="the fleet autoencoder: a registry version, \"latest\" (the default when one is registered) or a model file"),
    suppress: int = typer.Option(3600, min=0, max=7 * 86_400,
                                 help="repeat-suppression window in seconds: a detection this close to an alarm of the "
                                      "same zone, category, detector and points extends it"),
    as_json: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """Run the L1 anomaly detectors on a facility's stored 1-minute rollups and store what they find.

    New and extended alarms are published on canopy/<facility>/alarm when CANOPY_ZENOH_LISTEN or
    CANOPY_ZENOH_CONNECT names an endpoint. Storing the same findings again writes nothing.
    """
    import sqlalchemy as sa

    from .anomaly import publish, service
    from .db.models import Facility
    from .errors import NotFound

    s_ns, e_ns = _ns(from_, "--from"), _ns(to, "--to")
    with migrated_engine() as engine:
        with engine.connect() as conn:
            if conn.execute(sa.select(Facility.id).where(Facility.id == facility)).scalar() is None:
                raise NotFound(f"--facility: unknown facility {facility!r}")
            s_ns, e_ns = service.resolve_window(conn, facility, s_ns, e_ns)
        session = publish.session_from_settings()
        try:
            res = service.detect_and_store(engine, facility, s_ns, e_ns, model=model, session=session,
                                           suppress_s=suppress)
        finally:
            if session is not None:
                session.close()
    if as_json:
        print(json.dumps(res, default=str))
        return
    console.print(f"detected {res['start']} .. {res['end']} on {res['zones']} zones ({res['minutes_with_data']} "
                  f"zone-minutes with data): {res['detections']} detections, {len(res['inserted'])} new alarms, "
                  f"{len(res['extended'])} extended, {res['unchanged']} already known; {res['published']} published",
                  highlight=False)
    colour = {"critical": "red", "warning": "yellow"}
    for a in res["alarms"]:
        _print_anomaly(a, f"[{colour.get(a['severity'], 'white')}]{a['severity']}[/]",
                       f", acknowledged by {a['ack_by']}" if a["ack_by"] else "")


@app.command()
def ack(
    alarm_id: int = typer.Argument(..., help="alarm id (see list)"),
    by: str = typer.Option(..., help="who acknowledges"),
) -> None:
    """Acknowledge an alarm."""
    from . import alarms as al

    with migrated_engine() as engine, engine.begin() as conn:
        a = al.acknowledge(conn, alarm_id, by=by)
    what = (f"{a['rule_name']}, {a['point']}" if a["source"] == "rule"
            else f"anomaly {a['category']}, {a['facility_id']}/{a['zone_key']}")
    console.print(escape(f"alarm {a['id']} ({what}) acknowledged by {a['ack_by']}"))


@app.command()
def evaluate(
    facility: str = typer.Option(None, help="only zones of this facility (default: every zone)"),
    rule: list[str] = typer.Option(None, help="only this rule (name); repeatable"),
    start: str = typer.Option(None, help="window start, ISO 8601 (default: first covered sample)"),
    end: str = typer.Option(None, help="window end, ISO 8601 (default: last covered sample)"),
) -> None:
    """Evaluate the enabled rules on stored 1-minute rollups (idempotent: a repeat writes nothing)."""
    import sqlalchemy as sa

    from . import alarms as al
    from .db.models import Facility, Zone
    from .db.models_alarms import AlarmRule
    from .db.models_ingest import ZoneCoverage
    from .errors import NotFound

    s_ns, e_ns = _ns(start, "--start"), _ns(end, "--end")
    with migrated_engine() as engine, engine.begin() as conn:
        zones = None
        if facility is not None:
            if conn.execute(sa.select(Facility.id).where(Facility.id == facility)).scalar() is None:
                raise NotFound(f"unknown facility {facility!r}")
            zones = conn.execute(sa.select(Zone.id).where(Zone.facility_id == facility)).scalars().all()
        rule_ids = None
        if rule:
            found = dict(conn.execute(sa.select(AlarmRule.name, AlarmRule.id).where(AlarmRule.name.in_(rule))).all())
            missing = [r for r in rule if r not in found]
            if missing:
                raise NotFound(f"--rule: expected names of stored rules, found unknown {', '.join(map(repr, missing))}")
            rule_ids = list(found.values())
        q = sa.select(sa.func.min(ZoneCoverage.start_ns), sa.func.max(ZoneCoverage.end_ns))
        if zones is not None:
            q = q.where(ZoneCoverage.zone_id.in_(zones))
        lo, hi = conn.execute(q).one()
        s_ns = lo if s_ns is None else s_ns
        e_ns = hi if e_ns is None else e_ns
        if s_ns is None or e_ns is None or e_ns < s_ns:
            console.print("nothing to evaluate: no covered telemetry in the window")
            return
        n = al.evaluate_range(conn, zone_ids=zones, start_ns=s_ns, end_ns=e_ns, rule_ids=rule_ids)
        active = conn.execute(sa.select(sa.func.count()).select_from(al.Alarm)
                              .where(al.Alarm.state == "active")).scalar()
    console.print(f"evaluated {al.iso_utc(s_ns)} .. {al.iso_utc(e_ns)}: {n} alarm rows written; {active} alarms active")
