"""The DR-MPC state: S = {S_PT, S_HA} (paper Section III).

S_PT is the local path: the node closest to the robot with the ``L`` nodes before and ``F``
after it, each as (x, y, cos th, sin th) in the robot frame. S_HA holds the robot's past
positions (in the current robot frame) and past executed (v, w), and each visible human's
past positions in the robot frame, of variable length capped at ``H``. Human velocities are
deliberately absent (paper, after DS-RNN): they are hard to estimate on a real robot.

The builder keeps every history itself, so the same code serves the simulator and the
real-robot runtime. The layout of the returned dict is documented in docs/interfaces.md.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.core.geometry import to_frame, wrap_angle
from drmpc.scenario.path import Localisation, ReferencePath

FloatArray = NDArray[np.float64]
Observation = dict[str, np.ndarray]

OBS_KEYS = (
    "path",
    "robot_positions",
    "robot_velocities",
    "humans",
    "human_lengths",
    "mpc_actions",
)


def observation_shapes(config: ObservationConfig) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Per-key shape (without batch) and dtype of one observation: the one statement of the layout.

    See docs/interfaces.md; :func:`observation_space`, the replay buffer and the wire format
    all derive their shapes from it.
    """
    h, m = config.history, config.max_humans
    nodes = config.nodes_behind + 1 + config.nodes_ahead
    f32, i64 = np.dtype(np.float32), np.dtype(np.int64)
    return {
        "path": ((nodes, 4), f32),
        "robot_positions": ((h - 1, 2), f32),
        "robot_velocities": ((h - 1, 2), f32),
        "humans": ((m, h, 2), f32),
        "human_lengths": ((m,), i64),
        "mpc_actions": ((config.mpc_actions, 2), f32),
    }


def observation_space(cfg: ObservationConfig, robot: RobotConfig) -> spaces.Dict:
    """The Gymnasium space of one state (shapes from :func:`observation_shapes`)."""
    h = cfg.history
    shapes = observation_shapes(cfg)
    big = np.float32(1e4)
    low_a = np.array([robot.v_min, -robot.w_max], dtype=np.float32)
    high_a = np.array([robot.v_max, robot.w_max], dtype=np.float32)
    bounds = {
        "robot_velocities": (np.minimum(low_a, 0.0), high_a),
        "mpc_actions": (low_a, high_a),
    }
    out: dict[str, spaces.Space[Any]] = {}
    for key, (shape, dtype) in shapes.items():
        if key == "human_lengths":
            out[key] = spaces.Box(0, h, shape, np.int64)
        elif key in bounds:
            lo, hi = bounds[key]
            out[key] = spaces.Box(
                np.tile(lo, (shape[0], 1)), np.tile(hi, (shape[0], 1)), shape, dtype
            )
        else:
            out[key] = spaces.Box(-big, big, shape, dtype)
    return spaces.Dict(out)


def path_state(
    path: ReferencePath, loc: Localisation, pose: FloatArray, cfg: ObservationConfig
) -> NDArray[np.float32]:
    """S_PT: ``(L+1+F, 4)`` nodes around the closest one, in the robot frame.

    Indices beyond either end of the path are clamped to the end node, so a robot near the
    goal sees the goal repeated (the path does not continue).
    """
    lo, hi = loc.node - cfg.nodes_behind, loc.node + cfg.nodes_ahead + 1
    # A slice (a view) in the common case; clamped indices only near the path's ends.
    sel: slice | np.ndarray = (
        slice(lo, hi)
        if lo >= 0 and hi <= path.num_nodes
        else np.clip(np.arange(lo, hi), 0, path.num_nodes - 1)
    )
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(th), math.sin(th)
    nodes = path.nodes[sel]
    dx = nodes[:, 0] - x
    dy = nodes[:, 1] - y
    nc, ns = path.node_cos[sel], path.node_sin[sel]
    out = np.empty((hi - lo, 4), dtype=np.float32)
    out[:, 0] = c * dx + s * dy
    out[:, 1] = c * dy - s * dx
    # cos and sin of (node heading - robot heading) by the angle-difference identities.
    out[:, 2] = nc * c + ns * s
    out[:, 3] = ns * c - nc * s
    return out


