"""The DR-MPC actor (paper Section IV-B): cell logits, alpha and the residual action."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from drmpc.core.config import ObservationConfig
from drmpc.policy.config import (
    DRMPCConfig,
    NetworkConfig,
)
from drmpc.policy.networks.encoder import Encoder
from drmpc.policy.networks.ensemble import EnsembleMLP, shrink_output
from drmpc.policy.networks.inputs import EncoderInputs, as_inputs

_LOG2 = math.log(2.0)


def squashed_gaussian_log_prob(mean: Tensor, log_std: Tensor, u: Tensor) -> Tensor:
    """Log density of tanh(u), u ~ N(mean, exp(log_std)) (SAC's change of variables).

    Uses log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) for stability.  The density is of
    the tanh variable in (-1, 1); an affine map afterwards only shifts it by a constant, which
    is left out as in the reference implementation, so target entropies keep their meaning.
    """
    normal = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2.0 * math.pi)
    return normal - 2.0 * (_LOG2 - u - F.softplus(-2.0 * u))


# --------------------------------------------------------------------------------------------
# DR-MPC actor
# --------------------------------------------------------------------------------------------


class DRMPCActorOutput(NamedTuple):
    """Everything the DR-MPC actor computes for a batch (shapes with C cells).

    Attributes:
        ha_actions: ``(B, C, 2)`` candidate human-avoidance actions, exploration noise included.
        ha_means: ``(B, C, 2)`` the noise-free candidates (squashed means), each in its cell.
        alpha_u: ``(B, C)`` the pre-tanh Gaussian sample u of each cell.
        alpha_mean: ``(B, C)`` its mean.
        alpha_log_std: ``(B, C)`` its clamped log-std.
        alpha_raw: ``(B, C)`` 0.5 tanh(u) + 0.5, in [0, 1].
        alpha_log_prob: ``(B, C)`` log pi(alpha_raw) of the tanh variable (see
            :func:`squashed_gaussian_log_prob`).
        alpha: ``(B, C)`` clip(alpha_raw + tanh(beta), 0, 1).
        probs: ``(B, C)`` categorical cell probabilities p.
        log_probs: ``(B, C)`` log p.
        actions: ``(B, C, 2)`` blended actions a_j = alpha_j a_HA_j + (1 - alpha_j) a_MPC.
        mpc_action: ``(B, 2)`` a_MPC.
        embedding: ``(B, fused_dim)`` fused embedding (the OOD feature).
    """

    ha_actions: Tensor
    ha_means: Tensor
    alpha_u: Tensor
    alpha_mean: Tensor
    alpha_log_std: Tensor
    alpha_raw: Tensor
    alpha_log_prob: Tensor
    alpha: Tensor
    probs: Tensor
    log_probs: Tensor
    actions: Tensor
    mpc_action: Tensor
    embedding: Tensor


class ActorStep(NamedTuple):
    """One sampled decision of an actor.

    Attributes:
        action: ``(B, 2)`` the action to execute.
        cell: ``(B,)`` the chosen cell (DR-MPC) or ``-1`` (Gaussian baselines).
        embedding: ``(B, fused_dim)`` the fused embedding (the OOD feature).
    """

    action: Tensor
    cell: Tensor
    embedding: Tensor


class DRMPCActor(nn.Module):
    """The DR-MPC actor (paper Section IV, Fig. 3).

    HAN -> crowd embedding -> HA head: one mean action per cell, squashed into its cell by
    tanh + affine; TD3-style Gaussian noise of a given std is added before the tanh.  Fusion MLP
    over [crowd, path, past velocities] -> fused embedding.  Alpha head over [fused, MPC
    actions, HA actions] -> per-cell Gaussian (mean, log-std) -> alpha_raw = 0.5 tanh(u) + 0.5
    (SAC squashing), alpha = clip(alpha_raw + tanh(beta), 0, 1).  Probability head over [alpha
    head input, alpha] -> softmax p.  Final action a = alpha_j a_HA_j + (1 - alpha_j) a_MPC with
    j ~ p.

    Args:
        obs: observation layout.
        net: layer sizes.
        config: cells, beta and exploration settings.
    """

    cell_center: Tensor
    cell_half_width: Tensor

    def __init__(
        self,
        obs: ObservationConfig | None = None,
        net: NetworkConfig | None = None,
        config: DRMPCConfig | None = None,
    ):
        super().__init__()
        obs = obs or ObservationConfig()
        net = net or NetworkConfig()
        config = config or DRMPCConfig()
        self.obs_config, self.net_config, self.config = obs, net, config
        dims = net.input_dims(obs)
        cells = config.cells.num_cells
        self.num_cells = cells
        self.encoder = Encoder(1, obs, net)
        self.fusion = EnsembleMLP(
            1,
            net.fusion_input_dim(obs),
            net.fusion_hidden,
            net.fused_dim,
            net.layer_norm,
            output_activation=True,
        )
        self.ha_head = EnsembleMLP(
            1, net.crowd_embedding, net.head_hidden, 2 * cells, net.layer_norm
        )
        alpha_in = net.fused_dim + dims.mpc_actions + 2 * cells
        self.alpha_head = EnsembleMLP(1, alpha_in, net.head_hidden, 2 * cells, net.layer_norm)
        self.prob_head = EnsembleMLP(1, alpha_in + cells, net.head_hidden, cells, net.layer_norm)
        self.beta = nn.Parameter(torch.tensor(float(config.beta_init)))
        low, high = config.cells.bounds()
        self.register_buffer("cell_center", torch.as_tensor((low + high) / 2.0))
        self.register_buffer("cell_half_width", torch.as_tensor((high - low) / 2.0))
        for head in (self.ha_head, self.alpha_head, self.prob_head):
            shrink_output(head, net.head_init_scale)
        alpha_bias = self.alpha_head.output.bias
        assert alpha_bias is not None
        with torch.no_grad():
            alpha_bias[..., cells:] = config.alpha_log_std_init

    def tanh_beta(self) -> Tensor:
        """tanh(beta), clamped when the config asks for it (ref)."""
        value = torch.tanh(self.beta)
        clamp = self.config.beta_clamp
        return value if clamp is None else value.clamp(-clamp, clamp)

    def forward(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        exploration_std: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> DRMPCActorOutput:
        """Evaluate the actor on a batch.

        Args:
            obs: observation tensors (see :func:`obs_to_tensors`) or prepared inputs.
            deterministic: no noise anywhere: candidates at their means and u = mean.
            exploration_std: std of the pre-tanh noise on the HA-action means (TD3).
            generator: source of the noise (seeded by the caller).

        Returns:
            See :class:`DRMPCActorOutput`.
        """
        inp = as_inputs(obs)
        b, c = inp.batch_size, self.num_cells
        emb = self.encoder(inp)
        fused = self.fusion(Encoder.fusion_input(emb, inp))[0]

        mu = self.ha_head(emb.crowd)[0].view(b, c, 2)
        ha_means = self.cell_center + self.cell_half_width * torch.tanh(mu)
        if deterministic or exploration_std <= 0.0:
            ha_actions = ha_means
        else:
            noise = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
            ha_actions = self.cell_center + self.cell_half_width * torch.tanh(
                mu + exploration_std * noise
            )

        alpha_in = torch.cat([fused, inp.mpc_actions, ha_actions.reshape(b, 2 * c)], dim=-1)
        params = self.alpha_head(alpha_in.unsqueeze(0))[0]
        mean = params[:, :c]
        log_std = params[:, c:].clamp(self.config.alpha_log_std_min, self.config.alpha_log_std_max)
        if deterministic:
            u = mean
        else:
            eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            u = mean + log_std.exp() * eps
        alpha_log_prob = squashed_gaussian_log_prob(mean, log_std, u)
        alpha_raw = 0.5 * torch.tanh(u) + 0.5
        alpha = (alpha_raw + self.tanh_beta()).clamp(0.0, 1.0)

        logits = self.prob_head(torch.cat([alpha_in, alpha], dim=-1).unsqueeze(0))[0]
        log_probs = torch.log_softmax(logits, dim=-1)
        a_mpc = inp.mpc_action
        w = alpha.unsqueeze(-1)
        actions = w * ha_actions + (1.0 - w) * a_mpc.unsqueeze(1)
        return DRMPCActorOutput(
            ha_actions=ha_actions,
            ha_means=ha_means,
            alpha_u=u,
            alpha_mean=mean,
            alpha_log_std=log_std,
            alpha_raw=alpha_raw,
            alpha_log_prob=alpha_log_prob,
            alpha=alpha,
            probs=log_probs.exp(),
            log_probs=log_probs,
            actions=actions,
            mpc_action=a_mpc,
            embedding=fused,
        )

    @torch.no_grad()
    def act(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        exploration_std: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> ActorStep:
        """Sample a cell j ~ p (argmax when deterministic) and return its blended action."""
        out = self.forward(obs, deterministic, exploration_std, generator)
        if deterministic:
            cell = out.probs.argmax(dim=-1)
        else:
            cell = torch.multinomial(out.probs, 1, generator=generator).squeeze(-1)
        action = out.actions[torch.arange(cell.shape[0], device=cell.device), cell]
        return ActorStep(action=action, cell=cell, embedding=out.embedding)
