"""The ORCA baseline robot (paper Section VI-B, "we compare against ORCA").

The robot is one more ORCA agent whose preferred velocity points at a look-ahead point on
the path; the holonomic ORCA velocity is converted to a unicycle command by turning toward
its direction and driving at its speed projected on the heading. ORCA sees the humans'
true positions and velocities (a privileged baseline, as in the paper's simulator).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pyrvo

from drmpc.core.geometry import wrap_scalar

if TYPE_CHECKING:
    from drmpc.env.crowd_env import PathCrowdEnv
    from drmpc.obs.builder import Observation


@dataclass(frozen=True)
class OrcaRobotConfig:
    """ORCA robot baseline.

    Attributes:
        lookahead: metres of arclength ahead of the robot's projection that the preferred
            velocity points at (not in the paper; 1.0 m, about one second at v_max).
        goal_slowdown: within this distance of the goal the preferred speed shrinks linearly
            so the robot stops on the goal instead of overshooting (1.0 m).
        heading_gain: turn rate per radian of heading error, in 1/s (1/dt would turn in one
            step; 2.0 keeps the turn smooth while saturating at w_max for large errors).
        safety_space: extra radius the robot keeps in ORCA (ref humans: 0.175).
    """

    lookahead: float = 1.0
    goal_slowdown: float = 1.0
    heading_gain: float = 2.0
    safety_space: float = 0.175


class OrcaRobotPolicy:
    """The robot driven by ORCA toward a look-ahead point on the path.

    Args:
        env: the environment whose world the policy reads (human positions and velocities).
        config: baseline parameters.
    """

    name = "orca"

    def __init__(self, env: PathCrowdEnv, config: OrcaRobotConfig | None = None):
        self.env = env
        self.config = config or OrcaRobotConfig()
        crowd = env.config.crowd
        o = crowd.orca
        self._far = 1e6
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(env.config.robot.dt)
        robot_r = env.config.robot.radius + self.config.safety_space
        self._robot = sim.add_agent(
            (0.0, 0.0), o.neighbor_dist, o.max_neighbors, o.time_horizon,
            o.time_horizon_obst, robot_r, env.config.robot.v_max, (0.0, 0.0),
        )  # fmt: skip
        self._humans = [
            sim.add_agent(
                (self._far + 10.0 * i, self._far),
                o.neighbor_dist,
                o.max_neighbors,
                o.time_horizon,
                o.time_horizon_obst,
                crowd.radius + o.safety_space,
                crowd.max_speed,
                (0.0, 0.0),
            )  # fmt: skip
            for i in range(env.humans.num_slots)
        ]
        self._sim = sim

    def reset(self) -> None:
        """ORCA is stateless between steps; nothing to forget."""

    def act(self, obs: Observation, env: PathCrowdEnv) -> np.ndarray:
        """ORCA velocity toward the look-ahead point, as a unicycle (v, w)."""
        cfg = self.config
        r = env.config.robot
        sim = self._sim
        x, y, th = env.pose
        v_now = env.velocity[0]
        hm = env.humans
        for i, agent in enumerate(self._humans):
            if hm.active[i]:
                sim.set_agent_position(
                    agent, (float(hm.positions[i, 0]), float(hm.positions[i, 1]))
                )
                sim.set_agent_velocity(
                    agent, (float(hm.velocities[i, 0]), float(hm.velocities[i, 1]))
                )
            else:
                sim.set_agent_position(agent, (self._far + 10.0 * i, self._far))
                sim.set_agent_velocity(agent, (0.0, 0.0))
            # Humans keep their velocity inside this private prediction.
            sim.set_agent_pref_velocity(
                agent, (float(hm.velocities[i, 0]), float(hm.velocities[i, 1]))
            )
        sim.set_agent_position(self._robot, (float(x), float(y)))
        sim.set_agent_velocity(self._robot, (float(v_now * np.cos(th)), float(v_now * np.sin(th))))
        path = env.path
        s = env.localisation.s
        tx, ty, _ = path.pose_at(s + cfg.lookahead)
        goal = path.end_point
        # Remaining arclength, not the straight-line distance: on a loop the goal is the start.
        to_goal = path.length - s
        if path.length - s < cfg.lookahead:
            tx, ty = float(goal[0]), float(goal[1])
        d = np.array([tx - x, ty - y])
        n = float(np.hypot(*d))
        speed = r.v_max * min(1.0, to_goal / cfg.goal_slowdown) if n > 1e-9 else 0.0
        pref = d / n * speed if n > 1e-9 else np.zeros(2)
        sim.set_agent_pref_velocity(self._robot, (float(pref[0]), float(pref[1])))
        sim.do_step()
        vel = sim.get_agent_velocity(self._robot)
        vx, vy = float(vel.x), float(vel.y)
        sp = float(np.hypot(vx, vy))
        if sp < 1e-6:
            return np.zeros(2)
        e = wrap_scalar(float(np.arctan2(vy, vx)) - th)
        w = float(np.clip(cfg.heading_gain * e, -r.w_max, r.w_max))
        v = float(np.clip(sp * max(np.cos(e), 0.0), r.v_min, r.v_max))
        return np.array([v, w])
