"""Tables of threshold alarms (migration ``0004_alarms``): rules and the episodes they found.

A rule selects points by ``quantity`` (and optionally facility, zone key and point name) and
names a ``low`` and/or ``high`` limit in the points' ``unit``. :func:`backend.alarms.evaluate_alarms`
turns runs of 1-minute means beyond a limit that last at least ``delay_s`` into ``alarms`` rows.
"""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from .models import Base

SEVERITIES = ("warning", "critical")
LIMITS = ("low", "high")
ALARM_STATES = ("active", "cleared")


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
    """One episode of one rule on one point: from the first minute beyond the limit to the first back."""

    __tablename__ = "alarms"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    rule_id: Mapped[int] = mapped_column(sa.ForeignKey("alarm_rules.id", ondelete="CASCADE"))
    point_id: Mapped[int] = mapped_column(sa.ForeignKey("points.id", ondelete="CASCADE"))
    facility_id: Mapped[str] = mapped_column(sa.ForeignKey("facilities.id", ondelete="CASCADE"))
    zone_id: Mapped[int] = mapped_column(sa.ForeignKey("zones.id", ondelete="CASCADE"))
    start_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="start of the first minute beyond the limit [ns]")
    end_ns: Mapped[int | None] = mapped_column(
        sa.BigInteger, comment="start of the first minute no longer beyond [ns]; NULL while active")
    peak: Mapped[float] = mapped_column(sa.Float, comment="most extreme 1-minute mean of the episode [unit]")
    limit_crossed: Mapped[str] = mapped_column(sa.String(4), comment="low | high")
    state: Mapped[str] = mapped_column(sa.String(8), comment="active | cleared")
    acknowledged_at: Mapped[datetime | None] = mapped_column(sa.DateTime(timezone=True))
    ack_by: Mapped[str | None] = mapped_column(sa.String(128))

    __table_args__ = (
        sa.UniqueConstraint("rule_id", "point_id", "start_ns", name="uq_alarms_rule_point_start"),
        sa.CheckConstraint("limit_crossed IN ('low', 'high')", name="limit_crossed"),
        sa.CheckConstraint("state IN ('active', 'cleared')", name="state"),
        sa.CheckConstraint("(state = 'active') = (end_ns IS NULL)", name="open_end"),
        sa.CheckConstraint("end_ns IS NULL OR end_ns > start_ns", name="order"),
        sa.Index("ix_alarms_facility_start", "facility_id", "start_ns"),
        sa.Index("ix_alarms_zone_start", "zone_id", "start_ns"),
        sa.Index("ix_alarms_active", "rule_id", "point_id", postgresql_where=sa.text("state = 'active'")),
    )


ALARM_TABLES = ("alarm_rules", "alarms")
