"""Users, roles, sessions and API tokens (migration ``0008_users``)."""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.orm import Mapped, mapped_column

from .models import Base

ROLES = ("agronomist", "fleet_manager", "approver", "admin")


class User(Base):
    __tablename__ = "users"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    name: Mapped[str] = mapped_column(sa.String(64), unique=True, comment="log-in name")
    password_hash: Mapped[str] = mapped_column(sa.String(200), comment="argon2id hash")
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    disabled: Mapped[bool] = mapped_column(sa.Boolean, server_default=sa.false())
    demo: Mapped[bool] = mapped_column(sa.Boolean, server_default=sa.false(),
                                       comment="made by the demo profile with a printed password")


class UserRole(Base):
    __tablename__ = "user_roles"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    user_id: Mapped[int] = mapped_column(sa.BigInteger, sa.ForeignKey("users.id", ondelete="CASCADE"))
    role: Mapped[str] = mapped_column(sa.String(32))
    facility_id: Mapped[str | None] = mapped_column(sa.String(64), sa.ForeignKey("facilities.id", ondelete="CASCADE"),
                                                    comment="NULL: every facility")

    __table_args__ = (
        sa.CheckConstraint("role IN ('agronomist', 'fleet_manager', 'approver', 'admin')", name="role"),
        sa.UniqueConstraint("user_id", "role", "facility_id", name="uq_user_roles_user_role_facility"),
    )


class UserSession(Base):
    __tablename__ = "user_sessions"

    token_sha256: Mapped[str] = mapped_column(sa.String(64), primary_key=True)
    user_id: Mapped[int] = mapped_column(sa.BigInteger, sa.ForeignKey("users.id", ondelete="CASCADE"))
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    expires_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True))


class ApiToken(Base):
    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    user_id: Mapped[int] = mapped_column(sa.BigInteger, sa.ForeignKey("users.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(sa.String(64))
    token_sha256: Mapped[str] = mapped_column(sa.String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    revoked_at: Mapped[datetime | None] = mapped_column(sa.DateTime(timezone=True))
    last_used_at: Mapped[datetime | None] = mapped_column(sa.DateTime(timezone=True))

    __table_args__ = (
        # one unrevoked token per (user, name): `canopy user token-revoke NAME --name N` names one token
        sa.Index("uq_api_tokens_user_name_active", "user_id", "name", unique=True,
                 postgresql_where=sa.text("revoked_at IS NULL")),
    )
