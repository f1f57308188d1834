"""Tables of alarms (migrations ``0004_alarms``, ``0006_anomaly_alarms``, ``0012_drift_alarms_l3_edge``):
threshold rules, the episodes they found, the anomalies the L1 detectors found, and the drifts of
a deployed recipe's live KPIs from its what-if band.

A rule selects points by ``quantity`` (and optionally facility, zone key and point name) and
names a ``low`` and/or ``high`` limit in the points' ``unit``. :func:`backend.alarms.evaluate_alarms`
turns runs of 1-minute means beyond a limit that last at least ``delay_s`` into ``alarms`` rows
with ``source = 'rule'``. :func:`backend.anomaly.store.store_detections` turns the detections of
:mod:`fleet.anomaly` into ``alarms`` rows with ``source = 'anomaly'`` (no rule, no single point:
a category, a detector, the zone's points it names, a score against a threshold, evidence).
:func:`backend.drift.store_drift_alarms` stores ``source = 'drift'`` rows: facility-level (no
zone: the KPIs are facility aggregates), keyed by the deployed ``proposal_id`` and the ``kpi``.
The CHECK ``kind`` keeps the three apart: a rule alarm has exactly the columns it had before
``0006`` (and NULL anomaly and drift columns), an anomaly alarm has no rule, peak or limit, and
only a drift alarm may have no zone.
"""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from sqlalchemy.dialects.postgresql import ARRAY, JSONB

from .models import Base

SEVERITIES = ("warning", "critical")
LIMITS = ("low", "high")
ALARM_STATES = ("active", "cleared")
ALARM_SOURCES = ("rule", "anomaly", "drift")
ANOMALY_CATEGORIES = ("sensor_drift", "equipment_degradation", "environmental", "irrigation")
"""The categories of :data:`fleet.anomaly.types.CATEGORIES` (a test checks they agree)."""
DRIFT_CATEGORY = "recipe_drift"
"""The category of every drift alarm (``source = 'drift'``)."""

_KIND_CHECK = (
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
"""An alarm is a rule episode, an anomaly or a drift, each with its own columns (``ck_alarms_kind``)."""


class AlarmRule(Base):
    """A threshold rule: which points, which limits, how long before an alarm starts."""

    __tablename__ = "alarm_rules"

    id: Mapped[int] = mapped_column(sa.Integer, primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(128), unique=True)
    facility_id: Mapped[str | None] = mapped_column(
        sa.ForeignKey("facilities.id", ondelete="CASCADE"), index=True, comment="NULL: every facility")
    zone_key: Mapped[str | None] = mapped_column(sa.String(64), comment="NULL: every zone (zones.key)")
    quantity: Mapped[str] = mapped_column(sa.String(64), comment="points.quantity, e.g. air_t or air_temperature")
    point_name: Mapped[str | None] = mapped_column(sa.String(64), comment="NULL: every point of the quantity")
    low: Mapped[float | None] = mapped_column(sa.Float, comment="alarm when the 1-minute mean is below [unit]")
    high: Mapped[float | None] = mapped_column(sa.Float, comment="alarm when the 1-minute mean is above [unit]")
    unit: Mapped[str] = mapped_column(sa.String(32), comment="unit of the limits; must equal points.unit")
    delay_s: Mapped[int] = mapped_column(sa.Integer, comment="the condition must hold this long [s]")
    severity: Mapped[str] = mapped_column(sa.String(16), comment="warning | critical")
    enabled: Mapped[bool] = mapped_column(sa.Boolean, server_default=sa.true())
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())

    __table_args__ = (
        sa.CheckConstraint("low IS NOT NULL OR high IS NOT NULL", name="limits"),
        sa.CheckConstraint("low IS NULL OR high IS NULL OR low < high", name="order"),
        sa.CheckConstraint("delay_s >= 0", name="delay"),
        sa.CheckConstraint("severity IN ('warning', 'critical')", name="severity"),
    )


