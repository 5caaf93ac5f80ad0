import dataclasses
import json

import numpy as np
import pytest
import torch

from drmpc.core.files import CheckpointError, read_metrics
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.eval.policies import make_policy
from drmpc.policy.checkpoint import load_policy
from drmpc.policy.store import load_checkpoint
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer
from support.agents import TINY_AGENT
from support.scenes import TINY_SCENE


def small(model="dr-mpc", steps=120, **kw):
    train = TrainConfig(
        model=model,
        steps=steps,
        seed=kw.pop("seed", 0),
        scenario=kw.pop("scenario", TINY_SCENE),
        batch_size=16,
        warmup_steps=20,
        checkpoint_every=kw.pop("checkpoint_every", 60),
        log_every=20,
        window=40,
        tensorboard=False,
        threads=1,
        **kw,
    )
    return ExperimentConfig(train=train, agent=TINY_AGENT)


class KilledError(Exception):
    pass


def test_same_seed_same_metrics(tmp_path):
    a = Trainer(small(), tmp_path / "a", progress=False)
    a.run()
    b = Trainer(small(), tmp_path / "b", progress=False)
    b.run()
    ma, mb = read_metrics(tmp_path / "a/metrics.jsonl"), read_metrics(tmp_path / "b/metrics.jsonl")
    strip = lambda m: {k: v for k, v in m.items() if not k.startswith("time/")}  # noqa: E731
    assert [strip(m) for m in ma] == [strip(m) for m in mb]
    c = Trainer(small(seed=1), tmp_path / "c", progress=False)
    c.run()
    mc = read_metrics(tmp_path / "c/metrics.jsonl")
    assert [strip(m) for m in ma] != [strip(m) for m in mc]


# The default run keeps the two DR-MPC models; residual-drl's resume runs with -m slow.
@pytest.mark.parametrize(
    "model", ["dr-mpc", "dr-mpc-ood", pytest.param("residual-drl", marks=pytest.mark.slow)]
)
def test_resume_equals_uninterrupted(tmp_path, model):
    cfg = small(model)
    full = Trainer(cfg, tmp_path / "full", progress=False)
    full.run()

    def kill_after_checkpoint(step, metrics):
        if step == 80:  # a checkpoint was written at 60; the run dies 20 steps later
            raise KilledError

    part = Trainer(cfg, tmp_path / "part", progress=False)
    with pytest.raises(KilledError):
        part.run(on_step=kill_after_checkpoint)
    resumed = Trainer(ExperimentConfig(), tmp_path / "part", resume=True, progress=False)
    assert resumed.start_step == 60
    resumed.run()
    strip = lambda m: {k: v for k, v in m.items() if not k.startswith("time/")}  # noqa: E731
    m_full = [strip(m) for m in read_metrics(tmp_path / "full/metrics.jsonl")]
    m_res = [strip(m) for m in read_metrics(tmp_path / "part/metrics.jsonl")]
    assert m_full == m_res
    wa = load_checkpoint(tmp_path / "full/final.pt")["actor"]
    wb = load_checkpoint(tmp_path / "part/final.pt")["actor"]
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k


def test_window_pace_covers_each_record_and_adds_up_to_the_process_average(tmp_path):
    cfg = small(steps=120)

    def kill_after_checkpoint(step, metrics):
        if step == 80:
            raise KilledError

    with pytest.raises(KilledError):
        Trainer(cfg, tmp_path / "run", progress=False).run(on_step=kill_after_checkpoint)
    Trainer(ExperimentConfig(), tmp_path / "run", resume=True, progress=False).run()
    # Only the resumed process's records (it started from the step-60 checkpoint).
    ms = [m for m in read_metrics(tmp_path / "run/metrics.jsonl") if m["step"] > 60]
    assert [m["step"] for m in ms] == [80, 100, 120]
    assert all(m["time/window_steps_per_second"] > 0 for m in ms)
    # Each window's seconds add up to the process's: the first window starts at the resume.
    seconds = sum(20 / m["time/window_steps_per_second"] for m in ms)
    assert seconds == pytest.approx(60 / ms[-1]["time/steps_per_second"], rel=1e-9)
    first = 20 / ms[0]["time/window_steps_per_second"]
    assert first == pytest.approx(20 / ms[0]["time/steps_per_second"], rel=1e-9)


