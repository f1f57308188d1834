"""Users, their roles and scopes, and the two ways a request proves who it is: web sessions and API tokens.

Every function takes a SQLAlchemy :class:`~sqlalchemy.orm.Session`, changes rows through it and
flushes; the caller commits (the CLI and the HTTP layer do), so several calls can share one
transaction. What they hand back is a :class:`backend.principal.Principal`, the one object the
workflow checks roles against.

Secrets are never stored:

- passwords as argon2id hashes (``argon2-cffi``'s RFC 9106 "low memory" parameters: t=3, m=64 MiB,
  p=4); a hash made with other parameters is replaced at the next successful log-in;
- session tokens (32 random bytes, URL-safe base64) and API tokens (``cnp_`` + 32 random bytes) as
  the hex SHA-256 of the token: the token itself exists only in the reply that made it.

Log-in failures (unknown user, wrong password, disabled user) are one :class:`AuthenticationFailed`
with one message, and an unknown name costs the same argon2 work as a known one, so neither the
message nor the time tells which.
"""

from __future__ import annotations

import hashlib
import re
import secrets
from collections.abc import Iterable
from datetime import datetime, timedelta, timezone
from functools import lru_cache

import sqlalchemy as sa
from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from sqlalchemy.orm import Session

from .db.models import Facility
from .db.models_users import ApiToken, User, UserRole, UserSession
from .errors import BackendError, ConfigError, Conflict, NotFound, UnknownFacility
from .principal import ROLES, Principal

__all__ = [
    "AuthenticationFailed", "NotAuthenticated", "BadUserInput", "NAME_PATTERN", "MIN_PASSWORD_LENGTH",
    "MAX_PASSWORD_LENGTH", "SESSION_TTL_S", "TOKEN_PREFIX", "DEMO_USERS", "hasher", "hash_password",
    "parse_role_spec", "check_name", "add_user", "get_user", "grant", "revoke", "disable_user", "authenticate",
    "principal_for", "open_session", "session_principal", "close_session", "make_token", "token_principal",
    "revoke_token", "list_users", "ensure_demo_users", "check_no_demo_users", "sha256_hex",
]

#: Log-in names: a lower-case letter, then lower-case letters, digits, ``.``, ``_`` or ``-``; 2-64 characters.
NAME_PATTERN = re.compile(r"[a-z][a-z0-9._-]{1,63}")
MIN_PASSWORD_LENGTH = 12
MAX_PASSWORD_LENGTH = 1024
#: Default lifetime of a web session [s] (8 h: one working shift).
SESSION_TTL_S = 8 * 3600
MAX_SESSION_TTL_S = 30 * 86_400
TOKEN_PREFIX = "cnp_"
TOKEN_NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
#: The demo profile's users and their roles (every facility).
DEMO_USERS = (("demo-agronomist", "agronomist"), ("demo-approver", "approver"))

#: The hasher every password goes through (argon2id; argon2-cffi's default parameters).
hasher = PasswordHasher()


@lru_cache(maxsize=1)
def _dummy_hash() -> str:
    """A hash of nothing anyone knows: verified against when the name is unknown (same argon2 work)."""
    return hasher.hash(secrets.token_urlsafe(16))


class AuthenticationFailed(BackendError, PermissionError):
    """Who is asking could not be established (bad log-in, expired session, revoked token): HTTP 401."""


class NotAuthenticated(AuthenticationFailed):
    """The request carries no session cookie and no bearer token."""


class BadUserInput(BackendError, ValueError):
    """A name, password, role or token name that cannot be accepted; the message names the field."""


def _now() -> datetime:
    return datetime.now(timezone.utc)


