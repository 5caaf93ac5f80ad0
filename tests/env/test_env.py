import dataclasses
import pathlib

import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env

from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.scenario.spec import HumansSpec, load_scenario


def scenario_file(tmp_path, name="s", **spec):
    f = tmp_path / f"{name}.yaml"
    f.write_text(yaml.safe_dump(spec))
    return str(f)


@pytest.fixture
def empty_line(tmp_path):
    return scenario_file(tmp_path, path=[[0, 0], [6, 0]], humans={"count": 0})


def run(env, actions):
    out = []
    for a in actions:
        out.append(env.step(np.asarray(a, dtype=np.float32)))
        if out[-1][2] or out[-1][3]:
            break
    return out


def test_check_env_passes():
    env = PathCrowdEnv("line-up")
    check_env(env, skip_render_check=True)


def test_rgb_render():
    env = PathCrowdEnv("circle-cw", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.5, 0.0]))
    frame = env.render()
    assert frame is not None and frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_info_reports_every_reward_term():
    env = PathCrowdEnv("paper")
    env.reset(seed=1)
    _, reward, *_, info = env.step(np.array([0.8, 0.0]))
    terms = {k: v for k, v in info.items() if k.startswith("reward/")}
    assert len(terms) == 7
    assert reward == pytest.approx(sum(terms.values()))


def trajectory(seed, steps=40):
    env = PathCrowdEnv("paper")
    obs, _ = env.reset(seed=seed)
    poses = []
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(obs["mpc_actions"][0])
        poses.append(np.concatenate([env.pose, env.humans.positions.ravel()]))
        if term or trunc:
            env.reset(options={"soft": True})
    return np.array(poses)


def test_seed_determines_run():
    a, b, c = trajectory(3), trajectory(3), trajectory(4)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_success_on_empty_line(empty_line):
    env = PathCrowdEnv(empty_line)
    env.reset(seed=0)
    steps = run(env, [[1.0, 0.0]] * 100)
    info = steps[-1][4]
    assert info["outcome"] == "success" and steps[-1][2]
    assert sum(s[1] for s in steps) == pytest.approx(5 * 6.0, abs=1.6)  # 5 per metre


def test_end_deviation_bad_heading_at_goal(tmp_path):
    # A path that turns sharply at its very end: driving straight reaches the goal region
    # with the wrong heading.
    f = scenario_file(tmp_path, path=[[0, 0], [3, 0], [3, 0.2]], humans={"count": 0})
    env = PathCrowdEnv(f)
    env.reset(seed=0)
    info = run(env, [[1.0, 0.0]] * 40)[-1][4]
    assert info["outcome"] == "end_deviation"
    assert info["reward/goal"] == -5.0


def test_end_deviation_passing_end(tmp_path):
    f = scenario_file(tmp_path, path=[[0, 0], [3, 0]], humans={"count": 0})
    env = PathCrowdEnv(f)
    env.reset(seed=0)
    # Offset laterally so the goal radius is missed, then drive past the end.
    info = run(env, [[1.0, 1.0]] * 3 + [[1.0, -1.0]] * 3 + [[1.0, 0.0]] * 40)[-1][4]
    assert info["outcome"] == "end_deviation"


def test_safety_corridor_raise(empty_line):
    env = PathCrowdEnv(empty_line)
    env.reset(seed=0)
    steps = run(env, [[1.0, 1.0]] * 3 + [[1.0, 0.0]] * 30)
    info = steps[-1][4]
    assert info["outcome"] == "safety_corridor"
    assert info["reward/corridor_collision"] == -10.0
    assert info["deviation"] > 1.4


def test_safety_human_raise_on_static_person(tmp_path):
    f = scenario_file(tmp_path, path=[[0, 0], [8, 0]], humans={"count": 0, "static": [[3.0, 0.0]]})
    env = PathCrowdEnv(f)
    env.reset(seed=0)
    steps = run(env, [[1.0, 0.0]] * 40)
    info = steps[-1][4]
    assert info["outcome"] == "safety_human"
    assert info["reward/human_collision"] == -15.0
    assert info["min_human_distance"] < 0.22


