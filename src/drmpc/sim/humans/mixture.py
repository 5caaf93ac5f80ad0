"""Training beyond ORCA: a crowd model drawn per episode from a weighted mixture.

:class:`MixtureHumans` holds one model per crowd of :class:`~drmpc.core.config.
CrowdMixtureConfig` with a positive weight: the scenario's crowd moved by ORCA or by the
social force model, people standing on the path ahead (:class:`PathStandingHumans`), and
recorded pedestrians replayed through the arena. At every :meth:`MixtureHumans.reset` (a new
run) and :meth:`MixtureHumans.new_traversal` (the continuous task's next path) it draws one
with probability proportional to its weight, from the environment's generator, and shows it
through a fixed number of slots (the largest model's; the others leave slots empty). Each
draw gives its people new ids, so no observed history continues across a switch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drmpc.core.config import CrowdConfig
from drmpc.scenario.arena import Arena
from drmpc.scenario.path import ReferencePath
from drmpc.sim.humans.base import FloatArray, HumanModel, HumanPlan
from drmpc.sim.humans.orca import OrcaHumans
from drmpc.sim.humans.pedestrians import builtin_log
from drmpc.sim.humans.replay import ReplayHumans, ReplaySpec
from drmpc.sim.humans.social_force import SocialForceHumans
from drmpc.sim.humans.spawn import as_static
from drmpc.sim.humans.static import StaticHumans

#: Standing people are placed this far (arclength, metres) from the path's start and end,
#: so that the robot starts clear of them and can reach its goal past them: the detour's
#: look-ahead of 2 m from the start, 1.5 m (its ramp) before the goal.
STANDING_START, STANDING_END = 2.0, 1.5
#: Least arclength between two standing people (metres): room to return between them.
STANDING_SPACING = 2.5
#: Ids of a draw are offset by this times the number of draws so far.
_ID_STRIDE = 1_000_000


class PathStandingHumans(HumanModel):
    """People standing on the path the robot is about to follow, placed anew every reset.

    Args:
        current_path: returns the path of the traversal being started.
        radius: human radius in metres.
        count: at most this many people stand (1 to ``count``, equally likely).
        lateral: their offsets from the centreline are uniform in ``[-lateral, lateral]``.
        static: the scenario's standing people (extra slots, always there).
    """

    def __init__(
        self,
        current_path: Callable[[], ReferencePath],
        radius: float,
        count: int,
        lateral: float,
        static: ArrayLike | None = None,
    ) -> None:
        self.radius = radius
        self._current_path = current_path
        self.count = int(count)
        self.lateral = float(lateral)
        self.static = as_static(static)
        n = self.count + self.static.shape[0]
        self._pos = np.zeros((n, 2))
        self._pos[self.count :] = self.static
        self._vel = np.zeros((n, 2))
        self._active = np.zeros(n, dtype=np.bool_)
        self._active[self.count :] = True
        self._ids = np.where(self._active, np.arange(n), -1).astype(np.int64)

    @property
    def num_slots(self) -> int:
        """``count`` standing people plus the scenario's."""
        return int(self._pos.shape[0])

    @property
    def positions(self) -> FloatArray:
        """``(num_slots, 2)`` positions."""
        return self._pos

    @property
    def velocities(self) -> FloatArray:
        """Always zero."""
        return self._vel

    @property
    def active(self) -> NDArray[np.bool_]:
        """The people placed at the last reset, and the scenario's."""
        return self._active

    @property
    def ids(self) -> NDArray[np.int64]:
        """Slot index where active, ``-1`` elsewhere."""
        return self._ids

    def reset(self, rng: np.random.Generator, robot_xy: FloatArray, robot_radius: float) -> None:
        """Place 1 to ``count`` people on the current path, ahead of the robot."""
        path = self._current_path()
        k = int(rng.integers(1, self.count + 1))
        lo, hi = STANDING_START, path.length - STANDING_END
        placed: list[float] = []
        for _ in range(100 * k):
            if len(placed) == k or hi <= lo:
                break
            s = float(rng.uniform(lo, hi))
            if all(abs(s - t) >= STANDING_SPACING for t in placed):
                placed.append(s)
        self._active[: self.count] = False
        for i, s in enumerate(sorted(placed)):
            x, y, th = path.pose_at(s)
            off = float(rng.uniform(-self.lateral, self.lateral))
            self._pos[i] = (x - off * np.sin(th), y + off * np.cos(th))
            self._active[i] = True
        self._ids[:] = np.where(self._active, np.arange(self.num_slots), -1)

    def plan(self, robot_xy: FloatArray, robot_velocity: FloatArray, dt: float) -> HumanPlan:
        """Zero velocities, with and without the robot."""
        return HumanPlan(np.zeros_like(self._pos), np.zeros_like(self._pos))

    def advance(self, velocities: FloatArray, dt: float) -> None:
        """Standing people do not move."""


