import json
import subprocess
import sys

import numpy as np
import pytest

from drmpc.eval.runner import EpisodeRecord, aggregate, evaluation_seeds, summarise


def rec(outcome, nnt=None, dev=0.1, dist=1.0):
    return EpisodeRecord("s", 0, 0, outcome, 10, 2.5, 2.5, nnt, dev, dist, 1.0, 0.5, False)


def test_summary_rates_sum_to_one_and_nnt_over_successes():
    rs = [rec("success", 1.2), rec("success", 1.0), rec("safety_human"), rec("actuation")]
    s = summarise(rs)
    assert s["sr"] == 0.5 and s["shrr"] == 0.25 and s["atr"] == 0.25
    assert s["sr"] + s["edr"] + s["shrr"] + s["scrr"] + s["atr"] == pytest.approx(1.0)
    assert s["nnt"] == pytest.approx(1.1)
    assert "timeout" not in s
    assert summarise([rec("safety_corridor")])["nnt"] is None


def test_timeouts_reported_and_included_in_the_sum():
    s = summarise([rec("success", 1.0), rec("timeout")])
    assert s["timeout"] == 0.5 and s["sr"] == 0.5


def test_aggregate_confidence_interval_by_hand():
    base = {k: 0.0 for k in ("edr", "shrr", "scrr", "atr", "disturbance", "deviation")}
    per = {
        "a": {"episodes": 10, "sr": 0.5, "nnt": 1.0, **base},
        "b": {"episodes": 10, "sr": 0.7, "nnt": None, **base},
    }
    out = aggregate(per)
    assert out["sr"] == pytest.approx(0.6)
    # n = 2: t(0.975, 1) = 12.706; sd = 0.1414; se = 0.1
    assert out["ci95"]["sr"] == pytest.approx(12.7062 * 0.1, rel=1e-4)
    assert out["nnt"] == 1.0 and out["ci95"]["nnt"] is None
    assert out["episodes"] == 20


def test_evaluation_seeds_never_overlap_training_seeds():
    seeds = evaluation_seeds(0, 100) + evaluation_seeds(999, 100)
    assert min(seeds) > 1_000_000 and len(set(seeds)) == 200


