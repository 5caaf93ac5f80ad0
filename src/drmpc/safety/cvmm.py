"""Constant velocity motion model (CVMM) safety check (paper Section V, "Heuristic Safety Check").

A candidate action is rolled out for two seconds: the robot holds it (exact unicycle arcs) and
every observed human keeps the velocity given by the difference of its last two observed
positions. The action is unsafe when the rollout would trigger a safety-human raise at any step,
or when the robot's position after the first step would trigger a safety-corridor raise.

The check reads only the observation (``docs/interfaces.md``), so the same code runs in the
simulator and on a robot. Everything is expressed in the current robot frame: the robot sits at
the origin heading +x, and both human positions of a velocity estimate are already in that one
frame, so their difference is the human's displacement (rotated into the frame) and needs no
ego-motion correction.

Differences from the reference implementation (documented, not copied):

* the reference reads the simulator's true human velocities; here they come from the observed
  positions, as the paper describes (and as a real robot must);
* the reference checks the corridor on the first two steps; the paper says one step
  (``CVMMConfig.corridor_steps``);
* the reference adds 1e-3 m to the human threshold (0.821 m); here it is exactly
  ``robot_radius + human_radius + human_raise_distance`` (0.82 m with the defaults);
* the reference starts at the first predicted step; here the current configuration (t = 0) is
  also checked by default (``CVMMConfig.include_current``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drmpc.core.config import CrowdConfig, RobotConfig, TerminationConfig
from drmpc.core.geometry import raise_centre_distance, unicycle_arc

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Defaults of the simulator's geometry, so callers that use the paper's setup can omit them.
_ROBOT_RADIUS = RobotConfig().radius
_HUMAN_RADIUS = CrowdConfig().radius
_DT = RobotConfig().dt
# ref: corridor width 3.2 m (scenario ``corridor_width``), i.e. a 1.6 m half width.
_CORRIDOR_HALF_WIDTH = 1.6


@dataclass(frozen=True)
class CVMMConfig:
    """Parameters of the CVMM safety check.

    Attributes:
        horizon_steps: steps of the rollout (paper: two seconds; ref: 8 steps of 0.25 s).
        human_raise_distance: edge-distance margin of the safety-human raise; the centre
            distance threshold is ``robot_radius + human_radius + human_raise_distance``
            (ref: 0.22 m, i.e. 0.82 m for radii 0.3; the reference code uses 0.821 m).
        corridor_raise_margin: the safety-corridor raise triggers at a path deviation greater
            than ``corridor_half_width - corridor_raise_margin`` (ref: 0.2, i.e. 1.4 m for a
            3.2 m wide corridor).
        corridor_steps: rollout steps on which the corridor is checked (paper: "the
            one-timestep rollout", 1; ref code: 2).
        include_current: also check the human distance at t = 0 (the humans' and the robot's
            current positions). The reference starts at the first predicted step; checking the
            present too means a robot already inside the raise distance has no safe action,
            which makes the heuristic fall back to moving away (``HeuristicPolicy``).

    """

    horizon_steps: int = 8
    human_raise_distance: float = TerminationConfig.human_raise_distance
    corridor_raise_margin: float = TerminationConfig.corridor_raise_margin
    corridor_steps: int = 1
    include_current: bool = True

    def __post_init__(self) -> None:
        if self.horizon_steps < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {self.horizon_steps}")
        if not 0 <= self.corridor_steps <= self.horizon_steps:
            raise ValueError(
                f"corridor_steps must be in [0, horizon_steps], got {self.corridor_steps}"
            )

    @classmethod
    def from_termination(cls, termination: TerminationConfig, **overrides: Any) -> CVMMConfig:
        """Take the raise margins from the environment's terminal conditions.

        Keeps the check consistent with what the environment actually terminates on.

        Args:
            termination: the environment's :class:`TerminationConfig`.
            **overrides: other :class:`CVMMConfig` fields.

        """
        base = cls(
            human_raise_distance=termination.human_raise_distance,
            corridor_raise_margin=termination.corridor_raise_margin,
        )
        return replace(base, **overrides)


@dataclass(frozen=True)
class CVMMResult:
    """Outcome of a CVMM check for ``K`` candidate actions (a batch adds a leading axis).

    Attributes:
        safe: ``human_safe & corridor_safe``.
        human_safe: no centre distance below the human threshold at any checked step.
        corridor_safe: the path deviation stays within the raise threshold on the first
            ``corridor_steps`` steps.
        min_human_distance: smallest predicted robot-human centre distance over the future
            steps 1..horizon (t = 0 is left out: it is the same for every candidate, so it
            cannot rank them); ``inf`` with no observed humans.
        path_deviation: largest distance from the robot to the local path polyline over the
            first ``corridor_steps`` steps (0 when ``corridor_steps`` is 0).

    """

    safe: BoolArray
    human_safe: BoolArray
    corridor_safe: BoolArray
    min_human_distance: FloatArray
    path_deviation: FloatArray


def robot_rollout(actions: ArrayLike, dt: float, steps: int) -> tuple[FloatArray, FloatArray]:
    """Robot positions when each action is held from the origin (heading +x).

    Because the action is constant, the pose after ``k`` steps is one exact arc of duration
    ``k * dt``, so all steps come from one vectorised call (no loop over steps).

    Args:
        actions: ``(..., 2)`` array of ``(v, w)``.
        dt: step length in seconds.
        steps: number of steps; positions at t = 0 .. steps are returned.

    Returns:
        ``(x, y)``, each ``(..., steps + 1)``.

    """
    a = np.asarray(actions, dtype=np.float64)
    t = np.arange(steps + 1, dtype=np.float64) * dt
    v = a[..., 0:1] * t
    w = a[..., 1:2] * t
    # dt=1 with v*t and w*t gives the arc of duration t: unicycle_arc only uses the products.
    x, y, _ = unicycle_arc(0.0, 0.0, 0.0, v, w, 1.0)
    return x, y


def human_rollout(
    humans: ArrayLike, lengths: ArrayLike, dt: float, steps: int
) -> tuple[FloatArray, BoolArray]:
    """Constant-velocity prediction of every observed human.

    Args:
        humans: ``(..., M, H, 2)`` left-aligned position histories, oldest first.
        lengths: ``(..., M)`` valid lengths; 0 is an empty slot, 1 a human seen once (treated
            as standing still: no velocity can be estimated).
        dt: time between observed positions and between rollout steps.
        steps: number of steps; positions at t = 0 .. steps are returned.

    Returns:
        ``(positions (..., M, steps + 1, 2), valid (..., M))``.

    """
    h = np.asarray(humans, dtype=np.float64)
    n = np.asarray(lengths, dtype=np.int64)
    last = np.clip(n - 1, 0, h.shape[-2] - 1)
    prev = np.clip(n - 2, 0, h.shape[-2] - 1)
    current = np.take_along_axis(h, last[..., None, None], axis=-2)[..., 0, :]
    before = np.take_along_axis(h, prev[..., None, None], axis=-2)[..., 0, :]
    moving = (n >= 2)[..., None]
    velocity = np.where(moving, (current - before) / dt, 0.0)
    t = np.arange(steps + 1, dtype=np.float64) * dt
    positions = current[..., None, :] + velocity[..., None, :] * t[:, None]
    return positions, n >= 1


def distance_to_polyline(points: ArrayLike, nodes: ArrayLike) -> FloatArray:
    """Distance from points to a polyline, batched.

    Args:
        points: ``(B, P, 2)`` query points.
        nodes: ``(B, N, 2)`` polyline vertices; repeated vertices (the observation clamps
            nodes at the path's ends) give zero-length segments, which degrade to points.

    Returns:
        ``(B, P)`` Euclidean distances.

    """
    p = np.asarray(points, dtype=np.float64)
    q = np.asarray(nodes, dtype=np.float64)
    if q.shape[-2] < 2:
        return np.asarray(np.linalg.norm(p - q[..., :1, :], axis=-1), dtype=np.float64)
    a = q[:, None, :-1, :]  # (B, 1, S, 2)
    ab = q[:, None, 1:, :] - a
    ap = p[:, :, None, :] - a  # (B, P, S, 2)
    length2 = np.einsum("...i,...i->...", ab, ab)
    # max() keeps zero-length segments finite; their projection parameter is then 0.
    u = np.clip(np.einsum("...i,...i->...", ap, ab) / np.maximum(length2, 1e-12), 0.0, 1.0)
    off = ap - u[..., None] * ab
    d2 = np.einsum("...i,...i->...", off, off)
    return np.asarray(np.sqrt(d2.min(axis=-1)), dtype=np.float64)


def cvmm_evaluate_batch(
    obs: dict[str, np.ndarray],
    actions: ArrayLike,
    config: CVMMConfig | None = None,
    robot_radius: float = _ROBOT_RADIUS,
    human_radius: float = _HUMAN_RADIUS,
    corridor_half_width: float = _CORRIDOR_HALF_WIDTH,
    dt: float = _DT,
) -> CVMMResult:
    """CVMM check of ``K`` candidate actions in each of ``B`` observations.

    Args:
        obs: a batched observation (leading axis ``B``); reads ``humans``, ``human_lengths``
            and ``path``.
        actions: ``(B, K, 2)`` candidates per observation, or ``(K, 2)`` shared by all.
        config: check parameters (defaults: :class:`CVMMConfig`).
        robot_radius: robot radius in metres.
        human_radius: human radius in metres.
        corridor_half_width: corridor half width in metres.
        dt: step length in seconds (also the spacing of the observed positions).

    Returns:
        A :class:`CVMMResult` with ``(B, K)`` arrays.

    """
    cfg = config if config is not None else CVMMConfig()
    humans = np.asarray(obs["humans"])
    batch = humans.shape[0]
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim == 2:
        a = np.broadcast_to(a, (batch, *a.shape))
    steps = cfg.horizon_steps

    rx, ry = robot_rollout(a, dt, steps)  # (B, K, T+1)
    hpos, valid = human_rollout(humans, obs["human_lengths"], dt, steps)  # (B, M, T+1, 2)
    dx = rx[:, :, None, :] - hpos[:, None, :, :, 0]
    dy = ry[:, :, None, :] - hpos[:, None, :, :, 1]
    d2 = np.where(valid[:, None, :, None], dx * dx + dy * dy, np.inf)  # (B, K, M, T+1)
    closest2 = d2.min(axis=2) if d2.shape[2] else np.full(rx.shape, np.inf)  # (B, K, T+1)
    threshold = raise_centre_distance(robot_radius, human_radius, cfg.human_raise_distance)
    first = 0 if cfg.include_current else 1
    human_safe = np.all(closest2[..., first:] >= threshold * threshold, axis=-1)
    min_human_distance = np.sqrt(closest2[..., 1:].min(axis=-1))

    k = a.shape[1]
    if cfg.corridor_steps > 0:
        c = cfg.corridor_steps
        pts = np.stack((rx[..., 1 : c + 1], ry[..., 1 : c + 1]), axis=-1).reshape(batch, k * c, 2)
        path_xy = np.asarray(obs["path"])[..., :2]
        dev = distance_to_polyline(pts, path_xy).reshape(batch, k, c).max(axis=-1)
    else:
        dev = np.zeros((batch, k), dtype=np.float64)
    corridor_safe = dev <= corridor_half_width - cfg.corridor_raise_margin

    return CVMMResult(
        safe=human_safe & corridor_safe,
        human_safe=human_safe,
        corridor_safe=corridor_safe,
        min_human_distance=min_human_distance,
        path_deviation=dev,
    )


def _add_batch(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {key: np.asarray(obs[key])[None] for key in ("humans", "human_lengths", "path")}


def cvmm_evaluate(
    obs: dict[str, np.ndarray],
    actions: ArrayLike,
    config: CVMMConfig | None = None,
    robot_radius: float = _ROBOT_RADIUS,
    human_radius: float = _HUMAN_RADIUS,
    corridor_half_width: float = _CORRIDOR_HALF_WIDTH,
    dt: float = _DT,
) -> CVMMResult:
    """CVMM check of ``K`` candidate actions in one observation, with diagnostics.

    Args:
        obs: one observation (``docs/interfaces.md``); reads ``humans``, ``human_lengths``
            and ``path``.
        actions: ``(K, 2)`` candidate ``(v, w)`` actions (a single ``(2,)`` action is
            treated as ``K = 1``).
        config: check parameters (defaults: :class:`CVMMConfig`).
        robot_radius: robot radius in metres.
        human_radius: human radius in metres.
        corridor_half_width: corridor half width in metres.
        dt: step length in seconds (also the spacing of the observed positions).

    Returns:
        A :class:`CVMMResult` with ``(K,)`` arrays.

    """
    a = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
    r = cvmm_evaluate_batch(
        _add_batch(obs), a[None], config, robot_radius, human_radius, corridor_half_width, dt
    )
    return CVMMResult(
        safe=r.safe[0],
        human_safe=r.human_safe[0],
        corridor_safe=r.corridor_safe[0],
        min_human_distance=r.min_human_distance[0],
        path_deviation=r.path_deviation[0],
    )


def cvmm_check(
    obs: dict[str, np.ndarray],
    actions: ArrayLike,
    config: CVMMConfig | None = None,
    robot_radius: float = _ROBOT_RADIUS,
    human_radius: float = _HUMAN_RADIUS,
    corridor_half_width: float = _CORRIDOR_HALF_WIDTH,
    dt: float = _DT,
) -> BoolArray:
    """Safe flags of ``K`` candidate actions in one observation.

    See :func:`cvmm_evaluate` for the arguments.

    Returns:
        ``(K,)`` bool array, True where the action is CVMM-safe.

    """
    return cvmm_evaluate(
        obs, actions, config, robot_radius, human_radius, corridor_half_width, dt
    ).safe


def cvmm_check_batch(
    obs: dict[str, np.ndarray],
    actions: ArrayLike,
    config: CVMMConfig | None = None,
    robot_radius: float = _ROBOT_RADIUS,
    human_radius: float = _HUMAN_RADIUS,
    corridor_half_width: float = _CORRIDOR_HALF_WIDTH,
    dt: float = _DT,
) -> BoolArray:
    """Safe flags of ``K`` candidates in each of ``B`` observations (vectorised environments).

    See :func:`cvmm_evaluate_batch` for the arguments.

    Returns:
        ``(B, K)`` bool array.

    """
    return cvmm_evaluate_batch(
        obs, actions, config, robot_radius, human_radius, corridor_half_width, dt
    ).safe
