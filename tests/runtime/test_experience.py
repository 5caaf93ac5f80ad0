"""Transitions from real ticks: rewards against the simulator, soft resets, gaps, exploration."""

import ast
import dataclasses
import math
import subprocess
import sys
from pathlib import Path as Path

import numpy as np
import pytest
import torch

from drmpc.core.config_io import to_dict
from drmpc.core.geometry import wrap_scalar
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.policy.checkpoint import load_policy_checkpoint
from drmpc.policy.store import save_checkpoint
from drmpc.rl.agents import make_agent
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, choose_action, policy_payload
from drmpc.runtime import Controller, ControllerConfig
from drmpc.runtime.experience import ExperienceConfig, TransitionBuilder
from drmpc.runtime.experience_log import ExperienceLogWriter, load_transitions
from drmpc.runtime.learning import RobotLearner
from drmpc.runtime.wire import PolicyWeights
from drmpc.safety.ood import KNNOODDetector
from drmpc.safety.shield import SafetyShield, make_heuristic

DT = 0.25
LINE = [[0.0, 0.0], [10.0, 0.0]]
EXACT_TERMS = (
    "path_advancement",
    "deviation",
    "goal",
    "corridor_collision",
    "actuation",
    "human_collision",
)
"""Reward terms computed from the same quantities as the simulator's: equal bit for bit."""

SCENARIO = """\
name: experience-test
path: [[0, 0], [8, 0]]
corridor_width: 3.2
humans:
  count: 2
  model: orca
  static: [[4.0, 0.6]]
"""


def people_of(env):
    hm = env.humans
    return [(i, *hm.positions[i]) for i in range(hm.num_slots) if hm.active[i]]


def scripted(phase, env, cmd):
    """Actions that drive the robot into each kind of terminal event in turn."""
    x, y, th = env.pose
    if phase == 0:  # stand still: minimal actuation
        return np.zeros(2)
    if phase == 1:  # circle off the path, away from the person: the corridor raise
        return np.array([0.8, -1.0])
    if phase == 2:  # pass the person on the other side, then a_MPC toward the goal
        if x < 5.5:
            w = 2.0 * wrap_scalar(math.atan2(-(y + 0.8), 1.0) - th)
            return np.array([1.0, float(np.clip(w, -1.0, 1.0))])
        return np.array(cmd.action)
    return np.array(cmd.action)  # a_MPC: straight into the standing person at (4, 0.6)


def test_rewards_and_terminations_match_the_simulator(tmp_path):
    scenario = tmp_path / "s.yaml"
    scenario.write_text(SCENARIO)
    env = PathCrowdEnv(str(scenario))
    env.reset(seed=3)
    ctrl = Controller("mpc", env.path, env.spec_scenario.corridor_width)
    builder = TransitionBuilder.for_controller(ctrl)
    t, episodes, steps, outcomes, made = 0.0, 0, 0, [], []
    cmd, rec = _tick(ctrl, t, env)
    assert builder.add(rec) is None  # a chain starts
    while episodes < 4 and steps < 300:
        _, _, terminated, truncated, info = env.step(scripted(episodes % 4, env, cmd))
        steps += 1
        t += DT
        cmd, rec = _tick(ctrl, t, env)
        exp = builder.add(rec)
        assert exp is not None, steps  # every simulator step is one transition
        made.append(exp)
        for name in EXACT_TERMS:
            assert exp.reward_terms[name] == info[f"reward/{name}"], (steps, name)
        assert exp.terminated == terminated
        assert exp.outcome == (info["outcome"] if terminated else None)
        np.testing.assert_array_equal(exp.executed_action, info["executed_action"])
        np.testing.assert_array_equal(exp.action, info["executed_action"])
        assert exp.reward == pytest.approx(sum(exp.reward_terms.values()))
        if terminated or truncated:
            outcomes.append(info["outcome"])
            episodes += 1
            _, reset_info = env.reset(options={"soft": True})
            assert builder.recovering
            if info["outcome"] in ("success", "end_deviation"):
                ctrl.reset(s_hint=env.localisation.s)  # the next traversal
            # The recovery's ticks: the controller sees the robot again after it.
            t += DT * (reset_info["recovery_steps"] + 1)
            cmd, rec = _tick(ctrl, t, env)
            assert builder.add(rec) is None
            assert not builder.recovering
    assert {"safety_human", "actuation", "safety_corridor"} <= set(outcomes), outcomes
    assert {"success", "end_deviation"} & set(outcomes), outcomes
    assert builder.counts["terminal"] == len(outcomes)
    assert all(e.reward_terms["disturbance"] <= 0.0 for e in made)


