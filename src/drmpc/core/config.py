"""Frozen configuration dataclasses for the simulator components.

Every default traces to the paper (``paper``) or, where the paper is silent, to the authors'
reference implementation (``ref``); docs/defaults.md lists every such default.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar

from drmpc.core.bounds import Bound, check_bounds, finite, non_negative, positive, require
from drmpc.core.names import BUILTIN_LOGS

MAX_PEOPLE = 1000
"""Most people a crowd or an observation may hold (the paper's crowd has 6)."""


@dataclass(frozen=True)
class RobotConfig:
    """Unicycle robot.

    Attributes:
        radius: body radius in metres (ref: 0.3).
        v_min: minimum linear speed in m/s (paper: 0).
        v_max: maximum linear speed in m/s (paper: 1).
        w_max: maximum turn rate in rad/s; the range is [-w_max, w_max] (paper: 1).
        dt: control period in seconds (paper: 0.25 s in simulation).
        max_linear_accel: |dv/dt| limit in m/s^2, ``None`` for none (off by default; part of
            the paper's "Sim Model Adjusted" realism, Section VII).
        max_angular_accel: |dw/dt| limit in rad/s^2, ``None`` for none (off by default).
        action_delay_steps: commands take effect this many steps late (off by default).
    """

    radius: float = 0.3
    v_min: float = 0.0
    v_max: float = 1.0
    w_max: float = 1.0
    dt: float = 0.25
    max_linear_accel: float | None = None
    max_angular_accel: float | None = None
    action_delay_steps: int = 0

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "radius": positive(10.0),
        "v_min": finite(10.0),
        "v_max": positive(10.0),
        "w_max": positive(10.0),
        "dt": positive(10.0),
        "max_linear_accel": positive(1e3, optional=True),
        "max_angular_accel": positive(1e3, optional=True),
        "action_delay_steps": non_negative(100, integer=True),
    }

    def __post_init__(self) -> None:
        check_bounds(self)
        require(self, self.v_min < self.v_max, "v_min", f"must be below v_max = {self.v_max}")


