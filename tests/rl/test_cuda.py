"""Training and checkpoints on a CUDA device (skipped where torch sees none).

The learner runs on the GPU while the simulator, the MPC and the observation stay numpy on
the CPU; a run trained on ``cuda`` must write checkpoints that load and act on either device,
and resume on ``cuda``.
"""

import dataclasses

import numpy as np
import pytest
import torch

from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.policy.checkpoint import load_policy_checkpoint
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer
from support.agents import TINY_AGENT
from support.scenes import TINY_SCENE

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


class KilledError(Exception):
    pass


def _cfg(model: str = "dr-mpc-ood", steps: int = 60) -> ExperimentConfig:
    train = TrainConfig(
        model=model,
        steps=steps,
        seed=0,
        scenario=TINY_SCENE,
        batch_size=16,
        warmup_steps=20,
        checkpoint_every=20,
        log_every=20,
        window=20,
        tensorboard=False,
        threads=1,
        device="cuda",
    )
    return ExperimentConfig(train=train, agent=TINY_AGENT)


def test_a_short_run_trains_on_cuda_and_its_networks_live_there(tmp_path):
    tr = Trainer(_cfg(), tmp_path / "run", progress=False)
    final = tr.run()
    assert final.is_file()
    assert all(p.device.type == "cuda" for p in tr.agent.actor.parameters())
    assert all(torch.isfinite(p).all() for p in tr.agent.actor.parameters())


@pytest.mark.parametrize("model", ["dr-mpc", "dr-mpc-ood"])
def test_a_cuda_checkpoint_acts_the_same_on_cpu_and_on_cuda(tmp_path, model):
    final = Trainer(_cfg(model, steps=40), tmp_path / "run", progress=False).run()
    on_cpu = load_policy_checkpoint(final, device="cpu").agent
    on_gpu = load_policy_checkpoint(final, device="cuda").agent
    env = PathCrowdEnv(TINY_SCENE)
    obs, _ = env.reset(seed=3)
    for _ in range(10):
        a = on_cpu.act(obs, explore=False, step=0).action
        b = on_gpu.act(obs, explore=False, step=0).action
        # Different kernels round differently; the deterministic action agrees closely.
        assert np.allclose(a, b, atol=1e-4)
        obs, *_ = env.step(a)


def test_a_cuda_run_resumes_on_cuda_from_its_checkpoint(tmp_path):
    cfg = _cfg(steps=60)

    def kill(step: int, metrics: dict[str, float]) -> None:
        if step == 40:
            raise KilledError

    with pytest.raises(KilledError):
        Trainer(cfg, tmp_path / "run", progress=False).run(on_step=kill)
    resumed = Trainer(ExperimentConfig(), tmp_path / "run", resume=True, progress=False)
    # Killed at the record of step 40, before that step's checkpoint: it resumes from 20.
    assert resumed.start_step == 20 and resumed.cfg.train.device == "cuda"
    assert all(p.device.type == "cuda" for p in resumed.agent.actor.parameters())
    final = resumed.run()
    policy = load_policy_checkpoint(final, device="cpu")
    assert policy is not None
    # The resumed config is the saved one, not the default passed in.
    assert dataclasses.asdict(resumed.cfg.train) == dataclasses.asdict(cfg.train)
