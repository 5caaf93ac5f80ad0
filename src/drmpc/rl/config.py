"""The configuration of a training run: the loop's settings and the whole experiment.

Kept apart from :mod:`drmpc.rl.trainer` so that the grid, the command line and the offline
and actor-learner trainers can read and check a config without importing the training loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import ClassVar

import torch

from drmpc.core.bounds import Bound, check_bounds, non_negative, positive
from drmpc.core.names import MODELS
from drmpc.core.threads import MAX_THREADS, physical_memory
from drmpc.env.config import EnvConfig
from drmpc.rl.agents import AgentConfig
from drmpc.rl.buffer import buffer_bytes
from drmpc.rl.transitions import EPISODE_ENDS
from drmpc.safety.ood import OODConfig


@dataclass(frozen=True)
class TrainConfig:
    """The training loop.

    Attributes:
        model: ``dr-mpc``, ``dr-mpc-ood`` (with the OOD + CVMM pipeline), ``drl`` (naive DRL)
            or ``residual-drl`` (paper Section VI-B).
        steps: data steps (paper: 37,500, about 2.5 hours of experience at 0.25 s).
        seed: seeds the simulator, the networks and the replay sampling.
        scenario: built-in scenario name or scenario file to train on (paper: the cycle of
            four paths, ``paper``).
        batch_size: transitions per update (ref: 200).
        updates_per_step: updates per data step (ref: 2).
        warmup_steps: data steps collected before the first update (ref: 100).
        buffer_capacity: replay capacity (ref: 37,500, so nothing is evicted).
        checkpoint_every: data steps between resumable checkpoints and policy snapshots
            (not in the paper; 2,500).
        checkpoint_minutes: also write the resumable checkpoint when this many minutes have
            passed since the last one (0: off; 10), so a kill loses little of a slow run.
        window: steps of the rolling outcome counts and rewards (ref: 500).
        log_every: data steps between metric records (250, so each window is logged twice).
        device: torch device for the networks (``cpu``; ``cuda`` when available).
        threads: torch intra-op threads; ``0`` is auto
            (:data:`drmpc.core.threads.AUTO_TORCH_THREADS`, one: a second thread gains little
            at the paper's sizes and collapses beside other programs).
        tensorboard: also write TensorBoard event files.
        episode_ends: what an episode's end means to the learner. ``terminal`` (the paper's
            and the reference code's MDP): a raise or the goal is terminal, its return stops
            there; ``continue``: the task is continuous, so every end is a transition into
            the soft-reset state and the learner bootstraps through it. With ``terminal``,
            discount 0.95 and the dense disturbance term, ending the return with a -15 or -10
            raise is worth more than carrying on in about a fifth of MPC's states
            (``drmpc.eval.termination`` measures it), which is what the learner finds.
    """

    model: str = "dr-mpc"
    steps: int = 37_500
    seed: int = 0
    scenario: str = "paper"
    batch_size: int = 200
    updates_per_step: int = 2
    warmup_steps: int = 100
    buffer_capacity: int = 37_500
    checkpoint_every: int = 2_500
    checkpoint_minutes: float = 10.0
    window: int = 500
    log_every: int = 250
    device: str = "cpu"
    threads: int = 0
    tensorboard: bool = True
    episode_ends: str = "terminal"

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "steps": positive(1_000_000_000, integer=True),
        "seed": non_negative(2**32 - 1, integer=True),
        "batch_size": positive(1_000_000, integer=True),
        "updates_per_step": non_negative(1000, integer=True),
        "warmup_steps": non_negative(1_000_000_000, integer=True),
        "buffer_capacity": positive(100_000_000, integer=True),
        "checkpoint_every": positive(1_000_000_000, integer=True),
        "checkpoint_minutes": non_negative(1e6),
        "window": positive(10_000_000, integer=True),
        "log_every": positive(1_000_000_000, integer=True),
        "threads": non_negative(MAX_THREADS, integer=True),
    }

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything a training run depends on; saved as ``config.json`` beside its outputs.

    Attributes:
        train: the training loop.
        env: the simulator.
        agent: the networks and the learner.
        ood: OOD detection (used by ``dr-mpc-ood``).
    """

    train: TrainConfig = field(default_factory=TrainConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    ood: OODConfig = field(default_factory=OODConfig)


def validate(cfg: ExperimentConfig) -> None:
    """Reject settings that cannot run, naming the field."""
    t = cfg.train
    if t.model not in MODELS:
        raise ValueError(f"unknown model {t.model!r}: use one of {', '.join(MODELS)}")
    if t.episode_ends not in EPISODE_ENDS:
        raise ValueError(
            f"train.episode_ends must be one of {', '.join(EPISODE_ENDS)}, got {t.episode_ends!r}"
        )
    need, have = buffer_bytes(cfg.env.obs, t.buffer_capacity), physical_memory()
    if have and need > have:
        raise ValueError(
            f"train.buffer_capacity = {t.buffer_capacity:,} transitions of this observation "
            f"layout (env.obs) need "
            f"{need / 2**30:.1f} GiB, more than this machine's {have / 2**30:.1f} GiB of memory"
        )
    if t.device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"train.device is {t.device!r} but no CUDA device is available")
