"""What every ``canopy`` command on the database shares: the migrated engine or an ORM session on
it, and the one way a backend error reaches the user (one red line on stderr, exit status 2).

- :func:`checked_engine`: the settings' engine, refused (:class:`backend.errors.DatabaseNotMigrated`)
  unless its schema is current; for commands that map errors themselves.
- :func:`backend_errors`: a block whose :class:`backend.errors.BackendError` becomes
  :func:`fail`'s red line and exit status 2.
- :func:`migrated_engine` / :func:`migrated_session`: both together, as context managers.
- :func:`fail`: print ``error: MESSAGE`` (markup in the message is text) and exit.
- :func:`iso_time`: an ISO 8601 option value as an aware time (naive = UTC), or the option's
  usage error.

The database modules are imported inside the functions, so that ``canopy --help`` and the
commands that never touch the database do not pay for SQLAlchemy.
"""

from __future__ import annotations

from contextlib import contextmanager
from datetime import datetime, timezone
from typing import TYPE_CHECKING, Iterator, NoReturn

import typer
from rich.console import Console
from rich.markup import escape

if TYPE_CHECKING:
    from sqlalchemy.engine import Engine
    from sqlalchemy.orm import Session

__all__ = ["err_console", "fail", "checked_engine", "backend_errors", "migrated_engine", "migrated_session",
           "iso_time"]

err_console = Console(stderr=True, soft_wrap=True)
"""stderr; ``soft_wrap``: an error stays one line whatever the terminal's width."""


def fail(message: str, *, cause: BaseException | None = None, code: int = 2) -> NoReturn:
    """Print ``error: MESSAGE`` in red on stderr (the message's brackets are text, not markup) and
    exit with ``code`` (``cause``: the exception it reports, kept as the exit's ``__cause__``)."""
    err_console.print(f"[red]error:[/red] {escape(message)}")
    raise typer.Exit(code) from cause


def checked_engine() -> Engine:
    """The settings' engine; :class:`backend.errors.DatabaseNotMigrated` (naming ``canopy db
    upgrade``) unless the schema is at the code's revision."""
    from .db import migrate
    from .db.engine import get_engine

    engine = get_engine()
    migrate.check_migrated(engine)
    return engine


@contextmanager
def backend_errors() -> Iterator[None]:
    """A :class:`backend.errors.BackendError` raised inside the block is printed by :func:`fail`
    (exit status 2); anything else passes through."""
    from .errors import BackendError

    try:
        yield
    except BackendError as exc:
        fail(str(exc), cause=exc)


@contextmanager
def migrated_engine() -> Iterator[Engine]:
    """:func:`checked_engine` for the block; backend errors inside it become one red line and exit 2."""
    with backend_errors():
        yield checked_engine()


@contextmanager
def migrated_session(*, commit: bool = False) -> Iterator[Session]:
    """An ORM session on :func:`checked_engine` for the block, committed at its end when ``commit``;
    backend errors inside it become one red line and exit 2 (nothing is committed then)."""
    from sqlalchemy.orm import Session

    with backend_errors(), Session(checked_engine()) as session:
        yield session
        if commit:
            session.commit()


def iso_time(text: str, param: str, *, example: str = "2025-06-02T00:00:00Z") -> datetime:
    """``text`` (ISO 8601; without an offset it is UTC) as an aware time; a :class:`typer.BadParameter`
    on ``param`` (e.g. ``--from``) that shows ``example`` when it is not one."""
    try:
        dt = datetime.fromisoformat(text)
    except ValueError as exc:
        raise typer.BadParameter(f"expected an ISO 8601 time such as {example}, found {text!r}",
                                 param_hint=param) from exc
    return dt if dt.tzinfo is not None else dt.replace(tzinfo=timezone.utc)