def test_checkpoint_round_trip_gives_identical_deterministic_actions(tmp_path):
    tr = Trainer(small(steps=60), tmp_path / "run", progress=False)
    final = tr.run()
    env = PathCrowdEnv("paper")
    policy = make_policy(str(final), env)
    obs, _ = env.reset(seed=5)
    for _ in range(10):
        a = policy.act(obs, env)
        b = tr.agent.act(obs, explore=False, step=0).action
        assert np.array_equal(a, b)
        obs, *_ = env.step(a)


def test_config_saved_and_mismatch_rejected(tmp_path):
    cfg = small(steps=30)
    final = Trainer(cfg, tmp_path / "run", progress=False).run()
    saved = json.loads((tmp_path / "run/config.json").read_text())
    assert saved["train"]["steps"] == 30 and saved["agent"]["drmpc"]["beta_init"] == -0.8
    from drmpc.core.config import ObservationConfig
    from drmpc.env.config import EnvConfig

    other = PathCrowdEnv("paper", EnvConfig(obs=ObservationConfig(nodes_ahead=10)))
    with pytest.raises(CheckpointError, match="obs"):
        make_policy(str(final), other)


def test_bad_config_rejected(tmp_path):
    with pytest.raises(ValueError, match="model"):
        Trainer(small(model="nope"), tmp_path / "x", progress=False)
    # A value out of range is refused where the config is built, before any trainer exists.
    with pytest.raises(ValueError, match=r"TrainConfig\.batch_size must be an integer in \[1, "):
        dataclasses.replace(small().train, batch_size=0)


@pytest.mark.slow
def test_naive_drl_improves_return_on_empty_corridor(tmp_path):
    import yaml

    from drmpc.eval.runner import run_episode

    scen = tmp_path / "empty.yaml"
    scen.write_text(yaml.safe_dump({"path": [[0, 0], [8, 0]], "humans": {"count": 0}}))
    cfg = small("drl", steps=2000, scenario=str(scen), checkpoint_every=1000)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, batch_size=64))
    tr = Trainer(cfg, tmp_path / "run", progress=False)

    def mean_return(trainer):
        env = PathCrowdEnv(str(scen))
        policy = type(
            "P",
            (),
            {
                "name": "t",
                "reset": lambda self: None,
                "act": lambda self, o, e: trainer.agent.act(o, False, 0).action,
            },
        )()
        return np.mean([run_episode(env, policy, seed=s, leg=0).reward for s in range(3)])

    before = mean_return(tr)
    tr.run()
    after = mean_return(tr)
    assert after > before + 5.0


def test_training_curve_figure(tmp_path):
    from drmpc.eval.curves import load_run, plot_training_curves

    Trainer(small("dr-mpc-ood", steps=40), tmp_path / "a", progress=False).run()
    model, data = load_run(tmp_path / "a")
    assert model == "dr-mpc-ood" and list(data["step"]) == [10, 20, 40]
    assert "ood/in_distribution_fraction" in data
    out = plot_training_curves([tmp_path / "a"], tmp_path / "fig.png")
    assert out.stat().st_size > 10_000
    with pytest.raises(FileNotFoundError, match="config.json"):
        load_run(tmp_path)


