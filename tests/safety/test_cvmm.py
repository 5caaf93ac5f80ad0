import numpy as np
import pytest

from drmpc.core.config import TerminationConfig
from drmpc.core.geometry import unicycle_arc
from drmpc.safety.cvmm import (
    CVMMConfig,
    cvmm_check,
    cvmm_check_batch,
    cvmm_evaluate,
    distance_to_polyline,
    robot_rollout,
)
from support.obs import DT, H, make_obs, walker

STRAIGHT = (1.0, 0.0)
STOP = (0.0, 0.0)


def test_no_humans_everything_safe():
    obs = make_obs()
    actions = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 1.0], [0.5, -1.0]])
    assert cvmm_check(obs, actions).all()


def test_empty_slots_at_origin_are_ignored():
    # Empty slots hold zeros, i.e. the robot's own position; they must not count.
    obs = make_obs(humans=[walker((3.0, 3.0), (0.0, 0.0))])
    assert obs["humans"][3:].sum() == 0
    assert cvmm_check(obs, [STOP, STRAIGHT]).all()


def test_head_on_human_straight_unsafe_stop_and_sharp_turn_safe():
    obs = make_obs(humans=[walker((3.0, 0.0), (-1.0, 0.0))])
    # Straight at 1 m/s: the gap 3 - 2t falls below 0.82 m after 1.09 s.
    # Stopping: the human is still 1.0 m away after 2 s.
    # A slow sharp left turn stays near the origin and leaves the human's line.
    safe = cvmm_check(obs, [STRAIGHT, STOP, (0.05, 0.8)])
    assert safe.tolist() == [False, True, True]


def test_head_on_human_turn_away_at_speed_is_safe_when_far_enough():
    obs = make_obs(humans=[walker((4.0, 0.0), (-1.0, 0.0))])
    result = cvmm_evaluate(obs, [STRAIGHT, (1.0, 1.0)])
    assert result.safe.tolist() == [False, True]
    assert result.min_human_distance[1] > 0.82


def test_crossing_human():
    # The human crosses the robot's line 2 m ahead from the right, 1 m/s: at t = 2 s both
    # would be at (2, 0) if the robot drove straight at 1 m/s.
    obs = make_obs(humans=[walker((2.0, -2.0), (0.0, 1.0))])
    result = cvmm_evaluate(obs, [STRAIGHT, STOP, (0.15, 0.0)])
    assert result.safe.tolist() == [False, True, True]
    assert result.min_human_distance[0] == pytest.approx(0.0, abs=1e-6)


def test_human_walking_away_is_safe_but_the_same_human_standing_is_not():
    away = make_obs(humans=[walker((1.5, 0.0), (1.0, 0.0))])
    standing = make_obs(humans=[walker((1.5, 0.0), (0.0, 0.0))])
    assert cvmm_check(away, [STRAIGHT]).tolist() == [True]
    # Same distance kept: 1.5 m at every step.
    assert cvmm_evaluate(away, [STRAIGHT]).min_human_distance[0] == pytest.approx(1.5, abs=1e-5)
    assert cvmm_check(standing, [STRAIGHT]).tolist() == [False]


def test_standing_human_beside_the_path():
    clear = make_obs(humans=[walker((2.0, 1.0), (0.0, 0.0))])
    close = make_obs(humans=[walker((2.0, 0.7), (0.0, 0.0))])
    r = cvmm_evaluate(clear, [STRAIGHT])
    assert r.safe[0] and r.min_human_distance[0] == pytest.approx(1.0, abs=1e-5)
    assert not cvmm_check(close, [STRAIGHT])[0]
    assert cvmm_check(close, [STOP])[0]