def _tick(ctrl, t, env):
    """Tick the controller with the simulator's inputs; the command and its record."""
    cmd = ctrl.tick(t, env.pose, env.velocity, people_of(env))
    rec = ctrl.last_tick
    assert rec is not None and rec.t == t
    return cmd, rec


# ------------------------------------------------------------------------ synthetic ticks


def drive(ctrl, builder, poses, people, t0=0.0, dts=None, velocities=None):
    """Feed ticks (robot poses, people rows per tick); the transitions (or None) per tick."""
    out = []
    t = t0
    for k, pose in enumerate(poses):
        t += DT if dts is None else dts[k]
        cmd = ctrl.tick(t, pose, (0.8, 0.0), people[k])
        rec = ctrl.last_tick
        if rec is None or rec.t != cmd.t:
            out.append(None)
            continue
        if velocities is not None:
            rec = dataclasses.replace(rec, people_velocities=np.asarray(velocities[k], float))
        out.append(builder.add(rec))
    return out


def line_poses(n, x0=0.0, step=0.2):
    return [np.array([x0 + step * k, 0.0, 0.0]) for k in range(n)]


@pytest.mark.parametrize("given_velocities", [False, True])
def test_disturbance_constant_velocity(given_velocities):
    ctrl = Controller("mpc", LINE, config=ControllerConfig(path_tracking_without_people=False))
    builder = TransitionBuilder.for_controller(ctrl)
    n = 12
    # Person 1 walks at a constant 0.8 m/s; person 2 does too, then speeds up at tick 6 and
    # turns at tick 9. Both stay far from the robot.
    v1 = np.array([0.8, 0.0])
    vel2 = [np.array([0.8, 0.0]) if k < 6 else np.array([1.2, 0.0]) for k in range(n)]
    vel2 = [v if k < 9 else np.array([0.0, 1.2]) for k, v in enumerate(vel2)]
    p2 = [np.array([0.0, -3.0])]
    for k in range(1, n):
        p2.append(p2[-1] + vel2[k] * DT)
    people = [[(1, 0.8 * DT * k, 3.0), (2, *p2[k])] for k in range(n)]
    vels = [[v1, vel2[k]] for k in range(n)] if given_velocities else None
    out = drive(ctrl, builder, line_poses(n), people, velocities=vels)
    dist = [e.reward_terms["disturbance"] if e else None for e in out]
    assert dist[0] is None  # chain start
    # Ticks 1 (no previous velocity yet with finite differences) to 5: constant velocity.
    for k in range(1, 6):
        assert dist[k] == pytest.approx(0.0, abs=1e-9), (k, dist)
    assert dist[6] == pytest.approx(-5.6 * 0.4)  # speed 0.8 -> 1.2
    assert dist[7] == pytest.approx(0.0, abs=1e-9)  # constant again
    assert dist[9] == pytest.approx(-3.5 * math.pi / 2)  # heading 0 -> 90 degrees
    off = TransitionBuilder.for_controller(ctrl, ExperienceConfig(disturbance="off"))
    ctrl.reset()
    assert all(
        e is None or e.reward_terms["disturbance"] == 0.0
        for e in drive(ctrl, off, line_poses(n), people, velocities=vels)
    )


