"""Agent configurations for tests."""

from drmpc.policy.config import NetworkConfig
from drmpc.rl.agents import AgentConfig

TINY_AGENT = AgentConfig(network=NetworkConfig.tiny())
"""The paper's agent with every network width 8 to 16: runs of a few seconds."""