def test_cvmm_counts_ask_the_counterfactual_at_every_override(tmp_path, monkeypatch):
    from drmpc.rl.rolling import CVMM_COUNTS, Rolling

    asked = []
    real = PathCrowdEnv.counterfactual_human_check

    def spy(self, action):
        out = real(self, action)
        asked.append((np.array(action, dtype=np.float64), out[0]))
        return out

    monkeypatch.setattr(PathCrowdEnv, "counterfactual_human_check", spy)
    # People standing on the path: the check must step in on the way past them.
    scenario = tmp_path / "standing.yaml"
    scenario.write_text(
        json.dumps(
            {"path": [[0, 0], [6, 0]], "humans": {"count": 2, "static": [[1.2, 0.05], [3.0, -0.1]]}}
        )
    )
    cfg = small("dr-mpc-ood", steps=40, scenario=str(scenario))
    trainer = Trainer(cfg, tmp_path / "a", progress=False)
    trainer.run()
    last = read_metrics(tmp_path / "a/metrics.jsonl")[-1]
    assert last["step"] == 40  # the 40-step window holds the whole run
    triggers = last["ood/cvmm_triggers"]
    assert triggers == round(40 * last["ood/override_fraction"]) > 0
    # Two questions per override: the policy's own action, then the executed one.
    assert len(asked) == 2 * triggers
    policy, heuristic = [a[1] for a in asked[0::2]], [a[1] for a in asked[1::2]]
    assert last["ood/cvmm_trigger_drmpc_raise"] == sum(policy)
    assert last["ood/heuristic_raise"] == sum(heuristic)
    assert last["ood/heuristic_raise_drmpc_raise"] == sum(
        p and h for p, h in zip(policy, heuristic, strict=True)
    )
    # The executed action is a backup of the heuristic, never the policy's own.
    backups = trainer.shield.heuristic.backup_actions
    for (a, _), (b, _) in zip(asked[0::2], asked[1::2], strict=True):
        assert not np.allclose(a, b)
        assert np.isclose(backups, b, atol=1e-6).all(axis=1).any()

    # A checkpoint from before the counts resumes with zeros for its steps.
    old = Rolling(4)
    old.in_dist.extend([1.0, 0.0])
    old.overridden.extend([0.0, 1.0])
    state = old.state_dict()
    del state["cvmm"]
    fresh = Rolling(4)
    fresh.load_state_dict(state)
    assert {k: list(v) for k, v in fresh.cvmm.items()} == {k: [0.0, 0.0] for k in CVMM_COUNTS}


def test_resume_without_checkpoint_is_an_error_unless_restart(tmp_path):
    cfg = small(steps=40, checkpoint_every=1000, checkpoint_minutes=0.0)

    def kill(step, metrics):
        if step == 20:
            raise KilledError

    with pytest.raises(KilledError):
        Trainer(cfg, tmp_path / "run", progress=False).run(on_step=kill)
    assert not (tmp_path / "run/checkpoint.pt").exists()
    with pytest.raises(FileNotFoundError, match="--restart"):
        Trainer(ExperimentConfig(), tmp_path / "run", resume=True, progress=False)
    again = Trainer(ExperimentConfig(), tmp_path / "run", resume=True, progress=False, restart=True)
    assert again.start_step == 0 and again.cfg.train.steps == 40


def test_time_based_checkpoint_between_step_checkpoints(tmp_path):
    # A tiny interval: every step is "long enough" after the previous save.
    cfg = small(steps=60, checkpoint_every=1000, checkpoint_minutes=1e-6)

    def kill(step, metrics):
        if step == 40:
            raise KilledError

    with pytest.raises(KilledError):
        Trainer(cfg, tmp_path / "run", progress=False).run(on_step=kill)
    state = load_checkpoint(tmp_path / "run/checkpoint.pt", kind="training-state")
    assert state["step"] == 39  # saved after step 39; step 40 died in its log callback
    assert not list((tmp_path / "run").glob("policy_step*.pt"))  # time saves skip snapshots
    resumed = Trainer(ExperimentConfig(), tmp_path / "run", resume=True, progress=False)
    assert resumed.start_step == 39


def test_first_records_come_before_log_every(tmp_path):
    cfg = small(steps=30)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, log_every=25))
    Trainer(cfg, tmp_path / "run", progress=False).run()
    assert [m["step"] for m in read_metrics(tmp_path / "run/metrics.jsonl")] == [10, 25, 30]


