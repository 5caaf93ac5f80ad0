"""The encrypted actor-learner link (ZeroMQ CURVE), over real loopback tcp sockets.

With keys, the robot whose public key the learner holds streams and receives weights as
over the plain link; a robot with another key, a robot without keys and a robot that
expects another learner get nothing through. Unusable key files are refused in one line
naming the file, and ``drmpc keys`` writes the secret file readable by its owner only.
"""

from __future__ import annotations

import dataclasses
import os
import stat
import threading
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch
import zmq
import zmq.auth
from zmq.auth.thread import AuthenticationThread

from drmpc.cli import main
from drmpc.rl.remote import LearnerConfig, LearnerService, saved_learner_config
from drmpc.runtime.link_keys import generate_keys, load_key_pair, load_public_key
from drmpc.runtime.streaming import RobotLink, StreamConfig
from support.learner import STEPS, cfg_tiny, free_tcp_port, good_transition


@pytest.fixture
def keys(tmp_path: Path) -> dict[str, tuple[Path, Path]]:
    """Key pairs of the learner, its robot and a stranger: name -> (public, secret)."""
    return {name: generate_keys(tmp_path / name, name) for name in ("learner", "robot", "other")}


def robot_config(secret: Path | None, learner: Path | None, wait_s: float) -> StreamConfig:
    return StreamConfig(
        weights_timeout_s=wait_s,
        sync_every_s=0.2,
        send_timeout_s=2.0,
        linger_s=1.0,
        curve_secret_key=str(secret or ""),
        curve_learner_key=str(learner or ""),
    )


class Serving:
    """A CURVE learner on a free loopback port, serving in a thread."""

    def __init__(self, tmp_path: Path, keys: dict[str, tuple[Path, Path]]):
        self.port = free_tcp_port()
        self.endpoint = f"tcp://127.0.0.1:{self.port}"
        lc = LearnerConfig(
            bind=self.endpoint,
            publish_every=4,
            curve_secret_key=str(keys["learner"][1]),
            curve_robot_key=str(keys["robot"][0]),
        )
        self.learner = LearnerService(cfg_tiny(), tmp_path / "run", lc)
        self.stop = threading.Event()
        self.result: dict[str, object] = {}
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        try:
            self.result["final"] = self.learner.serve(self.stop)
        except BaseException as exc:  # noqa: BLE001 - reported by the tests
            self.result["error"] = exc

    def finish(self, timeout_s: float = 30.0) -> None:
        self.thread.join(timeout=timeout_s)
        self.stop.set()
        self.thread.join(timeout=10)
        assert not self.thread.is_alive(), "the learner did not stop"
        assert "error" not in self.result, self.result["error"]


def stream_all(link: RobotLink) -> int:
    """Connect, send every transition of the tiny run, say bye; the last version seen."""
    w = link.connect()
    cfg = cfg_tiny()
    for k in range(STEPS):
        link.send(good_transition(cfg, k))
    link.close()
    return w.version


def test_matching_keys_carry_transitions_and_weights(tmp_path, keys):
    run = Serving(tmp_path, keys)
    link = RobotLink(run.endpoint, robot_config(keys["robot"][1], keys["learner"][0], 20.0))
    try:
        assert link.sender._sock.get(zmq.MECHANISM) == zmq.CURVE
        assert run.learner._pull.get(zmq.MECHANISM) == zmq.CURVE
        assert run.learner._pub.get(zmq.CURVE_SERVER) == 1
        first = link.connect()
        cfg = cfg_tiny()
        for k in range(STEPS):
            link.send(good_transition(cfg, k))
        # publish_every=4 is every second transition: the 16th brings a publication.
        last = link.wait(STEPS, "the weights of every transition")
        link.close()
        run.finish()
    finally:
        run.stop.set()
    assert first.version == 0 and first.model == "dr-mpc"
    assert run.learner.transitions == STEPS and len(run.learner.buffer) == STEPS
    assert run.learner.rejected == 0
    assert last.transitions == STEPS and last.version > first.version
    trained = run.learner.agent.policy_state_dict()
    assert all(torch.equal(last.actor[k], trained[k]) for k in trained)
    assert any(not torch.equal(first.actor[k], trained[k]) for k in trained)
    # The ZAP handler stopped with the learner (its context could not have terminated else).
    assert not any(isinstance(t, AuthenticationThread) for t in threading.enumerate())


@pytest.mark.parametrize(
    ("who", "secret", "learner"),
    [
        ("a robot with another key", "other", "learner"),
        ("an unencrypted robot", None, None),
        ("a robot expecting another learner", "robot", "other"),
    ],
    ids=["wrong-key", "unencrypted", "wrong-learner"],
)
def test_only_the_allowed_robot_gets_through(tmp_path, keys, who, secret, learner):
    run = Serving(tmp_path, keys)
    try:
        wait_s = 1.5
        intruder = RobotLink(
            run.endpoint,
            dataclasses.replace(
                robot_config(
                    keys[secret][1] if secret else None,
                    keys[learner][0] if learner else None,
                    wait_s,
                ),
                send_timeout_s=0.5,
            ),
        )
        cfg = cfg_tiny()
        try:  # transitions and a bye: none may reach the learner
            for k in range(STEPS):
                intruder.sender.send(good_transition(cfg, k))
            intruder.sender.bye()
        except RuntimeError as exc:  # refused at the handshake: nowhere to queue them
            assert "could not queue" in str(exc)
        # Its sync requests go unanswered too (or have nowhere to go).
        with pytest.raises(RuntimeError, match="no weights from the learner|could not queue"):
            intruder.connect()
        assert intruder.newest is None and intruder.weights.rejected == 0
        assert run.learner.transitions == 0 and len(run.learner.buffer) == 0, who
        assert run.learner.rejected == 0  # not even a malformed message got in
        assert run.thread.is_alive()  # the bye did not end the run
        # The learner itself is fine: its own robot streams the whole run, while the
        # intruder keeps listening to the many versions published meanwhile.
        link = RobotLink(run.endpoint, robot_config(keys["robot"][1], keys["learner"][0], 20))
        assert stream_all(link) == 0
        run.finish()
        assert run.learner.version > 0
        assert intruder.weights.poll(0.5) is None, who
        intruder.close(bye=False)
    finally:
        run.stop.set()
    assert run.learner.transitions == STEPS


