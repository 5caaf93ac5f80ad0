"""The DR-MPC critic ensemble (paper Section IV-C)."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from drmpc.core.config import ObservationConfig
from drmpc.policy.config import (
    ACTION_DIM,
    NetworkConfig,
)
from drmpc.policy.networks.encoder import Encoder
from drmpc.policy.networks.ensemble import EnsembleLinear, EnsembleMLP, broadcast, ensemble_mlp_from
from drmpc.policy.networks.inputs import EncoderInputs, as_inputs


class DRMPCCritic(nn.Module):
    """``E`` independent critics Q(s, a) (paper Section IV), evaluated together.

    Each member has its own HAN and path MLP; its fusion MLP takes [crowd, path, past
    velocities, action] and ends in the Q-value.  The first fusion layer is split into its
    state and action blocks so that a state is encoded once and scored against any number of
    actions: :meth:`encode` returns the state block's contribution, :meth:`q_values`
    broadcasts it over ``K`` actions per state.  The naive and residual DRL baselines use the
    same critic.

    Args:
        obs: observation layout.
        net: layer sizes.
        num_critics: ensemble size (paper: two critics).
    """

    def __init__(
        self,
        obs: ObservationConfig | None = None,
        net: NetworkConfig | None = None,
        num_critics: int = 2,
    ):
        super().__init__()
        obs = obs or ObservationConfig()
        net = net or NetworkConfig()
        self.num_critics = num_critics
        self.sees_mpc = net.critic_sees_mpc
        self.state_dim = net.fusion_input_dim(obs) + (
            net.input_dims(obs).mpc_actions if self.sees_mpc else 0
        )
        self.encoder = Encoder(num_critics, obs, net)
        self.q_mlp = EnsembleMLP(
            num_critics, self.state_dim + ACTION_DIM, net.critic_hidden, 1, net.layer_norm
        )

    def encode(self, obs: Mapping[str, Tensor] | EncoderInputs) -> Tensor:
        """State contribution to the first fusion layer, ``(E, B, critic_hidden[0])``."""
        inp = as_inputs(obs)
        x = Encoder.fusion_input(self.encoder(inp), inp)
        if self.sees_mpc:
            x = torch.cat([x, broadcast(inp.mpc_actions, x.shape[0])], dim=-1)
        first = self.q_mlp.linears[0]
        assert isinstance(first, EnsembleLinear) and first.bias is not None
        return torch.baddbmm(first.bias, x, first.weight[:, : self.state_dim])

    def q_values(self, state: Tensor, actions: Tensor) -> Tensor:
        """Q of each state against ``K`` actions.

        Args:
            state: ``(E, B, h)`` from :meth:`encode`.
            actions: ``(B, K, 2)`` shared by the members.

        Returns:
            ``(E, B, K)``.
        """
        first = self.q_mlp.linears[0]
        assert isinstance(first, EnsembleLinear)
        w_action = first.weight[:, self.state_dim :]  # (E, 2, h)
        e, b, h = state.shape
        k = actions.shape[1]
        act = torch.matmul(actions.reshape(1, b * k, ACTION_DIM), w_action)  # (E, B*K, h)
        pre = act.view(e, b, k, h) + state.unsqueeze(2)
        return ensemble_mlp_from(pre, self.q_mlp).squeeze(-1)

    def forward(self, obs: Mapping[str, Tensor] | EncoderInputs, actions: Tensor) -> Tensor:
        """Q(s, a): ``actions`` ``(B, 2)`` gives ``(E, B)``; ``(B, K, 2)`` gives ``(E, B, K)``."""
        single = actions.dim() == 2
        q = self.q_values(self.encode(obs), actions.unsqueeze(1) if single else actions)
        return q.squeeze(-1) if single else q
