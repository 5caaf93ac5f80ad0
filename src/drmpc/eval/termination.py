"""Whether ending the episode pays: return-to-go against the terminal raise penalties.

In the paper's MDP a safety raise is terminal: its penalty (-15 for a person, -10 for the
corridor) is the last reward and nothing after it counts. When the rewards ahead are
negative enough (a crowd's disturbance), the discounted return of carrying on falls below
the penalty, and a learner that maximises that return is paid to end the episode with a
raise. :func:`raise_incentive` counts the steps of an episode where that is so, for the
policy that ran it; ``drmpc evaluate --json`` reports the share of such steps
(``raise_incentive``), and :attr:`drmpc.rl.config.TrainConfig.episode_ends` is the option
that removes the incentive.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from drmpc.rl.diagnostics import discounted_returns

REFERENCE_DISCOUNT = 0.95
"""The learner's discount the check uses by default (ref: DSAC's 0.95)."""


def return_to_go(rewards: Sequence[float], discount: float) -> np.ndarray:
    """``G_t = sum_k discount^k r_{t+k}`` for every step of one episode (its end is terminal)."""
    r = np.asarray(rewards, dtype=np.float64)
    end = np.zeros(r.shape[0])
    end[-1:] = 1.0
    return discounted_returns(r, end, np.zeros(r.shape[0]), discount)[0]


def raise_incentive(
    rewards: Sequence[float], penalties: Mapping[str, float], discount: float
) -> dict[str, int]:
    """Per raise kind, the steps whose return-to-go is below that raise's penalty.

    Args:
        rewards: the episode's rewards, in order.
        penalties: terminal penalty of each raise kind (negative), by outcome name.
        discount: the learner's discount.

    Returns:
        ``{kind: steps}``: at those steps ending the episode with that raise instead of
        carrying on as the policy did would have returned more.
    """
    g = return_to_go(rewards, discount)
    return {kind: int(np.sum(g < p)) for kind, p in penalties.items()}