def _write(path: Path, text: str | bytes) -> Path:
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def test_bad_key_files_are_named_in_one_line(tmp_path, keys):
    (l_pub, l_sec), (r_pub, r_sec) = keys["learner"], keys["robot"]
    damaged = _write(
        tmp_path / "damaged.key_secret",
        r_sec.read_text().replace(load_key_pair(r_sec)[1].decode(), "0" * 40),
    )
    short = _write(tmp_path / "short.key", 'curve\n    public-key = "abc"\n')
    missing = tmp_path / "nope.key_secret"
    text = _write(tmp_path / "notes.txt", "hello\n")
    binary = _write(tmp_path / "blob", np.random.default_rng(0).bytes(512))
    huge = _write(tmp_path / "big", b"#" * (1 << 17))
    # case: (this end's secret file, the other end's public file, the bad one, message)
    cases = {
        "missing": (missing, r_pub, missing, "does not exist"),
        "text": (text, r_pub, text, "not a ZeroMQ CURVE certificate"),
        "binary": (binary, r_pub, binary, "not a ZeroMQ CURVE certificate"),
        "huge": (huge, r_pub, huge, "over 64 KiB"),
        "public as secret": (l_pub, r_pub, l_pub, "holds no secret key"),
        "secret as public": (l_sec, r_sec, r_sec, "holds a secret key"),
        "damaged secret": (damaged, r_pub, damaged, "does not belong to its public key"),
        "short key": (l_sec, short, short, "not 40 Z85 characters"),
        "own key as peer": (l_sec, l_pub, l_pub, "this end's own public key"),
    }
    for case, (secret, peer, bad, message) in cases.items():
        for make in (
            partial(LearnerConfig, curve_secret_key=str(secret), curve_robot_key=str(peer)),
            partial(StreamConfig, curve_secret_key=str(secret), curve_learner_key=str(peer)),
        ):
            with pytest.raises(ValueError, match=message) as info:
                make()
            msg = str(info.value)
            assert str(bad) in msg and "\n" not in msg, case
            assert "hello" not in msg and "abc" not in msg  # file content is never quoted
    with pytest.raises(ValueError, match="curve_secret_key and .*curve_robot_key go together"):
        LearnerConfig(curve_secret_key=str(l_sec))
    with pytest.raises(ValueError, match="curve_secret_key and .*curve_learner_key go together"):
        StreamConfig(curve_learner_key=str(l_pub))
    assert LearnerConfig().curve() is None and StreamConfig().curve() is None


def test_the_cli_reports_a_bad_key_file_in_one_line(tmp_path, keys, capsys):
    public = keys["robot"][0]
    code = main(
        ["actor", "--learner", "tcp://127.0.0.1:1", "--steps", "1",
         "--curve-secret-key", str(public), "--curve-learner-key", str(keys["learner"][0])]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("drmpc: error: ") and err.count("\n") == 1 and str(public) in err


def test_keys_secret_file_is_owner_only(tmp_path, capsys):
    old = os.umask(0)  # even a umask that would make it world-writable
    try:
        assert main(["keys", str(tmp_path / "k"), "--name", "robot"]) == 0
    finally:
        os.umask(old)
    out = capsys.readouterr().out.split()
    public, secret = Path(out[0]), Path(out[1])
    assert (public.name, secret.name) == ("robot.key", "robot.key_secret")
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600
    assert stat.S_IMODE(public.stat().st_mode) == 0o644
    assert sorted(p.name for p in (tmp_path / "k").iterdir()) == ["robot.key", "robot.key_secret"]
    # The pair belongs together and loads with pyzmq's own reader.
    assert load_key_pair(secret)[0] == load_public_key(public)
    assert zmq.auth.load_certificate(secret)[1] is not None
    # A second pair never replaces the first.
    before = secret.read_bytes()
    assert main(["keys", str(tmp_path / "k"), "--name", "robot"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot.key exists" in err
    assert secret.read_bytes() == before


def test_a_resume_may_point_at_moved_keys(tmp_path, keys):
    out = tmp_path / "run"
    out.mkdir()
    gone = tmp_path / "moved-away"
    (out / "learner.json").write_text(
        f'{{"bind": "tcp://*:5555", "curve_secret_key": "{gone}/learner.key_secret", '
        f'"curve_robot_key": "{gone}/robot.key"}}'
    )
    with pytest.raises(ValueError, match=f"key file {gone}/learner.key_secret does not exist"):
        saved_learner_config(out)
    lc = saved_learner_config(
        out, curve_secret_key=str(keys["learner"][1]), curve_robot_key=str(keys["robot"][0])
    )
    assert lc.curve() is not None and lc.bind == "tcp://*:5555"
