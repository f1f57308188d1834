"""Log-in, log-out and who am I.

===============================  =========================================================================
``POST /api/v1/auth/login``      body ``{"name", "password"}``; sets the ``canopy_session`` cookie (HttpOnly,
                                 SameSite=Strict, Secure over https, 8 h) and answers ``{user, roles,
                                 expires_at}``; 401 (one message for every refusal)
``POST /api/v1/auth/logout``     ends the cookie's session and clears the cookie (``{"closed": bool}``)
``GET /api/v1/auth/me``          ``{user, roles, via}`` of the cookie or bearer token; 401 without
===============================  =========================================================================

``roles`` maps each role held to the facility ids it is held on, ``null`` meaning every facility.
"""

from __future__ import annotations

from datetime import datetime

from fastapi import APIRouter, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from .. import auth
from ..db.models_users import UserSession
from ..principal import Principal
from .deps import SESSION_COOKIE, PrincipalDep, SessionDep

router = APIRouter(prefix="/api/v1/auth", tags=["auth"])


class LoginBody(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=64, description="log-in name")
    password: str = Field(min_length=1, max_length=auth.MAX_PASSWORD_LENGTH, description="password")


class Me(BaseModel):
    user: str
    roles: dict[str, list[str] | None] = Field(description="role -> facility ids it is held on; null: every facility")
    via: str = Field(description="session | token")
    expires_at: datetime | None = Field(default=None, description="end of the session (log-in only)")


class ErrorResponse(BaseModel):
    detail: str
    error: str


def _me(p: Principal, **extra) -> Me:
    return Me(user=p.name, roles={r: None if s is None else sorted(s) for r, s in sorted(p.grants.items())},
              via=p.via, **extra)


@router.post("/login", response_model=Me, responses={401: {"model": ErrorResponse}},
             summary="Log in: sets the canopy_session cookie")
def login(body: LoginBody, request: Request, response: Response, session: SessionDep) -> Me:
    principal = auth.authenticate(session, body.name, body.password)
    token = auth.open_session(session, principal)
    expires = session.get(UserSession, auth.sha256_hex(token)).expires_at
    session.commit()
    response.set_cookie(SESSION_COOKIE, token, max_age=auth.SESSION_TTL_S, path="/", httponly=True,
                        samesite="strict", secure=request.url.scheme == "https")
    return _me(principal, expires_at=expires)


@router.post("/logout", summary="Log out: ends the cookie's session")
def logout(request: Request, response: Response, session: SessionDep) -> dict:
    token = request.cookies.get(SESSION_COOKIE)
    closed = bool(token) and auth.close_session(session, token)
    session.commit()
    response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict",
                           secure=request.url.scheme == "https")
    return {"closed": closed}


@router.get("/me", response_model=Me, responses={401: {"model": ErrorResponse}}, summary="Who is asking")
def me(principal: PrincipalDep) -> Me:
    return _me(principal)
