"""The departure check: paired depart/stay branches against the critic's advantage."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from drmpc.cli import main
from drmpc.eval.departure_check import (
    DEPART_TOLERANCE,
    departure_check,
    load_training_agent,
    summarise_departures,
)
from drmpc.policy.config import DRMPCConfig, NetworkConfig
from drmpc.rl.agents import AgentConfig
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer

SCENARIO = "examples/scenarios/line-up-static.yaml"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    train = TrainConfig(
        model="dr-mpc", steps=40, seed=1, scenario=SCENARIO, batch_size=8, warmup_steps=8,
        checkpoint_every=40, log_every=20, window=20, tensorboard=False, threads=1,
    )  # fmt: skip
    # beta 0: alpha = alpha_raw, so even the barely trained policy departs from a_MPC.
    agent = AgentConfig(network=NetworkConfig.tiny(), drmpc=DRMPCConfig(beta_init=0.0))
    cfg = ExperimentConfig(train=train, agent=agent)
    Trainer(cfg, out, progress=False).run()
    return out


def test_branches_are_paired_and_repeatable(run):
    agent, cfg, _ = load_training_agent(run)
    first = departure_check(agent, cfg, episodes=2, horizon=15, every=1, max_states=6)
    again = departure_check(agent, cfg, episodes=2, horizon=15, every=1, max_states=6)
    assert len(first) == 6
    assert first == again  # the world's randomness is restored for each branch
    for s in first:
        assert math.isfinite(s.predicted) and math.isfinite(s.realised)
        assert s.departure > 1e-3 and s.nearest >= -1.0
    summary = summarise_departures(first)
    assert summary["all"]["states"] == len(first)
    assert summary["all"]["realised"] == pytest.approx(np.mean([s.realised for s in first]))
    bands = [summary[b]["states"] for b in ("<1 m", "1-2 m", "2-4 m", ">=4 m")]
    assert sum(bands) == len(first)


def test_summary_of_nothing_and_bad_runs_are_one_line(tmp_path, capsys):
    assert summarise_departures([]) == {"states": 0}
    assert main(["departures", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "is not a run folder" in err and "\n" not in err
    assert main(["departures", str(tmp_path), "--states", "0"]) == 2
    assert "--states must be in [1, " in capsys.readouterr().err


def test_cli_prints_one_json_object(run, capsys):
    code = main(["departures", str(run), "--episodes", "1", "--states", "3", "--horizon", "10",
                 "--json"])  # fmt: skip
    assert code == 0
    import json

    out = json.loads(capsys.readouterr().out)
    assert out["all"]["states"] <= 3


def test_refitting_moves_only_the_critics(run):
    import torch

    from drmpc.eval.departure_check import refit_critics

    agent, cfg, buffer = load_training_agent(run, with_buffer=True)
    assert buffer is not None and len(buffer) == 40
    actor = {k: v.clone() for k, v in agent.actor.state_dict().items()}
    critics = {k: v.clone() for k, v in agent.learner.critics.state_dict().items()}
    temps = agent.learner.log_temp_alpha.detach().clone()
    refit_critics(agent, cfg, buffer, updates=5)
    assert all(torch.equal(v, agent.actor.state_dict()[k]) for k, v in actor.items())
    assert torch.equal(temps, agent.learner.log_temp_alpha.detach())
    after = agent.learner.critics.state_dict()
    assert any(not torch.equal(v, after[k]) for k, v in critics.items())


def test_replicates_perturb_the_world_but_not_the_first_sample(run):
    agent, cfg, _ = load_training_agent(run)
    plain = departure_check(agent, cfg, episodes=2, horizon=15, every=1, max_states=4)
    reps = departure_check(
        agent, cfg, episodes=2, horizon=15, every=1, max_states=4, replicates=3, jitter=0.05
    )
    again = departure_check(
        agent, cfg, episodes=2, horizon=15, every=1, max_states=4, replicates=3, jitter=0.05
    )
    assert reps == again  # the perturbed worlds are seeded
    assert [s.realised for s in reps] == [s.realised for s in plain]
    assert all(len(s.replicates) == 2 and s.samples.shape == (3,) for s in reps)
    # 5 cm moves people enough to change what a 15-step branch returns somewhere
    assert any(r != s.realised for s in reps for r in s.replicates)
    summary = summarise_departures(reps)
    assert summary["predictability"]["replicates"] == 3
    assert "predictability" not in summary["all"]
    assert "predictability" not in summarise_departures(plain)


def test_one_perturbation_is_one_world(run):
    from drmpc.env.crowd_env import PathCrowdEnv
    from drmpc.env.snapshot import restore, snapshot
    from drmpc.eval.departure_check import perturb_world

    _, cfg, _ = load_training_agent(run)
    env = PathCrowdEnv(cfg.train.scenario, cfg.env)
    env.reset(seed=3)
    state = snapshot(env)
    worlds = []
    for seed in (7, 7, 8):
        perturb_world(env, seed, 0.02)
        worlds.append((env.humans.positions.copy(), env.np_random.random()))
        restore(env, state)
    assert np.array_equal(worlds[0][0], worlds[1][0]) and worlds[0][1] == worlds[1][1]
    assert not np.array_equal(worlds[0][0], worlds[2][0]) and worlds[0][1] != worlds[2][1]


def test_predictability_recovers_a_known_split():
    from drmpc.eval.departure_check import predictability

    rng = np.random.default_rng(0)
    truth = rng.normal(0.0, 2.0, 400)  # between-state std 2
    samples = [t + rng.normal(0.0, 1.0, 8) for t in truth]  # within-state std 1
    out = predictability(truth, samples)
    assert out["within_std"] == pytest.approx(1.0, abs=0.05)
    assert out["between_std"] == pytest.approx(2.0, abs=0.2)
    assert out["intraclass_correlation"] == pytest.approx(0.8, abs=0.03)
    assert out["correlation_with_mean"] > 0.95  # the truth tracks the state means
    pure_noise = predictability(truth, [rng.normal(0.0, 1.0, 8) for _ in truth])
    assert pure_noise["intraclass_correlation"] < 0.05
    assert abs(pure_noise["correlation_with_mean"]) < 0.15


def test_a_fresh_refit_starts_from_new_critics_and_fits_the_plain_td_error(run):
    from drmpc.eval.departure_check import refit_critics

    agent, cfg, buffer = load_training_agent(run, with_buffer=True)
    assert buffer is not None
    old = {k: v.clone() for k, v in agent.learner.critics.state_dict().items()}
    refit_critics(agent, cfg, buffer, updates=0, fresh=True, critic_lr=1e-3, q_clip=False)
    new = agent.learner.critics.state_dict()
    assert all(not torch.equal(v, new[k]) for k, v in old.items() if v.numel() > 1)
    target = agent.learner.target_critics.state_dict()
    assert all(torch.equal(v, target[k]) for k, v in new.items())
    assert agent.learner.config.q_clip is None
    assert {g["lr"] for g in agent.learner.critic_optimizer.param_groups} == {1e-3}


def test_refit_options_need_a_refit(run, capsys):
    assert main(["departures", str(run), "--refit-fresh"]) == 2
    assert "need --refit-critic N" in capsys.readouterr().err
    assert main(["departures", str(run), "--fit-advantage", "5", "--fit-epochs", "0"]) == 2
    assert "--fit-epochs must be in [1, 100,000], got 0" in capsys.readouterr().err
    assert main(["departures", str(run), "--fit-control"]) == 2
    assert "--fit-control needs --fit-advantage N" in capsys.readouterr().err


def test_a_critic_fitted_to_paired_samples_learns_them(run):
    from drmpc.eval.advantage_fit import fit_advantage

    agent, cfg, _ = load_training_agent(run)
    samples = departure_check(
        agent, cfg, episodes=2, horizon=10, every=1, max_states=12, keep_inputs=True
    )
    assert all(x.inputs is not None for x in samples)
    actor = {k: v.clone() for k, v in agent.actor.state_dict().items()}
    fit = fit_advantage(agent, cfg, samples, epochs=150, lr=3e-3, batch_size=12)
    assert fit["fit_explained"] > 0.5  # 12 samples: a fitted critic can learn them by heart
    # Every sample departs by more than the tolerance in one component, so by more in norm.
    assert fit["departure_size"] > DEPART_TOLERANCE
    assert fit["advantage_std"] == pytest.approx(np.std([x.realised for x in samples]), rel=1e-5)
    assert all(torch.equal(v, agent.actor.state_dict()[k]) for k, v in actor.items())
    again = departure_check(agent, cfg, episodes=2, horizon=10, every=1, max_states=12)
    fitted = np.array([x.predicted for x in again])
    realised = np.array([x.realised for x in samples])
    assert np.corrcoef(fitted, realised)[0, 1] > 0.7  # the check reads the fitted critic
    with pytest.raises(ValueError, match="keep_inputs"):
        fit_advantage(agent, cfg, again)


def test_the_fit_control_scores_the_critic_and_an_mlp_on_held_out_samples(run):
    from drmpc.eval.advantage_fit import fit_control

    agent, cfg, _ = load_training_agent(run)
    samples = departure_check(
        agent, cfg, episodes=2, horizon=10, every=1, max_states=16, keep_inputs=True
    )
    critics = {k: v.clone() for k, v in agent.learner.critics.state_dict().items()}
    scores = fit_control(agent, cfg, samples, holdout=0.25, epochs=150, lr=3e-3, batch_size=12)
    assert set(scores) == {"critic", "mlp"}
    for s in scores.values():
        assert s["train_explained"] > 0.5  # 12 training samples are learnt by heart
        assert s["holdout_explained"] <= 1.0 and -1.0 <= s["holdout_correlation"] <= 1.0
    # The control fits its own networks: the agent's critics are left as they were.
    assert all(torch.equal(v, agent.learner.critics.state_dict()[k]) for k, v in critics.items())
    assert fit_control(agent, cfg, samples, epochs=1, seed=1) != scores
    with pytest.raises(ValueError, match="holdout in"):
        fit_control(agent, cfg, samples, holdout=1.0)
