"""The heuristic's ``commit`` rule: a side-committed detour around people standing on the path."""

import dataclasses

import numpy as np
import pytest

from drmpc.cli import main
from drmpc.core.config_io import apply_overrides
from drmpc.env.config import EnvConfig
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.eval.policies import make_policy
from drmpc.eval.runner import evaluation_seeds
from drmpc.safety.cvmm import cvmm_check
from drmpc.safety.detour import DetourConfig, HeuristicOptions
from drmpc.safety.heuristic import REFERENCE_BACKUP_ACTIONS, HeuristicConfig, HeuristicPolicy
from support.obs import H, make_obs, walker

BACKUPS = np.array(REFERENCE_BACKUP_ACTIONS)


def standing(x, y):
    """History of a person who stood at (x, y) for the whole history."""
    return [(x, y)] * H


def policies():
    return HeuristicPolicy(HeuristicConfig(rule="commit")), HeuristicPolicy(
        HeuristicConfig(rule="nearest")
    )


def random_obs(rng, standing_people=0):
    """Walkers (>= 0.5 m/s) anywhere near the robot, plus people standing anywhere."""
    humans = []
    for _ in range(rng.integers(0, 5)):
        pos = rng.uniform([-1.0, -2.5], [4.0, 2.5])
        heading = rng.uniform(-np.pi, np.pi)
        speed = rng.uniform(0.5, 1.2)
        humans.append(walker(pos, speed * np.array([np.cos(heading), np.sin(heading)])))
    for _ in range(standing_people):
        humans.append(standing(*rng.uniform([0.5, -1.0], [4.0, 1.0])))
    mpc = (rng.uniform(0.0, 1.0), rng.uniform(-1.0, 1.0))
    return make_obs(humans=humans[:6], path_y=rng.uniform(-0.5, 0.5), mpc_action=mpc)


def test_with_a_free_path_commit_is_exactly_the_nearest_rule():
    rng = np.random.default_rng(0)
    commit, nearest = policies()
    for _ in range(200):
        obs = random_obs(rng)
        assert np.array_equal(commit.act(obs), nearest.act(obs))
        proposal = rng.uniform([0.0, -1.0], [1.0, 1.0])
        a_mpc = obs["mpc_actions"][0]
        got, flag = commit.safety_filter(obs, proposal, a_mpc)
        want, want_flag = nearest.safety_filter(obs, proposal, a_mpc)
        assert np.array_equal(got, want) and flag == want_flag
        assert commit.last_plan is None
    # A person standing beside the path, farther than the passing clearance, blocks nothing.
    obs = make_obs(humans=[standing(2.0, 1.2)], mpc_action=(1.0, 0.0))
    assert np.array_equal(commit.act(obs), nearest.act(obs)) and commit.last_plan is None


def test_the_commit_rule_keeps_the_cvmm_guarantee():
    rng = np.random.default_rng(1)
    commit, _ = policies()
    for _ in range(300):
        obs = random_obs(rng, standing_people=int(rng.integers(1, 3)))
        safe_exists = cvmm_check(obs, BACKUPS).any()
        action = commit.act(obs)
        if safe_exists:
            assert cvmm_check(obs, [action])[0]
        executed, _ = commit.safety_filter(obs, (1.0, 0.0), obs["mpc_actions"][0])
        if safe_exists:
            assert cvmm_check(obs, [executed])[0]


def test_a_person_on_the_path_gives_a_detour_to_the_cheaper_side():
    commit, _ = policies()
    # The robot is 0.05 m left of the path (the path lies at y = -0.05 in its frame).
    obs = make_obs(humans=[standing(3.0, -0.05)], path_y=-0.05, mpc_action=(1.0, 0.0))
    action = commit.act(obs)
    plan = commit.last_plan
    assert plan is not None and plan.side == 1 and plan.feasible and plan.blockers == 1
    clearance = 0.3 + 0.3 + 0.22 + DetourConfig().pass_margin
    assert plan.offset == pytest.approx(clearance)
    assert action[1] > 0.0  # turning left, toward the detour
    assert commit.last_decision == {"overridden": False, "detour": True}


