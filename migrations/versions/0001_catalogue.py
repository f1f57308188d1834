"""Baseline: the catalogue (facilities, zones, points).

Revision ID: 0001_catalogue
Revises:
Create Date: 2026-12-14
"""
from alembic import op
import sqlalchemy as sa

revision = "0001_catalogue"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "facilities",
        sa.Column("id", sa.String(64), primary_key=True, comment="stable slug, e.g. nv-desert-40k"),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("kind", sa.String(32), nullable=False, comment="greenhouse | indoor | vertical_farm"),
        sa.Column("latitude_deg", sa.Float, nullable=False),
        sa.Column("longitude_deg", sa.Float, nullable=False),
        sa.Column("elevation_m", sa.Float, nullable=False),
        sa.Column("timezone", sa.String(64), nullable=False),
        sa.Column("climate_zone", sa.String(64), nullable=False),
        sa.Column("spec_sha256", sa.String(64), nullable=True, comment="hash of the spec file registered"),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.CheckConstraint("kind IN ('greenhouse', 'indoor', 'vertical_farm')", name=op.f("ck_facilities_kind")),
        sa.CheckConstraint("latitude_deg BETWEEN -90 AND 90", name=op.f("ck_facilities_latitude")),
        sa.CheckConstraint("longitude_deg BETWEEN -180 AND 180", name=op.f("ck_facilities_longitude")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_facilities")),
    )
    op.create_table(
        "zones",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("key", sa.String(64), nullable=False, comment="zone id inside its facility"),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("floor_area_m2", sa.Float, nullable=False),
        sa.Column("volume_m3", sa.Float, nullable=False),
        sa.CheckConstraint("floor_area_m2 > 0", name=op.f("ck_zones_floor_area")),
        sa.CheckConstraint("volume_m3 > 0", name=op.f("ck_zones_volume")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"], ondelete="CASCADE",
                                name=op.f("fk_zones_facility_id_facilities")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_zones")),
        sa.UniqueConstraint("facility_id", "key", name="uq_zones_facility_key"),
    )
    op.create_index(op.f("ix_zones_facility_id"), "zones", ["facility_id"])
    op.create_table(
        "points",
        sa.Column("id", sa.Integer, nullable=False),
        sa.Column("zone_id", sa.Integer, nullable=False),
        sa.Column("name", sa.String(64), nullable=False, comment="e.g. air_t_1"),
        sa.Column("quantity", sa.String(64), nullable=False, comment="e.g. air_temperature"),
        sa.Column("unit", sa.String(32), nullable=False, comment="UCUM-like unit, e.g. degC, %, ppm"),
        sa.Column("sensor", sa.String(128), nullable=False, comment="sensor model or type"),
        sa.Column("index", sa.Integer, nullable=False, comment="position in the zone's packed telemetry array"),
        sa.CheckConstraint('"index" >= 0', name=op.f("ck_points_index")),
        sa.ForeignKeyConstraint(["zone_id"], ["zones.id"], ondelete="CASCADE", name=op.f("fk_points_zone_id_zones")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_points")),
        sa.UniqueConstraint("zone_id", "name", name="uq_points_zone_name"),
        sa.UniqueConstraint("zone_id", "index", name="uq_points_zone_index"),
    )
    op.create_index(op.f("ix_points_zone_id"), "points", ["zone_id"])


def downgrade() -> None:
    op.drop_table("points")
    op.drop_table("zones")
    op.drop_table("facilities")
