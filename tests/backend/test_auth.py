"""Users, roles and scopes, sessions and API tokens (``backend.auth``) and the auth HTTP routes."""

from __future__ import annotations

import hashlib
from datetime import datetime, timedelta, timezone

import pytest
import sqlalchemy as sa
from argon2 import PasswordHasher
from fastapi import APIRouter
from fastapi.testclient import TestClient
from typing import Annotated

from backend import auth
from backend.api.app import create_app
from backend.api.deps import SESSION_COOKIE, require_role
from backend.db.models import Facility
from backend.db.models_users import ApiToken, User, UserRole, UserSession
from backend.errors import ConfigError, Conflict, NotFound, UnknownFacility
from backend.principal import AccessRefused, Principal

PW = "correct horse battery"


def _facility(session, fid: str) -> None:
    session.add(Facility(id=fid, name=fid, kind="indoor", latitude_deg=36.2, longitude_deg=-115.1,
                         elevation_m=610.0, timezone="UTC", climate_zone="hot-dry"))
    session.flush()


@pytest.fixture
def s(db_session):
    _facility(db_session, "fac-a")
    _facility(db_session, "fac-b")
    return db_session


# ------------------------------------------------------------------ passwords and log-in

def test_password_is_stored_as_argon2id_and_verifies(s):
    user = auth.add_user(s, "alice", PW, [("agronomist", None)])
    stored = s.execute(sa.select(User.password_hash).where(User.id == user.id)).scalar()
    assert stored.startswith("$argon2id$v=19$") and PW not in stored
    assert PasswordHasher().verify(stored, PW)
    p = auth.authenticate(s, "alice", PW)
    assert p == Principal("alice", {"agronomist": None}, via="session")


@pytest.mark.parametrize("case", ["wrong password", "unknown user", "disabled user"])
def test_every_log_in_refusal_is_the_same_message(s, case):
    auth.add_user(s, "alice", PW, [("agronomist", None)])
    name, pw = {"wrong password": ("alice", PW + "x"), "unknown user": ("bob", PW),
                "disabled user": ("alice", PW)}[case]
    if case == "disabled user":
        auth.disable_user(s, "alice")
    with pytest.raises(auth.AuthenticationFailed) as exc:
        auth.authenticate(s, name, pw)
    assert str(exc.value) == "log-in refused: unknown name, wrong password or disabled user"


def test_hash_with_old_parameters_is_replaced_at_log_in(s):
    user = auth.add_user(s, "alice", PW)
    old = PasswordHasher(time_cost=1, memory_cost=8192, parallelism=1).hash(PW)
    user.password_hash = old
    s.flush()
    auth.authenticate(s, "alice", PW)
    new = s.execute(sa.select(User.password_hash).where(User.id == user.id)).scalar()
    assert new != old and not auth.hasher.check_needs_rehash(new)
    assert auth.authenticate(s, "alice", PW).name == "alice"  # the new hash verifies


@pytest.mark.parametrize("name, password, roles, error, words", [
    ("Alice", PW, [], auth.BadUserInput, "name: expected 2-64 characters"),
    ("a", PW, [], auth.BadUserInput, "found 'a'"),
    ("alice", "short", [], auth.BadUserInput, "password: expected 12 to 1024 characters, found 5"),
    ("alice", PW, [("boss", None)], auth.BadUserInput, "role: expected one of agronomist, fleet_manager, approver, admin, found 'boss'"),
    ("alice", PW, [("approver", "nowhere")], UnknownFacility, "unknown facility 'nowhere'; registered: fac-a, fac-b"),
])
def test_add_user_validates_and_stores_nothing(s, name, password, roles, error, words):
    with pytest.raises(error, match=None) as exc:
        auth.add_user(s, name, password, roles)
    assert words in str(exc.value)
    assert s.execute(sa.select(sa.func.count()).select_from(User)).scalar() == 0


