"""A robot-agnostic real-time DR-MPC controller: one call per control tick, (v, w) out.

The paper's robot (Section VII) localises on a taught path with Teach and Repeat, tracks
people with a LiDAR detector and Norfair, and decides every 0.2 s. :class:`Controller` is the
decision part of such a system, free of any middleware: a ROS 2 node (or any loop) calls
:meth:`Controller.tick` with the latest pose, velocity and tracked people and sends the
returned :class:`~drmpc.runtime.command.Command` to the base. It keeps everything the DR-MPC
state needs: the robot's and each person's history in an
:class:`~drmpc.obs.builder.ObservationBuilder` (the simulator's own, so the state is built
exactly as in training), the arclength on the taught path (localised with the previous one as
the hint) and the MPC tracker with its warm start.

Policies: ``"mpc"`` executes a_MPC; ``"heuristic"`` the paper's heuristic baseline; a
checkpoint written by ``drmpc train`` runs its actor deterministically through the safety
step (:class:`~drmpc.safety.shield.SafetyShield`, threshold at its end-of-training scale),
or, with ``ControllerConfig.explore``, samples as in training with the threshold at
:attr:`Controller.data_step`'s scale (learning on the robot, :mod:`drmpc.runtime.learning`).
Fed the simulator's inputs, the controller builds the environment's state bit for bit and
returns the action the simulator-side policy takes (``tests/runtime/test_controller.py``).

The full contract (inputs, what each tick mode means, timing and restarts, people slots)
is in docs/runtime.md, "What a tick does, exactly".
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drmpc.control.mpc import MPCTracker
from drmpc.core.config import ObservationConfig, RobotConfig, TerminationConfig
from drmpc.core.files import CheckpointError
from drmpc.obs.builder import Observation, ObservationBuilder
from drmpc.policy.checkpoint import CheckpointPolicy, apply_policy_weights
from drmpc.runtime.experience import Tick
from drmpc.safety.heuristic import HeuristicPolicy
from drmpc.safety.ood import KNNOODDetector
from drmpc.safety.shield import SafetyShield, make_heuristic, threshold_progress
from drmpc.scenario.path import Localisation, ReferencePath

if TYPE_CHECKING:
    from drmpc.runtime.wire import PolicyWeights
from drmpc.runtime.command import Command, ControllerConfig
from drmpc.runtime.controller_inputs import (
    _finite_scalar,
    _finite_vector,
    _people_rows,
    load_checkpoint_policy,
    make_path,
    resolve_configs,
    resolve_policy,
)

FloatArray = NDArray[np.float64]


__all__ = [
    "CheckpointError",
    "CheckpointPolicy",
    "Command",
    "Controller",
    "ControllerConfig",
    "load_checkpoint_policy",
]


class Controller:
    """DR-MPC (or a baseline) as a tick function for a real robot.

    Args:
        policy: ``"mpc"``, ``"heuristic"`` or the path of a checkpoint written by
            ``drmpc train``.
        path: the taught path: a :class:`~drmpc.scenario.path.ReferencePath`, an ``(n, 2)`` polyline
            in metres, or a scenario name or file whose first leg is used.
        corridor_width: full corridor width in metres for the CVMM check; ``None``: the
            scenario's, or 3.2 (the paper's) for a path or polyline.
        config: timeouts, timing and component configs (defaults: :class:`ControllerConfig`).

    Raises:
        ValueError: an unknown policy name, a bad path, corridor width or config.
        CheckpointError: an unusable checkpoint, or one trained with an observation, robot or
            node-spacing config that differs from one set in ``config``.
    """

    def __init__(
        self,
        policy: str | os.PathLike[str],
        path: ReferencePath | ArrayLike | str | os.PathLike[str],
        corridor_width: float | None = None,
        config: ControllerConfig | None = None,
    ):
        self.config = config if config is not None else ControllerConfig()
        c = self.config
        self.policy_name, self._checkpoint = resolve_policy(policy, c)
        self.data_step = 0
        """Data step of the exploration schedule and the OOD threshold (``explore`` only)."""
        self.total_steps: int | None = None
        """Data steps of the training run the threshold schedule spans (``None``: its end)."""
        self._cfg = resolve_configs(c, self._checkpoint)
        r = self._cfg.robot
        self.period = c.period if c.period is not None else r.dt
        self._low = np.array([r.v_min, -r.w_max])
        self._high = np.array([r.v_max, r.w_max])
        self.mpc = MPCTracker(self._cfg.mpc, r)
        self.builder = ObservationBuilder(self._cfg.obs, r, c.max_tracked_people)
        self._path, self._corridor_width = make_path(path, corridor_width, self._cfg.node_spacing)
        self._set_heuristic()
        self._slot_token = np.full(c.max_tracked_people, -1, dtype=np.int64)
        self._slot_of: dict[int, int] = {}
        self._next_token = 0
        self._weights_version: int | None = None
        self.reset()

    # ------------------------------------------------------------------ properties
    @property
    def path(self) -> ReferencePath:
        """The taught path being tracked."""
        return self._path

    @property
    def corridor_width(self) -> float:
        """Full corridor width in metres used by the CVMM check."""
        return self._corridor_width

    @property
    def robot(self) -> RobotConfig:
        """The resolved robot config (bounds, radius, dt)."""
        return self._cfg.robot

    @property
    def observation_config(self) -> ObservationConfig:
        """The resolved observation config."""
        return self._cfg.obs

    @property
    def termination(self) -> TerminationConfig:
        """The resolved termination config (goal region, raise margins)."""
        return self._cfg.termination

    @property
    def human_radius(self) -> float:
        """Person radius in metres (CVMM check, raise distances)."""
        return self._cfg.human_radius

    @property
    def last_tick(self) -> Tick | None:
        """The record of the last decision step (``None`` before one), for transitions.

        A tick that made no decision step (a repeated or stop command without a new state)
        leaves it unchanged: compare its ``t`` with the command's.
        """
        return self._last_tick

    @property
    def kind(self) -> str:
        """``"mpc"``, ``"heuristic"`` or the checkpoint's model kind."""
        return self._checkpoint.kind if self._checkpoint is not None else self.policy_name

    @property
    def ood_detector(self) -> KNNOODDetector | None:
        """The OOD detector of a ``dr-mpc-ood`` checkpoint, else ``None``."""
        return self._checkpoint.detector if self._checkpoint is not None else None

    @property
    def goal_reached(self) -> bool:
        """Whether the robot has reached the goal region (latched until reset)."""
        return self._goal_reached

    @property
    def s(self) -> float | None:
        """The last arclength estimate, ``None`` before the first pose."""
        return self._s

    @property
    def last_observation(self) -> Observation | None:
        """The state the last decision step built (``None`` before one), for logging."""
        return self._last_obs

    @property
    def tracked_people(self) -> dict[int, int]:
        """Person id to tracker slot, for every id currently holding a slot (a copy)."""
        return dict(self._slot_of)

    # ------------------------------------------------------------------ public API
    def reset(self, s_hint: float | None = None) -> None:
        """Forget every history, the goal latch, the MPC warm start and the timeline.

        Args:
            s_hint: arclength near which the next pose is localised; ``None`` searches the
                whole path (ties go to the smallest arclength, e.g. the start of a loop).
        """
        if s_hint is not None and not math.isfinite(s_hint):
            raise ValueError(f"s_hint must be finite or None, got {s_hint!r}")
        self._forget_people()
        self.mpc.reset()
        self._s: float | None = s_hint
        self._goal_reached = False
        self._need_restart = True
        self._last_t: float | None = None
        self._last_step_t: float | None = None
        self._last_pose_t: float | None = None
        self._last_cmd: Command | None = None
        self._last_obs: Observation | None = None
        self._last_tick: Tick | None = None

    def set_path(
        self,
        path: ReferencePath | ArrayLike | str | os.PathLike[str],
        corridor_width: float | None = None,
        s_hint: float | None = None,
    ) -> None:
        """Follow another taught path from now on (resets the controller).

        Args:
            path: as in the constructor.
            corridor_width: as in the constructor; ``None`` keeps the current width unless
                ``path`` is a scenario.
            s_hint: as in :meth:`reset`.
        """
        width = corridor_width
        if width is None and not isinstance(path, (str, os.PathLike)):
            width = self._corridor_width
        self._path, self._corridor_width = make_path(path, width, self._cfg.node_spacing)
        self._set_heuristic()
        self.reset(s_hint)

    def load_weights(self, weights: PolicyWeights) -> None:
        """Swap in weights a learner published (call between ticks).

        The actor (and a ``dr-mpc-ood`` policy's OOD index, when the update carries one)
        change; the histories, the path and the MPC warm start are kept, so the next tick
        decides with the new network on the same state. The update is checked against the
        network first and a rejected one leaves the policy as it was.

        Args:
            weights: an update received by
                :class:`~drmpc.runtime.streaming.WeightSubscriber`.

        Raises:
            ValueError: the controller runs ``"mpc"`` or ``"heuristic"`` (no network).
            CheckpointError: weights for another model kind, or tensors that do not fit the
                network (named in the message).
        """
        ck = self._checkpoint
        if ck is None:
            raise ValueError(
                f"the {self.policy_name!r} policy has no network to update: start the "
                "controller from a checkpoint"
            )
        source = f"weights version {weights.version}"
        if weights.model != ck.kind:
            raise CheckpointError(
                f"{source} are for a {weights.model} network, this controller runs {ck.kind}"
            )
        apply_policy_weights(ck.agent, ck.detector, weights.actor, weights.ood, source)
        ck.agent.actor.eval()
        self._weights_version = weights.version

    @property
    def weights_version(self) -> int | None:
        """Version of the last update :meth:`load_weights` applied (``None``: the checkpoint's)."""
        return self._weights_version

    def set_data_step(self, step: int, total_steps: int | None = None) -> None:
        """Set the data step the exploring policy follows (``explore`` only).

        As in training, the step sets the exploration-noise schedule, and the OOD threshold
        scale is at ``step / (total_steps - 1)`` of its schedule (``None``: its end).

        Args:
            step: experience tuples collected so far (the learner's count).
            total_steps: data steps of the training run (the learner's ``train.steps``).
        """
        if step < 0 or (total_steps is not None and total_steps < 1):
            raise ValueError(f"need step >= 0 and total_steps >= 1, got {step}, {total_steps}")
        self.data_step = int(step)
        self.total_steps = total_steps

    def tick(
        self,
        t: float,
        pose: ArrayLike | None,
        velocity: ArrayLike | None,
        people: Sequence[Sequence[float]] | ArrayLike | None = (),
        people_stamp: float | None = None,
    ) -> Command:
        """Decide the command for this control period.

        Args:
            t: tick time in seconds (strictly increasing).
            pose: ``(x, y, theta)`` at ``t``, or ``None`` when no new pose arrived.
            velocity: measured ``(v, w)`` executed over the last period, or ``None`` for the
                last command.
            people: tracked people as ``(id, x, y)`` rows (world frame); ``None`` or empty
                for none.
            people_stamp: time the people were observed; ``None``: ``t``.

        Returns:
            The :class:`Command` to send.

        Raises:
            ValueError: a non-finite or malformed input (named in the message) or ``t`` not
                after the previous tick; the controller's state is unchanged.
        """
        t0 = time.perf_counter()
        t = _finite_scalar(t, "t")
        if self._last_t is not None and t <= self._last_t:
            raise ValueError(
                f"t must increase from tick to tick: got t={t!r} after t={self._last_t!r} "
                "(call reset() to start a new timeline)"
            )
        p = None if pose is None else _finite_vector(pose, 3, "pose", "(x, y, theta)")
        vel = None if velocity is None else _finite_vector(velocity, 2, "velocity", "(v, w)")
        rows = _people_rows(people)
        stamp = t if people_stamp is None else _finite_scalar(people_stamp, "people_stamp")
        if stamp - t > self.config.max_future_stamp:
            raise ValueError(
                f"people_stamp {stamp!r} is {stamp - t:.3f} s after t={t!r} "
                f"(more than max_future_stamp={self.config.max_future_stamp}); clocks differ?"
            )
        # Inputs are valid: from here on the tick is accepted.
        self._last_t = t
        gap = None if self._last_step_t is None else t - self._last_step_t

        if self._goal_reached:
            return self._stop("stopped_goal_reached", t, t0, gap)
        if p is None:
            if self._last_pose_t is None or t - self._last_pose_t > self.config.pose_timeout:
                self._need_restart = True
                return self._stop("stopped_stale_pose", t, t0, gap)
            return self._repeat("holding_missing_pose", t, t0, gap)
        if gap is not None and gap < self.config.early_tick_factor * self.period:
            return self._repeat("repeated_early_tick", t, t0, gap)
        return self._step(t, p, vel, rows, stamp, gap, t0)

    # ------------------------------------------------------------------ internals
    def _set_heuristic(self) -> None:
        """Build the heuristic (and the safety step around it) for the current path."""
        self._heuristic = self._make_heuristic()
        detector = self._checkpoint.detector if self._checkpoint is not None else None
        self._shield = SafetyShield(detector, self._heuristic)

    def _make_heuristic(self) -> HeuristicPolicy | None:
        needs = self.policy_name == "heuristic" or (
            self._checkpoint is not None and self._checkpoint.detector is not None
        )
        if not needs:
            return None
        c = self._cfg
        return make_heuristic(c.robot, c.human_radius, c.termination, self._corridor_width)

    def _stop(
        self, mode: str, t: float, t0: float, gap: float | None, loc: Localisation | None = None
    ) -> Command:
        cmd = Command(
            v=0.0,
            w=0.0,
            mode=mode,
            t=t,
            latency_s=time.perf_counter() - t0,
            s=self._s,
            deviation=None if loc is None else loc.distance,
            gap_s=gap,
        )
        self._last_cmd = cmd
        return cmd

    def _repeat(self, mode: str, t: float, t0: float, gap: float | None) -> Command:
        last = self._last_cmd
        if last is None:  # unreachable: a held pose implies an earlier step
            return self._stop("stopped_stale_pose", t, t0, gap)
        return dataclasses.replace(
            last,
            mode=mode,
            t=t,
            latency_s=time.perf_counter() - t0,
            gap_s=gap,
            history_restarted=False,
        )

    def _step(
        self,
        t: float,
        pose: FloatArray,
        velocity: FloatArray | None,
        rows: FloatArray,
        stamp: float,
        gap: float | None,
        t0: float,
    ) -> Command:
        c = self.config
        restart = self._push_robot(t, pose, velocity, gap)
        loc = self._path.localise(pose[:2], hint_s=self._s)
        self._s = loc.s
        fresh = t - stamp <= c.people_timeout
        used = rows if fresh else rows[:0]
        self._push_people(pose, used)
        mpc = self.mpc.solve((float(pose[0]), float(pose[1]), float(pose[2])), self._path, loc.s)
        obs = self.builder.build(self._path, loc, mpc.actions)
        self._last_obs = obs
        a_mpc = np.asarray(obs["mpc_actions"][0], dtype=np.float64)
        n_people = int(np.count_nonzero(obs["human_lengths"]))
        tick = Tick(
            t=t,
            pose=pose.copy(),
            velocity=None if restart else self.builder.past_actions[-1].copy(),
            localisation=loc,
            observation=obs,
            people=used.copy(),
            people_stamp=stamp,
            past_velocities=self.builder.past_actions.copy(),
            restarted=restart,
            action=(0.0, 0.0),
            mode="stopped_goal_reached",
            path=self._path,
            corridor_width=self._corridor_width,
        )
        if c.stop_at_goal and self._at_goal(pose, loc):
            # The state is built all the same: it is s' of the terminal transition.
            self._goal_reached = True
            self._last_tick = tick
            return self._stop("stopped_goal_reached", t, t0, gap, loc)

        mode, action, record = self._decide(obs, a_mpc, n_people)
        cmd = Command(
            v=float(action[0]),
            w=float(action[1]),
            mode=mode,
            t=t,
            a_mpc=(float(a_mpc[0]), float(a_mpc[1])),
            mpc_status=mpc.status,
            latency_s=time.perf_counter() - t0,
            s=loc.s,
            deviation=loc.distance,
            people_in_state=n_people,
            history_restarted=restart,
            gap_s=gap,
            **record,
        )
        self._last_cmd = cmd
        self._last_tick = dataclasses.replace(
            tick,
            action=cmd.action,
            mode=mode,
            cell=-1 if cmd.cell is None else cmd.cell,
            learner_action=cmd.learner_action,
            ood=cmd.ood,
            overridden=cmd.overridden,
        )
        return cmd

    def _push_robot(
        self, t: float, pose: FloatArray, velocity: FloatArray | None, gap: float | None
    ) -> bool:
        """Add the tick's pose to the robot's history; returns whether the histories restarted.

        After a stale pose, or a gap over ``restart_gap_factor`` periods, the people's and the
        robot's histories and the MPC's warm start begin again from this pose: a state built
        across the gap would not be one the policy was trained on.
        """
        restart = self._need_restart or (
            gap is not None and gap > self.config.restart_gap_factor * self.period
        )
        if restart:
            self._forget_people()
            self.builder.reset_robot(pose)
            self.mpc.reset()
            self._need_restart = False
        else:
            if velocity is None:
                last = self._last_cmd
                velocity = np.array([last.v, last.w]) if last is not None else np.zeros(2)
            self.builder.push_robot(pose, np.clip(velocity, self._low, self._high))
        self._last_step_t = t
        self._last_pose_t = t
        return restart

    def _decide(
        self, obs: Observation, a_mpc: FloatArray, n_people: int
    ) -> tuple[str, FloatArray, dict[str, Any]]:
        """The tick's mode, its action (within the robot's limits) and the decision fields."""
        record: dict[str, Any] = {}
        if n_people == 0 and self.config.path_tracking_without_people:
            mode, action = "path_tracking_no_people", a_mpc
        else:
            mode = "policy"
            action = self._act(obs, a_mpc, record)
            if not np.all(np.isfinite(action)):
                mode, action = "fallback_mpc", a_mpc
        return mode, np.clip(action, self._low, self._high), record

    def _act(self, obs: Observation, a_mpc: FloatArray, record: dict[str, Any]) -> FloatArray:
        """The policy's action; fills ``record`` with the decision fields of :class:`Command`."""
        if self.policy_name == "mpc":
            return a_mpc
        if self.policy_name == "heuristic":
            assert self._heuristic is not None
            action = self._heuristic.act(obs)
            record["overridden"] = self._heuristic.last_decision["overridden"]
            return action
        ck = self._checkpoint
        assert ck is not None
        import torch  # already loaded with the checkpoint

        # As the trainer's choose_action (runtime/ must not import the trainer, which imports
        # the simulator): the agent's action through the one safety step.
        # tests/runtime/test_experience.py checks they agree.
        explore = self.config.explore
        step = self.data_step if explore else 0
        # inference_mode skips autograd's version bookkeeping as well: about 15% of the
        # batch-1 forward, with identical numbers.
        with torch.inference_mode():
            d = ck.agent.act(obs, explore=explore, step=step)
        action = np.asarray(d.action, dtype=np.float64)
        if d.cell >= 0:
            record["cell"] = int(d.cell)
            record["alpha"] = float(d.metrics["alpha_chosen"])
        overridden = False
        if ck.detector is not None:
            # Deterministic: the threshold at its end-of-training scale, as LearnedPolicy
            # uses; exploring: the trainer's schedule at this data step.
            progress = threshold_progress(step, self.total_steps if explore else None)
            out = self._shield.step(obs, action, d.embedding, progress, a_mpc)
            action, overridden = out.action, out.overridden
            record["ood"] = not out.in_distribution
            record["overridden"] = overridden
        if not (overridden or ck.agent.is_drmpc):
            la = np.asarray(d.learner_action, dtype=np.float64)
            record["learner_action"] = (float(la[0]), float(la[1]))
        return action

    def _at_goal(self, pose: FloatArray, loc: Localisation) -> bool:
        # The simulator's goal region: near the end point *and* in the path's last stretch,
        # so the start of a closed loop (which is also its end point) does not count.
        r = self._cfg.termination.goal_radius
        end = self._path.end_point
        near = math.hypot(float(pose[0] - end[0]), float(pose[1] - end[1])) < r
        return near and loc.s >= self._path.length - r - 1e-9

    def _forget_people(self) -> None:
        """Empty every person's history and tracker slot."""
        self.builder.reset_humans()
        self._slot_token[:] = -1
        self._slot_of.clear()

    def _push_people(self, pose: FloatArray, rows: FloatArray) -> None:
        """Map this tick's people to slots and push their positions into the builder."""
        ids = rows[:, 0].astype(np.int64)
        present = set(ids.tolist())
        for pid in [k for k in self._slot_of if k not in present]:
            self._slot_token[self._slot_of.pop(pid)] = -1
        new = [i for i, pid in enumerate(ids.tolist()) if pid not in self._slot_of]
        free = np.flatnonzero(self._slot_token < 0).tolist()
        if len(new) > len(free):
            # Not enough slots: the nearest newcomers matter most to the state.
            d2 = np.sum((rows[new, 1:3] - pose[:2]) ** 2, axis=1)
            new = [new[k] for k in np.argsort(d2, kind="stable")[: len(free)]]
        for i, slot in zip(new, free, strict=False):
            self._slot_of[int(ids[i])] = slot
            # A fresh token per occupancy: the builder restarts a slot's history when it changes.
            self._slot_token[slot] = self._next_token
            self._next_token += 1
        positions = np.zeros((self.config.max_tracked_people, 2))
        for i, pid in enumerate(ids.tolist()):
            held = self._slot_of.get(pid)
            if held is not None:
                positions[held] = rows[i, 1:3]
        occupied = self._slot_token >= 0
        visible = self.builder.visible_mask(pose, positions, occupied)
        self.builder.push_humans(positions, self._slot_token.copy(), visible)
