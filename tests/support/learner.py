"""A tiny learner configuration and transitions to stream to it, for the link tests."""

from __future__ import annotations

import socket

import numpy as np

from drmpc.core.config_io import apply_overrides
from drmpc.rl.trainer import ExperimentConfig, TrainConfig
from drmpc.runtime.wire import Transition

STEPS = 16


def cfg_tiny(model: str = "dr-mpc") -> ExperimentConfig:
    cfg = ExperimentConfig(train=TrainConfig(model=model, steps=STEPS, seed=5))
    return apply_overrides(
        cfg,
        {
            "train.batch_size": 4,
            "train.warmup_steps": 4,
            "train.log_every": 4,
            "train.checkpoint_every": 8,
            "train.window": 8,
            "train.tensorboard": False,
            "train.threads": 1,
        },
    )


def good_transition(cfg: ExperimentConfig, k: int) -> Transition:
    """A physically possible transition (robot on a straight path, two people)."""
    o = cfg.env.obs
    rng = np.random.default_rng(k)
    n = o.nodes_behind + 1 + o.nodes_ahead

    def obs() -> dict[str, np.ndarray]:
        path = np.zeros((n, 4), np.float32)
        path[:, 0] = 0.2 * (np.arange(n) - o.nodes_behind)
        path[:, 1] = rng.uniform(-0.3, 0.3)
        path[:, 2] = 1.0
        humans = np.zeros((o.max_humans, o.history, 2), np.float32)
        humans[:2] = rng.uniform(-4, 4, (2, o.history, 2))
        lengths = np.zeros(o.max_humans, np.int64)
        lengths[:2] = o.history
        return {
            "path": path,
            "robot_positions": rng.uniform(-1, 0, (o.history - 1, 2)).astype(np.float32),
            "robot_velocities": rng.uniform(0, 1, (o.history - 1, 2)).astype(np.float32),
            "humans": humans,
            "human_lengths": lengths,
            "mpc_actions": rng.uniform(0, 1, (o.mpc_actions, 2)).astype(np.float32),
        }

    a = rng.uniform([0.0, -1.0], [1.0, 1.0])
    return Transition(
        obs=obs(),
        action=a,
        reward=float(rng.uniform(-1, 1)),
        next_obs=obs(),
        terminated=False,
        executed_action=a,
        cell=int(rng.integers(0, 6)),
        outcome=None,
        info={"reward/path_advancement": 0.5},
    )


def free_tcp_port() -> int:
    """A port P with P and P + 1 free on 127.0.0.1 (the learner binds both)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        try:
            with socket.socket() as t:
                t.bind(("127.0.0.1", port + 1))
            return port
        except OSError:
            continue
    raise RuntimeError("no free port pair")