def test_duplicate_name_is_a_conflict(s):
    auth.add_user(s, "alice", PW)
    with pytest.raises(Conflict, match="a user called 'alice' exists already"):
        auth.add_user(s, "alice", PW + "2")


# ------------------------------------------------------------------ roles and scopes

def test_approver_on_a_is_refused_on_b_with_the_rule(s):
    auth.add_user(s, "ann", PW, [("approver", "fac-a")])
    p = auth.authenticate(s, "ann", PW)
    p.require("approver", "fac-a", action="approve recipe 7")
    with pytest.raises(AccessRefused) as exc:
        p.require("approver", "fac-b", action="approve recipe 7")
    msg = str(exc.value)
    assert "rule 'role approver required on facility 'fac-b''" in msg and "approver (fac-a)" in msg


def test_admin_is_allowed_everywhere(s):
    auth.add_user(s, "root", PW, [("admin", None)])
    p = auth.principal_for(s, "root")
    for role in ("agronomist", "fleet_manager", "approver", "admin"):
        for fac in ("fac-a", "fac-b"):
            p.require(role, fac, action="anything")


def test_grant_revoke_and_the_principal_follow_user_roles(s):
    auth.add_user(s, "ann", PW, [("agronomist", "fac-a")])
    auth.grant(s, "ann", "agronomist", "fac-b")
    auth.grant(s, "ann", "fleet_manager", None)
    assert auth.principal_for(s, "ann").grants == {"agronomist": frozenset({"fac-a", "fac-b"}), "fleet_manager": None}
    with pytest.raises(Conflict, match="holds agronomist on facility 'fac-b' already"):
        auth.grant(s, "ann", "agronomist", "fac-b")
    auth.revoke(s, "ann", "agronomist", "fac-a")
    with pytest.raises(NotFound, match="does not hold approver on every facility; holds agronomist on facility 'fac-b'"):
        auth.revoke(s, "ann", "approver", None)
    assert auth.principal_for(s, "ann").grants == {"agronomist": frozenset({"fac-b"}), "fleet_manager": None}


def test_parse_role_spec():
    assert auth.parse_role_spec("approver") == ("approver", None)
    assert auth.parse_role_spec("approver:fac-a") == ("approver", "fac-a")
    with pytest.raises(auth.BadUserInput, match="found 'root'"):
        auth.parse_role_spec("root:fac-a")


# ------------------------------------------------------------------ sessions

def test_session_token_is_stored_as_sha256_and_gives_the_principal(s):
    auth.add_user(s, "ann", PW, [("approver", "fac-a")])
    token = auth.open_session(s, auth.authenticate(s, "ann", PW))
    assert len(token) >= 43
    rows = s.execute(sa.select(UserSession.token_sha256)).scalars().all()
    assert rows == [hashlib.sha256(token.encode()).hexdigest()]
    assert auth.session_principal(s, token) == Principal("ann", {"approver": frozenset({"fac-a"})}, via="session")
    assert auth.close_session(s, token) is True
    with pytest.raises(auth.AuthenticationFailed, match="session unknown or closed"):
        auth.session_principal(s, token)


def test_expired_session_is_refused_with_when(s):
    auth.add_user(s, "ann", PW)
    token = auth.open_session(s, "ann", ttl_s=3600)
    past = datetime.now(timezone.utc) - timedelta(seconds=5)
    s.execute(sa.update(UserSession).values(expires_at=past))
    s.expire_all()
    with pytest.raises(auth.AuthenticationFailed, match=r"session expired at 20\d\d-.*log in again"):
        auth.session_principal(s, token)
    with pytest.raises(auth.BadUserInput, match="ttl_s: expected 0 < ttl_s"):
        auth.open_session(s, "ann", ttl_s=0)


def test_disabling_a_user_ends_their_sessions(s):
    auth.add_user(s, "ann", PW)
    token = auth.open_session(s, "ann")
    auth.disable_user(s, "ann")
    with pytest.raises(auth.AuthenticationFailed):
        auth.session_principal(s, token)


