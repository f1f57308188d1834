"""Recipes, proposals, L2/L3 records, growth cycles and the audit log (migration
``0009_recipes_workflow``)."""

from __future__ import annotations

from datetime import datetime

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql
from sqlalchemy.orm import Mapped, mapped_column

from .models import Base

PROPOSAL_STATES = ("draft", "simulating", "simulated", "approved", "rejected", "deployed", "rolled_back")
_FAC = "facilities.id"


class RecipeVersion(Base):
    __tablename__ = "recipe_versions"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    recipe_id: Mapped[str] = mapped_column(sa.String(64), comment="the recipe's slug")
    version: Mapped[int] = mapped_column(sa.Integer, comment="1, 2, ... per recipe")
    crop: Mapped[str] = mapped_column(sa.String(64))
    body: Mapped[dict] = mapped_column(postgresql.JSONB, comment="the validated recipe (twin.spec.Recipe)")
    body_sha256: Mapped[str] = mapped_column(sa.String(64))
    created_by: Mapped[str] = mapped_column(sa.String(64))
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())

    __table_args__ = (
        sa.CheckConstraint("version >= 1", name="version"),
        sa.UniqueConstraint("recipe_id", "version", name="uq_recipe_versions_recipe_version"),
    )


class FacilityRecipe(Base):
    __tablename__ = "facility_recipes"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    facility_id: Mapped[str] = mapped_column(sa.String(64), sa.ForeignKey(_FAC, ondelete="CASCADE"))
    recipe_version_id: Mapped[int] = mapped_column(sa.BigInteger, sa.ForeignKey("recipe_versions.id"))
    assigned_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    assigned_by: Mapped[str] = mapped_column(sa.String(64))
    reason: Mapped[str] = mapped_column(sa.Text, server_default="")


class GrowthCycle(Base):
    __tablename__ = "growth_cycles"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    facility_id: Mapped[str] = mapped_column(sa.String(64), sa.ForeignKey(_FAC, ondelete="CASCADE"))
    recipe_version_id: Mapped[int | None] = mapped_column(sa.BigInteger, sa.ForeignKey("recipe_versions.id"))
    started_ns: Mapped[int] = mapped_column(sa.BigInteger, comment="[ns since the Unix epoch]")
    ended_ns: Mapped[int | None] = mapped_column(sa.BigInteger, comment="NULL while the cycle runs")
    outcome: Mapped[dict] = mapped_column(postgresql.JSONB, server_default="{}",
                                          comment="documented outcome (yield, quality, notes); empty = undocumented")

    __table_args__ = (sa.CheckConstraint("ended_ns IS NULL OR ended_ns > started_ns", name="window"),)


class Proposal(Base):
    __tablename__ = "proposals"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    facility_id: Mapped[str] = mapped_column(sa.String(64), sa.ForeignKey(_FAC, ondelete="CASCADE"))
    base_version_id: Mapped[int] = mapped_column(sa.BigInteger, sa.ForeignKey("recipe_versions.id"),
                                                 comment="the recipe version the facility ran when proposed")
    proposed: Mapped[dict] = mapped_column(postgresql.JSONB, comment="the proposed recipe")
    diff: Mapped[list | dict] = mapped_column(postgresql.JSONB, comment="field-by-field changes")
    autonomy: Mapped[str] = mapped_column(sa.String(2), server_default="L4")
    state: Mapped[str] = mapped_column(sa.String(16), server_default="draft")
    proposer: Mapped[str] = mapped_column(sa.String(64))
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    updated_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    decided_by: Mapped[str | None] = mapped_column(sa.String(64))
    decision_reason: Mapped[str | None] = mapped_column(sa.Text)
    deployed_version_id: Mapped[int | None] = mapped_column(sa.BigInteger, sa.ForeignKey("recipe_versions.id"))
    ack: Mapped[dict | None] = mapped_column(postgresql.JSONB, comment="the edge's acknowledgement")
    error: Mapped[str | None] = mapped_column(sa.Text, comment="why the last simulation or deployment failed")
    drift: Mapped[dict | None] = mapped_column(
        postgresql.JSONB, comment="last drift check after deployment: live KPIs vs the what-if band, offers_rollback")

    __table_args__ = (
        sa.CheckConstraint(f"state IN {PROPOSAL_STATES}", name="state"),
        sa.CheckConstraint("autonomy IN ('L2', 'L3', 'L4')", name="autonomy"),
    )


