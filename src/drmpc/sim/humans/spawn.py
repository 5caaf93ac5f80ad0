"""Spawn points, goals and the shared state of goal-seeking (roaming) crowds.

ORCA and social-force humans differ only in how they choose velocities; where they appear,
which goals they walk to and how positions are integrated is shared here so that the two
models are directly comparable (same seed, same spawn).

Slot layout of a roaming crowd: slots ``[0, count)`` are the roaming humans, slots
``[count, count + k)`` the ``k`` static humans, which never move.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drmpc.core.config import CrowdConfig
from drmpc.scenario.arena import Arena
from drmpc.sim.humans.base import FloatArray, HumanModel, HumanPlan

#: Rejection-sampling budget per human at spawn before giving up with an error.
MAX_SPAWN_TRIES = 1000
#: Rejection-sampling budget for a new goal mid-run (then the last draw is kept: a run must
#: not crash because a goal landed next to a standing person).
MAX_GOAL_TRIES = 100
#: Shortest trip for a new goal in a box arena, so that a goal is never reached on arrival.
MIN_BOX_TRIP = 1.0


class SpawnError(ValueError):
    """The arena is too crowded to place every human with the required spacing."""


def as_static(static: ArrayLike | None) -> FloatArray:
    """Validate static human positions into a ``(k, 2)`` float array (``k`` may be 0)."""
    if static is None:
        return np.zeros((0, 2), dtype=np.float64)
    arr = np.asarray(static, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"static humans must be a (k, 2) array of positions, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("static human positions must be finite")
    return arr.copy()


def _readonly(arr: np.ndarray) -> np.ndarray:
    view = arr.view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True)
class SpawnRules:
    """Where roaming humans start and which goals they pick.

    Attributes:
        arena: the arena (``circle``: spawn on a circle, goal at the antipode; ``box``:
            uniform in bounds).
        spawn_radius: circle radius about ``arena.center`` for ``circle`` arenas.
        noise: half-width of the uniform noise added to circle spawn points and goals.
        min_spacing_robot: minimum centre distance between a spawn point and the robot.
        min_spacing_humans: minimum centre distance between spawn points (static humans
            included) and between initial goals.
        goal_clearance: goals closer than this to a static human are redrawn, since nobody
            can reach a goal that a standing person occupies.

    """

    arena: Arena
    spawn_radius: float
    noise: float
    min_spacing_robot: float
    min_spacing_humans: float
    goal_clearance: float

    def __post_init__(self) -> None:
        if self.arena.kind not in ("circle", "box"):
            raise ValueError(f"unknown arena kind {self.arena.kind!r}; expected 'circle' or 'box'")
        if self.arena.kind == "box":
            xmin, ymin, xmax, ymax = self.arena.bounds
            if not (xmax > xmin and ymax > ymin):
                raise ValueError(
                    f"arena bounds must have xmax > xmin and ymax > ymin: {self.arena.bounds}"
                )

    @classmethod
    def from_crowd(cls, crowd: CrowdConfig, arena: Arena) -> SpawnRules:
        """Rules from the crowd configuration (circle radius is ``crowd.spawn_radius``)."""
        return cls(
            arena=arena,
            spawn_radius=crowd.spawn_radius,
            noise=crowd.spawn_noise,
            min_spacing_robot=crowd.min_spacing_robot,
            min_spacing_humans=crowd.min_spacing_humans,
            goal_clearance=2.0 * crowd.radius + crowd.goal_tolerance,
        )

    def _noise(self, rng: np.random.Generator) -> FloatArray:
        return rng.uniform(-self.noise, self.noise, size=2)

    def _uniform_in_box(self, rng: np.random.Generator) -> FloatArray:
        xmin, ymin, xmax, ymax = self.arena.bounds
        return np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])

    def draw_start_goal(self, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """One unconstrained (start, goal) pair."""
        if self.arena.kind == "circle":
            center = np.asarray(self.arena.center, dtype=np.float64)
            angle = rng.uniform(0.0, 2.0 * math.pi)
            unit = np.array([math.cos(angle), math.sin(angle)])
            start = center + self.spawn_radius * unit + self._noise(rng)
            goal = center - self.spawn_radius * unit + self._noise(rng)
            return start, goal
        return self._uniform_in_box(rng), self._uniform_in_box(rng)

    def draw_next_goal(self, rng: np.random.Generator, position: FloatArray) -> FloatArray:
        """One unconstrained new goal for a human at ``position`` that reached its goal."""
        if self.arena.kind == "circle":
            center = np.asarray(self.arena.center, dtype=np.float64)
            here = math.atan2(position[1] - center[1], position[0] - center[0])
            # The far half of the circle: every trip crosses the middle, where the robot's
            # paths are, as the antipodal spawn does.
            angle = here + rng.uniform(0.5 * math.pi, 1.5 * math.pi)
            unit = np.array([math.cos(angle), math.sin(angle)])
            return center + self.spawn_radius * unit + self._noise(rng)
        xmin, ymin, xmax, ymax = self.arena.bounds
        min_trip = min(MIN_BOX_TRIP, 0.5 * math.hypot(xmax - xmin, ymax - ymin))
        goal = self._uniform_in_box(rng)
        for _ in range(MAX_GOAL_TRIES):
            if math.hypot(goal[0] - position[0], goal[1] - position[1]) >= min_trip:
                break
            goal = self._uniform_in_box(rng)
        return goal

    def spawn(
        self,
        rng: np.random.Generator,
        count: int,
        robot_xy: FloatArray,
        static: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Draw starts and goals for ``count`` humans by rejection sampling.

        Returns:
            ``(starts, goals)``, each ``(count, 2)``.

        Raises:
            SpawnError: a human could not be placed within :data:`MAX_SPAWN_TRIES` draws.

        """
        starts = np.zeros((count, 2))
        goals = np.zeros((count, 2))
        robot = np.asarray(robot_xy, dtype=np.float64)
        occupied = [p for p in static]
        for i in range(count):
            for _ in range(MAX_SPAWN_TRIES):
                start, goal = self.draw_start_goal(rng)
                if self._start_ok(start, robot, occupied) and self._goal_ok(
                    goal, goals[:i], static, self.min_spacing_humans
                ):
                    break
            else:
                raise SpawnError(
                    f"could not place human {i + 1} of {count} in the {self.arena.kind} arena "
                    f"after {MAX_SPAWN_TRIES} tries (min spacing {self.min_spacing_humans} m "
                    f"between humans, {self.min_spacing_robot} m to the robot); use fewer "
                    "humans or a larger arena"
                )
            starts[i], goals[i] = start, goal
            occupied.append(start)
        return starts, goals

    def _start_ok(self, start: FloatArray, robot: FloatArray, occupied: list[FloatArray]) -> bool:
        if math.hypot(start[0] - robot[0], start[1] - robot[1]) < self.min_spacing_robot:
            return False
        return all(
            math.hypot(start[0] - p[0], start[1] - p[1]) >= self.min_spacing_humans
            for p in occupied
        )

    def _goal_ok(
        self, goal: FloatArray, other_goals: FloatArray, static: FloatArray, spacing: float
    ) -> bool:
        if static.shape[0] and np.min(np.hypot(*(static - goal).T)) < self.goal_clearance:
            return False
        return not (other_goals.shape[0] and np.min(np.hypot(*(other_goals - goal).T)) < spacing)

    def next_goal(
        self, rng: np.random.Generator, position: FloatArray, static: FloatArray
    ) -> FloatArray:
        """Draw a new goal, redrawn (bounded) while it lands next to a static human."""
        goal = self.draw_next_goal(rng, position)
        for _ in range(MAX_GOAL_TRIES):
            if self._goal_ok(goal, np.zeros((0, 2)), static, 0.0):
                break
            goal = self.draw_next_goal(rng, position)
        return goal


