"""The real-robot controller against the simulator, and its handling of bad or late input."""

import math

import numpy as np
import pytest

from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.core.files import CheckpointError
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.eval.policies import make_policy
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer
from drmpc.runtime import Command, Controller, ControllerConfig
from drmpc.runtime.command import MODES
from drmpc.runtime.controller import load_checkpoint_policy
from drmpc.scenario.path import ReferencePath
from support.agents import TINY_AGENT

DT = 0.25
LINE = [[0.0, 0.0], [10.0, 0.0]]


def people_of(env):
    """The env's humans as (id, x, y) rows, id = slot index, active slots only."""
    hm = env.humans
    return [(i, *hm.positions[i]) for i in range(hm.num_slots) if hm.active[i]]


def run_against_env(policy_spec, legs=(0, 1), steps=80):
    """Drive the env with its own policy; the controller, fed the same inputs, must agree.

    A fresh env and controller per episode: the MPC's OSQP workspace adapts internally, so
    only two trackers with the same solve history give bit-identical plans.
    """
    commands = []
    for leg in legs:
        env = PathCrowdEnv("paper")
        obs, _ = env.reset(seed=leg, options={"leg": leg})
        policy = make_policy(policy_spec, env)
        ctrl = Controller(policy_spec, env.path, env.spec_scenario.corridor_width)
        r = env.config.robot
        for k in range(steps):
            cmd = ctrl.tick(k * DT, env.pose, env.velocity, people_of(env))
            expected = np.clip(policy.act(obs, env), [r.v_min, -r.w_max], [r.v_max, r.w_max])
            assert cmd.mode == "policy", (leg, k, cmd)
            state = ctrl.last_observation
            for key, value in obs.items():
                assert np.array_equal(state[key], value), (leg, k, key)
            assert cmd.action == (float(expected[0]), float(expected[1])), (leg, k, cmd)
            assert cmd.history_restarted == (k == 0)
            commands.append(cmd)
            obs, _, terminated, truncated, _ = env.step(expected)
            if terminated or truncated:
                break
    return commands


def test_mpc_matches_env():
    cmds = run_against_env("mpc")
    assert all(c.action == c.a_mpc for c in cmds)
    assert all(c.ood is None and c.overridden is None and c.alpha is None for c in cmds)


def test_heuristic_matches_env():
    cmds = run_against_env("heuristic", legs=(0, 1, 2))
    assert all(c.overridden is not None for c in cmds)
    # The CVMM filter must have acted at least once, or the comparison proved little.
    assert any(c.overridden for c in cmds)


@pytest.fixture(scope="module", params=["dr-mpc", "dr-mpc-ood"])
def checkpoint(request, tmp_path_factory):
    train = TrainConfig(
        model=request.param,
        steps=30,
        batch_size=8,
        warmup_steps=10,
        log_every=10,
        checkpoint_every=30,
        window=10,
        tensorboard=False,
        threads=1,
    )
    out = tmp_path_factory.mktemp(request.param)
    return str(Trainer(ExperimentConfig(train=train, agent=TINY_AGENT), out, progress=False).run())


def test_checkpoint_matches_learned_policy(checkpoint):
    cmds = run_against_env(checkpoint, legs=(0, 3), steps=40)
    assert all(c.cell is not None and 0.0 <= c.alpha <= 1.0 for c in cmds)
    if load_checkpoint_policy(checkpoint).kind == "dr-mpc-ood":
        # 30 steps never fit the detector: every state is OOD and the filter always runs.
        assert all(c.ood is True and c.overridden is not None for c in cmds)
    else:
        assert all(c.ood is None and c.overridden is None for c in cmds)


def test_compiled_controller_matches_eager(checkpoint):
    env = PathCrowdEnv("paper")
    env.reset(seed=3, options={"leg": 1})
    width = env.spec_scenario.corridor_width
    eager = Controller(checkpoint, env.path, width)
    compiled = Controller(checkpoint, env.path, width, ControllerConfig(compile=True))
    assert compiled._checkpoint is not None and compiled._checkpoint.agent.compiled
    for k in range(30):
        people = people_of(env)
        a = eager.tick(k * DT, env.pose, env.velocity, people)
        b = compiled.tick(k * DT, env.pose, env.velocity, people)
        np.testing.assert_allclose(b.action, a.action, rtol=1e-5, atol=1e-6)
        assert (b.mode, b.cell, b.ood, b.overridden) == (a.mode, a.cell, a.ood, a.overridden)
        _, _, terminated, truncated, _ = env.step(np.asarray(a.action))
        if terminated or truncated:
            break