class ObservationBuilder:
    """Keeps the robot's and the humans' histories and assembles the state.

    Human histories are kept per slot of the human model; a slot whose occupant changes
    (its id changes) or that drops out of view restarts its history, so every stored
    history is a contiguous run of observations of one person.

    Args:
        cfg: observation configuration.
        robot: robot configuration (action bounds only).
        num_slots: number of human slots of the human model (or tracker).
    """

    def __init__(self, cfg: ObservationConfig, robot: RobotConfig, num_slots: int):
        self.cfg = cfg
        self.robot = robot
        self.num_slots = num_slots
        h = cfg.history
        self._robot_poses = np.zeros((h, 3))
        self._robot_actions = np.zeros((h - 1, 2))
        self._human_hist = np.zeros((num_slots, h, 2))
        self._human_count = np.zeros(num_slots, dtype=np.int64)
        self._human_ids = np.full(num_slots, -1, dtype=np.int64)
        self._delayed: deque[Observation] = deque(maxlen=cfg.observation_delay_steps + 1)

    def reset_robot(self, pose: FloatArray) -> None:
        """Restart the robot's history at ``pose`` (past positions at the pose, zero (v, w))."""
        self._robot_poses[:] = np.asarray(pose, dtype=np.float64)
        self._robot_actions[:] = 0.0
        self._delayed.clear()

    def reset_humans(self) -> None:
        """Forget every human history."""
        self._human_count[:] = 0
        self._human_ids[:] = -1
        self._delayed.clear()

    def push_robot(self, pose: FloatArray, action: FloatArray) -> None:
        """Record the robot's new pose and the (v, w) it executed to get there."""
        self._robot_poses[:-1] = self._robot_poses[1:]
        self._robot_poses[-1] = pose
        self._robot_actions[:-1] = self._robot_actions[1:]
        self._robot_actions[-1] = action

    def push_humans(
        self,
        positions: FloatArray,
        ids: NDArray[np.int64],
        visible: NDArray[np.bool_],
    ) -> None:
        """Record the humans' current positions.

        Args:
            positions: ``(num_slots, 2)`` world positions.
            ids: ``(num_slots,)`` occupant ids, ``-1`` for an empty slot.
            visible: ``(num_slots,)`` which slots are observed now.
        """
        changed = ids != self._human_ids
        self._human_ids[:] = ids
        self._human_hist[:, :-1] = self._human_hist[:, 1:]
        self._human_hist[:, -1] = positions
        count = np.where(changed, 0, self._human_count) + 1
        self._human_count[:] = np.where(
            visible & (ids >= 0), np.minimum(count, self.cfg.history), 0
        )

    def visible_mask(
        self, pose: FloatArray, positions: FloatArray, active: NDArray[np.bool_]
    ) -> NDArray[np.bool_]:
        """Which humans the robot's sensor sees (range and field of view)."""
        rel = positions - pose[:2]
        dist = np.hypot(rel[:, 0], rel[:, 1])
        vis = active & (dist <= self.cfg.sensor_range)
        if self.cfg.fov < 2.0 * np.pi - 1e-9:
            bearing = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - pose[2])
            vis &= np.abs(bearing) <= 0.5 * self.cfg.fov
        return vis

    @property
    def past_actions(self) -> FloatArray:
        """The robot's last ``H - 1`` executed (v, w), oldest first."""
        return self._robot_actions

    def build(
        self,
        path: ReferencePath,
        loc: Localisation,
        mpc_actions: FloatArray,
    ) -> Observation:
        """Assemble the state from the histories (call after the pushes of this step).

        Args:
            path: the path being tracked.
            loc: the robot's localisation on it.
            mpc_actions: ``(>= A, 2)`` MPC plan from this state; the first ``A`` are kept.

        Returns:
            The observation dict, delayed by ``observation_delay_steps`` when configured.
        """
        cfg = self.cfg
        pose = self._robot_poses[-1]
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        h, m = cfg.history, cfg.max_humans
        humans = np.zeros((m, h, 2), dtype=np.float32)
        lengths = np.zeros(m, dtype=np.int64)
        slots = np.flatnonzero(self._human_count > 0)
        if slots.size:
            current = self._human_hist[slots, -1]
            d2 = np.sum((current - pose[:2]) ** 2, axis=1)
            slots = slots[np.argsort(d2, kind="stable")][:m]
            local = to_frame(self._human_hist[slots], x, y, th)
            n = self._human_count[slots]
            # Left-align each history (oldest first) without a Python loop over humans.
            t = np.arange(h)
            src = np.minimum((h - n)[:, None] + t, h - 1)
            valid = t[None, :] < n[:, None]
            k = slots.size
            humans[:k] = np.where(valid[..., None], local[np.arange(k)[:, None], src], 0.0)
            lengths[:k] = n
        obs: Observation = {
            "path": path_state(path, loc, pose, cfg),
            "robot_positions": to_frame(self._robot_poses[:-1, :2], x, y, th).astype(np.float32),
            "robot_velocities": self._robot_actions.astype(np.float32),
            "humans": humans,
            "human_lengths": lengths,
            "mpc_actions": np.asarray(mpc_actions[: cfg.mpc_actions], dtype=np.float32),
        }
        if cfg.observation_delay_steps == 0:
            return obs
        self._delayed.append(obs)
        return self._delayed[0]
