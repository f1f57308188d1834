"""Alarms: threshold rules and the episodes they found on the 1-minute rollups.

``alarm_rules`` selects points by quantity (optionally facility, zone key, point name) and holds
a low and/or high limit in the points' unit, a delay and a severity. ``alarms`` holds one row per
episode of a rule on a point; ``(rule_id, point_id, start_ns)`` is unique so that evaluating the
same data twice writes nothing new (``backend.alarms.evaluate_alarms``).

Revision ID: 0004_alarms
Revises: 0003_live
Create Date: 2026-12-15
"""
from alembic import op
import sqlalchemy as sa

revision = "0004_alarms"
down_revision = "0003_live"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "alarm_rules",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=True, comment="NULL: every facility"),
        sa.Column("zone_key", sa.String(64), nullable=True, comment="NULL: every zone (zones.key)"),
        sa.Column("quantity", sa.String(64), nullable=False, comment="points.quantity, e.g. air_t or air_temperature"),
        sa.Column("point_name", sa.String(64), nullable=True, comment="NULL: every point of the quantity"),
        sa.Column("low", sa.Float, nullable=True, comment="alarm when the 1-minute mean is below [unit]"),
        sa.Column("high", sa.Float, nullable=True, comment="alarm when the 1-minute mean is above [unit]"),
        sa.Column("unit", sa.String(32), nullable=False, comment="unit of the limits; must equal points.unit"),
        sa.Column("delay_s", sa.Integer, nullable=False, comment="the condition must hold this long [s]"),
        sa.Column("severity", sa.String(16), nullable=False, comment="warning | critical"),
        sa.Column("enabled", sa.Boolean, nullable=False, server_default=sa.true()),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.CheckConstraint("low IS NOT NULL OR high IS NOT NULL", name=op.f("ck_alarm_rules_limits")),
        sa.CheckConstraint("low IS NULL OR high IS NULL OR low < high", name=op.f("ck_alarm_rules_order")),
        sa.CheckConstraint("delay_s >= 0", name=op.f("ck_alarm_rules_delay")),
        sa.CheckConstraint("severity IN ('warning', 'critical')", name=op.f("ck_alarm_rules_severity")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"], ondelete="CASCADE",
                                name=op.f("fk_alarm_rules_facility_id_facilities")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_alarm_rules")),
        sa.UniqueConstraint("name", name=op.f("uq_alarm_rules_name")),
    )
    op.create_index(op.f("ix_alarm_rules_facility_id"), "alarm_rules", ["facility_id"])
    op.create_table(
        "alarms",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("rule_id", sa.Integer, nullable=False),
        sa.Column("point_id", sa.Integer, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("zone_id", sa.Integer, nullable=False),
        sa.Column("start_ns", sa.BigInteger, nullable=False, comment="start of the first minute beyond the limit [ns]"),
        sa.Column("end_ns", sa.BigInteger, nullable=True,
                  comment="start of the first minute no longer beyond [ns]; NULL while active"),
        sa.Column("peak", sa.Float, nullable=False, comment="most extreme 1-minute mean of the episode [unit]"),
        sa.Column("limit_crossed", sa.String(4), nullable=False, comment="low | high"),
        sa.Column("state", sa.String(8), nullable=False, comment="active | cleared"),
        sa.Column("acknowledged_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("ack_by", sa.String(128), nullable=True),
        sa.CheckConstraint("limit_crossed IN ('low', 'high')", name=op.f("ck_alarms_limit_crossed")),
        sa.CheckConstraint("state IN ('active', 'cleared')", name=op.f("ck_alarms_state")),
        sa.CheckConstraint("(state = 'active') = (end_ns IS NULL)", name=op.f("ck_alarms_open_end")),
        sa.CheckConstraint("end_ns IS NULL OR end_ns > start_ns", name=op.f("ck_alarms_order")),
        sa.ForeignKeyConstraint(["rule_id"], ["alarm_rules.id"], ondelete="CASCADE",
                                name=op.f("fk_alarms_rule_id_alarm_rules")),
        sa.ForeignKeyConstraint(["point_id"], ["points.id"], ondelete="CASCADE",
                                name=op.f("fk_alarms_point_id_points")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"], ondelete="CASCADE",
                                name=op.f("fk_alarms_facility_id_facilities")),
        sa.ForeignKeyConstraint(["zone_id"], ["zones.id"], ondelete="CASCADE",
                                name=op.f("fk_alarms_zone_id_zones")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_alarms")),
        sa.UniqueConstraint("rule_id", "point_id", "start_ns", name="uq_alarms_rule_point_start"),
    )
    op.create_index("ix_alarms_facility_start", "alarms", ["facility_id", "start_ns"])
    op.create_index("ix_alarms_zone_start", "alarms", ["zone_id", "start_ns"])
    # partial index: the active alarms of a (rule, point), which every evaluation reads
    op.create_index("ix_alarms_active", "alarms", ["rule_id", "point_id"], postgresql_where=sa.text("state = 'active'"))


def downgrade() -> None:
    op.drop_table("alarms")
    op.drop_table("alarm_rules")
