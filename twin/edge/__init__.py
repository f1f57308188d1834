"""The live edge agent: Zenoh transport, rolling MCAP buffer, history backfill, recipe guardrails.

See ``docs/edge.md`` for the key space, payloads and buffer policy.
"""

from twin.edge.agent import EdgeAgent, MultiAgentLauncher, SampleSource
from twin.edge.buffer import EdgeBufferError, RollingBuffer
from twin.edge.cli import build_agent, run_agent_cli
from twin.edge.config import ack_key, history_key, recipe_key, telemetry_key, zenoh_config
from twin.edge.guardrails import Guardrails, RecipeDecision, check_recipe
from twin.edge.sources import DiurnalSource

__all__ = [
    "DiurnalSource", "EdgeAgent", "EdgeBufferError", "Guardrails", "MultiAgentLauncher",
    "RecipeDecision", "RollingBuffer", "SampleSource", "ack_key", "build_agent", "check_recipe",
    "history_key", "recipe_key", "run_agent_cli", "telemetry_key", "zenoh_config",
]