def test_simulate_json_contract():
    out = subprocess.run(
        [sys.executable, "-m", "drmpc.cli", "simulate", "--scenario", "line-up", "--policy",
         "mpc", "--episodes", "2", "--json"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    d = json.loads(out.stdout)
    for k in ("episodes", "sr", "edr", "shrr", "scrr", "atr", "nnt", "disturbance", "deviation"):
        assert k in d
    assert set(d["per_scenario"]) == {"line-up"}
    assert np.isclose(
        d["sr"] + d["edr"] + d["shrr"] + d["scrr"] + d["atr"] + d.get("timeout", 0), 1
    )
    # The return under the reward: its terms add up to it, per episode.
    assert set(d["return_terms"]) == {
        "path_advancement", "deviation", "goal", "corridor_collision", "actuation",
        "human_collision", "disturbance",
    }  # fmt: skip
    assert d["return"] == pytest.approx(sum(d["return_terms"].values()))
    assert d["return_terms"]["disturbance"] == pytest.approx(-d["disturbance"])


@pytest.mark.parametrize(
    "args,needle",
    [
        (["simulate", "--policy", "nope"], "unknown policy"),
        (["simulate", "--scenario", "/no/such.yaml"], "such.yaml"),
        (["simulate", "--episodes", "0"], "--episodes"),
        (["simulate", "--render", "x.png"], ".gif or .mp4"),
        (["simulate", "--render", "/no/such/x.gif"], "folder /no/such does not exist"),
        (["simulate", "--log", "/no/such/x.mcap"], "--log /no/such/x.mcap: folder /no/such"),
        (["evaluate", "--policy", "/no/such.pt"], "no such file: /no/such.pt"),
        (["evaluate", "--policy", "mpc", "--tanh-beta", "-0.2"], "applies to a DR-MPC checkpoint"),
        (["evaluate", "--policy", "mpc", "--tanh-beta", "1"], "--tanh-beta must lie in (-1, 1)"),
    ],
)
def test_bad_input_is_one_line_no_traceback(args, needle):
    out = subprocess.run([sys.executable, "-m", "drmpc.cli", *args], capture_output=True, text=True)
    assert out.returncode == 2
    assert needle in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_time_to_collision_head_on_by_hand():
    from types import SimpleNamespace

    from drmpc.eval.runner import time_to_collision

    humans = SimpleNamespace(
        positions=np.array([[3.0, 0.0], [0.0, 5.0]]),
        velocities=np.array([[-1.0, 0.0], [1.0, 0.0]]),
        active=np.array([True, True]),
    )
    env = SimpleNamespace(
        humans=humans, pose=np.array([0.0, 0.0, 0.0]), velocity=np.array([1.0, 0.0])
    )
    # closing speed 2 m/s, gap 3 - 0.6 = 2.4 m -> 1.2 s; the second human never meets the robot
    assert time_to_collision(env, 0.6) == pytest.approx(1.2)
    humans.positions[0] = [10.0, 3.0]
    assert time_to_collision(env, 0.6) == float("inf")
    humans.positions[0] = [0.3, 0.0]
    assert time_to_collision(env, 0.6) == 0.0


def test_social_metrics_in_summary():
    s = summarise([rec("success", 1.0)])
    assert set(s["social"]) >= {"min_human_distance", "path_irregularity", "jerk"}


@pytest.mark.parametrize("cmd", ["simulate", "evaluate", "train", "experiment"])
def test_help_renders(cmd):
    out = subprocess.run(
        [sys.executable, "-m", "drmpc.cli", cmd, "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0 and "usage" in out.stdout


def test_env_options_reach_the_simulator():
    out = subprocess.run(
        [sys.executable, "-m", "drmpc.cli", "simulate", "--scenario", "line-up", "--episodes", "1",
         "--json", "--env.termination.max_episode_steps", "3"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert json.loads(out.stdout)["timeout"] == 1.0


def _rec(seed, reward, outcome="success", dist=1.0, steps=10, leg=0):
    return EpisodeRecord(
        "s", leg, seed, outcome, steps, 2.5, 2.5, None, 0.1, dist, reward, 0.5, False,
        reward_terms={"path_advancement": 0.5 * steps},
    )  # fmt: skip


def test_paired_difference_by_hand():
    from drmpc.eval.runner import paired_difference

    a = [_rec(0, 3.0), _rec(1, 1.0, "safety_human", dist=0.0), _rec(2, 2.0)]
    b = [_rec(0, 1.0), _rec(1, 2.0, dist=2.0), _rec(2, 2.0)]
    p = paired_difference(a, b)
    assert p["episodes"] == 3
    # differences 2, -1, 0: mean 1/3, sd sqrt(7/3), t(0.975, 2) = 4.303
    assert p["return"]["diff"] == pytest.approx(1 / 3)
    assert p["return"]["ci95"] == pytest.approx(4.302653 * np.sqrt(7 / 3) / np.sqrt(3), rel=1e-5)
    assert p["return"]["wins"] == pytest.approx(1 / 3) and p["return"]["ties"] == pytest.approx(
        1 / 3
    )
    assert p["safety_human"]["diff"] == pytest.approx(1 / 3)
    assert p["disturbance"]["wins"] == pytest.approx(1 / 3)  # lower is better
    with pytest.raises(ValueError, match="same episodes"):
        paired_difference(a, b[::-1])


def test_an_episode_is_the_same_alone_or_after_others():
    from drmpc.env.crowd_env import PathCrowdEnv
    from drmpc.eval.policies import make_policy
    from drmpc.eval.runner import run_episode, run_episodes

    env = PathCrowdEnv("paper")
    seq = run_episodes(env, make_policy("heuristic", env), 3, seed=4)
    env2 = PathCrowdEnv("paper")
    alone = run_episode(env2, make_policy("heuristic", env2), seq[2].seed, leg=seq[2].leg)
    assert alone == seq[2]


def test_list_options_from_the_command_line():
    import argparse

    from drmpc.core.config_io import add_config_arguments, apply_overrides, overrides_from_args
    from drmpc.rl.agents import AgentConfig

    parser = argparse.ArgumentParser()
    add_config_arguments(parser, AgentConfig, "agent.")
    args = parser.parse_args(["--agent.drmpc.cells.v_edges", "0, 0.5,1"])
    over = {k.removeprefix("agent."): v for k, v in overrides_from_args(args).items()}
    cfg = apply_overrides(AgentConfig(), over)
    assert cfg.drmpc.cells.v_edges == (0.0, 0.5, 1.0)
    with pytest.raises(SystemExit):
        parser.parse_args(["--agent.drmpc.cells.v_edges", "0,,1"])


@pytest.mark.parametrize("cmd", ["train", "simulate", "evaluate", "learner"])
def test_help_fits_a_screen_and_help_all_lists_the_config_without_duplicates(cmd):
    def run(flag):
        out = subprocess.run(
            [sys.executable, "-m", "drmpc.cli", cmd, flag], capture_output=True, text=True
        )
        assert out.returncode == 0, out.stderr
        return out.stdout

    short, full = run("--help"), run("--help-all")
    assert len(short.splitlines()) <= 40 and "--help-all" in short
    probe = "--env.reward.disturbance_radius"
    assert probe in full and probe not in short
    assert "--train.steps" not in full and "--train.model" not in full
