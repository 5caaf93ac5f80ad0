"""The three trainers share one setup: the same config starts the same agent and streams."""

import numpy as np
import pytest
import torch

from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.policy.config import NetworkConfig
from drmpc.rl.agents import Agent, AgentConfig
from drmpc.rl.offline import OfflineTrainer
from drmpc.rl.remote import LearnerConfig, LearnerService
from drmpc.rl.setup import agent_seed
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer
from drmpc.runtime.experience_log import ExperienceLogWriter

# A seed of 2**31 or more is where the offline trainer used to seed its agent differently.
SEED = 2**31 + 5


def _cfg() -> ExperimentConfig:
    train = TrainConfig(
        model="dr-mpc",
        scenario="examples/scenarios/empty/line-up.yaml",
        seed=SEED,
        batch_size=8,
        tensorboard=False,
        threads=1,
        steps=20,
    )
    return ExperimentConfig(train=train, agent=AgentConfig(network=NetworkConfig.tiny()))


def _log(path, cfg: ExperimentConfig, n: int = 3):
    env = PathCrowdEnv(cfg.train.scenario, cfg.env)
    obs, _ = env.reset(seed=0)
    with ExperienceLogWriter(path) as log:
        for i in range(n):
            nxt, r, term, trunc, info = env.step(obs["mpc_actions"][0])
            log.log_transition(0.25 * (i + 1), obs, info["executed_action"], r, nxt, term, trunc)
            obs = nxt
    return path


def _fingerprint(agent: Agent, rng: np.random.Generator):
    nets = {
        **{f"actor.{k}": v for k, v in agent.actor.state_dict().items()},
        **{f"critics.{k}": v for k, v in agent.learner.critics.state_dict().items()},
    }
    return (
        nets,
        agent.act_generator.get_state(),
        agent.learner.generator.get_state(),
        rng.integers(0, 2**62, size=4).tolist(),
    )


@pytest.fixture(scope="module")
def started(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("setup")
    cfg = _cfg()
    log = _log(tmp / "log.mcap", cfg)
    online = Trainer(cfg, tmp / "online", progress=False)
    a = _fingerprint(online.agent, online.rng)
    offline = OfflineTrainer(cfg, [log], tmp / "offline", updates=1, progress=False)
    b = _fingerprint(offline.agent, offline.rng)
    remote = LearnerService(cfg, tmp / "remote", LearnerConfig(bind=f"ipc://{tmp}/learner"))
    c = _fingerprint(remote.agent, remote.rng)
    remote._close()
    return a, b, c


def test_every_trainer_starts_the_same_agent_and_replay_stream(started):
    first, *others = started
    for other in others:
        assert first[0].keys() == other[0].keys()
        assert all(torch.equal(first[0][k], other[0][k]) for k in first[0])
        assert torch.equal(first[1], other[1]) and torch.equal(first[2], other[2])
        assert first[3] == other[3]


def test_agent_seed_is_the_seed_mod_2_31():
    assert agent_seed(SEED) == 5 and agent_seed(7) == 7
