"""Engine creation: the one place that decides which PostgreSQL server Canopy talks to."""

from __future__ import annotations

from functools import lru_cache

import sqlalchemy as sa
from sqlalchemy.engine import Engine, make_url

from ..config import Settings, get_settings
from ..errors import DatabaseUnavailable
from . import embedded


def normalise_url(url: str) -> str:
    """Force the psycopg 3 driver on any PostgreSQL URL."""
    u = make_url(url.replace("postgres://", "postgresql://", 1))
    if u.get_backend_name() != "postgresql":
        raise DatabaseUnavailable(f"Canopy needs PostgreSQL; DATABASE_URL names {u.get_backend_name()!r}")
    return u.set(drivername="postgresql+psycopg").render_as_string(hide_password=False)


def ensure_database(admin_url: str, name: str) -> None:
    """Create database ``name`` on the server behind ``admin_url`` when it does not exist."""
    eng = sa.create_engine(admin_url, isolation_level="AUTOCOMMIT", pool_pre_ping=True)
    try:
        with eng.connect() as conn:
            exists = conn.execute(sa.text("SELECT 1 FROM pg_database WHERE datname = :n"), {"n": name}).scalar()
            if not exists:
                conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    finally:
        eng.dispose()


def database_url(settings: Settings | None = None) -> str:
    """The SQLAlchemy URL of the application database, starting the embedded server if needed."""
    settings = settings or get_settings()
    if settings.database_url:
        return normalise_url(settings.database_url)
    uri = embedded.server_uri(settings.pg_dir)
    ensure_database(embedded.to_sqlalchemy_url(uri), embedded.DATABASE_NAME)
    return embedded.to_sqlalchemy_url(uri, database=embedded.DATABASE_NAME)


def make_engine(url: str) -> Engine:
    """An engine with the options Canopy uses everywhere."""
    return sa.create_engine(url, pool_pre_ping=True, pool_size=5, max_overflow=5)


@lru_cache(maxsize=None)
def _cached_engine(url: str) -> Engine:
    # Never evicted: an evicted engine's pooled connections would be closed only by the garbage
    # collector (a ResourceWarning at some unrelated moment). A service uses one URL; a test
    # session a handful.
    return make_engine(url)


def get_engine(settings: Settings | None = None) -> Engine:
    """The process-wide engine for ``settings`` (or the environment's settings)."""
    return _cached_engine(database_url(settings))


def ping(engine: Engine) -> dict:
    """Database status for health checks: never raises."""
    try:
        with engine.connect() as conn:
            version = conn.execute(sa.text("SHOW server_version")).scalar()
        return {"ok": True, "server_version": version}
    except Exception as exc:  # noqa: BLE001 - a health check reports every failure
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}".splitlines()[0]}


def scratch_database(prefix: str, settings: Settings | None = None):
    """A new, migrated database on the configured server (benchmarks, experiments).

    Returns ``(engine, drop)``; call ``drop()`` when done: it disposes the engine and drops the
    database.
    """
    import uuid

    from . import migrate

    url = make_url(database_url(settings))
    name = f"{prefix}_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(url.set(database="postgres"), isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    engine = make_engine(url.set(database=name).render_as_string(hide_password=False))

    def drop() -> None:
        engine.dispose()
        with admin.connect() as c:
            c.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()

    try:
        migrate.upgrade(engine)
    except Exception:
        drop()
        raise
    return engine, drop