def test_human_seen_once_is_treated_as_standing():
    # Length 1: no velocity estimate; the zeros after it must not be read as a position.
    obs = make_obs(humans=[[(2.0, 0.5)]])
    assert obs["human_lengths"][0] == 1
    r = cvmm_evaluate(obs, [STRAIGHT, STOP])
    assert r.safe.tolist() == [False, True]
    assert r.min_human_distance[0] == pytest.approx(0.5, abs=1e-5)
    assert r.min_human_distance[1] == pytest.approx(np.hypot(2.0, 0.5), abs=1e-5)


def test_velocity_uses_the_last_two_valid_positions():
    # A 3-long history: only the entries at len-2 and len-1 set the velocity.
    obs = make_obs(humans=[[(9.0, 9.0), (3.0, 0.0), (2.75, 0.0)]])
    r = cvmm_evaluate(obs, [STOP], CVMMConfig(horizon_steps=4))
    # -1 m/s along x for 1 s: ends at (1.75, 0).
    assert r.min_human_distance[0] == pytest.approx(1.75, abs=1e-5)


def test_threshold_is_radii_plus_margin():
    # Standing human whose closest approach is just outside / inside 0.82 m.
    outside = make_obs(humans=[[(1.0, 0.825)]])
    inside = make_obs(humans=[[(1.0, 0.815)]])
    assert cvmm_check(outside, [(0.5, 0.0)])[0]
    assert not cvmm_check(inside, [(0.5, 0.0)])[0]
    # Larger radii move the threshold.
    assert not cvmm_check(outside, [(0.5, 0.0)], robot_radius=0.35)[0]


def test_current_step_included_by_default():
    # A human already inside the raise distance: every action is unsafe at t = 0.
    obs = make_obs(humans=[[(-0.7, 0.0)]])
    assert not cvmm_check(obs, [STRAIGHT, STOP]).any()
    future_only = CVMMConfig(include_current=False)
    assert cvmm_check(obs, [STRAIGHT], future_only).tolist() == [True]
    # min_human_distance ignores t = 0, so it still ranks the candidates.
    r = cvmm_evaluate(obs, [STRAIGHT, STOP])
    assert r.min_human_distance[0] > r.min_human_distance[1]


def test_corridor_edge():
    # The robot is 1.39 m left of the path (the path is at y = -1.39 in its frame), parallel
    # to it; the raise is at 1.4 m.
    obs = make_obs(path_y=-1.39)
    outward, straight, inward = (1.0, 1.0), (1.0, 0.0), (1.0, -1.0)
    r = cvmm_evaluate(obs, [outward, straight, inward])
    assert r.corridor_safe.tolist() == [False, True, True]
    assert r.human_safe.all()
    expected = 1.39 + np.array([1.0 - np.cos(0.25), 0.0, -(1.0 - np.cos(0.25))])
    assert np.allclose(r.path_deviation, expected, atol=1e-5)


def test_corridor_checks_only_the_first_step():
    # An outward turn that stays inside after one step but would leave within two.
    obs = make_obs(path_y=-1.36)
    action = [(1.0, 1.0)]
    assert cvmm_check(obs, action)[0]
    assert not cvmm_check(obs, action, CVMMConfig(corridor_steps=2))[0]


def test_corridor_width_sets_the_raise():
    obs = make_obs(path_y=-1.0)
    assert cvmm_check(obs, [STRAIGHT], corridor_half_width=1.6)[0]
    assert not cvmm_check(obs, [STRAIGHT], corridor_half_width=1.1)[0]


def test_config_from_termination_and_validation():
    cfg = CVMMConfig.from_termination(TerminationConfig(human_raise_distance=0.3), horizon_steps=4)
    assert cfg.human_raise_distance == 0.3 and cfg.horizon_steps == 4
    assert cfg.corridor_raise_margin == TerminationConfig().corridor_raise_margin
    with pytest.raises(ValueError):
        CVMMConfig(horizon_steps=0)
    with pytest.raises(ValueError):
        CVMMConfig(corridor_steps=9)


