"""What-if runs: the current and a proposed recipe on a facility's (calibrated) twin.

Each run stores everything needed to reproduce it: the facility, the proposal it serves (if
any), the calibration version, the twin's code version, the seed, the horizon, the SHA-256 of
every input (spec, recipes, weather), and the result (per arm metrics with uncertainty bands and
the confidence score) once done. ``status``: queued -> running -> done | failed.

Revision ID: 0011_whatif_runs
Revises: 0010_calibrations
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects import postgresql

revision = "0011_whatif_runs"
down_revision = "0010_calibrations"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "whatif_runs",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("proposal_id", sa.BigInteger, nullable=True),
        sa.Column("calibration_id", sa.BigInteger, nullable=True, comment="NULL: the uncalibrated spec twin"),
        sa.Column("twin_version", sa.String(64), nullable=False, comment="code version of the twin"),
        sa.Column("seed", sa.BigInteger, nullable=False),
        sa.Column("start_ns", sa.BigInteger, nullable=False),
        sa.Column("horizon_days", sa.Float, nullable=False),
        sa.Column("inputs", postgresql.JSONB, nullable=False, server_default="{}",
                  comment="input name -> SHA-256, and the run's options"),
        sa.Column("status", sa.String(16), nullable=False, server_default="queued"),
        sa.Column("progress", sa.Float, nullable=False, server_default="0"),
        sa.Column("result", postgresql.JSONB, nullable=True),
        sa.Column("error", sa.Text, nullable=True),
        sa.Column("created_by", sa.String(64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint("status IN ('queued', 'running', 'done', 'failed')", name=op.f("ck_whatif_runs_status")),
        sa.CheckConstraint("horizon_days > 0", name=op.f("ck_whatif_runs_horizon")),
        sa.CheckConstraint("progress >= 0 AND progress <= 1", name=op.f("ck_whatif_runs_progress")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"],
                                name=op.f("fk_whatif_runs_facility_id_facilities"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["proposal_id"], ["proposals.id"],
                                name=op.f("fk_whatif_runs_proposal_id_proposals"), ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["calibration_id"], ["calibrations.id"],
                                name=op.f("fk_whatif_runs_calibration_id_calibrations")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_whatif_runs")),
    )


def downgrade() -> None:
    op.drop_table("whatif_runs")
