"""Users, roles with per-facility scopes, web sessions and API tokens.

Passwords are stored as argon2id hashes (never the password); session and API tokens as the
SHA-256 of the token (the token itself is shown once, when made). A role row with
``facility_id`` NULL grants the role on every facility; otherwise on that facility only.
``demo`` marks the demo profile's users: the service refuses to start outside the demo profile
while an enabled demo user exists.

Revision ID: 0008_users
Revises: 0007_model_registry
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa

revision = "0008_users"
down_revision = "0007_model_registry"
branch_labels = None
depends_on = None

ROLES = "('agronomist', 'fleet_manager', 'approver', 'admin')"


def upgrade() -> None:
    op.create_table(
        "users",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("name", sa.String(64), nullable=False, comment="log-in name"),
        sa.Column("password_hash", sa.String(200), nullable=False, comment="argon2id hash"),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("disabled", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("demo", sa.Boolean, nullable=False, server_default=sa.false(),
                  comment="made by the demo profile with a printed password"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_users")),
        sa.UniqueConstraint("name", name=op.f("uq_users_name")),
    )
    op.create_table(
        "user_roles",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("user_id", sa.BigInteger, nullable=False),
        sa.Column("role", sa.String(32), nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=True, comment="NULL: every facility"),
        sa.CheckConstraint(f"role IN {ROLES}", name=op.f("ck_user_roles_role")),
        sa.ForeignKeyConstraint(["user_id"], ["users.id"], name=op.f("fk_user_roles_user_id_users"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"],
                                name=op.f("fk_user_roles_facility_id_facilities"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_user_roles")),
        sa.UniqueConstraint("user_id", "role", "facility_id", name="uq_user_roles_user_role_facility"),
    )
    op.create_table(
        "user_sessions",
        sa.Column("token_sha256", sa.String(64), nullable=False),
        sa.Column("user_id", sa.BigInteger, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["user_id"], ["users.id"], name=op.f("fk_user_sessions_user_id_users"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("token_sha256", name=op.f("pk_user_sessions")),
    )
    op.create_table(
        "api_tokens",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("user_id", sa.BigInteger, nullable=False),
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("token_sha256", sa.String(64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("last_used_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(["user_id"], ["users.id"], name=op.f("fk_api_tokens_user_id_users"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_api_tokens")),
        sa.UniqueConstraint("token_sha256", name=op.f("uq_api_tokens_token_sha256")),
    )
    # one unrevoked token per (user, name): token-revoke names the token to revoke
    op.create_index("uq_api_tokens_user_name_active", "api_tokens", ["user_id", "name"], unique=True,
                    postgresql_where=sa.text("revoked_at IS NULL"))


def downgrade() -> None:
    op.drop_index("uq_api_tokens_user_name_active", table_name="api_tokens")
    op.drop_table("api_tokens")
    op.drop_table("user_sessions")
    op.drop_table("user_roles")
    op.drop_table("users")
