"""Reward terms of the DR-MPC decision process (paper Section III, equation (1)).

    r = r_pa + r_dev + r*_goal + r*_cor-col + r*_act + r*_hum-col + r_dist

Each term is a small named function of a :class:`StepFacts` record, multiplied by its scale
in :class:`~drmpc.core.config.RewardConfig`. The environment reports every term every step
as ``info["reward/<name>"]``, so a reward ablation (Table II) is a scale set to zero.

Terminal terms fire on the *safety raises*, the conservative versions of the collisions
(paper: "safety-human and safety-corridor raises ... conservative versions of the
human-collision and corridor-collision penalties"); a collision always raises first.

Disturbance (paper, after NAX): ``-sum_i (5.6 |dv_i| + 3.5 |dtheta_i|)``. Here ``dv_i`` and
``dtheta_i`` compare human i's new velocity with the velocity it would have chosen in the
same state had the robot not been there (the human model's counterfactual plan, see
:class:`~drmpc.sim.humans.base.HumanPlan`): ``dv`` is the difference of speeds, ``dtheta``
the wrapped difference of headings, counted only when both speeds exceed
``MIN_HEADING_SPEED`` (a heading is undefined for a standing person). A human that the robot
does not influence therefore contributes exactly zero, which a difference with the previous
step would not (ORCA humans turn toward new goals on their own).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from drmpc.core.config import RewardConfig, TerminationConfig
from drmpc.core.geometry import wrap_scalar

if TYPE_CHECKING:
    from drmpc.scenario.path import Localisation, ReferencePath

FloatArray = NDArray[np.float64]

MIN_HEADING_SPEED = 0.05
"""m/s below which a human's heading change is not counted (heading undefined)."""


@dataclass(frozen=True)
class StepFacts:
    """What happened in one step, as the reward terms need it.

    Attributes:
        progress: arclength progress along the path this step, metres (signed).
        deviation: distance to the closest path point, metres (d_xy).
        heading_error: robot heading minus path heading, radians (d_theta).
        end_deviation: the episode ended at the path's end without meeting the goal
            condition (heading error too large, or passed the end).
        corridor_raise: safety-corridor raise this step.
        actuation: minimal-actuation termination this step.
        human_raise: safety-human raise this step.
        human_speed_change: ``(n,)`` |speed - counterfactual speed| per human, m/s.
        human_heading_change: ``(n,)`` |heading - counterfactual heading| per human, rad.
        human_edge_distance: ``(n,)`` robot-human edge distance per human, metres.
    """

    progress: float
    deviation: float
    heading_error: float
    end_deviation: bool
    corridor_raise: bool
    actuation: bool
    human_raise: bool
    human_speed_change: FloatArray
    human_heading_change: FloatArray
    human_edge_distance: FloatArray


def path_advancement(f: StepFacts, c: RewardConfig) -> float:
    """r_pa = 5 * delta s."""
    return c.path_advancement * f.progress


def deviation(f: StepFacts, c: RewardConfig) -> float:
    """r_dev = -(0.5 d_xy + 0.03 |d_theta|) (a penalty; the paper lists the magnitude)."""
    return -(c.deviation_xy * f.deviation + c.deviation_theta * abs(f.heading_error))


def goal(f: StepFacts, c: RewardConfig) -> float:
    """r*_goal = -5 when the path ends without meeting the heading condition."""
    return c.goal if f.end_deviation else 0.0


def corridor_collision(f: StepFacts, c: RewardConfig) -> float:
    """r*_cor-col = -10 on a safety-corridor raise."""
    return c.corridor_collision if f.corridor_raise else 0.0


def actuation(f: StepFacts, c: RewardConfig) -> float:
    """r*_act = -20 when the robot's recent speeds sum below the threshold."""
    return c.actuation if f.actuation else 0.0


def human_collision(f: StepFacts, c: RewardConfig) -> float:
    """r*_hum-col = -15 on a safety-human raise."""
    return c.human_collision if f.human_raise else 0.0


def disturbance(f: StepFacts, c: RewardConfig) -> float:
    """r_dist = -sum_i w_i (5.6 |dv_i| + 3.5 |dtheta_i|) over humans near the robot."""
    if f.human_edge_distance.size == 0:
        return 0.0
    near = f.human_edge_distance < c.disturbance_radius
    weight = near.astype(np.float64)
    if c.disturbance_proximity_weight and np.isfinite(c.disturbance_radius):
        weight *= np.clip(1.0 - f.human_edge_distance / c.disturbance_radius, 0.0, 1.0)
    per_human = (
        c.disturbance_speed * f.human_speed_change + c.disturbance_heading * f.human_heading_change
    )
    return -float(np.sum(weight * per_human))


REWARD_TERMS: dict[str, Callable[[StepFacts, RewardConfig], float]] = {
    "path_advancement": path_advancement,
    "deviation": deviation,
    "goal": goal,
    "corridor_collision": corridor_collision,
    "actuation": actuation,
    "human_collision": human_collision,
    "disturbance": disturbance,
}
"""The paper's seven terms, by the names used in ``info`` and in the metrics."""


