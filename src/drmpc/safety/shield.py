"""The safety step of DR-MPC w/ OOD (paper Section V), written once.

Every component that acts with a learned ``dr-mpc-ood`` policy (the trainer, the
actor-learner's actor, the evaluator's :class:`~drmpc.policy.checkpoint.LearnedPolicy` and the
runtime :class:`~drmpc.runtime.controller.Controller`) passes the policy's proposal through
:meth:`SafetyShield.step`:

1. the OOD detector asks whether the state's latent embedding is in distribution, with its
   threshold at the training progress ``step / (total_steps - 1)`` (1.0, its end-of-training
   scale, when deployed deterministically);
2. in distribution, the proposal executes;
3. out of distribution, the CVMM check tests the proposal, and if it is unsafe the
   heuristic policy replaces it with the CVMM-safe backup action closest to a_MPC.

:func:`make_heuristic` is the one place a heuristic policy is built from an environment's
settings, so that the CVMM margins always match the robot, the people and the corridor.
Nothing here imports torch.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from drmpc.core.config import CrowdConfig, RobotConfig, TerminationConfig
from drmpc.safety.detour import HeuristicOptions
from drmpc.safety.heuristic import HeuristicConfig, HeuristicPolicy
from drmpc.safety.ood import KNNOODDetector

FloatArray = NDArray[np.float64]


def make_heuristic(
    robot: RobotConfig,
    human_radius: float,
    termination: TerminationConfig,
    corridor_width: float,
    options: HeuristicOptions | None = None,
) -> HeuristicPolicy:
    """The heuristic policy whose CVMM margins match these settings.

    Args:
        robot: the robot's radius, step length and turn-rate limit.
        human_radius: the people's radius in metres.
        termination: the raise margins the CVMM check uses.
        corridor_width: the scenario's full corridor width in metres.
        options: the heuristic's rule (``EnvConfig.heuristic``; default
            :class:`~drmpc.safety.detour.HeuristicOptions`).
    """
    crowd = CrowdConfig(radius=human_radius)
    return HeuristicPolicy(
        HeuristicConfig.from_env(robot, crowd, termination, corridor_width, options)
    )


def threshold_progress(step: int, total_steps: int | None) -> float:
    """Training progress in [0, 1] that sets the OOD threshold's schedule.

    ``None`` total steps (a deployed policy, not training) gives 1.0, the end-of-training
    threshold.
    """
    if total_steps is None:
        return 1.0
    return step / max(total_steps - 1, 1)


@dataclass(frozen=True)
class ShieldOutcome:
    """What the safety step decided for one proposal.

    Attributes:
        action: the action to execute, ``(v, w)``.
        in_distribution: the OOD detector's answer; ``None`` when there is no detector.
        overridden: whether the heuristic replaced the proposal.
    """

    action: FloatArray
    in_distribution: bool | None
    overridden: bool


class SafetyShield:
    """OOD detection, then the CVMM check and the heuristic override (paper Section V).

    Args:
        detector: the OOD detector over the actor's latent; ``None`` passes every proposal
            through (the models without the pipeline).
        heuristic: the heuristic policy whose CVMM check and backup actions override unsafe
            out-of-distribution proposals; required with a detector.
    """

    def __init__(self, detector: KNNOODDetector | None, heuristic: HeuristicPolicy | None):
        if detector is not None and heuristic is None:
            raise ValueError("a SafetyShield with an OOD detector needs a heuristic policy")
        self.detector = detector
        self.heuristic = heuristic

    def reset(self) -> None:
        """Forget the heuristic's committed side before a new episode."""
        if self.heuristic is not None:
            self.heuristic.reset()

    @property
    def active(self) -> bool:
        """Whether the shield checks proposals (it has a detector)."""
        return self.detector is not None

    def step(
        self,
        obs: Mapping[str, np.ndarray],
        proposal: np.ndarray,
        embedding: np.ndarray | None,
        progress: float,
        a_mpc: np.ndarray | None = None,
    ) -> ShieldOutcome:
        """Check one proposal.

        Args:
            obs: the state the proposal was made in.
            proposal: the policy's action ``(v, w)``.
            embedding: the actor's fused latent of ``obs`` (what the detector compares).
            progress: the threshold schedule's progress, :func:`threshold_progress`.
            a_mpc: the MPC action the heuristic stays close to (default row 0 of
                ``obs["mpc_actions"]``).
        """
        action = np.asarray(proposal, dtype=np.float64)
        if self.detector is None:
            return ShieldOutcome(action, None, False)
        if embedding is None:
            raise ValueError("the OOD detector needs the actor's embedding of the state")
        in_dist = bool(self.detector.is_in_distribution(np.asarray(embedding)[None], progress)[0])
        if in_dist:
            return ShieldOutcome(action, True, False)
        assert self.heuristic is not None
        if a_mpc is None:
            a_mpc = np.asarray(obs["mpc_actions"][0], dtype=np.float64)
        safe, overridden = self.heuristic.safety_filter(obs, action, a_mpc)  # type: ignore[arg-type]
        return ShieldOutcome(np.asarray(safe, dtype=np.float64), False, bool(overridden))