def test_no_transitions_across_a_terminal_event_until_recovered():
    ctrl = Controller("mpc", LINE)
    builder = TransitionBuilder.for_controller(ctrl)
    person = [(7, 2.0, 0.3)]
    # Approach the standing person (raise below 0.82 m centre distance), stay close, back off.
    xs = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.3, 1.4, 1.3, 1.1, 0.9, 0.7, 0.5]
    poses = [np.array([x, 0.0, 0.0]) for x in xs]
    out = drive(ctrl, builder, poses, [person] * len(xs))
    terminal = [k for k, e in enumerate(out) if e is not None and e.terminated]
    first = terminal[0]
    assert len(terminal) == 1 and out[first].outcome == "safety_human"
    assert out[first].reward_terms["human_collision"] == -15.0
    # The raise holds while 2.0 - x < 0.82, i.e. x > 1.18: at 1.3 (the terminal step), then
    # 1.4 and 1.3 again, where no transition is made.
    assert xs[first] == 1.3
    assert out[first + 1 : first + 3] == [None, None]
    # x = 1.1 is the first non-terminal state: a new chain starts there, the next is stored.
    assert out[first + 3] is None and out[first + 4] is not None
    assert not out[first + 4].terminated and builder.counts["recovery_ticks"] == 3
    assert all(e is not None for e in out[1:first])


def test_tick_gaps_break_the_chain():
    ctrl = Controller("mpc", LINE)
    builder = TransitionBuilder.for_controller(ctrl)
    #     first  ok   ok   2 periods (late, no restart)  ok  3 periods (controller restarts)  ok
    dts = [DT, DT, DT, 2 * DT, DT, 3 * DT, DT]
    out = drive(ctrl, builder, line_poses(7), [[]] * 7, dts=dts)
    assert [e is not None for e in out] == [False, True, True, False, True, False, True]
    assert all(e.duration_s == pytest.approx(DT) for e in out if e is not None)
    assert builder.counts["gap_breaks"] == 1 and builder.counts["restarts"] == 1


def test_goal_is_a_terminal_transition_with_a_state():
    ctrl = Controller("mpc", LINE)
    builder = TransitionBuilder.for_controller(ctrl)
    poses = [np.array([9.2, 0.0, 0.0]), np.array([9.5, 0.0, 0.0]), np.array([9.8, 0.0, 0.0])]
    out = drive(ctrl, builder, poses + [poses[-1]], [[]] * 4)
    assert out[2].terminated and out[2].outcome == "success"
    assert out[2].reward_terms["goal"] == 0.0 and out[3] is None  # latched stop: no state
    assert out[2].next_obs is not out[2].obs


# ------------------------------------------------------------------------ exploration


@pytest.fixture(scope="module")
def ood_checkpoint(tmp_path_factory):
    cfg = ExperimentConfig(train=TrainConfig(model="dr-mpc-ood", steps=100))
    torch.manual_seed(0)
    agent = make_agent("dr-mpc-ood", cfg.agent, cfg.env, torch.device("cpu"))
    # An untrained actor's alpha is clipped to 0 nearly everywhere (beta_0 = -0.8), so every
    # cell executes a_MPC; random weights give blends that differ from cell to cell.
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(0.5 * torch.randn(p.shape, generator=gen))
    det = KNNOODDetector(cfg.ood)
    emb = np.random.default_rng(0).normal(size=(40, 64)).astype(np.float32)
    det.fit(emb, emb + 0.1)
    path = tmp_path_factory.mktemp("ckpt") / "policy.pt"
    save_checkpoint(path, policy_payload(cfg, agent, det, 0))
    return cfg, agent, det, str(path)


def _actions(ctrl, n=12):
    # Far enough that the CVMM check passes whatever the actor does: no override.
    people = [(1, 4.0, 1.5), (2, 5.0, -1.5)]
    return [ctrl.tick(DT * k, (0.5, 0.0, 0.0), (0.0, 0.0), people).action for k in range(n)]


