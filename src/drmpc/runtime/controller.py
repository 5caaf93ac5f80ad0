"""A robot-agnostic real-time DR-MPC controller: one call per control tick, (v, w) out.

The paper's robot (Section VII) localises on a taught path with Teach and Repeat, tracks
people with a LiDAR detector and Norfair, and decides every 0.2 s. :class:`Controller` is the
decision part of such a system, free of any middleware: a ROS 2 node (or any loop) calls
:meth:`Controller.tick` with the latest pose, velocity and tracked people and sends the
returned :class:`Command` to the base. Everything the DR-MPC state needs is kept here:

* the robot's history (past poses and executed (v, w)) and one history per tracked person,
  in an :class:`~drmpc.obs.builder.ObservationBuilder` (the simulator's own builder, so the
  state is built exactly as in training);
* the arclength on the taught path, localised every tick with the previous arclength as the
  search hint (so a path that passes close to itself never makes the estimate jump);
* the MPC path tracker and its warm start (a_MPC and the first plan actions of the state).

Policies: ``"mpc"`` executes a_MPC; ``"heuristic"`` executes a_MPC when it passes the CVMM
check and the heuristic's backup action otherwise (the paper's heuristic baseline); a
checkpoint written by ``drmpc train`` runs its actor deterministically, and a ``dr-mpc-ood``
checkpoint also its OOD detector with the CVMM safety filter, as
:class:`drmpc.policy.checkpoint.LearnedPolicy` does in simulation (threshold at its
end-of-training scale). With ``ControllerConfig.explore`` the actor samples its action
instead, as in training (:func:`drmpc.rl.trainer.choose_action`: the exploring action goes
through the same OOD + CVMM pipeline, the threshold at the scale of
:attr:`Controller.data_step`), for learning on the robot (:mod:`drmpc.runtime.learning`).
The checkpoint is loaded without a simulator: its saved config gives the observation layout,
robot, MPC, human radius and raise margins, and a configuration the caller sets explicitly
must agree with it (:class:`CheckpointError` names the fields).

Inputs of :meth:`Controller.tick`
    ``t`` is the tick time in seconds on any monotonic clock; it must increase strictly from
    tick to tick (``ValueError`` otherwise; :meth:`Controller.reset` starts a new timeline).
    ``pose`` is ``(x, y, theta)`` in the path's frame at time ``t`` (theta need not be
    wrapped), or ``None`` when no new localisation arrived. ``velocity`` is the measured
    ``(v, w)``, the command the base executed over the last period (the state's "past
    executed (v, w)"), clipped to the robot's bounds before it enters the history; ``None``
    uses the last command issued. ``people`` is a sequence of ``(id, x, y)`` or an ``(n, 3)``
    array of tracked people in the world frame (ids integers, unique; empty or ``None``: no
    people); ``people_stamp`` is the time the people were observed (``None``: ``t``). Anything
    non-finite or of the wrong shape raises ``ValueError`` naming the input, before any state
    changes: the caller should then command a stop itself (a ROS node would catch it, log it
    and publish zero velocity).

What a tick does (``Command.mode`` records which branch ran)
    1. The goal was reached earlier (latched until :meth:`reset` or :meth:`set_path`):
       stop, ``"stopped_goal_reached"``.
    2. ``pose is None``: if the last pose a decision step used is older than
       ``pose_timeout`` (or none ever came) stop, ``"stopped_stale_pose"``, and restart the
       histories at the next pose (the robot stood still meanwhile, so the old history no
       longer describes the last periods); otherwise repeat the last command,
       ``"holding_missing_pose"``, with histories untouched.
    3. The tick came sooner than ``early_tick_factor * period`` after the last one that
       advanced the histories (a double callback, a burst of messages): repeat the last
       command, ``"repeated_early_tick"``; the state keeps one entry per period.
    4. Otherwise one decision step, as one simulator step: the histories are advanced (or
       restarted, below), the pose is localised, people are mapped to slots, the MPC is
       solved, the state is built and the policy acts. With no person in the state and
       ``path_tracking_without_people`` set, a_MPC is executed without the policy,
       ``"path_tracking_no_people"`` (what the paper's robot learned to do in human-free
       areas). Otherwise ``"policy"``. A non-finite policy output falls back to a_MPC,
       ``"fallback_mpc"``. Reaching the goal region (within ``goal_radius`` of the path's end,
       in its last ``goal_radius`` of arclength) stops, ``"stopped_goal_reached"`` (the
       state is still built, as the terminal s' of the last transition).
    Every decision step is recorded in :attr:`Controller.last_tick` (an
    :class:`~drmpc.runtime.experience.Tick`), from which
    :class:`~drmpc.runtime.experience.TransitionBuilder` makes transitions.

Timing
    The state's histories hold one entry per tick, and the network was trained with one
    entry per ``robot.dt``. Ticks may jitter: a gap up to ``restart_gap_factor * period``
    since the last decision step is one step (one missed tick leaves one longer interval in
    the history). A longer gap restarts the histories, as an episode start in the simulator:
    the robot's past positions all at the current pose with zero past velocities, every
    person's history empty (one entry after this tick), the MPC warm start dropped; the
    command then has ``history_restarted`` set. The arclength hint survives a restart; after
    moving the robot by hand call :meth:`Controller.reset` (optionally with a hint).

People
    People whose stamp is older than ``people_timeout`` are dropped: they leave the state and
    their slots are freed; with nobody left the controller tracks the path. Positions are used
    as given, not extrapolated to ``t`` (the state has no velocities; the real robot's
    detection latency is part of what it learned). Each tracked id holds one of
    ``max_tracked_people`` slots; a new id takes the lowest free slot and starts a fresh
    history; an id absent from a tick's people frees its slot, so a returning id starts over.
    When more new ids arrive than slots are free, the nearest get them and the rest are
    ignored this tick. The observation config's sensor range and field of view apply as in
    simulation (people outside keep their slot but restart their history), and the nearest
    ``max_humans`` enter the state.

Fed the simulator's inputs (its pose, its executed velocity, its humans with their slot
as id, ``t = k * dt``), the controller builds the environment's state bit for bit and
returns the action the simulator-side policy takes (``tests/runtime/test_controller.py``).

Commands are clipped to ``[v_min, v_max] x [-w_max, w_max]``; a stop is ``(0, 0)`` even
when ``v_min > 0``. The controller is not thread-safe (one per robot, called from one thread)
and does not set torch's thread count unless ``torch_threads`` says so.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drmpc.control.mpc import MPCConfig, MPCTracker
from drmpc.obs.builder import Observation, ObservationBuilder
from drmpc.policy.checkpoint import CheckpointPolicy, apply_policy_weights, load_policy_checkpoint
from drmpc.rl.io import CheckpointError
from drmpc.runtime.experience import Tick
from drmpc.safety.heuristic import HeuristicPolicy
from drmpc.safety.ood import KNNOODDetector
from drmpc.safety.shield import SafetyShield, make_heuristic, threshold_progress
from drmpc.scenario.path import Localisation, Path
from drmpc.sim.config import CrowdConfig, ObservationConfig, RobotConfig, TerminationConfig

if TYPE_CHECKING:
    from drmpc.runtime.streaming import PolicyWeights

FloatArray = NDArray[np.float64]

__all__ = [
    "MODES",
    "CheckpointError",
    "CheckpointPolicy",
    "Command",
    "Controller",
    "ControllerConfig",
    "load_checkpoint_policy",
]

MODES: tuple[str, ...] = (
    "policy",
    "path_tracking_no_people",
    "fallback_mpc",
    "holding_missing_pose",
    "repeated_early_tick",
    "stopped_stale_pose",
    "stopped_goal_reached",
)
"""Every value of :attr:`Command.mode` (see the module docstring for when each happens)."""

BUILTIN_POLICIES: tuple[str, ...] = ("mpc", "heuristic")
"""Policy names :class:`Controller` accepts besides a checkpoint file."""

# Fields that only describe the simulator's artificial realism ("Sim Model Adjusted"): on a
# real robot the delays are the robot's own, so they are neither compared with a checkpoint
# nor adopted from it.
_SIM_ONLY_FIELDS = {"obs": ("observation_delay_steps",), "robot": ("action_delay_steps",)}

# Ids are stored in float64 arrays; beyond 2**53 they would no longer be exact integers.
_MAX_ID = 2.0**53


@dataclass(frozen=True)
class ControllerConfig:
    """Timeouts, timing and the component configs of a :class:`Controller`.

    Fields left ``None`` are taken from the checkpoint's saved config when the policy is a
    checkpoint, else from the package defaults; a field set explicitly must agree with the
    checkpoint for ``obs``, ``robot`` and ``node_spacing`` (the network's input depends on
    them).

    Attributes:
        pose_timeout: seconds without a new pose after which the robot is stopped (0.5 s:
            2.5 periods of the paper's robot). Within it a missing pose repeats the last
            command.
        people_timeout: people observed longer ago than this many seconds are dropped from
            the state (0.5 s: five LiDAR frames at the paper's 10 Hz).
        period: expected tick period in seconds; ``None``: ``robot.dt`` (the simulator's
            0.25 s; the paper's real robot decided every 0.2 s). Set ``robot.dt`` (and
            ``mpc.dt``) to the real period for a policy trained at it.
        early_tick_factor: a tick sooner than this fraction of ``period`` after the last
            decision step repeats the last command instead of advancing the histories (0.5).
        restart_gap_factor: a gap longer than this many periods since the last decision step
            restarts the histories (2.5: one missed tick is tolerated, two are not).
        max_future_stamp: a ``people_stamp`` later than ``t`` by more than this many seconds is
            rejected as a clock mismatch; smaller leads count as age 0 (0.1 s).
        path_tracking_without_people: with no person in the state, execute a_MPC instead of
            the policy (True; the paper's robot switched to MPC path tracking in human-free
            areas). False runs the policy on every state, as the simulator does.
        stop_at_goal: stop (and stay stopped until reset) once in the goal region (True).
        max_tracked_people: tracker slots, i.e. people with a history at once (64).
        robot: robot bounds, radius and step; ``None``: the checkpoint's or the default.
        obs: state layout; ``None``: the checkpoint's (without its simulated observation
            delay) or the default.
        mpc: the MPC tracker; ``None``: the checkpoint's or the default.
        termination: goal radius and the safety margins of the CVMM check; ``None``: the
            checkpoint's or the default.
        human_radius: person radius in metres for the CVMM check; ``None``: the checkpoint's
            crowd radius or the default (0.3).
        node_spacing: path node spacing in metres; ``None``: the checkpoint's or 0.2 (ref).
            The state's path nodes depend on it, so a :class:`Path` passed to the controller
            must have been built with it.
        device: torch device of a checkpoint's actor ("cpu").
        explore: sample the actor's stochastic policy (cell from the categorical, alpha with
            the scheduled exploration noise; the tanh Gaussian for the baselines) instead of
            its deterministic mode, as in training (False; a checkpoint policy only). The OOD
            threshold then follows :attr:`Controller.data_step`, as the trainer's does.
        explore_seed: seeds the action sampling of ``explore`` (0).
        torch_threads: if set, ``torch.set_num_threads`` (process-wide) when a checkpoint is
            loaded; ``None`` leaves torch's setting alone.
        compile: compile the checkpoint actor's deterministic forward pass with
            ``torch.compile`` when the controller is built (:mod:`drmpc.policy.compiled`;
            ours, False). It cuts the actor's forward to about a third (1.68 -> 0.61 ms
            measured), costs tens of seconds at construction and needs a C++ compiler. Not
            with ``explore``.
    """

    pose_timeout: float = 0.5
    people_timeout: float = 0.5
    period: float | None = None
    early_tick_factor: float = 0.5
    restart_gap_factor: float = 2.5
    max_future_stamp: float = 0.1
    path_tracking_without_people: bool = True
    stop_at_goal: bool = True
    max_tracked_people: int = 64
    robot: RobotConfig | None = None
    obs: ObservationConfig | None = None
    mpc: MPCConfig | None = None
    termination: TerminationConfig | None = None
    human_radius: float | None = None
    node_spacing: float | None = None
    device: str = "cpu"
    explore: bool = False
    explore_seed: int = 0
    torch_threads: int | None = None
    compile: bool = False

    def __post_init__(self) -> None:
        for name in ("pose_timeout", "people_timeout"):
            _require(getattr(self, name) > 0, name, getattr(self, name), "a positive number")
        if self.period is not None:
            _require(self.period > 0, "period", self.period, "positive or None")
        _require(
            0.0 <= self.early_tick_factor < 1.0,
            "early_tick_factor",
            self.early_tick_factor,
            "in [0, 1)",
        )
        _require(
            self.restart_gap_factor > 1.0,
            "restart_gap_factor",
            self.restart_gap_factor,
            "greater than 1",
        )
        _require(
            self.max_future_stamp >= 0, "max_future_stamp", self.max_future_stamp, "at least 0"
        )
        _require(
            self.max_tracked_people >= 1,
            "max_tracked_people",
            self.max_tracked_people,
            "at least 1",
        )
        for name in ("human_radius", "node_spacing"):
            v = getattr(self, name)
            if v is not None:
                _require(v > 0, name, v, "positive or None")
        if self.torch_threads is not None:
            _require(self.torch_threads >= 1, "torch_threads", self.torch_threads, ">= 1")
        _require(
            not (self.compile and self.explore),
            "compile",
            self.compile,
            "False with explore=True (only the deterministic policy is compiled)",
        )


def _require(ok: bool, name: str, value: Any, what: str) -> None:
    # NaN fails every comparison above, so it lands here too.
    if not ok or (isinstance(value, float) and not math.isfinite(value)):
        raise ValueError(f"ControllerConfig.{name} must be {what}, got {value!r}")


@dataclass(frozen=True)
class Command:
    """What one tick decided: the velocity command and a record of how it was chosen.

    Attributes:
        v: linear velocity command in m/s.
        w: angular velocity command in rad/s.
        mode: which branch of the tick produced it (one of :data:`MODES`).
        t: the tick's time.
        ood: the state was out of distribution (``dr-mpc-ood`` checkpoints only, else
            ``None``).
        overridden: the CVMM safety filter replaced the proposed action (``heuristic`` and
            ``dr-mpc-ood``; ``None`` where no filter ran).
        alpha: the DR-MPC actor's alpha of the chosen cell (0: a_MPC), else ``None``.
        cell: the DR-MPC actor's chosen cell, else ``None``.
        a_mpc: the MPC action of the state, ``None`` where no state was built.
        mpc_status: the MPC solve's status (``"converged"``, ``"iteration_limit"``,
            ``"fallback:..."``), ``None`` where it did not run.
        latency_s: wall time of the tick in seconds.
        s: arclength on the path after this tick's localisation; for a tick without a
            pose, the last estimate (``None`` before the first pose).
        deviation: distance from the path in metres, ``None`` where this tick had no pose.
        people_in_state: people in the state (the nearest visible, at most ``max_humans``).
        history_restarted: the histories were restarted this tick (first tick, long gap,
            after a stale-pose stop).
        gap_s: seconds since the last decision step, ``None`` on the first.
        learner_action: what a learner stores instead of the executed (v, w): the baselines'
            own action (residual DRL's correction) when no filter replaced it; ``None``: the
            executed action is stored (DR-MPC, an override, no network), as
            :func:`drmpc.rl.trainer.stored_action` decides.

    Repeated commands (``"holding_missing_pose"``, ``"repeated_early_tick"``) carry the
    decision record of the command they repeat, with this tick's ``mode``, ``t``,
    ``latency_s`` and ``gap_s``.
    """

    v: float
    w: float
    mode: str
    t: float
    ood: bool | None = None
    overridden: bool | None = None
    alpha: float | None = None
    cell: int | None = None
    a_mpc: tuple[float, float] | None = None
    mpc_status: str | None = None
    latency_s: float = 0.0
    s: float | None = None
    deviation: float | None = None
    people_in_state: int = 0
    history_restarted: bool = False
    gap_s: float | None = None
    learner_action: tuple[float, float] | None = None

    @property
    def action(self) -> tuple[float, float]:
        """``(v, w)``."""
        return (self.v, self.w)


# ------------------------------------------------------------------------ checkpoint loading


def load_checkpoint_policy(path: str | os.PathLike[str], device: str = "cpu") -> CheckpointPolicy:
    """Load a policy checkpoint written by ``drmpc train`` (no simulator needed).

    A thin name for :func:`drmpc.policy.checkpoint.load_policy_checkpoint`, the loader that
    ``simulate`` and ``evaluate`` use too (``weights_only``: nothing in the file executes).

    Args:
        path: the checkpoint file.
        device: torch device for the actor.

    Returns:
        The loaded :class:`CheckpointPolicy`.

    Raises:
        CheckpointError: missing, corrupt, not a policy checkpoint, an unknown model, an
            unusable config, or weights that do not fit the network.
    """
    return load_policy_checkpoint(path, device)


def _check_matches(path: str, part: str, trained: Any, here: Any) -> None:
    """Raise :class:`CheckpointError` naming every field where ``here`` differs."""
    skip = _SIM_ONLY_FIELDS.get(part, ())
    a, b = dataclasses.asdict(trained), dataclasses.asdict(here)
    diff = [
        f"{k} (checkpoint {a[k]!r}, controller {b[k]!r})"
        for k in a
        if k not in skip and a[k] != b[k]
    ]
    if diff:
        raise CheckpointError(
            f"checkpoint {path} was trained with a different {part} config: {'; '.join(diff)}"
        )


# ------------------------------------------------------------------------ the controller


@dataclass
class _Resolved:
    """The component configs after defaults and checkpoint adoption."""

    robot: RobotConfig
    obs: ObservationConfig
    mpc: MPCConfig
    termination: TerminationConfig
    human_radius: float
    node_spacing: float


class Controller:
    """DR-MPC (or a baseline) as a tick function for a real robot.

    Args:
        policy: ``"mpc"``, ``"heuristic"`` or the path of a checkpoint written by
            ``drmpc train``.
        path: the taught path: a :class:`~drmpc.scenario.path.Path`, an ``(n, 2)`` polyline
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
        path: Path | ArrayLike | str | os.PathLike[str],
        corridor_width: float | None = None,
        config: ControllerConfig | None = None,
    ):
        self.config = config if config is not None else ControllerConfig()
        c = self.config
        spec = os.fspath(policy) if isinstance(policy, (str, os.PathLike)) else policy
        self._checkpoint: CheckpointPolicy | None = None
        if spec in BUILTIN_POLICIES:
            self.policy_name = str(spec)
        elif isinstance(spec, str) and FsPath(spec).is_file():
            if c.torch_threads is not None:
                import torch

                torch.set_num_threads(c.torch_threads)
            self._checkpoint = load_checkpoint_policy(spec, c.device)
            self.policy_name = spec
        else:
            raise ValueError(
                f"unknown policy {spec!r}: use one of {', '.join(BUILTIN_POLICIES)} "
                "or the path of a checkpoint written by 'drmpc train'"
            )
        if c.explore and self._checkpoint is None:
            raise ValueError(
                f"ControllerConfig.explore needs a checkpoint policy; {self.policy_name!r} "
                "has no stochastic policy to sample"
            )
        if c.explore:
            assert self._checkpoint is not None
            # Our own stream: the exploring actions depend on explore_seed only.
            self._checkpoint.agent.act_generator.manual_seed(c.explore_seed)
        if c.compile and self._checkpoint is not None:
            try:
                self._checkpoint.agent.compile_inference()
            except Exception as exc:  # inductor's errors are long; keep the first line
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                raise RuntimeError(
                    f"compiling the actor of {spec!r} failed ({type(exc).__name__}: {first}); "
                    "build the controller with ControllerConfig(compile=False)"
                ) from exc
        self.data_step = 0
        """Data step of the exploration schedule and the OOD threshold (``explore`` only)."""
        self.total_steps: int | None = None
        """Data steps of the training run the threshold schedule spans (``None``: its end)."""
        self._cfg = self._resolve(c, self._checkpoint)
        r = self._cfg.robot
        self.period = c.period if c.period is not None else r.dt
        self._low = np.array([r.v_min, -r.w_max])
        self._high = np.array([r.v_max, r.w_max])
        self.mpc = MPCTracker(self._cfg.mpc, r)
        self.builder = ObservationBuilder(self._cfg.obs, r, c.max_tracked_people)
        self._path, self._corridor_width = self._make_path(path, corridor_width)
        self._heuristic = self._make_heuristic()
        self._slot_token = np.full(c.max_tracked_people, -1, dtype=np.int64)
        self._slot_of: dict[int, int] = {}
        self._next_token = 0
        self._weights_version: int | None = None
        self.reset()

    # ------------------------------------------------------------------ properties
    @property
    def path(self) -> Path:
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
        self.builder.reset_humans()
        self._slot_token[:] = -1
        self._slot_of.clear()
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
        path: Path | ArrayLike | str | os.PathLike[str],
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
        self._path, self._corridor_width = self._make_path(path, width)
        self._heuristic = self._make_heuristic()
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
    @staticmethod
    def _resolve(c: ControllerConfig, ckpt: CheckpointPolicy | None) -> _Resolved:
        if ckpt is None:
            return _Resolved(
                robot=c.robot or RobotConfig(),
                obs=c.obs or ObservationConfig(),
                mpc=c.mpc or MPCConfig(),
                termination=c.termination or TerminationConfig(),
                human_radius=c.human_radius if c.human_radius is not None else CrowdConfig().radius,
                node_spacing=c.node_spacing if c.node_spacing is not None else 0.2,
            )
        if c.obs is not None:
            _check_matches(ckpt.path, "obs", ckpt.obs, c.obs)
        if c.robot is not None:
            _check_matches(ckpt.path, "robot", ckpt.robot, c.robot)
        if c.node_spacing is not None and c.node_spacing != ckpt.node_spacing:
            raise CheckpointError(
                f"checkpoint {ckpt.path} was trained with a different node_spacing "
                f"(checkpoint {ckpt.node_spacing!r}, controller {c.node_spacing!r})"
            )
        return _Resolved(
            robot=c.robot or dataclasses.replace(ckpt.robot, action_delay_steps=0),
            obs=c.obs or dataclasses.replace(ckpt.obs, observation_delay_steps=0),
            mpc=c.mpc or ckpt.mpc,
            termination=c.termination or ckpt.termination,
            human_radius=c.human_radius if c.human_radius is not None else ckpt.human_radius,
            node_spacing=ckpt.node_spacing,
        )

    def _make_path(
        self, path: Path | ArrayLike | str | os.PathLike[str], corridor_width: float | None
    ) -> tuple[Path, float]:
        spacing = self._cfg.node_spacing
        width = corridor_width
        if isinstance(path, Path):
            if abs(path.node_spacing - spacing) > 1e-12:
                raise ValueError(
                    f"path was built with node_spacing {path.node_spacing}, but the state needs "
                    f"{spacing}: build it with Path(points, node_spacing={spacing})"
                )
            out = path
        elif isinstance(path, (str, os.PathLike)):
            from drmpc.scenario.spec import load_scenario

            scenario = load_scenario(path)
            out = scenario.legs[0].path(spacing)
            if width is None:
                width = scenario.corridor_width
        else:
            out = Path(np.asarray(path, dtype=np.float64), closed=False, node_spacing=spacing)
        if width is None:
            from drmpc.scenario.spec import PAPER_CORRIDOR_WIDTH

            width = PAPER_CORRIDOR_WIDTH
        width = float(width)
        if not (math.isfinite(width) and width > 0):
            raise ValueError(f"corridor_width must be a positive number, got {corridor_width!r}")
        return out, width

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
        restart = self._need_restart or (
            gap is not None and gap > c.restart_gap_factor * self.period
        )
        if restart:
            self.builder.reset_humans()
            self._slot_token[:] = -1
            self._slot_of.clear()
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

        record: dict[str, Any] = {}
        if n_people == 0 and c.path_tracking_without_people:
            mode, action = "path_tracking_no_people", a_mpc
        else:
            mode = "policy"
            action = self._act(obs, a_mpc, record)
            if not np.all(np.isfinite(action)):
                mode, action = "fallback_mpc", a_mpc
        action = np.clip(action, self._low, self._high)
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

    def _act(self, obs: Observation, a_mpc: FloatArray, record: dict[str, Any]) -> FloatArray:
        """The policy's action; fills ``record`` with the decision fields of :class:`Command`."""
        if self.policy_name == "mpc":
            return a_mpc
        if self.policy_name == "heuristic":
            assert self._heuristic is not None
            action, overridden = self._heuristic.safety_filter(obs, a_mpc, a_mpc)
            record["overridden"] = overridden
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
            out = SafetyShield(ck.detector, self._heuristic).step(
                obs, action, d.embedding, progress, a_mpc
            )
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