def test_robot_rollout_matches_stepwise_integration():
    actions = np.array([[1.0, 0.0], [0.6, 0.8], [0.3, -1.0], [0.0, 0.5], [1.0, 1e-9]])
    x, y = robot_rollout(actions, DT, 8)
    px = py = pth = np.zeros(len(actions))
    assert np.allclose(x[:, 0], 0.0) and np.allclose(y[:, 0], 0.0)
    for k in range(1, 9):
        px, py, pth = unicycle_arc(px, py, pth, actions[:, 0], actions[:, 1], DT)
        assert np.allclose(x[:, k], px, atol=1e-12) and np.allclose(y[:, k], py, atol=1e-12)


def naive_check(obs, actions, threshold=0.82, corridor_raise=1.4, steps=8):
    """Loop-per-candidate reference: stepwise arcs, per-human prediction, dense path."""
    out = []
    path = obs["path"][:, :2].astype(np.float64)
    dense = np.concatenate(
        [np.linspace(path[i], path[i + 1], 2001) for i in range(len(path) - 1)], axis=0
    )
    for v, w in actions:
        x = y = th = 0.0
        safe = True
        for k in range(steps + 1):
            if k > 0:
                x, y, th = (float(c) for c in unicycle_arc(x, y, th, v, w, DT))
            for hist, n in zip(obs["humans"], obs["human_lengths"], strict=True):
                if n == 0:
                    continue
                cur = hist[n - 1].astype(np.float64)
                vel = (cur - hist[n - 2]) / DT if n >= 2 else np.zeros(2)
                if np.hypot(*(cur + vel * k * DT - (x, y))) < threshold:
                    safe = False
            if k == 1 and np.min(np.hypot(*(dense - (x, y)).T)) > corridor_raise:
                safe = False
        out.append(safe)
    return np.array(out)


def random_obs(rng, n_humans):
    obs = make_obs(path_y=rng.uniform(-1.5, 1.5), max_humans=max(n_humans, 1))
    for i in range(n_humans):
        length = int(rng.integers(1, H + 1))
        obs["humans"][i, :length] = walker(
            rng.uniform(-3, 3, 2), rng.uniform(-1, 1, 2), length
        ).astype(np.float32)
        obs["human_lengths"][i] = length
    return obs


def test_vectorised_check_matches_naive_loops():
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs = random_obs(rng, int(rng.integers(0, 7)))
        actions = rng.uniform([0.0, -1.0], [1.0, 1.0], (15, 2))
        assert np.array_equal(cvmm_check(obs, actions), naive_check(obs, actions))


def test_batch_matches_single():
    rng = np.random.default_rng(1)
    obs_list = [random_obs(rng, 6) for _ in range(5)]
    batch = {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
    shared = rng.uniform([0.0, -1.0], [1.0, 1.0], (15, 2))
    per_obs = rng.uniform([0.0, -1.0], [1.0, 1.0], (5, 15, 2))
    got_shared = cvmm_check_batch(batch, shared)
    got_per = cvmm_check_batch(batch, per_obs)
    assert got_shared.shape == (5, 15)
    for b, o in enumerate(obs_list):
        assert np.array_equal(got_shared[b], cvmm_check(o, shared))
        assert np.array_equal(got_per[b], cvmm_check(o, per_obs[b]))


def test_distance_to_polyline_with_clamped_end_nodes():
    nodes = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]])  # repeated end node
    pts = np.array([[[0.5, 0.3], [2.0, 0.0], [-1.0, 0.0]]])
    assert np.allclose(distance_to_polyline(pts, nodes), [[0.3, 1.0, 1.0]])
    single = np.array([[[1.0, 1.0]]])
    assert np.allclose(
        distance_to_polyline(pts, single), [[np.hypot(0.5, 0.7), 1.414213, 2.236068]]
    )


def test_single_action_and_output_dtype():
    obs = make_obs()
    safe = cvmm_check(obs, np.array(STRAIGHT, np.float32))
    assert safe.shape == (1,) and safe.dtype == np.bool_
