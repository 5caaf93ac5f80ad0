from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from drmpc.core.config import CrowdConfig
from drmpc.sim.humans import (
    Arena,
    HumanModel,
    OrcaHumans,
    PedestrianLogError,
    ReplayHumans,
    ReplaySpec,
    SocialForceHumans,
    SpawnError,
    StaticHumans,
    builtin_log,
    load_pedestrian_log,
    make_human_model,
)

DT = 0.25
CIRCLE = Arena("circle")
ROBOT_START = np.array([0.0, -4.0])


def _run(model: HumanModel, steps: int, robot_path=None, dt: float = DT):
    """Step a model with the robot following ``robot_path(k) -> (xy, v)``; yield per step."""
    for k in range(steps):
        xy, v = robot_path(k) if robot_path else (ROBOT_START, np.zeros(2))
        plan = model.plan(xy, v, dt)
        model.advance(plan.velocities, dt)
        yield k, plan


def _robot_on_circle(k: int) -> tuple[np.ndarray, np.ndarray]:
    """The paper's clockwise r=4 path at 1 m/s."""
    a = -0.5 * math.pi - k * DT / 4.0
    xy = 4.0 * np.array([math.cos(a), math.sin(a)])
    v = np.array([math.sin(a), -math.cos(a)])
    return xy, v


def _place(model, positions, goals, velocities=None) -> None:
    """Put roaming humans in a chosen configuration (controlled velocity-model checks)."""
    n = len(positions)
    model._pos[:n] = positions
    model._goals[:] = goals
    model._vel[:n] = 0.0 if velocities is None else velocities


def _min_pair_distance(x: np.ndarray) -> float:
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    d[np.diag_indices(len(x))] = np.inf
    return float(d.min())


# ---------------------------------------------------------------- ORCA


def test_orca_humans_do_not_overlap_over_10000_steps():
    crowd = CrowdConfig()
    humans = OrcaHumans(crowd, CIRCLE)
    humans.reset(np.random.default_rng(1), ROBOT_START, 0.3)
    limit = 2 * crowd.radius - crowd.overlap_tolerance
    worst = np.inf
    for _, _plan in _run(humans, 10_000, _robot_on_circle):
        worst = min(worst, _min_pair_distance(humans.positions))
    assert worst >= limit, f"humans overlapped: min centre distance {worst:.3f} m"


def test_orca_respects_speed_limit_and_spawn_spacing():
    crowd = CrowdConfig()
    # Warm start off, so positions are the raw spawn points.
    humans = OrcaHumans(replace(crowd, warm_start_steps=0), CIRCLE)
    humans.reset(np.random.default_rng(3), np.array([0.0, -5.0]), 0.3)
    x = humans.positions
    assert _min_pair_distance(x) >= crowd.min_spacing_humans
    assert np.linalg.norm(x - [0.0, -5.0], axis=1).min() >= crowd.min_spacing_robot
    radii = np.linalg.norm(x, axis=1)
    assert np.all(np.abs(radii - crowd.spawn_radius) <= crowd.spawn_noise * math.sqrt(2) + 1e-9)
    assert np.all(humans.velocities == 0.0)
    for _, plan in _run(humans, 200, _robot_on_circle):
        assert np.linalg.norm(plan.velocities, axis=1).max() <= crowd.max_speed + 1e-5


def test_orca_humans_reach_goals_and_regoal_on_the_circle():
    crowd = CrowdConfig()
    humans = OrcaHumans(crowd, CIRCLE)
    humans.reset(np.random.default_rng(2), ROBOT_START, 0.3)
    goals = humans.goals.copy()
    regoals = np.zeros(crowd.count, dtype=int)
    for _, _plan in _run(humans, 600):
        changed = np.any(humans.goals != goals, axis=1)
        # A new goal is drawn only on arrival, so the human stood near the old goal.
        reached = np.linalg.norm(humans.positions[: crowd.count] - goals, axis=1)
        assert np.all(reached[changed] < crowd.goal_tolerance)
        regoals += changed
        goals = humans.goals.copy()
    assert np.all(regoals >= 1), regoals
    radii = np.linalg.norm(humans.goals, axis=1)
    assert np.all(np.abs(radii - crowd.spawn_radius) <= crowd.spawn_noise * math.sqrt(2) + 1e-9)


