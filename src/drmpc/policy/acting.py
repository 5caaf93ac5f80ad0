"""Acting with a trained actor: the inference half of an agent, without its learner.

A policy checkpoint holds only the actor's weights, so loading one (for evaluation, the
runtime controller or a remote actor) builds a :class:`PolicyActor`; training wraps the same
actor with critics and a learner (:class:`drmpc.rl.agents.Agent`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch
from torch import nn

from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.obs.builder import Observation, observation_shapes
from drmpc.policy.compiled import InferenceFn, compile_deterministic
from drmpc.policy.config import DRMPCConfig, NaiveDRLConfig, NetworkConfig, ResidualDRLConfig
from drmpc.policy.networks import DRMPCActor, NaiveDRLActor, ResidualDRLActor, obs_to_tensors

EMBED_CHUNK = 4096
"""States per forward pass when re-embedding the replay buffer for OOD detection."""


@dataclass(frozen=True)
class ActorConfig:
    """The actor networks of every model kind (the ``agent`` section less its learners).

    Attributes:
        network: layer sizes shared by actors and critics (ref).
        drmpc: the DR-MPC actor (cells, beta, alpha, exploration schedule).
        naive: the naive DRL actor.
        residual: the residual DRL actor.
    """

    network: NetworkConfig = field(default_factory=NetworkConfig)
    drmpc: DRMPCConfig = field(default_factory=DRMPCConfig)
    naive: NaiveDRLConfig = field(default_factory=NaiveDRLConfig)
    residual: ResidualDRLConfig = field(default_factory=ResidualDRLConfig)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The ``agent`` section's keys that configure the actor."""
        return tuple(f.name for f in fields(cls))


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
    kind: str, config: ActorConfig, obs: ObservationConfig, robot: RobotConfig
) -> nn.Module:
    """The actor network of a model kind."""
    if kind in ("dr-mpc", "dr-mpc-ood"):
        return DRMPCActor(obs, config.network, config.drmpc)
    if kind == "drl":
        return NaiveDRLActor(obs, config.network, config.naive, robot)
    if kind == "residual-drl":
        return ResidualDRLActor(obs, config.network, config.residual, robot)
    raise ValueError(f"unknown model {kind!r}")


class PolicyActor:
    """An actor network that chooses actions and embeds states.

    Args:
        kind: model kind (``dr-mpc``, ``dr-mpc-ood``, ``drl``, ``residual-drl``).
        config: the actor networks' configuration.
        obs: observation layout (from the environment's config).
        robot: robot limits.
        device: torch device.
        seed: seeds the action-sampling generator.
    """

    def __init__(
        self,
        kind: str,
        config: ActorConfig,
        obs: ObservationConfig,
        robot: RobotConfig,
        device: torch.device,
        seed: int,
    ):
        self.kind = kind
        self.device = device
        self.obs_config = obs
        self.fused_dim = config.network.fused_dim
        self._deterministic: InferenceFn | None = None
        self.actor = build_actor(kind, config, obs, robot).to(device)
        self.act_generator = torch.Generator(device).manual_seed(seed * 2 + 1)
        self.is_drmpc = isinstance(self.actor, DRMPCActor)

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
        fast = self._deterministic if not explore else None
        if isinstance(self.actor, DRMPCActor):
            std = self.actor.config.exploration_std(step) if explore else 0.0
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
        return (
            np.concatenate(out).astype(np.float32)
            if out
            else np.zeros((0, self.fused_dim), np.float32)
        )

    def policy_state_dict(self) -> dict[str, Any]:
        """The actor's weights only (what a policy checkpoint shares)."""
        return {k: v.detach().cpu().clone() for k, v in self.actor.state_dict().items()}
