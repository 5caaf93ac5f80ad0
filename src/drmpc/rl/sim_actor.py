"""The simulated robot of the actor-learner split: it acts and streams its transitions.

:class:`SimActor` stands in for a real robot in front of a
:class:`~drmpc.rl.remote.LearnerService`: it acts with the newest weights the learner
published, through the trainer's own safety step, and sends every executed transition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from drmpc.core.config_io import from_dict
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.policy.checkpoint import apply_policy_weights
from drmpc.policy.threads import configure_torch_threads
from drmpc.rl.agents import Agent, make_agent
from drmpc.rl.config import ExperimentConfig
from drmpc.rl.trainer import choose_action, env_shield
from drmpc.rl.transitions import stored_action, stored_end
from drmpc.runtime.streaming import RobotLink, StreamConfig
from drmpc.runtime.wire import PolicyWeights, Transition
from drmpc.safety.ood import KNNOODDetector
from drmpc.sim.rewards import REWARD_TERMS


@dataclass(frozen=True)
class ActorSummary:
    """What a :class:`SimActor` run did.

    Attributes:
        transitions: transitions sent.
        swaps: weight updates swapped in.
        weights_version: version of the weights acting at the end.
        pause_s: seconds spent waiting for the learner at pauses.
        bytes_sent: bytes of transition messages sent.
        rejected_weights: weight messages dropped as malformed.
    """

    transitions: int
    swaps: int
    weights_version: int
    pause_s: float
    bytes_sent: int
    rejected_weights: int


class SimActor:
    """The robot side in the simulator: acts, streams transitions, swaps in weights.

    The agent, the environment config and the pause schedule come from the learner's first
    publication, so the robot runs exactly the learner's network.

    Args:
        learner: the learner's endpoint (``tcp://HOST:5555``).
        scenario: scenario to run; ``None``: the learner's ``train.scenario``.
        seed: seeds the simulator and the action sampling.
        stream: transport settings.
        device: torch device of the acting network.
    """

    def __init__(
        self,
        learner: str,
        scenario: str | None = None,
        seed: int = 0,
        stream: StreamConfig | None = None,
        device: str = "cpu",
    ):
        self.learner = learner
        self.scenario = scenario
        self.seed = seed
        self.stream = stream or StreamConfig()
        self.device = torch.device(device)
        configure_torch_threads(0)  # acting at batch 1 gains nothing from a second thread
        self.agent: Agent | None = None
        """The acting agent (built by :meth:`run` from the learner's first weights)."""
        self.initial_actor: dict[str, torch.Tensor] | None = None
        """The actor's weights as first received (to compare against)."""

    def run(self, steps: int) -> ActorSummary:
        """Act for ``steps`` stored transitions, then say goodbye to the learner.

        Raises:
            RuntimeError: the learner is unreachable or stops answering.
            ValueError: the learner's config or weights are unusable.
        """
        if steps < 1:
            raise ValueError(f"steps must be at least 1, got {steps}")
        link = RobotLink(self.learner, self.stream)
        swaps, version, ok = 0, -1, False
        try:
            w = link.connect()
            cfg = from_dict(ExperimentConfig, w.config)
            env = PathCrowdEnv(self.scenario or cfg.train.scenario, cfg.env)
            torch.manual_seed(self.seed)
            agent = make_agent(w.model, cfg.agent, cfg.env, self.device)
            detector = (
                KNNOODDetector(cfg.ood, cfg.agent.network.fused_dim)
                if w.model == "dr-mpc-ood"
                else None
            )
            shield = env_shield(detector, env)
            self.agent = agent
            version = self._swap(agent, detector, w)
            self.initial_actor = agent.policy_state_dict()
            obs, _ = env.reset(seed=self.seed)
            for step in range(steps):
                new = link.poll()
                if new is not None and new.version > version:
                    version, swaps = self._swap(agent, detector, new), swaps + 1
                action, decision, out = choose_action(agent, obs, step, cfg.train.steps, shield)
                in_dist, overridden = out.in_distribution, out.overridden
                next_obs, reward, terminated, truncated, info = env.step(action)
                executed = info["executed_action"]
                extra = {f"reward/{k}": float(info[f"reward/{k}"]) for k in REWARD_TERMS}
                if in_dist is not None:
                    extra["ood/in_distribution"] = float(in_dist)
                    extra["ood/overridden"] = float(overridden)
                ended = terminated or truncated
                reset_obs = env.reset(options={"soft": True})[0] if ended else None
                s2, term = stored_end(
                    cfg.train.episode_ends, terminated, truncated, next_obs, reset_obs
                )
                tr = Transition(
                    obs=obs,
                    action=stored_action(agent, action, decision, executed),
                    reward=float(reward),
                    next_obs=s2,
                    terminated=term,
                    executed_action=np.asarray(executed, dtype=np.float64),
                    cell=int(decision.cell),
                    outcome=info["outcome"],
                    info=extra,
                )
                new = link.send(tr)
                if new is not None and new.version > version:
                    version, swaps = self._swap(agent, detector, new), swaps + 1
                obs = reset_obs if reset_obs is not None else next_obs
            ok = True
        finally:
            # After a failure the learner may be gone: do not wait to say goodbye.
            link.close(bye=ok)
        return ActorSummary(
            transitions=link.sender.sent,
            swaps=swaps,
            weights_version=version,
            pause_s=link.pause_s,
            bytes_sent=link.sender.bytes_sent,
            rejected_weights=link.weights.rejected,
        )

    @staticmethod
    def _swap(agent: Agent, detector: KNNOODDetector | None, w: PolicyWeights) -> int:
        if w.model != agent.kind:
            raise ValueError(f"the learner now trains {w.model}, this actor runs {agent.kind}")
        apply_policy_weights(agent, detector, w.actor, w.ood, f"weights version {w.version}")
        return w.version
