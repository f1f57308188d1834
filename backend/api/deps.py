"""FastAPI dependency aliases."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session


def get_engine_dep(request: Request) -> Engine:
    return request.app.state.engine


def get_session(request: Request) -> Iterator[Session]:
    with Session(request.app.state.engine) as session:
        yield session


#: Largest id of the catalogue's integer (PostgreSQL ``integer``) keys; no row has a larger one.
INT4_MAX = 2**31 - 1


def id_in_range(value: int) -> bool:
    """Whether ``value`` can be the id of a stored row (1..``INT4_MAX``): one that cannot is
    answered 404 without asking the database (which would refuse to compare it)."""
    return 1 <= value <= INT4_MAX


EngineDep = Annotated[Engine, Depends(get_engine_dep)]
SessionDep = Annotated[Session, Depends(get_session)]
