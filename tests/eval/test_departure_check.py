"""The departure check: paired depart/stay branches against the critic's advantage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drmpc.cli import main
from drmpc.eval.departure_check import (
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
