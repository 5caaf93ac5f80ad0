"""Training beyond ORCA: the crowd model drawn per episode from a weighted mixture."""

import dataclasses

import numpy as np
import pytest

from drmpc.cli import main
from drmpc.core.config import CrowdConfig, CrowdMixtureConfig
from drmpc.core.config_io import apply_overrides
from drmpc.env.config import EnvConfig
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.sim.humans import MixtureHumans, OrcaHumans

WEIGHTS = {"orca": 0.4, "social_force": 0.2, "standing": 0.2, "replay": 0.2}


def mixed_env(scenario="paper", **weights):
    over = {f"crowd.mixture.{k}": v for k, v in (weights or WEIGHTS).items()}
    return PathCrowdEnv(scenario, apply_overrides(EnvConfig(), over))


def test_the_default_is_the_papers_orca_crowd():
    assert not CrowdMixtureConfig().active
    env = PathCrowdEnv("paper")
    assert isinstance(env.humans, OrcaHumans)
    # Weight on ORCA alone is still the plain ORCA crowd.
    assert isinstance(mixed_env(orca=3.0).humans, OrcaHumans)


def test_draws_follow_the_weights_and_the_seed():
    env = mixed_env()
    humans = env.humans
    assert isinstance(humans, MixtureHumans)
    assert humans.names == ("orca", "social_force", "standing", "replay")
    rng = np.random.default_rng(0)
    n = 4000
    draws = [humans.draw(rng) for _ in range(n)]
    for name, w in WEIGHTS.items():
        assert draws.count(name) / n == pytest.approx(w, abs=0.03)
    again = np.random.default_rng(0)
    assert [humans.draw(again) for _ in range(50)] == draws[:50]


def test_resets_draw_a_crowd_per_episode_reproducibly():
    env = mixed_env()
    seen = []
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        seen.append(env.humans.current)
        # The slots never change: the state has the same shape whatever the crowd.
        assert obs["humans"].shape == (6, 7, 2)
    assert set(seen) == set(WEIGHTS)
    other = mixed_env()
    assert [(other.reset(seed=s), other.humans.current)[1] for s in range(40)] == seen


def test_a_new_traversal_of_the_continuous_task_draws_again():
    env = mixed_env()
    env.reset(seed=3)
    draws = env.humans._draws
    env.step(np.array([0.5, 0.0]))
    env._episode.outcome = "success"  # as if the path had just been completed
    env.reset(options={"soft": True})
    assert env.humans._draws == draws + 1
    # After a raise the same path continues with the same crowd.
    env._episode.outcome = "safety_human"
    env.reset(options={"soft": True})
    assert env.humans._draws == draws + 1


def test_standing_people_stand_on_the_path_being_started():
    env = mixed_env("line-up", standing=1.0, orca=0.0)
    for seed in range(20):
        env.reset(seed=seed)
        hm = env.humans
        assert hm.current == "standing"
        people = hm.positions[hm.active]
        assert 1 <= people.shape[0] <= 2
        assert np.all(hm.velocities == 0.0)
        for p in people:
            loc = env.path.localise(p)
            assert abs(loc.lateral) <= 0.3 + 1e-9 and 2.0 <= loc.s <= env.path.length - 1.5
        if people.shape[0] == 2:
            assert abs(people[0, 1] - people[1, 1]) >= 2.5


def test_a_switch_restarts_every_observed_history():
    env = mixed_env(orca=1.0, social_force=1.0)
    env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(np.array([0.3, 0.0]))
    assert obs["human_lengths"].max() > 1
    ids = set(env.humans.ids[env.humans.active].tolist())
    env._episode.outcome = "success"
    obs, info = env.reset(options={"soft": True})
    assert ids.isdisjoint(env.humans.ids[env.humans.active].tolist())
    # Histories hold only the new crowd: seen since the switch (and any recovery steps).
    assert obs["human_lengths"].max() <= 1 + info["recovery_steps"] < 7


def test_bad_weights_are_one_line_errors(capsys):
    with pytest.raises(ValueError, match=r"crowd.mixture.replay must be a finite number >= 0"):
        CrowdMixtureConfig(replay=-1.0)
    with pytest.raises(ValueError, match="at least one weight must be positive"):
        CrowdMixtureConfig(orca=0.0)
    with pytest.raises(ValueError, match="crowd.mixture.replay_log must be one of eth"):
        dataclasses.replace(CrowdConfig().mixture, replay_log="univ")
    code = main(["evaluate", "--policy", "mpc", "--episodes", "1",
                 "--env.crowd.mixture.standing", "-0.5"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "crowd.mixture.standing" in err[0] and "-0.5" in err[0]
