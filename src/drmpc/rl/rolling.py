"""Rolling windows of a training run: outcome counts, rewards, OOD and departure shares.

The trainer logs these every record; :mod:`drmpc.eval.reference` fills the same windows for a
fixed policy, so learned runs and their reference levels are measured alike.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from drmpc.env.config import OUTCOMES
from drmpc.sim.rewards import REWARD_TERMS

CVMM_COUNTS = ("cvmm_trigger_drmpc_raise", "heuristic_raise", "heuristic_raise_drmpc_raise")
"""Counts per window of the steps where the CVMM check overrode the policy (logged as
``ood/cvmm_triggers``) and: the policy's own action would have raised the human safety check
at the next step; the heuristic's action did raise it; both. The paper's measure of the
check's conservatism (Section VI-C): ``cvmm_trigger_drmpc_raise / cvmm_triggers`` is "21%
of CVMM triggers result in DR-MPC collisions on the next timestep" early in training, 5% by
the end; ``heuristic_raise_drmpc_raise / heuristic_raise`` is "when the heuristic policy
causes a collision, DR-MPC also collides 90% of the time", 3% by the end. The policy's
action is counterfactual, so it comes from :meth:`PathCrowdEnv.counterfactual_human_check`."""


DEPART_TOLERANCE = 1e-3
"""An executed action farther than this (max norm, m/s or rad/s) from a_MPC departs from it."""


class Rolling:
    """Outcome counts and reward sums over the last ``window`` steps."""

    def __init__(self, window: int):
        self.outcomes: deque[str | None] = deque(maxlen=window)
        self.rewards: deque[float] = deque(maxlen=window)
        self.terms: dict[str, deque[float]] = {k: deque(maxlen=window) for k in REWARD_TERMS}
        self.in_dist: deque[float] = deque(maxlen=window)
        self.overridden: deque[float] = deque(maxlen=window)
        # 1.0 where the executed action departed from a_MPC (by more than DEPART_TOLERANCE).
        self.departed: deque[float] = deque(maxlen=window)
        # Per step, 1.0 where a CVMM override's counterfactual question had that answer.
        self.cvmm: dict[str, deque[float]] = {k: deque(maxlen=window) for k in CVMM_COUNTS}

    def metrics(self) -> dict[str, float]:
        """Counts and sums over the window, under their metric names."""
        out: dict[str, float] = {}
        for o in OUTCOMES:
            out[f"outcomes/{o}"] = float(sum(x == o for x in self.outcomes))
        out["rollout/reward_sum"] = float(sum(self.rewards))
        if self.departed:
            out["rollout/departs_from_mpc"] = float(np.mean(self.departed))
        for k, d in self.terms.items():
            out[f"reward/{k}"] = float(sum(d))
        if self.in_dist:
            out["ood/in_distribution_fraction"] = float(np.mean(self.in_dist))
            out["ood/override_fraction"] = float(np.mean(self.overridden))
            out["ood/cvmm_triggers"] = float(sum(self.overridden))
            for k, d in self.cvmm.items():
                out[f"ood/{k}"] = float(sum(d))
        return out

    def state_dict(self) -> dict[str, Any]:
        """The windows as plain lists (for checkpoints)."""
        return {
            "outcomes": ["" if o is None else o for o in self.outcomes],
            "rewards": list(self.rewards),
            "terms": {k: list(v) for k, v in self.terms.items()},
            "in_dist": list(self.in_dist),
            "overridden": list(self.overridden),
            "cvmm": {k: list(v) for k, v in self.cvmm.items()},
            "departed": list(self.departed),
        }

    def load_state_dict(self, r: dict[str, Any]) -> None:
        """Append the windows of :meth:`state_dict` (to a fresh instance)."""
        self.outcomes.extend(o or None for o in r["outcomes"])
        self.rewards.extend(r["rewards"])
        for k, v in r["terms"].items():
            self.terms[k].extend(v)
        self.in_dist.extend(r["in_dist"])
        self.overridden.extend(r["overridden"])
        # Checkpoints from before the CVMM counts: count from the resume on, aligned with
        # the other windows by zeros for the steps already in them.
        cvmm = r.get("cvmm") or {k: [0.0] * len(r["in_dist"]) for k in CVMM_COUNTS}
        for k, v in cvmm.items():
            self.cvmm[k].extend(v)
        self.departed.extend(r.get("departed", []))
