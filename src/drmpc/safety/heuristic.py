"""Heuristic policy and safety filter (paper Section V, "Heuristic Safety Check and Policy").

When a state is out of distribution, the pipeline checks the proposed action with the CVMM
(:mod:`drmpc.safety.cvmm`); if it is unsafe, it is overridden by the heuristic policy: the
CVMM-safe action of a fixed backup set that is closest to the MPC action, which steers the
robot to collision-free states that still advance along the path.

The paper's ``heuristic`` baseline is the same filter applied to a_MPC itself: follow the MPC
while it is CVMM-safe, otherwise take the heuristic's choice (:func:`heuristic_action`).

Two rules (:attr:`HeuristicConfig.rule`): ``nearest`` is the paper's, as above; ``commit``
(the default) is the same wherever nothing blocks the path, and around people standing on
it steers toward a side-committed detour instead of a_MPC (:mod:`drmpc.safety.detour`).

Differences from the reference implementation (documented, not copied): the reference picks
the fastest safe action and, among those, the turn rate closest to the *proposed* action, and
picks a random backup when none is safe; here the choice follows the paper (closest to a_MPC)
and the no-safe-action fallback is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drmpc.core.config import CrowdConfig, RobotConfig, TerminationConfig
from drmpc.core.geometry import raise_centre_distance
from drmpc.safety.cvmm import CVMMConfig, CVMMResult, cvmm_evaluate
from drmpc.safety.detour import (
    RULES,
    DetourConfig,
    DetourMemory,
    DetourPlan,
    HeuristicOptions,
    plan_detour,
)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# ref: safety_module.params["action_set"], in the reference's order (w ascending, then v).
# The order is the tie-break, so equidistant right turns (w < 0) win over left turns.
REFERENCE_BACKUP_ACTIONS: tuple[tuple[float, float], ...] = (
    (0.05, -0.8),
    (0.15, -0.8),
    (0.6, -0.8),
    (0.05, -0.2),
    (0.15, -0.2),
    (0.6, -0.2),
    (0.15, 0.0),
    (0.6, 0.0),
    (0.05, 0.2),
    (0.15, 0.2),
    (0.6, 0.2),
    (0.05, 0.8),
    (0.15, 0.8),
    (0.6, 0.8),
)

# Distances in (v, w) are rounded to this many decimals before the argmin so that
# mathematically equal distances tie exactly and the set's order decides.
_TIE_DECIMALS = 9


@dataclass(frozen=True)
class HeuristicConfig:
    """The heuristic policy: backup actions, the CVMM check and the geometry it needs.

    Attributes:
        backup_actions: candidate ``(v, w)`` actions, in tie-break order (ref: v in
            {0.05, 0.15, 0.6} x w in {+-0.8, +-0.2}, plus (0.15, 0) and (0.6, 0); the paper
            says "a predefined set of alternative actions").
        cvmm: parameters of the CVMM safety check.
        robot_radius: robot radius in metres (ref: 0.3).
        human_radius: human radius in metres (ref: 0.3).
        corridor_half_width: corridor half width in metres (ref: 1.6, corridor 3.2 m).
        dt: step length in seconds (paper: 0.25).
        rule: ``commit`` or ``nearest`` (see :class:`~drmpc.safety.detour.HeuristicOptions`,
            which documents the default).
        detour: the ``commit`` rule's parameters.
        w_max: the robot's largest turn rate in rad/s, for the detour (paper: 1).

    """

    backup_actions: tuple[tuple[float, float], ...] = REFERENCE_BACKUP_ACTIONS
    cvmm: CVMMConfig = field(default_factory=CVMMConfig)
    robot_radius: float = RobotConfig().radius
    human_radius: float = CrowdConfig().radius
    corridor_half_width: float = 1.6
    dt: float = RobotConfig().dt
    rule: str = HeuristicOptions().rule
    detour: DetourConfig = field(default_factory=DetourConfig)
    w_max: float = RobotConfig().w_max

    def __post_init__(self) -> None:
        if len(self.backup_actions) == 0:
            raise ValueError("backup_actions must not be empty")
        if self.rule not in RULES:
            raise ValueError(f"heuristic.rule must be one of {', '.join(RULES)}, got {self.rule!r}")

    @classmethod
    def from_env(
        cls,
        robot: RobotConfig,
        crowd: CrowdConfig,
        termination: TerminationConfig,
        corridor_width: float,
        options: HeuristicOptions | None = None,
        **overrides: Any,
    ) -> HeuristicConfig:
        """Build the config from the environment's own configs, so the check matches it.

        Args:
            robot: robot radius, step length and turn-rate limit.
            crowd: human radius.
            termination: raise margins for the CVMM check.
            corridor_width: the scenario's full corridor width in metres.
            options: the rule and its parameters (default :class:`HeuristicOptions`).
            **overrides: other :class:`HeuristicConfig` fields (e.g. ``backup_actions``).

        """
        opts = options if options is not None else HeuristicOptions()
        kwargs: dict[str, Any] = {
            "cvmm": CVMMConfig.from_termination(termination),
            "robot_radius": robot.radius,
            "human_radius": crowd.radius,
            "corridor_half_width": 0.5 * corridor_width,
            "dt": robot.dt,
            "rule": opts.rule,
            "detour": opts.detour,
            "w_max": robot.w_max,
        }
        kwargs.update(overrides)
        return cls(**kwargs)


@dataclass(frozen=True)
class HeuristicInfo:
    """Why the heuristic chose its action.

    Attributes:
        index: index of the chosen action in ``backup_actions``.
        fallback: no backup action was CVMM-safe, so the fallback rule chose.
        safe: ``(n,)`` CVMM-safe flags of the backup actions.
        min_human_distance: ``(n,)`` smallest predicted centre distance per backup action.
        path_deviation: ``(n,)`` one-step path deviation per backup action.

    """

    index: int
    fallback: bool
    safe: BoolArray
    min_human_distance: FloatArray
    path_deviation: FloatArray


class HeuristicPolicy:
    """CVMM-checked backup actions closest to a_MPC (paper Section V), or to a detour.

    Under ``config.rule == "commit"`` the policy keeps one piece of state, the side it
    committed to for the people standing on the path (:attr:`memory`; :meth:`reset` clears
    it); under ``nearest`` it is stateless. Also satisfies the ``Policy`` protocol of
    ``drmpc.eval.policies`` as the paper's ``heuristic`` baseline (:meth:`act`).

    Args:
        config: backup set, CVMM parameters and geometry (defaults: :class:`HeuristicConfig`).

    """

    name = "heuristic"

    def __init__(self, config: HeuristicConfig | None = None) -> None:
        self.config = config if config is not None else HeuristicConfig()
        self.backup_actions: FloatArray = np.asarray(self.config.backup_actions, np.float64)
        #: ``{"overridden": bool, "detour": bool}`` of the last :meth:`act` (videos mark it).
        self.last_decision: dict[str, bool] = {}
        #: The ``commit`` rule's side for the group being passed (empty under ``nearest``).
        self.memory = DetourMemory()
        #: The ``commit`` rule's plan at the last call, ``None`` when nothing blocked.
        self.last_plan: DetourPlan | None = None

    def reset(self) -> None:
        """Forget the side committed to (the ``commit`` rule's only state)."""
        self.memory.clear()
        self.last_plan = None

    def plan(self, obs: dict[str, np.ndarray]) -> DetourPlan | None:
        """The ``commit`` rule's detour in ``obs`` (``None``: nothing blocks, or ``nearest``).

        Updates the side kept between calls (:attr:`memory`).
        """
        c = self.config
        if c.rule != "commit":
            self.last_plan = None
            return None
        threshold = raise_centre_distance(
            c.robot_radius, c.human_radius, c.cvmm.human_raise_distance
        )
        limit = c.corridor_half_width - c.cvmm.corridor_raise_margin - c.detour.corridor_margin
        self.last_plan = plan_detour(
            obs, self.memory, c.detour, threshold + c.detour.pass_margin, limit, c.w_max, c.dt
        )
        return self.last_plan

    def _evaluate(self, obs: dict[str, np.ndarray], actions: FloatArray) -> CVMMResult:
        c = self.config
        return cvmm_evaluate(
            obs, actions, c.cvmm, c.robot_radius, c.human_radius, c.corridor_half_width, c.dt
        )

    def _choose(self, result: CVMMResult, a_mpc: FloatArray) -> tuple[int, bool]:
        """Pick a backup index from its CVMM result; returns ``(index, fallback)``."""
        if result.safe.any():
            gap = np.linalg.norm(self.backup_actions - a_mpc, axis=-1)
            gap = np.where(result.safe, np.round(gap, _TIE_DECIMALS), np.inf)
            return int(np.argmin(gap)), False
        # No safe action. If some actions keep the corridor, the failure is the humans: take
        # the one that keeps the largest predicted clearance. If none keeps it, the robot is
        # at the raise line whatever it does, and only heading back to the path can restore a
        # safe state, so take the smallest deviation. argmax/argmin break ties by order.
        if result.corridor_safe.any():
            clearance = np.where(result.corridor_safe, result.min_human_distance, -np.inf)
            return int(np.argmax(clearance)), True
        return int(np.argmin(result.path_deviation)), True

    def select(
        self, obs: dict[str, np.ndarray], a_mpc: ArrayLike
    ) -> tuple[FloatArray, HeuristicInfo]:
        """Choose a backup action.

        The CVMM-safe backup closest to ``a_mpc`` (Euclidean in ``(v, w)``, ties by the
        order of ``backup_actions``). When none is safe: among the backups that pass the
        corridor check, the one with the largest minimum predicted human distance; if none
        passes it, the one with the smallest one-step path deviation (ties by order).

        Args:
            obs: one observation (``docs/interfaces.md``).
            a_mpc: ``(2,)`` the MPC action.

        Returns:
            ``(action (2,), info)``.

        """
        result = self._evaluate(obs, self.backup_actions)
        index, fallback = self._choose(result, np.asarray(a_mpc, np.float64).reshape(2))
        info = HeuristicInfo(
            index=index,
            fallback=fallback,
            safe=result.safe,
            min_human_distance=result.min_human_distance,
            path_deviation=result.path_deviation,
        )
        return self.backup_actions[index].copy(), info

    def safety_filter(
        self, obs: dict[str, np.ndarray], proposed_action: ArrayLike, a_mpc: ArrayLike
    ) -> tuple[FloatArray, bool]:
        """Keep a CVMM-safe proposed action, otherwise override it.

        The proposed action and the backups are checked in one vectorised CVMM call. Once
        the proposed action fails, a backup is always executed, the no-safe-action fallback
        of :meth:`select` included. Under the ``commit`` rule with people standing on the
        path (:meth:`plan`), the override is the detour action when it is CVMM-safe, else
        the CVMM-safe backup closest to the detour action instead of a_MPC.

        Args:
            obs: one observation.
            proposed_action: ``(2,)`` the action the policy wants to execute.
            a_mpc: ``(2,)`` the MPC action the heuristic steers toward.

        Returns:
            ``(executed_action (2,), overridden)``; the executed action is what the replay
            buffer stores (ref).

        """
        proposed = np.asarray(proposed_action, np.float64).reshape(2)
        detour = self.plan(obs)
        return self._filter(obs, proposed, a_mpc, detour)

    def _filter(
        self,
        obs: dict[str, np.ndarray],
        proposed: FloatArray,
        a_mpc: ArrayLike,
        detour: DetourPlan | None,
    ) -> tuple[FloatArray, bool]:
        extra = () if detour is None else (detour.action,)
        result = self._evaluate(obs, np.vstack((proposed, *extra, self.backup_actions)))
        if result.safe[0]:
            return proposed.copy(), False
        if detour is not None and result.safe[1]:
            return detour.action.copy(), True
        k = 1 + len(extra)
        backups = CVMMResult(
            safe=result.safe[k:],
            human_safe=result.human_safe[k:],
            corridor_safe=result.corridor_safe[k:],
            min_human_distance=result.min_human_distance[k:],
            path_deviation=result.path_deviation[k:],
        )
        target = detour.action if detour is not None else np.asarray(a_mpc, np.float64)
        index, _ = self._choose(backups, target.reshape(2))
        return self.backup_actions[index].copy(), True

    def act(self, obs: dict[str, np.ndarray], env: object = None) -> FloatArray:
        """Act as the paper's heuristic policy: a_MPC (``obs['mpc_actions'][0]``) if CVMM-safe.

        Under the ``commit`` rule with people standing on the path the detour action takes
        a_MPC's place (executed if CVMM-safe, else the safe backup closest to it).

        Args:
            obs: one observation.
            env: unused (the ``Policy`` protocol passes the environment).

        Returns:
            ``(2,)`` the action.

        """
        a_mpc = np.asarray(obs["mpc_actions"], np.float64)[0]
        detour = self.plan(obs)
        proposed = a_mpc if detour is None else detour.action
        action, overridden = self._filter(obs, proposed, a_mpc, detour)
        self.last_decision = {"overridden": overridden, "detour": detour is not None}
        return action


@lru_cache(maxsize=8)
def _policy(config: HeuristicConfig) -> HeuristicPolicy:
    return HeuristicPolicy(config)


def safety_filter(
    obs: dict[str, np.ndarray],
    proposed_action: ArrayLike,
    a_mpc: ArrayLike,
    config: HeuristicConfig | None = None,
) -> tuple[FloatArray, bool]:
    """Check a proposed action; override it if unsafe (see ``HeuristicPolicy.safety_filter``).

    Args:
        obs: one observation.
        proposed_action: ``(2,)`` the action to check.
        a_mpc: ``(2,)`` the MPC action.
        config: heuristic config (defaults: :class:`HeuristicConfig`).

    Returns:
        ``(executed_action (2,), overridden)``.

    This functional form keeps no side between calls (each call plans afresh).
    """
    policy = _policy(config if config is not None else HeuristicConfig())
    policy.reset()
    return policy.safety_filter(obs, proposed_action, a_mpc)


def heuristic_action(
    obs: dict[str, np.ndarray], config: HeuristicConfig | None = None
) -> FloatArray:
    """Return the paper's ``heuristic`` policy action: a_MPC if CVMM-safe, else a backup.

    Args:
        obs: one observation; a_MPC is ``obs['mpc_actions'][0]``.
        config: heuristic config (defaults: :class:`HeuristicConfig`).

    Returns:
        ``(2,)`` the action.

    This functional form keeps no side between calls (each call plans afresh).
    """
    policy = _policy(config if config is not None else HeuristicConfig())
    policy.reset()
    return policy.act(obs)
