"""A run killed after a mid-episode checkpoint and resumed equals the uninterrupted run.

Every metric record (but the wall-clock ``time/*`` ones), every tensor of ``final.pt`` and
every entry of the last training state (networks, optimisers, buffer, simulator snapshot,
random states; but wall-clock solve times and the machine description) is compared bit for
bit.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from drmpc.core.files import read_metrics
from drmpc.policy.store import load_checkpoint
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer
from drmpc.safety.ood import OODConfig
from support.agents import TINY_AGENT
from support.scenes import TINY_SCENE

# Wall-clock values: the MPC's solve time in the simulator snapshot, the machine description.
UNTIMED = ("solve_time", "machine")


class KilledError(Exception):
    pass


def tiny(model: str, steps: int, seed: int, checkpoint_every: int, **kw: Any) -> ExperimentConfig:
    """A run of a few seconds: a tiny batch and few warm-up steps, one thread."""
    ood = OODConfig(refit_every=kw.pop("refit_every", 10))  # refits inside the run
    train = TrainConfig(
        model=model,
        steps=steps,
        seed=seed,
        scenario=kw.pop("scenario", TINY_SCENE),
        batch_size=kw.pop("batch_size", 8),
        warmup_steps=kw.pop("warmup_steps", 10),
        checkpoint_every=checkpoint_every,
        log_every=kw.pop("log_every", 10),
        window=kw.pop("window", 20),
        tensorboard=False,
        threads=1,
        **kw,
    )
    return ExperimentConfig(train=train, ood=ood, agent=TINY_AGENT)


def assert_bitwise_equal(a: Any, b: Any, where: str = "") -> None:
    """``a`` and ``b`` hold the same keys, types and bits, recursively."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
        for k in a:
            if k not in UNTIMED:
                assert_bitwise_equal(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f"{where}: lengths {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_bitwise_equal(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert a.numpy().tobytes() == b.numpy().tobytes(), f"{where}: tensors differ"
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert a.tobytes() == b.tobytes(), f"{where}: arrays differ"
    elif isinstance(a, float):
        assert a == b or (math.isnan(a) and math.isnan(b)), f"{where}: {a!r} != {b!r}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def untimed(m: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in m.items() if not k.startswith("time/")}


def kill_and_resume_equals_uninterrupted(root: Path, cfg: ExperimentConfig, kill_at: int) -> int:
    """Train ``cfg`` whole and killed at the record of step ``kill_at``; compare bit for bit.

    Returns:
        The resumed run's step within its episode at the checkpoint (0: an episode boundary).
    """
    t = cfg.train
    full = Trainer(cfg, root / "full", progress=False)
    full.run()

    def kill(step: int, metrics: dict[str, float]) -> None:
        if step == kill_at:
            raise KilledError

    with pytest.raises(KilledError):
        Trainer(cfg, root / "part", progress=False).run(on_step=kill)
    resumed = Trainer(ExperimentConfig(), root / "part", resume=True, progress=False)
    assert resumed.start_step == (kill_at // t.checkpoint_every) * t.checkpoint_every
    episode_step = resumed.env.episode_steps
    resumed.run()

    m_full = [untimed(m) for m in read_metrics(root / "full/metrics.jsonl")]
    m_res = [untimed(m) for m in read_metrics(root / "part/metrics.jsonl")]
    assert [m["step"] for m in m_full] == [m["step"] for m in m_res]
    for a, b in zip(m_full, m_res, strict=True):
        assert a == b, f"metrics differ at step {a['step']}"
    for name in ("final.pt", "checkpoint.pt"):
        assert_bitwise_equal(
            load_checkpoint(root / "full" / name), load_checkpoint(root / "part" / name), name
        )
    return episode_step


def test_mid_episode_resume_is_bit_exact(tmp_path):
    # Checkpoint at 25, between the records at 20 and 30, 25 steps into the first episode;
    # the run dies at the record of step 30 and resumes from 25.
    cfg = tiny("dr-mpc", steps=50, seed=3, checkpoint_every=25)
    episode_step = kill_and_resume_equals_uninterrupted(tmp_path, cfg, kill_at=30)
    assert episode_step > 0, "the checkpoint fell at an episode boundary"


def test_randomised_mid_episode_resume_is_bit_exact(tmp_path):
    # A reproducible draw (set DRMPC_RESUME_DRAW for another) of the other models, seed and
    # steps; dr-mpc-ood adds the OOD index, its refits and the heuristic fallback's state.
    rng = np.random.default_rng(int(os.environ.get("DRMPC_RESUME_DRAW", "42")))
    model = str(rng.choice(["dr-mpc-ood", "residual-drl", "drl"]))
    seed = int(rng.integers(0, 10_000))
    every = int(rng.integers(14, 30))
    steps = every + 12
    log_every = int(rng.integers(3, 8))
    kill_at = (every // log_every + 1) * log_every
    cfg = tiny(model, steps=steps, seed=seed, checkpoint_every=every, log_every=log_every)
    draw = f"model {model}, seed {seed}, steps {steps}, checkpoint {every}, kill {kill_at}"
    episode_step = kill_and_resume_equals_uninterrupted(tmp_path, cfg, kill_at=kill_at)
    assert episode_step > 0, f"the checkpoint fell at an episode boundary ({draw})"


@pytest.mark.slow
def test_issue_configuration_resumes_bit_exact(tmp_path):
    # drmpc train --model dr-mpc --steps 800 --seed 3 --train.checkpoint_every 200
    # --train.warmup_steps 50 --train.batch_size 32 --train.log_every 50, killed after 200.
    cfg = tiny(
        "dr-mpc", steps=800, seed=3, checkpoint_every=200, warmup_steps=50, batch_size=32,
        log_every=50, window=500,
    )  # fmt: skip
    episode_step = kill_and_resume_equals_uninterrupted(tmp_path, cfg, kill_at=250)
    assert episode_step > 0