# ------------------------------------------------------------------ API tokens

def test_token_principal_records_use_and_revoked_token_is_refused(s):
    auth.add_user(s, "ci", PW, [("fleet_manager", "fac-b")])
    token = auth.make_token(s, "ci", "nightly")
    assert token.startswith("cnp_") and len(token) > 40
    row = s.execute(sa.select(ApiToken)).scalar_one()
    assert row.token_sha256 == hashlib.sha256(token.encode()).hexdigest() and row.last_used_at is None
    p = auth.token_principal(s, token)
    assert p == Principal("ci", {"fleet_manager": frozenset({"fac-b"})}, via="token")
    assert row.last_used_at is not None
    with pytest.raises(Conflict, match="has a token called 'nightly' already"):
        auth.make_token(s, "ci", "nightly")
    auth.revoke_token(s, "ci", "nightly")
    with pytest.raises(auth.AuthenticationFailed, match="API token 'nightly' of user 'ci' was revoked at"):
        auth.token_principal(s, token)
    with pytest.raises(NotFound, match="no unrevoked token called 'nightly'"):
        auth.revoke_token(s, "ci", "nightly")
    assert auth.make_token(s, "ci", "nightly") != token  # the name is free again


def test_unknown_token_and_disabled_owner_are_refused(s):
    auth.add_user(s, "ci", PW)
    token = auth.make_token(s, "ci", "t1")
    with pytest.raises(auth.AuthenticationFailed, match="unknown API token"):
        auth.token_principal(s, token[:-2] + "xx")
    auth.disable_user(s, "ci")
    with pytest.raises(auth.AuthenticationFailed, match="user 'ci' is disabled"):
        auth.token_principal(s, token)


# ------------------------------------------------------------------ demo profile

def test_demo_users_are_made_then_reset_and_refused_outside_demo(s):
    first = auth.ensure_demo_users(s)
    assert [(n, r) for n, _, r in first] == [("demo-agronomist", "agronomist"), ("demo-approver", "approver")]
    for name, password, role in first:
        assert auth.authenticate(s, name, password).grants == {role: None}
    second = auth.ensure_demo_users(s)
    assert s.execute(sa.select(sa.func.count()).select_from(User)).scalar() == 2
    assert s.execute(sa.select(sa.func.count()).select_from(UserRole)).scalar() == 2
    old, new = first[0][1], second[0][1]
    assert old != new
    with pytest.raises(auth.AuthenticationFailed):
        auth.authenticate(s, "demo-agronomist", old)
    assert auth.authenticate(s, "demo-agronomist", new).name == "demo-agronomist"

    auth.check_no_demo_users(s, "demo")  # allowed in the demo profile
    with pytest.raises(ConfigError) as exc:
        auth.check_no_demo_users(s, "production")
    msg = str(exc.value)
    assert "demo-agronomist, demo-approver" in msg and "canopy user disable demo-approver" in msg
    auth.disable_user(s, "demo-agronomist")
    auth.disable_user(s, "demo-approver")
    auth.check_no_demo_users(s, "production")


# ------------------------------------------------------------------ HTTP

@pytest.fixture
def api(committed_engine):
    """An app with one facility-scoped route guarded by require_role, and users ann (approver on
    fac-a) and root (admin); the users are deleted afterwards (committed_engine does not empty users)."""
    from sqlalchemy.orm import Session

    with Session(committed_engine) as s:
        _facility(s, "fac-a")
        _facility(s, "fac-b")
        auth.add_user(s, "t-ann", PW, [("approver", "fac-a")])
        auth.add_user(s, "t-root", PW, [("admin", None)])
        s.commit()
    app = create_app(committed_engine)
    router = APIRouter()

    @router.post("/test/facilities/{facility_id}/approve")
    def approve(facility_id: str, p: Annotated[Principal, require_role("approver", action="approve")]) -> dict:
        return {"by": p.name, "facility": facility_id, "via": p.via}

    app.include_router(router)
    try:
        with TestClient(app) as c:
            yield c
    finally:
        with committed_engine.begin() as conn:
            conn.execute(sa.delete(User).where(User.name.in_(["t-ann", "t-root"])))


