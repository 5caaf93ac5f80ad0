"""The environment's configuration and bookkeeping: EnvConfig, the outcomes, a traversal."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar

from drmpc.control.mpc_config import MPCConfig
from drmpc.core.bounds import Bound, check_bounds, non_negative, positive, require
from drmpc.core.config import (
    CrowdConfig,
    ObservationConfig,
    PerceptionConfig,
    RewardConfig,
    RobotConfig,
    TerminationConfig,
)
from drmpc.safety.detour import HeuristicOptions

OUTCOMES = ("success", "end_deviation", "safety_human", "safety_corridor", "actuation", "timeout")
"""Every episode ends in exactly one of these (``timeout`` only on truncation)."""


@dataclass(frozen=True)
class EnvConfig:
    """Everything the environment needs; composed of the components' configs.

    Attributes:
        robot: the unicycle robot.
        crowd: the simulated humans; a scenario's ``humans`` entry overrides count and model.
        obs: the state construction.
        perception: noisy, missed and false people detections (off by default).
        reward: reward scales.
        termination: terminal thresholds.
        mpc: the MPC path tracker that provides ``mpc_actions``.
        heuristic: the heuristic policy's rule (the ``heuristic`` baseline and the
            ``dr-mpc-ood`` fallback built for this environment).
        mpc_in_observation: solve the MPC every step for ``mpc_actions`` (needed by every
            policy of the package; off only to use the bare simulator, then zeros).
        node_spacing: path node spacing in metres (ref: 0.2).
        max_recovery_steps: scripted soft-reset steps before the robot is placed on the path
            at the nearest clear point instead (not in the paper; ref recovers by script).
        trail_length: steps of trail drawn for the robot and the humans when rendering.
        render_size: rendered frame size in pixels (width, height).
    """

    robot: RobotConfig = field(default_factory=RobotConfig)
    crowd: CrowdConfig = field(default_factory=CrowdConfig)
    obs: ObservationConfig = field(default_factory=ObservationConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    heuristic: HeuristicOptions = field(default_factory=HeuristicOptions)
    mpc_in_observation: bool = True
    node_spacing: float = 0.2
    max_recovery_steps: int = 40
    trail_length: int = 24
    render_size: tuple[int, int] = (480, 480)

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "node_spacing": positive(10.0),
        "max_recovery_steps": non_negative(100_000, integer=True),
        "trail_length": non_negative(100_000, integer=True),
        "render_size": Bound(16, 8192, integer=True, max_items=2),
    }

    def __post_init__(self) -> None:
        check_bounds(self)
        require(
            self,
            self.obs.mpc_actions <= self.mpc.horizon,
            "obs.mpc_actions",
            f"must be at most mpc.horizon = {self.mpc.horizon} (the plan's length), "
            f"got {self.obs.mpc_actions}",
        )


@dataclass
class _Episode:
    """Bookkeeping of the current traversal."""

    leg: int = 0
    steps: int = 0
    start_s: float = 0.0
    reward: float = 0.0
    outcome: str | None = None
    deviation_sum: float = 0.0
    disturbance_sum: float = 0.0