def test_exploration_samples_deterministic_repeats(ood_checkpoint):
    _, _, _, path = ood_checkpoint
    det = _actions(Controller(path, LINE))
    a = _actions(Controller(path, LINE, config=ControllerConfig(explore=True, explore_seed=1)))
    b = _actions(Controller(path, LINE, config=ControllerConfig(explore=True, explore_seed=1)))
    c = _actions(Controller(path, LINE, config=ControllerConfig(explore=True, explore_seed=2)))
    # The robot stands still, so from tick 7 on (history 7) every state is the same.
    assert len(set(det[7:])) == 1
    assert len(set(a[7:])) > 1
    assert a == b and a != c
    with pytest.raises(ValueError, match="explore needs a checkpoint"):
        Controller("mpc", LINE, config=ControllerConfig(explore=True))


def test_exploration_is_the_trainers_choose_action(ood_checkpoint):
    cfg, _, _, path = ood_checkpoint
    ctrl = Controller(path, LINE, config=ControllerConfig(explore=True, explore_seed=5))
    ctrl.set_data_step(60, cfg.train.steps)
    ref = load_policy_checkpoint(path)
    e = cfg.env
    heuristic = make_heuristic(e.robot, e.crowd.radius, e.termination, ctrl.corridor_width)
    shield = SafetyShield(ref.detector, heuristic)
    people = [(1, 1.2, 0.4), (2, 2.0, -0.3)]
    for k in range(10):
        gen = ctrl._checkpoint.agent.act_generator.get_state()
        cmd = ctrl.tick(DT * k, (0.2 * k, 0.0, 0.0), (0.8, 0.0), people)
        ref.agent.act_generator.set_state(gen)
        action, decision, out = choose_action(
            ref.agent, ctrl.last_observation, 60, cfg.train.steps, shield
        )
        assert cmd.action == (float(action[0]), float(action[1])), k
        assert (cmd.cell, cmd.ood, cmd.overridden) == (
            decision.cell,
            not out.in_distribution,
            out.overridden,
        )
        assert cmd.ood is not None  # the OOD + CVMM pipeline ran


# ------------------------------------------------------------------------ the loop helper


class FakeSender:
    def __init__(self):
        self.sent = 0
        self.items = []

    def send(self, tr):
        self.items.append(tr)
        self.sent += 1


class FakeLink:
    """RobotLink's robot-side surface, answering at once."""

    def __init__(self, weights, pause_every):
        self.w = weights
        self.sender = FakeSender()
        self.pause_every = 0
        self._pause_every = pause_every
        self.pause_s = 0.0
        self.waits = []
        self.queued = []
        self.closed = None

    def connect(self):
        self.pause_every = self._pause_every
        return self.w

    def wait(self, transitions, what):
        self.waits.append(transitions)
        return dataclasses.replace(self.w, version=100 + transitions, transitions=transitions)

    def poll(self):
        return self.queued.pop(0) if self.queued else None

    def close(self, bye=True):
        self.closed = bye


def test_robot_learner_against_a_fake_link(ood_checkpoint, tmp_path):
    cfg, agent, det, path = ood_checkpoint
    w = PolicyWeights(
        version=0,
        model="dr-mpc-ood",
        actor=agent.policy_state_dict(),
        ood=det.state_dict(),
        transitions=40,
        updates=0,
        pause_every=5,
        config=to_dict(cfg),
    )
    link = FakeLink(w, pause_every=5)
    ctrl = Controller(path, LINE, config=ControllerConfig(explore=True))
    log_path = tmp_path / "robot.mcap"
    with ExperienceLogWriter(log_path) as log:
        loop = RobotLearner(ctrl, link, log=log)
        with pytest.raises(RuntimeError, match="start"):
            loop.tick(0.0, (0, 0, 0), (0, 0))
        loop.start()
        assert ctrl.weights_version == 0 and ctrl.data_step == 40 and ctrl.total_steps == 100
        outs = []
        for k in range(10):
            if k == 3:
                link.queued.append(dataclasses.replace(w, version=7))
            people = [(1, 2.0 + 0.1 * k, 1.0)]
            outs.append(loop.tick(DT * (k + 1), (0.2 * k, 0.0, 0.0), (0.8, 0.0), people))
    sent = [o.transition for o in outs if o.transition is not None]
    # Tick 0 starts the chain, ticks 1-5 send five, tick 5 pauses (a stop), tick 6 waits and
    # starts a new chain, ticks 7-9 send three.
    assert [o.transition is not None for o in outs] == [False] + [True] * 5 + [False] + [True] * 3
    assert outs[5].paused and outs[5].command.action == (0.0, 0.0)
    assert not outs[6].paused and link.waits == [5]
    assert outs[3].weights_version == 7 and outs[6].weights_version == 105
    assert link.sender.sent == 8 and ctrl.data_step == 48
    assert all(tr.info["ood/in_distribution"] in (0.0, 1.0) for tr in link.sender.items)
    np.testing.assert_array_equal(link.sender.items[0].executed_action, [0.8, 0.0])
    logged = load_transitions(log_path)
    assert len(logged) == 8
    assert [lt.reward for lt in logged] == pytest.approx([e.reward for e in sent])
    loop.close()
    assert link.closed is True