class MixtureHumans(HumanModel):
    """One of several crowd models per episode (see the module docstring).

    Args:
        crowd: the crowd configuration; ``crowd.mixture`` holds the weights.
        arena: where roaming humans spawn and pick goals; the replayed log is centred on it.
        static: the scenario's standing people, in every model.
        current_path: returns the path of the traversal being started (for standing people).
        dt: the warm-start step of the roaming crowds.
    """

    def __init__(
        self,
        crowd: CrowdConfig,
        arena: Arena,
        static: ArrayLike | None,
        current_path: Callable[[], ReferencePath],
        *,
        dt: float = 0.25,
    ) -> None:
        mix = crowd.mixture
        self.radius = crowd.radius
        static_xy = as_static(static)
        names, weights, models = [], [], []
        for name, weight in mix.weights.items():
            if weight <= 0:
                continue
            names.append(name)
            weights.append(weight)
            models.append(self._build(name, crowd, arena, static_xy, current_path, dt))
        #: The crowds that can be drawn, in the order of the weights.
        self.names: tuple[str, ...] = tuple(names)
        self._cumulative = np.cumsum(np.asarray(weights) / np.sum(weights))
        self._models: list[HumanModel] = models
        n = max(m.num_slots for m in models)
        self._pos = np.zeros((n, 2))
        self._vel = np.zeros((n, 2))
        self._active = np.zeros(n, dtype=np.bool_)
        self._ids = np.full(n, -1, dtype=np.int64)
        self._current = 0
        self._draws = 0

    @staticmethod
    def _build(
        name: str,
        crowd: CrowdConfig,
        arena: Arena,
        static: FloatArray,
        current_path: Callable[[], ReferencePath],
        dt: float,
    ) -> HumanModel:
        mix = crowd.mixture
        if name == "standing":
            return PathStandingHumans(
                current_path, crowd.radius, mix.standing_count, mix.standing_lateral, static
            )
        if name == "replay":
            log = builtin_log(mix.replay_log)
            median = np.median(np.asarray(log.xy, dtype=np.float64), axis=0)
            if arena.kind == "circle":
                centre = np.asarray(arena.center, dtype=np.float64)
            else:
                b = arena.bounds
                centre = np.array([0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])])
            x, y = (centre - median).tolist()
            spec = ReplaySpec(source=mix.replay_log, offset=(x, y, 0.0))
            return ReplayHumans(
                spec, crowd.radius, static, min_spacing_robot=crowd.min_spacing_robot
            )
        if crowd.count == 0:
            return StaticHumans(static, crowd.radius)
        model = dataclasses.replace(crowd, model=name)
        if name == "orca":
            return OrcaHumans(model, arena, static, warm_start_dt=dt)
        return SocialForceHumans(model, arena, static, warm_start_dt=dt)

    @property
    def current(self) -> str:
        """The crowd drawn last."""
        return self.names[self._current]

    @property
    def num_slots(self) -> int:
        """The largest model's slots."""
        return int(self._pos.shape[0])

    @property
    def positions(self) -> FloatArray:
        """``(num_slots, 2)`` positions of the drawn crowd (empty slots stale)."""
        return self._pos

    @property
    def velocities(self) -> FloatArray:
        """Velocities of the drawn crowd's last step (0 in empty slots)."""
        return self._vel

    @property
    def active(self) -> NDArray[np.bool_]:
        """The drawn crowd's active slots."""
        return self._active

    @property
    def ids(self) -> NDArray[np.int64]:
        """The drawn crowd's ids, offset per draw; ``-1`` in empty slots."""
        return self._ids

    def _sync(self) -> None:
        m = self._models[self._current]
        k = m.num_slots
        self._pos[:k] = m.positions
        self._vel[:k] = m.velocities
        self._vel[k:] = 0.0
        self._active[:k] = m.active
        self._active[k:] = False
        ids = np.asarray(m.ids, dtype=np.int64)
        self._ids[:k] = np.where(ids >= 0, ids + self._draws * _ID_STRIDE, -1)
        self._ids[k:] = -1

    def draw(self, rng: np.random.Generator) -> str:
        """Draw the next crowd from the weights (one uniform number from ``rng``)."""
        u = float(rng.random())
        self._current = min(
            int(np.searchsorted(self._cumulative, u, side="right")), len(self.names) - 1
        )
        self._draws += 1
        return self.current

    def reset(self, rng: np.random.Generator, robot_xy: FloatArray, robot_radius: float) -> None:
        """Draw a crowd and place it for a new run."""
        self.draw(rng)
        self._models[self._current].reset(rng, robot_xy, robot_radius)
        self._sync()

    def new_traversal(
        self, rng: np.random.Generator, robot_xy: FloatArray, robot_radius: float
    ) -> bool:
        """The continuous task's next path: draw and place a crowd, as at a reset."""
        self.reset(rng, robot_xy, robot_radius)
        return True

    def plan(self, robot_xy: FloatArray, robot_velocity: FloatArray, dt: float) -> HumanPlan:
        """The drawn crowd's plan, padded to :attr:`num_slots` with zeros."""
        m = self._models[self._current]
        plan = m.plan(robot_xy, robot_velocity, dt)
        v, cf = np.zeros_like(self._pos), np.zeros_like(self._pos)
        v[: m.num_slots] = plan.velocities
        cf[: m.num_slots] = plan.counterfactual
        return HumanPlan(v, cf)

    def jitter(self, rng: np.random.Generator, std: float) -> None:
        """Jitter the drawn crowd."""
        self._models[self._current].jitter(rng, std)
        self._sync()

    def advance(self, velocities: FloatArray, dt: float) -> None:
        """Move the drawn crowd (its rows of ``velocities``)."""
        m = self._models[self._current]
        m.advance(np.asarray(velocities)[: m.num_slots], dt)
        self._sync()
