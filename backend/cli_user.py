"""``canopy user ...``: users, their roles and scopes, API tokens, the demo users.

The operator at this command line acts on the database directly (like its owner): no log-in.
A role is ``ROLE`` (every facility) or ``ROLE:FACILITY`` (that facility only); roles are
agronomist, fleet_manager, approver, admin. A password is never an argument: it is asked twice
(hidden) or read from the first line of standard input with ``--password-stdin``. Errors a user
can cause (bad name, short password, unknown role or facility, duplicate) print one red line and
exit with status 2; nothing is stored then.
"""

from __future__ import annotations

import json
import sys

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from .cli_common import err_console, fail, migrated_session

app = typer.Typer(help="Users: roles with facility scopes, API tokens, the demo users.", no_args_is_help=True)
console = Console(soft_wrap=True)

ROLE_HELP = "ROLE or ROLE:FACILITY (agronomist, fleet_manager, approver, admin); repeatable"


def _roles(specs: list[str] | None) -> list[tuple[str, str | None]]:
    from .auth import BadUserInput, parse_role_spec

    out = []
    for spec in specs or []:
        try:
            out.append(parse_role_spec(spec))
        except BadUserInput as exc:
            raise typer.BadParameter(str(exc).removeprefix("role: "), param_hint="--role") from exc
    return out


def _one_role(spec: str) -> tuple[str, str | None]:
    return _roles([spec])[0]


def _read_password(from_stdin: bool) -> str:
    if from_stdin:
        line = sys.stdin.readline()
        if not line:
            raise typer.BadParameter("expected the password on the first line of standard input, found nothing",
                                     param_hint="--password-stdin")
        return line.rstrip("\r\n")
    return typer.prompt("password", hide_input=True, confirmation_prompt=True)


def _scope(role: str, facility: str | None) -> str:
    return role if facility is None else f"{role}:{facility}"


@app.command()
def add(
    name: str = typer.Argument(..., help="log-in name: a lower-case letter, then a-z 0-9 . _ - (2-64 characters)"),
    role: list[str] = typer.Option(None, "--role", help=ROLE_HELP),
    password_stdin: bool = typer.Option(False, "--password-stdin",
                                        help="read the password from the first line of standard input"),
) -> None:
    """Add a user (the password is asked twice, hidden, unless --password-stdin)."""
    from . import auth

    try:
        auth.check_name(name)  # before asking for a password
    except auth.BadUserInput as exc:
        raise typer.BadParameter(str(exc).removeprefix("name: "), param_hint="NAME") from exc
    roles = _roles(role)
    password = _read_password(password_stdin)
    with migrated_session(commit=True) as s:
        auth.add_user(s, name, password, roles)
    held = ", ".join(_scope(r, f) for r, f in roles) or "no roles"
    console.print(escape(f"user {name} added with {held}"), highlight=False)


@app.command("list")
def list_(as_json: bool = typer.Option(False, "--json", help="print a JSON list")) -> None:
    """List users: roles with scopes, disabled, demo, unrevoked API tokens."""
    from . import auth

    with migrated_session(commit=True) as s:
        users = auth.list_users(s)
    if as_json:
        print(json.dumps(users))
        return
    table = Table("name", "roles", "disabled", "demo", "tokens")
    for u in users:
        table.add_row(u["name"], escape(", ".join(_scope(r["role"], r["facility_id"]) for r in u["roles"]) or "-"),
                      "yes" if u["disabled"] else "no", "yes" if u["demo"] else "no", str(u["tokens"]))
    console.print(table)
    console.print(f"{len(users)} users")


@app.command("grant")
def grant_(name: str = typer.Argument(..., help="user name"),
           role: str = typer.Option(..., "--role", help="ROLE or ROLE:FACILITY")) -> None:
    """Give a user a role (on every facility, or on one)."""
    from . import auth

    r, f = _one_role(role)
    with migrated_session(commit=True) as s:
        auth.grant(s, name, r, f)
    console.print(escape(f"user {name} now holds {_scope(r, f)}"), highlight=False)


@app.command("revoke")
def revoke_(name: str = typer.Argument(..., help="user name"),
            role: str = typer.Option(..., "--role", help="ROLE or ROLE:FACILITY, exactly as granted")) -> None:
    """Take a role (as granted: ROLE for the every-facility grant, ROLE:FACILITY for one) from a user."""
    from . import auth

    r, f = _one_role(role)
    with migrated_session(commit=True) as s:
        auth.revoke(s, name, r, f)
    console.print(escape(f"user {name} no longer holds {_scope(r, f)}"), highlight=False)


@app.command()
def disable(name: str = typer.Argument(..., help="user name")) -> None:
    """Disable a user: log-ins, sessions and API tokens are refused from now on."""
    from . import auth

    with migrated_session(commit=True) as s:
        auth.disable_user(s, name)
    console.print(escape(f"user {name} disabled"), highlight=False)


@app.command()
def token(name: str = typer.Argument(..., help="user name"),
          token_name: str = typer.Option(..., "--name", help="what the token is for, e.g. ci, grafana")) -> None:
    """Make an API token (Authorization: Bearer ...); it is printed once and cannot be shown again."""
    from . import auth

    with migrated_session(commit=True) as s:
        value = auth.make_token(s, name, token_name)
    err_console.print(escape(f"API token {token_name!r} of {name} (shown once; store it now):"), highlight=False)
    print(value)


@app.command("token-revoke")
def token_revoke(name: str = typer.Argument(..., help="user name"),
                 token_name: str = typer.Option(..., "--name", help="the token's name")) -> None:
    """Revoke an API token; requests carrying it are refused from now on."""
    from . import auth

    with migrated_session(commit=True) as s:
        auth.revoke_token(s, name, token_name)
    console.print(escape(f"API token {token_name!r} of {name} revoked"), highlight=False)


@app.command()
def demo() -> None:
    """Make (or reset) the demo users with new random passwords and print them (CANOPY_PROFILE=demo only)."""
    from . import auth
    from .config import get_settings

    profile = get_settings().profile
    if profile != "demo":
        fail(f"CANOPY_PROFILE={profile!r}: demo users are made only with CANOPY_PROFILE=demo")
    with migrated_session(commit=True) as s:
        users = auth.ensure_demo_users(s)
    for name, password, role in users:
        print(f"{name}\t{password}\t{role} (every facility)")


if __name__ == "__main__":
    app()
