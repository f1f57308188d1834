"""The model registry table (migration ``0007_model_registry``); see :mod:`backend.models_registry`."""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql
from sqlalchemy.orm import Mapped, mapped_column

from .models import Base

STATUSES = ("ready", "retired")


class ModelVersion(Base):
    """One registered model file: kind, version, data window, seed, metrics, code, weights."""

    __tablename__ = "model_registry"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    kind: Mapped[str] = mapped_column(sa.String(64), comment="model family, e.g. zone_response, anomaly_autoencoder")
    version: Mapped[int] = mapped_column(sa.Integer, comment="1, 2, ... per kind")
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    data_start_ns: Mapped[int | None] = mapped_column(sa.BigInteger, comment="first training sample [ns since the Unix epoch]")
    data_end_ns: Mapped[int | None] = mapped_column(sa.BigInteger, comment="end of the training data [ns since the Unix epoch]")
    facilities: Mapped[list] = mapped_column(postgresql.JSONB, server_default="[]",
                                             comment="facility ids of the training data")
    seed: Mapped[int | None] = mapped_column(sa.BigInteger)
    params: Mapped[dict] = mapped_column(postgresql.JSONB, server_default="{}", comment="training configuration")
    metrics: Mapped[dict] = mapped_column(postgresql.JSONB, server_default="{}")
    code_version: Mapped[str] = mapped_column(sa.String(64), comment="package version")
    git_commit: Mapped[str | None] = mapped_column(sa.String(40))
    weights_sha256: Mapped[str] = mapped_column(sa.String(64))
    archive_key: Mapped[str] = mapped_column(sa.String(200), comment="key of the weights file in the archive")
    size_bytes: Mapped[int] = mapped_column(sa.BigInteger)
    status: Mapped[str] = mapped_column(sa.String(16), server_default="ready")

    __table_args__ = (
        sa.CheckConstraint("version >= 1", name="version"),
        sa.CheckConstraint("status IN ('ready', 'retired')", name="status"),
        sa.CheckConstraint("data_end_ns IS NULL OR data_start_ns IS NULL OR data_end_ns >= data_start_ns",
                           name="window"),
        sa.UniqueConstraint("kind", "version", name="uq_model_registry_kind_version"),
    )