def test_actuation_termination(empty_line):
    env = PathCrowdEnv(empty_line)
    env.reset(seed=0)
    steps = run(env, [[0.0, 0.0]] * 10)
    assert len(steps) == 6  # H - 1 = 6 standing actions
    assert steps[-1][4]["outcome"] == "actuation"
    assert steps[-1][4]["reward/actuation"] == -20.0


def test_timeout_truncates(empty_line):
    from drmpc.core.config import TerminationConfig
    from drmpc.env.config import EnvConfig

    env = PathCrowdEnv(empty_line, EnvConfig(termination=TerminationConfig(max_episode_steps=5)))
    env.reset(seed=0)
    steps = run(env, [[0.3, 0.0]] * 10)
    assert len(steps) == 5 and steps[-1][3] and not steps[-1][2]
    assert steps[-1][4]["outcome"] == "timeout"


def test_soft_reset_after_raise_is_non_terminal(tmp_path):
    f = scenario_file(tmp_path, path=[[0, 0], [8, 0]], humans={"count": 0, "static": [[3.0, 0.0]]})
    env = PathCrowdEnv(f)
    env.reset(seed=0)
    run(env, [[1.0, 0.0]] * 40)
    obs, info = env.reset(options={"soft": True})
    assert info["recovery_steps"] > 0
    d = np.hypot(*(env.humans.positions[0] - env.pose[:2]))
    assert d > 0.82
    assert env.localisation.distance < 1.4
    # The robot continues on the same path from where it was recovered.
    assert info["leg"] == 0 and 0.0 < info["s"] < 3.0
    assert obs["robot_velocities"].sum() == 0.0


def test_soft_reset_after_success_moves_to_next_path():
    spec = dataclasses.replace(load_scenario("paper"), humans=HumansSpec(count=0))
    env = PathCrowdEnv(spec)
    env.reset(seed=0, options={"leg": 1})  # line-up, 8 m
    for _ in range(60):
        obs, _, term, trunc, info = env.step(np.asarray(env.mpc_result.actions[0]))
        if term or trunc:
            break
    assert info["outcome"] == "success"
    _, info = env.reset(options={"soft": True})
    assert info["leg"] == 2


def test_observation_layout():
    env = PathCrowdEnv("paper")
    obs, _ = env.reset(seed=0)
    assert obs["path"].shape == (26, 4)
    # The robot starts on the path heading along it: the closest node is at the origin
    # of the robot frame with heading (cos, sin) = (1, 0).
    assert np.allclose(obs["path"][5], [0, 0, 1, 0], atol=1e-5)
    assert obs["humans"].shape == (6, 7, 2)
    for _ in range(8):
        obs, *_ = env.step(np.array([0.5, 0.0]))
    lengths = obs["human_lengths"]
    assert lengths.max() == 7
    # Slots are sorted nearest first, by the current position (at index len - 1).
    cur = obs["humans"][np.arange(6), np.maximum(lengths - 1, 0)]
    d = np.hypot(cur[:, 0], cur[:, 1])[lengths > 0]
    assert np.all(np.diff(d) >= -1e-5)
    # Past robot positions lie behind the robot after driving straight.
    assert np.all(obs["robot_positions"][:, 0] < 0)
    assert np.allclose(obs["robot_velocities"], [[0.5, 0.0]] * 6)


def test_registered_with_gymnasium():
    import gymnasium

    import drmpc  # noqa: F401  (registers the id)

    env = gymnasium.make("drmpc/PathCrowd-v0", scenario="line-up")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_acceleration_limit_and_action_delay(empty_line):
    from drmpc.core.config import RobotConfig
    from drmpc.env.config import EnvConfig

    env = PathCrowdEnv(empty_line, EnvConfig(robot=RobotConfig(max_linear_accel=0.8)))
    env.reset(seed=0)
    _, *_, info = env.step(np.array([1.0, 0.0]))
    assert info["executed_action"][0] == pytest.approx(0.2)  # 0.8 m/s^2 * 0.25 s
    env = PathCrowdEnv(empty_line, EnvConfig(robot=RobotConfig(action_delay_steps=2)))
    env.reset(seed=0)
    executed = [env.step(np.array([0.5 + 0.1 * i, 0.0]))[4]["executed_action"][0] for i in range(4)]
    assert executed == pytest.approx([0.0, 0.0, 0.5, 0.6])


def test_non_finite_action_rejected(empty_line):
    env = PathCrowdEnv(empty_line)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))


