"""Migration 0002 (ingest tables) on a real PostgreSQL server."""

from __future__ import annotations

import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from backend.db import migrate
from backend.db.engine import make_engine
from backend.db.models import Base
from backend.db.models_ingest import INGEST_TABLES


def test_ingest_tables_match_models(engine):
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diff == []
    names = set(sa.inspect(engine).get_table_names())
    assert set(INGEST_TABLES) <= names


def test_rollup_tables_are_range_partitioned_on_bucket(engine):
    with engine.connect() as conn:
        rows = conn.execute(sa.text(
            "SELECT c.relname, p.partstrat, a.attname FROM pg_partitioned_table p "
            "JOIN pg_class c ON c.oid = p.partrelid "
            "JOIN pg_attribute a ON a.attrelid = c.oid AND a.attnum = p.partattrs[0] ORDER BY c.relname")).all()
        timescale = conn.execute(sa.text("SELECT 1 FROM pg_extension WHERE extname='timescaledb'")).scalar()
    if not timescale:
        assert [tuple(r) for r in rows] == [("rollup_15m", "r", "bucket"), ("rollup_1h", "r", "bucket"),
                                            ("rollup_1m", "r", "bucket")]


def test_ingest_migration_downgrades_to_catalogue(new_database):
    eng = make_engine(new_database())
    try:
        migrate.upgrade(eng)
        assert migrate.current_revision(eng) == migrate.head_revision()
        cfg = migrate.alembic_config(eng)
        with eng.begin() as conn:
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "0001_catalogue")
        insp = sa.inspect(eng)
        assert not insp.has_table("archive_objects") and not insp.has_table("rollup_1m")
        assert insp.has_table("points")
        with eng.connect() as conn:
            assert conn.execute(sa.text("SELECT 1 FROM pg_namespace WHERE nspname='rollup_parts'")).scalar() is None
    finally:
        eng.dispose()
