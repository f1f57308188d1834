"""Drift alarms in the alarm store, and the edge's answer to each L3 change.

**alarms.** A third kind of alarm row, ``source = 'drift'``: after a deployment the facility's
live KPIs left the band the proposal's what-if predicted (``backend.workflow.check_drift``,
``backend.drift``). Such an alarm belongs to the facility, not to a zone: the KPIs it compares
are facility aggregates (the mean air T and RH over every zone's points, the VPD σ averaged
over the zones), so there is no zone to key it by. ``zone_id`` therefore becomes nullable, and
the CHECK ``ck_alarms_kind`` allows NULL only for ``source = 'drift'`` (a rule or anomaly
alarm keeps its zone exactly as before). The alternatives were worse: an arbitrary zone of the
facility would misattribute the drift and delete the alarm with that zone (``ON DELETE
CASCADE``), and a synthetic "whole facility" zone would appear in every zone list and KPI.
A drift alarm names the deployment and KPI in two new columns, ``proposal_id`` (FK
``proposals``, cascade) and ``kpi``; a partial unique index on them (``source = 'drift'``) is
the repeat suppression: one alarm per deployed proposal and KPI. It has ``category =
'recipe_drift'``, a ``severity``, an ``explanation``, the side of the band it left in
``limit_crossed`` (low | high) and its ``evidence`` (proposal, what-if run, KPI, predicted band,
live value, window); no rule, point, detector, points, peak, score or threshold.

**autonomous_actions.** ``edge_status`` / ``edge`` record what the facility's edge answered to
the effective recipe published for an L3 change (``backend.autonomy``): ``pending`` (sent, no
answer recorded yet), ``acked``, ``refused`` (``edge.reason`` is the edge's), ``no_ack`` (no
answer within the timeout: the action stays logged) or ``not_sent`` (a zone-scoped change, which
a facility recipe cannot carry, or no Zenoh endpoint configured); ``undo_edge_status`` /
``undo_edge`` the same for its undo. NULL: a change made before this revision (never sent).

Existing rows are untouched (new columns NULL, the CHECKs admit every row they admitted).
Downgrade deletes the drift alarms (the older schema cannot hold a zone-less alarm) and drops
the new columns.

Revision ID: 0012_drift_alarms_l3_edge
Revises: 0011_whatif_runs
Create Date: 2026-12-18
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects.postgresql import JSONB

revision = "0012_drift_alarms_l3_edge"
down_revision = "0011_whatif_runs"
branch_labels = None
depends_on = None

_ANOMALY = ("sensor_drift", "equipment_degradation", "environmental", "irrigation")
_EDGE_STATUSES = "('pending', 'acked', 'refused', 'no_ack', 'not_sent')"

_KIND_0006 = (
    "(source = 'rule' AND rule_id IS NOT NULL AND point_id IS NOT NULL AND peak IS NOT NULL "
    "AND limit_crossed IS NOT NULL AND category IS NULL AND detector IS NULL AND severity IS NULL "
    "AND score IS NULL AND threshold IS NULL AND points IS NULL AND evidence IS NULL) OR "
    "(source = 'anomaly' AND rule_id IS NULL AND peak IS NULL AND limit_crossed IS NULL "
    "AND category IS NOT NULL AND detector IS NOT NULL AND severity IS NOT NULL AND score IS NOT NULL "
    "AND threshold IS NOT NULL AND points IS NOT NULL AND cardinality(points) > 0 AND evidence IS NOT NULL "
    "AND last_seen_ns IS NOT NULL)")
# the same two kinds, each now with its zone and without the drift columns, and the drift kind
_KIND = (
    "(source = 'rule' AND zone_id IS NOT NULL AND rule_id IS NOT NULL AND point_id IS NOT NULL "
    "AND peak IS NOT NULL AND limit_crossed IS NOT NULL AND category IS NULL AND detector IS NULL "
    "AND severity IS NULL AND score IS NULL AND threshold IS NULL AND points IS NULL AND evidence IS NULL "
    "AND proposal_id IS NULL AND kpi IS NULL) OR "
    "(source = 'anomaly' AND zone_id IS NOT NULL AND rule_id IS NULL AND peak IS NULL AND limit_crossed IS NULL "
    "AND category IS NOT NULL AND category <> 'recipe_drift' AND detector IS NOT NULL AND severity IS NOT NULL "
    "AND score IS NOT NULL AND threshold IS NOT NULL AND points IS NOT NULL AND cardinality(points) > 0 "
    "AND evidence IS NOT NULL AND last_seen_ns IS NOT NULL AND proposal_id IS NULL AND kpi IS NULL) OR "
    "(source = 'drift' AND zone_id IS NULL AND rule_id IS NULL AND point_id IS NULL AND peak IS NULL "
    "AND limit_crossed IS NOT NULL AND category = 'recipe_drift' AND detector IS NULL AND severity IS NOT NULL "
    "AND score IS NULL AND threshold IS NULL AND points IS NULL AND explanation IS NOT NULL "
    "AND evidence IS NOT NULL AND last_seen_ns IS NULL AND proposal_id IS NOT NULL AND kpi IS NOT NULL)")


def _categories(extra: tuple[str, ...] = ()) -> str:
    return "category IS NULL OR category IN (" + ", ".join(f"'{c}'" for c in (*_ANOMALY, *extra)) + ")"


def upgrade() -> None:
    op.alter_column("alarms", "zone_id", nullable=True,
                    comment="the zone; NULL only for a facility-level drift alarm (source drift)")
    op.alter_column("alarms", "source", comment="rule | anomaly | drift")
    op.add_column("alarms", sa.Column(
        "proposal_id", sa.BigInteger, nullable=True,
        comment="the deployed proposal whose live KPIs left the what-if band (source drift)"))
    op.add_column("alarms", sa.Column("kpi", sa.String(32), nullable=True,
                                      comment="the KPI outside its predicted band (source drift)"))
    op.create_foreign_key(op.f("fk_alarms_proposal_id_proposals"), "alarms", "proposals", ["proposal_id"], ["id"],
                          ondelete="CASCADE")
    for name in ("kind", "source", "category"):
        op.drop_constraint(op.f(f"ck_alarms_{name}"), "alarms", type_="check")
    op.create_check_constraint(op.f("ck_alarms_source"), "alarms", "source IN ('rule', 'anomaly', 'drift')")
    op.create_check_constraint(op.f("ck_alarms_kind"), "alarms", _KIND)
    op.create_check_constraint(op.f("ck_alarms_category"), "alarms", _categories(("recipe_drift",)))
    op.create_index("uq_alarms_drift", "alarms", ["proposal_id", "kpi"], unique=True,
                    postgresql_where=sa.text("source = 'drift'"))

    op.add_column("autonomous_actions", sa.Column(
        "edge_status", sa.String(16), nullable=True,
        comment="pending | acked | refused | no_ack | not_sent: the edge's answer to the change; NULL before 0012"))
    op.add_column("autonomous_actions", sa.Column(
        "edge", JSONB, nullable=True, comment="recipe id sent, the edge's ack, reason or why not sent, when"))
    op.add_column("autonomous_actions", sa.Column(
        "undo_edge_status", sa.String(16), nullable=True, comment="the edge's answer to the undo (as edge_status)"))
    op.add_column("autonomous_actions", sa.Column("undo_edge", JSONB, nullable=True,
                                                  comment="as edge, for the undo"))
    op.create_check_constraint(op.f("ck_autonomous_actions_edge_status"), "autonomous_actions",
                               f"edge_status IS NULL OR edge_status IN {_EDGE_STATUSES}")
    op.create_check_constraint(op.f("ck_autonomous_actions_undo_edge_status"), "autonomous_actions",
                               f"undo_edge_status IS NULL OR undo_edge_status IN {_EDGE_STATUSES}")


def downgrade() -> None:
    for name in ("undo_edge_status", "edge_status"):
        op.drop_constraint(op.f(f"ck_autonomous_actions_{name}"), "autonomous_actions", type_="check")
    for col in ("undo_edge", "undo_edge_status", "edge", "edge_status"):
        op.drop_column("autonomous_actions", col)

    op.execute("DELETE FROM alarms WHERE source = 'drift'")
    op.drop_index("uq_alarms_drift", table_name="alarms")
    for name in ("category", "kind", "source"):
        op.drop_constraint(op.f(f"ck_alarms_{name}"), "alarms", type_="check")
    op.create_check_constraint(op.f("ck_alarms_source"), "alarms", "source IN ('rule', 'anomaly')")
    op.create_check_constraint(op.f("ck_alarms_kind"), "alarms", _KIND_0006)
    op.create_check_constraint(op.f("ck_alarms_category"), "alarms", _categories())
    op.drop_constraint(op.f("fk_alarms_proposal_id_proposals"), "alarms", type_="foreignkey")
    op.drop_column("alarms", "kpi")
    op.drop_column("alarms", "proposal_id")
    op.alter_column("alarms", "source", comment="rule | anomaly")
    op.alter_column("alarms", "zone_id", nullable=False, comment=None)
