"""Agents: a network family plus its learner, behind one small interface for the trainer.

``dr-mpc`` and ``dr-mpc-ood`` use :class:`~drmpc.policy.networks.DRMPCActor` with the DSAC
learner; ``drl`` (naive DRL) and ``residual-drl`` use the tanh-Gaussian actors with
continuous SAC (paper Section VI-B). All share the critic architecture.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from drmpc.obs.builder import Observation
from drmpc.policy.compiled import InferenceFn, compile_deterministic
from drmpc.policy.config import DRMPCConfig, NaiveDRLConfig, NetworkConfig, ResidualDRLConfig
from drmpc.policy.networks import (
    DRMPCActor,
    DRMPCCritic,
    NaiveDRLActor,
    ResidualDRLActor,
    obs_to_tensors,
)
from drmpc.rl.buffer import ReplayBatch, batch_to_torch, observation_shapes
from drmpc.rl.dsac import DSACConfig, DSACLearner, SACConfig, SACLearner
from drmpc.sim.config import ObservationConfig, RobotConfig

EMBED_CHUNK = 4096
"""States per forward pass when re-embedding the replay buffer for OOD detection."""


@dataclass(frozen=True)
class AgentConfig:
    """Networks and learners of every model kind.

    Attributes:
        network: layer sizes shared by actors and critics (ref).
        drmpc: the DR-MPC actor (cells, beta, alpha, exploration schedule).
        naive: the naive DRL actor.
        residual: the residual DRL actor.
        dsac: the DSAC learner of DR-MPC.
        sac: the SAC learner of the baselines.
    """

    network: NetworkConfig = field(default_factory=NetworkConfig)
    drmpc: DRMPCConfig = field(default_factory=DRMPCConfig)
    naive: NaiveDRLConfig = field(default_factory=NaiveDRLConfig)
    residual: ResidualDRLConfig = field(default_factory=ResidualDRLConfig)
    dsac: DSACConfig = field(default_factory=DSACConfig)
    sac: SACConfig = field(default_factory=SACConfig)


@dataclass
class Decision:
    """What the agent chose in one state.

    Attributes:
        action: the (v, w) to execute.
        learner_action: what the learner stores as its action (the correction for
            residual DRL; the executed action otherwise).
        cell: the chosen DR-MPC cell, ``-1`` for the baselines.
        embedding: the fused latent (the OOD feature).
        metrics: per-step figures to log (alpha of the chosen cell, ...).
    """

    action: np.ndarray
    learner_action: np.ndarray
    cell: int
    embedding: np.ndarray | None
    metrics: dict[str, float]


def build_actor(
    kind: str, agent: AgentConfig, obs: ObservationConfig, robot: RobotConfig
) -> nn.Module:
    """The actor network of a model kind."""
    if kind in ("dr-mpc", "dr-mpc-ood"):
        return DRMPCActor(obs, agent.network, agent.drmpc)
    if kind == "drl":
        return NaiveDRLActor(obs, agent.network, agent.naive, robot)
    if kind == "residual-drl":
        return ResidualDRLActor(obs, agent.network, agent.residual, robot)
    raise ValueError(f"unknown model {kind!r}")


class Agent:
    """An actor with its critics and learner.

    Args:
        kind: model kind (``dr-mpc``, ``dr-mpc-ood``, ``drl``, ``residual-drl``).
        config: agent configuration.
        obs: observation layout (from the environment's config).
        robot: robot limits.
        device: torch device.
        seed: seeds the action-sampling generators.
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
        self.kind = kind
        self.device = device
        self.obs_config = obs
        self._deterministic: InferenceFn | None = None
        self.actor = build_actor(kind, config, obs, robot).to(device)
        critics = DRMPCCritic(obs, config.network).to(device)
        self.act_generator = torch.Generator(device).manual_seed(seed * 2 + 1)
        learn_gen = torch.Generator(device).manual_seed(seed * 2 + 2)
        self.is_drmpc = isinstance(self.actor, DRMPCActor)
        self.learner: DSACLearner | SACLearner
        if isinstance(self.actor, DRMPCActor):
            self.learner = DSACLearner(self.actor, critics, config.dsac, device, learn_gen)
        else:
            assert isinstance(self.actor, (NaiveDRLActor, ResidualDRLActor))
            self.learner = SACLearner(self.actor, critics, config.sac, device, learn_gen)

    def compile_inference(self) -> None:
        """Compile the actor's deterministic batch-1 forward (:mod:`drmpc.policy.compiled`).

        :meth:`act` then uses it whenever it does not explore. Takes tens of seconds.
        """
        shapes = observation_shapes(self.obs_config)
        example = {k: np.zeros(shape, dtype) for k, (shape, dtype) in shapes.items()}
        self._deterministic = compile_deterministic(self.actor, example, self.device)

    @property
    def compiled(self) -> bool:
        """Whether :meth:`compile_inference` has run."""
        return self._deterministic is not None

    @torch.no_grad()
    def act(self, obs: Observation, explore: bool, step: int) -> Decision:
        """Choose an action in one state (sampling when ``explore``, else deterministic)."""
        t = obs_to_tensors({k: v[None] for k, v in obs.items()}, self.device)
        self.learner.set_data_step(step)
        fast = self._deterministic if not explore else None
        if isinstance(self.actor, DRMPCActor):
            std = self.learner.exploration_std if explore else 0.0
            out = fast(t) if fast else self.actor(t, not explore, std, self.act_generator)
            if explore:
                cell = int(torch.multinomial(out.probs[0], 1, generator=self.act_generator))
            else:
                cell = int(out.probs[0].argmax())
            action = out.actions[0, cell].cpu().numpy().astype(np.float64)
            metrics = {
                "alpha_chosen": float(out.alpha[0, cell]),
                "alpha_mean": float(out.alpha[0].mean()),
                "p_max": float(out.probs[0].max()),
                "deviation_from_mpc": float(np.abs(action - obs["mpc_actions"][0]).max()),
            }
            return Decision(action, action, cell, out.embedding[0].cpu().numpy(), metrics)
        out_g = fast(t) if fast else self.actor(t, not explore, generator=self.act_generator)
        executed = out_g.executed[0].cpu().numpy().astype(np.float64)
        learner_action = out_g.action[0].cpu().numpy().astype(np.float64)
        emb = out_g.embedding[0].cpu().numpy()
        return Decision(executed, learner_action, -1, emb, {})

    @torch.no_grad()
    def embed(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Fused embeddings of a batch of states (deterministic), in chunks."""
        n = len(next(iter(obs.values())))
        out = []
        for i in range(0, n, EMBED_CHUNK):
            t = obs_to_tensors({k: v[i : i + EMBED_CHUNK] for k, v in obs.items()}, self.device)
            if isinstance(self.actor, DRMPCActor):
                out.append(self.actor(t, True, 0.0).embedding.cpu().numpy())
            else:
                out.append(self.actor(t, True).embedding.cpu().numpy())
        return np.concatenate(out).astype(np.float32) if out else np.zeros((0, 64), np.float32)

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

    def policy_state_dict(self) -> dict[str, Any]:
        """The actor's weights only (what a policy checkpoint shares)."""
        return {k: v.detach().cpu().clone() for k, v in self.actor.state_dict().items()}


def make_agent(
    kind: str, config: AgentConfig, env_config: Any, env: Any, device: torch.device
) -> Agent:
    """The agent of a model kind for an environment (seeded by the caller's torch seed)."""
    seed = int(torch.initial_seed()) % (2**31)
    return Agent(kind, config, env_config.obs, env_config.robot, device, seed)
