"""Helbing-Molnar social force humans, for sim-to-sim transfer checks against ORCA.

Each roaming human i accelerates (unit mass) by

    f_i = (v0_i e_i - v_i) / tau + sum_j A exp((r_ij - d_ij) / B) w(phi_ij) n_ij

with e_i the unit vector to the goal, v0_i the preferred speed (slowed near the goal as the
ORCA humans are), d_ij the centre distance to agent j, r_ij the sum of radii, n_ij the unit
vector from j to i and the anisotropy w(phi) = lambda + (1 - lambda) (1 + cos phi) / 2, where
phi is the angle between e_i and the direction to j (people react less to what is behind
them). The sources j are the other roaming humans, the static humans and, when visible, the
robot (which moves at its given velocity during the step). Speeds are clipped to
``max_speed``; each simulator step is integrated with ``substeps`` semi-implicit Euler steps.

The with-robot and without-robot (counterfactual) crowds are integrated together as a batch
of two, so the counterfactual costs no extra Python overhead.

Since the simulator integrates ``positions += velocity * dt``, :meth:`SocialForceHumans.plan`
returns each human's mean velocity over the substeps (its displacement over ``dt`` divided by
``dt``), which reproduces the substepped positions exactly; that mean velocity is also the
state the next step starts from.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from drmpc.core.config import CrowdConfig
from drmpc.scenario.arena import Arena
from drmpc.sim.humans.base import FloatArray, HumanPlan
from drmpc.sim.humans.spawn import RoamingHumans


class SocialForceHumans(RoamingHumans):
    """Goal-seeking social force humans that are repelled by the robot when it is visible.

    Args:
        crowd: crowd configuration; ``crowd.social_force`` holds the force parameters.
        arena: where humans spawn and pick goals.
        static: ``(k, 2)`` standing humans (extra slots; repulsive sources; never move).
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
        sf = crowd.social_force
        if sf.substeps < 1:
            raise ValueError(f"social force substeps must be >= 1, got {sf.substeps}")
        if sf.relaxation_time <= 0 or sf.repulsion_range <= 0:
            raise ValueError("social force relaxation_time and repulsion_range must be positive")
        n, k = self.count, self.static.shape[0]
        robot = 1 if crowd.robot_visible else 0
        # Batch 0 sees the robot, batch 1 (the counterfactual) does not.
        self._batch = 2 if crowd.robot_visible else 1
        m = n + k + robot
        self._num_sources = m
        self._src = np.zeros((self._batch, m), dtype=np.complex128)
        self._src[:, n : n + k] = self.static[:, 0] + 1j * self.static[:, 1]
        self._weight = np.ones((self._batch, n, m))
        self._weight[:, np.arange(n), np.arange(n)] = 0.0
        if robot:
            self._weight[1, :, m - 1] = 0.0
        self._radii = np.full(m, crowd.radius + crowd.radius)

    def _on_reset(self) -> None:
        if self.crowd.robot_visible:
            self._radii[-1] = self.crowd.radius + self.robot_radius

    def plan(self, robot_xy: FloatArray, robot_velocity: FloatArray, dt: float) -> HumanPlan:
        """Social force velocities with the robot present and, separately, without it."""
        if self._rng is None:
            raise RuntimeError("call reset() before plan()")
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        n = self.count
        velocities = np.zeros_like(self._pos)
        if n == 0:
            return HumanPlan(velocities, velocities.copy())
        sf = self.crowd.social_force
        h = dt / sf.substeps
        A, lam = sf.repulsion_strength, sf.lambda_anisotropy
        inv_B = 1.0 / sf.repulsion_range
        inv_tau = 1.0 / sf.relaxation_time
        v0 = self.crowd.pref_speed
        vmax = self.crowd.max_speed
        # Complex numbers (x + iy) keep every 2-vector operation a single numpy call, which is
        # what the cost is at crowd sizes of a few to a few dozen.
        start = self._pos[:n, 0] + 1j * self._pos[:n, 1]
        z = np.repeat(start[None], self._batch, axis=0)
        vel = np.repeat((self._vel[:n, 0] + 1j * self._vel[:n, 1])[None], self._batch, axis=0)
        goals = self._goals[:, 0] + 1j * self._goals[:, 1]
        src = self._src
        robot = complex(robot_xy[0], robot_xy[1])
        robot_v = complex(robot_velocity[0], robot_velocity[1])
        for step in range(sf.substeps):
            src[:, :n] = z
            if self.crowd.robot_visible:
                # The robot keeps moving during the step at its given velocity.
                src[:, -1] = robot + robot_v * (step * h)
            to_goal = goals - z
            goal_dist = np.abs(to_goal)
            e = to_goal / np.maximum(goal_dist, 1e-12)
            desired = e * np.minimum(v0, goal_dist / dt)
            diff = z[:, :, None] - src[:, None, :]
            dist = np.maximum(np.abs(diff), 1e-9)
            # Force magnitude per metre of ``diff`` (folds the normalisation of n_ij in).
            magnitude = (A / dist) * np.exp((self._radii - dist) * inv_B) * self._weight
            # dist * cos(phi), phi between the walking direction and the direction to j.
            cos_phi = -(diff * np.conj(e)[:, :, None]).real / dist
            magnitude *= lam + (1.0 - lam) * 0.5 * (1.0 + cos_phi)
            force = (desired - vel) * inv_tau + (magnitude * diff).sum(axis=2)
            vel += h * force
            speed = np.abs(vel)
            vel *= np.minimum(speed, vmax) / np.maximum(speed, 1e-12)
            z += h * vel
        mean = (z - start) / dt
        velocities[:n, 0] = mean[0].real
        velocities[:n, 1] = mean[0].imag
        counterfactual = velocities.copy()
        counterfactual[:n, 0] = mean[-1].real
        counterfactual[:n, 1] = mean[-1].imag
        return HumanPlan(velocities, counterfactual)
