"""The controller's settings and output: :class:`ControllerConfig`, :class:`Command`, modes."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from drmpc.control.mpc_config import MPCConfig
from drmpc.core.config import ObservationConfig, RobotConfig, TerminationConfig

if TYPE_CHECKING:
    pass


MODES: tuple[str, ...] = (
    "policy",
    "path_tracking_no_people",
    "fallback_mpc",
    "holding_missing_pose",
    "repeated_early_tick",
    "stopped_stale_pose",
    "stopped_goal_reached",
)
"""Every value of :attr:`Command.mode` (docs/runtime.md says when each happens)."""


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
