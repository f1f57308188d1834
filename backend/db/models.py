"""SQLAlchemy 2 models of the catalogue. The schema itself changes only through Alembic
migrations in ``migrations/``; these classes must match the latest migration (a test checks)."""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = sa.MetaData(naming_convention=NAMING)


class Facility(Base):
    """A site: greenhouse or indoor/vertical farm."""

    __tablename__ = "facilities"

    id: Mapped[str] = mapped_column(sa.String(64), primary_key=True, comment="stable slug, e.g. nv-desert-40k")
    name: Mapped[str] = mapped_column(sa.String(200))
    kind: Mapped[str] = mapped_column(sa.String(32), comment="greenhouse | indoor | vertical_farm")
    latitude_deg: Mapped[float] = mapped_column(sa.Float)
    longitude_deg: Mapped[float] = mapped_column(sa.Float)
    elevation_m: Mapped[float] = mapped_column(sa.Float)
    timezone: Mapped[str] = mapped_column(sa.String(64))
    climate_zone: Mapped[str] = mapped_column(sa.String(64))
    spec_sha256: Mapped[str | None] = mapped_column(sa.String(64), comment="hash of the spec file registered")
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())

    zones: Mapped[list[Zone]] = relationship(back_populates="facility", cascade="all, delete-orphan")

    __table_args__ = (
        sa.CheckConstraint("kind IN ('greenhouse', 'indoor', 'vertical_farm')", name="kind"),
        sa.CheckConstraint("latitude_deg BETWEEN -90 AND 90", name="latitude"),
        sa.CheckConstraint("longitude_deg BETWEEN -180 AND 180", name="longitude"),
    )


class Zone(Base):
    """A control zone (room, bay, compartment) of a facility."""

    __tablename__ = "zones"

    id: Mapped[int] = mapped_column(sa.Integer, primary_key=True)
    facility_id: Mapped[str] = mapped_column(sa.ForeignKey("facilities.id", ondelete="CASCADE"), index=True)
    key: Mapped[str] = mapped_column(sa.String(64), comment="zone id inside its facility")
    name: Mapped[str] = mapped_column(sa.String(200))
    floor_area_m2: Mapped[float] = mapped_column(sa.Float)
    volume_m3: Mapped[float] = mapped_column(sa.Float)

    facility: Mapped[Facility] = relationship(back_populates="zones")
    points: Mapped[list[Point]] = relationship(back_populates="zone", cascade="all, delete-orphan")

    __table_args__ = (
        sa.UniqueConstraint("facility_id", "key", name="uq_zones_facility_key"),
        sa.CheckConstraint("floor_area_m2 > 0", name="floor_area"),
        sa.CheckConstraint("volume_m3 > 0", name="volume"),
    )


class Point(Base):
    """One measured or commanded value stream of a zone (a sensor channel)."""

    __tablename__ = "points"

    id: Mapped[int] = mapped_column(sa.Integer, primary_key=True)
    zone_id: Mapped[int] = mapped_column(sa.ForeignKey("zones.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(sa.String(64), comment="e.g. air_t_1")
    quantity: Mapped[str] = mapped_column(sa.String(64), comment="e.g. air_temperature")
    unit: Mapped[str] = mapped_column(sa.String(32), comment="UCUM-like unit, e.g. degC, %, ppm")
    sensor: Mapped[str] = mapped_column(sa.String(128), comment="sensor model or type")
    index: Mapped[int] = mapped_column(sa.Integer, comment="position in the zone's packed telemetry array")

    zone: Mapped[Zone] = relationship(back_populates="points")

    __table_args__ = (
        sa.UniqueConstraint("zone_id", "name", name="uq_points_zone_name"),
        sa.UniqueConstraint("zone_id", "index", name="uq_points_zone_index"),
        sa.CheckConstraint('"index" >= 0', name="index"),
    )
from . import models_ingest  # noqa: E402,F401
from . import models_alarms  # noqa: E402,F401
from . import models_registry  # noqa: E402,F401
from . import models_users  # noqa: E402,F401
from . import models_workflow  # noqa: E402,F401
from . import models_twin  # noqa: E402,F401
