"""``canopy user ...`` and the demo-profile guard of ``canopy serve``, on a database of their own.

The commands run through ``typer.testing.CliRunner`` on ``backend.cli_user.app`` (and
``backend.cli.app`` for ``serve``); one test starts ``serve`` as a process in the demo profile and
logs in over HTTP with the password it printed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session
from typer.testing import CliRunner

from backend import auth
from backend.cli import app as canopy_app
from backend.cli_user import app
from backend.config import get_settings
from backend.db import migrate
from backend.db.engine import make_engine
from backend.db.models import Facility
from backend.db.models_users import ApiToken, User

ROOT = Path(__file__).resolve().parents[2]
PW = "correct horse battery"


@pytest.fixture(scope="module")
def users_db(new_database):
    url = new_database()
    eng = make_engine(url)
    migrate.upgrade(eng)
    with Session(eng) as s:
        s.add(Facility(id="fac-a", name="A", kind="indoor", latitude_deg=36.2, longitude_deg=-115.1,
                       elevation_m=610.0, timezone="UTC", climate_zone="hot-dry"))
        s.commit()
    yield url, eng
    eng.dispose()


@pytest.fixture
def db(users_db, monkeypatch):
    """The module's database as DATABASE_URL, emptied of users after each test."""
    url, eng = users_db
    monkeypatch.setenv("DATABASE_URL", url)
    monkeypatch.delenv("CANOPY_PROFILE", raising=False)
    get_settings.cache_clear()
    yield eng
    get_settings.cache_clear()
    with eng.begin() as conn:
        conn.execute(sa.delete(User))


def invoke(*args: str, input: str | None = None, target=app):
    return CliRunner().invoke(target, list(args), input=input)


def words(text: str) -> str:
    """The words of an error, whatever the wrapping and the frame click/rich drew around it."""
    return " ".join(w for w in text.split() if w != "│")


def test_add_list_token_and_revoke(db):
    r = invoke("add", "ann", "--role", "approver:fac-a", "--role", "agronomist", "--password-stdin", input=PW + "\n")
    assert r.exit_code == 0, r.output
    assert "user ann added with approver:fac-a, agronomist" in r.stdout
    with Session(db) as s:
        assert auth.authenticate(s, "ann", PW).grants == {"approver": frozenset({"fac-a"}), "agronomist": None}

    r = invoke("token", "ann", "--name", "ci")
    assert r.exit_code == 0, r.output
    token = r.stdout.strip()
    assert token.startswith("cnp_") and "shown once" in r.stderr
    with Session(db) as s:
        assert auth.token_principal(s, token).via == "token"
        assert s.execute(sa.select(ApiToken.token_sha256)).scalar() == auth.sha256_hex(token)

    r = invoke("list", "--json")
    (ann,) = json.loads(r.stdout)
    assert ann["name"] == "ann" and ann["tokens"] == 1 and not ann["disabled"] and not ann["demo"]
    assert ann["roles"] == [{"role": "agronomist", "facility_id": None}, {"role": "approver", "facility_id": "fac-a"}]
    table = invoke("list").stdout
    assert "ann" in table and "agronomist, approver:fac-a" in table and "1 users" in table

    assert invoke("token-revoke", "ann", "--name", "ci").exit_code == 0
    assert json.loads(invoke("list", "--json").stdout)[0]["tokens"] == 0
    with Session(db) as s, pytest.raises(auth.AuthenticationFailed, match="revoked"):
        auth.token_principal(s, token)


def test_password_is_asked_twice_when_not_on_stdin(db):
    r = invoke("add", "bob", input=f"{PW}\n{PW}\n")
    assert r.exit_code == 0, r.output
    assert "password:" in r.stdout and "Repeat for confirmation" in r.stdout and PW not in r.stdout
    with Session(db) as s:
        assert auth.authenticate(s, "bob", PW).grants == {}
    r = invoke("add", "carl", input=f"{PW}\nsomething else\n")
    assert r.exit_code != 0
    with Session(db) as s:
        assert s.execute(sa.select(User).where(User.name == "carl")).scalar() is None