def sha256_hex(token: str) -> str:
    """The stored form of a session or API token."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def hash_password(password: str) -> str:
    """The argon2id hash of ``password`` (``$argon2id$v=19$m=...,t=...,p=...$salt$hash``)."""
    return hasher.hash(password)


def check_name(name: object) -> str:
    """``name`` if it is a valid log-in name; :class:`BadUserInput` naming the pattern otherwise."""
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise BadUserInput(f"name: expected 2-64 characters, a lower-case letter then lower-case letters, digits, "
                           f"'.', '_' or '-' (pattern {NAME_PATTERN.pattern}), found {name!r}")
    return name


def _check_password(password: object, *, demo: bool) -> str:
    if not isinstance(password, str):
        raise BadUserInput(f"password: expected a string, found {type(password).__name__}")
    low = 1 if demo else MIN_PASSWORD_LENGTH
    if not low <= len(password) <= MAX_PASSWORD_LENGTH:
        raise BadUserInput(f"password: expected {low} to {MAX_PASSWORD_LENGTH} characters, found {len(password)}")
    return password


def _check_role(role: object) -> str:
    if role not in ROLES:
        raise BadUserInput(f"role: expected one of {', '.join(ROLES)}, found {role!r}")
    return role  # type: ignore[return-value]


def _check_facility(session: Session, facility_id: str | None) -> str | None:
    if facility_id is None:
        return None
    if session.get(Facility, facility_id) is None:
        known = session.execute(sa.select(Facility.id).order_by(Facility.id).limit(20)).scalars().all()
        raise UnknownFacility(f"facility: unknown facility {facility_id!r}; registered: "
                              f"{', '.join(known) if known else 'none (canopy facility register ...)'}")
    return facility_id


def parse_role_spec(spec: str) -> tuple[str, str | None]:
    """``"approver"`` -> ``("approver", None)`` (every facility); ``"approver:nv-1"`` -> ``("approver", "nv-1")``."""
    role, sep, facility = spec.partition(":")
    _check_role(role)
    if sep and not facility:
        raise BadUserInput(f"role: expected ROLE or ROLE:FACILITY, found {spec!r} (empty facility)")
    return role, (facility or None)


def get_user(session: Session, name: str) -> User:
    """The user called ``name``; :class:`NotFound` otherwise."""
    user = session.execute(sa.select(User).where(User.name == name)).scalar_one_or_none()
    if user is None:
        raise NotFound(f"unknown user {name!r} (see canopy user list)")
    return user


def _user(session: Session, user: User | str) -> User:
    return get_user(session, user) if isinstance(user, str) else user


def add_user(session: Session, name: str, password: str, roles: Iterable[tuple[str, str | None]] = (), *,
             demo: bool = False) -> User:
    """Store a new user with ``roles`` (``(role, facility_id or None for every facility)``).

    Raises :class:`BadUserInput` (name pattern, password length: at least
    :data:`MIN_PASSWORD_LENGTH` unless ``demo``, unknown role), :class:`UnknownFacility` and
    :class:`backend.errors.Conflict` (the name is taken). Nothing is stored when it raises.
    """
    check_name(name)
    _check_password(password, demo=demo)
    grants = []
    for role, facility_id in roles:
        _check_role(role)
        _check_facility(session, facility_id)
        if (role, facility_id) not in grants:
            grants.append((role, facility_id))
    if session.execute(sa.select(User.id).where(User.name == name)).scalar() is not None:
        raise Conflict(f"name: a user called {name!r} exists already")
    user = User(name=name, password_hash=hash_password(password), demo=demo, disabled=False)
    session.add(user)
    session.flush()
    session.add_all([UserRole(user_id=user.id, role=r, facility_id=f) for r, f in grants])
    session.flush()
    return user


def _grants(session: Session, user: User) -> list[tuple[str, str | None]]:
    rows = session.execute(sa.select(UserRole.role, UserRole.facility_id).where(UserRole.user_id == user.id)
                           .order_by(UserRole.role, UserRole.facility_id.nulls_first())).all()
    return [(r, f) for r, f in rows]


def _scope_text(role: str, facility_id: str | None) -> str:
    return f"{role} on {'every facility' if facility_id is None else 'facility ' + repr(facility_id)}"


def grant(session: Session, name: str, role: str, facility_id: str | None = None) -> None:
    """Give user ``name`` ``role`` on ``facility_id`` (None: every facility); :class:`Conflict` if held."""
    user = get_user(session, name)
    _check_role(role)
    _check_facility(session, facility_id)
    if (role, facility_id) in _grants(session, user):
        raise Conflict(f"user {name!r} holds {_scope_text(role, facility_id)} already")
    session.add(UserRole(user_id=user.id, role=role, facility_id=facility_id))
    session.flush()


def revoke(session: Session, name: str, role: str, facility_id: str | None = None) -> None:
    """Take ``role`` on ``facility_id`` (None: the every-facility grant) from user ``name``."""
    user = get_user(session, name)
    _check_role(role)
    q = sa.delete(UserRole).where(UserRole.user_id == user.id, UserRole.role == role,
                                  UserRole.facility_id.is_(None) if facility_id is None
                                  else UserRole.facility_id == facility_id)
    if session.execute(q).rowcount == 0:
        held = ", ".join(_scope_text(r, f) for r, f in _grants(session, user)) or "no roles"
        raise NotFound(f"user {name!r} does not hold {_scope_text(role, facility_id)}; holds {held}")
    session.flush()


def disable_user(session: Session, name: str) -> User:
    """Refuse every later log-in, session and token of ``name``; open sessions are closed."""
    user = get_user(session, name)
    user.disabled = True
    session.execute(sa.delete(UserSession).where(UserSession.user_id == user.id))
    session.flush()
    return user


def principal_for(session: Session, user: User | str, *, via: str = "session") -> Principal:
    """The :class:`Principal` of ``user`` with the grants stored in ``user_roles``."""
    user = _user(session, user)
    grants: dict[str, set[str] | None] = {}
    for role, facility_id in _grants(session, user):
        if facility_id is None:
            grants[role] = None
        elif role not in grants or grants[role] is not None:
            grants.setdefault(role, set()).add(facility_id)  # type: ignore[union-attr]
    return Principal(user.name, {r: None if s is None else frozenset(s) for r, s in grants.items()}, via=via)


_LOGIN_REFUSED = "log-in refused: unknown name, wrong password or disabled user"


def authenticate(session: Session, name: str, password: str) -> Principal:
    """The principal of ``name`` if ``password`` is theirs and they are enabled.

    Every refusal is the same :class:`AuthenticationFailed`. A stored hash made with parameters
    other than :data:`hasher`'s is replaced by a new one (flushed; the caller commits).
    """
    user = None
    if isinstance(name, str) and NAME_PATTERN.fullmatch(name):
        user = session.execute(sa.select(User).where(User.name == name)).scalar_one_or_none()
    ok = False
    try:
        ok = hasher.verify(user.password_hash if user is not None else _dummy_hash(), password)
    except (VerifyMismatchError, VerificationError, InvalidHashError, TypeError):
        ok = False
    if not ok or user is None or user.disabled:
        raise AuthenticationFailed(_LOGIN_REFUSED)
    if hasher.check_needs_rehash(user.password_hash):
        user.password_hash = hash_password(password)
        session.flush()
    return principal_for(session, user)


def open_session(session: Session, who: Principal | User | str, ttl_s: float = SESSION_TTL_S) -> str:
    """A new web-session token for ``who`` valid for ``ttl_s`` seconds; only its SHA-256 is stored.

    The user's expired sessions are deleted on the way.
    """
    if not (isinstance(ttl_s, (int, float)) and 0 < ttl_s <= MAX_SESSION_TTL_S):
        raise BadUserInput(f"ttl_s: expected 0 < ttl_s <= {MAX_SESSION_TTL_S} s, found {ttl_s!r}")
    user = _user(session, who.name if isinstance(who, Principal) else who)
    if user.disabled:
        raise AuthenticationFailed(f"user {user.name!r} is disabled")
    now = _now()
    session.execute(sa.delete(UserSession).where(UserSession.user_id == user.id, UserSession.expires_at <= now))
    token = secrets.token_urlsafe(32)
    session.add(UserSession(token_sha256=sha256_hex(token), user_id=user.id, created_at=now,
                            expires_at=now + timedelta(seconds=ttl_s)))
    session.flush()
    return token


def _session_row(session: Session, token: str) -> UserSession | None:
    if not isinstance(token, str) or not token:
        return None
    return session.get(UserSession, sha256_hex(token))


def session_principal(session: Session, token: str) -> Principal:
    """The principal of a web-session token; :class:`AuthenticationFailed` when unknown, expired or disabled."""
    row = _session_row(session, token)
    if row is None:
        raise AuthenticationFailed("session unknown or closed: log in again (POST /api/v1/auth/login)")
    if row.expires_at <= _now():
        raise AuthenticationFailed(f"session expired at {row.expires_at.astimezone(timezone.utc).isoformat()}: "
                                   "log in again (POST /api/v1/auth/login)")
    user = session.get(User, row.user_id)
    if user is None or user.disabled:
        raise AuthenticationFailed(f"user {user.name if user else '?'!r} is disabled")
    return principal_for(session, user, via="session")


def close_session(session: Session, token: str) -> bool:
    """End a web session; whether one was open under ``token``."""
    row = _session_row(session, token)
    if row is None:
        return False
    session.delete(row)
    session.flush()
    return True


def _check_token_name(name: object) -> str:
    if not isinstance(name, str) or not TOKEN_NAME_PATTERN.fullmatch(name):
        raise BadUserInput(f"token name: expected 1-64 letters, digits, '.', '_' or '-' starting with a letter or "
                           f"digit, found {name!r}")
    return name


def make_token(session: Session, user: User | str, name: str) -> str:
    """A new API token ``cnp_...`` called ``name`` for ``user``: shown once, stored as its SHA-256.

    :class:`Conflict` if the user has an unrevoked token of that name.
    """
    user = _user(session, user)
    _check_token_name(name)
    if session.execute(sa.select(ApiToken.id).where(ApiToken.user_id == user.id, ApiToken.name == name,
                                                    ApiToken.revoked_at.is_(None))).scalar() is not None:
        raise Conflict(f"user {user.name!r} has a token called {name!r} already (revoke it first: "
                       f"canopy user token-revoke {user.name} --name {name})")
    token = TOKEN_PREFIX + secrets.token_urlsafe(32)
    session.add(ApiToken(user_id=user.id, name=name, token_sha256=sha256_hex(token), created_at=_now()))
    session.flush()
    return token


def token_principal(session: Session, token: str) -> Principal:
    """The principal (``via="token"``) of an API token; records its use in ``last_used_at``.

    :class:`AuthenticationFailed` when the token is unknown, revoked or its user disabled.
    """
    row = None
    if isinstance(token, str) and token.startswith(TOKEN_PREFIX):
        row = session.execute(sa.select(ApiToken).where(ApiToken.token_sha256 == sha256_hex(token))).scalar()
    if row is None:
        raise AuthenticationFailed(f"unknown API token (expected {TOKEN_PREFIX}... as printed by "
                                   "'canopy user token NAME --name N')")
    user = session.get(User, row.user_id)
    if row.revoked_at is not None:
        raise AuthenticationFailed(f"API token {row.name!r} of user {user.name!r} was revoked at "
                                   f"{row.revoked_at.astimezone(timezone.utc).isoformat()}")
    if user.disabled:
        raise AuthenticationFailed(f"user {user.name!r} is disabled")
    row.last_used_at = _now()
    session.flush()
    return principal_for(session, user, via="token")


def revoke_token(session: Session, user: User | str, name: str) -> None:
    """Revoke ``user``'s unrevoked token called ``name``; :class:`NotFound` if there is none."""
    user = _user(session, user)
    row = session.execute(sa.select(ApiToken).where(ApiToken.user_id == user.id, ApiToken.name == name,
                                                    ApiToken.revoked_at.is_(None))).scalar()
    if row is None:
        active = session.execute(sa.select(ApiToken.name).where(ApiToken.user_id == user.id,
                                                                ApiToken.revoked_at.is_(None))
                                 .order_by(ApiToken.name)).scalars().all()
        raise NotFound(f"user {user.name!r} has no unrevoked token called {name!r}; unrevoked: "
                       f"{', '.join(active) if active else 'none'}")
    row.revoked_at = _now()
    session.flush()


