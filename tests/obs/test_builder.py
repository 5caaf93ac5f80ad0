import numpy as np
import pytest

from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.obs.builder import ObservationBuilder, observation_space
from drmpc.scenario.path import ReferencePath

ROBOT = RobotConfig()


def make(num_slots=3, **kw):
    return ObservationBuilder(ObservationConfig(**kw), ROBOT, num_slots)


def build(b, path, pose):
    loc = path.localise(pose[:2])
    return b.build(path, loc, np.zeros((4, 2)))


def test_human_history_left_aligned_oldest_first():
    b = make(num_slots=2)
    path = ReferencePath([[0, 0], [10, 0]])
    pose = np.array([0.0, 0.0, 0.0])
    b.reset_robot(pose)
    ids = np.array([0, 1])
    for t in range(3):
        pos = np.array([[2.0 + t, 0.0], [5.0, 1.0]])
        vis = np.array([True, t >= 1])  # the second human appears one step later
        b.push_humans(pos, ids, vis)
    obs = build(b, path, pose)
    # Nearest first: human 0 (x = 4) before human 1 (x = 5).
    assert list(obs["human_lengths"][:2]) == [3, 2]
    assert np.allclose(obs["humans"][0, :3, 0], [2.0, 3.0, 4.0])
    assert np.allclose(obs["humans"][1, :2], [[5.0, 1.0], [5.0, 1.0]])
    assert np.all(obs["humans"][0, 3:] == 0) and np.all(obs["humans"][1, 2:] == 0)
    assert obs["human_lengths"][2] == 0 and np.all(obs["humans"][2] == 0)


def test_history_capped_at_H_and_restarted_on_new_occupant():
    b = make(num_slots=1)
    for _ in range(10):
        b.push_humans(np.array([[1.0, 0.0]]), np.array([4]), np.array([True]))
    assert b._human_count[0] == 7
    b.push_humans(np.array([[1.0, 0.0]]), np.array([9]), np.array([True]))
    assert b._human_count[0] == 1
    b.push_humans(np.array([[1.0, 0.0]]), np.array([9]), np.array([False]))
    assert b._human_count[0] == 0


def test_humans_in_robot_frame():
    b = make(num_slots=1)
    path = ReferencePath([[0, 0], [0, 10]])
    pose = np.array([1.0, 1.0, np.pi / 2])
    b.reset_robot(pose)
    b.push_humans(np.array([[1.0, 3.0]]), np.array([0]), np.array([True]))
    obs = build(b, path, pose)
    assert np.allclose(obs["humans"][0, 0], [2.0, 0.0])


def test_sensor_range_and_fov():
    b = make(num_slots=3, sensor_range=4.0, fov=np.pi)
    pose = np.array([0.0, 0.0, 0.0])
    pos = np.array([[3.0, 0.0], [5.0, 0.0], [-1.0, 0.0]])
    vis = b.visible_mask(pose, pos, np.array([True, True, True]))
    assert list(vis) == [True, False, False]


def test_max_humans_keeps_nearest():
    b = make(num_slots=4, max_humans=2)
    path = ReferencePath([[0, 0], [10, 0]])
    pose = np.zeros(3)
    b.reset_robot(pose)
    pos = np.array([[4.0, 0.0], [1.0, 0.0], [3.0, 0.0], [2.0, 0.0]])
    b.push_humans(pos, np.arange(4), np.ones(4, bool))
    obs = build(b, path, pose)
    assert np.allclose(obs["humans"][:, 0, 0], [1.0, 2.0])


def test_path_state_clamped_at_ends():
    b = make()
    path = ReferencePath([[0, 0], [1.0, 0]])  # 6 nodes
    pose = np.zeros(3)
    b.reset_robot(pose)
    obs = build(b, path, pose)
    p = obs["path"]
    assert p.shape == (26, 4)
    # Nodes behind the start repeat the first node; nodes past the goal repeat the last.
    assert np.allclose(p[:6, :2], 0.0)
    assert np.allclose(p[-1, :2], [1.0, 0.0]) and np.allclose(p[10, :2], [1.0, 0.0])
    assert np.allclose(p[:, 2:], [1.0, 0.0])


def test_observation_delay_returns_state_from_k_steps_ago():
    delayed, direct = make(observation_delay_steps=2), make()
    path = ReferencePath([[0, 0], [10, 0]])
    for b in (delayed, direct):
        b.reset_robot(np.zeros(3))
    got, want = [], []
    for t in range(5):
        pose = np.array([0.2 * (t + 1), 0.0, 0.0])
        for b in (delayed, direct):
            b.push_robot(pose, np.array([0.1 * t, 0.0]))
        loc = path.localise(pose[:2])
        got.append(delayed.build(path, loc, np.zeros((4, 2))))
        want.append(direct.build(path, loc, np.zeros((4, 2))))
    # Until the delay line fills, the first state is repeated; then it lags by 2 steps.
    for t in range(5):
        assert np.array_equal(got[t]["path"], want[max(t - 2, 0)]["path"])
        assert np.array_equal(got[t]["robot_velocities"], want[max(t - 2, 0)]["robot_velocities"])


def test_space_contains_built_observation():
    b = make(num_slots=2)
    path = ReferencePath([[0, 0], [10, 0]])
    pose = np.zeros(3)
    b.reset_robot(pose)
    b.push_humans(np.array([[1.0, 0.0], [2.0, 2.0]]), np.arange(2), np.ones(2, bool))
    obs = build(b, path, pose)
    space = observation_space(ObservationConfig(), ROBOT)
    assert space.contains(obs)


@pytest.mark.parametrize("key", ["path", "robot_positions", "robot_velocities", "humans"])
def test_float32(key):
    b = make()
    path = ReferencePath([[0, 0], [10, 0]])
    b.reset_robot(np.zeros(3))
    assert build(b, path, np.zeros(3))[key].dtype == np.float32
