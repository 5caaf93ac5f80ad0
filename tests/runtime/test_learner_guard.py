"""A learner that no single message can poison or stop, over a real ZeroMQ link.

The robot side here is a raw PUSH socket that sends what a hostile or broken peer could:
NaN observations, finite but huge ones (3e38), a reward of 1e308 (inf in float32), a header
of 100,000 nested JSON lists, ``human_lengths`` of 10^6, a message over the size limit and a
``bye`` from another address; then good transitions. The learner must survive, count what
it refused, keep learning from the good ones and only ever publish finite weights.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time

import numpy as np
import pytest
import torch
import zmq

from drmpc.core.files import read_metrics
from drmpc.rl.remote import LearnerConfig, LearnerService
from drmpc.rl.trainer import ExperimentConfig
from drmpc.rl.validate import (
    InvalidTransitionError,
    check_transition,
    first_nonfinite,
    transition_limits,
)
from drmpc.runtime.wire import (
    PROTOCOL,
    Transition,
    decode_weights,
    encode_control,
    encode_transition,
)
from support.learner import STEPS, cfg_tiny, free_tcp_port, good_transition


def poisoned(cfg: ExperimentConfig) -> dict[str, list[bytes]]:
    """One message per attack of the fault-injection report."""
    base = good_transition(cfg, 999)
    nan = dataclasses.replace(base, obs={**base.obs, "humans": base.obs["humans"] * np.nan})
    huge = dict(base.obs, robot_positions=np.full_like(base.obs["robot_positions"], 3e38))
    lengths = base.obs["human_lengths"].copy()
    lengths[0] = 10**6
    nested = json.dumps({"protocol": PROTOCOL, "type": "transition"})[:-1] + ', "x": '
    return {
        "nan observations": encode_transition(nan, 0),
        "3e38 observations": encode_transition(dataclasses.replace(base, next_obs=huge), 1),
        "1e308 reward": encode_transition(dataclasses.replace(base, reward=1e308), 2),
        "nested header": [(nested + "[" * 100_000 + "]" * 100_000 + "}").encode()],
        "deep header": [(nested + "[" * 20_000 + "]" * 20_000 + "}").encode()],
        "huge human_lengths": encode_transition(
            dataclasses.replace(base, obs={**base.obs, "human_lengths": lengths}), 3
        ),
    }


def test_validation_names_the_field_value_and_range():
    cfg = cfg_tiny()
    limits = transition_limits(cfg)
    good = good_transition(cfg, 0)

    def check(tr: Transition) -> None:
        check_transition(
            limits, tr.obs, tr.action, tr.reward, tr.next_obs, tr.terminated,
            tr.executed_action, tr.cell, tr.outcome, tr.info,
        )  # fmt: skip

    check(good)
    lengths = good.obs["human_lengths"].copy()
    lengths[1] = 10**6
    cases = {
        r"obs\['human_lengths'\] holds 1000000, outside \[0, 7\]": dataclasses.replace(
            good, obs={**good.obs, "human_lengths": lengths}
        ),
        r"obs\['humans'\] holds nan": dataclasses.replace(
            good, obs={**good.obs, "humans": good.obs["humans"] * np.nan}
        ),
        r"next_obs\['path'\] positions holds 3e\+38 m, outside \[-10000, 10000\] m": (
            dataclasses.replace(good, next_obs={**good.next_obs, "path": good.obs["path"] + 3e38})
        ),
        r"reward is 1e\+308, outside": dataclasses.replace(good, reward=1e308),
        r"executed_action v holds 7 m/s, outside \[-1.5, 1.5\] m/s": dataclasses.replace(
            good, executed_action=np.array([7.0, 0.0])
        ),
        "terminated must be true or false": dataclasses.replace(good, terminated="false"),
        r"cell is 6, outside \[-1, 5\]": dataclasses.replace(good, cell=6),
        "outcome is 'evil'": dataclasses.replace(good, outcome="evil"),
        r"info\['ood/overridden'\] is 2": dataclasses.replace(good, info={"ood/overridden": 2}),
    }
    for message, tr in cases.items():
        with pytest.raises(InvalidTransitionError, match=message):
            check(tr)


def test_poisoned_messages_over_tcp_leave_the_learner_training_on_finite_weights(tmp_path):
    cfg = cfg_tiny()
    port = free_tcp_port()
    lc = LearnerConfig(
        bind=f"tcp://127.0.0.1:{port}",
        publish_every=2,
        max_message_bytes=1 << 19,
        robot_address="127.0.0.1",
    )
    learner = LearnerService(cfg, tmp_path / "run", lc)
    stop = threading.Event()
    result: dict[str, object] = {}

    def serve() -> None:
        try:
            result["final"] = learner.serve(stop)
        except BaseException as exc:  # noqa: BLE001 - reported by the test below
            result["error"] = exc

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    ctx = zmq.Context()
    weights: list = []
    try:
        sub = ctx.socket(zmq.SUB)
        sub.setsockopt(zmq.SUBSCRIBE, b"")
        sub.connect(f"tcp://127.0.0.1:{port + 1}")
        robot = ctx.socket(zmq.PUSH)
        robot.connect(f"tcp://127.0.0.1:{port}")
        # Another host (127.0.0.2 is loopback too) says bye; a third sends 1 MB at once.
        stranger = ctx.socket(zmq.PUSH)
        stranger.connect(f"tcp://127.0.0.2:0;127.0.0.1:{port}")
        big = ctx.socket(zmq.PUSH)
        big.connect(f"tcp://127.0.0.1:{port}")

        def drain(timeout_s: float) -> None:
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                if sub.poll(50):
                    weights.append(decode_weights(sub.recv_multipart()))

        # The first weights (version 0) answer a sync: the link is up.
        while not weights:
            robot.send_multipart(encode_control("sync", 0))
            drain(0.3)
        stranger.send_multipart(encode_control("bye", 0))
        big.send_multipart([b"{" + b" " * (1 << 20) + b"}"])
        for frames in poisoned(cfg).values():
            robot.send_multipart(frames)
        for k in range(STEPS):
            robot.send_multipart(encode_transition(good_transition(cfg, k), 10 + k))
        server.join(timeout=120)
        drain(0.5)
    finally:
        stop.set()
        server.join(timeout=30)
        ctx.destroy(linger=0)
    assert "error" not in result, result.get("error")
    assert not server.is_alive()
    # It learned from every good transition (the stranger's bye did not end it) ...
    assert learner.transitions == STEPS and learner.updates == 2 * (STEPS - 4)
    # ... and refused the four poisoned transitions and the two unreadable headers.
    assert learner.inbox.invalid == 4
    assert learner.inbox.malformed == 2
    assert learner.inbox.foreign == 1
    m = read_metrics(tmp_path / "run/metrics.jsonl")
    assert m[-1]["learner/rejected"] == 4 and m[-1]["learner/withheld"] == 0
    assert m[-1]["stream/rejected"] == 7
    assert all(np.isfinite(v) for r in m for v in r.values())
    # Every weight version that went out is finite, and training moved them.
    assert len(weights) >= 3 and weights[-1].version > weights[0].version
    for w in weights:
        assert first_nonfinite({"actor": w.actor}) is None, w.version
    first, last = weights[0].actor, weights[-1].actor
    assert any(not torch.equal(first[k], last[k]) for k in first)


def test_nonfinite_weights_are_never_published(tmp_path):
    cfg = cfg_tiny()
    learner = LearnerService(cfg, tmp_path / "run", LearnerConfig(bind=f"ipc://{tmp_path}/l"))
    try:
        learner.publish()
        good = decode_weights(learner._published)
        with torch.no_grad():
            next(learner.agent.actor.parameters()).fill_(float("nan"))
        learner.publish()
        out = decode_weights(learner._published)
        assert learner.gate.withheld == 1 and out.version == good.version + 1
        assert all(torch.equal(out.actor[k], good.actor[k]) for k in good.actor)
    finally:
        learner._finish()
    # final.pt holds the last good weights too.
    final = torch.load(tmp_path / "run/final.pt", weights_only=True)
    assert first_nonfinite(final["actor"]) is None


def test_learner_settings_are_checked():
    with pytest.raises(ValueError, match="max_message_bytes must be in"):
        LearnerConfig(max_message_bytes=10)
    with pytest.raises(ValueError, match="robot_address needs a tcp"):
        LearnerConfig(bind="ipc:///tmp/x", robot_address="127.0.0.1")


def test_an_internal_error_writes_no_final_policy(tmp_path, monkeypatch):
    cfg = cfg_tiny()
    learner = LearnerService(cfg, tmp_path / "run", LearnerConfig(bind=f"ipc://{tmp_path}/l"))

    def broken(tr):
        raise RuntimeError("a bug in the learner")

    monkeypatch.setattr(learner, "add", broken)
    ctx = zmq.Context()
    robot = ctx.socket(zmq.PUSH)
    robot.connect(f"ipc://{tmp_path}/l")
    robot.send_multipart(encode_transition(good_transition(cfg, 0), 10))
    try:
        with pytest.raises(RuntimeError, match="a bug in the learner"):
            learner.serve()
    finally:
        ctx.destroy(linger=0)
    assert not (tmp_path / "run/final.pt").exists()
    # A stop that is not an error still ends the run with final.pt.
    again = LearnerService(cfg, tmp_path / "run2", LearnerConfig(bind=f"ipc://{tmp_path}/m"))
    stop = threading.Event()
    stop.set()
    assert again.serve(stop) == tmp_path / "run2/final.pt"
    assert (tmp_path / "run2/final.pt").is_file()
