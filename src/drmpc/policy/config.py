"""Frozen configuration dataclasses for the policy networks.

Sources: ``paper`` is Han et al., RA-L 2025; ``ref`` is the authors' public implementation
(docs/defaults.md lists every such default); ``ours`` marks a choice this package makes where
neither fixes a value.  Input sizes are never written here: they follow from
:class:`drmpc.core.config.ObservationConfig` (see :func:`NetworkConfig.input_dims`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numpy as np
from numpy.typing import NDArray

from drmpc.core.bounds import Bound, check_bounds, finite, non_negative, positive, require, widths
from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.obs.builder import observation_shapes

#: (v, w): the action dimension of the unicycle robot.
ACTION_DIM = 2


@dataclass(frozen=True)
class ActionCellsConfig:
    """The partition of the human-avoidance action space into cells (paper Section IV).

    Cells are the Cartesian product of the speed bins and the turn-rate bins, numbered speed
    major: cell ``i * n_turn_bins + j`` has speed bin ``i`` and turn bin ``j``.

    Attributes:
        v_edges: increasing speed bin edges in m/s; ``len - 1`` bins (paper: two bins
            [v_min, v_middle], [v_middle, v_max']; ref: edges 0, 0.4, 0.8, i.e. the top edge is
            0.8 v_max so that alpha = 0 is recognisably path tracking).
        w_edges: increasing turn-rate bin edges in rad/s; ``len - 1`` bins (paper: three bins;
            ref: -w_max, -w_max/3, w_max/3, w_max).
    """

    v_edges: tuple[float, ...] = (0.0, 0.4, 0.8)
    w_edges: tuple[float, ...] = (-1.0, -1.0 / 3.0, 1.0 / 3.0, 1.0)

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "v_edges": Bound(-100.0, 100.0, max_items=64),
        "w_edges": Bound(-100.0, 100.0, max_items=64),
    }

    def __post_init__(self) -> None:
        check_bounds(self)
        for name, edges in (("v_edges", self.v_edges), ("w_edges", self.w_edges)):
            if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:], strict=False)):
                raise ValueError(f"{name} must be at least two increasing values, got {edges}")

    @classmethod
    def for_robot(cls, robot: RobotConfig, v_top_fraction: float = 0.8) -> ActionCellsConfig:
        """The reference partition scaled to a robot's limits (ref: top speed edge 0.8 v_max).

        Args:
            robot: the robot whose action limits bound the cells.
            v_top_fraction: the top speed edge as a fraction of ``v_max`` (ref: 0.8).
        """
        v_top = v_top_fraction * robot.v_max
        v_mid = 0.5 * (robot.v_min + v_top)
        w = robot.w_max
        return cls(v_edges=(robot.v_min, v_mid, v_top), w_edges=(-w, -w / 3.0, w / 3.0, w))

    @property
    def n_speed_bins(self) -> int:
        """Number of speed bins."""
        return len(self.v_edges) - 1

    @property
    def n_turn_bins(self) -> int:
        """Number of turn-rate bins."""
        return len(self.w_edges) - 1

    @property
    def num_cells(self) -> int:
        """Number of cells C, i.e. candidate human-avoidance actions (paper: 6)."""
        return self.n_speed_bins * self.n_turn_bins

    def bounds(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Per-cell lower and upper corners, each ``(C, 2)`` float32 as (v, w)."""
        v_lo = np.repeat(np.asarray(self.v_edges[:-1]), self.n_turn_bins)
        v_hi = np.repeat(np.asarray(self.v_edges[1:]), self.n_turn_bins)
        w_lo = np.tile(np.asarray(self.w_edges[:-1]), self.n_speed_bins)
        w_hi = np.tile(np.asarray(self.w_edges[1:]), self.n_speed_bins)
        low = np.stack([v_lo, w_lo], axis=-1).astype(np.float32)
        high = np.stack([v_hi, w_hi], axis=-1).astype(np.float32)
        return low, high


class InputDims(NamedTuple):
    """Flattened input sizes derived from an :class:`ObservationConfig`."""

    path: int
    robot_positions: int
    robot_velocities: int
    history: int
    max_humans: int
    mpc_actions: int


@dataclass(frozen=True)
class NetworkConfig:
    """Layer sizes of the human avoidance network, the path MLP and the fusion MLP.

    Hidden-layer tuples list the widths between the input and the output layer, so
    ``robot_hidden=(16, 16)`` with ``robot_embedding=16`` is the ref's 12 -> 16 -> 16 -> 16.

    Attributes:
        robot_hidden: hidden widths of the robot-trajectory MLP (ref: 16, 16).
        robot_embedding: output width of the robot-trajectory MLP (ref: 16).
        gru_hidden: hidden size of the per-human GRU, also the human-human attention width
            (ref: 64).
        hh_heads: heads of the human-human multi-head attention (ref: 8).
        rh_heads: heads of the robot-human attention (ref: 2).
        rh_dim: per-head width of the robot-human attention and width of its output (ref: 64).
        crowd_hidden: hidden widths of the crowd MLP after the robot-human attention (ours: 64;
            the paper names "one last MLP").
        crowd_embedding: width of the crowd embedding e_HA (ref: 64).
        path_hidden: hidden widths of the path MLP (ref: 64, 64, 64).
        path_embedding: width of the path embedding (ref: 64).
        fusion_hidden: hidden widths of the fusion MLP (ref: 128, 64, 64).
        fused_dim: width of the fused embedding, the OOD feature (ref: 64).
        head_hidden: hidden widths of the actor's HA-action, alpha and probability heads
            (ref: 32, 32, 32, 32).
        critic_hidden: hidden widths of the critic's fusion MLP, which ends in the Q-value
            (paper: the critic shares the actor's architecture up to and including the first
            fusion MLP, which outputs Q; ours: the actor's fusion widths).
        critic_sees_mpc: the critics' state input also holds the MPC actions that the actor
            sees (paper: off, the critic shares the actor's fusion input [e_HA, e_PT, past
            velocities]; on: Q(s, a) can compare a with a_MPC directly instead of inferring
            the path-tracking action from the path embedding).
        layer_norm: LayerNorm after every hidden linear layer (ref: on).
        head_init_scale: the final linear layer of each actor head starts with its weights
            scaled by this factor, so the initial policy sits at the centre of the cells, with
            uniform cell probabilities and alpha means near zero (ours).
    """

    robot_hidden: tuple[int, ...] = (16, 16)
    robot_embedding: int = 16
    gru_hidden: int = 64
    hh_heads: int = 8
    rh_heads: int = 2
    rh_dim: int = 64
    crowd_hidden: tuple[int, ...] = (64,)
    crowd_embedding: int = 64
    path_hidden: tuple[int, ...] = (64, 64, 64)
    path_embedding: int = 64
    fusion_hidden: tuple[int, ...] = (128, 64, 64)
    fused_dim: int = 64
    head_hidden: tuple[int, ...] = (32, 32, 32, 32)
    critic_hidden: tuple[int, ...] = (128, 64, 64)
    critic_sees_mpc: bool = False
    layer_norm: bool = True
    head_init_scale: float = 0.1

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        **{
            name: positive(4096, integer=True)
            for name in (
                "robot_embedding",
                "gru_hidden",
                "hh_heads",
                "rh_heads",
                "rh_dim",
                "crowd_embedding",
                "path_embedding",
                "fused_dim",
            )
        },
        **{
            name: widths()
            for name in (
                "robot_hidden",
                "crowd_hidden",
                "path_hidden",
                "fusion_hidden",
                "head_hidden",
                "critic_hidden",
            )
        },
        "head_init_scale": non_negative(100.0),
    }

    def __post_init__(self) -> None:
        check_bounds(self)
        require(
            self,
            self.gru_hidden % self.hh_heads == 0,
            "gru_hidden",
            f"must be divisible by hh_heads = {self.hh_heads}, got {self.gru_hidden}",
        )

    @staticmethod
    def tiny() -> NetworkConfig:
        """Every width 8 to 16: networks that train fast enough for smoke runs and tests.

        The architecture is the paper's (the same blocks, inputs and outputs); only the
        widths shrink, so a tiny run exercises every code path. Not for results.
        """
        return NetworkConfig(
            robot_hidden=(8,),
            robot_embedding=8,
            gru_hidden=8,
            hh_heads=2,
            rh_heads=1,
            rh_dim=8,
            crowd_hidden=(8,),
            crowd_embedding=8,
            path_hidden=(16,),
            path_embedding=8,
            fusion_hidden=(16,),
            fused_dim=8,
            head_hidden=(8,),
            critic_hidden=(16,),
        )

    @staticmethod
    def input_dims(obs: ObservationConfig) -> InputDims:
        """Flattened input sizes of an observation, read from its one layout.

        The layout is :func:`drmpc.obs.builder.observation_shapes` (docs/interfaces.md).
        """
        shapes = {k: shape for k, (shape, _) in observation_shapes(obs).items()}
        max_humans, history, _ = shapes["humans"]
        return InputDims(
            path=int(np.prod(shapes["path"])),
            robot_positions=int(np.prod(shapes["robot_positions"])),
            robot_velocities=int(np.prod(shapes["robot_velocities"])),
            history=history,
            max_humans=max_humans,
            mpc_actions=int(np.prod(shapes["mpc_actions"])),
        )

    def fusion_input_dim(self, obs: ObservationConfig) -> int:
        """Crowd + path embeddings + past robot velocities (ref: 64 + 64 + 12 = 140)."""
        return self.crowd_embedding + self.path_embedding + self.input_dims(obs).robot_velocities


