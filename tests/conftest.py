"""Fixtures shared by the whole suite; shared constants and helpers are in ``tests/support/``.

The trained runs here are tiny and seeded, and are built once per session: tests never read
the committed research outputs under ``results/``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer
from drmpc.safety.ood import OODConfig
from support.agents import TINY_AGENT
from support.scenes import TINY_SCENE


@dataclasses.dataclass(frozen=True)
class TrainedRun:
    """A finished run: the configuration it was trained with and its ``final.pt``."""

    cfg: ExperimentConfig
    final: Path


def _train(root: Path, cfg: ExperimentConfig) -> TrainedRun:
    return TrainedRun(cfg, Trainer(cfg, root / cfg.train.model, progress=False).run())


def _tiny_train(model: str, steps: int) -> TrainConfig:
    """A few seconds of training: tiny batches, few warm-up steps, one thread, seed 0."""
    return TrainConfig(
        model=model,
        steps=steps,
        seed=0,
        scenario=TINY_SCENE,
        batch_size=8,
        warmup_steps=10,
        checkpoint_every=steps,
        log_every=10,
        window=10,
        tensorboard=False,
        threads=1,
    )


@pytest.fixture(scope="session")
def tiny_ood_run(tmp_path_factory: pytest.TempPathFactory) -> TrainedRun:
    """A ``dr-mpc-ood`` run whose OOD index was refitted during training (at 25 and 50).

    K is 10 so that the index holds K-th neighbours.
    """
    cfg = ExperimentConfig(
        train=_tiny_train("dr-mpc-ood", 60), ood=OODConfig(k=10, refit_every=25), agent=TINY_AGENT
    )
    return _train(tmp_path_factory.mktemp("tiny-runs"), cfg)


@pytest.fixture(scope="session")
def tiny_plain_run(tmp_path_factory: pytest.TempPathFactory) -> TrainedRun:
    """A ``dr-mpc`` run (no OOD detector), as short as training allows."""
    cfg = ExperimentConfig(train=_tiny_train("dr-mpc", 20), agent=TINY_AGENT)
    return _train(tmp_path_factory.mktemp("tiny-runs"), cfg)
