"""Learning diagnostics: does the critic's Q match the return the policy actually gets?

The replay buffer never evicts during a paper-length run and stores transitions in the order
they happened, so a stretch of it is the trajectory of the recent policy. For each stored
state s_t of a stretch the *soft* discounted Monte-Carlo return is

    G_t = r_t + gamma (1 - d_t) (b_{t+1} + G_{t+1}),

where ``b`` is the entropy bonus the soft value adds at each later state (for DSAC
``sum_j p_j (-t_cat log p_j - t_j log pi(alpha_j))``, for SAC ``-t log pi(a|s)``): the quantity
the critic's Q(s_t, a_t) estimates (paper Section IV; Haarnoja et al. 2018). ``Q - G`` above
zero is over-estimation. The plain return (no bonuses) is reported beside it, so the share of
Q that is entropy bonus can be read off directly.

Returns need the rewards after a state: a state less than ``horizon`` steps before the newest
transition is used only if its chain reaches a terminal transition first (then G is exact);
otherwise the truncated tail weighs at most ``gamma ** horizon`` of the value.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch

from drmpc.policy.networks import DRMPCActor, obs_to_tensors, prepare_inputs
from drmpc.rl.buffer import ReplayBuffer

if TYPE_CHECKING:
    from drmpc.rl.agents import Agent

HORIZON_TAIL = 0.01
"""A state is scored when the rewards after it cover all but this weight of its return."""


def horizon_steps(discount: float, tail: float = HORIZON_TAIL) -> int:
    """Steps after which ``discount ** steps <= tail`` (90 at gamma 0.95)."""
    if not 0.0 < discount < 1.0:
        raise ValueError(f"discount must be in (0, 1), got {discount}")
    return math.ceil(math.log(tail) / math.log(discount))


def discounted_returns(
    reward: np.ndarray, terminated: np.ndarray, bonus_next: np.ndarray, discount: float
) -> tuple[np.ndarray, np.ndarray]:
    """Backward recursion of the module docstring over one contiguous stretch.

    Args:
        reward: ``(n,)`` r_t.
        terminated: ``(n,)`` d_t (1 for terminal transitions: nothing after them counts).
        bonus_next: ``(n,)`` b_{t+1}, the entropy bonus at s_{t+1} (zeros for plain returns).
        discount: gamma.

    Returns:
        ``(returns, complete)``: G_t and whether s_t's chain reached a terminal transition
        inside the stretch (its G is then exact).
    """
    n = reward.shape[0]
    g = np.zeros(n, np.float64)
    complete = np.zeros(n, bool)
    acc, done = 0.0, False
    for t in range(n - 1, -1, -1):
        if terminated[t] > 0.5:
            acc, done = float(reward[t]), True
        else:
            acc = float(reward[t]) + discount * (float(bonus_next[t]) + acc)
        g[t], complete[t] = acc, done
    return g, complete


@torch.no_grad()
def _q_and_bonus(agent: Agent, idx: np.ndarray, buffer: ReplayBuffer) -> tuple[np.ndarray, ...]:
    """Q(s, a) (mean of the critics), and the entropy bonus at s' under the current policy."""
    learner = agent.learner
    batch = buffer.gather(idx)
    s = obs_to_tensors(batch.obs, agent.device)
    s2 = obs_to_tensors(batch.next_obs, agent.device)
    critic_action = batch.executed_action if agent.is_drmpc else batch.action
    a = torch.as_tensor(critic_action, device=agent.device)[:, None]
    q = learner.critics.q_values(learner.critics.encode(prepare_inputs(s)), a)
    q_mean = q.squeeze(-1).mean(0).cpu().numpy()
    if isinstance(agent.actor, DRMPCActor):
        # Its own generator: the diagnostic must not move any stream that training draws from.
        gen = torch.Generator(agent.device).manual_seed(0)
        out = agent.actor(s2, exploration_std=learner.exploration_std, generator=gen)
        t_cat = learner.log_temp_categorical.exp()  # type: ignore[union-attr]
        t_alpha = learner.log_temp_alpha.exp()  # type: ignore[union-attr]
        per_cell = -t_cat * out.log_probs - t_alpha * out.alpha_log_prob
        bonus = (out.probs * per_cell).sum(-1)
    else:
        out_g = agent.actor(s2, generator=torch.Generator(agent.device).manual_seed(0))
        bonus = -learner.log_temp.exp() * out_g.log_prob  # type: ignore[union-attr]
    return q_mean, bonus.cpu().numpy()


def critic_check(
    agent: Agent, buffer: ReplayBuffer, start: int, end: int, discount: float
) -> dict[str, float]:
    """Critic Q against the realised soft return on stored states ``start..end-1``.

    Uses the rewards stored after ``end`` (up to the newest transition) to complete the returns.
    The buffer must hold the transitions in the order they happened (it has not wrapped).

    Returns:
        ``critic/q`` (mean Q(s, a) of the scored states), ``critic/return_soft`` (mean soft
        G), ``critic/return`` (mean plain G), ``critic/overestimation`` (mean Q - soft G),
        ``critic/entropy_bonus`` (mean per-step bonus) and ``critic/states`` (how many states
        were scored); empty if none could be.
    """
    newest = len(buffer)
    start, end = max(start, 0), min(end, newest)
    if end <= start:
        return {}
    idx = np.arange(start, newest)
    q, bonus = _q_and_bonus(agent, idx, buffer)
    reward = buffer.reward[start:newest].astype(np.float64)
    term = buffer.terminated[start:newest].astype(np.float64)
    soft, complete = discounted_returns(reward, term, bonus, discount)
    plain, _ = discounted_returns(reward, term, np.zeros_like(bonus), discount)
    h = horizon_steps(discount)
    remaining = newest - idx
    scored = (complete | (remaining >= h)) & (idx < end)
    if not scored.any():
        return {}
    return {
        "critic/q": float(q[scored].mean()),
        "critic/return_soft": float(soft[scored].mean()),
        "critic/return": float(plain[scored].mean()),
        "critic/overestimation": float((q[scored] - soft[scored]).mean()),
        "critic/entropy_bonus": float(bonus[scored].mean()),
        "critic/states": float(scored.sum()),
    }
