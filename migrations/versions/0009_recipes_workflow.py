"""Recipes, proposals and the L2/L3/L4 workflow, growth cycles, and the hash-chained audit log.

- ``recipe_versions``: every version of every recipe (the validated recipe JSON, its SHA-256).
- ``facility_recipes``: which recipe version a facility runs, from when (the latest row is current).
- ``growth_cycles``: completed cycles with documented outcomes (L4 needs at least three).
- ``proposals``: a change against the version the facility runs now, with its field-by-field diff
  and its state: draft -> simulating -> simulated -> approved | rejected -> deployed -> rolled_back.
- ``recommendations`` (L2) and ``autonomous_actions`` (L3, undoable).
- ``audit_log``: append-only; each entry carries the SHA-256 of the previous entry's hash and its
  own canonical content; a trigger refuses UPDATE, DELETE and TRUNCATE. ``audit_anchors`` records
  head hashes written to the archive.

Revision ID: 0009_recipes_workflow
Revises: 0008_users
Create Date: 2026-12-17
"""
from alembic import op
import sqlalchemy as sa
from sqlalchemy.dialects import postgresql

revision = "0009_recipes_workflow"
down_revision = "0008_users"
branch_labels = None
depends_on = None

PROPOSAL_STATES = "('draft', 'simulating', 'simulated', 'approved', 'rejected', 'deployed', 'rolled_back')"


