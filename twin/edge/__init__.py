"""The live edge agent: Zenoh transport, rolling MCAP buffer, history backfill, recipe guardrails.

See ``docs/edge.md`` for payloads and buffer policy; the key space is
:mod:`twin.telemetry.keyspace` (``docs/telemetry.md``, "Zenoh key space").
"""

from twin.edge.agent import EdgeAgent, MultiAgentLauncher, SampleSource
from twin.edge.buffer import EdgeBufferError, RollingBuffer
from twin.edge.cli import build_agent, run_agent_cli
from twin.control.guardrails import Guardrails, RecipeDecision, check_recipe
from twin.edge.sources import DiurnalSource

__all__ = [
    "DiurnalSource", "EdgeAgent", "EdgeBufferError", "Guardrails", "MultiAgentLauncher",
    "RecipeDecision", "RollingBuffer", "SampleSource", "build_agent", "check_recipe", "run_agent_cli",
]
