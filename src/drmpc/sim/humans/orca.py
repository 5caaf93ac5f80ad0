"""ORCA humans (the paper's crowd), on the RVO2 library via PyPI ``pyrvo``.

Two RVO2 simulators are kept for the model's lifetime: one with the robot as an extra agent
(what the humans do) and one without it (the counterfactual the disturbance reward compares
against). Both are only velocity oracles: before every :meth:`OrcaHumans.plan` the human
positions, velocities and preferred velocities are written into them from the numpy state,
``do_step`` computes the new velocities, and the positions RVO2 moved internally are ignored
(overwritten on the next plan). RVO2 works in float32, so velocities carry ~1e-7 relative
rounding; the numpy positions are integrated in float64.

Static humans are RVO2 polygon obstacles (a regular polygon whose inscribed circle is the
human's ORCA radius) rather than agents: ORCA shares avoidance between two agents, so a
standing agent that never does its half would be approached too closely; obstacles are
avoided with the full responsibility on the walker.
"""

from __future__ import annotations

import math

import numpy as np
import pyrvo
from numpy.typing import ArrayLike

from drmpc.core.config import CrowdConfig
from drmpc.scenario.arena import Arena
from drmpc.sim.humans.base import FloatArray, HumanPlan
from drmpc.sim.humans.spawn import RoamingHumans

#: Sides of the polygon that stands in for a static human inside RVO2.
STATIC_POLYGON_SIDES = 12


def _static_polygon(center: FloatArray, inscribed_radius: float) -> list[tuple[float, float]]:
    """Counter-clockwise vertices (RVO2's convention) of a polygon around ``center``."""
    circumradius = inscribed_radius / math.cos(math.pi / STATIC_POLYGON_SIDES)
    angles = 2.0 * math.pi * np.arange(STATIC_POLYGON_SIDES) / STATIC_POLYGON_SIDES
    return [
        (
            float(center[0] + circumradius * math.cos(a)),
            float(center[1] + circumradius * math.sin(a)),
        )
        for a in angles
    ]


class OrcaHumans(RoamingHumans):
    """Goal-seeking ORCA humans that see the robot as an agent moving with its real velocity.

    Args:
        crowd: crowd configuration; ``crowd.orca`` holds the ORCA parameters. Each human's
            ORCA radius is ``radius + safety_space`` and its speed limit ``max_speed``.
        arena: where humans spawn and pick goals.
        static: ``(k, 2)`` standing humans (extra slots; RVO2 obstacles; never move).
        warm_start_dt: step length of the warm-start steps inside :meth:`reset`.

    """

    def __init__(
        self,
        crowd: CrowdConfig,
        arena: Arena,
        static: ArrayLike | None = None,
        *,
        warm_start_dt: float = 0.25,
    ) -> None:
        super().__init__(crowd, arena, static, warm_start_dt=warm_start_dt)
        self._dt = warm_start_dt
        self._sim = self._build_simulator()
        # The robot is agent ``count`` of the main simulator; only its position, velocity and
        # radius matter (RVO2's own choice of velocity for it is discarded).
        self._robot_agent: int | None = None
        if crowd.robot_visible:
            self._robot_agent = self._sim.add_agent((0.0, 0.0))
        self._cf_sim = self._build_simulator() if crowd.robot_visible else None

    def _build_simulator(self) -> pyrvo.RVOSimulator:
        o = self.crowd.orca
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(self._dt)
        sim.set_agent_defaults(
            o.neighbor_dist,
            o.max_neighbors,
            o.time_horizon,
            o.time_horizon_obst,
            self.crowd.radius + o.safety_space,
            self.crowd.max_speed,
        )
        for _ in range(self.count):
            sim.add_agent((0.0, 0.0))
        if self.static.shape[0]:
            for center in self.static:
                sim.add_obstacle(_static_polygon(center, self.crowd.radius + o.safety_space))
            sim.process_obstacles()
        return sim

    def _on_reset(self) -> None:
        if self._robot_agent is not None:
            self._sim.set_agent_radius(
                self._robot_agent, self.robot_radius + self.crowd.orca.safety_space
            )

    def _set_time_step(self, dt: float) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self._dt = dt
        self._sim.set_time_step(dt)
        if self._cf_sim is not None:
            self._cf_sim.set_time_step(dt)

    def _solve(
        self,
        sim: pyrvo.RVOSimulator,
        pos: list[list[float]],
        vel: list[list[float]],
        pref: list[list[float]],
    ) -> list[tuple[float, float]]:
        # Plain loops over bound methods: pyrvo has no batch setters, and this keeps the
        # per-agent overhead at a few hundred nanoseconds per call.
        set_pos = sim.set_agent_position
        set_vel = sim.set_agent_velocity
        set_pref = sim.set_agent_pref_velocity
        for i in range(self.count):
            set_pos(i, pos[i])
            set_vel(i, vel[i])
            set_pref(i, pref[i])
        sim.do_step()
        get = sim.get_agent_velocity
        return [get(i).to_tuple() for i in range(self.count)]

    def plan(self, robot_xy: FloatArray, robot_velocity: FloatArray, dt: float) -> HumanPlan:
        """ORCA velocities with the robot present and, separately, without it.

        Args:
            robot_xy: robot position.
            robot_velocity: robot world-frame velocity.
            dt: step length (RVO2's time step is updated when it changes).

        """
        if self._rng is None:
            raise RuntimeError("call reset() before plan()")
        if dt != self._dt:
            self._set_time_step(dt)
        n = self.count
        velocities = np.zeros_like(self._pos)
        if n == 0:
            return HumanPlan(velocities, velocities.copy())
        pos = self._pos[:n].tolist()
        vel = self._vel[:n].tolist()
        pref = self._preferred(dt).tolist()
        if self._robot_agent is not None:
            self._sim.set_agent_position(
                self._robot_agent, (float(robot_xy[0]), float(robot_xy[1]))
            )
            self._sim.set_agent_velocity(
                self._robot_agent, (float(robot_velocity[0]), float(robot_velocity[1]))
            )
        velocities[:n] = self._solve(self._sim, pos, vel, pref)
        if self._cf_sim is None:
            return HumanPlan(velocities, velocities.copy())
        counterfactual = np.zeros_like(self._pos)
        counterfactual[:n] = self._solve(self._cf_sim, pos, vel, pref)
        return HumanPlan(velocities, counterfactual)
