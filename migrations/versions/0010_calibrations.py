"""Calibrated twins: versioned fits of a facility's physical parameters to its stored telemetry.

One row per calibration: the facility, a version per facility (1, 2, ...), the training and
held-out windows [ns since the Unix epoch], the fitted parameters (name -> per-zone values, SI
units of ``twin.physics.PARAM_SPECS``), the parameter ensemble (for uncertainty), the held-out
errors (RMSE and bias of air T, RH, CO2, energy), the parameters the data could not identify, the
optimiser's report, and the code that made it.

Revision ID: 0010_calibrations
Revises: 0009_recipes_workflow
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects import postgresql

revision = "0010_calibrations"
down_revision = "0009_recipes_workflow"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "calibrations",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("version", sa.Integer, nullable=False, comment="1, 2, ... per facility"),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("train_start_ns", sa.BigInteger, nullable=False),
        sa.Column("train_end_ns", sa.BigInteger, nullable=False),
        sa.Column("heldout_start_ns", sa.BigInteger, nullable=True),
        sa.Column("heldout_end_ns", sa.BigInteger, nullable=True),
        sa.Column("params", postgresql.JSONB, nullable=False, comment="parameter -> per-zone values"),
        sa.Column("ensemble", postgresql.JSONB, nullable=False, server_default="[]",
                  comment="parameter sets for uncertainty"),
        sa.Column("errors", postgresql.JSONB, nullable=False, server_default="{}",
                  comment="held-out RMSE and bias per quantity"),
        sa.Column("unidentified", postgresql.JSONB, nullable=False, server_default="[]",
                  comment="parameters the data could not identify, with why"),
        sa.Column("report", postgresql.JSONB, nullable=False, server_default="{}",
                  comment="optimiser, evaluations, wall time, channels used"),
        sa.Column("code_version", sa.String(64), nullable=False),
        sa.Column("git_commit", sa.String(40), nullable=True),
        sa.Column("status", sa.String(16), nullable=False, server_default="ready"),
        sa.CheckConstraint("version >= 1", name=op.f("ck_calibrations_version")),
        sa.CheckConstraint("train_end_ns > train_start_ns", name=op.f("ck_calibrations_window")),
        sa.CheckConstraint("status IN ('ready', 'retired')", name=op.f("ck_calibrations_status")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"],
                                name=op.f("fk_calibrations_facility_id_facilities"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_calibrations")),
        sa.UniqueConstraint("facility_id", "version", name="uq_calibrations_facility_version"),
    )


def downgrade() -> None:
    op.drop_table("calibrations")
