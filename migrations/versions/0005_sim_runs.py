"""Simulated runs: accelerated edge telemetry, stored apart from the facilities' real-time data.

An edge that runs faster than the wall clock (``canopy edge run --speed 60``) declares its
timebase in every telemetry attachment (``twin.telemetry.timebase``: run id, speed, an anchor of
simulated to wall time). The live ingest files such samples under the run: ``sim_runs`` holds one
row per declared run (facility, the edge's run id, its declared clock, the committed simulated
time range and sample count), ``sim_samples`` each flush's samples of one zone of one run as
packed arrays (the layout of ``live_samples``). They never enter ``zone_coverage``, the rollup
tables, alarms or the archive index, so a simulated run neither fills a facility's coverage nor
mixes with its real data; the query API reads them with ``run=<run id>``.

Revision ID: 0005_sim_runs
Revises: 0004_alarms
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa

revision = "0005_sim_runs"
down_revision = "0004_alarms"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "sim_runs",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("run_key", sa.String(32), nullable=False, comment="the edge's run id, 32 hex digits"),
        sa.Column("speed", sa.Float, nullable=False, comment="declared simulated seconds per wall second"),
        sa.Column("sim_epoch_ns", sa.BigInteger, nullable=False,
                  comment="declared anchor: simulated time [ns] reached at wall_epoch_ns"),
        sa.Column("wall_epoch_ns", sa.BigInteger, nullable=False,
                  comment="declared anchor: wall time [ns since the Unix epoch, the edge's clock]"),
        sa.Column("start_ns", sa.BigInteger, nullable=True, comment="first committed simulated sample time [ns]"),
        sa.Column("end_ns", sa.BigInteger, nullable=True, comment="last committed simulated sample time [ns]"),
        sa.Column("n_samples", sa.BigInteger, nullable=False, server_default="0", comment="zone samples committed"),
        sa.Column("first_seen_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("last_seen_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.CheckConstraint("speed > 0", name=op.f("ck_sim_runs_speed")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"], ondelete="CASCADE",
                                name=op.f("fk_sim_runs_facility_id_facilities")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sim_runs")),
        sa.UniqueConstraint("facility_id", "run_key", name="uq_sim_runs_facility_run"),
    )
    op.create_table(
        "sim_samples",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("run_id", sa.BigInteger, nullable=False),
        sa.Column("zone_id", sa.Integer, nullable=False),
        sa.Column("start_ns", sa.BigInteger, nullable=False, comment="first simulated sample time [ns]"),
        sa.Column("end_ns", sa.BigInteger, nullable=False, comment="last simulated sample time [ns]"),
        sa.Column("n_samples", sa.Integer, nullable=False),
        sa.Column("n_points", sa.Integer, nullable=False),
        sa.Column("t_ns", sa.LargeBinary, nullable=False, comment="int64 LE simulated sample times [ns], sorted"),
        sa.Column("seq", sa.LargeBinary, nullable=False, comment="uint32 LE sequence numbers"),
        sa.Column("vals", sa.LargeBinary, nullable=False, comment="float32 LE values, n_samples x n_points"),
        sa.Column("quality", sa.LargeBinary, nullable=False, comment="uint8 quality flags, n_samples x n_points"),
        sa.CheckConstraint("end_ns >= start_ns AND n_samples > 0 AND n_points > 0", name=op.f("ck_sim_samples_shape")),
        sa.ForeignKeyConstraint(["run_id"], ["sim_runs.id"], ondelete="CASCADE",
                                name=op.f("fk_sim_samples_run_id_sim_runs")),
        sa.ForeignKeyConstraint(["zone_id"], ["zones.id"], ondelete="CASCADE",
                                name=op.f("fk_sim_samples_zone_id_zones")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sim_samples")),
    )
    op.create_index("ix_sim_samples_run_zone_start", "sim_samples", ["run_id", "zone_id", "start_ns"])


def downgrade() -> None:
    op.drop_table("sim_samples")
    op.drop_table("sim_runs")