@dataclass(frozen=True)
class DRMPCConfig:
    """The DR-MPC actor's blending and exploration (paper Section IV).

    Attributes:
        cells: the action-space cells of the candidate human-avoidance actions.
        beta_init: initial value of the learned bias beta in alpha = clip(alpha_raw +
            tanh(beta), 0, 1) (paper: -0.8; ref: -0.5).
        beta_clamp: if set, tanh(beta) is clamped to [-beta_clamp, beta_clamp] (paper: none;
            ref: 0.5).
        alpha_log_std_min: lower clamp of the log-std of the pre-tanh alpha Gaussian (ref: -6).
        alpha_log_std_max: upper clamp of the log-std (ref: 1).
        alpha_log_std_init: initial log-std of the pre-tanh alpha Gaussian, set through the
            bias of the alpha head (ours: -1, std 0.37; with beta = -0.8 a cell's alpha is
            non-zero for about a fifth of the samples, so learning signal flows to alpha and
            beta while the blended action stays near a_MPC).
        exploration_std_init: std of the Gaussian noise added pre-tanh to the HA-action means
            (paper: a predetermined decaying variance, TD3; ref: 0.15).
        exploration_decay: multiplicative decay of the exploration std (ref: 0.98).
        exploration_decay_every: data steps between decays (ref: 250).
        exploration_std_min: floor of the exploration std (ref: 0.005).
    """

    cells: ActionCellsConfig = field(default_factory=ActionCellsConfig)
    beta_init: float = -0.8
    beta_clamp: float | None = None
    alpha_log_std_min: float = -6.0
    alpha_log_std_max: float = 1.0
    alpha_log_std_init: float = -1.0
    exploration_std_init: float = 0.15
    exploration_decay: float = 0.98
    exploration_decay_every: int = 250
    exploration_std_min: float = 0.005

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "beta_init": finite(100.0),
        "beta_clamp": Bound(0.0, 1.0, lo_open=True, optional=True),
        "alpha_log_std_min": finite(100.0),
        "alpha_log_std_max": finite(100.0),
        "alpha_log_std_init": finite(100.0),
        "exploration_std_init": non_negative(10.0),
        "exploration_decay": Bound(0.0, 1.0, lo_open=True),
        "exploration_decay_every": positive(1_000_000_000, integer=True),
        "exploration_std_min": non_negative(10.0),
    }

    def __post_init__(self) -> None:
        check_bounds(self)
        lo, hi = self.alpha_log_std_min, self.alpha_log_std_max
        require(self, lo < hi, "alpha_log_std_min", f"must be below alpha_log_std_max = {hi}")
        require(
            self,
            lo <= self.alpha_log_std_init <= hi,
            "alpha_log_std_init",
            f"must be in [alpha_log_std_min, alpha_log_std_max] = [{lo}, {hi}], "
            f"got {self.alpha_log_std_init}",
        )

    @classmethod
    def reference(cls) -> DRMPCConfig:
        """The reference implementation's beta (documented alternative to the paper's)."""
        return cls(beta_init=-0.5, beta_clamp=0.5)

    def exploration_std(self, data_step: int) -> float:
        """Exploration std after ``data_step`` environment steps (ref schedule)."""
        decays = data_step // self.exploration_decay_every
        std = self.exploration_std_init * self.exploration_decay**decays
        return max(self.exploration_std_min, std)


