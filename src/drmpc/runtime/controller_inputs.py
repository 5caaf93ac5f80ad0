"""What the controller checks and resolves before it runs: configs, paths, robot inputs.

The component configs come from the caller or from the checkpoint, which must agree
(:func:`resolve_configs`); the taught path from a
:class:`~drmpc.scenario.path.ReferencePath`, points or a scenario file (:func:`make_path`);
the policy from a built-in name or a checkpoint (:func:`resolve_policy`); and every tick's
inputs are checked finite and well shaped before any state changes.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path as Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drmpc.control.mpc_config import MPCConfig
from drmpc.core.config import CrowdConfig, ObservationConfig, RobotConfig, TerminationConfig
from drmpc.core.files import CheckpointError
from drmpc.policy.checkpoint import CheckpointPolicy, load_policy_checkpoint
from drmpc.runtime.command import _MAX_ID, _SIM_ONLY_FIELDS, BUILTIN_POLICIES, ControllerConfig
from drmpc.scenario.path import ReferencePath

FloatArray = NDArray[np.float64]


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


@dataclass
class _Resolved:
    """The component configs after defaults and checkpoint adoption."""

    robot: RobotConfig
    obs: ObservationConfig
    mpc: MPCConfig
    termination: TerminationConfig
    human_radius: float
    node_spacing: float


def resolve_configs(c: ControllerConfig, ckpt: CheckpointPolicy | None) -> _Resolved:
    """The component configs: the caller's, else the checkpoint's (checked to agree)."""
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


def make_path(
    path: ReferencePath | ArrayLike | str | os.PathLike[str],
    corridor_width: float | None,
    spacing: float,
) -> tuple[ReferencePath, float]:
    """The taught path and the corridor width from a ReferencePath, points or a scenario file."""
    width = corridor_width
    if isinstance(path, ReferencePath):
        if abs(path.node_spacing - spacing) > 1e-12:
            raise ValueError(
                f"path was built with node_spacing {path.node_spacing}, but the state needs "
                f"{spacing}: build it with ReferencePath(points, node_spacing={spacing})"
            )
        out = path
    elif isinstance(path, (str, os.PathLike)):
        from drmpc.scenario.spec import load_scenario

        scenario = load_scenario(path)
        out = scenario.legs[0].path(spacing)
        if width is None:
            width = scenario.corridor_width
    else:
        out = ReferencePath(np.asarray(path, dtype=np.float64), closed=False, node_spacing=spacing)
    if width is None:
        from drmpc.scenario.spec import PAPER_CORRIDOR_WIDTH

        width = PAPER_CORRIDOR_WIDTH
    width = float(width)
    if not (math.isfinite(width) and width > 0):
        raise ValueError(f"corridor_width must be a positive number, got {corridor_width!r}")
    return out, width


def resolve_policy(
    policy: str | os.PathLike[str], c: ControllerConfig
) -> tuple[str, CheckpointPolicy | None]:
    """The controller's policy name and, for a checkpoint, the loaded policy.

    Applies the config's checkpoint settings: torch's thread count before loading, the
    exploring stream's seed and the compiled inference.

    Raises:
        ValueError: an unknown policy name, or ``explore`` without a checkpoint.
        CheckpointError: an unusable checkpoint.
        RuntimeError: the actor's compilation failed (the first line of its error is kept).
    """
    spec = os.fspath(policy) if isinstance(policy, (str, os.PathLike)) else policy
    checkpoint: CheckpointPolicy | None = None
    if spec in BUILTIN_POLICIES:
        name = str(spec)
    elif isinstance(spec, str) and Path(spec).is_file():
        if c.torch_threads is not None:
            import torch

            torch.set_num_threads(c.torch_threads)
        checkpoint = load_checkpoint_policy(spec, c.device)
        name = spec
    else:
        raise ValueError(
            f"unknown policy {spec!r}: use one of {', '.join(BUILTIN_POLICIES)} "
            "or the path of a checkpoint written by 'drmpc train'"
        )
    if c.explore and checkpoint is None:
        raise ValueError(
            f"ControllerConfig.explore needs a checkpoint policy; {name!r} "
            "has no stochastic policy to sample"
        )
    if c.explore:
        assert checkpoint is not None
        # Our own stream: the exploring actions depend on explore_seed only.
        checkpoint.agent.act_generator.manual_seed(c.explore_seed)
    if c.compile and checkpoint is not None:
        try:
            checkpoint.agent.compile_inference()
        except Exception as exc:  # inductor's errors are long; keep the first line
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise RuntimeError(
                f"compiling the actor of {spec!r} failed ({type(exc).__name__}: {first}); "
                "build the controller with ControllerConfig(compile=False)"
            ) from exc
    return name, checkpoint