def test_orca_robot_makes_humans_deviate_only_when_near():
    humans = OrcaHumans(CrowdConfig(count=2), CIRCLE)
    humans.reset(np.random.default_rng(0), ROBOT_START, 0.3)
    _place(humans, [[-3.0, 0.0], [0.0, 4.0]], [[3.0, 0.0], [0.0, 8.0]], [[1.0, 0.0], [0.0, 1.0]])
    # Robot 1.2 m ahead of human 0, walking straight at it.
    near = humans.plan(np.array([-1.8, 0.0]), np.array([-0.5, 0.0]), DT)
    assert not np.allclose(near.velocities[0], near.counterfactual[0], atol=1e-3)
    assert near.velocities[0, 0] < near.counterfactual[0, 0]  # slows down or turns away
    # Counterfactual: straight to the goal at the preferred speed.
    np.testing.assert_allclose(near.counterfactual[0], [1.0, 0.0], atol=1e-5)
    # Beyond the ORCA neighbour distance the robot is invisible: identical velocities.
    far = humans.plan(np.array([100.0, 100.0]), np.zeros(2), DT)
    np.testing.assert_array_equal(far.velocities, far.counterfactual)


def test_orca_invisible_robot_has_no_effect():
    humans = OrcaHumans(CrowdConfig(count=1, robot_visible=False), CIRCLE)
    humans.reset(np.random.default_rng(0), ROBOT_START, 0.3)
    _place(humans, [[-3.0, 0.0]], [[3.0, 0.0]])
    plan = humans.plan(np.array([-2.5, 0.0]), np.zeros(2), DT)
    np.testing.assert_array_equal(plan.velocities, plan.counterfactual)
    np.testing.assert_allclose(plan.velocities[0], [1.0, 0.0], atol=1e-5)


def _trajectory(model_cls, seed: int, steps: int = 150) -> np.ndarray:
    humans = model_cls(CrowdConfig(), CIRCLE)
    humans.reset(np.random.default_rng(seed), ROBOT_START, 0.3)
    out = [humans.positions.copy()]
    for _ in _run(humans, steps, _robot_on_circle):
        out.append(humans.positions.copy())
    return np.array(out)


@pytest.mark.parametrize("model_cls", [OrcaHumans, SocialForceHumans])
def test_same_seed_same_trajectory(model_cls):
    a, b = _trajectory(model_cls, 7), _trajectory(model_cls, 7)
    np.testing.assert_array_equal(a, b)
    c = _trajectory(model_cls, 8)
    assert not np.allclose(a, c)


def test_warm_start_moves_humans_before_the_robot_acts():
    crowd = CrowdConfig()
    cold = OrcaHumans(replace(crowd, warm_start_steps=0), CIRCLE)
    warm = OrcaHumans(crowd, CIRCLE)
    cold.reset(np.random.default_rng(5), ROBOT_START, 0.3)
    warm.reset(np.random.default_rng(5), ROBOT_START, 0.3)
    # Same spawn draws, then 6 steps of walking at up to 1 m/s.
    moved = np.linalg.norm(warm.positions - cold.positions, axis=1)
    assert np.all(moved > 0.5) and np.all(moved <= crowd.warm_start_steps * DT + 1e-6)
    assert np.all(np.linalg.norm(warm.velocities, axis=1) > 0.1)


def test_static_humans_never_move_and_are_avoided():
    crowd = CrowdConfig()
    static = np.array([[0.0, 0.0], [1.5, 1.5], [-2.0, 1.0]])
    humans = OrcaHumans(crowd, CIRCLE, static)
    humans.reset(np.random.default_rng(4), ROBOT_START, 0.3)
    assert humans.num_slots == crowd.count + 3
    assert np.all(humans.active)
    np.testing.assert_array_equal(humans.ids, np.arange(crowd.count + 3))
    closest = np.inf
    for _, plan in _run(humans, 2000, _robot_on_circle):
        np.testing.assert_array_equal(humans.positions[crowd.count :], static)
        assert np.all(plan.velocities[crowd.count :] == 0.0)
        assert np.all(humans.velocities[crowd.count :] == 0.0)
        roaming = humans.positions[: crowd.count]
        closest = min(closest, np.linalg.norm(roaming[:, None] - static[None], axis=-1).min())
    assert closest >= 2 * crowd.radius - crowd.overlap_tolerance


