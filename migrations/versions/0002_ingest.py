"""Ingest: archive index, channels, zone coverage, events, rollups (1 min, 15 min, 1 h).

Rollup tables are range-partitioned on ``bucket``; monthly partitions are created on demand in
schema ``rollup_parts`` by ``backend.ingest.rollup``. When ``SELECT extname FROM pg_extension``
lists ``timescaledb`` the rollup tables are created as plain tables and turned into hypertables
(``create_hypertable``, 30-day chunks) instead.

Revision ID: 0002_ingest
Revises: 0001_catalogue
Create Date: 2026-12-14
"""
from alembic import op
import sqlalchemy as sa

revision = "0002_ingest"
down_revision = "0001_catalogue"
branch_labels = None
depends_on = None

ROLLUPS = ("rollup_1m", "rollup_15m", "rollup_1h")


def _has_timescaledb() -> bool:
    bind = op.get_bind()
    return bool(bind.execute(sa.text("SELECT 1 FROM pg_extension WHERE extname = 'timescaledb'")).scalar())


def upgrade() -> None:
    op.create_table(
        "archive_objects",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False, comment="hex SHA-256 of the file"),
        sa.Column("facility_id", sa.String(64), nullable=True, comment="NULL for foreign data"),
        sa.Column("kind", sa.String(16), nullable=False, comment="canopy | foreign"),
        sa.Column("source", sa.String(16), nullable=False, comment="upload | cli | live"),
        sa.Column("original_name", sa.String(255), nullable=True),
        sa.Column("size_bytes", sa.BigInteger, nullable=False),
        sa.Column("start_ns", sa.BigInteger, nullable=True, comment="first log time [ns since epoch]"),
        sa.Column("end_ns", sa.BigInteger, nullable=True, comment="last log time [ns since epoch]"),
        sa.Column("message_count", sa.BigInteger, nullable=False),
        sa.Column("channel_count", sa.Integer, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.CheckConstraint("kind IN ('canopy', 'foreign')", name=op.f("ck_archive_objects_kind")),
        sa.CheckConstraint("source IN ('upload', 'cli', 'live')", name=op.f("ck_archive_objects_source")),
        sa.CheckConstraint("size_bytes > 0", name=op.f("ck_archive_objects_size")),
        sa.CheckConstraint("message_count >= 0", name=op.f("ck_archive_objects_message_count")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"], ondelete="RESTRICT",
                                name=op.f("fk_archive_objects_facility_id_facilities")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_archive_objects")),
        sa.UniqueConstraint("sha256", name=op.f("uq_archive_objects_sha256")),
    )
    op.create_index(op.f("ix_archive_objects_facility_id"), "archive_objects", ["facility_id"])
    op.create_table(
        "archive_channels",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("object_id", sa.BigInteger, nullable=False),
        sa.Column("channel_id", sa.Integer, nullable=False, comment="MCAP channel id in the file"),
        sa.Column("topic", sa.Text, nullable=False),
        sa.Column("message_encoding", sa.String(64), nullable=False),
        sa.Column("schema_name", sa.Text, nullable=True, comment="NULL for schemaless channels"),
        sa.Column("schema_encoding", sa.String(64), nullable=True),
        sa.Column("message_count", sa.BigInteger, nullable=False),
        sa.Column("start_ns", sa.BigInteger, nullable=True),
        sa.Column("end_ns", sa.BigInteger, nullable=True),
        sa.Column("zone_id", sa.Integer, nullable=True, comment="set for Canopy telemetry channels"),
        sa.ForeignKeyConstraint(["object_id"], ["archive_objects.id"], ondelete="CASCADE",
                                name=op.f("fk_archive_channels_object_id_archive_objects")),
        sa.ForeignKeyConstraint(["zone_id"], ["zones.id"], ondelete="SET NULL",
                                name=op.f("fk_archive_channels_zone_id_zones")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_archive_channels")),
        sa.UniqueConstraint("object_id", "channel_id", name="uq_archive_channels_object_channel"),
    )
    op.create_index(op.f("ix_archive_channels_object_id"), "archive_channels", ["object_id"])
    op.create_index(op.f("ix_archive_channels_zone_id"), "archive_channels", ["zone_id"])
    op.create_table(
        "zone_coverage",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("zone_id", sa.Integer, nullable=False),
        sa.Column("object_id", sa.BigInteger, nullable=False),
        sa.Column("start_ns", sa.BigInteger, nullable=False, comment="first sample time [ns], inclusive"),
        sa.Column("end_ns", sa.BigInteger, nullable=False, comment="last sample time [ns], inclusive"),
        sa.Column("n_samples", sa.BigInteger, nullable=False),
        sa.Column("period_ns", sa.BigInteger, nullable=False, comment="median sample spacing [ns]"),
        sa.CheckConstraint("end_ns >= start_ns", name=op.f("ck_zone_coverage_order")),
        sa.ForeignKeyConstraint(["zone_id"], ["zones.id"], ondelete="CASCADE",
                                name=op.f("fk_zone_coverage_zone_id_zones")),
        sa.ForeignKeyConstraint(["object_id"], ["archive_objects.id"], ondelete="CASCADE",
                                name=op.f("fk_zone_coverage_object_id_archive_objects")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_zone_coverage")),
    )
    op.create_index("ix_zone_coverage_zone_start", "zone_coverage", ["zone_id", "start_ns"])
    op.create_index(op.f("ix_zone_coverage_object_id"), "zone_coverage", ["object_id"])
    op.create_table(
        "ingest_events",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("object_id", sa.BigInteger, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=True),
        sa.Column("zone_id", sa.Integer, nullable=True),
        sa.Column("point_id", sa.Integer, nullable=True),
        sa.Column("kind", sa.String(16), nullable=False, comment="fault | quality"),
        sa.Column("code", sa.String(64), nullable=False, comment="fault kind, or quality flag name"),
        sa.Column("start_ns", sa.BigInteger, nullable=False),
        sa.Column("end_ns", sa.BigInteger, nullable=False),
        sa.Column("sample_count", sa.BigInteger, nullable=True, comment="flagged samples (quality events)"),
        sa.Column("detail", sa.JSON, nullable=False),
        sa.CheckConstraint("kind IN ('fault', 'quality')", name=op.f("ck_ingest_events_kind")),
        sa.ForeignKeyConstraint(["object_id"], ["archive_objects.id"], ondelete="CASCADE",
                                name=op.f("fk_ingest_events_object_id_archive_objects")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"], ondelete="CASCADE",
                                name=op.f("fk_ingest_events_facility_id_facilities")),
        sa.ForeignKeyConstraint(["zone_id"], ["zones.id"], ondelete="CASCADE",
                                name=op.f("fk_ingest_events_zone_id_zones")),
        sa.ForeignKeyConstraint(["point_id"], ["points.id"], ondelete="CASCADE",
                                name=op.f("fk_ingest_events_point_id_points")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_ingest_events")),
    )
    op.create_index(op.f("ix_ingest_events_object_id"), "ingest_events", ["object_id"])
    op.create_index(op.f("ix_ingest_events_zone_id"), "ingest_events", ["zone_id"])

    timescale = _has_timescaledb()
    op.execute("CREATE SCHEMA IF NOT EXISTS rollup_parts")
    for name in ROLLUPS:
        op.create_table(
            name,
            sa.Column("point_id", sa.Integer, nullable=False,
                      comment="points.id (no foreign key: bulk merges skip the per-row check)"),
            sa.Column("bucket", sa.DateTime(timezone=True), nullable=False, comment="bucket start (UTC)"),
            sa.Column("n", sa.BigInteger, nullable=False, comment="number of non-missing samples"),
            sa.Column("vmin", sa.Float, nullable=False),
            sa.Column("vmax", sa.Float, nullable=False),
            sa.Column("vsum", sa.Float, nullable=False),
            sa.Column("vsumsq", sa.Float, nullable=False, comment="sum of squares, for sigma over any window"),
            sa.Column("last_value", sa.Float, nullable=False),
            sa.Column("last_t_ns", sa.BigInteger, nullable=False, comment="time of last_value [ns]"),
            sa.PrimaryKeyConstraint("point_id", "bucket", name=op.f(f"pk_{name}")),
            **({} if timescale else {"postgresql_partition_by": "RANGE (bucket)"}),
        )
        if timescale:
            op.execute(sa.text(f"SELECT create_hypertable('{name}', 'bucket', chunk_time_interval => interval '30 days')"))


def downgrade() -> None:
    for name in ROLLUPS:
        op.drop_table(name)
    op.execute("DROP SCHEMA IF EXISTS rollup_parts CASCADE")
    op.drop_table("ingest_events")
    op.drop_table("zone_coverage")
    op.drop_table("archive_channels")
    op.drop_table("archive_objects")
