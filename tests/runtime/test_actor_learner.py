"""Actor-learner mode: the wire format, a learner and a robot in separate processes, the
controller's weight swap and a learner that has gone."""

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from drmpc.core.config import ObservationConfig
from drmpc.core.config_io import to_dict
from drmpc.core.files import CheckpointError, read_metrics
from drmpc.obs.builder import observation_shapes
from drmpc.policy.checkpoint import load_policy_checkpoint
from drmpc.policy.store import save_checkpoint
from drmpc.rl.agents import make_agent
from drmpc.rl.buffer import synthetic_observations
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, policy_payload
from drmpc.runtime import Controller
from drmpc.runtime.streaming import RobotLink, StreamConfig, endpoints
from drmpc.runtime.wire import (
    PolicyWeights,
    StreamError,
    Transition,
    decode_robot_message,
    decode_transition,
    decode_weights,
    encode_control,
    encode_transition,
    encode_weights,
)
from drmpc.safety.ood import KNNOODDetector

SHAPES = observation_shapes(ObservationConfig())


def physical(obs):
    """Synthetic observations made physically possible (what the learner accepts): path
    headings as unit vectors, past velocities within the robot's limits."""
    heading = np.arctan2(obs["path"][..., 3], obs["path"][..., 2])
    obs["path"][..., 2], obs["path"][..., 3] = np.cos(heading), np.sin(heading)
    np.clip(obs["robot_velocities"], -1.0, 1.0, out=obs["robot_velocities"])
    return obs


def transition(seed=0):
    rng = np.random.default_rng(seed)
    pair = synthetic_observations(ObservationConfig(), 2, rng)
    obs = physical({k: v[0] for k, v in pair.items()})
    pair = synthetic_observations(ObservationConfig(), 2, rng)
    nxt = physical({k: v[1] for k, v in pair.items()})
    return Transition(
        obs=obs,
        action=np.array([0.5, -0.1]),
        reward=-0.25,
        next_obs=nxt,
        terminated=True,
        executed_action=np.array([0.4, -0.1]),
        cell=3,
        outcome="success",
        info={"reward/goal": 1.0},
    )


def test_transition_round_trip():
    tr = transition()
    frames = encode_transition(tr, seq=7)
    seq, back = decode_transition(frames, SHAPES)
    assert seq == 7 and back.cell == 3 and back.terminated is True and back.reward == -0.25
    assert back.outcome == "success" and back.info == {"reward/goal": 1.0}
    for k in SHAPES:
        assert np.array_equal(back.obs[k], tr.obs[k]) and back.obs[k].dtype == tr.obs[k].dtype
        assert np.array_equal(back.next_obs[k], tr.next_obs[k])
    assert np.array_equal(back.action, tr.action)
    assert np.array_equal(back.executed_action, tr.executed_action)
    assert decode_robot_message(encode_control("sync", 5)) == ("sync", 5, None)


def _edit_header(frames, **changes):
    head = json.loads(frames[0])
    head.update(changes)
    return [json.dumps(head).encode(), *frames[1:]]


def _garbled():
    good = encode_transition(transition(), 0)
    head = json.loads(good[0])
    first = head["arrays"][0]
    other = dict(head, arrays=[dict(first, dtype="object"), *head["arrays"][1:]])
    wrong_shape = dict(head, arrays=[dict(first, shape=[1, 2]), *head["arrays"][1:]])
    cases = {
        "not JSON": [b"\xff\x00garbage", *good[1:]],
        "protocol": _edit_header(good, protocol="other/9"),
        "message type": _edit_header(good, type="evil"),
        "frames": good[:-1],
        "dtype 'object'": [json.dumps(other).encode(), *good[1:]],
        "needs .* bytes": [json.dumps(wrong_shape).encode(), *good[1:]],
        "reward must be a finite": _edit_header(good, reward="NaN"),
        "terminated must be": _edit_header(good, terminated=1),
        "seq must be": _edit_header(good, seq=-1),
    }
    return list(cases.items())


@pytest.mark.parametrize(("reason", "frames"), _garbled(), ids=[r for r, _ in _garbled()])
def test_garbled_transition_rejected(reason, frames):
    with pytest.raises(StreamError, match=reason):
        decode_transition(frames, SHAPES)


def test_transition_checked_against_the_learner_layout():
    frames = encode_transition(transition(), 0)
    other = observation_shapes(ObservationConfig(max_humans=4))
    expects = r"obs/humans is \(6, 7, 2\) float32, the learner expects \(4, 7, 2\)"
    with pytest.raises(StreamError, match=expects):
        decode_transition(frames, other)
    tr = transition()
    tr.action = np.array([np.nan, 0.0])
    with pytest.raises(StreamError, match="action must be 2 finite"):
        decode_transition(encode_transition(tr, 0))