@dataclass(frozen=True)
class OrcaConfig:
    """ORCA parameters for simulated humans (all ref, from CrowdNav).

    Attributes:
        neighbor_dist: neighbour search distance in metres (ref: 10).
        max_neighbors: neighbours considered per agent (ref: 10).
        time_horizon: agent time horizon in seconds (ref: 5).
        time_horizon_obst: obstacle time horizon in seconds (ref: 5).
        safety_space: extra radius ORCA keeps around each agent (ref: 0.175, i.e. the radius
            is inflated to 0.485 m inside ORCA only; collisions use the true radius).
    """

    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0
    time_horizon_obst: float = 5.0
    safety_space: float = 0.175

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "neighbor_dist": positive(1e3),
        "max_neighbors": positive(1000, integer=True),
        "time_horizon": positive(1e3),
        "time_horizon_obst": positive(1e3),
        "safety_space": non_negative(10.0),
    }

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass(frozen=True)
class SocialForceConfig:
    """Helbing-Molnar social force model (for sim-to-sim transfer checks).

    Defaults are the common values of Helbing & Molnar (1995) / PySocialForce, not from the
    paper, which uses ORCA only.

    Attributes:
        relaxation_time: tau, seconds to reach the preferred velocity (0.5).
        repulsion_strength: A, magnitude of agent repulsion in m/s^2 (7.0: with the
            textbook 2.1 humans overlapped in 6.6% of 0.25 s steps here, 7.0 kept them apart).
        repulsion_range: B, decay length of the repulsion in metres (0.3).
        lambda_anisotropy: weight of forces from behind, in [0, 1] (0.35).
        substeps: integration substeps per simulator step, for stability (4).
    """

    relaxation_time: float = 0.5
    repulsion_strength: float = 7.0
    repulsion_range: float = 0.3
    lambda_anisotropy: float = 0.35
    substeps: int = 4

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "relaxation_time": positive(100.0),
        "repulsion_strength": non_negative(1e4),
        "repulsion_range": positive(100.0),
        "lambda_anisotropy": Bound(0.0, 1.0),
        "substeps": positive(1000, integer=True),
    }

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass(frozen=True)
class CrowdMixtureConfig:
    """Training beyond ORCA: the crowd model drawn per episode from a weighted mixture.

    Off by default (the paper trains on ORCA humans only). When a weight other than ``orca``
    is positive, every hard reset and every new traversal of the continuous task (after a
    success, an end deviation or a timeout) draws one of the four crowds with probability
    proportional to its weight (:class:`~drmpc.sim.humans.mixture.MixtureHumans`). The
    scenario's standing people stay in every one.

    Attributes:
        orca: weight of the scenario's crowd moved by ORCA (paper: the only model, 1).
        social_force: weight of the same crowd moved by the social force model (0).
        standing: weight of people standing on the path ahead and nobody walking (0).
        replay: weight of recorded pedestrians replayed through the arena (0).
        standing_count: a standing episode puts 1 to this many people on the path, each
            equally likely (2: the paper's qualitative OOD test has two).
        standing_lateral: their offsets from the centreline are uniform in +- this, metres
            (0.3: as the stress scenario ``stress-stand-sides``).
        replay_log: the built-in log replayed (``eth``, ``hotel`` or ``zara1``; ``eth``:
            the busiest of the three, the scene of ``examples/scenarios/eth-replay.yaml``),
            its median position moved to the arena's centre.
    """

    orca: float = 1.0
    social_force: float = 0.0
    standing: float = 0.0
    replay: float = 0.0
    standing_count: int = 2
    standing_lateral: float = 0.3
    replay_log: str = "eth"

    def __post_init__(self) -> None:
        for name in ("orca", "social_force", "standing", "replay", "standing_lateral"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(
                    f"crowd.mixture.{name} must be a finite number >= 0, got {value!r}"
                )
        if self.orca + self.social_force + self.standing + self.replay <= 0:
            raise ValueError("crowd.mixture: at least one weight must be positive, got all 0")
        if self.standing_count < 1:
            raise ValueError(
                f"crowd.mixture.standing_count must be at least 1, got {self.standing_count}"
            )
        if self.replay_log not in BUILTIN_LOGS:
            raise ValueError(
                f"crowd.mixture.replay_log must be one of {', '.join(BUILTIN_LOGS)}, "
                f"got {self.replay_log!r}"
            )

    @property
    def weights(self) -> dict[str, float]:
        """The four weights by crowd name, in the order the draw uses."""
        return {
            "orca": float(self.orca),
            "social_force": float(self.social_force),
            "standing": float(self.standing),
            "replay": float(self.replay),
        }

    @property
    def active(self) -> bool:
        """Whether any crowd other than ORCA can be drawn (else the paper's ORCA crowd)."""
        return any(w > 0 for name, w in self.weights.items() if name != "orca")


@dataclass(frozen=True)
class CrowdConfig:
    """The simulated crowd (paper Section VI-A; numbers from ref).

    Attributes:
        count: roaming humans (paper: 6).
        model: ``"orca"``, ``"social_force"`` or ``"replay"`` (paper: ORCA).
        radius: human radius in metres (ref: 0.3).
        max_speed: maximum human speed in m/s (ref: 1.0).
        pref_speed: preferred walking speed in m/s (ref: 1.0, unit vector to the goal).
        spawn_radius: humans spawn on a circle of this radius around the arena centre, goal at
            the antipode (ref: 5).
        spawn_noise: uniform noise in metres added to spawn and goal points; breaks symmetric
            ORCA deadlocks (ref: "small noise"; 0.5 here).
        goal_tolerance: a human within this distance of its goal draws a new one (ref: 0.3).
        min_spacing_robot: minimum spawn distance to the robot in metres (ref: 1.1).
        min_spacing_humans: minimum spawn distance between humans in metres (ref: 0.8).
        warm_start_steps: human steps simulated before the robot acts (ref: 6).
        robot_visible: humans react to the robot (paper: visible, for the disturbance term).
        overlap_tolerance: ORCA lets agents overlap slightly; human-human overlaps up to this
            depth in metres are not counted as collisions in checks and tests (0.05).
        orca: ORCA parameters.
        social_force: social force parameters.
        mixture: a per-episode mixture of crowd models for training (off: ORCA only, paper).
    """

    count: int = 6
    model: str = "orca"
    radius: float = 0.3
    max_speed: float = 1.0
    pref_speed: float = 1.0
    spawn_radius: float = 5.0
    spawn_noise: float = 0.5
    goal_tolerance: float = 0.3
    min_spacing_robot: float = 1.1
    min_spacing_humans: float = 0.8
    warm_start_steps: int = 6
    robot_visible: bool = True
    overlap_tolerance: float = 0.05
    orca: OrcaConfig = field(default_factory=OrcaConfig)
    social_force: SocialForceConfig = field(default_factory=SocialForceConfig)
    mixture: CrowdMixtureConfig = field(default_factory=CrowdMixtureConfig)

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "count": non_negative(MAX_PEOPLE, integer=True),
        "radius": positive(10.0),
        "max_speed": positive(20.0),
        "pref_speed": positive(20.0),
        "spawn_radius": positive(1e3),
        "spawn_noise": non_negative(100.0),
        "goal_tolerance": positive(100.0),
        "min_spacing_robot": non_negative(100.0),
        "min_spacing_humans": non_negative(100.0),
        "warm_start_steps": non_negative(10_000, integer=True),
        "overlap_tolerance": non_negative(10.0),
    }

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass(frozen=True)
class ObservationConfig:
    """State construction (paper Section III; sizes from ref).

    Attributes:
        history: H, positions per history including the current one (ref: 7, i.e. 6 past
            steps). The robot's past positions and past (v, w) have ``history - 1`` entries.
        nodes_behind: L, path nodes before the closest one in S_PT (ref: 5).
        nodes_ahead: F, path nodes after the closest one in S_PT (ref: 20).
        max_humans: human slots in S_HA; the nearest visible humans fill them (ref: 6 for the
            paper's crowd; larger for replayed crowds).
        sensor_range: humans farther than this (centre distance, metres) are not observed
            (ref: 4 m in the code but all humans observed; default: unlimited).
        fov: sensor field of view in radians centred on the heading (ref: 2 pi).
        mpc_actions: number of MPC actions included in the state (ref: 4).
        observation_delay_steps: the policy sees the state this many steps late ("Sim Model
            Adjusted" realism; off by default).
    """

    history: int = 7
    nodes_behind: int = 5
    nodes_ahead: int = 20
    max_humans: int = 6
    sensor_range: float = float("inf")
    fov: float = 2.0 * 3.141592653589793
    mpc_actions: int = 4
    observation_delay_steps: int = 0

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "history": Bound(2, 1000, integer=True),
        "nodes_behind": non_negative(1000, integer=True),
        "nodes_ahead": positive(1000, integer=True),
        "max_humans": positive(MAX_PEOPLE, integer=True),
        "sensor_range": positive(allow_inf=True),
        "fov": Bound(0.0, 2.0 * math.pi + 1e-9, lo_open=True),
        "mpc_actions": positive(1000, integer=True),
        "observation_delay_steps": non_negative(100, integer=True),
    }

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass(frozen=True)
class PerceptionConfig:
    """Imperfect people detection, for sim-to-real checks (all off by default).

    The paper's real robot (Section VII) sees missed and false detections and noisy positions.
    Rewards and terminations always use the true positions; only the state sees these.

    Attributes:
        position_noise_std: std of Gaussian noise on each detected position, metres.
        miss_probability: probability that a visible person is not detected in a step.
        false_detection_rate: expected false detections appearing per step (Poisson).
        false_detection_lifetime: steps a false detection persists (a static phantom).
        false_detection_range: phantoms appear uniformly within this distance of the robot.
        max_false_detections: at most this many phantoms at once (extra state slots).
    """

    position_noise_std: float = 0.0
    miss_probability: float = 0.0
    false_detection_rate: float = 0.0
    false_detection_lifetime: int = 3
    false_detection_range: float = 4.0
    max_false_detections: int = 4

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "position_noise_std": non_negative(10.0),
        "miss_probability": Bound(0.0, 1.0),
        "false_detection_rate": non_negative(100.0),
        "false_detection_lifetime": positive(10_000, integer=True),
        "false_detection_range": positive(1e3),
        "max_false_detections": non_negative(MAX_PEOPLE, integer=True),
    }

    def __post_init__(self) -> None:
        check_bounds(self)

    @property
    def enabled(self) -> bool:
        """Whether any imperfection is switched on."""
        return (
            self.position_noise_std > 0.0
            or self.miss_probability > 0.0
            or self.false_detection_rate > 0.0
        )


