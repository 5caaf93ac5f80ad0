"""What a transition stores: the learner's action and the end of an episode (s', terminated).

Shared by the simulated trainer and the remote actor, so both feed the learner the same MDP.
"""

from __future__ import annotations

import numpy as np

from drmpc.obs.builder import Observation
from drmpc.policy.acting import Decision, PolicyActor

EPISODE_ENDS = ("terminal", "continue")
"""Values of :attr:`TrainConfig.episode_ends`."""


def stored_end(
    episode_ends: str,
    terminated: bool,
    truncated: bool,
    next_obs: Observation,
    reset_obs: Observation | None,
) -> tuple[Observation, bool]:
    """The ``(s', terminated)`` a transition stores, per :attr:`TrainConfig.episode_ends`.

    Args:
        episode_ends: ``terminal`` or ``continue``.
        terminated: the environment ended the episode (raise, goal, actuation).
        truncated: the episode timed out.
        next_obs: the observation the step returned.
        reset_obs: the observation after the soft reset that follows an end (``None`` when
            the episode goes on).
    """
    if episode_ends == "continue" and (terminated or truncated):
        assert reset_obs is not None, "an episode end is followed by a soft reset"
        return reset_obs, False
    return next_obs, bool(terminated)


def stored_action(
    agent: PolicyActor, action: np.ndarray, decision: Decision, executed: np.ndarray
) -> np.ndarray:
    """The action a transition stores for the learner.

    The executed action after a safety override and for DR-MPC (whose blend is what ran);
    otherwise the learner's own action (the residual correction for residual DRL).
    """
    overridden = not np.allclose(action, decision.action)
    return executed if overridden or agent.is_drmpc else decision.learner_action
