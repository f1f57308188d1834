"""Tables of the archive index, coverage, events and rollups (migration ``0002_ingest``).

Rollup tables are range-partitioned on ``bucket`` (PostgreSQL declarative partitioning). Their
monthly partitions are created on demand by :mod:`backend.ingest.rollup` in the schema
``rollup_parts`` (kept apart from ``public`` so that schema comparisons see only the parents).
When the ``timescaledb`` extension is installed the migration makes them hypertables instead.
"""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from .models import Base

OBJECT_KINDS = ("canopy", "foreign")
SOURCES = ("upload", "cli", "live")
EVENT_KINDS = ("fault", "quality")
RESOLUTIONS = {"1m": 60, "15m": 900, "1h": 3600}
"""Rollup resolutions and their bucket widths [s]."""
PARTITION_SCHEMA = "rollup_parts"


class ArchiveObject(Base):
    """One stored MCAP object (content-addressed by sha256)."""

    __tablename__ = "archive_objects"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    sha256: Mapped[str] = mapped_column(sa.String(64), unique=True, comment="hex SHA-256 of the file")
    facility_id: Mapped[str | None] = mapped_column(
        sa.ForeignKey("facilities.id", ondelete="RESTRICT"), index=True, comment="NULL for foreign data")
    kind: Mapped[str] = mapped_column(sa.String(16), comment="canopy | foreign")
    source: Mapped[str] = mapped_column(sa.String(16), comment="upload | cli | live")
    original_name: Mapped[str | None] = mapped_column(sa.String(255))
    size_bytes: Mapped[int] = mapped_column(sa.BigInteger)
    start_ns: Mapped[int | None] = mapped_column(sa.BigInteger, comment="first log time [ns since epoch]")
    end_ns: Mapped[int | None] = mapped_column(sa.BigInteger, comment="last log time [ns since epoch]")
    message_count: Mapped[int] = mapped_column(sa.BigInteger)
    channel_count: Mapped[int] = mapped_column(sa.Integer)
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    state: Mapped[str] = mapped_column(
        sa.String(8), server_default="closed",
        comment="open: a live segment still being written (bytes in live_samples); closed: archived")

    __table_args__ = (
        sa.CheckConstraint("kind IN ('canopy', 'foreign')", name="kind"),
        sa.CheckConstraint("state IN ('open', 'closed')", name="state"),
        sa.CheckConstraint("source IN ('upload', 'cli', 'live')", name="source"),
        sa.CheckConstraint("size_bytes > 0", name="size"),
        sa.CheckConstraint("message_count >= 0", name="message_count"),
    )


class ArchiveChannel(Base):
    """One MCAP channel of a stored object."""

    __tablename__ = "archive_channels"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    object_id: Mapped[int] = mapped_column(sa.ForeignKey("archive_objects.id", ondelete="CASCADE"), index=True)
    channel_id: Mapped[int] = mapped_column(sa.Integer, comment="MCAP channel id in the file")
    topic: Mapped[str] = mapped_column(sa.Text)
    message_encoding: Mapped[str] = mapped_column(sa.String(64))
    schema_name: Mapped[str | None] = mapped_column(sa.Text, comment="NULL for schemaless channels")
    schema_encoding: Mapped[str | None] = mapped_column(sa.String(64))
    message_count: Mapped[int] = mapped_column(sa.BigInteger)
    start_ns: Mapped[int | None] = mapped_column(sa.BigInteger)
    end_ns: Mapped[int | None] = mapped_column(sa.BigInteger)
    zone_id: Mapped[int | None] = mapped_column(sa.ForeignKey("zones.id", ondelete="SET NULL"), index=True,
                                                comment="set for Canopy telemetry channels")

    __table_args__ = (sa.UniqueConstraint("object_id", "channel_id", name="uq_archive_channels_object_channel"),)