def test_experience_module_is_numpy_only():
    src = Path(__file__).parents[2] / "src/drmpc/runtime/experience.py"
    imported = set()
    for node in ast.walk(ast.parse(src.read_text())):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.col_offset == 0:
            imported.add(node.module or "")
    assert not {m for m in imported if m.startswith(("torch", "drmpc.env.crowd_env", "drmpc.rl"))}
    code = (
        "import sys\n"
        "import drmpc.runtime.learning, drmpc.runtime.experience\n"
        "bad = [m for m in sys.modules if m in ('drmpc.env.crowd_env', 'drmpc.rl.trainer')]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_robot_learner_over_a_real_link_to_a_learner(tmp_path):
    """The whole robot side (controller exploring, rewards from ticks, pauses, weight swaps)
    against a learner service over ZeroMQ; the simulator only plays the world."""
    import threading

    from drmpc.core.config_io import apply_overrides
    from drmpc.rl.remote import LearnerConfig, LearnerService
    from drmpc.runtime.streaming import RobotLink

    cfg = apply_overrides(
        ExperimentConfig(train=TrainConfig(model="dr-mpc", steps=24, seed=0)),
        {
            "train.batch_size": 8,
            "train.warmup_steps": 4,
            "train.log_every": 8,
            "train.checkpoint_every": 100,
            "train.window": 8,
            "train.tensorboard": False,
            "train.threads": 1,
        },
    )
    ep = f"ipc://{tmp_path}/link"
    service = LearnerService(cfg, tmp_path / "learner", LearnerConfig(bind=ep, pause_every=8))
    stop = threading.Event()
    server = threading.Thread(target=service.serve, args=(stop,), daemon=True)
    server.start()
    try:
        # The learner's untrained weights, as the robot's starting policy file.
        start = tmp_path / "start.pt"
        save_checkpoint(start, policy_payload(cfg, service.agent, None, 0))
        scen = tmp_path / "world.yaml"
        scen.write_text(SCENARIO)
        env = PathCrowdEnv(str(scen))
        env.reset(seed=0)
        ctrl = Controller(str(start), [[0, 0], [8, 0]], config=ControllerConfig(explore=True))
        loop = RobotLearner(ctrl, RobotLink(ep))
        loop.start()
        actor = ctrl._checkpoint.agent.actor
        first = {k: v.clone() for k, v in actor.state_dict().items()}
        sent, t = [], 0.0
        while len(sent) < 24 and t < 60.0:
            t += DT
            out = loop.tick(t, env.pose, env.velocity, people_of(env))
            if out.transition is not None:
                sent.append(out.transition)
            env.step(np.array(out.command.action))
        loop.close()
        server.join(timeout=60)
    finally:
        stop.set()
        server.join(timeout=10)
    assert len(sent) == 24 and service.transitions == 24
    assert service.updates == 2 * (24 - 7)  # updates once the buffer holds a batch of 8
    changed = [k for k, v in actor.state_dict().items() if not torch.equal(v, first[k])]
    assert changed, "the robot never swapped in the learner's updated weights"
    assert ctrl.weights_version >= 2