def _weights(model="dr-mpc-ood"):
    cfg = ExperimentConfig(train=TrainConfig(model=model))
    torch.manual_seed(0)
    agent = make_agent(model, cfg.agent, cfg.env, torch.device("cpu"))
    det = KNNOODDetector(cfg.ood)
    det.fit(np.random.default_rng(0).normal(size=(30, 64)), np.ones((30, 64)))
    return (
        cfg,
        agent,
        PolicyWeights(
            version=3,
            model=model,
            actor=agent.policy_state_dict(),
            ood=det.state_dict() if model == "dr-mpc-ood" else None,
            transitions=40,
            updates=60,
            pause_every=20,
            config=to_dict(cfg),
        ),
    )


def test_weights_round_trip_and_unsafe_blob_refused():
    _, _, w = _weights()
    frames = encode_weights(w)
    back = decode_weights(frames)
    assert (back.version, back.transitions, back.updates, back.pause_every) == (3, 40, 60, 20)
    assert back.actor.keys() == w.actor.keys()
    assert all(torch.equal(back.actor[k], w.actor[k]) for k in w.actor)
    assert back.ood is not None and np.array_equal(back.ood["vectors"], w.ood["vectors"])

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned > /dev/null",))

    import io

    buf = io.BytesIO()
    torch.save({"actor": {}, "ood": None, "x": Evil()}, buf)
    head = json.loads(frames[0])
    head["nbytes"] = len(buf.getvalue())
    with pytest.raises(StreamError, match="not a safe torch payload"):
        decode_weights([json.dumps(head).encode(), buf.getvalue()])
    with pytest.raises(StreamError, match="bytes"):
        decode_weights([frames[0], frames[1][:-5]])


def test_endpoints():
    assert endpoints("tcp://*:5555") == ("tcp://*:5555", "tcp://*:5556")
    assert endpoints("ipc:///tmp/x") == ("ipc:///tmp/x", "ipc:///tmp/x.weights")
    with pytest.raises(ValueError, match="PORT"):
        endpoints("tcp://host")
    with pytest.raises(ValueError, match="not tcp"):
        endpoints("udp://host:1")


# ------------------------------------------------------------------------ learner gone


def test_learner_gone_times_out(tmp_path):
    link = RobotLink(f"ipc://{tmp_path}/nobody", StreamConfig(weights_timeout_s=0.5))
    with pytest.raises(RuntimeError, match="no weights from the learner .*first weights"):
        link.connect()
    # A pause with no learner answering: the robot gives up with the same clear error.
    link.pause_every = 2
    link.send(transition())
    with pytest.raises(RuntimeError, match="updates of 2 transitions.*drmpc learner"):
        link.send(transition())
    link.close(bye=False)


# ------------------------------------------------------------------------ end to end