def test_checkpoint_config_mismatch_names_fields(checkpoint):
    cfg = ControllerConfig(obs=ObservationConfig(max_humans=4, history=5))
    with pytest.raises(CheckpointError, match="obs config.*history.*max_humans"):
        Controller(checkpoint, LINE, config=cfg)
    with pytest.raises(CheckpointError, match="robot config.*v_max"):
        Controller(checkpoint, LINE, config=ControllerConfig(robot=RobotConfig(v_max=0.5)))
    # The simulator-only delays are not the network's business: accepted.
    ok = ControllerConfig(obs=ObservationConfig(observation_delay_steps=0))
    Controller(checkpoint, LINE, config=ok)


def test_checkpoint_no_people_tracks_path(checkpoint):
    ctrl = Controller(checkpoint, LINE)
    for k in range(5):
        cmd = ctrl.tick(k * DT, (0.25 * k, 0.1, 0.05), (0.9, 0.0), [])
        assert cmd.mode == "path_tracking_no_people"
        assert cmd.action == cmd.a_mpc
        assert cmd.ood is None and cmd.alpha is None


def test_no_people_is_path_tracking():
    ctrl = Controller("heuristic", LINE)
    pose = np.array([0.0, 0.3, 0.1])
    for k in range(6):
        cmd = ctrl.tick(k * DT, pose, (0.8, 0.0), None if k % 2 else [])
        assert cmd.mode == "path_tracking_no_people"
        assert cmd.people_in_state == 0
        assert cmd.action == cmd.a_mpc
        assert cmd.s == pytest.approx(0.25 * k) and cmd.deviation == pytest.approx(0.3 - 0.02 * k)
        pose = pose + [0.25, -0.02, 0.0]
    # Switched off, the policy runs on every state (what the simulator does).
    ctrl = Controller(
        "heuristic", LINE, config=ControllerConfig(path_tracking_without_people=False)
    )
    cmd = ctrl.tick(0.0, (0.0, 0.0, 0.0), (0.0, 0.0), [])
    assert cmd.mode == "policy" and cmd.overridden is False


def test_stale_people_are_dropped():
    ctrl = Controller("heuristic", LINE)
    crowd = [(7, 2.0, 0.5)]
    assert ctrl.tick(0.0, (0, 0, 0), (0, 0), crowd).people_in_state == 1
    cmd = ctrl.tick(0.25, (0.25, 0, 0), (1, 0), crowd, people_stamp=0.0)
    assert cmd.mode == "policy" and cmd.people_in_state == 1
    cmd = ctrl.tick(0.75, (0.5, 0, 0), (1, 0), crowd, people_stamp=0.0)  # 0.75 s old
    assert cmd.mode == "path_tracking_no_people" and cmd.people_in_state == 0
    assert ctrl.tracked_people == {}
    with pytest.raises(ValueError, match="people_stamp.*after"):
        ctrl.tick(1.0, (0.75, 0, 0), (1, 0), crowd, people_stamp=1.5)


def test_stale_pose_stops_and_restarts():
    ctrl = Controller("mpc", LINE)
    assert ctrl.tick(0.3, None, None).mode == "stopped_stale_pose"  # no pose ever
    first = ctrl.tick(0.5, (0.0, 0.0, 0.0), (0.0, 0.0))
    assert first.mode == "path_tracking_no_people" and first.v > 0.5
    held = ctrl.tick(0.75, None, None)
    assert held.mode == "holding_missing_pose" and held.action == first.action
    held = ctrl.tick(1.0, None, None)  # 0.5 s since the pose: still within the timeout
    assert held.mode == "holding_missing_pose"
    stop = ctrl.tick(1.25, None, None)
    assert stop.mode == "stopped_stale_pose" and stop.action == (0.0, 0.0)
    assert ctrl.tick(1.5, None, (0.3, 0.0)).action == (0.0, 0.0)
    back = ctrl.tick(1.75, (0.7, 0.0, 0.0), (0.0, 0.0))
    assert back.mode == "path_tracking_no_people" and back.history_restarted
    assert not np.any(ctrl.last_observation["robot_velocities"])


