"""Live ingest: committed sample batches (the rollups' input) and open/closed archive objects.

``live_samples`` holds each live flush's samples of one zone, as packed little-endian arrays
(the durable "rollup input": a sample counts as ingested once its row commits). A fold step
turns unfolded rows into rollups (exactly once: the rows are marked ``folded`` in the rollup
transaction) and deletes folded rows once their segment's MCAP object is archived
(``archive_objects.state = 'closed'``). Raw reads of an open segment read these rows.

Revision ID: 0003_live
Revises: 0002_ingest
Create Date: 2026-12-14
"""
from alembic import op
import sqlalchemy as sa

revision = "0003_live"
down_revision = "0002_ingest"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("archive_objects", sa.Column(
        "state", sa.String(8), nullable=False, server_default="closed",
        comment="open: a live segment still being written (bytes in live_samples); closed: archived"))
    op.create_check_constraint(op.f("ck_archive_objects_state"), "archive_objects", "state IN ('open', 'closed')")
    op.create_table(
        "live_samples",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("object_id", sa.BigInteger, nullable=False, comment="the open live segment"),
        sa.Column("zone_id", sa.Integer, nullable=False),
        sa.Column("start_ns", sa.BigInteger, nullable=False, comment="first sample time [ns]"),
        sa.Column("end_ns", sa.BigInteger, nullable=False, comment="last sample time [ns]"),
        sa.Column("n_samples", sa.Integer, nullable=False),
        sa.Column("n_points", sa.Integer, nullable=False),
        sa.Column("t_ns", sa.LargeBinary, nullable=False, comment="int64 LE sample times [ns], sorted"),
        sa.Column("seq", sa.LargeBinary, nullable=False, comment="uint32 LE sequence numbers"),
        sa.Column("vals", sa.LargeBinary, nullable=False, comment="float32 LE values, n_samples x n_points"),
        sa.Column("quality", sa.LargeBinary, nullable=False, comment="uint8 quality flags, n_samples x n_points"),
        sa.Column("folded", sa.Boolean, nullable=False, server_default=sa.false(),
                  comment="true once rolled up"),
        sa.CheckConstraint("end_ns >= start_ns AND n_samples > 0 AND n_points > 0", name=op.f("ck_live_samples_shape")),
        sa.ForeignKeyConstraint(["object_id"], ["archive_objects.id"], ondelete="CASCADE",
                                name=op.f("fk_live_samples_object_id_archive_objects")),
        sa.ForeignKeyConstraint(["zone_id"], ["zones.id"], ondelete="CASCADE",
                                name=op.f("fk_live_samples_zone_id_zones")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_live_samples")),
    )
    op.create_index(op.f("ix_live_samples_object_id"), "live_samples", ["object_id"])
    op.create_index("ix_live_samples_zone_start", "live_samples", ["zone_id", "start_ns"])
    op.create_index("ix_live_samples_unfolded", "live_samples", ["id"], postgresql_where=sa.text("NOT folded"))


def downgrade() -> None:
    op.drop_table("live_samples")
    op.drop_constraint(op.f("ck_archive_objects_state"), "archive_objects", type_="check")
    op.drop_column("archive_objects", "state")