def test_login_sets_an_httponly_strict_cookie_and_me_answers(api):
    r = api.post("/api/v1/auth/login", json={"name": "t-ann", "password": PW})
    assert r.status_code == 200, r.text
    assert r.json()["user"] == "t-ann" and r.json()["roles"] == {"approver": ["fac-a"]}
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"{SESSION_COOKIE}=") and "HttpOnly" in cookie and "SameSite=strict" in cookie
    me = api.get("/api/v1/auth/me")
    assert me.status_code == 200 and me.json()["user"] == "t-ann" and me.json()["via"] == "session"

    token = r.cookies[SESSION_COOKIE]
    out = api.post("/api/v1/auth/logout")
    assert out.json() == {"closed": True} and f'{SESSION_COOKIE}=""' in out.headers["set-cookie"]
    assert SESSION_COOKIE not in api.cookies  # the client dropped the cleared cookie
    assert api.get("/api/v1/auth/me").status_code == 401
    api.cookies.set(SESSION_COOKIE, token)  # the old cookie, sent again
    r = api.get("/api/v1/auth/me")
    assert r.status_code == 401 and "session unknown or closed" in r.json()["detail"]


def test_bad_login_is_401_without_cookie(api):
    r = api.post("/api/v1/auth/login", json={"name": "t-ann", "password": PW + "!"})
    assert r.status_code == 401 and r.json()["error"] == "AuthenticationFailed"
    assert "set-cookie" not in r.headers
    assert api.post("/api/v1/auth/login", json={"name": "t-ann"}).status_code == 422


def test_me_without_credentials_is_401_saying_how_to_log_in(api):
    r = api.get("/api/v1/auth/me")
    assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
    assert "POST /api/v1/auth/login" in r.json()["detail"] and "canopy user token" in r.json()["detail"]
    r = api.get("/api/v1/auth/me", headers={"Authorization": "Basic dTpw"})
    assert r.status_code == 401 and "expected 'Bearer <token>', found scheme 'Basic'" in r.json()["detail"]


def test_bearer_token_and_require_role_scope(api, committed_engine):
    from sqlalchemy.orm import Session

    with Session(committed_engine) as s:
        ann, root = auth.make_token(s, "t-ann", "ci"), auth.make_token(s, "t-root", "ci")
        s.commit()
    h = {"Authorization": f"Bearer {ann}"}
    me = api.get("/api/v1/auth/me", headers=h)
    assert me.status_code == 200 and me.json()["via"] == "token" and me.json()["user"] == "t-ann"
    with Session(committed_engine) as s:  # the dependency committed the use
        used = dict(s.execute(sa.select(User.name, ApiToken.last_used_at).join(User, User.id == ApiToken.user_id)).all())
        assert used["t-ann"] is not None and used["t-root"] is None

    ok = api.post("/test/facilities/fac-a/approve", headers=h)
    assert ok.status_code == 200 and ok.json() == {"by": "t-ann", "facility": "fac-a", "via": "token"}
    no = api.post("/test/facilities/fac-b/approve", headers=h)
    assert no.status_code == 403 and no.json()["error"] == "AccessRefused"
    assert "approve: refused by rule 'role approver required on facility 'fac-b''" in no.json()["detail"]
    assert api.post("/test/facilities/fac-b/approve", headers={"Authorization": f"Bearer {root}"}).status_code == 200
    assert api.post("/test/facilities/fac-a/approve").status_code == 401

    with Session(committed_engine) as s:
        auth.revoke_token(s, "t-ann", "ci")
        s.commit()
    r = api.get("/api/v1/auth/me", headers=h)
    assert r.status_code == 401 and "was revoked at" in r.json()["detail"]