def test_model_arrays_are_read_only():
    humans = OrcaHumans(CrowdConfig(), CIRCLE)
    humans.reset(np.random.default_rng(0), ROBOT_START, 0.3)
    with pytest.raises(ValueError):
        humans.positions[0, 0] = 1.0


def test_box_arena_spawns_and_goals_inside_bounds():
    arena = Arena("box", bounds=(0.0, 0.0, 6.0, 4.0))
    humans = OrcaHumans(CrowdConfig(warm_start_steps=0), arena)
    humans.reset(np.random.default_rng(0), np.array([-5.0, -5.0]), 0.3)
    for _, _plan in _run(humans, 400, lambda k: (np.array([-5.0, -5.0]), np.zeros(2))):
        assert np.all((humans.goals >= [0.0, 0.0]) & (humans.goals <= [6.0, 4.0]))


def test_overcrowded_arena_raises_clear_error():
    crowd = CrowdConfig(count=60)  # far more than a radius-5 ring with 0.8 m spacing holds
    humans = OrcaHumans(crowd, CIRCLE)
    with pytest.raises(SpawnError, match="could not place human .* of 60"):
        humans.reset(np.random.default_rng(0), ROBOT_START, 0.3)


# ---------------------------------------------------------------- social force


def test_social_force_walks_to_goal():
    humans = SocialForceHumans(CrowdConfig(count=1), CIRCLE)
    humans.reset(np.random.default_rng(0), ROBOT_START, 0.3)
    _place(humans, [[-3.0, 0.0]], [[3.0, 0.0]])
    far = np.array([100.0, 100.0])
    dist = [6.0]
    for _ in range(16):
        plan = humans.plan(far, np.zeros(2), DT)
        # exp(-470) from the distant robot: not zero, but nothing.
        np.testing.assert_allclose(plan.velocities, plan.counterfactual, atol=1e-12)
        humans.advance(plan.velocities, DT)
        dist.append(float(np.linalg.norm(humans.positions[0] - [3.0, 0.0])))
    assert np.all(np.diff(dist) < 0)
    # Relaxes to the preferred speed within a few relaxation times.
    np.testing.assert_allclose(np.linalg.norm(humans.velocities[0]), 1.0, atol=0.05)


def test_social_force_repels_from_robot_and_others():
    crowd = CrowdConfig(count=2)
    humans = SocialForceHumans(crowd, CIRCLE)
    humans.reset(np.random.default_rng(0), ROBOT_START, 0.3)
    start = [[-1.0, 0.0], [0.0, 5.0]]
    _place(humans, start, [[3.0, 0.0], [0.0, 9.0]], [[1.0, 0.0], [0.0, 1.0]])
    robot = np.array([0.0, 0.1])
    plan = humans.plan(robot, np.zeros(2), DT)
    push = plan.velocities[0] - plan.counterfactual[0]
    assert np.dot(push, np.asarray(start[0]) - robot) > 0.05
    assert np.linalg.norm(plan.velocities[0]) <= crowd.max_speed + 1e-9
    # Two humans walking head-on: each is pushed back relative to walking alone.
    _place(humans, [[-0.5, 0.0], [0.5, 0.05]], [[3.0, 0.0], [-3.0, 0.05]])
    pair = humans.plan(np.array([100.0, 100.0]), np.zeros(2), DT).velocities
    alone = SocialForceHumans(CrowdConfig(count=1), CIRCLE)
    alone.reset(np.random.default_rng(0), ROBOT_START, 0.3)
    _place(alone, [[-0.5, 0.0]], [[3.0, 0.0]])
    solo = alone.plan(np.array([100.0, 100.0]), np.zeros(2), DT).velocities
    assert pair[0, 0] < solo[0, 0] - 0.05


def test_social_force_static_humans_never_move():
    static = np.array([[0.0, 0.0]])
    humans = SocialForceHumans(CrowdConfig(), CIRCLE, static)
    humans.reset(np.random.default_rng(0), ROBOT_START, 0.3)
    for _ in _run(humans, 300, _robot_on_circle):
        np.testing.assert_array_equal(humans.positions[-1], static[0])


# ---------------------------------------------------------------- static only


