import json

import numpy as np
import pytest
import torch

from drmpc.cli import main
from drmpc.core.config import ObservationConfig
from drmpc.core.files import read_metrics
from drmpc.env.config import EnvConfig
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.policy.store import load_checkpoint, save_checkpoint
from drmpc.rl.offline import OfflineTrainer, fill_buffer
from drmpc.rl.trainer import ExperimentConfig, TrainConfig
from drmpc.runtime.experience_log import (
    ExperienceLogWriter,
    load_transitions,
    read_metadata,
)
from support.agents import TINY_AGENT

SCENARIO = "examples/scenarios/empty/line-up.yaml"


def small(model="dr-mpc", **kw):
    train = TrainConfig(
        model=model,
        seed=kw.pop("seed", 0),
        batch_size=8,
        log_every=5,
        checkpoint_every=10,
        tensorboard=False,
        threads=1,
        **kw,
    )
    return ExperimentConfig(train=train, agent=TINY_AGENT)


@pytest.fixture(scope="module")
def mpc_log(tmp_path_factory):
    """Two short episodes of the MPC policy in the paper's crowd, logged by the CLI."""
    f = tmp_path_factory.mktemp("logs") / "mpc.mcap"
    code = main(
        ["simulate", "--scenario", "line-up", "--policy", "mpc", "--episodes", "1", "--log", str(f)]
    )
    assert code == 0
    return f


def test_simulate_log_holds_the_episode_transitions(mpc_log):
    trs = load_transitions(mpc_log)
    assert len(trs) > 20
    # The log is the environment's own trajectory: s' of one step is s of the next.
    for a, b in zip(trs, trs[1:], strict=False):
        for key in a.next_obs:
            assert np.array_equal(a.next_obs[key], b.obs[key]), key
    assert trs[-1].terminated or trs[-1].truncated
    assert not any(t.terminated for t in trs[:-1])
    # The reward is the sum of its named terms, as the environment reports it.
    for t in trs[:5]:
        assert t.reward == pytest.approx(sum(t.reward_terms.values()), abs=1e-6)
    # The executed action is the MPC's first action (no safety layer in the mpc policy).
    assert np.allclose(trs[0].action, trs[0].obs["mpc_actions"][0], atol=1e-5)
    meta = read_metadata(mpc_log)
    assert meta["policy"] == "mpc"
    assert json.loads(meta["obs"])["history"] == ObservationConfig().history


def test_offline_training_changes_the_policy_and_loads_for_simulation(mpc_log, tmp_path):
    tr = OfflineTrainer(
        small("dr-mpc-ood"), [mpc_log], tmp_path / "run", updates=12, progress=False
    )
    assert len(tr.buffer) == len(load_transitions(mpc_log))
    init = {k: v.clone() for k, v in tr.agent.actor.state_dict().items()}
    final = tr.run()
    data = load_checkpoint(final, kind="policy")
    assert data["model"] == "dr-mpc-ood" and data["step"] == 12
    changed = [k for k, v in data["actor"].items() if not torch.equal(v, init[k])]
    assert changed, "twelve updates left every actor weight unchanged"
    assert data["ood"], "a dr-mpc-ood policy needs its fitted OOD index"
    steps = [m["step"] for m in read_metrics(tmp_path / "run/metrics.jsonl")]
    assert steps == [5, 10, 12]
    cfg = json.loads((tmp_path / "run/config.json").read_text())
    assert cfg["offline"]["updates"] == 12
    assert cfg["offline"]["logs"][0]["path"] == str(mpc_log)
    # The result is an ordinary policy checkpoint.
    assert (
        main(["simulate", "--scenario", SCENARIO, "--policy", str(final), "--episodes", "1"]) == 0
    )


def test_default_update_budget_is_two_per_transition(mpc_log, tmp_path):
    tr = OfflineTrainer(small(), [mpc_log], tmp_path / "run", progress=False)
    assert tr.updates == 2 * len(tr.buffer)


