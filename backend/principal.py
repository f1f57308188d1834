"""Who is asking, and the one place that decides whether a role allows an action on a facility.

A :class:`Principal` is built by ``backend.auth`` from a web session or an API token (or by the
CLI for the local operator) and handed to every workflow function; each refusal is an
:class:`AccessRefused` whose message names the rule that refused it.

Roles (``backend.db.models_users.ROLES``):

- ``agronomist``: edits recipes, proposes changes, launches what-if runs and calibrations;
- ``fleet_manager``: reads every page of the facilities in scope, compares sites;
- ``approver``: decides L4 proposals (never their own), deploys and rolls back;
- ``admin``: manages users and tokens; holds every other role on every facility.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .errors import BackendError

ROLES = ("agronomist", "fleet_manager", "approver", "admin")

__all__ = ["ROLES", "AccessRefused", "Principal", "LOCAL_OPERATOR"]


class AccessRefused(BackendError, PermissionError):
    """The principal's roles or scopes do not allow the action; the message names the rule."""


@dataclass(frozen=True)
class Principal:
    """A user (or a user's API token) with roles, each on every facility or on some.

    ``grants`` maps a role to the facility ids it is held on; ``None`` means every facility.
    """

    name: str
    grants: dict[str, frozenset[str] | None] = field(default_factory=dict)
    via: str = "session"  # session | token | local

    def has(self, role: str, facility_id: str | None = None) -> bool:
        """Whether the principal holds ``role`` (on ``facility_id`` when given); admin holds all."""
        for r in (role, "admin"):
            if r in self.grants:
                scope = self.grants[r]
                if scope is None or facility_id is None or facility_id in scope:
                    return True
        return False

    def require(self, role: str, facility_id: str | None = None, *, action: str) -> None:
        """Raise :class:`AccessRefused` unless the principal holds ``role`` on ``facility_id``."""
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r}; expected one of {', '.join(ROLES)}")
        if self.has(role, facility_id):
            return
        where = f" on facility {facility_id!r}" if facility_id else ""
        held = ", ".join(f"{r} ({'all facilities' if s is None else ', '.join(sorted(s)) or 'none'})"
                         for r, s in sorted(self.grants.items())) or "no roles"
        raise AccessRefused(f"{action}: refused by rule 'role {role} required{where}': "
                            f"user {self.name!r} holds {held}")


LOCAL_OPERATOR = Principal("local-operator", {"admin": None}, via="local")
"""The operator at the machine's own CLI (trusted like the database owner)."""
