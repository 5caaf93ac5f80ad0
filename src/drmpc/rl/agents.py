"""Agents: a network family plus its learner, behind one small interface for the trainer.

``dr-mpc`` and ``dr-mpc-ood`` use :class:`~drmpc.policy.networks.DRMPCActor` with the DSAC
learner; ``drl`` (naive DRL) and ``residual-drl`` use the tanh-Gaussian actors with
continuous SAC (paper Section VI-B). All share the critic architecture. Acting is
:class:`~drmpc.policy.acting.PolicyActor`'s; this module adds the critics and the learner.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.obs.builder import Observation
from drmpc.policy.acting import ActorConfig, Decision, PolicyActor
from drmpc.policy.networks import DRMPCActor, DRMPCCritic, NaiveDRLActor, ResidualDRLActor
from drmpc.rl.buffer import ReplayBatch, batch_to_torch
from drmpc.rl.dsac import DSACConfig, DSACLearner, SACConfig, SACLearner


@dataclass(frozen=True)
class AgentConfig(ActorConfig):
    """Networks and learners of every model kind: the actors' settings plus the learners'.

    Attributes:
        network: layer sizes shared by actors and critics (ref).
        drmpc: the DR-MPC actor (cells, beta, alpha, exploration schedule).
        naive: the naive DRL actor.
        residual: the residual DRL actor.
        dsac: the DSAC learner of DR-MPC.
        sac: the SAC learner of the baselines.
    """

    dsac: DSACConfig = field(default_factory=DSACConfig)
    sac: SACConfig = field(default_factory=SACConfig)

    @property
    def actor(self) -> ActorConfig:
        """The actor networks' part of this configuration (what a policy checkpoint needs)."""
        return ActorConfig(**{name: getattr(self, name) for name in ActorConfig.field_names()})


class Agent(PolicyActor):
    """An actor with its critics and learner.

    Args:
        kind: model kind (``dr-mpc``, ``dr-mpc-ood``, ``drl``, ``residual-drl``).
        config: agent configuration.
        obs: observation layout (from the environment's config).
        robot: robot limits.
        device: torch device.
        seed: seeds the action-sampling and learning generators.
    """

    def __init__(
        self,
        kind: str,
        config: AgentConfig,
        obs: ObservationConfig,
        robot: RobotConfig,
        device: torch.device,
        seed: int,
    ):
        super().__init__(kind, config.actor, obs, robot, device, seed)
        critics = DRMPCCritic(obs, config.network).to(device)
        learn_gen = torch.Generator(device).manual_seed(seed * 2 + 2)
        self.learner: DSACLearner | SACLearner
        if isinstance(self.actor, DRMPCActor):
            self.learner = DSACLearner(self.actor, critics, config.dsac, device, learn_gen)
        else:
            assert isinstance(self.actor, (NaiveDRLActor, ResidualDRLActor))
            self.learner = SACLearner(self.actor, critics, config.sac, device, learn_gen)

    def act(self, obs: Observation, explore: bool, step: int) -> Decision:
        """Choose an action (see :meth:`PolicyActor.act`), keeping the learner's schedule."""
        self.learner.set_data_step(step)
        return super().act(obs, explore, step)

    def update(self, batch: ReplayBatch) -> dict[str, float]:
        """One learner update on a replay batch."""
        return self.learner.update(batch_to_torch(batch, self.device))

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume (networks, targets, optimisers, temperatures, RNG)."""
        return {
            "learner": self.learner.state_dict(),
            "act_generator": self.act_generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""
        self.learner.load_state_dict(state["learner"])
        self.act_generator.set_state(state["act_generator"])


def make_agent(kind: str, config: AgentConfig, env_config: Any, device: torch.device) -> Agent:
    """The agent of a model kind for an environment's config (seeded by the caller's torch seed)."""
    seed = int(torch.initial_seed()) % (2**31)
    return Agent(kind, config, env_config.obs, env_config.robot, device, seed)