def test_offline_resume_equals_uninterrupted(mpc_log, tmp_path):
    cfg = small()
    full = OfflineTrainer(cfg, [mpc_log], tmp_path / "full", updates=16, progress=False)
    full.run()

    part = OfflineTrainer(cfg, [mpc_log], tmp_path / "part", updates=16, progress=False)
    calls = [0]
    real_update = part.agent.update

    def dying_update(batch):
        calls[0] += 1
        if calls[0] == 14:  # a checkpoint was written after update 10
            raise KeyboardInterrupt
        return real_update(batch)

    part.agent.update = dying_update  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt):
        part.run()
    resumed = OfflineTrainer(ExperimentConfig(), [], tmp_path / "part", resume=True, progress=False)
    assert resumed.updates_done == 10
    assert resumed.machine_changes == []  # the same machine wrote the checkpoint
    resumed.run()
    a = load_checkpoint(tmp_path / "full/final.pt")["actor"]
    b = load_checkpoint(tmp_path / "part/final.pt")["actor"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    strip = lambda ms: [{k: v for k, v in m.items() if not k.startswith("time/")} for m in ms]  # noqa: E731
    assert strip(read_metrics(tmp_path / "full/metrics.jsonl")) == strip(
        read_metrics(tmp_path / "part/metrics.jsonl")
    )


def test_offline_resume_on_another_cpu_is_reported(mpc_log, tmp_path):
    OfflineTrainer(small(), [mpc_log], tmp_path / "run", updates=12, progress=False).run()
    ckpt = tmp_path / "run/checkpoint.pt"
    state = load_checkpoint(ckpt)
    save_checkpoint(ckpt, {**state, "machine": {**state["machine"], "cpu": "Other CPU"}})
    resumed = OfflineTrainer(ExperimentConfig(), [], tmp_path / "run", resume=True, progress=False)
    assert resumed.machine_changes == [f"cpu: Other CPU -> {resumed.machine['cpu']}"]


def test_residual_learner_stores_the_correction(mpc_log):
    buf = fill_buffer([mpc_log], small("residual-drl"), "residual-drl")
    n = len(buf)
    want = buf.executed_action[:n] - buf.obs["mpc_actions"][:n, 0]
    assert np.allclose(buf.action[:n], want, atol=1e-5)
    dr = fill_buffer([mpc_log], small(), "dr-mpc")
    assert np.array_equal(dr.action[: len(dr)], dr.executed_action[: len(dr)])


def _write_log(path, obs_cfg=None, n=3, mutate=None):
    env = PathCrowdEnv(SCENARIO, EnvConfig(obs=obs_cfg or ObservationConfig()))
    obs, _ = env.reset(seed=0)
    with ExperienceLogWriter(path) as log:
        for i in range(n):
            nxt, r, term, trunc, info = env.step(obs["mpc_actions"][0])
            o, o2 = dict(obs), dict(nxt)
            if mutate is not None and i == n - 1:
                mutate(o)
            log.log_transition(0.25 * (i + 1), o, info["executed_action"], r, o2, term, trunc)
            obs = nxt
    return path


def test_log_of_another_observation_layout_is_rejected(tmp_path):
    f = _write_log(tmp_path / "h5.mcap", ObservationConfig(history=5))
    with pytest.raises(ValueError, match=r"transition 0: obs\['robot_positions'\] has shape"):
        fill_buffer([f], small(), "dr-mpc")


def test_malformed_and_empty_logs_are_clear_errors(tmp_path):
    f = _write_log(tmp_path / "bad.mcap", mutate=lambda o: o.pop("path"))
    with pytest.raises(ValueError, match=r"bad.mcap, transition 2: obs has no 'path'"):
        fill_buffer([f], small(), "dr-mpc")
    empty = tmp_path / "empty.mcap"
    ExperienceLogWriter(empty).close()
    with pytest.raises(ValueError, match="no transitions"):
        fill_buffer([empty], small(), "dr-mpc")


def test_cli_offline_errors_are_one_line(tmp_path, capsys):
    assert main(["train", "--updates", "5", "--out", str(tmp_path / "x")]) != 0
    assert "--updates is for offline training" in capsys.readouterr().err
    assert main(["train", "--from-log", str(tmp_path / "missing.mcap")]) != 0
    err = capsys.readouterr().err
    assert "missing.mcap does not exist" in err and "Traceback" not in err
    assert main(["simulate", "--scenario", SCENARIO, "--log", str(tmp_path / "x.txt")]) != 0
    assert "--log must name a .mcap file" in capsys.readouterr().err