def test_the_side_is_kept_with_hysteresis():
    commit, _ = policies()
    left_of_path = make_obs(humans=[standing(3.0, -0.05)], path_y=-0.05)
    assert commit.act(left_of_path) is not None and commit.last_plan.side == 1
    # Now the robot is 0.1 m right of the path, the person ahead on it: a fresh choice goes
    # right, but right is only 0.2 m cheaper, less than the 0.3 m hysteresis.
    right_of_path = make_obs(humans=[standing(2.8, 0.1)], path_y=0.1)
    commit.act(right_of_path)
    assert commit.last_plan.side == 1
    fresh, _ = policies()
    fresh.act(right_of_path)
    assert fresh.last_plan.side == -1
    # Far to the right (0.8 m), the right side is clearly cheaper: it switches.
    commit.act(make_obs(humans=[standing(2.6, 0.8)], path_y=0.8))
    assert commit.last_plan.side == -1
    commit.reset()
    assert commit.memory.side == 0 and commit.last_plan is None


def test_a_side_without_room_is_not_chosen():
    commit, _ = policies()
    # The person stands 0.4 m left of the path: passing left needs 1.37 m, beyond the 1.25 m
    # the corridor allows; right needs 0.57 m.
    commit.act(make_obs(humans=[standing(3.0, 0.4)]))
    assert commit.last_plan.side == -1 and commit.last_plan.offset == pytest.approx(-0.57)


def _episode(scenario, seed, rule="commit"):
    env = PathCrowdEnv(scenario, apply_overrides(EnvConfig(), {"heuristic.rule": rule}))
    policy = make_policy("heuristic", env)
    obs, _ = env.reset(seed=seed)
    policy.reset()
    lateral, sides = [], []
    while True:
        obs, _, term, trunc, info = env.step(policy.act(obs, env))
        lateral.append(env.localisation.lateral)
        plan = policy.last_plan
        sides.append(0 if plan is None else plan.side)
        if term or trunc:
            return info["outcome"], np.array(lateral), sides


def test_in_simulation_it_passes_a_standing_person_on_one_side_and_returns_to_the_path():
    for seed in evaluation_seeds(0, 3):
        outcome, lateral, sides = _episode("stress-stand-sides", seed)
        assert outcome == "success"
        assert np.abs(lateral).max() < 1.4  # inside the corridor's raise line
        # Past each person (3.5 m and 7 m along) by at least the raise distance, on the side
        # away from it: the first stands left of the path, the second right of it.
        assert lateral.min() < -0.5 and lateral.max() > 0.5
        assert abs(lateral[-1]) < 0.3  # back on the path at the goal
        # One side per person: right of the first, left of the second, never back.
        taken = [sd for sd in sides if sd]
        runs = [sd for i, sd in enumerate(taken) if i == 0 or taken[i - 1] != sd]
        assert runs == [-1, 1]
    outcome, _, _ = _episode("stress-stand-sides", evaluation_seeds(0, 1)[0], rule="nearest")
    assert outcome == "safety_human"  # today's rule creeps into the first person


def test_the_rule_is_a_config_option_with_a_one_line_error(capsys):
    env = PathCrowdEnv("line-up", apply_overrides(EnvConfig(), {"heuristic.rule": "nearest"}))
    assert make_policy("heuristic", env).config.rule == "nearest"
    assert make_policy("heuristic", PathCrowdEnv("line-up")).config.rule == "commit"
    with pytest.raises(ValueError, match="heuristic.rule must be one of nearest, commit"):
        HeuristicOptions(rule="closest")
    with pytest.raises(ValueError, match="heuristic.detour.speed must be a finite number > 0"):
        dataclasses.replace(DetourConfig(), speed=0.0)
    code = main(["evaluate", "--policy", "heuristic", "--episodes", "1",
                 "--env.heuristic.rule", "closest"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "heuristic.rule" in err[0] and "'closest'" in err[0]