_LOG_STD_BOUNDS: Mapping[str, Bound] = {
    "log_std_min": finite(100.0),
    "log_std_max": finite(100.0),
}
"""Ranges of the log-std clamps of the baselines' tanh-Gaussian heads."""


def _check_gaussian_head(cfg: NaiveDRLConfig | ResidualDRLConfig) -> None:
    """The ranges of ``cfg``, and a log-std clamp whose lower end is below its upper end."""
    check_bounds(cfg)
    require(
        cfg,
        cfg.log_std_min < cfg.log_std_max,
        "log_std_min",
        f"must be below log_std_max = {cfg.log_std_max}",
    )


@dataclass(frozen=True)
class NaiveDRLConfig:
    """The naive DRL baseline: a tanh-Gaussian over the whole action space (paper VI-B).

    Attributes:
        log_std_min: lower clamp of the action log-std (ref: -20).
        log_std_max: upper clamp of the action log-std (ref: 2).
    """

    log_std_min: float = -20.0
    log_std_max: float = 2.0

    BOUNDS: ClassVar[Mapping[str, Bound]] = _LOG_STD_BOUNDS

    def __post_init__(self) -> None:
        _check_gaussian_head(self)


@dataclass(frozen=True)
class ResidualDRLConfig:
    """The residual DRL baseline: a corrective action added to a_MPC (paper VI-B).

    Attributes:
        v_range: the correction's linear speed lies in [-v_range, v_range] (paper: 1).
        w_range: the correction's turn rate lies in [-w_range, w_range] (paper: 2).
        log_std_min: lower clamp of the correction log-std (ref: -20).
        log_std_max: upper clamp of the correction log-std (ref: 2).
    """

    v_range: float = 1.0
    w_range: float = 2.0
    log_std_min: float = -20.0
    log_std_max: float = 2.0

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "v_range": positive(100.0),
        "w_range": positive(100.0),
        **_LOG_STD_BOUNDS,
    }

    def __post_init__(self) -> None:
        _check_gaussian_head(self)