class Alarm(Base):
    """One alarm: an episode of one rule on one point (``source = 'rule'``), from the first minute
    beyond the limit to the first back, or an anomaly a detector found in a zone
    (``source = 'anomaly'``), from its first flagged minute to the first no longer flagged."""

    __tablename__ = "alarms"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    source: Mapped[str] = mapped_column(sa.String(8), server_default="rule", comment="rule | anomaly | drift")
    rule_id: Mapped[int | None] = mapped_column(sa.ForeignKey("alarm_rules.id", ondelete="CASCADE"),
                                                comment="the rule (source rule); NULL for anomalies")
    point_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("points.id", ondelete="CASCADE"),
        comment="the point (source rule); NULL for anomalies, whose points are in points")
    facility_id: Mapped[str] = mapped_column(sa.ForeignKey("facilities.id", ondelete="CASCADE"))
    zone_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("zones.id", ondelete="CASCADE"),
        comment="the zone; NULL only for a facility-level drift alarm (source drift)")
    start_ns: Mapped[int] = mapped_column(
        sa.BigInteger, comment="start of the first minute beyond the limit (or flagged) [ns]")
    end_ns: Mapped[int | None] = mapped_column(
        sa.BigInteger, comment="start of the first minute no longer beyond (or flagged) [ns]; NULL while active")
    peak: Mapped[float | None] = mapped_column(
        sa.Float, comment="most extreme 1-minute mean of the episode [unit] (source rule)")
    limit_crossed: Mapped[str | None] = mapped_column(sa.String(4), comment="low | high (source rule)")
    state: Mapped[str] = mapped_column(sa.String(8), comment="active | cleared")
    acknowledged_at: Mapped[datetime | None] = mapped_column(sa.DateTime(timezone=True))
    ack_by: Mapped[str | None] = mapped_column(sa.String(128))
    category: Mapped[str | None] = mapped_column(
        sa.String(32), comment="sensor_drift | equipment_degradation | environmental | irrigation (anomaly)")
    detector: Mapped[str | None] = mapped_column(sa.String(64), comment="name of the detector (anomaly)")
    severity: Mapped[str | None] = mapped_column(
        sa.String(16), comment="warning | critical (anomaly; a rule alarm has its rule's)")
    score: Mapped[float | None] = mapped_column(
        sa.Float, comment="highest score of the detections folded in, on the detector's scale (anomaly)")
    threshold: Mapped[float | None] = mapped_column(
        sa.Float, comment="the detector's threshold for that score (anomaly: score > threshold)")
    points: Mapped[list[str] | None] = mapped_column(
        ARRAY(sa.String(64)), comment="sorted names of the zone's points the detection names (anomaly)")
    explanation: Mapped[str | None] = mapped_column(sa.Text, comment="one sentence for a person (anomaly)")
    evidence: Mapped[dict | None] = mapped_column(
        JSONB, comment="points, window, score, threshold, top points, the detector's detail (anomaly)")
    repeat_count: Mapped[int] = mapped_column(
        sa.Integer, server_default="0", comment="later detections folded into this alarm (repeat suppression)")
    last_seen_ns: Mapped[int | None] = mapped_column(
        sa.BigInteger, comment="end of the last flagged minute seen [ns] (anomaly; = end_ns once cleared)")
    proposal_id: Mapped[int | None] = mapped_column(
        sa.ForeignKey("proposals.id", ondelete="CASCADE"),
        comment="the deployed proposal whose live KPIs left the what-if band (source drift)")
    kpi: Mapped[str | None] = mapped_column(sa.String(32), comment="the KPI outside its predicted band (source drift)")

    __table_args__ = (
        sa.UniqueConstraint("rule_id", "point_id", "start_ns", name="uq_alarms_rule_point_start"),
        sa.CheckConstraint("limit_crossed IN ('low', 'high')", name="limit_crossed"),
        sa.CheckConstraint("state IN ('active', 'cleared')", name="state"),
        sa.CheckConstraint("(state = 'active') = (end_ns IS NULL)", name="open_end"),
        sa.CheckConstraint("end_ns IS NULL OR end_ns > start_ns", name="order"),
        sa.CheckConstraint("source IN ('rule', 'anomaly', 'drift')", name="source"),
        sa.CheckConstraint(_KIND_CHECK, name="kind"),
        sa.CheckConstraint("category IS NULL OR category IN ("
                           + ", ".join(f"'{c}'" for c in (*ANOMALY_CATEGORIES, DRIFT_CATEGORY)) + ")", name="category"),
        sa.CheckConstraint("severity IS NULL OR severity IN ('warning', 'critical')", name="severity"),
        sa.CheckConstraint("repeat_count >= 0", name="repeat_count"),
        sa.CheckConstraint("last_seen_ns IS NULL OR (last_seen_ns > start_ns AND (end_ns IS NULL OR "
                           "last_seen_ns = end_ns))", name="last_seen"),
        sa.Index("ix_alarms_facility_start", "facility_id", "start_ns"),
        sa.Index("ix_alarms_zone_start", "zone_id", "start_ns"),
        sa.Index("ix_alarms_active", "rule_id", "point_id", postgresql_where=sa.text("state = 'active'")),
        sa.Index("uq_alarms_anomaly_start", "facility_id", "zone_id", "category", "detector", "points", "start_ns",
                 unique=True, postgresql_where=sa.text("source = 'anomaly'")),
        sa.Index("uq_alarms_drift", "proposal_id", "kpi", unique=True, postgresql_where=sa.text("source = 'drift'")),
    )


ALARM_TABLES = ("alarm_rules", "alarms")