@dataclass(frozen=True)
class RewardConfig:
    """Scales of the reward terms (paper Section III equation (1)).

    Each term is a named function times its scale; setting a scale to 0 removes the term
    (the paper's Table II ablation).

    Attributes:
        path_advancement: per metre of arclength progress (paper: 5).
        deviation_xy: per metre of deviation, per step (paper: 0.5; ref: 0.45).
        deviation_theta: per radian of heading error, per step (paper: 0.03; ref: 0.45*0.05).
        goal: terminal penalty for ending the path with a heading error above the threshold
            or passing its end (paper: -5).
        corridor_collision: terminal penalty on a safety-corridor raise (paper: -10).
        actuation: terminal penalty for minimal actuation (paper: -20).
        human_collision: terminal penalty on a safety-human raise (paper: -15).
        disturbance_speed: per m/s of a human's speed change (paper: 5.6).
        disturbance_heading: per radian of a human's heading change (paper: 3.5).
        disturbance_radius: humans within this edge distance of the robot count (ref: 1.5 m);
            ``inf`` counts every human, as the paper's sum over all humans.
        disturbance_proximity_weight: weight each human by ``1 - d / disturbance_radius``
            (ref: on; paper: off).
    """

    path_advancement: float = 5.0
    deviation_xy: float = 0.5
    deviation_theta: float = 0.03
    goal: float = -5.0
    corridor_collision: float = -10.0
    actuation: float = -20.0
    human_collision: float = -15.0
    disturbance_speed: float = 5.6
    disturbance_heading: float = 3.5
    disturbance_radius: float = float("inf")
    disturbance_proximity_weight: bool = False

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        **{
            name: finite(1e6)
            for name in (
                "path_advancement",
                "deviation_xy",
                "deviation_theta",
                "goal",
                "corridor_collision",
                "actuation",
                "human_collision",
                "disturbance_speed",
                "disturbance_heading",
            )
        },
        "disturbance_radius": positive(allow_inf=True),
    }

    def __post_init__(self) -> None:
        check_bounds(self)

    @classmethod
    def reference(cls) -> RewardConfig:
        """The reference implementation's values (documented alternative to the paper's)."""
        return cls(
            deviation_xy=0.45,
            deviation_theta=0.45 * 0.05,
            disturbance_radius=1.5,
            disturbance_proximity_weight=True,
        )