def human_changes(
    velocities: FloatArray, counterfactual: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per-human |speed change| and |heading change| against the counterfactual plan."""
    speed = np.hypot(velocities[:, 0], velocities[:, 1])
    cf_speed = np.hypot(counterfactual[:, 0], counterfactual[:, 1])
    dv = np.abs(speed - cf_speed)
    heading = np.arctan2(velocities[:, 1], velocities[:, 0])
    cf_heading = np.arctan2(counterfactual[:, 1], counterfactual[:, 0])
    dth = np.abs((heading - cf_heading + np.pi) % (2.0 * np.pi) - np.pi)
    dth = np.where((speed > MIN_HEADING_SPEED) & (cf_speed > MIN_HEADING_SPEED), dth, 0.0)
    return dv, dth


def compute_rewards(facts: StepFacts, config: RewardConfig) -> dict[str, float]:
    """Every term of equation (1), scaled, by name."""
    return {name: fn(facts, config) for name, fn in REWARD_TERMS.items()}


OUTCOME_PRIORITY = ("safety_human", "safety_corridor", "actuation", "end_deviation", "success")
"""Terminal flags in the order that names a step's outcome: safety first, so a raise on the
goal step counts as a raise."""


def goal_flags(
    pose: FloatArray, loc: Localisation, path: ReferencePath, termination: TerminationConfig
) -> tuple[bool, bool, bool]:
    """``(at_goal, success, end_deviation)`` of a robot pose on a path.

    At the goal: within ``goal_radius`` of the end point *and* in the path's last stretch
    (so a path that passes near its own end does not end early). Success additionally needs
    the heading within ``goal_heading`` of the path's end heading; reaching the end without it,
    or running past the end, is an end deviation.
    """
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    goal_point = path.end_point
    dist_goal = math.hypot(x - float(goal_point[0]), y - float(goal_point[1]))
    at_goal = (
        dist_goal < termination.goal_radius
        and loc.s >= path.length - termination.goal_radius - 1e-9
    )
    success = at_goal and abs(wrap_scalar(th - path.end_heading)) < termination.goal_heading
    end_deviation = (at_goal and not success) or (loc.beyond_end > 0.0 and not at_goal)
    return at_goal, success, end_deviation


def safety_raises(
    loc: Localisation,
    nearest_centre: float,
    raise_centre: float,
    corridor_half_width: float,
    termination: TerminationConfig,
) -> tuple[bool, bool]:
    """``(human_raise, corridor_raise)``, the two safety raises of a step.

    A human raise: the nearest person's centre closer than ``raise_centre``. A corridor raise:
    the robot farther from the path than the corridor's half width less its margin.
    """
    human_raise = nearest_centre < raise_centre
    corridor_raise = loc.distance > corridor_half_width - termination.corridor_raise_margin
    return human_raise, corridor_raise


def assess_step(
    *,
    pose: FloatArray,
    loc: Localisation,
    path: ReferencePath,
    termination: TerminationConfig,
    progress: float,
    nearest_centre: float,
    raise_centre: float,
    corridor_half_width: float,
    actuation: bool,
    human_speed_change: FloatArray,
    human_heading_change: FloatArray,
    human_edge_distance: FloatArray,
) -> tuple[StepFacts, dict[str, bool]]:
    """The reward facts of a step and its terminal flags (the names of :data:`OUTCOME_PRIORITY`).

    One definition for the simulator and for transitions built from a real robot's ticks.

    Args:
        pose: robot pose ``(x, y, theta)`` after the step.
        loc: its localisation on ``path``.
        path: the path being followed.
        termination: goal and safety thresholds.
        progress: arclength progress of the step, metres.
        nearest_centre: centre distance to the nearest person (``inf`` for nobody).
        raise_centre: centre distance below which a safety-human raise fires.
        corridor_half_width: half the corridor's width, metres.
        actuation: whether the minimal-actuation condition holds.
        human_speed_change: ``(n,)`` per-person speed change against the counterfactual.
        human_heading_change: ``(n,)`` per-person heading change.
        human_edge_distance: ``(n,)`` robot-person edge distance.
    """
    human_raise, corridor_raise = safety_raises(
        loc, nearest_centre, raise_centre, corridor_half_width, termination
    )
    _, success, end_deviation = goal_flags(pose, loc, path, termination)
    facts = StepFacts(
        progress=progress,
        deviation=loc.distance,
        heading_error=wrap_scalar(float(pose[2]) - loc.heading),
        end_deviation=end_deviation,
        corridor_raise=corridor_raise,
        actuation=actuation,
        human_raise=human_raise,
        human_speed_change=human_speed_change,
        human_heading_change=human_heading_change,
        human_edge_distance=human_edge_distance,
    )
    flags = {
        "safety_human": human_raise,
        "safety_corridor": corridor_raise,
        "actuation": actuation,
        "end_deviation": end_deviation,
        "success": success,
    }
    return facts, flags


def first_outcome(flags: Mapping[str, object]) -> str | None:
    """The outcome a step's flags name (:data:`OUTCOME_PRIORITY`), ``None`` while running."""
    return next((name for name in OUTCOME_PRIORITY if flags[name]), None)