class ZoneCoverage(Base):
    """One interval of a zone's time line that a stored object covers with samples."""

    __tablename__ = "zone_coverage"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    zone_id: Mapped[int] = mapped_column(sa.ForeignKey("zones.id", ondelete="CASCADE"))
    object_id: Mapped[int] = mapped_column(sa.ForeignKey("archive_objects.id", ondelete="CASCADE"), index=True)
    start_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="first sample time [ns], inclusive")
    end_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="last sample time [ns], inclusive")
    n_samples: Mapped[int] = mapped_column(sa.BigInteger)
    period_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="median sample spacing [ns]")

    __table_args__ = (
        sa.CheckConstraint("end_ns >= start_ns", name="order"),
        sa.Index("ix_zone_coverage_zone_start", "zone_id", "start_ns"),
    )


class LiveSample(Base):
    """One live flush's samples of one zone (migration ``0003_live``): the committed rollup input.

    Arrays are packed little-endian: ``t_ns`` int64 [ns], ``seq`` uint32, ``vals`` float32 and
    ``quality`` uint8, both ``n_samples`` × ``n_points`` row-major.
    """

    __tablename__ = "live_samples"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    object_id: Mapped[int] = mapped_column(sa.ForeignKey("archive_objects.id", ondelete="CASCADE"), index=True,
                                           comment="the open live segment")
    zone_id: Mapped[int] = mapped_column(sa.ForeignKey("zones.id", ondelete="CASCADE"))
    start_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="first sample time [ns]")
    end_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="last sample time [ns]")
    n_samples: Mapped[int] = mapped_column(sa.Integer)
    n_points: Mapped[int] = mapped_column(sa.Integer)
    t_ns: Mapped[bytes] = mapped_column(sa.LargeBinary, comment="int64 LE sample times [ns], sorted")
    seq: Mapped[bytes] = mapped_column(sa.LargeBinary, comment="uint32 LE sequence numbers")
    vals: Mapped[bytes] = mapped_column(sa.LargeBinary, comment="float32 LE values, n_samples x n_points")
    quality: Mapped[bytes] = mapped_column(sa.LargeBinary, comment="uint8 quality flags, n_samples x n_points")
    folded: Mapped[bool] = mapped_column(sa.Boolean, server_default=sa.false(), comment="true once rolled up")

    __table_args__ = (
        sa.CheckConstraint("end_ns >= start_ns AND n_samples > 0 AND n_points > 0", name="shape"),
        sa.Index("ix_live_samples_zone_start", "zone_id", "start_ns"),
        sa.Index("ix_live_samples_unfolded", "id", postgresql_where=sa.text("NOT folded")),
    )


class SimRun(Base):
    """One declared simulated run of an edge (migration ``0005_sim_runs``, ``twin.telemetry.timebase``).

    Accelerated telemetry (``canopy edge run --speed 60``) is filed here and in
    :class:`SimSample`, never in the facility's coverage, rollups, alarms or archive.
    """

    __tablename__ = "sim_runs"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    facility_id: Mapped[str] = mapped_column(sa.ForeignKey("facilities.id", ondelete="CASCADE"))
    run_key: Mapped[str] = mapped_column(sa.String(32), comment="the edge's run id, 32 hex digits")
    speed: Mapped[float] = mapped_column(sa.Float, comment="declared simulated seconds per wall second")
    sim_epoch_ns: Mapped[int] = mapped_column(sa.BigInteger,
                                              comment="declared anchor: simulated time [ns] reached at wall_epoch_ns")
    wall_epoch_ns: Mapped[int] = mapped_column(
        sa.BigInteger, comment="declared anchor: wall time [ns since the Unix epoch, the edge's clock]")
    start_ns: Mapped[int | None] = mapped_column(sa.BigInteger, comment="first committed simulated sample time [ns]")
    end_ns: Mapped[int | None] = mapped_column(sa.BigInteger, comment="last committed simulated sample time [ns]")
    n_samples: Mapped[int] = mapped_column(sa.BigInteger, server_default="0", comment="zone samples committed")
    first_seen_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    last_seen_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())

    __table_args__ = (
        sa.CheckConstraint("speed > 0", name="speed"),
        sa.UniqueConstraint("facility_id", "run_key", name="uq_sim_runs_facility_run"),
    )


