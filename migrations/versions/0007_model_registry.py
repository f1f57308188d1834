"""Model registry: versioned learned models (the fleet's zone-response model, the anomaly autoencoder).

One row per registered model file: its kind, a version per kind (1, 2, ...), when it was made,
the data window it was trained on (start/end [ns since the Unix epoch], facility ids), its seed,
its metrics, the code that made it (package version, git commit), and where its weights are:
the file's SHA-256 and its key in the content-addressed archive (``backend.archive.store``).
``status`` is ``ready`` or ``retired`` (a retired version is never served as "latest").

Revision ID: 0007_model_registry
Revises: 0006_anomaly_alarms
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects import postgresql

revision = "0007_model_registry"
down_revision = "0006_anomaly_alarms"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "model_registry",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("kind", sa.String(64), nullable=False, comment="model family, e.g. zone_response, anomaly_autoencoder"),
        sa.Column("version", sa.Integer, nullable=False, comment="1, 2, ... per kind"),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("data_start_ns", sa.BigInteger, nullable=True, comment="first training sample [ns since the Unix epoch]"),
        sa.Column("data_end_ns", sa.BigInteger, nullable=True, comment="end of the training data [ns since the Unix epoch]"),
        sa.Column("facilities", postgresql.JSONB, nullable=False, server_default="[]",
                  comment="facility ids of the training data"),
        sa.Column("seed", sa.BigInteger, nullable=True),
        sa.Column("params", postgresql.JSONB, nullable=False, server_default="{}", comment="training configuration"),
        sa.Column("metrics", postgresql.JSONB, nullable=False, server_default="{}"),
        sa.Column("code_version", sa.String(64), nullable=False, comment="package version"),
        sa.Column("git_commit", sa.String(40), nullable=True),
        sa.Column("weights_sha256", sa.String(64), nullable=False),
        sa.Column("archive_key", sa.String(200), nullable=False, comment="key of the weights file in the archive"),
        sa.Column("size_bytes", sa.BigInteger, nullable=False),
        sa.Column("status", sa.String(16), nullable=False, server_default="ready"),
        sa.CheckConstraint("version >= 1", name=op.f("ck_model_registry_version")),
        sa.CheckConstraint("status IN ('ready', 'retired')", name=op.f("ck_model_registry_status")),
        sa.CheckConstraint("data_end_ns IS NULL OR data_start_ns IS NULL OR data_end_ns >= data_start_ns",
                           name=op.f("ck_model_registry_window")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_model_registry")),
        sa.UniqueConstraint("kind", "version", name="uq_model_registry_kind_version"),
    )


def downgrade() -> None:
    op.drop_table("model_registry")