@dataclass(frozen=True)
class TerminationConfig:
    """Terminal conditions (thresholds from ref; the paper names them, Section III).

    Attributes:
        goal_radius: success region around the last node in metres (ref: 0.3).
        goal_heading: heading error threshold at the goal in radians (ref: 0.5).
        corridor_raise_margin: the safety-corridor raise triggers this far inside the
            corridor edge (ref: 1.4 m raise for a 1.6 m half-width, i.e. 0.2).
        human_raise_distance: safety-human raise when the robot-human edge distance is below
            this (ref: 0.22 m, centre distance 0.82 m for radii 0.3).
        actuation_threshold: minimal-actuation termination when the sum of |v| over the last
            ``history - 1`` actions is below this (ref: 0.025).
        max_episode_steps: an episode longer than this is truncated (outcome ``timeout``);
            not in the paper, which has no evaluation episodes. ``0`` derives it as
            ``4 * path length / (v_max * dt) + 100`` steps.
    """

    goal_radius: float = 0.3
    goal_heading: float = 0.5
    corridor_raise_margin: float = 0.2
    human_raise_distance: float = 0.22
    actuation_threshold: float = 0.025
    max_episode_steps: int = 0

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "goal_radius": positive(100.0),
        "goal_heading": Bound(0.0, math.pi, lo_open=True),
        "corridor_raise_margin": non_negative(100.0),
        "human_raise_distance": non_negative(100.0),
        "actuation_threshold": non_negative(100.0),
        "max_episode_steps": non_negative(10_000_000, integer=True),
    }

    def __post_init__(self) -> None:
        check_bounds(self)