def test_static_humans_model():
    static = np.array([[1.0, 2.0], [3.0, -1.0]])
    model = make_human_model(CrowdConfig(count=0), CIRCLE, static, None)
    assert isinstance(model, StaticHumans)
    model.reset(np.random.default_rng(0), ROBOT_START, 0.3)
    for _, plan in _run(model, 10):
        assert np.all(plan.velocities == 0) and np.all(plan.counterfactual == 0)
    np.testing.assert_array_equal(model.positions, static)
    assert model.num_slots == 2 and np.all(model.active)
    empty = make_human_model(CrowdConfig(count=0), CIRCLE, np.zeros((0, 2)), None)
    assert empty.num_slots == 0


# ---------------------------------------------------------------- factory


def test_factory_dispatch_and_errors(tmp_path):
    assert isinstance(make_human_model(CrowdConfig(), CIRCLE, None, None), OrcaHumans)
    sf = make_human_model(CrowdConfig(model="social_force"), CIRCLE, None, None)
    assert isinstance(sf, SocialForceHumans)
    with pytest.raises(ValueError, match="'rvo3'"):
        make_human_model(CrowdConfig(model="rvo3"), CIRCLE, None, None)
    with pytest.raises(ValueError, match="replay"):
        make_human_model(CrowdConfig(model="replay"), CIRCLE, None, None)
    log = _write_log(tmp_path)
    replay = make_human_model(
        CrowdConfig(model="replay"), CIRCLE, np.array([[0.0, 0.0]]), ReplaySpec(log)
    )
    assert isinstance(replay, ReplayHumans) and replay.num_slots == 3


# ---------------------------------------------------------------- logs and replay

# ped 1: frames 0-4 along x; ped 2: frames 2-6 along y at x=10; ped 3: frames 5-8 (takes the
# slot ped 1 left). At most 2 people at once.
LOG_ROWS = (
    [(f, 1, float(f), 0.0) for f in range(0, 5)]
    + [(f, 2, 10.0, 0.5 * f) for f in range(2, 7)]
    + [(f, 3, -float(f), 1.0) for f in range(5, 9)]
)


