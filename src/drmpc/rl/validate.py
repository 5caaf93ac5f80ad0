"""What may enter a replay buffer or leave a learner: one check for every source.

Experience reaches training three ways: the simulator (trusted), the actor-learner link
(:mod:`drmpc.rl.remote`, anyone who can reach the socket) and experience logs
(:mod:`drmpc.rl.offline`, files of unknown origin). One non-finite or absurd number in a
replay buffer makes the losses NaN, and every weight learned from then on (which drive a
robot) is NaN too, so the learner and offline training check each transition with
:func:`check_transition` before it is stored; the learner also checks its weights with
:func:`first_nonfinite` before it publishes them, and checkpoints are checked the same way
when loaded (:mod:`drmpc.policy.checkpoint`).

The bounds (:class:`TransitionLimits`, from an :class:`~drmpc.rl.config.ExperimentConfig`)
are physical, and generous, so that no transition the simulator or a robot can produce is
refused:

- layout: every observation key of ``env.obs`` with its shape and dtype
  (:func:`drmpc.rl.buffer.observation_shapes`), nothing else;
- ``human_lengths``: integers in ``[0, env.obs.history]``;
- positions (``path`` x and y, ``robot_positions``, ``humans``): within
  :data:`POSITION_LIMIT` metres of the robot, the bound of the Gymnasium observation space;
- path headings (``path`` cos and sin): within ``[-1, 1]`` (plus 1e-3 for rounding);
- speeds (``robot_velocities``, ``mpc_actions``, the executed action): ``|v|`` at most
  :data:`VELOCITY_SLACK` times the robot's largest speed, ``|w|`` at most that factor times
  ``w_max`` (a robot's odometry may exceed its command limits a little);
- the stored action: the same, or for ``residual-drl`` (whose action is the correction to
  a_MPC) that factor times ``agent.residual``'s ``v_range`` and ``w_range``;
- the reward: ``|r|`` at most :func:`reward_limit` (every terminal penalty at once, path
  advancement and deviation over :data:`POSITION_LIMIT` metres, a half-turn of heading
  error, and :data:`MAX_PEOPLE` people each changing speed by twice
  :data:`HUMAN_SPEED_LIMIT` and heading by a half-turn);
- ``cell``: ``-1`` or a cell of ``agent.drmpc.cells``; ``terminated``: a boolean;
  ``outcome``: ``None`` or an episode outcome; ``info``: finite numbers, ``ood/*`` flags in
  ``[0, 1]``, any other figure within the reward limit.

Every number must be finite (NaN, infinities and float32 overflow are refused).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from drmpc.core.files import CheckpointError
from drmpc.env.config import OUTCOMES
from drmpc.policy.store import load_checkpoint

POSITION_LIMIT = 1e4
"""Metres: the largest position an observation may hold (the observation space's bound)."""

VELOCITY_SLACK = 1.5
"""Measured or stored speeds may exceed the robot's command limits by this factor."""

HUMAN_SPEED_LIMIT = 10.0
"""m/s: faster than any pedestrian (the disturbance term's bound)."""

MAX_PEOPLE = 1000
"""People whose disturbance one step's reward may count (the reward bound)."""

UNIT_SLACK = 1e-3
"""Rounding allowed on the path's heading cosines and sines."""


class InvalidTransitionError(ValueError):
    """A transition outside the physical bounds (the field, value and range are named)."""


@dataclass(frozen=True)
class TransitionLimits:
    """The bounds :func:`check_transition` applies (see the module docs).

    Attributes:
        shapes: per observation key its shape and dtype.
        history: the largest ``human_lengths`` entry.
        position: the largest ``|position|`` in metres.
        speed: the largest ``|v|`` of a measured or planned action, m/s.
        turn: the largest ``|w|``, rad/s.
        action: the largest ``(|v|, |w|)`` of the stored action.
        reward: the largest ``|reward|``.
        cells: the number of DR-MPC cells (``cell`` is ``-1`` or below it).
    """

    shapes: dict[str, tuple[tuple[int, ...], np.dtype]]
    history: int
    position: float
    speed: float
    turn: float
    action: tuple[float, float]
    reward: float
    cells: int


def reward_limit(reward: Any) -> float:
    """The largest ``|reward|`` of one step under a :class:`~drmpc.core.config.RewardConfig`."""
    terminal = sum(
        abs(float(getattr(reward, k)))
        for k in ("goal", "corridor_collision", "actuation", "human_collision")
    )
    path = (abs(reward.path_advancement) + abs(reward.deviation_xy)) * POSITION_LIMIT
    heading = abs(reward.deviation_theta) * math.pi
    people = MAX_PEOPLE * (
        abs(reward.disturbance_speed) * 2.0 * HUMAN_SPEED_LIMIT
        + abs(reward.disturbance_heading) * math.pi
    )
    return float(terminal + path + heading + people)


def transition_limits(cfg: Any) -> TransitionLimits:
    """The bounds of an :class:`~drmpc.rl.config.ExperimentConfig`'s transitions."""
    from drmpc.obs.builder import observation_shapes

    env, agent = cfg.env, cfg.agent
    r = env.robot
    speed = VELOCITY_SLACK * max(abs(r.v_min), abs(r.v_max))
    turn = VELOCITY_SLACK * abs(r.w_max)
    action = (speed, turn)
    if cfg.train.model == "residual-drl":
        res = agent.residual
        action = (VELOCITY_SLACK * abs(res.v_range), VELOCITY_SLACK * abs(res.w_range))
    return TransitionLimits(
        shapes=observation_shapes(env.obs),
        history=int(env.obs.history),
        position=POSITION_LIMIT,
        speed=speed,
        turn=turn,
        action=action,
        reward=reward_limit(env.reward),
        cells=int(agent.drmpc.cells.num_cells),
    )


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _check_range(name: str, a: np.ndarray, limit: float, unit: str) -> None:
    """Every value of ``a`` finite and within ``[-limit, limit]``."""
    if a.size == 0:
        return
    worst = float(np.abs(a).max())  # NaN when any value is NaN
    if worst <= limit:
        return
    a64 = a.astype(np.float64)
    bad = ~np.isfinite(a64)
    if bad.any():
        raise InvalidTransitionError(
            f"{name} holds {float(a64[bad][0])}: every value must be finite"
        )
    if worst > limit:
        raise InvalidTransitionError(
            f"{name} holds {_fmt(worst)}{unit}, outside [-{_fmt(limit)}, {_fmt(limit)}]{unit}"
        )


def _check_velocities(name: str, a: np.ndarray, speed: float, turn: float) -> None:
    _check_range(f"{name} v", a[..., 0], speed, " m/s")
    _check_range(f"{name} w", a[..., 1], turn, " rad/s")


def check_observation(obs: Mapping[str, Any], limits: TransitionLimits, side: str = "obs") -> None:
    """One observation: its layout, finiteness and physical bounds.

    Raises:
        InvalidTransitionError: naming ``side[key]``, the value and the allowed range.
    """
    if not isinstance(obs, Mapping):
        raise InvalidTransitionError(f"{side} must be a mapping of arrays")
    unknown = sorted(set(obs) - set(limits.shapes))
    if unknown:
        raise InvalidTransitionError(f"{side} has an unknown key {unknown[0]!r}")
    arrays = {}
    for key, (shape, dtype) in limits.shapes.items():
        if key not in obs:
            raise InvalidTransitionError(f"{side} has no {key!r}")
        a = obs[key]
        if not isinstance(a, np.ndarray):
            raise InvalidTransitionError(f"{side}[{key!r}] is a {type(a).__name__}, not an array")
        if a.shape != tuple(shape):
            raise InvalidTransitionError(
                f"{side}[{key!r}] has shape {a.shape}, the observation layout needs {tuple(shape)}"
            )
        if a.dtype != dtype:
            raise InvalidTransitionError(
                f"{side}[{key!r}] has dtype {a.dtype.name}, the observation layout needs "
                f"{np.dtype(dtype).name}"
            )
        arrays[key] = a
    lengths = arrays["human_lengths"]
    if lengths.size and (int(lengths.min()) < 0 or int(lengths.max()) > limits.history):
        worst = int(lengths.min()) if int(lengths.min()) < 0 else int(lengths.max())
        raise InvalidTransitionError(
            f"{side}['human_lengths'] holds {worst}, outside [0, {limits.history}] "
            "(env.obs.history)"
        )
    path = arrays["path"]
    _check_range(f"{side}['path'] positions", path[:, :2], limits.position, " m")
    _check_range(f"{side}['path'] headings", path[:, 2:], 1.0 + UNIT_SLACK, "")
    for key in ("robot_positions", "humans"):
        _check_range(f"{side}[{key!r}]", arrays[key], limits.position, " m")
    for key in ("robot_velocities", "mpc_actions"):
        _check_velocities(f"{side}[{key!r}]", arrays[key], limits.speed, limits.turn)


def _number(name: str, value: Any, limit: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InvalidTransitionError(f"{name} must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidTransitionError(f"{name} is {v!r}: it must be finite")
    if abs(v) > limit:
        raise InvalidTransitionError(
            f"{name} is {_fmt(v)}, outside [-{_fmt(limit)}, {_fmt(limit)}]"
        )
    return v


def check_transition(
    limits: TransitionLimits,
    obs: Mapping[str, Any],
    action: Any | None,
    reward: Any,
    next_obs: Mapping[str, Any],
    terminated: Any,
    executed_action: Any | None = None,
    cell: Any = -1,
    outcome: Any = None,
    info: Mapping[str, Any] | None = None,
) -> None:
    """Refuse a transition that no robot could have produced (see the module docs).

    Args:
        limits: the bounds (:func:`transition_limits`).
        obs: s.
        action: the stored action ``(v, w)``; ``None`` when only the executed one is known.
        reward: r.
        next_obs: s'.
        terminated: a boolean.
        executed_action: the executed ``(v, w)``, ``None`` when not given separately.
        cell: the DR-MPC cell, ``-1`` for none.
        outcome: ``None`` or an episode outcome name.
        info: per-step figures (reward terms, OOD flags).

    Raises:
        InvalidTransitionError: the first problem, naming the field, the value and the range.
    """
    check_observation(obs, limits, "obs")
    check_observation(next_obs, limits, "next_obs")
    velocity_limits = (limits.speed, limits.turn)
    for name, a, lim in (
        ("action", action, limits.action),
        ("executed_action", executed_action, velocity_limits),
    ):
        if a is None:
            continue
        arr = np.asarray(a)
        if arr.shape != (2,) or arr.dtype.kind not in "fiu":
            raise InvalidTransitionError(f"{name} must be two numbers (v, w), got {arr.shape}")
        _check_velocities(name, arr, lim[0], lim[1])
    _number("reward", reward, limits.reward)
    if not isinstance(terminated, (bool, np.bool_)):
        raise InvalidTransitionError(
            f"terminated must be true or false, got {type(terminated).__name__} {terminated!r}"
        )
    if (
        isinstance(cell, bool)
        or not isinstance(cell, (int, np.integer))
        or not (-1 <= int(cell) < limits.cells)
    ):
        raise InvalidTransitionError(f"cell is {cell!r}, outside [-1, {limits.cells - 1}]")
    if outcome is not None and outcome not in OUTCOMES:
        raise InvalidTransitionError(
            f"outcome is {str(outcome)[:40]!r}, not null or one of {', '.join(OUTCOMES)}"
        )
    for k, v in (info or {}).items():
        _number(f"info[{str(k)[:40]!r}]", v, 1.0 if str(k).startswith("ood/") else limits.reward)
        if str(k).startswith("ood/") and float(v) < 0.0:
            raise InvalidTransitionError(f"info[{k!r}] is {float(v)}, outside [0, 1]")


def first_nonfinite(state: Any, prefix: str = "") -> str | None:
    """The name of the first tensor or array of ``state`` holding NaN or an infinity.

    Walks mappings, lists and tuples; integer and boolean tensors are always finite.

    Returns:
        The entry's name (``"actor/fc.weight"``), or ``None`` when everything is finite.
    """
    if isinstance(state, torch.Tensor):
        if state.is_floating_point() or state.is_complex():
            return None if bool(torch.isfinite(state).all()) else prefix or "tensor"
        return None
    if isinstance(state, np.ndarray):
        if state.dtype.kind in "fc" and not bool(np.isfinite(state).all()):
            return prefix or "array"
        return None
    if isinstance(state, float):
        return None if math.isfinite(state) else prefix or "number"
    if isinstance(state, Mapping):
        for k, v in state.items():
            found = first_nonfinite(v, f"{prefix}/{k}" if prefix else str(k))
            if found is not None:
                return found
        return None
    if isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            found = first_nonfinite(v, f"{prefix}[{i}]")
            if found is not None:
                return found
    return None


def load_resumable(path: str | Path, kind: str) -> dict[str, Any]:
    """Load a resumable checkpoint (``checkpoint.pt``) whose networks are all finite.

    Raises:
        CheckpointError: unreadable, of another kind, or networks or optimiser state that
            hold NaN or an infinity (resuming would only spread them), naming the entry.
    """
    state = load_checkpoint(path, kind=kind)
    bad = first_nonfinite(state.get("agent", {}), "agent")
    if bad is not None:
        raise CheckpointError(
            f"checkpoint {path}: {bad} holds NaN or infinity; the run cannot resume from it "
            "(start it over, or train on from one of its finite policy snapshots)"
        )
    return state