# ------------------------------------------------------------------------ input checks


def _finite_scalar(value: Any, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x


def _finite_vector(value: Any, n: int, name: str, what: str) -> FloatArray:
    try:
        a = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {what}, got {value!r}") from None
    if a.shape != (n,):
        raise ValueError(f"{name} must be {what}, got shape {np.shape(value)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def _people_rows(people: Any) -> FloatArray:
    """Validate people to an ``(n, 3)`` float array of (id, x, y) rows."""
    if people is None:
        return np.zeros((0, 3))
    try:
        a = np.asarray(people, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            "people must be a sequence of (id, x, y) or an (n, 3) array of numbers"
        ) from None
    if a.size == 0:
        return np.zeros((0, 3))
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"people must be (id, x, y) rows, an (n, 3) array; got shape {a.shape}")
    bad = ~np.all(np.isfinite(a), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"people row {i} is not finite: {a[i].tolist()}")
    ids = a[:, 0]
    frac = (ids != np.round(ids)) | (np.abs(ids) >= _MAX_ID)
    if frac.any():
        i = int(np.flatnonzero(frac)[0])
        raise ValueError(f"people row {i}: id must be an integer, got {ids[i]!r}")
    uniq, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        raise ValueError(
            f"people ids must be unique; repeated: {uniq[counts > 1].astype(int).tolist()}"
        )
    return a
