import numpy as np
import pytest

from drmpc.core.config import CrowdConfig, RobotConfig, TerminationConfig
from drmpc.safety.cvmm import CVMMConfig, cvmm_check, cvmm_evaluate
from drmpc.safety.heuristic import (
    REFERENCE_BACKUP_ACTIONS,
    HeuristicConfig,
    HeuristicPolicy,
    heuristic_action,
    safety_filter,
)
from support.obs import make_obs, walker

BACKUPS = np.array(REFERENCE_BACKUP_ACTIONS)
HEAD_ON = [walker((3.0, 0.0), (-1.0, 0.0))]


def test_backup_set_is_the_reference_set():
    expected = {(v, w) for v in (0.05, 0.15, 0.6) for w in (-0.8, -0.2, 0.2, 0.8)}
    expected |= {(0.15, 0.0), (0.6, 0.0)}
    assert set(REFERENCE_BACKUP_ACTIONS) == expected
    assert len(REFERENCE_BACKUP_ACTIONS) == 14


def test_free_space_picks_the_backup_closest_to_a_mpc():
    policy = HeuristicPolicy()
    obs = make_obs()
    action, info = policy.select(obs, (0.6, 0.0))
    assert action.tolist() == [0.6, 0.0] and not info.fallback
    action, _ = policy.select(obs, (0.2, -0.7))
    assert action.tolist() == [0.15, -0.8]


def test_ties_are_broken_by_the_order_of_the_set():
    # (0.6, 0.1) is 0.1 from both (0.6, 0) and (0.6, 0.2); (0.6, 0) comes first.
    action, _ = HeuristicPolicy().select(make_obs(), (0.6, 0.1))
    assert action.tolist() == [0.6, 0.0]
    # Reversing the set reverses the winner.
    rev = HeuristicPolicy(HeuristicConfig(backup_actions=REFERENCE_BACKUP_ACTIONS[::-1]))
    action, _ = rev.select(make_obs(), (0.6, 0.1))
    assert action.tolist() == [0.6, 0.2]


def test_blocked_path_picks_the_safe_backup_closest_to_a_mpc():
    obs = make_obs(humans=HEAD_ON)
    a_mpc = np.array([1.0, 0.0])
    action, info = HeuristicPolicy().select(obs, a_mpc)
    safe = cvmm_check(obs, BACKUPS)
    assert not safe[REFERENCE_BACKUP_ACTIONS.index((0.6, 0.0))]
    assert safe.any() and not safe.all()
    assert np.array_equal(info.safe, safe)
    gaps = np.where(safe, np.linalg.norm(BACKUPS - a_mpc, axis=1), np.inf)
    assert action.tolist() == BACKUPS[np.argmin(gaps)].tolist()
    assert cvmm_check(obs, [action])[0]
    assert not info.fallback and info.index == int(np.argmin(gaps))


def test_safety_filter_keeps_a_safe_action_and_overrides_an_unsafe_one():
    free, blocked = make_obs(), make_obs(humans=HEAD_ON)
    proposed = np.array([0.9, 0.1])
    executed, overridden = safety_filter(free, proposed, (0.6, 0.0))
    assert not overridden and np.array_equal(executed, proposed)
    executed, overridden = safety_filter(blocked, proposed, (1.0, 0.0))
    assert overridden
    assert cvmm_check(blocked, [executed])[0]
    expected, _ = HeuristicPolicy().select(blocked, (1.0, 0.0))
    assert np.array_equal(executed, expected)


def test_heuristic_action_follows_a_mpc_while_safe():
    free = make_obs(mpc_action=(0.83, -0.1))
    assert np.allclose(heuristic_action(free), [0.83, -0.1])
    blocked = make_obs(humans=HEAD_ON, mpc_action=(1.0, 0.0))
    action = heuristic_action(blocked)
    assert cvmm_check(blocked, [action])[0] and action.tolist() != [1.0, 0.0]
    policy = HeuristicPolicy()
    policy.reset()
    assert policy.name == "heuristic"
    assert np.array_equal(policy.act(blocked, None), action)


def test_no_safe_action_falls_back_to_the_largest_clearance_deterministically():
    # A human already inside the raise distance (behind-left) walking at the robot: every
    # action fails at t = 0, all pass the corridor.
    obs = make_obs(humans=[walker((-0.5, 0.3), (1.0, -0.2))])
    policy = HeuristicPolicy()
    action, info = policy.select(obs, (0.6, 0.0))
    assert info.fallback and not info.safe.any()
    r = cvmm_evaluate(obs, BACKUPS)
    assert r.corridor_safe.all()
    assert info.index == int(np.argmax(r.min_human_distance))
    assert action.tolist() == BACKUPS[info.index].tolist()
    for _ in range(3):
        again, info2 = policy.select(obs, (0.6, 0.0))
        assert np.array_equal(again, action) and info2.index == info.index
    # Moving away at speed is what keeps the most clearance here.
    assert action[0] == 0.6


def test_fallback_prefers_corridor_safe_actions():
    # Humans block everything; near the left edge, left turns also break the corridor.
    obs = make_obs(humans=[[(0.5, 0.5)]], path_y=-1.395)
    r = cvmm_evaluate(obs, BACKUPS)
    assert not r.safe.any() and r.corridor_safe.any() and not r.corridor_safe.all()
    action, info = HeuristicPolicy().select(obs, (0.6, 0.0))
    assert info.fallback and r.corridor_safe[info.index]
    clearance = np.where(r.corridor_safe, r.min_human_distance, -np.inf)
    assert info.index == int(np.argmax(clearance))


def test_fallback_outside_the_raise_line_heads_back_to_the_path():
    # 1.5 m left of the path, beyond the 1.4 m raise: no action passes the corridor check.
    obs = make_obs(path_y=-1.5)
    action, info = HeuristicPolicy().select(obs, (0.6, 0.0))
    assert info.fallback and not info.safe.any()
    assert info.index == int(np.argmin(info.path_deviation))
    assert action.tolist() == [0.6, -0.8]


def test_config_from_env_matches_the_environment():
    cfg = HeuristicConfig.from_env(
        RobotConfig(radius=0.25, dt=0.2),
        CrowdConfig(radius=0.35),
        TerminationConfig(human_raise_distance=0.3, corridor_raise_margin=0.1),
        corridor_width=4.0,
    )
    assert (cfg.robot_radius, cfg.human_radius, cfg.dt, cfg.corridor_half_width) == (
        0.25,
        0.35,
        0.2,
        2.0,
    )
    assert cfg.cvmm == CVMMConfig(human_raise_distance=0.3, corridor_raise_margin=0.1)
    with pytest.raises(ValueError):
        HeuristicConfig(backup_actions=())


def test_returned_actions_are_copies():
    policy = HeuristicPolicy()
    action, _ = policy.select(make_obs(), (0.6, 0.0))
    action[0] = 99.0
    again, _ = policy.select(make_obs(), (0.6, 0.0))
    assert again[0] == 0.6
