"""Calibrations and what-if runs (migrations ``0010_calibrations`` and ``0011_whatif_runs``)."""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql
from sqlalchemy.orm import Mapped, mapped_column

from .models import Base

_FAC = "facilities.id"


class Calibration(Base):
    """A versioned fit of a facility's twin parameters to its stored telemetry."""

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    facility_id: Mapped[str] = mapped_column(sa.String(64), sa.ForeignKey(_FAC, ondelete="CASCADE"))
    version: Mapped[int] = mapped_column(sa.Integer, comment="1, 2, ... per facility")
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    train_start_ns: Mapped[int] = mapped_column(sa.BigInteger)
    train_end_ns: Mapped[int] = mapped_column(sa.BigInteger)
    heldout_start_ns: Mapped[int | None] = mapped_column(sa.BigInteger)
    heldout_end_ns: Mapped[int | None] = mapped_column(sa.BigInteger)
    params: Mapped[dict] = mapped_column(postgresql.JSONB, comment="parameter -> per-zone values")
    ensemble: Mapped[list] = mapped_column(postgresql.JSONB, server_default="[]",
                                           comment="parameter sets for uncertainty")
    errors: Mapped[dict] = mapped_column(postgresql.JSONB, server_default="{}",
                                         comment="held-out RMSE and bias per quantity")
    unidentified: Mapped[list] = mapped_column(postgresql.JSONB, server_default="[]",
                                               comment="parameters the data could not identify, with why")
    report: Mapped[dict] = mapped_column(postgresql.JSONB, server_default="{}",
                                         comment="optimiser, evaluations, wall time, channels used")
    code_version: Mapped[str] = mapped_column(sa.String(64))
    git_commit: Mapped[str | None] = mapped_column(sa.String(40))
    status: Mapped[str] = mapped_column(sa.String(16), server_default="ready")

    __table_args__ = (
        sa.CheckConstraint("version >= 1", name="version"),
        sa.CheckConstraint("train_end_ns > train_start_ns", name="window"),
        sa.CheckConstraint("status IN ('ready', 'retired')", name="status"),
        sa.UniqueConstraint("facility_id", "version", name="uq_calibrations_facility_version"),
    )


class WhatIfRun(Base):
    """The current and a proposed recipe on a facility's twin, with what reproduces it."""

    __tablename__ = "whatif_runs"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    facility_id: Mapped[str] = mapped_column(sa.String(64), sa.ForeignKey(_FAC, ondelete="CASCADE"))
    proposal_id: Mapped[int | None] = mapped_column(sa.BigInteger, sa.ForeignKey("proposals.id", ondelete="SET NULL"))
    calibration_id: Mapped[int | None] = mapped_column(sa.BigInteger, sa.ForeignKey("calibrations.id"),
                                                       comment="NULL: the uncalibrated spec twin")
    twin_version: Mapped[str] = mapped_column(sa.String(64), comment="code version of the twin")
    seed: Mapped[int] = mapped_column(sa.BigInteger)
    start_ns: Mapped[int] = mapped_column(sa.BigInteger)
    horizon_days: Mapped[float] = mapped_column(sa.Float)
    inputs: Mapped[dict] = mapped_column(postgresql.JSONB, server_default="{}",
                                         comment="input name -> SHA-256, and the run's options")
    status: Mapped[str] = mapped_column(sa.String(16), server_default="queued")
    progress: Mapped[float] = mapped_column(sa.Float, server_default="0")
    result: Mapped[dict | None] = mapped_column(postgresql.JSONB)
    error: Mapped[str | None] = mapped_column(sa.Text)
    created_by: Mapped[str] = mapped_column(sa.String(64))
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    finished_at: Mapped[datetime | None] = mapped_column(sa.DateTime(timezone=True))

    __table_args__ = (
        sa.CheckConstraint("status IN ('queued', 'running', 'done', 'failed')", name="status"),
        sa.CheckConstraint("horizon_days > 0", name="horizon"),
        sa.CheckConstraint("progress >= 0 AND progress <= 1", name="progress"),
    )