def test_late_and_early_ticks():
    ctrl = Controller("mpc", LINE)
    ctrl.tick(0.0, (0, 0, 0), (0, 0), [(1, 3.0, 1.0)])
    cmd = ctrl.tick(0.5, (0.5, 0, 0), (1.0, 0.1), [(1, 3.0, 1.0)])  # one tick missed
    assert not cmd.history_restarted and cmd.gap_s == pytest.approx(0.5)
    assert ctrl.last_observation["human_lengths"][0] == 2
    np.testing.assert_allclose(ctrl.last_observation["robot_velocities"][-1], [1.0, 0.1])
    early = ctrl.tick(0.6, (0.6, 0, 0), (1.0, 0.0), [(1, 3.0, 1.0)])
    assert early.mode == "repeated_early_tick" and early.action == cmd.action
    assert ctrl.last_observation["human_lengths"][0] == 2  # the early tick pushed nothing
    late = ctrl.tick(1.3, (1.3, 0, 0), (1.0, 0.0), [(1, 3.0, 1.0)])  # 0.8 s > 2.5 periods
    assert late.history_restarted and late.gap_s == pytest.approx(0.8)
    assert ctrl.last_observation["human_lengths"][0] == 1
    assert not np.any(ctrl.last_observation["robot_velocities"])


def test_time_must_increase():
    ctrl = Controller("mpc", LINE)
    ctrl.tick(1.0, (0, 0, 0), (0, 0))
    for t in (1.0, 0.9):
        with pytest.raises(ValueError, match="t must increase"):
            ctrl.tick(t, (0, 0, 0), (0, 0))
    assert ctrl.tick(1.25, (0.25, 0, 0), (1, 0)).mode == "path_tracking_no_people"
    ctrl.reset()
    assert ctrl.tick(0.0, (0, 0, 0), (0, 0)).history_restarted  # a new timeline


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"t": math.nan}, "t must be finite"),
        ({"pose": (0.0, math.nan, 0.0)}, "pose must be finite"),
        ({"pose": (0.0, 0.0)}, r"pose must be \(x, y, theta\)"),
        ({"pose": "abc"}, "pose must be"),
        ({"velocity": (math.inf, 0.0)}, "velocity must be finite"),
        ({"velocity": (1.0, 0.0, 0.0)}, r"velocity must be \(v, w\)"),
        ({"people": [(1, 2.0, math.nan)]}, "people row 0 is not finite"),
        ({"people": [(1, 2.0)]}, r"people must be \(id, x, y\) rows"),
        ({"people": [(1, 2.0, 0.0), (2, 1.0)]}, "people must be"),
        ({"people": [(1.5, 2.0, 0.0)]}, "id must be an integer"),
        ({"people": [(3, 2.0, 0.0), (3, 1.0, 0.0)]}, r"unique; repeated: \[3\]"),
        ({"people_stamp": math.nan}, "people_stamp must be finite"),
    ],
)
def test_garbled_inputs_rejected_state_unchanged(kwargs, name):
    ctrl = Controller("mpc", LINE)
    good = ctrl.tick(0.0, (0, 0, 0), (0, 0), [(1, 3.0, 1.0)])
    args = {"t": 0.25, "pose": (0.25, 0, 0), "velocity": (1, 0), "people": [(1, 3.0, 1.0)]}
    with pytest.raises(ValueError, match=name):
        ctrl.tick(**{**args, **kwargs})
    # The rejected tick left no trace: the same tick now goes through as a normal step.
    cmd = ctrl.tick(**args)
    assert cmd.mode == "policy" and cmd.gap_s == 0.25 and not cmd.history_restarted
    assert ctrl.last_observation["human_lengths"][0] == 2
    assert good.mode == "policy"


def test_person_ids_come_and_go():
    ctrl = Controller("mpc", LINE, config=ControllerConfig(max_tracked_people=3))
    pose = (0.0, 0.0, 0.0)
    # Distinct distances so that the state's rows (nearest first) are known: 10, 20, 30.
    a, b, c, d = (10, 1.0, 0.0), (20, 2.0, 0.0), (30, 3.0, 0.0), (40, 1.5, 0.0)
    ctrl.tick(0.0, pose, (0, 0), [c, a, b])
    assert ctrl.tracked_people == {30: 0, 10: 1, 20: 2}
    ctrl.tick(0.25, pose, (0, 0), [a, b, c])
    assert ctrl.last_observation["human_lengths"][:3].tolist() == [2, 2, 2]
    ctrl.tick(0.5, pose, (0, 0), [a, c])  # 20 leaves: its slot is freed
    assert ctrl.tracked_people == {30: 0, 10: 1}
    assert ctrl.last_observation["human_lengths"][:3].tolist() == [3, 3, 0]
    ctrl.tick(0.75, pose, (0, 0), [a, c, d])  # 40 takes the free slot with a fresh history
    assert ctrl.tracked_people == {30: 0, 10: 1, 40: 2}
    obs = ctrl.last_observation
    assert obs["human_lengths"][:3].tolist() == [4, 1, 4]  # 10, 40, 30 by distance
    np.testing.assert_allclose(obs["humans"][1, 0], [1.5, 0.0])
    ctrl.tick(1.0, pose, (0, 0), [a, c, d, b])  # no slot left for 20: ignored this tick
    assert ctrl.tracked_people == {30: 0, 10: 1, 40: 2}
    ctrl.tick(1.25, pose, (0, 0), [b])  # everyone else leaves; 20 comes back, starts over
    assert ctrl.tracked_people == {20: 0}
    assert ctrl.last_observation["human_lengths"][:2].tolist() == [1, 0]