class SimSample(Base):
    """One live flush's samples of one zone of a simulated run (the layout of :class:`LiveSample`)."""

    __tablename__ = "sim_samples"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    run_id: Mapped[int] = mapped_column(sa.ForeignKey("sim_runs.id", ondelete="CASCADE"))
    zone_id: Mapped[int] = mapped_column(sa.ForeignKey("zones.id", ondelete="CASCADE"))
    start_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="first simulated sample time [ns]")
    end_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="last simulated sample time [ns]")
    n_samples: Mapped[int] = mapped_column(sa.Integer)
    n_points: Mapped[int] = mapped_column(sa.Integer)
    t_ns: Mapped[bytes] = mapped_column(sa.LargeBinary, comment="int64 LE simulated sample times [ns], sorted")
    seq: Mapped[bytes] = mapped_column(sa.LargeBinary, comment="uint32 LE sequence numbers")
    vals: Mapped[bytes] = mapped_column(sa.LargeBinary, comment="float32 LE values, n_samples x n_points")
    quality: Mapped[bytes] = mapped_column(sa.LargeBinary, comment="uint8 quality flags, n_samples x n_points")

    __table_args__ = (
        sa.CheckConstraint("end_ns >= start_ns AND n_samples > 0 AND n_points > 0", name="shape"),
        sa.Index("ix_sim_samples_run_zone_start", "run_id", "zone_id", "start_ns"),
    )


class IngestEvent(Base):
    """A fault label or data-quality finding read from a stored object."""

    __tablename__ = "ingest_events"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    object_id: Mapped[int] = mapped_column(sa.ForeignKey("archive_objects.id", ondelete="CASCADE"), index=True)
    facility_id: Mapped[str | None] = mapped_column(sa.ForeignKey("facilities.id", ondelete="CASCADE"))
    zone_id: Mapped[int | None] = mapped_column(sa.ForeignKey("zones.id", ondelete="CASCADE"), index=True)
    point_id: Mapped[int | None] = mapped_column(sa.ForeignKey("points.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(sa.String(16), comment="fault | quality")
    code: Mapped[str] = mapped_column(sa.String(64), comment="fault kind, or quality flag name")
    start_ns: Mapped[int] = mapped_column(sa.BigInteger)
    end_ns: Mapped[int] = mapped_column(sa.BigInteger)
    sample_count: Mapped[int | None] = mapped_column(sa.BigInteger, comment="flagged samples (quality events)")
    detail: Mapped[dict] = mapped_column(sa.JSON, default=dict)

    __table_args__ = (sa.CheckConstraint("kind IN ('fault', 'quality')", name="kind"),)


class _RollupColumns:
    point_id: Mapped[int] = mapped_column(sa.Integer, primary_key=True,
                                          comment="points.id (no foreign key: bulk merges skip the per-row check)")
    bucket: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), primary_key=True,
                                             comment="bucket start (UTC)")
    n: Mapped[int] = mapped_column(sa.BigInteger, comment="number of non-missing samples")
    vmin: Mapped[float] = mapped_column(sa.Float)
    vmax: Mapped[float] = mapped_column(sa.Float)
    vsum: Mapped[float] = mapped_column(sa.Float)
    vsumsq: Mapped[float] = mapped_column(sa.Float, comment="sum of squares, for sigma over any window")
    last_value: Mapped[float] = mapped_column(sa.Float)
    last_t_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="time of last_value [ns]")


class Rollup1m(_RollupColumns, Base):
    """1-minute rollups per point."""

    __tablename__ = "rollup_1m"
    __table_args__ = {"postgresql_partition_by": "RANGE (bucket)"}


class Rollup15m(_RollupColumns, Base):
    """15-minute rollups per point."""

    __tablename__ = "rollup_15m"
    __table_args__ = {"postgresql_partition_by": "RANGE (bucket)"}


class Rollup1h(_RollupColumns, Base):
    """1-hour rollups per point."""

    __tablename__ = "rollup_1h"
    __table_args__ = {"postgresql_partition_by": "RANGE (bucket)"}


ROLLUP_TABLES = {"1m": Rollup1m.__table__, "15m": Rollup15m.__table__, "1h": Rollup1h.__table__}
INGEST_TABLES = ("archive_objects", "archive_channels", "zone_coverage", "ingest_events",
                 "rollup_1m", "rollup_15m", "rollup_1h", "live_samples", "sim_runs", "sim_samples")
