"""Experience from real ticks: the paper's rewards and terminations on a real robot.

The simulator scores each step with the seven terms of the paper's equation (1) and ends an
episode on its terminal events (Section III). A real robot has no simulator to ask, so
:class:`TransitionBuilder` computes the same quantities from what the controller saw on two
consecutive decision steps (:class:`Tick`, recorded by
:attr:`drmpc.runtime.controller.Controller.last_tick`) and returns the experience tuple
(s, a, r, s', terminated) as an :class:`Experience`.

How each reward term is obtained (the simulator's counterpart in
:meth:`drmpc.env.crowd_env.PathCrowdEnv._assess`; both assemble the step with
:func:`drmpc.sim.rewards.assess_step`, and the formulas are the shared
:func:`drmpc.sim.rewards.compute_rewards`)

* path advancement, deviation: the controller's localisation on the taught path (the
  simulator's own :meth:`~drmpc.scenario.path.ReferencePath.localise` with the previous
  arclength as hint) at both ticks: the same numbers as the simulator's.
* goal (end deviation), corridor raise, actuation termination: the same conditions and
  thresholds (:class:`~drmpc.core.config.TerminationConfig`) on the localised pose and the
  robot's history of executed (v, w): the same as the simulator's.
* human raise: the nearest tracked person's centre distance at s' against the raise
  distance; the same as the simulator's for the people the tracker reports (a missed
  detection cannot raise).
* disturbance: **an approximation.** The simulator compares each human's velocity with the
  velocity its model would have chosen without the robot; nobody can observe that on a real
  robot. Here the counterfactual is the constant-velocity prediction from the previous tick
  (the person would have kept walking as they did), i.e. the paper's literal wording
  ("computed relative to the human's velocity and heading at the previous time step"). A
  person walking at constant velocity contributes zero; anyone who changes speed or heading,
  for the robot or for any other reason (turning at a corridor's end, meeting a friend),
  is charged. ``ExperienceConfig.disturbance = "off"`` drops the term instead.

Terminal events and soft resets
    A transition is terminal on a safety-human raise, a safety-corridor raise, minimal
    actuation, end deviation or success (the simulator's priority names the outcome). After
    one, no transition is produced until a tick's state is non-terminal again (no raise, not
    in the goal region, not past the path's end): the operator or a recovery script brings
    the robot there, the paper's soft reset, and its ticks are not experience.
    :attr:`TransitionBuilder.recovering` says when that is under way.

Timing (the paper: "outliers caused by processing delays from resource allocation variance
were filtered")
    A transition spans one decision period. When the time between two decision steps lies
    outside ``[min_gap_factor, max_gap_factor] * period``, or the controller restarted its
    histories, the chain breaks: no transition, and the later tick starts a new chain.

This module is numpy only (no torch, no simulator): it can rebuild experience offline from
recorded ticks as well as run on the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from drmpc.core.config import RewardConfig, RobotConfig, TerminationConfig
from drmpc.core.geometry import raise_centre_distance
from drmpc.obs.builder import Observation
from drmpc.scenario.path import Localisation, ReferencePath
from drmpc.sim.rewards import (
    OUTCOME_PRIORITY,
    StepFacts,
    assess_step,
    compute_rewards,
    first_outcome,
    goal_flags,
    human_changes,
    safety_raises,
)

FloatArray = NDArray[np.float64]

__all__ = [
    "DISTURBANCE_MODELS",
    "OUTCOME_PRIORITY",
    "Experience",
    "ExperienceConfig",
    "Tick",
    "TransitionBuilder",
]

DISTURBANCE_MODELS = ("constant_velocity", "off")
"""Values of :attr:`ExperienceConfig.disturbance`."""


@dataclass(frozen=True)
class ExperienceConfig:
    """How real ticks become transitions.

    Attributes:
        reward: reward scales (paper, as in the simulator); use the learner's
            ``env.reward`` so that real and simulated experience share one objective.
        disturbance: ``"constant_velocity"`` (ours: each person's counterfactual motion is
            the constant-velocity prediction from the previous tick, the paper's wording;
            see the module docstring) or ``"off"`` (no disturbance term).
        min_gap_factor: a transition shorter than this many periods breaks the chain (ours:
            0.5, the controller's own early-tick limit, so by default only a controller
            configured otherwise triggers it).
        max_gap_factor: a transition longer than this many periods breaks the chain (ours:
            1.5; one missed tick would make a step of two periods, twice the progress and
            an outlier reward. The paper filtered such outliers without saying how).
        store_path_tracking: also produce transitions from states without people, where the
            controller tracked the path with a_MPC instead of the policy
            (``path_tracking_no_people``; ours: True, valid off-policy data for the critics).
    """

    reward: RewardConfig = field(default_factory=RewardConfig)
    disturbance: str = "constant_velocity"
    min_gap_factor: float = 0.5
    max_gap_factor: float = 1.5
    store_path_tracking: bool = True

    def __post_init__(self) -> None:
        if self.disturbance not in DISTURBANCE_MODELS:
            raise ValueError(
                f"ExperienceConfig.disturbance must be one of {', '.join(DISTURBANCE_MODELS)}, "
                f"got {self.disturbance!r}"
            )
        if not (0.0 <= self.min_gap_factor < 1.0 < self.max_gap_factor < math.inf):
            raise ValueError(
                "ExperienceConfig needs 0 <= min_gap_factor < 1 < max_gap_factor < inf, got "
                f"{self.min_gap_factor!r} and {self.max_gap_factor!r}"
            )


@dataclass(frozen=True)
class Tick:
    """One decision step of the controller, as the rewards need it.

    Attributes:
        t: the step's time in seconds.
        pose: ``(x, y, theta)`` the state was built at.
        velocity: the executed ``(v, w)`` over the last period as it entered the history
            (clipped), ``None`` when the histories restarted this step.
        localisation: the pose localised on ``path``.
        observation: the state the controller built (s of the next transition).
        people: ``(n, 3)`` rows of ``(id, x, y)`` the step used (stale people excluded).
        people_stamp: time the people were observed.
        people_velocities: ``(n, 2)`` world-frame velocities per row of ``people`` from the
            tracker, or ``None`` to take finite differences between ticks.
        past_velocities: ``(history - 1, 2)`` the robot's executed ``(v, w)`` in the state's
            history, oldest first.
        restarted: the controller restarted its histories this step.
        action: the ``(v, w)`` commanded in this state.
        mode: the command's mode (:data:`drmpc.runtime.controller.MODES`).
        cell: the DR-MPC cell that produced the action, -1 if none.
        learner_action: what the learner stores instead of the executed ``(v, w)`` (residual
            DRL's correction); ``None``: the executed action.
        ood: the state was out of distribution (``None``: no detector ran).
        overridden: the CVMM filter replaced the action (``None``: no filter ran).
        path: the taught path.
        corridor_width: full corridor width in metres.
    """

    t: float
    pose: FloatArray
    velocity: FloatArray | None
    localisation: Localisation
    observation: Observation
    people: FloatArray
    people_stamp: float
    past_velocities: FloatArray
    restarted: bool
    action: tuple[float, float]
    mode: str
    path: ReferencePath
    corridor_width: float
    people_velocities: FloatArray | None = None
    cell: int = -1
    learner_action: tuple[float, float] | None = None
    ood: bool | None = None
    overridden: bool | None = None


@dataclass
class Experience:
    """One experience tuple built from two ticks (the fields of a streamed ``Transition``).

    Attributes:
        obs: the state s.
        action: what the learner stores (the executed action, or the learner's own).
        reward: the summed reward.
        next_obs: the state s'.
        terminated: s' is terminal (no bootstrap).
        executed_action: the ``(v, w)`` the robot executed (measured), float64.
        cell: the DR-MPC cell of the action, -1 if none.
        outcome: the terminal outcome (:data:`OUTCOME_PRIORITY`), ``None`` while running.
        info: ``reward/<term>`` for every term, and ``ood/in_distribution`` /
            ``ood/overridden`` where a detector ran (the learner's log keys).
        t: time of s'.
        duration_s: time between s and s'.
    """

    obs: Observation
    action: FloatArray
    reward: float
    next_obs: Observation
    terminated: bool
    executed_action: FloatArray
    cell: int
    outcome: str | None
    info: dict[str, float]
    t: float
    duration_s: float

    @property
    def reward_terms(self) -> dict[str, float]:
        """The reward's named terms (without the ``reward/`` prefix)."""
        return {k[7:]: v for k, v in self.info.items() if k.startswith("reward/")}

    def to_transition(self) -> Any:
        """The :class:`~drmpc.runtime.streaming.Transition` to send (imports torch and zmq)."""
        from drmpc.runtime.wire import Transition

        return Transition(
            obs=self.obs,
            action=self.action,
            reward=self.reward,
            next_obs=self.next_obs,
            terminated=self.terminated,
            executed_action=self.executed_action,
            cell=self.cell,
            outcome=self.outcome,
            info=dict(self.info),
        )


class _ControllerLike(Protocol):
    @property
    def robot(self) -> RobotConfig: ...
    @property
    def termination(self) -> TerminationConfig: ...
    @property
    def human_radius(self) -> float: ...
    @property
    def observation_config(self) -> Any: ...
    @property
    def period(self) -> float: ...


@dataclass
class _People:
    """What the previous tick knew about each person: position, stamp, velocity."""

    positions: dict[int, FloatArray]
    stamp: float
    velocities: dict[int, FloatArray]


class TransitionBuilder:
    """Turns consecutive controller ticks into transitions with the paper's rewards.

    Args:
        robot: the robot (radius, for the human distances).
        termination: terminal thresholds (the policy's training values).
        human_radius: person radius in metres.
        history: H, positions per history (the actuation check sums the last H - 1 speeds).
        period: the decision period in seconds.
        config: rewards, the disturbance model and the gap limits.
    """

    def __init__(
        self,
        robot: RobotConfig,
        termination: TerminationConfig,
        human_radius: float,
        history: int,
        period: float,
        config: ExperienceConfig | None = None,
    ):
        self.config = config or ExperienceConfig()
        self.robot = robot
        self.termination = termination
        self.history = history
        self.period = period
        self._collide_centre = raise_centre_distance(robot.radius, human_radius, 0.0)
        self._raise_centre = raise_centre_distance(
            robot.radius, human_radius, termination.human_raise_distance
        )
        self.counts: dict[str, int] = {
            "transitions": 0,
            "terminal": 0,
            "restarts": 0,
            "gap_breaks": 0,
            "recovery_ticks": 0,
        }
        """Ticks and transitions by what happened to them (for logs)."""
        self.reset()

    @classmethod
    def for_controller(
        cls, controller: _ControllerLike, config: ExperienceConfig | None = None
    ) -> TransitionBuilder:
        """A builder with a :class:`~drmpc.runtime.controller.Controller`'s robot and thresholds."""
        return cls(
            controller.robot,
            controller.termination,
            controller.human_radius,
            controller.observation_config.history,
            controller.period,
            config,
        )

    @property
    def recovering(self) -> bool:
        """A terminal event happened and no non-terminal tick has come since (soft reset)."""
        return self._recovering

    def reset(self) -> None:
        """Forget the chain and the people (the next tick starts afresh)."""
        self._prev: Tick | None = None
        self._recovering = False
        self._steps = 0
        self._people: _People | None = None

    def break_chain(self) -> None:
        """End the chain: the next tick starts a new one (e.g. after a pause in driving)."""
        self._prev = None

    def add(self, tick: Tick) -> Experience | None:
        """Feed the next decision step; returns the transition it completes, if any.

        Args:
            tick: the decision step (ticks must come in time order, each once).

        Returns:
            The transition from the previous tick to this one, or ``None`` at a chain start,
            a chain break or while recovering from a terminal event.
        """
        prev = self._prev
        velocities, counterfactual = self._people_motion(tick)
        if tick.restarted:
            # The restarted history holds no executed speeds yet (the simulator's reset).
            self._steps = 0
            self.counts["restarts"] += 1 if prev is not None else 0
            prev = None
        else:
            self._steps += 1
        if self._recovering:
            self.counts["recovery_ticks"] += 1
            if not self._is_terminal_state(tick):
                self._recovering = False
                # The soft reset: a fresh episode starts here (the simulator zeroes the
                # executed speeds, so the actuation check waits for H - 1 new ones).
                self._steps = 0
                self._prev = tick
            return None
        if prev is None:
            self._prev = tick
            return None
        duration = tick.t - prev.t
        c = self.config
        if not (c.min_gap_factor * self.period <= duration <= c.max_gap_factor * self.period):
            self.counts["gap_breaks"] += 1
            self._prev = tick
            return None
        facts, outcome = self._assess(prev, tick, velocities, counterfactual)
        terms = compute_rewards(facts, c.reward)
        terminated = outcome is not None
        if terminated:
            self.counts["terminal"] += 1
            self._recovering = True
            self._prev = None
        else:
            self._prev = tick
        if prev.mode == "path_tracking_no_people" and not c.store_path_tracking:
            return None
        assert tick.velocity is not None  # not restarted
        executed = np.asarray(tick.velocity, dtype=np.float64).copy()
        info = {f"reward/{k}": float(v) for k, v in terms.items()}
        if prev.ood is not None:
            info["ood/in_distribution"] = float(not prev.ood)
            info["ood/overridden"] = float(bool(prev.overridden))
        stored = (
            executed
            if prev.learner_action is None
            else np.asarray(prev.learner_action, dtype=np.float64)
        )
        self.counts["transitions"] += 1
        return Experience(
            obs=prev.observation,
            action=stored,
            reward=float(sum(terms.values())),
            next_obs=tick.observation,
            terminated=terminated,
            executed_action=executed,
            cell=prev.cell,
            outcome=outcome,
            info=info,
            t=tick.t,
            duration_s=duration,
        )

    # ------------------------------------------------------------------ internals
    def _centre_distances(self, tick: Tick) -> FloatArray:
        rel = tick.people[:, 1:3] - tick.pose[:2]
        return np.hypot(rel[:, 0], rel[:, 1])

    @staticmethod
    def _nearest(centre: FloatArray) -> float:
        return float(centre.min()) if centre.size else float("inf")

    def _is_terminal_state(self, tick: Tick) -> bool:
        """Whether a state is still one the simulator's recovery would leave."""
        term = self.termination
        loc = tick.localisation
        nearest = self._nearest(self._centre_distances(tick))
        human, corridor = safety_raises(
            loc, nearest, self._raise_centre, 0.5 * tick.corridor_width, term
        )
        at_goal, _, end_deviation = goal_flags(tick.pose, loc, tick.path, term)
        return human or corridor or at_goal or end_deviation

    def _assess(
        self,
        prev: Tick,
        tick: Tick,
        velocities: FloatArray,
        counterfactual: FloatArray,
    ) -> tuple[StepFacts, str | None]:
        loc = tick.localisation
        actuation = (
            self._steps >= self.history - 1
            and float(np.abs(tick.past_velocities[:, 0]).sum())
            < self.termination.actuation_threshold
        )
        centre = self._centre_distances(tick)
        known = np.all(np.isfinite(velocities), axis=1) & np.all(
            np.isfinite(counterfactual), axis=1
        )
        if self.config.disturbance == "off" or not known.any():
            dv = dth = edge = np.zeros(0)
        else:
            dv, dth = human_changes(velocities[known], counterfactual[known])
            edge = centre[known] - self._collide_centre
        facts, flags = assess_step(
            pose=tick.pose,
            loc=loc,
            path=tick.path,
            termination=self.termination,
            progress=loc.s - prev.localisation.s,
            nearest_centre=self._nearest(centre),
            raise_centre=self._raise_centre,
            corridor_half_width=0.5 * tick.corridor_width,
            actuation=actuation,
            human_speed_change=dv,
            human_heading_change=dth,
            human_edge_distance=edge,
        )
        return facts, first_outcome(flags)

    def _people_motion(self, tick: Tick) -> tuple[FloatArray, FloatArray]:
        """Each person's velocity now and the counterfactual (their previous velocity).

        Rows are those of ``tick.people``; NaN where unknown (a new id, or no usable interval
        for a finite difference), which leaves that person out of the disturbance. The
        memory of the previous tick is updated on every tick.
        """
        n = tick.people.shape[0]
        ids = tick.people[:, 0].astype(np.int64).tolist()
        now = np.full((n, 2), np.nan)
        cf = np.full((n, 2), np.nan)
        mem = self._people
        c = self.config
        interval = None if mem is None else tick.people_stamp - mem.stamp
        usable = interval is not None and (
            c.min_gap_factor * self.period <= interval <= c.max_gap_factor * self.period
        )
        for i, pid in enumerate(ids):
            if tick.people_velocities is not None:
                now[i] = tick.people_velocities[i]
            elif usable and mem is not None and pid in mem.positions:
                assert interval is not None
                now[i] = (tick.people[i, 1:3] - mem.positions[pid]) / interval
            if usable and mem is not None and pid in mem.velocities:
                cf[i] = mem.velocities[pid]
        self._people = _People(
            positions={pid: tick.people[i, 1:3].copy() for i, pid in enumerate(ids)},
            stamp=tick.people_stamp,
            velocities={
                pid: now[i].copy() for i, pid in enumerate(ids) if np.isfinite(now[i]).all()
            },
        )
        return now, cf
