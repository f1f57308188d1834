"""The catalogue schema on a real PostgreSQL server."""

from __future__ import annotations

import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy.exc import IntegrityError

from backend.db import migrate
from backend.db.engine import make_engine, ping
from backend.db.models import Base, Facility, Point, Zone
from backend.errors import DatabaseNotMigrated


def _facility(**kw) -> Facility:
    base = dict(id="nv-desert", name="Nevada desert", kind="indoor", latitude_deg=36.2, longitude_deg=-115.1,
                elevation_m=610.0, timezone="America/Los_Angeles", climate_zone="hot-dry")
    base.update(kw)
    return Facility(**base)


def test_server_is_real_postgresql(engine):
    info = ping(engine)
    assert info["ok"], info
    assert int(info["server_version"].split(".")[0]) >= 14


def test_migrated_to_head(engine):
    head = migrate.head_revision()
    assert migrate.current_revision(engine) == head
    assert migrate.check_migrated(engine) == head


def test_models_match_migrations(engine):
    """The ORM models and the migrated schema agree (no pending autogenerate diff)."""
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diff == []


def test_unmigrated_database_is_refused_with_the_command_to_run(new_database):
    eng = make_engine(new_database())
    try:
        with pytest.raises(DatabaseNotMigrated, match=r"no Canopy schema.*run `canopy db upgrade`"):
            migrate.check_migrated(eng)
    finally:
        eng.dispose()


def test_upgrade_downgrade_round_trip(new_database):
    eng = make_engine(new_database())
    try:
        head = migrate.head_revision()
        assert migrate.upgrade(eng) == (None, head)
        assert migrate.upgrade(eng) == (head, head)  # idempotent
        cfg = migrate.alembic_config(eng)
        from alembic import command

        with eng.begin() as conn:
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "base")
        assert migrate.current_revision(eng) is None
        assert not sa.inspect(eng).has_table("facilities")
    finally:
        eng.dispose()


def test_catalogue_round_trip(db_session):
    fac = _facility()
    zone = Zone(key="flower-1", name="Flower room 1", floor_area_m2=120.0, volume_m3=480.0)
    zone.points = [Point(name="air_t_1", quantity="air_temperature", unit="degC", sensor="aspirated station", index=0),
                   Point(name="air_rh_1", quantity="relative_humidity", unit="%", sensor="aspirated station", index=1)]
    fac.zones.append(zone)
    db_session.add(fac)
    db_session.commit()
    got = db_session.scalars(sa.select(Point).join(Zone).where(Zone.facility_id == "nv-desert").order_by(Point.index)).all()
    assert [p.name for p in got] == ["air_t_1", "air_rh_1"]


@pytest.mark.parametrize(
    "bad, constraint",
    [
        (dict(kind="barn"), "ck_facilities_kind"),
        (dict(latitude_deg=95.0), "ck_facilities_latitude"),
    ],
)
def test_facility_constraints(db_session, bad, constraint):
    db_session.add(_facility(**bad))
    with pytest.raises(IntegrityError, match=constraint):
        db_session.flush()


def test_zone_and_point_constraints(db_session):
    fac = _facility()
    fac.zones.append(Zone(key="z", name="z", floor_area_m2=-1.0, volume_m3=10.0))
    db_session.add(fac)
    with pytest.raises(IntegrityError, match="ck_zones_floor_area"):
        db_session.flush()


def test_duplicate_point_name_rejected(db_session):
    fac = _facility()
    zone = Zone(key="z", name="z", floor_area_m2=10.0, volume_m3=30.0)
    zone.points = [Point(name="co2_1", quantity="co2", unit="ppm", sensor="NDIR", index=0),
                   Point(name="co2_1", quantity="co2", unit="ppm", sensor="NDIR", index=1)]
    fac.zones.append(zone)
    db_session.add(fac)
    with pytest.raises(IntegrityError, match="uq_points_zone_name"):
        db_session.flush()


def test_rolled_back_session_leaves_nothing_behind(engine, db_session):
    db_session.add(_facility(id="only-inside-the-test"))
    db_session.commit()  # a savepoint release inside the outer transaction
    with engine.connect() as other:
        assert other.execute(sa.text("SELECT count(*) FROM facilities WHERE id = 'only-inside-the-test'")).scalar() == 0