def preferred_velocities(
    positions: FloatArray, goals: FloatArray, pref_speed: float, dt: float
) -> FloatArray:
    """``pref_speed`` toward the goal, slowed so as not to overshoot it within ``dt``."""
    delta = goals - positions
    dist = np.hypot(delta[:, 0], delta[:, 1])
    # At the goal itself delta is 0, so the floor on the divisor only avoids 0/0.
    delta *= (np.minimum(pref_speed, dist / dt) / np.maximum(dist, 1e-12))[:, None]
    return delta


class RoamingHumans(HumanModel):
    """Goal-seeking humans plus static ones; subclasses choose the velocities.

    The numpy arrays here are the source of truth for positions and velocities; velocity
    models (ORCA simulators, social force) read them at every :meth:`plan`.

    Args:
        crowd: crowd configuration (count, radius, speeds, spawn spacing, warm start).
        arena: where humans spawn and pick goals.
        static: ``(k, 2)`` positions of standing humans (extra slots, never move).
        warm_start_dt: step length of the warm-start steps run inside :meth:`reset`
            (ref: the 0.25 s control period).

    """

    def __init__(
        self,
        crowd: CrowdConfig,
        arena: Arena,
        static: ArrayLike | None = None,
        *,
        warm_start_dt: float = 0.25,
    ) -> None:
        if crowd.count < 0:
            raise ValueError(f"crowd count must be >= 0, got {crowd.count}")
        if warm_start_dt <= 0:
            raise ValueError(f"warm_start_dt must be positive, got {warm_start_dt}")
        self.crowd = crowd
        self.arena = arena
        self.radius = crowd.radius
        self.rules = SpawnRules.from_crowd(crowd, arena)
        self.warm_start_dt = warm_start_dt
        self.count = crowd.count
        self.static = as_static(static)
        n = self.count + self.static.shape[0]
        self._pos = np.zeros((n, 2))
        self._pos[self.count :] = self.static
        self._vel = np.zeros((n, 2))
        self._goals = np.zeros((self.count, 2))
        self._active = np.ones(n, dtype=np.bool_)
        self._ids = np.arange(n, dtype=np.int64)
        self._rng: np.random.Generator | None = None
        self.robot_radius = 0.0
        self._pos_ro = _readonly(self._pos)
        self._vel_ro = _readonly(self._vel)
        self._active_ro = _readonly(self._active)
        self._ids_ro = _readonly(self._ids)
        self._goals_ro = _readonly(self._goals)

    @property
    def num_slots(self) -> int:
        """Roaming plus static humans."""
        return int(self._pos.shape[0])

    @property
    def positions(self) -> FloatArray:
        """``(num_slots, 2)`` positions (a read-only view that follows the model)."""
        return self._pos_ro

    @property
    def velocities(self) -> FloatArray:
        """``(num_slots, 2)`` velocities of the last step (read-only view; static rows 0)."""
        return self._vel_ro

    @property
    def active(self) -> NDArray[np.bool_]:
        """Every slot always holds a human."""
        return self._active_ro

    @property
    def ids(self) -> NDArray[np.int64]:
        """Slot index: the same person stays in a slot for the model's lifetime."""
        return self._ids_ro

    @property
    def goals(self) -> FloatArray:
        """``(count, 2)`` current goals of the roaming humans (read-only view)."""
        return self._goals_ro

    def reset(self, rng: np.random.Generator, robot_xy: FloatArray, robot_radius: float) -> None:
        """Spawn the crowd, then warm-start it with the robot standing at ``robot_xy``.

        After a warm start ``velocities`` hold the last warm-start step's velocities (zero
        when ``warm_start_steps`` is 0), since the humans are already walking.

        Raises:
            SpawnError: the humans cannot be placed with the configured spacing.

        """
        self._rng = rng
        self.robot_radius = float(robot_radius)
        robot = np.asarray(robot_xy, dtype=np.float64)
        starts, goals = self.rules.spawn(rng, self.count, robot, self.static)
        self._pos[: self.count] = starts
        self._goals[:] = goals
        self._vel[:] = 0.0
        self._on_reset()
        still = np.zeros(2)
        for _ in range(self.crowd.warm_start_steps):
            plan = self.plan(robot, still, self.warm_start_dt)
            self.advance(plan.velocities, self.warm_start_dt)

    def _preferred(self, dt: float) -> FloatArray:
        return preferred_velocities(self._pos[: self.count], self._goals, self.crowd.pref_speed, dt)

    def advance(self, velocities: FloatArray, dt: float) -> None:
        """Integrate ``positions += velocities * dt`` for roaming humans and re-goal.

        Rows of static humans in ``velocities`` are ignored: they never move.
        """
        if self._rng is None:
            raise RuntimeError("call reset() before advance()")
        if velocities.shape != self._pos.shape:
            raise ValueError(
                f"velocities must have shape {self._pos.shape}, got {velocities.shape}"
            )
        n = self.count
        v = velocities[:n]
        self._vel[:n] = v
        self._pos[:n] += v * dt
        delta = self._goals - self._pos[:n]
        reached = np.hypot(delta[:, 0], delta[:, 1]) < self.crowd.goal_tolerance
        if reached.any():
            for i in np.flatnonzero(reached):
                self._goals[i] = self.rules.next_goal(self._rng, self._pos[i], self.static)

    def jitter(self, rng: np.random.Generator, std: float) -> None:
        """Offset the roaming humans by normal noise of ``std`` metres (static ones stay)."""
        self._pos[: self.count] += rng.normal(0.0, std, (self.count, 2))

    def _on_reset(self) -> None:
        """Run after spawning, before the warm start (e.g. to size the robot agent)."""

    @abstractmethod
    def plan(self, robot_xy: FloatArray, robot_velocity: FloatArray, dt: float) -> HumanPlan:
        """Velocities with and without the robot (see :class:`HumanModel`)."""