def test_more_newcomers_than_slots_keeps_the_nearest():
    ctrl = Controller("mpc", LINE, config=ControllerConfig(max_tracked_people=2))
    ctrl.tick(0.0, (0, 0, 0), (0, 0), [(1, 5.0, 0.0), (2, 1.0, 0.0), (3, 2.0, 0.0)])
    assert set(ctrl.tracked_people) == {2, 3}


def test_goal_reached_stops_and_latches():
    ctrl = Controller("mpc", LINE)
    cmd = ctrl.tick(0.0, (9.0, 0.0, 0.0), (1.0, 0.0))
    assert cmd.mode == "path_tracking_no_people" and not ctrl.goal_reached
    cmd = ctrl.tick(0.25, (9.8, 0.05, 0.0), (1.0, 0.0))
    assert cmd.mode == "stopped_goal_reached" and cmd.action == (0.0, 0.0)
    assert ctrl.goal_reached
    assert ctrl.tick(0.5, (9.0, 0.0, 0.0), (0.0, 0.0)).mode == "stopped_goal_reached"
    ctrl.reset(s_hint=9.0)
    assert not ctrl.goal_reached
    assert ctrl.tick(0.0, (9.0, 0.0, 0.0), (0.0, 0.0)).mode == "path_tracking_no_people"


def test_path_forms_and_errors(tmp_path):
    from_scenario = Controller("mpc", "line-up")
    assert from_scenario.corridor_width == pytest.approx(3.2)
    np.testing.assert_allclose(from_scenario.path.nodes, PathCrowdEnv("line-up").path.nodes)
    polyline = Controller("mpc", LINE, corridor_width=2.0)
    assert polyline.corridor_width == 2.0 and polyline.path.length == pytest.approx(10.0)
    with pytest.raises(ValueError, match="node_spacing"):
        Controller("mpc", ReferencePath(LINE, node_spacing=0.5))
    with pytest.raises(ValueError, match="unknown policy 'orca'"):
        Controller("orca", LINE)
    with pytest.raises(ValueError, match="corridor_width"):
        Controller("mpc", LINE, corridor_width=-1.0)
    with pytest.raises(ValueError, match="ControllerConfig.pose_timeout"):
        ControllerConfig(pose_timeout=math.nan)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        Controller(str(bad), LINE)
    polyline.set_path([[0.0, 0.0], [0.0, 5.0]])
    assert polyline.corridor_width == 2.0 and polyline.s is None


def test_commands_are_clipped_and_modes_known():
    ctrl = Controller("mpc", LINE)
    # A robot facing away from the path: a_MPC turns on the spot within the bounds.
    for k in range(4):
        cmd = ctrl.tick(k * DT, (0.0, 0.0, math.pi), (2.0, -5.0))
        assert isinstance(cmd, Command) and cmd.mode in MODES
        assert 0.0 <= cmd.v <= 1.0 and -1.0 <= cmd.w <= 1.0
    # The measured velocity enters the history clipped to the robot's bounds.
    np.testing.assert_allclose(ctrl.last_observation["robot_velocities"][-1], [1.0, -1.0])


def test_runtime_never_imports_the_simulator(checkpoint):
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from drmpc.runtime import Controller\n"
        f"c = Controller({checkpoint!r}, [[0, 0], [5, 0]])\n"
        "c.tick(0.0, (0, 0, 0), (0, 0), [(1, 2.0, 0.5)])\n"
        "bad = [m for m in sys.modules if m in ('drmpc.env.crowd_env', 'drmpc.rl.trainer')]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
