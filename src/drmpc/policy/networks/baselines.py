"""The baselines' actors (paper Table I): naive DRL and residual DRL."""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch
from torch import Tensor, nn

from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.policy.config import (
    ACTION_DIM,
    NaiveDRLConfig,
    NetworkConfig,
    ResidualDRLConfig,
)
from drmpc.policy.networks.actor import ActorStep, squashed_gaussian_log_prob
from drmpc.policy.networks.encoder import Encoder
from drmpc.policy.networks.ensemble import EnsembleMLP
from drmpc.policy.networks.inputs import EncoderInputs, as_inputs


class GaussianActorOutput(NamedTuple):
    """Output of a tanh-Gaussian baseline actor.

    Attributes:
        action: ``(B, 2)`` the learner's action, what the critic scores: the action itself
            (naive DRL) or the correction (residual DRL).
        executed: ``(B, 2)`` the action sent to the robot.
        log_prob: ``(B,)`` log pi of the tanh variable (see
            :func:`squashed_gaussian_log_prob`), summed over (v, w).
        mean_action: ``(B, 2)`` the noise-free learner action.
        embedding: ``(B, fused_dim)`` fused embedding.
    """

    action: Tensor
    executed: Tensor
    log_prob: Tensor
    mean_action: Tensor
    embedding: Tensor


class _GaussianActor(nn.Module):
    """Encoder + fusion + head MLP -> tanh-Gaussian over an affine box."""

    center: Tensor
    half_width: Tensor

    def __init__(
        self,
        obs: ObservationConfig,
        net: NetworkConfig,
        extra_inputs: int,
        low: tuple[float, float],
        high: tuple[float, float],
        log_std_bounds: tuple[float, float],
    ):
        super().__init__()
        self.encoder = Encoder(1, obs, net)
        self.fusion = EnsembleMLP(
            1,
            net.fusion_input_dim(obs),
            net.fusion_hidden,
            net.fused_dim,
            net.layer_norm,
            output_activation=True,
        )
        self.head = EnsembleMLP(
            1, net.fused_dim + extra_inputs, net.head_hidden, 2 * ACTION_DIM, net.layer_norm
        )
        self.log_std_bounds = log_std_bounds
        lo, hi = torch.tensor(low), torch.tensor(high)
        self.register_buffer("center", (lo + hi) / 2.0)
        self.register_buffer("half_width", (hi - lo) / 2.0)

    def _sample(
        self,
        inp: EncoderInputs,
        extra: Tensor | None,
        deterministic: bool,
        generator: torch.Generator | None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        fused = self.fusion(Encoder.fusion_input(self.encoder(inp), inp))[0]
        x = fused if extra is None else torch.cat([fused, extra], dim=-1)
        params = self.head(x.unsqueeze(0))[0]
        mean, log_std = params[:, :ACTION_DIM], params[:, ACTION_DIM:]
        log_std = log_std.clamp(*self.log_std_bounds)
        if deterministic:
            u = mean
        else:
            eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            u = mean + log_std.exp() * eps
        log_prob = squashed_gaussian_log_prob(mean, log_std, u).sum(-1)
        action = self.center + self.half_width * torch.tanh(u)
        mean_action = self.center + self.half_width * torch.tanh(mean)
        return action, log_prob, mean_action, fused

    @torch.no_grad()
    def act(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        exploration_std: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> ActorStep:
        """Sample an action (``exploration_std`` is unused: SAC explores by its own std)."""
        out = self(obs, deterministic, generator=generator)
        cell = torch.full(
            (out.executed.shape[0],), -1, dtype=torch.int64, device=out.executed.device
        )
        return ActorStep(action=out.executed, cell=cell, embedding=out.embedding)


class NaiveDRLActor(_GaussianActor):
    """The naive DRL baseline (paper VI-B): the DR-MPC backbone, one tanh-Gaussian action.

    Args:
        obs: observation layout.
        net: layer sizes.
        config: log-std bounds.
        robot: action limits (v in [v_min, v_max], w in [-w_max, w_max]).
    """

    def __init__(
        self,
        obs: ObservationConfig | None = None,
        net: NetworkConfig | None = None,
        config: NaiveDRLConfig | None = None,
        robot: RobotConfig | None = None,
    ):
        obs, net = obs or ObservationConfig(), net or NetworkConfig()
        config, robot = config or NaiveDRLConfig(), robot or RobotConfig()
        super().__init__(
            obs,
            net,
            0,
            (robot.v_min, -robot.w_max),
            (robot.v_max, robot.w_max),
            (config.log_std_min, config.log_std_max),
        )

    def forward(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> GaussianActorOutput:
        """Sample (or take the mean of) the action distribution."""
        action, log_prob, mean_action, fused = self._sample(
            as_inputs(obs), None, deterministic, generator
        )
        return GaussianActorOutput(action, action, log_prob, mean_action, fused)


class ResidualDRLActor(_GaussianActor):
    """The residual DRL baseline (paper VI-B): a correction added to a_MPC.

    The correction lies in v in [-v_range, v_range], w in [-w_range, w_range]; a_MPC is also an
    input of the final MLP; the executed action a_MPC + correction is clipped to the robot's
    feasible set.

    Args:
        obs: observation layout.
        net: layer sizes.
        config: correction ranges and log-std bounds.
        robot: action limits of the executed action.
    """

    action_low: Tensor
    action_high: Tensor

    def __init__(
        self,
        obs: ObservationConfig | None = None,
        net: NetworkConfig | None = None,
        config: ResidualDRLConfig | None = None,
        robot: RobotConfig | None = None,
    ):
        obs, net = obs or ObservationConfig(), net or NetworkConfig()
        config, robot = config or ResidualDRLConfig(), robot or RobotConfig()
        super().__init__(
            obs,
            net,
            ACTION_DIM,
            (-config.v_range, -config.w_range),
            (config.v_range, config.w_range),
            (config.log_std_min, config.log_std_max),
        )
        self.register_buffer("action_low", torch.tensor([robot.v_min, -robot.w_max]))
        self.register_buffer("action_high", torch.tensor([robot.v_max, robot.w_max]))

    def forward(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> GaussianActorOutput:
        """Sample a correction and the clipped executed action."""
        inp = as_inputs(obs)
        a_mpc = inp.mpc_action
        correction, log_prob, mean_correction, fused = self._sample(
            inp, a_mpc, deterministic, generator
        )
        executed = torch.clamp(a_mpc + correction, self.action_low, self.action_high)
        return GaussianActorOutput(correction, executed, log_prob, mean_correction, fused)