def test_default_threads_is_one_intra_op_thread(tmp_path):
    from drmpc.core.threads import resolve_threads

    before = torch.get_num_threads()
    try:
        cfg = small(steps=10)
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, threads=0))
        Trainer(cfg, tmp_path / "run", progress=False)
        assert torch.get_num_threads() == resolve_threads(0) == 1
        assert resolve_threads(3) == 3
        with pytest.raises(ValueError, match="threads"):
            resolve_threads(-1)
    finally:
        torch.set_num_threads(before)


def test_critic_check_reports_q_against_the_realised_return(tmp_path):
    cfg = small(steps=200)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, log_every=100))
    Trainer(cfg, tmp_path / "run", progress=False).run()
    last = read_metrics(tmp_path / "run/metrics.jsonl")[-1]
    # Window 40 ending 90 steps (the gamma = 0.95 horizon) before step 200.
    assert last["critic/states"] == 40
    assert last["critic/overestimation"] == pytest.approx(
        last["critic/q"] - last["critic/return_soft"], rel=1e-6
    )
    assert all(np.isfinite(v) for v in last.values())
    assert 0.0 <= last["rollout/departs_from_mpc"] <= 1.0


def test_temporaries_of_a_killed_write_are_removed_at_the_next_start(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    stale = [run / ".checkpoint.pt.k2j3.tmp", run / ".policy_step002500.pt.x9.tmp"]
    for f in stale:
        f.write_bytes(b"partial")
    (run / "notes.tmp").write_text("not ours")
    Trainer(small(steps=10), run, progress=False)
    assert not any(f.exists() for f in stale) and (run / "notes.tmp").exists()


@pytest.mark.parametrize("episode_ends", ["terminal", "continue"])
def test_episode_ends_decide_what_an_end_stores(tmp_path, episode_ends):
    cfg = small(steps=150, updates_per_step=0, episode_ends=episode_ends)
    trainer = Trainer(cfg, tmp_path / "run", progress=False)
    trainer.run()
    buf, n = trainer.buffer, len(trainer.buffer)
    # s' of every transition against s of the next one: they differ only across an end that
    # the buffer stores as it happened (terminal), never when ends lead into the reset state.
    chained = np.array(
        [
            all(np.array_equal(buf.next_obs[k][i], buf.obs[k][i + 1]) for k in buf.obs)
            for i in range(n - 1)
        ]
    )
    ends = len(trainer.episode_returns)
    assert ends >= 2, "the run must cross episode ends to test them"
    if episode_ends == "continue":
        assert chained.all()
        assert not buf.terminated[:n].any()
    else:
        assert (~chained).sum() == ends
        assert buf.terminated[:n].sum() >= 1


def test_unknown_episode_ends_rejected(tmp_path):
    with pytest.raises(ValueError, match="train.episode_ends"):
        Trainer(small(episode_ends="sometimes"), tmp_path / "x", progress=False)


def test_a_checkpoint_evaluated_with_another_tanh_beta(tmp_path):
    final = Trainer(small(steps=60), tmp_path / "run", progress=False).run()
    env = PathCrowdEnv("paper")
    with pytest.raises(ValueError, match="tanh_beta must lie in"):
        load_policy(final, env, tanh_beta=-1.0)
    policy = load_policy(final, env, tanh_beta=-0.999)
    assert float(policy.agent.actor.tanh_beta().detach()) == pytest.approx(-0.999)
    obs, _ = env.reset(seed=5)
    for _ in range(20):
        a = policy.act(obs, env)
        # alpha = clip(alpha_raw - 0.999, 0, 1) <= 0.001 and |a_HA - a_MPC| <= 2 per component.
        assert np.abs(a - obs["mpc_actions"][0]).max() <= 0.002 + 1e-9
        obs, *_ = env.step(a)
