"""Registering facility specs in the catalogue."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import sqlalchemy as sa

from backend.catalog import register_file
from backend.db.models import Facility, Point, Zone
from backend.demo import shipped_facilities
from backend.errors import Conflict
from twin.spec import load_facility

CANOPY = shutil.which("canopy", path=str(Path(sys.executable).parent))


@pytest.mark.parametrize("path", shipped_facilities(), ids=lambda p: p.stem)
def test_every_shipped_facility_registers_with_its_points(db_session, path):
    spec = load_facility(path)
    reg = register_file(db_session, path)
    assert reg.created and reg.zones == len(spec.zones)
    for zspec in spec.zones:
        zone = db_session.scalars(sa.select(Zone).where(Zone.facility_id == spec.id, Zone.key == zspec.id)).one()
        names = [p.name for p in sorted(zone.points, key=lambda p: p.index)]
        assert names == [p.point for p in zspec.sensor_points()]
        assert sorted(p.index for p in zone.points) == list(range(len(names)))


def test_same_spec_twice_is_a_no_op(db_session):
    path = shipped_facilities()[0]
    first = register_file(db_session, path)
    again = register_file(db_session, path)
    assert first.created and not again.created
    assert db_session.scalar(sa.select(sa.func.count()).select_from(Facility)) == 1


def test_different_spec_for_same_id_conflicts_and_keeps_the_old_one(db_session, tmp_path):
    path = next(p for p in shipped_facilities() if p.stem == "small-indoor-farm")
    register_file(db_session, path)
    n_points = db_session.scalar(sa.select(sa.func.count()).select_from(Point))
    changed = tmp_path / path.name
    changed.write_text(path.read_text().replace('name = "', 'name = "Renamed ', 1))
    with pytest.raises(Conflict, match="already registered from another spec"):
        register_file(db_session, changed)
    assert db_session.scalar(sa.select(sa.func.count()).select_from(Point)) == n_points
    assert not db_session.get(Facility, "small-indoor-farm").name.startswith("Renamed")
    reg = register_file(db_session, changed, replace=True)
    assert reg.created and db_session.get(Facility, "small-indoor-farm").name.startswith("Renamed")


def test_cli_register_rejects_an_invalid_spec_and_stores_nothing(db_url, engine, tmp_path):
    bad = tmp_path / "bad.toml"
    src = next(p for p in shipped_facilities() if p.stem == "small-indoor-farm").read_text()
    bad.write_text(src.replace("latitude_deg = ", "latitude_deg = 123 #", 1))
    r = subprocess.run([CANOPY, "facility", "register", str(bad)], capture_output=True, text=True,
                       env={**os.environ, "DATABASE_URL": db_url}, timeout=120)
    assert r.returncode == 2
    assert "latitude_deg" in r.stderr and "Traceback" not in r.stderr
    with engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM facilities")).scalar() == 0
