"""Experience logs and checkpoints are checked like the learner's transitions.

``drmpc train --from-log`` refuses, in one line with exit status 2, logs holding NaN,
``null``, huge positions or a 1e308 reward, ``reward_terms`` as a list or ``terminated`` as
a string; checkpoints with NaN weights or a ``dr-mpc-ood`` policy without a valid OOD index
are refused at load with a one-line :class:`~drmpc.core.files.CheckpointError`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap.writer import Writer

from drmpc.cli import main
from drmpc.core.files import CheckpointError
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.policy.checkpoint import load_policy_checkpoint
from drmpc.policy.store import load_checkpoint, save_checkpoint
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer
from drmpc.runtime.experience_log import ExperienceLogWriter, load_transitions
from support.agents import TINY_AGENT

SCENARIO = "examples/scenarios/empty/line-up.yaml"


def env_messages(n: int = 3) -> list[dict]:
    """``n`` transition messages of the simulator, as the log writer would write them."""
    env = PathCrowdEnv(SCENARIO)
    obs, _ = env.reset(seed=0)
    out = []
    for _ in range(n):
        nxt, r, term, trunc, info = env.step(obs["mpc_actions"][0])
        out.append(
            {
                "obs": {k: v.tolist() for k, v in obs.items()},
                "action": info["executed_action"].tolist(),
                "reward": r,
                "next_obs": {k: v.tolist() for k, v in nxt.items()},
                "terminated": bool(term),
                "truncated": bool(trunc),
                "cell": -1,
                "reward_terms": {"path_advancement": info["reward/path_advancement"]},
            }
        )
        obs = nxt
    return out


def write_raw_log(path, messages: list[dict]) -> str:
    """An MCAP log of raw JSON ``/drmpc/transition`` messages (NaN as JSON's ``NaN``)."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        schema = w.register_schema(name="drmpc-json", encoding="jsonschema", data=b"{}")
        ch = w.register_channel(
            topic="/drmpc/transition", message_encoding="json", schema_id=schema
        )
        for i, m in enumerate(messages):
            w.add_message(ch, log_time=i, publish_time=i, sequence=i, data=json.dumps(m).encode())
        w.finish()
    return str(path)


def poisoned_logs(tmp_path) -> dict[str, tuple[str, str]]:
    """Per attack: (log file, what the refusal must name)."""
    out = {}

    def case(name: str, edit, expect: str) -> None:
        msgs = env_messages()
        edit(msgs[1])
        out[name] = (write_raw_log(tmp_path / f"{name}.mcap", msgs), expect)

    case(
        "nan",
        lambda m: m["obs"]["humans"][0][0].__setitem__(0, float("nan")),
        r"transition 1: obs\['humans'\] holds nan",
    )
    case(
        "null",
        lambda m: m["next_obs"]["path"][0].__setitem__(0, None),
        r"transition 1: next_obs\['path'\] positions holds nan",
    )
    case(
        "1e300",
        lambda m: m["obs"]["robot_positions"][0].__setitem__(1, 1e300),
        r"transition 1: obs\['robot_positions'\] holds inf",
    )
    case(
        "1e308 reward",
        lambda m: m.__setitem__("reward", 1e308),
        r"transition 1: reward is 1e\+308, outside \[-",
    )
    case(
        "reward_terms list",
        lambda m: m.__setitem__("reward_terms", [1, 2]),
        "transition 1: field reward_terms must be an object of numbers, got list",
    )
    case(
        "terminated string",
        lambda m: m.__setitem__("terminated", "false"),
        "transition 1: field terminated must be true or false, got 'false'",
    )
    case(
        "null reward",
        lambda m: m.__setitem__("reward", None),
        "transition 1: field reward must be a number, got None",
    )
    return out


def test_poisoned_logs_are_refused_by_train_from_log_in_one_line(tmp_path, capsys):
    good = write_raw_log(tmp_path / "good.mcap", env_messages())
    assert len(load_transitions(good)) == 3
    for name, (log, expect) in poisoned_logs(tmp_path).items():
        out = tmp_path / f"run-{name}"
        code = main(["train", "--from-log", log, "--out", str(out), "--quiet", "--updates", "2"])
        err = capsys.readouterr().err.strip()
        assert code == 2, (name, err)
        assert len(err.splitlines()) == 1 and "Traceback" not in err, (name, err)
        assert re.search(expect, err), (name, err)
        assert not (out / "final.pt").exists(), name


def test_log_writer_nan_reads_back_as_refused(tmp_path):
    # The writer keeps NaN in arrays (JSON NaN) and writes null for a NaN number.
    msgs = env_messages(2)
    path = tmp_path / "w.mcap"
    with ExperienceLogWriter(path) as log:
        for i, m in enumerate(msgs):
            obs = {k: np.asarray(v, dtype=np.float32) for k, v in m["obs"].items()}
            obs["human_lengths"] = obs["human_lengths"].astype(np.int64)
            nxt = {k: np.asarray(v, dtype=np.float32) for k, v in m["next_obs"].items()}
            nxt["human_lengths"] = nxt["human_lengths"].astype(np.int64)
            if i == 1:
                obs["mpc_actions"][0, 0] = np.nan
            log.log_transition(i, obs, m["action"], m["reward"], nxt, False)
    code = main(["train", "--from-log", str(path), "--out", str(tmp_path / "r"), "--quiet"])
    assert code == 2


def _policy_file(tmp_path, model: str, steps: int = 12) -> str:
    train = TrainConfig(
        model=model, steps=steps, seed=0, batch_size=4, warmup_steps=4, checkpoint_every=100,
        log_every=4, window=8, tensorboard=False, threads=1,
    )  # fmt: skip
    return str(
        Trainer(
            ExperimentConfig(train=train, agent=TINY_AGENT), tmp_path / model, progress=False
        ).run()
    )


def test_checkpoints_with_nonfinite_weights_or_no_valid_ood_index_are_refused(tmp_path, capsys):
    ood_final = _policy_file(tmp_path, "dr-mpc-ood")
    # A run shorter than ood.refit_every still writes a usable index.
    assert load_policy_checkpoint(ood_final).detector.size == 12
    plain = load_checkpoint(_policy_file(tmp_path, "dr-mpc"))
    data = load_checkpoint(ood_final)

    def variant(name: str, edit) -> str:
        d = {k: v for k, v in (plain if name == "relabelled" else data).items() if k != "format"}
        edit(d)
        path = str(tmp_path / f"{name}.pt")
        save_checkpoint(path, d)
        return path

    first = next(iter(data["actor"]))
    cases = {
        "relabelled": (lambda d: d.update(model="dr-mpc-ood"), "without an OOD index"),
        "index removed": (lambda d: d.pop("ood"), "without an OOD index"),
        "index empty": (lambda d: d.update(ood={}), "without an OOD index"),
        "index nan": (
            lambda d: d.update(ood={**d["ood"], "vectors": d["ood"]["vectors"] * np.nan}),
            "vectors hold NaN or infinity",
        ),
        "no vectors": (
            lambda d: d.update(ood={**d["ood"], "vectors": d["ood"]["vectors"][:0]}),
            rf"vectors must be an \(n >= 1, {TINY_AGENT.network.fused_dim}\) array",
        ),
        "nan weights": (
            lambda d: d.update(actor={**d["actor"], first: d["actor"][first] * float("nan")}),
            f"{first} holds NaN or infinity",
        ),
    }
    for name, (edit, expect) in cases.items():
        path = variant(name, edit)
        with pytest.raises(CheckpointError, match=expect):
            load_policy_checkpoint(path)
        code = main(["simulate", "--scenario", SCENARIO, "--policy", path, "--episodes", "1"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1, (name, err)
    # Loading the good ones still works, bit for bit.
    again = load_policy_checkpoint(ood_final)
    assert all(
        torch.equal(again.agent.actor.state_dict()[k], data["actor"][k]) for k in data["actor"]
    )


def test_a_training_checkpoint_with_nan_weights_is_not_resumed(tmp_path, capsys):
    train = TrainConfig(
        model="dr-mpc", steps=12, seed=0, batch_size=4, warmup_steps=4, checkpoint_every=6,
        log_every=4, window=8, tensorboard=False, threads=1,
    )  # fmt: skip
    run = tmp_path / "run"
    Trainer(ExperimentConfig(train=train, agent=TINY_AGENT), run, progress=False).run()
    state = load_checkpoint(run / "checkpoint.pt")
    critic = state["agent"]["learner"]["critics"]
    name = next(iter(critic))
    critic[name] = critic[name] * float("nan")
    save_checkpoint(run / "checkpoint.pt", {k: v for k, v in state.items() if k != "format"})
    with pytest.raises(CheckpointError, match=r"agent/learner/critics/.* holds NaN or infinity"):
        Trainer(ExperimentConfig(), run, resume=True, progress=False)
    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "holds NaN or infinity; the run cannot resume" in err


def test_checkpoints_carry_a_digest_that_catches_damage_and_edits(tmp_path, capsys):
    path = _policy_file(tmp_path, "dr-mpc")
    data = load_checkpoint(path)
    name = max(data["actor"], key=lambda k: data["actor"][k].numel())
    raw = bytearray(Path(path).read_bytes())
    at = raw.find(data["actor"][name].numpy().tobytes())
    assert at > 0
    damaged = tmp_path / "damaged.pt"
    for i in range(20):  # flipped bits inside the tensor data: still a loadable torch file
        raw[at + 4 * i] ^= 0x10
    damaged.write_bytes(bytes(raw))
    assert torch.load(damaged, weights_only=True)["kind"] == "policy"
    with pytest.raises(CheckpointError, match="fails its content check"):
        load_checkpoint(damaged)
    assert main(["simulate", "--scenario", SCENARIO, "--policy", str(damaged)]) == 2
    assert "fails its content check" in capsys.readouterr().err
    # Edited without going through save_checkpoint: the digest no longer matches.
    stored = torch.load(path, weights_only=True)
    edited = tmp_path / "edited.pt"
    torch.save({**stored, "model": "dr-mpc-ood"}, edited)
    with pytest.raises(CheckpointError, match="fails its content check"):
        load_checkpoint(edited)
    # A checkpoint written before digests existed loads as it did.
    legacy = tmp_path / "legacy.pt"
    torch.save({k: v for k, v in stored.items() if k != "sha256"}, legacy)
    again = load_checkpoint(legacy)
    assert "sha256" not in again and torch.equal(again["actor"][name], data["actor"][name])