def _write_log(tmp_path: Path, rows=LOG_ROWS, name: str = "log.txt") -> Path:
    path = tmp_path / name
    lines = [f"{f}\t{p}\t{x:.4f}\t{y:.4f}" for f, p, x, y in sorted(rows)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _logged(ped: int, frame: int) -> np.ndarray | None:
    for f, p, x, y in LOG_ROWS:
        if p == ped and f == frame:
            return np.array([x, y])
    return None


def _replay(tmp_path, **spec) -> ReplayHumans:
    spec.setdefault("random_start", False)
    spec.setdefault("loop", False)
    model = ReplayHumans(ReplaySpec(_write_log(tmp_path), **spec), radius=0.3)
    model.reset(np.random.default_rng(0), np.zeros(2), 0.3)
    return model


def _present(model: ReplayHumans) -> dict[int, np.ndarray]:
    return {
        int(i): model.positions[s].copy()
        for s, i in enumerate(model.ids)
        if model.active[s] and i >= 0
    }


def test_replay_reproduces_log_at_log_times(tmp_path):
    model = _replay(tmp_path)
    assert model.num_slots == 2
    for frame in range(0, 12):
        present = _present(model)
        expected = {p: _logged(p, frame) for p in (1, 2, 3) if _logged(p, frame) is not None}
        assert present.keys() == expected.keys(), frame
        for p, xy in expected.items():
            np.testing.assert_array_equal(present[p], xy)
        plan = model.plan(np.zeros(2), np.zeros(2), 0.4)
        model.advance(plan.velocities, 0.4)
    assert not model.active.any()  # no loop: the scene stays empty after the log


def test_replay_interpolates_and_differentiates(tmp_path):
    model = _replay(tmp_path)
    plan = model.plan(np.zeros(2), np.zeros(2), 0.2)
    np.testing.assert_array_equal(plan.velocities, plan.counterfactual)
    slot1 = int(np.flatnonzero(model.ids == 1)[0])
    np.testing.assert_allclose(plan.velocities[slot1], [2.5, 0.0])  # 1 m per 0.4 s
    model.advance(plan.velocities, 0.2)
    np.testing.assert_allclose(model.positions[slot1], [0.5, 0.0])
    np.testing.assert_allclose(model.velocities[slot1], [2.5, 0.0])
    for _ in range(6):  # to t = 1.4 s = frame 3.5
        model.advance(model.plan(np.zeros(2), np.zeros(2), 0.2).velocities, 0.2)
    present = _present(model)
    np.testing.assert_allclose(present[1], [3.5, 0.0])
    np.testing.assert_allclose(present[2], [10.0, 1.75])
    assert 3 not in present


def test_replay_entering_and_leaving(tmp_path):
    model = _replay(tmp_path)
    seen = []
    for _ in range(40):
        seen.append(set(_present(model)))
        model.advance(model.plan(np.zeros(2), np.zeros(2), 0.1).velocities, 0.1)
    # ped 1 leaves after frame 4 (t = 1.6 s); ped 3 enters at frame 5 (t = 2.0 s).
    assert seen[16] == {1, 2} and seen[17] == {2} and seen[19] == {2}
    assert seen[20] == {2, 3}
    # ped 2's last frame is 6 (t = 2.4 s), ped 3's is 8 (t = 3.2 s).
    assert seen[24] == {2, 3} and seen[25] == {3}
    assert seen[32] == {3} and seen[33] == set() and seen[39] == set()
    # ped 3 reuses the slot ped 1 occupied.
    model2 = _replay(tmp_path)
    slot1 = int(np.flatnonzero(model2.ids == 1)[0])
    for _ in range(5):
        model2.advance(model2.plan(np.zeros(2), np.zeros(2), 0.4).velocities, 0.4)
    assert model2.ids[slot1] == 3


def test_replay_velocity_at_track_end_uses_last_segment(tmp_path):
    model = _replay(tmp_path)
    for _ in range(4):  # frame 4: ped 1's last frame
        model.advance(model.plan(np.zeros(2), np.zeros(2), 0.4).velocities, 0.4)
    plan = model.plan(np.zeros(2), np.zeros(2), 0.25)
    slot1 = int(np.flatnonzero(model.ids == 1)[0])
    np.testing.assert_allclose(plan.velocities[slot1], [2.5, 0.0])


def test_replay_offset_transform(tmp_path):
    model = _replay(tmp_path, offset=(1.0, 2.0, math.pi / 2))
    for _ in range(3):
        model.advance(model.plan(np.zeros(2), np.zeros(2), 0.4).velocities, 0.4)
    present = _present(model)  # frame 3
    # R(pi/2) (x, y) + (1, 2) = (1 - y, 2 + x)
    np.testing.assert_allclose(present[1], [1.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(present[2], [1.0 - 1.5, 12.0], atol=1e-12)
    plan = model.plan(np.zeros(2), np.zeros(2), 0.4)
    slot2 = int(np.flatnonzero(model.ids == 2)[0])
    np.testing.assert_allclose(plan.velocities[slot2], [-1.25, 0.0], atol=1e-12)


def test_replay_loops_and_random_start_is_seeded(tmp_path):
    model = _replay(tmp_path, loop=True)
    for _ in range(8):
        model.advance(model.plan(np.zeros(2), np.zeros(2), 0.4).velocities, 0.4)
    assert set(_present(model)) == {3}  # frame 8, the last
    model.advance(model.plan(np.zeros(2), np.zeros(2), 0.2).velocities, 0.2)
    assert not model.active.any()  # between the last frame and the restart
    model.advance(model.plan(np.zeros(2), np.zeros(2), 0.2).velocities, 0.2)
    assert set(_present(model)) == {1}  # frame 0 again, one frame period after frame 8
    np.testing.assert_array_equal(_present(model)[1], [0.0, 0.0])

    spec = ReplaySpec(_write_log(tmp_path), random_start=True)
    starts = []
    for seed in (0, 0, 1):
        m = ReplayHumans(spec, radius=0.3)
        m.reset(np.random.default_rng(seed), np.array([50.0, 50.0]), 0.3)
        starts.append(m.time)
    assert starts[0] == starts[1] != starts[2]


def test_replay_static_humans_are_extra_slots(tmp_path):
    static = np.array([[5.0, 5.0]])
    model = ReplayHumans(ReplaySpec(_write_log(tmp_path), random_start=False), 0.3, static)
    model.reset(np.random.default_rng(0), np.zeros(2), 0.3)
    assert model.num_slots == 3 and model.active[2] and model.ids[2] == 4
    for _ in range(30):
        model.advance(model.plan(np.zeros(2), np.zeros(2), 0.4).velocities, 0.4)
        np.testing.assert_array_equal(model.positions[2], static[0])
        assert model.active[2]


@pytest.mark.parametrize(
    ("name", "rows", "peds", "slots"),
    [
        ("eth", 8908, 360, 27),
        ("hotel", 6543, 389, 18),
        ("zara1", 5153, 148, 20),
    ],
)
def test_builtin_logs(name, rows, peds, slots):
    log = builtin_log(name)
    assert log.num_rows == rows and len(log.pedestrian_ids) == peds
    model = ReplayHumans(ReplaySpec(name), radius=0.3)
    assert model.num_slots == slots  # README: most pedestrians in one frame
    model.reset(np.random.default_rng(0), np.zeros(2), 0.3)
    for _ in range(40):
        plan = model.plan(np.zeros(2), np.zeros(2), DT)
        model.advance(plan.velocities, DT)
        ids = model.ids[model.active]
        assert len(set(ids.tolist())) == len(ids)


def test_builtin_log_unknown_name():
    with pytest.raises(ValueError, match="univ.*eth, hotel, zara1"):
        builtin_log("univ")


@pytest.mark.parametrize(
    ("text", "line", "what"),
    [
        ("0\t1\t1.0\t2.0\n1\t1\t1.5\n", 2, "expected 4 columns"),
        ("0 1 1.0 2.0\n1 1 abc 2.0\n", 2, "x is not a number"),
        ("0 1 1.0 2.0\n1e30 1 1.0 2.0\n", 2, "frame must lie in [-1e+09, 1e+09]"),
        (f"0 {2**70} 1.0 2.0\n", 1, "ped_id must lie in"),
        ("0 1 1.7e308 -1.7e308\n", 1, "x must lie in [-10000, 10000]"),
        ("0 1 1.0 2.0\n\n1 1 nan 2.0\n", 3, "not finite"),
        ("0 1 1.0 inf\n", 1, "not finite"),
        ("frame ped_id x y\n0 1 1.0 2.0\n", 1, "is not a number"),
        ("0.5 1 1.0 2.0\n", 1, "not an integer"),
        ("0 1 1.0 2.0\n0 1 1.0 2.0\n", 2, "duplicate row"),
    ],
)
def test_loader_errors_name_file_and_line(tmp_path, text, line, what):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(PedestrianLogError) as err:
        load_pedestrian_log(path)
    message = str(err.value)
    assert f"{path}:{line}:" in message and what in message
    assert "abc" not in message and "1.7e308" not in message  # the file's content is not quoted
    assert "\n" not in message


def test_loader_empty_and_missing_files(tmp_path):
    empty = tmp_path / "empty.txt"
    empty.write_text("\n# only a comment\n")
    with pytest.raises(PedestrianLogError, match=f"{empty}: no data rows"):
        load_pedestrian_log(empty)
    missing = tmp_path / "nope.txt"
    with pytest.raises(FileNotFoundError, match="nope.txt"):
        load_pedestrian_log(missing)
    with pytest.raises(FileNotFoundError, match="nope.txt"):
        ReplayHumans(ReplaySpec(missing), radius=0.3)


def test_loader_accepts_whitespace_and_unsorted_rows(tmp_path):
    path = tmp_path / "ws.txt"
    path.write_text("1   7  2.0 3.0\n0 7 1.0 2.0\n0\t3\t-1 -2\n")
    log = load_pedestrian_log(path)
    np.testing.assert_array_equal(log.frames, [0, 0, 1])
    np.testing.assert_array_equal(log.ped_ids, [3, 7, 7])
    np.testing.assert_array_equal(log.xy, [[-1, -2], [1, 2], [2, 3]])


def test_loader_refuses_a_frame_span_it_cannot_tabulate(tmp_path):
    path = tmp_path / "span.txt"
    path.write_text("0 1 1.0 2.0\n5000000 1 1.0 2.0\n")
    with pytest.raises(PedestrianLogError, match="frames span 5,000,000, more than 1,000,000"):
        load_pedestrian_log(path)