def upgrade() -> None:
    op.create_table(
        "recipe_versions",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("recipe_id", sa.String(64), nullable=False, comment="the recipe's slug"),
        sa.Column("version", sa.Integer, nullable=False, comment="1, 2, ... per recipe"),
        sa.Column("crop", sa.String(64), nullable=False),
        sa.Column("body", postgresql.JSONB, nullable=False, comment="the validated recipe (twin.spec.Recipe)"),
        sa.Column("body_sha256", sa.String(64), nullable=False),
        sa.Column("created_by", sa.String(64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.CheckConstraint("version >= 1", name=op.f("ck_recipe_versions_version")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_recipe_versions")),
        sa.UniqueConstraint("recipe_id", "version", name="uq_recipe_versions_recipe_version"),
    )
    op.create_table(
        "facility_recipes",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("recipe_version_id", sa.BigInteger, nullable=False),
        sa.Column("assigned_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("assigned_by", sa.String(64), nullable=False),
        sa.Column("reason", sa.Text, nullable=False, server_default=""),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"],
                                name=op.f("fk_facility_recipes_facility_id_facilities"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["recipe_version_id"], ["recipe_versions.id"],
                                name=op.f("fk_facility_recipes_recipe_version_id_recipe_versions")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_facility_recipes")),
    )
    op.create_table(
        "growth_cycles",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("recipe_version_id", sa.BigInteger, nullable=True),
        sa.Column("started_ns", sa.BigInteger, nullable=False, comment="[ns since the Unix epoch]"),
        sa.Column("ended_ns", sa.BigInteger, nullable=True, comment="NULL while the cycle runs"),
        sa.Column("outcome", postgresql.JSONB, nullable=False, server_default="{}",
                  comment="documented outcome (yield, quality, notes); empty = undocumented"),
        sa.CheckConstraint("ended_ns IS NULL OR ended_ns > started_ns", name=op.f("ck_growth_cycles_window")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"],
                                name=op.f("fk_growth_cycles_facility_id_facilities"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["recipe_version_id"], ["recipe_versions.id"],
                                name=op.f("fk_growth_cycles_recipe_version_id_recipe_versions")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_growth_cycles")),
    )
    op.create_table(
        "proposals",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("base_version_id", sa.BigInteger, nullable=False,
                  comment="the recipe version the facility ran when proposed"),
        sa.Column("proposed", postgresql.JSONB, nullable=False, comment="the proposed recipe"),
        sa.Column("diff", postgresql.JSONB, nullable=False, comment="field-by-field changes"),
        sa.Column("autonomy", sa.String(2), nullable=False, server_default="L4"),
        sa.Column("state", sa.String(16), nullable=False, server_default="draft"),
        sa.Column("proposer", sa.String(64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("decided_by", sa.String(64), nullable=True),
        sa.Column("decision_reason", sa.Text, nullable=True),
        sa.Column("deployed_version_id", sa.BigInteger, nullable=True),
        sa.Column("ack", postgresql.JSONB, nullable=True, comment="the edge's acknowledgement"),
        sa.Column("error", sa.Text, nullable=True, comment="why the last simulation or deployment failed"),
        sa.Column("drift", postgresql.JSONB, nullable=True,
                  comment="last drift check after deployment: live KPIs vs the what-if band, offers_rollback"),
        sa.CheckConstraint(f"state IN {PROPOSAL_STATES}", name=op.f("ck_proposals_state")),
        sa.CheckConstraint("autonomy IN ('L2', 'L3', 'L4')", name=op.f("ck_proposals_autonomy")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"],
                                name=op.f("fk_proposals_facility_id_facilities"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["base_version_id"], ["recipe_versions.id"],
                                name=op.f("fk_proposals_base_version_id_recipe_versions")),
        sa.ForeignKeyConstraint(["deployed_version_id"], ["recipe_versions.id"],
                                name=op.f("fk_proposals_deployed_version_id_recipe_versions")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_proposals")),
    )
    op.create_table(
        "recommendations",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("similarity_key", sa.String(200), nullable=False,
                  comment="groups similar proposals (parameter and direction); dismissals lower their rate"),
        sa.Column("change", postgresql.JSONB, nullable=False),
        sa.Column("confidence", sa.Float, nullable=False),
        sa.Column("evidence", postgresql.JSONB, nullable=False, server_default="{}"),
        sa.Column("status", sa.String(16), nullable=False, server_default="open"),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("decided_by", sa.String(64), nullable=True),
        sa.Column("decided_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("scheduled_for", sa.DateTime(timezone=True), nullable=True),
        sa.Column("proposal_id", sa.BigInteger, nullable=True, comment="the draft proposal an accept created"),
        sa.Column("threshold", sa.Float, nullable=False, server_default="0",
                  comment="confidence the recommendation had to reach when it was made (dismissals raise it)"),
        sa.ForeignKeyConstraint(["proposal_id"], ["proposals.id"],
                                name=op.f("fk_recommendations_proposal_id_proposals"), ondelete="SET NULL"),
        sa.CheckConstraint("status IN ('open', 'accepted', 'dismissed', 'scheduled')",
                           name=op.f("ck_recommendations_status")),
        sa.CheckConstraint("confidence >= 0 AND confidence <= 1", name=op.f("ck_recommendations_confidence")),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"],
                                name=op.f("fk_recommendations_facility_id_facilities"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_recommendations")),
    )
    op.create_table(
        "autonomous_actions",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("facility_id", sa.String(64), nullable=False),
        sa.Column("zone_id", sa.String(64), nullable=True),
        sa.Column("t", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("parameter", sa.String(64), nullable=False),
        sa.Column("old_value", sa.Float, nullable=False),
        sa.Column("new_value", sa.Float, nullable=False),
        sa.Column("reason", sa.Text, nullable=False),
        sa.Column("confidence", sa.Float, nullable=False),
        sa.Column("undone_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("undone_by", sa.String(64), nullable=True),
        sa.ForeignKeyConstraint(["facility_id"], ["facilities.id"],
                                name=op.f("fk_autonomous_actions_facility_id_facilities"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_autonomous_actions")),
    )
    op.create_table(
        "audit_log",
        sa.Column("seq", sa.BigInteger, nullable=False, comment="1, 2, ... in append order"),
        sa.Column("t", sa.DateTime(timezone=True), nullable=False),
        sa.Column("actor", sa.String(64), nullable=False, comment="user name, token name or 'system'"),
        sa.Column("kind", sa.String(64), nullable=False, comment="e.g. proposal.created, approval.approved"),
        sa.Column("subject", sa.String(200), nullable=False, comment="e.g. proposal:12, facility:nv-desert"),
        sa.Column("payload", postgresql.JSONB, nullable=False, server_default="{}"),
        sa.Column("prev_hash", sa.String(64), nullable=False),
        sa.Column("hash", sa.String(64), nullable=False),
        sa.PrimaryKeyConstraint("seq", name=op.f("pk_audit_log")),
        sa.UniqueConstraint("hash", name=op.f("uq_audit_log_hash")),
    )
    op.execute(
        """
        CREATE FUNCTION canopy_audit_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN
            RAISE EXCEPTION 'audit_log is append-only: % refused', TG_OP USING ERRCODE = 'insufficient_privilege';
        END $$;
        """
    )
    op.execute("CREATE TRIGGER audit_log_no_update_delete BEFORE UPDATE OR DELETE ON audit_log "
               "FOR EACH ROW EXECUTE FUNCTION canopy_audit_append_only()")
    op.execute("CREATE TRIGGER audit_log_no_truncate BEFORE TRUNCATE ON audit_log "
               "FOR EACH STATEMENT EXECUTE FUNCTION canopy_audit_append_only()")
    op.create_table(
        "audit_anchors",
        sa.Column("id", sa.BigInteger, nullable=False),
        sa.Column("t", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.Column("seq", sa.BigInteger, nullable=False, comment="the head entry anchored"),
        sa.Column("head_hash", sa.String(64), nullable=False),
        sa.Column("archive_key", sa.String(200), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_audit_anchors")),
    )


def downgrade() -> None:
    op.drop_table("audit_anchors")
    op.execute("DROP TRIGGER audit_log_no_truncate ON audit_log")
    op.execute("DROP TRIGGER audit_log_no_update_delete ON audit_log")
    op.drop_table("audit_log")
    op.execute("DROP FUNCTION canopy_audit_append_only()")
    op.drop_table("autonomous_actions")
    op.drop_table("recommendations")
    op.drop_table("proposals")
    op.drop_table("growth_cycles")
    op.drop_table("facility_recipes")
    op.drop_table("recipe_versions")