def test_replay_scenario_runs():
    root = pathlib.Path(__file__).resolve().parents[2]
    env = PathCrowdEnv(str(root / "examples/scenarios/eth-replay.yaml"))
    obs, _ = env.reset(seed=0)
    seen = 0
    for _ in range(40):
        obs, _, term, trunc, info = env.step(obs["mpc_actions"][0])
        seen = max(seen, int((obs["human_lengths"] > 0).sum()))
        assert info["reward/disturbance"] == 0.0  # replayed people do not react
        if term or trunc:
            obs, _ = env.reset(options={"soft": True})
    assert seen > 0


def test_perception_noise_misses_and_false_detections():
    from drmpc.core.config import PerceptionConfig
    from drmpc.env.config import EnvConfig

    clean = PathCrowdEnv("paper")
    noisy = PathCrowdEnv(
        "paper",
        EnvConfig(
            perception=PerceptionConfig(
                position_noise_std=0.1, miss_probability=0.3, false_detection_rate=0.5
            )
        ),
    )
    oc, _ = clean.reset(seed=2)
    on, _ = noisy.reset(seed=2)
    counts_clean, counts_noisy = [], []
    for _ in range(120):
        a = oc["mpc_actions"][0]
        oc, _, tc, _, ic = clean.step(a)
        on, _, tn, _, inn = noisy.step(a)
        counts_clean.append(int((oc["human_lengths"] > 0).sum()))
        counts_noisy.append(int((on["human_lengths"] > 0).sum()))
        # The world itself is unchanged: rewards and terminations use the true positions.
        assert np.array_equal(clean.humans.positions, noisy.humans.positions)
        assert ic["reward/disturbance"] == inn["reward/disturbance"]
        if tc or tn:
            break
    # Missed detections shorten histories; phantoms add short ones.
    assert on["human_lengths"].mean() < oc["human_lengths"].mean()
    assert noisy.builder.num_slots == clean.builder.num_slots + 4


def test_counterfactual_human_check_is_what_the_other_action_would_have_met(tmp_path):
    from drmpc.env.snapshot import restore, snapshot

    # ORCA walkers and a person standing on the path, who the robot keeps driving into.
    f = scenario_file(tmp_path, path=[[0, 0], [8, 0]], humans={"count": 4, "static": [[1.5, 0.0]]})
    env = PathCrowdEnv(f)
    cfg = env.config
    collide = cfg.robot.radius + cfg.crowd.radius
    raise_at = collide + cfg.termination.human_raise_distance
    rng = np.random.default_rng(3)
    env.reset(seed=3)
    with pytest.raises(RuntimeError, match="needs a step"):
        env.counterfactual_human_check(np.zeros(2))
    lo, hi = env.action_space.low, env.action_space.high
    raised = 0
    for _ in range(300):
        action, other = rng.uniform(lo, hi), rng.uniform(lo, hi)
        action[1] *= 0.2  # mostly ahead, toward the standing person
        # What `other` really meets: step it, then rewind and step `action` instead.
        state = snapshot(env)
        info = env.step(other)[4]
        nearest = info["min_human_distance"] + collide
        restore(env, state)
        *_, terminated, truncated, _ = env.step(action)
        assert env.counterfactual_human_check(other) == (nearest < raise_at, nearest <= collide)
        raised += nearest < raise_at
        if terminated or truncated:
            env.reset(options={"soft": True})
    assert 0 < raised < 300  # both answers occur


def test_render_marks_safety_events_and_names_the_episode():
    from drmpc.sim.render import RenderFrame, render_frame

    base = RenderFrame(np.array([[0.0, 0.0], [4.0, 0.0]]), 1.6, (1.0, 0.0, 0.0))
    plain = render_frame(RenderFrame(base.path_nodes, 1.6, base.robot_pose, legend=False))
    legend = render_frame(base)
    marked = render_frame(
        RenderFrame(base.path_nodes, 1.6, base.robot_pose, marker="override", episode="episode 2/5")
    )
    assert (legend != plain).any() and (marked != legend).any()
    # The override ring is red around the robot.
    red = (marked[..., 0] > 180) & (marked[..., 1] < 80) & (marked[..., 2] < 80)
    assert red.sum() > 50
