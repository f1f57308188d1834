"""Anomaly alarms: the ``alarms`` table also holds what the L1 anomaly detectors found.

An alarm row is now either a rule episode (``source = 'rule'``, every row before this revision:
the column takes that default, the rows keep all their values) or an anomaly (``source =
'anomaly'``): no rule, no single point and no peak or limit, but a ``category``, the
``detector``, its ``severity``, ``score`` and ``threshold``, the zone's ``points`` it names, an
``explanation`` and ``evidence`` (JSONB). ``repeat_count`` and ``last_seen_ns`` record repeat
suppression (``backend.anomaly.store``). The CHECK ``ck_alarms_kind`` keeps each kind's columns
as they must be; a partial unique index keys anomalies by (facility, zone, category, detector,
points, start) so that storing the same detections twice writes nothing.

Downgrade deletes the anomaly alarms (a rule alarm cannot hold one) and restores the columns.

Revision ID: 0006_anomaly_alarms
Revises: 0005_sim_runs
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects.postgresql import ARRAY, JSONB

revision = "0006_anomaly_alarms"
down_revision = "0005_sim_runs"
branch_labels = None
depends_on = None

_CATEGORIES = ("sensor_drift", "equipment_degradation", "environmental", "irrigation")
_KIND = (
    "(source = 'rule' AND rule_id IS NOT NULL AND point_id IS NOT NULL AND peak IS NOT NULL "
    "AND limit_crossed IS NOT NULL AND category IS NULL AND detector IS NULL AND severity IS NULL "
    "AND score IS NULL AND threshold IS NULL AND points IS NULL AND evidence IS NULL) OR "
    "(source = 'anomaly' AND rule_id IS NULL AND peak IS NULL AND limit_crossed IS NULL "
    "AND category IS NOT NULL AND detector IS NOT NULL AND severity IS NOT NULL AND score IS NOT NULL "
    "AND threshold IS NOT NULL AND points IS NOT NULL AND cardinality(points) > 0 AND evidence IS NOT NULL "
    "AND last_seen_ns IS NOT NULL)")


def upgrade() -> None:
    op.add_column("alarms", sa.Column("source", sa.String(8), nullable=False, server_default="rule",
                                      comment="rule | anomaly"))
    op.alter_column("alarms", "rule_id", nullable=True, comment="the rule (source rule); NULL for anomalies")
    op.alter_column("alarms", "point_id", nullable=True,
                    comment="the point (source rule); NULL for anomalies, whose points are in points")
    op.alter_column("alarms", "peak", nullable=True,
                    comment="most extreme 1-minute mean of the episode [unit] (source rule)")
    op.alter_column("alarms", "limit_crossed", nullable=True, comment="low | high (source rule)")
    op.alter_column("alarms", "start_ns", comment="start of the first minute beyond the limit (or flagged) [ns]")
    op.alter_column("alarms", "end_ns",
                    comment="start of the first minute no longer beyond (or flagged) [ns]; NULL while active")
    op.add_column("alarms", sa.Column(
        "category", sa.String(32), nullable=True,
        comment="sensor_drift | equipment_degradation | environmental | irrigation (anomaly)"))
    op.add_column("alarms", sa.Column("detector", sa.String(64), nullable=True,
                                      comment="name of the detector (anomaly)"))
    op.add_column("alarms", sa.Column("severity", sa.String(16), nullable=True,
                                      comment="warning | critical (anomaly; a rule alarm has its rule's)"))
    op.add_column("alarms", sa.Column(
        "score", sa.Float, nullable=True,
        comment="highest score of the detections folded in, on the detector's scale (anomaly)"))
    op.add_column("alarms", sa.Column("threshold", sa.Float, nullable=True,
                                      comment="the detector's threshold for that score (anomaly: score > threshold)"))
    op.add_column("alarms", sa.Column("points", ARRAY(sa.String(64)), nullable=True,
                                      comment="sorted names of the zone's points the detection names (anomaly)"))
    op.add_column("alarms", sa.Column("explanation", sa.Text, nullable=True,
                                      comment="one sentence for a person (anomaly)"))
    op.add_column("alarms", sa.Column(
        "evidence", JSONB, nullable=True,
        comment="points, window, score, threshold, top points, the detector's detail (anomaly)"))
    op.add_column("alarms", sa.Column(
        "repeat_count", sa.Integer, nullable=False, server_default="0",
        comment="later detections folded into this alarm (repeat suppression)"))
    op.add_column("alarms", sa.Column(
        "last_seen_ns", sa.BigInteger, nullable=True,
        comment="end of the last flagged minute seen [ns] (anomaly; = end_ns once cleared)"))
    op.create_check_constraint(op.f("ck_alarms_source"), "alarms", "source IN ('rule', 'anomaly')")
    op.create_check_constraint(op.f("ck_alarms_kind"), "alarms", _KIND)
    op.create_check_constraint(op.f("ck_alarms_category"), "alarms",
                               "category IS NULL OR category IN (" + ", ".join(f"'{c}'" for c in _CATEGORIES) + ")")
    op.create_check_constraint(op.f("ck_alarms_severity"), "alarms",
                               "severity IS NULL OR severity IN ('warning', 'critical')")
    op.create_check_constraint(op.f("ck_alarms_repeat_count"), "alarms", "repeat_count >= 0")
    op.create_check_constraint(op.f("ck_alarms_last_seen"), "alarms",
                               "last_seen_ns IS NULL OR (last_seen_ns > start_ns AND (end_ns IS NULL OR "
                               "last_seen_ns = end_ns))")
    op.create_index("uq_alarms_anomaly_start", "alarms",
                    ["facility_id", "zone_id", "category", "detector", "points", "start_ns"], unique=True,
                    postgresql_where=sa.text("source = 'anomaly'"))


def downgrade() -> None:
    op.execute("DELETE FROM alarms WHERE source <> 'rule'")
    op.drop_index("uq_alarms_anomaly_start", table_name="alarms")
    for name in ("last_seen", "repeat_count", "severity", "category", "kind", "source"):
        op.drop_constraint(op.f(f"ck_alarms_{name}"), "alarms", type_="check")
    for col in ("last_seen_ns", "repeat_count", "evidence", "explanation", "points", "threshold", "score",
                "severity", "detector", "category", "source"):
        op.drop_column("alarms", col)
    op.alter_column("alarms", "start_ns", comment="start of the first minute beyond the limit [ns]")
    op.alter_column("alarms", "end_ns", comment="start of the first minute no longer beyond [ns]; NULL while active")
    op.alter_column("alarms", "limit_crossed", nullable=False, comment="low | high")
    op.alter_column("alarms", "peak", nullable=False, comment="most extreme 1-minute mean of the episode [unit]")
    op.alter_column("alarms", "point_id", nullable=False, comment=None)
    op.alter_column("alarms", "rule_id", nullable=False, comment=None)