class Recommendation(Base):
    __tablename__ = "recommendations"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    facility_id: Mapped[str] = mapped_column(sa.String(64), sa.ForeignKey(_FAC, ondelete="CASCADE"))
    similarity_key: Mapped[str] = mapped_column(
        sa.String(200), comment="groups similar proposals (parameter and direction); dismissals lower their rate")
    change: Mapped[dict] = mapped_column(postgresql.JSONB)
    confidence: Mapped[float] = mapped_column(sa.Float)
    evidence: Mapped[dict] = mapped_column(postgresql.JSONB, server_default="{}")
    status: Mapped[str] = mapped_column(sa.String(16), server_default="open")
    created_at: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    decided_by: Mapped[str | None] = mapped_column(sa.String(64))
    decided_at: Mapped[datetime | None] = mapped_column(sa.DateTime(timezone=True))
    scheduled_for: Mapped[datetime | None] = mapped_column(sa.DateTime(timezone=True))
    proposal_id: Mapped[int | None] = mapped_column(sa.BigInteger, sa.ForeignKey("proposals.id", ondelete="SET NULL"),
                                                    comment="the draft proposal an accept created")
    threshold: Mapped[float] = mapped_column(
        sa.Float, server_default="0",
        comment="confidence the recommendation had to reach when it was made (dismissals raise it)")

    __table_args__ = (
        sa.CheckConstraint("status IN ('open', 'accepted', 'dismissed', 'scheduled')", name="status"),
        sa.CheckConstraint("confidence >= 0 AND confidence <= 1", name="confidence"),
    )


class AutonomousAction(Base):
    __tablename__ = "autonomous_actions"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    facility_id: Mapped[str] = mapped_column(sa.String(64), sa.ForeignKey(_FAC, ondelete="CASCADE"))
    zone_id: Mapped[str | None] = mapped_column(sa.String(64))
    t: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    parameter: Mapped[str] = mapped_column(sa.String(64))
    old_value: Mapped[float] = mapped_column(sa.Float)
    new_value: Mapped[float] = mapped_column(sa.Float)
    reason: Mapped[str] = mapped_column(sa.Text)
    confidence: Mapped[float] = mapped_column(sa.Float)
    undone_at: Mapped[datetime | None] = mapped_column(sa.DateTime(timezone=True))
    undone_by: Mapped[str | None] = mapped_column(sa.String(64))
    edge_status: Mapped[str | None] = mapped_column(
        sa.String(16),
        comment="pending | acked | refused | no_ack | not_sent: the edge's answer to the change; NULL before 0012")
    edge: Mapped[dict | None] = mapped_column(
        postgresql.JSONB, comment="recipe id sent, the edge's ack, reason or why not sent, when")
    undo_edge_status: Mapped[str | None] = mapped_column(
        sa.String(16), comment="the edge's answer to the undo (as edge_status)")
    undo_edge: Mapped[dict | None] = mapped_column(postgresql.JSONB, comment="as edge, for the undo")

    __table_args__ = (
        sa.CheckConstraint("edge_status IS NULL OR edge_status IN "
                           "('pending', 'acked', 'refused', 'no_ack', 'not_sent')", name="edge_status"),
        sa.CheckConstraint("undo_edge_status IS NULL OR undo_edge_status IN "
                           "('pending', 'acked', 'refused', 'no_ack', 'not_sent')", name="undo_edge_status"),
    )


class AuditEntry(Base):
    """One entry of the append-only, hash-chained audit log (a trigger refuses UPDATE/DELETE)."""

    __tablename__ = "audit_log"

    seq: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True, comment="1, 2, ... in append order")
    t: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True))
    actor: Mapped[str] = mapped_column(sa.String(64), comment="user name, token name or 'system'")
    kind: Mapped[str] = mapped_column(sa.String(64), comment="e.g. proposal.created, approval.approved")
    subject: Mapped[str] = mapped_column(sa.String(200), comment="e.g. proposal:12, facility:nv-desert")
    payload: Mapped[dict] = mapped_column(postgresql.JSONB, server_default="{}")
    prev_hash: Mapped[str] = mapped_column(sa.String(64))
    hash: Mapped[str] = mapped_column(sa.String(64), unique=True)


class AuditAnchor(Base):
    __tablename__ = "audit_anchors"

    id: Mapped[int] = mapped_column(sa.BigInteger, primary_key=True)
    t: Mapped[datetime] = mapped_column(sa.DateTime(timezone=True), server_default=sa.func.now())
    seq: Mapped[int] = mapped_column(sa.BigInteger, comment="the head entry anchored")
    head_hash: Mapped[str] = mapped_column(sa.String(64))
    archive_key: Mapped[str] = mapped_column(sa.String(200))