@pytest.mark.parametrize("args, stdin, expected", [
    (["add", "ann", "--password-stdin"], "short\n", "password: expected 12 to 1024 characters, found 5"),
    (["add", "Ann", "--password-stdin"], PW + "\n", "Invalid value for NAME: expected 2-64 characters"),
    (["add", "ann", "--role", "approver:nowhere", "--password-stdin"], PW + "\n", "unknown facility 'nowhere'"),
    (["add", "ann", "--role", "boss", "--password-stdin"], PW + "\n", "found 'boss'"),
    (["add", "ann", "--password-stdin"], "", "expected the password on the first line of standard input"),
])
def test_bad_add_is_one_error_and_stores_nothing(db, args, stdin, expected):
    r = invoke(*args, input=stdin)
    assert r.exit_code == 2, r.output
    assert expected in words(r.stderr), r.stderr
    assert "Traceback" not in r.output
    with db.connect() as conn:
        assert conn.execute(sa.select(sa.func.count()).select_from(User)).scalar() == 0


def test_grant_revoke_disable_and_duplicate(db):
    assert invoke("add", "ann", "--password-stdin", input=PW + "\n").exit_code == 0
    r = invoke("add", "ann", "--password-stdin", input=PW + "\n")
    assert r.exit_code == 2 and "a user called 'ann' exists already" in r.stderr
    assert invoke("grant", "ann", "--role", "fleet_manager:fac-a").exit_code == 0
    r = invoke("revoke", "ann", "--role", "fleet_manager")
    assert r.exit_code == 2 and "does not hold fleet_manager on every facility" in words(r.stderr)
    assert invoke("revoke", "ann", "--role", "fleet_manager:fac-a").exit_code == 0
    assert invoke("disable", "ann").exit_code == 0
    assert json.loads(invoke("list", "--json").stdout)[0]["disabled"] is True
    with Session(db) as s, pytest.raises(auth.AuthenticationFailed):
        auth.authenticate(s, "ann", PW)
    r = invoke("disable", "nobody")
    assert r.exit_code == 2 and "unknown user 'nobody'" in r.stderr


def test_serve_refuses_to_start_with_enabled_demo_users_outside_demo_profile(db, free_port):
    with Session(db) as s:
        auth.ensure_demo_users(s)
        s.commit()
    r = invoke("serve", "--port", str(free_port()), target=canopy_app)
    assert r.exit_code == 2, r.output
    err = words(r.stderr)
    assert "CANOPY_PROFILE='production' but enabled demo users exist (demo-agronomist, demo-approver" in err
    assert "canopy user disable demo-agronomist" in err
    r = invoke("demo")
    assert r.exit_code == 2 and "demo users are made only with CANOPY_PROFILE=demo" in r.stderr


@pytest.mark.network
@pytest.mark.slow
def test_serve_in_demo_profile_prints_passwords_that_log_in(db, free_port, wait_for, tmp_path):
    port = free_port()
    env = {**os.environ, "CANOPY_PROFILE": "demo", "PYTHONPATH": str(ROOT)}
    log = (tmp_path / "serve.log").open("w")
    proc = subprocess.Popen([sys.executable, "-c", "from backend.cli import main; main()", "serve", "--port", str(port)],
                            env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)

    def up() -> bool:
        try:
            return httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200
        except httpx.TransportError:
            return proc.poll() is not None

    try:
        assert wait_for(up, 30, 0.1) and proc.poll() is None, (tmp_path / "serve.log").read_text()
        lines = [ln.split() for ln in (tmp_path / "serve.log").read_text().splitlines() if "demo-approver" in ln]
        (name, password, *_), = lines
        r = httpx.post(f"http://127.0.0.1:{port}/api/v1/auth/login", json={"name": name, "password": password},
                       timeout=10)
        assert r.status_code == 200 and r.json()["roles"] == {"approver": None}
        me = httpx.get(f"http://127.0.0.1:{port}/api/v1/auth/me", cookies=r.cookies, timeout=10)
        assert me.json()["user"] == "demo-approver"
    finally:
        proc.terminate()
        proc.wait(timeout=15)
        log.close()


def test_profile_setting_is_validated(monkeypatch):
    from backend.config import load_settings
    from backend.errors import ConfigError

    monkeypatch.setenv("CANOPY_PROFILE", "staging")
    with pytest.raises(ConfigError, match=r"CANOPY_PROFILE='staging': expected 'production' or 'demo'"):
        load_settings()
    monkeypatch.setenv("CANOPY_PROFILE", "demo")
    assert load_settings().profile == "demo"
    monkeypatch.delenv("CANOPY_PROFILE")
    assert load_settings().profile == "production"
