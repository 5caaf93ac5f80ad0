"""The DR-MPC decision process as a Gymnasium environment (paper Sections III and VI-A).

A unicycle robot follows a path inside a constant-width virtual corridor while simulated
humans walk around it. The task is continuous, as in the paper: after a terminal event the
robot is soft-reset (a scripted recovery to the nearest non-terminal state, with the crowd
still moving) instead of restarting the world.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from drmpc.control.mpc import MPCTracker
from drmpc.control.mpc_config import MPCResult
from drmpc.core.config import (
    PerceptionConfig,
)
from drmpc.core.geometry import raise_centre_distance, unicycle_arc_scalar, wrap_scalar
from drmpc.env.config import EnvConfig, _Episode
from drmpc.obs.builder import Observation, ObservationBuilder, observation_space
from drmpc.scenario.path import Localisation, ReferencePath
from drmpc.scenario.spec import ScenarioSpec, load_scenario
from drmpc.sim.humans import make_human_model
from drmpc.sim.humans.base import HumanModel, HumanPlan
from drmpc.sim.humans.replay import ReplaySpec
from drmpc.sim.rewards import (
    StepFacts,
    assess_step,
    compute_rewards,
    first_outcome,
    human_changes,
)

FloatArray = NDArray[np.float64]

RECOVERY_CLEARANCE = 0.2
"""Metres beyond the raise distance that the recovery's fallback keeps from every person
when it places the robot on the path (ours: the paper's recovery is an operator's), so that
the placed robot starts clear of a raise rather than on its edge."""


class PathCrowdEnv(gym.Env[Observation, np.ndarray]):
    """Path tracking in a virtual corridor among people (``drmpc/PathCrowd-v0``).

    ## Action Space
    ``Box([v_min, -w_max], [v_max, w_max])``: linear and angular velocity (paper: v in
    [0, 1] m/s, w in [-1, 1] rad/s), integrated exactly on an arc over ``dt`` = 0.25 s.

    ## Observation Space
    A ``Dict`` (docs/interfaces.md): ``path`` (S_PT), ``robot_positions``,
    ``robot_velocities``, ``humans``, ``human_lengths`` (S_HA), and ``mpc_actions`` (the
    first actions of the MPC plan from this state, a_MPC in row 0).

    ## Rewards
    The seven named terms of the paper's equation (1) (:mod:`drmpc.sim.rewards`), each in
    ``info["reward/<name>"]``.

    ## Episode End
    An episode is one traversal of a path and ends in exactly one outcome
    (``info["outcome"]``): ``success`` (within the goal radius with the heading condition),
    ``end_deviation`` (heading condition failed at the goal, or passed the end),
    ``safety_human``, ``safety_corridor``, ``actuation`` (terminated) or ``timeout``
    (truncated). Continue the task with ``reset(options={"soft": True})``: after a raise the
    robot is recovered by script to the nearest non-terminal state on the same path (those
    steps are not transitions; ``info["recovery_steps"]`` counts them), after success or end
    deviation it starts the next path of the scenario; the crowd keeps moving throughout.
    ``reset(seed=...)`` starts a new run: a new crowd and the robot at the start of the path
    ``options["leg"]`` (default 0).

    Args:
        scenario: a built-in scenario name, a scenario file, or a :class:`ScenarioSpec`.
        config: environment configuration.
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: str | ScenarioSpec = "paper",
        config: EnvConfig | None = None,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}; use 'rgb_array'")
        self.render_mode = render_mode
        #: Captions the caller adds to rendered frames: ``policy``, ``episode`` (a counter
        #: such as ``"episode 2/10"``) and ``marker`` (``"OOD"`` or ``"override"``).
        self.render_info: dict[str, str | None] = {}
        self.spec_scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
        cfg = config or EnvConfig()
        hs = self.spec_scenario.humans
        if hs is not None:
            crowd = dataclasses.replace(cfg.crowd, count=hs.count, model=hs.model)
            cfg = dataclasses.replace(cfg, crowd=crowd)
        self.config = cfg
        self.metadata = {**self.metadata, "render_fps": round(1.0 / cfg.robot.dt)}
        self.paths: list[ReferencePath] = self.spec_scenario.paths(cfg.node_spacing)
        self.corridor_half_width = self.spec_scenario.corridor_half_width
        static = np.asarray(hs.static if hs is not None else (), dtype=np.float64).reshape(-1, 2)
        replay = None
        if hs is not None and hs.model == "replay":
            replay = (
                ReplaySpec(source=str(hs.replay))
                if hs.replay_offset is None
                else ReplaySpec(source=str(hs.replay), offset=hs.replay_offset)
            )
        arena = self.spec_scenario.arena_for_crowd()
        self.humans: HumanModel = make_human_model(
            cfg.crowd, arena, static, replay, dt=cfg.robot.dt, current_path=lambda: self.path
        )
        self._static_mask = np.zeros(self.humans.num_slots, dtype=bool)
        if static.shape[0]:
            self._static_mask[-static.shape[0] :] = True
        self.mpc = MPCTracker(cfg.mpc, cfg.robot)
        per = cfg.perception
        self._n_phantoms = per.max_false_detections if per.false_detection_rate > 0 else 0
        self._phantom_pos = np.zeros((self._n_phantoms, 2))
        self._phantom_ttl = np.zeros(self._n_phantoms, dtype=np.int64)
        self._phantom_ids = np.full(self._n_phantoms, -1, dtype=np.int64)
        self._phantom_next_id = 0
        self._perception_rng = np.random.default_rng(0)
        self.builder = ObservationBuilder(
            cfg.obs, cfg.robot, self.humans.num_slots + self._n_phantoms
        )
        r = cfg.robot
        self.action_space = spaces.Box(
            np.array([r.v_min, -r.w_max], dtype=np.float32),
            np.array([r.v_max, r.w_max], dtype=np.float32),
            dtype=np.float32,
        )
        self.observation_space = observation_space(cfg.obs, cfg.robot)  # type: ignore[assignment]
        term = cfg.termination
        self._raise_centre = raise_centre_distance(
            r.radius, cfg.crowd.radius, term.human_raise_distance
        )
        self._collide_centre = raise_centre_distance(r.radius, cfg.crowd.radius, 0.0)
        self._pose = np.zeros(3)
        self._vel = np.zeros(2)
        self._s = 0.0
        self._loc: Localisation | None = None
        self._pending: deque[FloatArray] = deque()
        self._episode = _Episode()
        self._mpc_result: MPCResult | None = None
        self._robot_trail: deque[FloatArray] = deque(maxlen=cfg.trail_length)
        self._human_trail: deque[FloatArray] = deque(maxlen=cfg.trail_length)
        self._last_action = np.zeros(2)
        # Robot pose and velocity before the last step, for counterfactual_human_check.
        self._pre_step: tuple[FloatArray, FloatArray] | None = None

    # ------------------------------------------------------------------ properties
    @property
    def path(self) -> ReferencePath:
        """The path being tracked now."""
        return self.paths[self._episode.leg]

    @property
    def pose(self) -> FloatArray:
        """Robot pose (x, y, theta), a copy."""
        return self._pose.copy()

    @property
    def velocity(self) -> FloatArray:
        """Robot's executed (v, w), a copy."""
        return self._vel.copy()

    @property
    def localisation(self) -> Localisation:
        """The robot's current localisation on the path."""
        assert self._loc is not None, "call reset() first"
        return self._loc

    @property
    def mpc_result(self) -> MPCResult:
        """The MPC plan computed from the current state."""
        assert self._mpc_result is not None, "call reset() first"
        return self._mpc_result

    @property
    def episode_steps(self) -> int:
        """Steps taken in the current episode."""
        return self._episode.steps

    @property
    def episode_path_length(self) -> float:
        """Arclength the current episode has to cover (its start to the path's end)."""
        return self.path.length - self._episode.start_s

    @property
    def max_episode_steps(self) -> int:
        """Truncation limit of an episode on the current path."""
        term = self.config.termination
        if term.max_episode_steps > 0:
            return term.max_episode_steps
        r = self.config.robot
        return int(4.0 * self.path.length / (r.v_max * r.dt)) + 100

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Observation, dict[str, Any]]:
        """Start a new run, or with ``options={"soft": True}`` continue the task."""
        options = options or {}
        if options.get("soft") and self._loc is not None:
            if seed is not None:
                super().reset(seed=seed)
            return self._soft_reset()
        super().reset(seed=seed)
        leg = int(options.get("leg", 0)) % len(self.paths)
        self._episode = _Episode(leg=leg)
        self._place_robot_at_start()
        self.humans.reset(self.np_random, self._pose[:2].copy(), self.config.robot.radius)
        # Detection noise draws from its own stream (a jump of the seeded one), so switching
        # it on never changes how the world itself evolves.
        self._perception_rng = np.random.Generator(self.np_random.bit_generator.jumped())  # type: ignore[attr-defined]
        self._phantom_ttl[:] = 0
        self.builder.reset_humans()
        self._robot_trail.clear()
        self._human_trail.clear()
        self._observe_humans()
        obs = self._finish_reset()
        return obs, self._reset_info(0)

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        """Execute ``(v, w)`` for one step (clipped to the action bounds)."""
        assert self._loc is not None, "call reset() before step()"
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be two finite numbers (v, w), got {action!r}")
        r = self.config.robot
        a = np.clip(a, [r.v_min, -r.w_max], [r.v_max, r.w_max])
        self._pre_step = (self._pose.copy(), self._vel.copy())
        executed = self._actuate(a)
        prev_s = self._s
        plan = self._advance_world(executed)
        loc = self._localise()
        ep = self._episode
        ep.steps += 1
        self.builder.push_robot(self._pose, executed)
        self._observe_humans()
        facts, flags = self._assess(loc, plan, progress=loc.s - prev_s)
        terms = compute_rewards(facts, self.config.reward)
        reward = float(sum(terms.values()))
        outcome = first_outcome(flags)
        truncated = False
        if outcome is None and ep.steps >= self.max_episode_steps:
            outcome, truncated = "timeout", True
        terminated = outcome is not None and not truncated
        ep.outcome = outcome
        ep.reward += reward
        ep.deviation_sum += loc.distance
        ep.disturbance_sum += -terms["disturbance"]
        self._mpc_result = self._solve_mpc()
        obs = self.builder.build(self.path, loc, self._mpc_result.actions)
        self._last_action = executed
        info: dict[str, Any] = {f"reward/{k}": v for k, v in terms.items()}
        info.update(
            outcome=outcome,
            recovery=False,
            collision_human=flags["collision_human"],
            collision_corridor=flags["collision_corridor"],
            deviation=loc.distance,
            heading_error=facts.heading_error,
            progress=facts.progress,
            min_human_distance=flags["min_edge"],
            s=loc.s,
            leg=ep.leg,
            episode_steps=ep.steps,
            episode_path_length=self.episode_path_length,
            executed_action=executed.copy(),
            mpc_status=self._mpc_result.status,
        )
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """An RGB frame of the scene (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        from drmpc.sim.render import RenderFrame, render_frame

        cfg = self.config
        trails = np.array(self._human_trail) if self._human_trail else np.zeros((0, 0, 2))
        active = self.humans.active
        human_trails = [trails[:, i] for i in range(trails.shape[1] if trails.ndim == 3 else 0)]
        frame = RenderFrame(
            path_nodes=self.path.nodes,
            corridor_half_width=self.corridor_half_width,
            robot_pose=(float(self._pose[0]), float(self._pose[1]), float(self._pose[2])),
            robot_radius=cfg.robot.radius,
            robot_trail=np.array(self._robot_trail),
            human_positions=self.humans.positions.copy(),
            human_active=active.copy(),
            human_trails=human_trails,
            human_radius=cfg.crowd.radius,
            human_static=self._static_mask.copy(),
            step=self._episode.steps,
            time=self._episode.steps * cfg.robot.dt,
            outcome=self._episode.outcome,
            title=self.spec_scenario.name,
            annotation=f"v={self._last_action[0]:.2f} w={self._last_action[1]:+.2f}",
            policy=self.render_info.get("policy"),
            episode=self.render_info.get("episode"),
            marker=self.render_info.get("marker"),
        )
        return render_frame(frame, size=cfg.render_size, view_bounds=self._view_bounds())

    # ------------------------------------------------------------------ internals
    def _solve_mpc(self) -> MPCResult:
        if self.config.mpc_in_observation:
            return self.mpc.solve(tuple(self._pose), self.path, self._s)
        n = self.config.mpc.horizon
        return MPCResult(
            actions=np.zeros((n, 2)),
            states=np.tile(self._pose, (n + 1, 1)),
            status="disabled",
            fallback=False,
            iterations=0,
            solve_time=0.0,
        )

    def _view_bounds(self) -> tuple[float, float, float, float]:
        pts = np.vstack([p.nodes for p in self.paths])
        m = self.corridor_half_width + 1.5
        lo = pts.min(axis=0) - m
        hi = pts.max(axis=0) + m
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def _place_robot_at_start(self) -> None:
        x, y, th = self.path.start_pose
        self._pose[:] = (x, y, th)
        self._vel[:] = 0.0
        self._s = 0.0
        self._loc = self.path.localise(self._pose[:2], hint_s=0.0)
        self._s = self._loc.s

    def _finish_reset(self) -> Observation:
        r = self.config.robot
        self._pending = deque(np.zeros(2) for _ in range(r.action_delay_steps))
        self.builder.reset_robot(self._pose)
        self.mpc.reset()
        self._last_action = np.zeros(2)
        self._pre_step = None
        self._episode.start_s = self._s
        self._robot_trail.append(self._pose[:2].copy())
        self._mpc_result = self._solve_mpc()
        return self.builder.build(self.path, self.localisation, self._mpc_result.actions)

    def _reset_info(self, recovery_steps: int) -> dict[str, Any]:
        return {
            "recovery_steps": recovery_steps,
            "leg": self._episode.leg,
            "s": self._s,
            "episode_path_length": self.episode_path_length,
        }

    def _actuate(self, command: FloatArray) -> FloatArray:
        """Apply the action delay and acceleration limits to a command."""
        if self.config.robot.action_delay_steps > 0:
            self._pending.append(command)
            command = self._pending.popleft()
        return self._limit_acceleration(command, self._vel)

    def _limit_acceleration(self, command: FloatArray, vel: FloatArray) -> FloatArray:
        r = self.config.robot
        v, w = float(command[0]), float(command[1])
        if r.max_linear_accel is not None:
            dv = r.max_linear_accel * r.dt
            v = min(max(v, vel[0] - dv), vel[0] + dv)
        if r.max_angular_accel is not None:
            dw = r.max_angular_accel * r.dt
            w = min(max(w, vel[1] - dw), vel[1] + dw)
        return np.array([v, w])

    def counterfactual_human_check(self, action: np.ndarray) -> tuple[bool, bool]:
        """What the last step would have met had ``action`` been sent instead.

        The people planned that step from the state before it (the robot's pose and
        velocity, not its new command), so their actual moves are also the moves they would
        have made, and one step of the robot's motion settles the question exactly. This is
        how the CVMM check's precision is measured (paper Section VI-C: "21% of CVMM
        triggers result in DR-MPC collisions on the next timestep").

        Args:
            action: ``(v, w)``, clipped to the action bounds as :meth:`step` clips it.

        Returns:
            ``(human_raise, human_collision)``: the nearest person's centre closer than the
            safety raise distance, and within touching distance. With an action delay the
            command sent at a step runs later, so the answer is the step's own.

        Raises:
            RuntimeError: no step since the last reset.
        """
        if self._pre_step is None:
            raise RuntimeError("counterfactual_human_check needs a step() since reset()")
        pose, vel = self._pre_step
        r = self.config.robot
        if r.action_delay_steps > 0:
            executed = self._last_action
        else:
            a = np.clip(np.asarray(action, np.float64).reshape(2), [r.v_min, -r.w_max],
                        [r.v_max, r.w_max])  # fmt: skip
            executed = self._limit_acceleration(a, vel)
        x, y, _ = unicycle_arc_scalar(
            float(pose[0]), float(pose[1]), float(pose[2]), float(executed[0]),
            float(executed[1]), r.dt,
        )  # fmt: skip
        centre = self._human_distances(np.array([x, y]))
        nearest = float(centre.min()) if centre.size else float("inf")
        return nearest < self._raise_centre, nearest <= self._collide_centre

    def _advance_world(self, executed: FloatArray) -> HumanPlan:
        """One physics step (ref order: humans plan from S, robot moves, humans move)."""
        dt = self.config.robot.dt
        th = self._pose[2]
        robot_world_vel = self._vel[0] * np.array([np.cos(th), np.sin(th)])
        plan = self.humans.plan(self._pose[:2].copy(), robot_world_vel, dt)
        self._pose[:] = unicycle_arc_scalar(
            float(self._pose[0]),
            float(self._pose[1]),
            float(th),
            float(executed[0]),
            float(executed[1]),
            dt,
        )
        self._vel[:] = executed
        self.humans.advance(plan.velocities, dt)
        self._robot_trail.append(self._pose[:2].copy())
        self._human_trail.append(self.humans.positions.copy())
        return plan

    def _localise(self) -> Localisation:
        self._loc = self.path.localise(self._pose[:2], hint_s=self._s)
        self._s = self._loc.s
        return self._loc

    def _observe_humans(self) -> None:
        hm = self.humans
        vis = self.builder.visible_mask(self._pose, hm.positions, hm.active)
        per = self.config.perception
        if not per.enabled:
            self.builder.push_humans(hm.positions, hm.ids, vis)
            return
        rng = self._perception_rng
        pos = hm.positions.copy()
        if per.position_noise_std > 0.0:
            pos += rng.normal(0.0, per.position_noise_std, pos.shape)
        if per.miss_probability > 0.0:
            vis = vis & (rng.random(vis.shape[0]) >= per.miss_probability)
        ids = hm.ids
        if self._n_phantoms:
            self._step_phantoms(rng, per)
            pos = np.vstack([pos, self._phantom_pos])
            # Phantom ids live above every real id so a phantom never continues a person.
            ids = np.concatenate([ids, np.where(self._phantom_ttl > 0, self._phantom_ids, -1)])
            vis = np.concatenate([vis, self._phantom_ttl > 0])
        self.builder.push_humans(pos, ids, vis)

    def _step_phantoms(self, rng: np.random.Generator, per: PerceptionConfig) -> None:
        """Age the false detections and spawn new ones (static, near the robot)."""
        self._phantom_ttl = np.maximum(self._phantom_ttl - 1, 0)
        free = np.flatnonzero(self._phantom_ttl == 0)
        new = min(int(rng.poisson(per.false_detection_rate)), free.size)
        for slot in free[:new]:
            r = per.false_detection_range * math.sqrt(rng.random())
            a = 2.0 * math.pi * rng.random()
            self._phantom_pos[slot] = self._pose[:2] + r * np.array([math.cos(a), math.sin(a)])
            self._phantom_ttl[slot] = per.false_detection_lifetime
            self._phantom_ids[slot] = 1_000_000_000 + self._phantom_next_id
            self._phantom_next_id += 1

    def _human_distances(self, point: FloatArray | None = None) -> FloatArray:
        """Centre distances from the robot (or ``point``) to every active human (inf: empty)."""
        rel = self.humans.positions - (self._pose[:2] if point is None else point)
        d = np.hypot(rel[:, 0], rel[:, 1])
        return np.where(self.humans.active, d, np.inf)

    def _assess(
        self, loc: Localisation, plan: HumanPlan, progress: float
    ) -> tuple[StepFacts, dict[str, Any]]:
        cfg = self.config
        centre = self._human_distances()
        nearest = float(centre.min()) if centre.size else float("inf")
        actuation = (
            self._episode.steps >= cfg.obs.history - 1
            and float(np.abs(self.builder.past_actions[:, 0]).sum())
            < cfg.termination.actuation_threshold
        )
        dv, dth = human_changes(plan.velocities, plan.counterfactual)
        edge = centre - self._collide_centre
        act = self.humans.active
        if not act.all():
            dv, dth, edge = dv[act], dth[act], edge[act]
        facts, outcome_flags = assess_step(
            pose=self._pose,
            loc=loc,
            path=self.path,
            termination=cfg.termination,
            progress=progress,
            nearest_centre=nearest,
            raise_centre=self._raise_centre,
            corridor_half_width=self.corridor_half_width,
            actuation=actuation,
            human_speed_change=dv,
            human_heading_change=dth,
            human_edge_distance=edge,
        )
        flags: dict[str, Any] = {
            **outcome_flags,
            "collision_human": nearest <= self._collide_centre,
            "collision_corridor": loc.distance > self.corridor_half_width,
            "min_edge": nearest - self._collide_centre,
        }
        return facts, flags

    # ------------------------------------------------------------------ soft reset
    def _soft_reset(self) -> tuple[Observation, dict[str, Any]]:
        previous = self._episode.outcome
        leg = self._episode.leg
        if previous in ("success", "end_deviation", "timeout"):
            leg = (leg + 1) % len(self.paths) if previous != "timeout" else leg
            self._episode = _Episode(leg=leg)
            self._place_robot_at_start()
            # A crowd mixture draws the next path's crowd (other models carry on).
            if self.humans.new_traversal(self.np_random, self._pose[:2], self.config.robot.radius):
                self._observe_humans()
        else:
            self._episode = _Episode(leg=leg)
        steps = self._recover()
        self._robot_trail.clear()
        obs = self._finish_reset()
        return obs, self._reset_info(steps)

    def _unsafe_now(self) -> tuple[bool, bool]:
        loc = self.localisation
        term = self.config.termination
        human = bool(np.any(self._human_distances() < self._raise_centre))
        corridor = loc.distance > self.corridor_half_width - term.corridor_raise_margin
        return human, corridor

    def _recover(self) -> int:
        """Scripted recovery to the nearest non-terminal state; returns the steps taken.

        Backs away from (or drives clear of) the nearest human, steers back toward the path
        when outside the corridor's safe band, and waits otherwise; the crowd keeps moving.
        Reverse motion is allowed here only: it is a script, not the policy's action space.
        """
        r = self.config.robot
        for k in range(self.config.max_recovery_steps):
            human, corridor = self._unsafe_now()
            if not (human or corridor):
                return k
            if human:
                d = self._human_distances()
                i = int(np.argmin(d))
                rel = self.humans.positions[i] - self._pose[:2]
                ahead = np.cos(self._pose[2]) * rel[0] + np.sin(self._pose[2]) * rel[1]
                cmd = np.array([-0.3 if ahead > 0 else 0.3, 0.0])
            else:
                tx, ty, _ = self.path.pose_at(self._s + 0.6)
                bearing = np.arctan2(ty - self._pose[1], tx - self._pose[0])
                e = wrap_scalar(bearing - self._pose[2])
                cmd = (
                    np.array([0.0, np.sign(e) * r.w_max])
                    if abs(e) > 0.3
                    else np.array([0.5, np.clip(2.0 * e, -r.w_max, r.w_max)])
                )
            self._advance_world(cmd)
            self._localise()
            self._observe_humans()
        if any(self._unsafe_now()):
            self._place_on_clear_path_point()
        self._vel[:] = 0.0
        return self.config.max_recovery_steps

    def _place_on_clear_path_point(self) -> None:
        """Fallback of the recovery: the nearest path pose with no human within raise range."""
        path = self.path
        offsets = np.concatenate(
            [np.arange(0.0, path.length + 0.5, 0.5), -np.arange(0.5, 3.0, 0.5)]
        )
        for ds in offsets:
            s = min(max(self._s + ds, 0.0), path.length)
            x, y, th = path.pose_at(s)
            d = self._human_distances(np.array([x, y]))
            if not np.any(d < self._raise_centre + RECOVERY_CLEARANCE):
                self._pose[:] = (x, y, th)
                self._loc = path.localise(self._pose[:2], hint_s=s)
                self._s = self._loc.s
                return
