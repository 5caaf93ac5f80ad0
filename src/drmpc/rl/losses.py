"""Loss functions of DR-MPC's discrete-continuous SAC and of the SAC baselines.

Pure functions of tensors, one line per equation, so that each can be checked on numbers
worked out by hand (tests/rl/test_losses.py).  Shapes: B states, C cells.

DR-MPC (paper Section IV) trains with discrete SAC using double *average* Q-learning with Q-clip
(Zhou et al., "Revisiting Discrete Soft Actor-Critic"): the soft value of s' is the
expectation over the cells j ~ p of the mean of the two target critics, with an entropy term
for the categorical choice and SAC's entropy term for the chosen cell's alpha,

    V(s') = sum_j p_j [ mean(Q1', Q2')(s', a'_j) - t_cat log p_j - t_j log pi(alpha_j) ],
    y     = r + gamma (1 - terminated) V(s'),

and the critic loss is Q-clipped against the target critic's value of the stored action:

    L_i = max((Q_i - y)^2, (Q'_i + clip(Q_i - Q'_i, -c, c) - y)^2).
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor


def dsac_soft_value(
    probs: Tensor,
    log_probs: Tensor,
    q1: Tensor,
    q2: Tensor,
    alpha_log_prob: Tensor,
    temp_categorical: Tensor,
    temp_alpha: Tensor,
    clipped: bool = False,
) -> Tensor:
    """Soft state value V(s) = E_{j~p}[mean(Q1, Q2)_j - t_cat log p_j - t_j log pi(alpha_j)].

    With ``clipped`` the min of the two critics replaces their mean (clipped double Q).

    Args:
        probs: ``(B, C)`` cell probabilities p.
        log_probs: ``(B, C)`` log p.
        q1: ``(B, C)`` first (target) critic at each cell's blended action.
        q2: ``(B, C)`` second (target) critic.
        alpha_log_prob: ``(B, C)`` log pi(alpha_j) of each cell's alpha sample.
        temp_categorical: scalar temperature of the categorical entropy.
        temp_alpha: ``(C,)`` per-cell temperatures of the alpha entropies.
        clipped: take the min of the critics instead of their mean.

    Returns:
        ``(B,)``.
    """
    # Double *average* Q (Zhou et al.) by default; the min is the clipped-double-Q option.
    q = torch.minimum(q1, q2) if clipped else 0.5 * (q1 + q2)
    return (probs * (q - temp_categorical * log_probs - temp_alpha * alpha_log_prob)).sum(-1)


def td_target(reward: Tensor, terminated: Tensor, next_value: Tensor, discount: float) -> Tensor:
    """TD target y = r + gamma (1 - terminated) V(s'), all ``(B,)``.

    Terminal transitions do not bootstrap; truncated ones (stored with ``terminated = 0``) do.
    """
    return reward + discount * (1.0 - terminated) * next_value


def q_clip_loss(q: Tensor, q_target_net: Tensor, target: Tensor, clip: float) -> Tensor:
    """Q-clip critic loss (Zhou et al.), averaged over the batch and summed over critics.

    Per sample and critic: max((Q - y)^2, (Q' + clip(Q - Q', -c, c) - y)^2), where Q' is the
    target critic's value of the same (s, a).  It never rewards moving Q more than c away from
    Q' in one step.

    Args:
        q: ``(E, B)`` online critics' Q(s, a).
        q_target_net: ``(E, B)`` target critics' Q'(s, a).
        target: ``(B,)`` TD target y.
        clip: c (ref: 0.5).

    Returns:
        Scalar: sum over critics of the batch mean.
    """
    clipped = q_target_net + (q - q_target_net).clamp(-clip, clip)
    per_sample = torch.maximum((q - target) ** 2, (clipped - target) ** 2)
    return per_sample.mean(-1).sum()


def mse_critic_loss(q: Tensor, target: Tensor) -> Tensor:
    """Plain TD loss ``sum_i mean_b (Q_i - y)^2`` for ``q`` ``(E, B)`` and ``target`` ``(B,)``."""
    return ((q - target) ** 2).mean(-1).sum()


def dsac_actor_loss(
    probs: Tensor,
    log_probs: Tensor,
    q: Tensor,
    alpha_log_prob: Tensor,
    temp_categorical: Tensor,
    temp_alpha: Tensor,
) -> Tensor:
    """Actor loss E_s sum_j p_j [t_cat log p_j + t_j log pi(alpha_j) - Q_j] (paper Section IV).

    The expectation over cells back-propagates into p; Q_j (from the critics at the blended
    action a_j, with gradients w.r.t. a_j only) back-propagates into the candidate actions,
    alpha and beta; the alpha entropy term into alpha's mean and log-std.

    Args:
        probs: ``(B, C)``.
        log_probs: ``(B, C)``.
        q: ``(B, C)`` critic value of each cell's blended action (mean or min of the critics).
        alpha_log_prob: ``(B, C)``.
        temp_categorical: scalar.
        temp_alpha: ``(C,)``.

    Returns:
        Scalar.
    """
    return (probs * (temp_categorical * log_probs + temp_alpha * alpha_log_prob - q)).sum(-1).mean()


def categorical_temperature_loss(
    log_temp: Tensor, probs: Tensor, log_probs: Tensor, target_entropy: float
) -> Tensor:
    """SAC temperature loss for the cell choice: -t (sum_j p_j log p_j + H_target).

    The temperature grows while the categorical entropy is below ``target_entropy`` (ref: 0.05).

    Args:
        log_temp: scalar log temperature (the learned variable).
        probs: ``(B, C)``, treated as constants.
        log_probs: ``(B, C)``, treated as constants.
        target_entropy: H_target.
    """
    neg_entropy = (probs * log_probs).sum(-1).detach()
    return -(log_temp.exp() * (neg_entropy + target_entropy)).mean()


def alpha_temperature_loss(
    log_temp: Tensor, probs: Tensor, alpha_log_prob: Tensor, target_entropy: float
) -> Tensor:
    """Per-cell SAC temperature losses for the alphas, summed over cells.

    Cell j's term is -t_j E_s[p_j (log pi(alpha_j) + H_target)]: the alpha of cell j matters in
    proportion to how often j is chosen, which is the expectation of the reference code's
    update on the sampled cell only (ref target: -1.5 per cell).

    Args:
        log_temp: ``(C,)`` log temperatures.
        probs: ``(B, C)``, constants.
        alpha_log_prob: ``(B, C)``, constants.
        target_entropy: H_target.
    """
    weighted = (probs * (alpha_log_prob + target_entropy)).detach()
    return -(log_temp.exp() * weighted).mean(0).sum()


def sac_soft_value(q1: Tensor, q2: Tensor, log_prob: Tensor, temp: Tensor) -> Tensor:
    """Continuous SAC: V(s') = min(Q1', Q2')(s', a') - t log pi(a'|s'), all ``(B,)``."""
    return torch.minimum(q1, q2) - temp * log_prob


def sac_actor_loss(q1: Tensor, q2: Tensor, log_prob: Tensor, temp: Tensor) -> Tensor:
    """Continuous SAC actor loss E[t log pi(a|s) - min(Q1, Q2)(s, a)]."""
    return (temp * log_prob - torch.minimum(q1, q2)).mean()


def sac_temperature_loss(log_temp: Tensor, log_prob: Tensor, target_entropy: float) -> Tensor:
    """Continuous SAC temperature loss -t E[log pi + H_target] (ref target: -2 = -dim(a))."""
    return -(log_temp.exp() * (log_prob + target_entropy).detach()).mean()


@torch.no_grad()
def polyak_update(params: Iterable[Tensor], target_params: Iterable[Tensor], tau: float) -> None:
    """Soft target update theta' <- tau theta + (1 - tau) theta', in place.

    Uses one fused multi-tensor ``lerp`` instead of a Python loop over parameters.

    Args:
        params: online parameters.
        target_params: target parameters, same order and shapes.
        tau: interpolation factor (ref: 0.005).
    """
    src, dst = list(params), list(target_params)
    if len(src) != len(dst):
        raise ValueError("params and target_params differ in length")
    torch._foreach_lerp_(dst, src, tau)
