"""FastAPI dependency aliases: the engine, an ORM session, and who is asking.

``PrincipalDep`` is the :class:`backend.principal.Principal` of the request: from the
``canopy_session`` cookie that ``POST /api/v1/auth/login`` sets, or from ``Authorization: Bearer
<token>`` (an API token ``cnp_...`` from ``canopy user token``, or a session token); neither is 401.
``require_role(role)`` is a dependency that also checks the principal holds ``role`` on the
request's ``facility_id`` path parameter (on some facility when the path has none): 403 otherwise,
with the :class:`~backend.principal.AccessRefused` message naming the rule::

    @router.post("/facilities/{facility_id}/recipes/{rid}/approve")
    def approve(facility_id: str, principal: Annotated[Principal, require_role("approver")]): ...
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from fastapi.params import Depends as DependsParam
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from ..auth import TOKEN_PREFIX, NotAuthenticated, AuthenticationFailed, session_principal, token_principal
from ..principal import ROLES, Principal

#: Name of the web-session cookie (HttpOnly, SameSite=Strict; Secure over https).
SESSION_COOKIE = "canopy_session"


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


_HOW_TO_LOG_IN = ("not logged in: POST /api/v1/auth/login with {\"name\": ..., \"password\": ...} (sets the "
                  f"{SESSION_COOKIE} cookie), or send 'Authorization: Bearer {TOKEN_PREFIX}...' with a token from "
                  "'canopy user token NAME --name N'")


def get_principal(request: Request, session: SessionDep) -> Principal:
    """The principal of the request's bearer token or session cookie (the header wins when both come)."""
    header = request.headers.get("authorization")
    if header is not None:
        scheme, _, token = header.strip().partition(" ")
        token = token.strip()
        if scheme.lower() != "bearer" or not token:
            raise AuthenticationFailed(f"Authorization: expected 'Bearer <token>', found scheme {scheme!r}"
                                       + ("" if token else " and no token"))
        principal = token_principal(session, token) if token.startswith(TOKEN_PREFIX) \
            else session_principal(session, token)
    else:
        cookie = request.cookies.get(SESSION_COOKIE)
        if not cookie:
            raise NotAuthenticated(_HOW_TO_LOG_IN)
        principal = session_principal(session, cookie)
    session.commit()  # a token's last_used_at
    return principal


PrincipalDep = Annotated[Principal, Depends(get_principal)]


def require_role(role: str, *, action: str | None = None) -> DependsParam:
    """A dependency giving the principal once it holds ``role`` on the path's ``facility_id``.

    Use it as ``Annotated[Principal, require_role("approver")]`` or in ``dependencies=[...]``.
    ``action`` names the action in the refusal (default: ``"<METHOD> <path>"``).
    """
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}; expected one of {', '.join(ROLES)}")

    def check(request: Request, principal: PrincipalDep) -> Principal:
        facility_id = request.path_params.get("facility_id")
        principal.require(role, facility_id, action=action or f"{request.method} {request.url.path}")
        return principal

    return Depends(check)