def test_learner_and_actor_in_separate_processes(tmp_path):
    from drmpc.rl.sim_actor import SimActor

    ep = f"ipc://{tmp_path}/link"
    out = tmp_path / "run"
    learner_args = (
        f"learner --model dr-mpc-ood --bind {ep} --out {out} --steps 60 --pause-every 20 "
        "--publish-every 30 --quiet --train.batch_size 8 --train.warmup_steps 10 "
        "--train.log_every 20 --train.checkpoint_every 40 --train.window 20 "
        "--train.tensorboard false --train.threads 1 --ood.refit_every 20"
    ).split()
    code = "import sys; from drmpc.cli import main; sys.exit(main(sys.argv[1:]))"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    learner = subprocess.Popen(
        [sys.executable, "-c", code, *learner_args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        torch.set_num_threads(1)
        actor = SimActor(ep, seed=3, stream=StreamConfig(weights_timeout_s=120))
        summary = actor.run(60)
        stdout, stderr = learner.communicate(timeout=120)
    finally:
        if learner.poll() is None:
            learner.kill()
    assert learner.returncode == 0, stderr
    assert stdout.strip() == str(out / "final.pt")
    # Pauses at 20, 40 and 60 transitions each brought new weights.
    assert summary.transitions == 60 and summary.swaps >= 3 and summary.rejected_weights == 0
    m = read_metrics(out / "metrics.jsonl")
    assert [r["step"] for r in m] == [20, 40, 60]
    assert m[-1]["stream/transitions"] == 60 and m[-1]["stream/rejected"] == 0
    assert m[-1]["stream/updates"] == 2 * (60 - 10)  # two per transition after warm-up
    assert (out / "policy_step000040.pt").is_file() and (out / "checkpoint.pt").is_file()
    final = load_policy_checkpoint(out / "final.pt")
    assert final.kind == "dr-mpc-ood" and final.detector is not None
    assert final.detector.size == 60  # refit after the 60th transition
    # The robot's actor changed at the swaps and ends with the learner's final weights.
    assert actor.agent is not None and actor.initial_actor is not None
    now = actor.agent.policy_state_dict()
    assert any(not torch.equal(now[k], actor.initial_actor[k]) for k in now)
    ref = final.agent.policy_state_dict()
    assert all(torch.equal(now[k], ref[k]) for k in now)


# ------------------------------------------------------------------------ controller swap


def test_controller_swaps_weights(tmp_path):
    cfg, agent, w = _weights("dr-mpc")
    path = tmp_path / "policy.pt"
    save_checkpoint(path, policy_payload(cfg, agent, None, 0))
    line = [[0.0, 0.0], [10.0, 0.0]]
    a, b = Controller(str(path), line), Controller(str(path), line)
    gen = torch.Generator().manual_seed(0)
    bigger = {
        k: v + 0.5 * torch.randn(v.shape, generator=gen) if v.is_floating_point() else v
        for k, v in w.actor.items()
    }
    new = dataclasses.replace(w, actor=bigger, version=9)
    people = [(1, 2.0, 0.3), (2, 3.0, -0.4)]
    acts_a, acts_b = [], []
    for k in range(4):
        if k == 2:
            b.load_weights(new)
        ca = a.tick(0.25 * k, (0.2 * k, 0.0, 0.0), (0.8, 0.0), people)
        cb = b.tick(0.25 * k, (0.2 * k, 0.0, 0.0), (0.8, 0.0), people)
        assert ca.mode == cb.mode == "policy"
        acts_a.append(ca.action)
        acts_b.append(cb.action)
    assert acts_a[:2] == acts_b[:2] and acts_a[2:] != acts_b[2:]
    assert b.weights_version == 9 and a.weights_version is None
    ctrl_b = load_policy_checkpoint(path)  # the file is untouched by the swap
    assert all(torch.equal(ctrl_b.agent.policy_state_dict()[k], w.actor[k]) for k in w.actor)

    # A wrong-shape payload is refused whole: the controller keeps its weights.
    key = next(iter(w.actor))
    broken = dataclasses.replace(w, actor={**w.actor, key: torch.zeros(1)})
    before = {k: v.clone() for k, v in b._checkpoint.agent.actor.state_dict().items()}
    with pytest.raises(CheckpointError, match=f"does not match the dr-mpc network: {key}.*shape"):
        b.load_weights(broken)
    after = b._checkpoint.agent.actor.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    with pytest.raises(CheckpointError, match="are for a dr-mpc-ood network"):
        b.load_weights(dataclasses.replace(w, model="dr-mpc-ood"))
    with pytest.raises(ValueError, match="no network to update"):
        Controller("mpc", line).load_weights(w)


def _tiny_learner_cfg():
    from drmpc.core.config_io import apply_overrides

    cfg = ExperimentConfig(train=TrainConfig(model="dr-mpc-ood", steps=20, seed=3))
    return apply_overrides(
        cfg,
        {
            "train.batch_size": 8,
            "train.warmup_steps": 5,
            "train.log_every": 5,
            "train.checkpoint_every": 10,
            "train.window": 10,
            "train.tensorboard": False,
            "train.threads": 1,
            "ood.refit_every": 10,
        },
    )


def test_learner_resume_equals_uninterrupted(tmp_path):
    from drmpc.rl.remote import LearnerConfig, LearnerService

    cfg = _tiny_learner_cfg()
    feed = [transition(seed=k) for k in range(20)]

    full = LearnerService(cfg, tmp_path / "full", LearnerConfig(bind=f"ipc://{tmp_path}/a"))
    for tr in feed:
        full.add(tr)
    full._finish()

    part = LearnerService(cfg, tmp_path / "part", LearnerConfig(bind=f"ipc://{tmp_path}/b"))
    for tr in feed[:14]:  # a checkpoint at 10, then the learner dies at 14
        part.add(tr)
    part._close()
    resumed = LearnerService(ExperimentConfig(), tmp_path / "part", resume=True)
    # Updates start once the buffer holds a batch of 8: transitions 8, 9 and 10, two each.
    assert resumed.transitions == 10 and resumed.updates == 2 * 3
    assert resumed.config.bind == f"ipc://{tmp_path}/b"
    assert resumed.machine_changes == []  # the same machine wrote the checkpoint
    for tr in feed[10:]:
        resumed.add(tr)
    resumed._finish()

    a = load_policy_checkpoint(tmp_path / "full/final.pt")
    b = load_policy_checkpoint(tmp_path / "part/final.pt")
    sa, sb = a.agent.actor.state_dict(), b.agent.actor.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    strip = lambda ms: [{k: v for k, v in m.items() if not k.startswith("time/")} for m in ms]  # noqa: E731
    assert strip(read_metrics(tmp_path / "full/metrics.jsonl")) == strip(
        read_metrics(tmp_path / "part/metrics.jsonl")
    )


def test_learner_resume_needs_a_checkpoint(tmp_path):
    from drmpc.rl.remote import LearnerService

    with pytest.raises(FileNotFoundError, match="cannot resume"):
        LearnerService(ExperimentConfig(), tmp_path / "nothing", resume=True)