def list_users(session: Session) -> list[dict]:
    """Every user: name, roles (``[{"role", "facility_id"}]``, None = every facility), disabled, demo,
    tokens (unrevoked API tokens), created_at."""
    users = session.execute(sa.select(User).order_by(User.name)).scalars().all()
    tokens = dict(session.execute(sa.select(ApiToken.user_id, sa.func.count()).where(ApiToken.revoked_at.is_(None))
                                  .group_by(ApiToken.user_id)).all())
    return [{"name": u.name, "roles": [{"role": r, "facility_id": f} for r, f in _grants(session, u)],
             "disabled": u.disabled, "demo": u.demo, "tokens": int(tokens.get(u.id, 0)),
             "created_at": u.created_at.isoformat() if u.created_at else None} for u in users]


def ensure_demo_users(session: Session) -> list[tuple[str, str, str]]:
    """Create (or reset) the demo profile's users with fresh random passwords.

    Returns ``[(name, password, role)]`` for the caller to print. A demo user that exists gets a
    new password, is enabled again and holds its role on every facility.
    """
    out = []
    for name, role in DEMO_USERS:
        password = secrets.token_urlsafe(12)
        user = session.execute(sa.select(User).where(User.name == name)).scalar_one_or_none()
        if user is None:
            add_user(session, name, password, [(role, None)], demo=True)
        else:
            user.password_hash = hash_password(password)
            user.disabled = False
            user.demo = True
            session.flush()
            if (role, None) not in _grants(session, user):
                grant(session, name, role, None)
        out.append((name, password, role))
    return out


def check_no_demo_users(session: Session, profile: str | None = None) -> None:
    """Outside the demo profile, refuse (``ConfigError``) while an enabled demo user exists.

    ``profile`` defaults to ``CANOPY_PROFILE`` (``backend.config.get_settings().profile``).
    """
    if profile is None:
        from .config import get_settings

        profile = get_settings().profile
    if profile == "demo":
        return
    names = session.execute(sa.select(User.name).where(User.demo.is_(True), User.disabled.is_(False))
                            .order_by(User.name)).scalars().all()
    if names:
        how = "; ".join(f"canopy user disable {n}" for n in names)
        raise ConfigError(f"CANOPY_PROFILE={profile!r} but enabled demo users exist ({', '.join(names)}; made by the "
                          f"demo profile, their passwords were printed): disable them ({how}) or set CANOPY_PROFILE=demo")
