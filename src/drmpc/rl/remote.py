"""Actor-learner training: a learner service and a simulated robot, over ZeroMQ.

The paper's hardware training (Section VII) runs the learner on another computer: the
robot streams its experience and "inference model weights are periodically updated";
"after every 500 experience tuples, we paused data collection to allow the model to
update, performing twice as many training updates as environment samples".

:class:`LearnerService` is that computer: it builds the agent, the replay buffer and (for
``dr-mpc-ood``) the OOD detector from an :class:`~drmpc.rl.config.ExperimentConfig`, adds
every received transition, runs the trainer's updates (``updates_per_step`` per transition
after warm-up, :func:`drmpc.rl.trainer.learn`), refits the OOD index on the trainer's
schedule, publishes weights, and writes ``config.json``, ``metrics.jsonl``, policy
snapshots ``policy_step<N>.pt``, ``checkpoint.pt`` and ``final.pt`` into its run folder
(``final.pt`` loads like any ``drmpc train`` output). Transitions are learned from one at a
time in arrival order, so the update schedule is the trainer's, whatever the network does.

:class:`~drmpc.rl.sim_actor.SimActor` is the robot, played by the simulator: it acts
through the trainer's own
:func:`~drmpc.rl.trainer.choose_action` (exploring; OOD + CVMM for ``dr-mpc-ood``), streams
every stored transition (the soft-reset recovery steps never leave the environment) and
swaps in new weights between steps. The wire format and the robot-side client are in
:mod:`drmpc.runtime.streaming`; a real robot uses the same client with
:meth:`drmpc.runtime.controller.Controller.load_weights`.

Publications (each a :class:`~drmpc.runtime.streaming.PolicyWeights`): at start (version 0),
after every ``publish_every`` updates, after each OOD refit, after every ``pause_every``
transitions (the robot is waiting), and at the end; plus a republication of the newest on
each ``sync`` request.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zmq

from drmpc.core.config_io import from_dict, to_dict
from drmpc.core.files import atomic_write_json
from drmpc.core.names import REMOTE_MODELS
from drmpc.obs.builder import observation_shapes
from drmpc.policy.store import save_checkpoint
from drmpc.rl.buffer import ReplayBuffer
from drmpc.rl.config import ExperimentConfig
from drmpc.rl.inbox import LearnerInbox, WeightsGate, check_streamed
from drmpc.rl.metrics_log import MetricsLog
from drmpc.rl.rolling import Rolling
from drmpc.rl.setup import (
    build_agent,
    experiment_config,
    random_state,
    restore_random,
    resume_checkpoint,
    saved_config,
    start_run,
)
from drmpc.rl.trainer import learn, policy_payload, refit_ood
from drmpc.rl.validate import InvalidTransitionError, transition_limits
from drmpc.runtime.link_keys import CurveKeys, allow_only, curve_keys, make_server
from drmpc.runtime.streaming import endpoints
from drmpc.runtime.wire import MAX_HEADER_BYTES, PolicyWeights, Transition, encode_weights
from drmpc.safety.ood import KNNOODDetector
from drmpc.sim.rewards import REWARD_TERMS

PAPER_PAUSE_EVERY = 500
"""The paper's pause schedule: data collection pauses after every 500 transitions."""


@dataclass(frozen=True)
class LearnerConfig:
    """The learner service's transport and publication settings.

    Attributes:
        bind: endpoint the robot connects to (``tcp://*:5555``; the weights go out on the
            next port, see :func:`drmpc.runtime.streaming.endpoints`). Ours.
        pause_every: make the robot pause after every this many transitions until their
            updates are done and the new weights are out (paper: 500; 0, the default:
            never pause, the robot acts on whatever weights it has).
        publish_every: learner updates between weight publications (ours: 100, i.e. every
            50 transitions at two updates each, about 12 s of the simulator's 4 Hz steps).
        republish_min_s: a ``sync`` request within this many seconds of the last publication
            is not answered again (ours: 0.25 s, half the robot's request interval).
        queue_limit: received messages ZeroMQ holds while the learner is busy (10,000).
        max_message_bytes: the largest message frame the transitions socket accepts
            (ZeroMQ's ``MAXMSGSIZE``: a peer that sends a bigger one is disconnected before
            it is read; 1 MiB, about 600 times a transition frame of the paper's layout; at
            least the run's largest observation array and 64 KiB, checked at start).
        robot_address: accept transitions, ``sync`` and ``bye`` only from this IP address
            (ZeroMQ's ``Peer-Address``; tcp endpoints only; ``""``, the default: from any
            peer). An address is no authentication: it keeps other hosts from ending the
            run or feeding it, not a host that can take that address.
        curve_secret_key: path of the learner's secret certificate (``learner.key_secret``,
            :func:`drmpc.runtime.link_keys.generate_keys`); with ``curve_robot_key``, both
            sockets are ZeroMQ CURVE servers: the link is encrypted and only that robot gets
            through (``""``, the default: unencrypted, any peer connects). Ours.
        curve_robot_key: path of the robot's public certificate (``robot.key``): the one
            client key allowed to send transitions and receive weights. Set with
            ``curve_secret_key`` or not at all.
    """

    bind: str = "tcp://*:5555"
    pause_every: int = 0
    publish_every: int = 100
    republish_min_s: float = 0.25
    queue_limit: int = 10_000
    max_message_bytes: int = 1 << 20
    robot_address: str = ""
    curve_secret_key: str = ""
    curve_robot_key: str = ""

    def __post_init__(self) -> None:
        endpoints(self.bind)
        if self.pause_every < 0:
            raise ValueError(f"pause_every must be >= 0, got {self.pause_every}")
        if self.publish_every < 1:
            raise ValueError(f"publish_every must be >= 1, got {self.publish_every}")
        if not (math.isfinite(self.republish_min_s) and self.republish_min_s >= 0):
            raise ValueError(f"republish_min_s must be >= 0, got {self.republish_min_s}")
        if self.queue_limit < 1:
            raise ValueError(f"queue_limit must be >= 1, got {self.queue_limit}")
        if not MAX_HEADER_BYTES <= self.max_message_bytes <= 1 << 31:
            raise ValueError(
                f"max_message_bytes must be in [{MAX_HEADER_BYTES}, {1 << 31}], "
                f"got {self.max_message_bytes}"
            )
        if self.robot_address and not self.bind.startswith("tcp://"):
            raise ValueError("robot_address needs a tcp:// bind (other transports have none)")
        self.curve()

    def curve(self) -> CurveKeys | None:
        """The learner's CURVE keys (``peer``: the robot's); ``None``: unencrypted.

        Raises:
            ValueError: only one of the two paths set, or a key file unusable (named).
        """
        return curve_keys(
            self.curve_secret_key,
            self.curve_robot_key,
            ("LearnerConfig.curve_secret_key", "LearnerConfig.curve_robot_key"),
        )


class LearnerService:
    """Learns from transitions streamed by a robot and publishes its weights.

    Stops after ``cfg.train.steps`` transitions, on the robot's ``bye``, when ``stop`` (of
    :meth:`serve`) is set, or on ``KeyboardInterrupt``; every stop writes ``final.pt``,
    publishes the final weights and closes the sockets. An internal error closes the sockets
    and re-raises without writing ``final.pt``: ``--resume`` continues from the last
    checkpoint.

    Args:
        cfg: the experiment configuration (``train.steps`` is the number of transitions to
            learn from; the env settings are sent to the robot).
        out_dir: run folder (created).
        config: transport and publication settings.
        progress: show a progress bar on stderr.
        resume: continue the run in ``out_dir`` from its ``checkpoint.pt``: the saved
            experiment config is used (``cfg`` is ignored) and, unless ``config`` is
            given, the saved transport settings; the robot reconnects and streams on.

    Raises:
        ValueError: an unusable configuration or a model other than :data:`REMOTE_MODELS`.
        RuntimeError: an endpoint that cannot be bound (named).
    """

    def __init__(
        self,
        cfg: ExperimentConfig,
        out_dir: str | Path,
        config: LearnerConfig | None = None,
        progress: bool = False,
        resume: bool = False,
    ):
        self.out = Path(out_dir)
        state: dict[str, Any] | None = None
        if resume:
            cfg, config, state = _resume_state(self.out, config)
        setup = start_run(cfg, self.out, state)
        t = cfg.train
        if t.model not in REMOTE_MODELS:
            raise ValueError(
                f"the actor-learner mode trains {' or '.join(REMOTE_MODELS)}, not {t.model!r}"
            )
        self.cfg = cfg
        self.config = config or LearnerConfig()
        self.progress = progress
        self.machine = setup.machine
        #: What differs from the machine that wrote the resumed checkpoint; empty when fresh.
        self.machine_changes = setup.machine_changes
        self.device = setup.device
        self.rng = setup.rng
        self.agent = build_agent(setup)
        self.buffer = ReplayBuffer(cfg.env.obs, t.buffer_capacity)
        self.detector = (
            KNNOODDetector(cfg.ood, cfg.agent.network.fused_dim)
            if t.model == "dr-mpc-ood"
            else None
        )
        self.expected = observation_shapes(cfg.env.obs)
        self.rolling = Rolling(t.window)
        self.limits = transition_limits(cfg)
        _check_message_limit(self.config, self.expected)
        self.inbox = LearnerInbox(self.expected, self.config.robot_address)
        self.gate = WeightsGate()
        self.transitions = 0
        """Transitions learned from (added, and their updates done)."""
        self.updates = 0
        """Learner updates done."""
        self.version = -1
        """Version of the last publication (-1: none yet)."""
        self._sums: dict[str, float] = {}
        self._count = 0
        self._timing = {"update": 0.0, "publish": 0.0, "publishes": 0.0}
        self._updates_at_publish = 0
        self._logged = 0
        self._published: list[bytes] | None = None
        self._published_at = -math.inf
        self.weights_bytes = 0
        """Size of the last weight message in bytes."""
        self.out.mkdir(parents=True, exist_ok=True)
        if state is None:
            atomic_write_json(self.out / "config.json", to_dict(cfg))
        else:
            self._load_state(state)
        atomic_write_json(self.out / "learner.json", to_dict(self.config))
        self._open_sockets()
        self.log = MetricsLog(
            self.out,
            resume_step=None if state is None else self.transitions,
            tensorboard=t.tensorboard,
        )

    def _open_sockets(self) -> None:
        """Bind the transitions (PULL) and weights (PUB) sockets, CURVE servers when keyed.

        Raises:
            RuntimeError: an endpoint cannot be bound (the sockets are closed first).
        """
        keys = self.config.curve()
        self._ctx = zmq.Context()
        # The ZAP handler runs before anything binds: a CURVE server without one lets every
        # client key in.
        self._auth = None if keys is None else allow_only(self._ctx, keys.peer)
        t_ep, w_ep = endpoints(self.config.bind)
        self._pull = self._ctx.socket(zmq.PULL)
        self._pull.setsockopt(zmq.RCVHWM, self.config.queue_limit)
        self._pull.setsockopt(zmq.MAXMSGSIZE, self.config.max_message_bytes)
        self._pub = self._ctx.socket(zmq.PUB)
        # A slow subscriber only ever needs the newest weights: keep few in flight.
        self._pub.setsockopt(zmq.SNDHWM, 4)
        self._pub.setsockopt(zmq.LINGER, 1000)
        for sock, ep in ((self._pull, t_ep), (self._pub, w_ep)):
            if keys is not None:
                make_server(sock, keys)
            try:
                sock.bind(ep)
            except zmq.ZMQError as exc:
                self._close()
                raise RuntimeError(f"cannot bind {ep}: {exc}") from None

    @property
    def rejected(self) -> int:
        """Received messages dropped: malformed, from another address, or invalid."""
        return self.inbox.rejected

    @property
    def last_rejection(self) -> str | None:
        """Why the last message was dropped (``None``: none yet)."""
        return self.inbox.last_rejection

    # ------------------------------------------------------------------ publishing
    def weights(self) -> PolicyWeights:
        """The current weights as the robot receives them."""
        return PolicyWeights(
            version=self.version + 1,
            model=self.cfg.train.model,
            actor=self.agent.policy_state_dict(),
            ood=None if self.detector is None else self.detector.state_dict(),
            transitions=self.transitions,
            updates=self.updates,
            pause_every=self.config.pause_every,
            config=to_dict(self.cfg),
        )

    def publish(self) -> None:
        """Publish the current weights (a new version).

        Weights with a NaN or an infinity never go out: the new version carries the last
        good ones (see :class:`~drmpc.rl.inbox.WeightsGate`).
        """
        t0 = time.perf_counter()
        w = self.weights()
        good = self.gate.good
        if self.gate.admit(w) is not None and good is not None:
            w = dataclasses.replace(w, actor=good.actor, ood=good.ood)
        frames = encode_weights(w)
        self.version += 1
        self._pub.send_multipart(frames, copy=False)
        self._published, self._published_at = frames, time.monotonic()
        self._updates_at_publish = self.updates
        self.weights_bytes = sum(len(f) for f in frames)
        self._timing["publish"] += time.perf_counter() - t0
        self._timing["publishes"] += 1

    def _republish(self) -> None:
        if self._published is None:
            self.publish()
        elif time.monotonic() - self._published_at >= self.config.republish_min_s:
            self._pub.send_multipart(self._published, copy=False)
            self._published_at = time.monotonic()

    # ------------------------------------------------------------------ learning
    def add(self, tr: Transition) -> None:
        """Learn from one transition: store it, update, refit, log, checkpoint, publish.

        Raises:
            InvalidTransitionError: a transition outside the physical bounds
                (:mod:`drmpc.rl.validate`); nothing has changed.
        """
        t = self.cfg.train
        check_streamed(self.limits, tr)
        self.buffer.add(
            tr.obs,
            tr.action,
            tr.reward,
            tr.next_obs,
            tr.terminated,
            executed_action=tr.executed_action,
            cell=tr.cell,
        )
        self.rolling.outcomes.append(tr.outcome)
        self.rolling.rewards.append(tr.reward)
        for k in REWARD_TERMS:
            self.rolling.terms[k].append(tr.info.get(f"reward/{k}", 0.0))
        if "ood/in_distribution" in tr.info:
            self.rolling.in_dist.append(tr.info["ood/in_distribution"])
            self.rolling.overridden.append(tr.info.get("ood/overridden", 0.0))
        steps_done = self.transitions + 1
        tu = time.perf_counter()
        n = learn(self.agent, self.buffer, self.rng, t, steps_done, self._sums)
        self._timing["update"] += time.perf_counter() - tu
        self.updates += n
        self._count += n
        self.transitions = steps_done
        due = self.updates - self._updates_at_publish >= self.config.publish_every
        # The trainer refits before acting at data step `steps_done`: same buffer, same weights.
        if self.detector is not None and steps_done % self.cfg.ood.refit_every == 0:
            refit_ood(self.detector, self.agent, self.buffer)
            due = True
        pause = self.config.pause_every
        if pause > 0 and steps_done % pause == 0:
            due = True
        if due:
            self.publish()
        # After publishing, so that a checkpoint holds the version the robot has seen.
        if steps_done % t.log_every == 0 or steps_done == t.steps:
            self._log(steps_done)
            self._logged = steps_done
        if steps_done % t.checkpoint_every == 0 and steps_done < t.steps:
            self.save(steps_done)

    def _log(self, steps_done: int) -> None:
        t = self.cfg.train
        m = self.rolling.metrics()
        for k, v in self._sums.items():
            m[k] = v / max(self._count, 1)
        m["stream/transitions"] = float(self.transitions)
        m["stream/updates"] = float(self.updates)
        m["stream/weights_version"] = float(self.version)
        m["stream/weights_bytes"] = float(self.weights_bytes)
        m["stream/rejected"] = float(self.rejected)
        m["learner/rejected"] = float(self.inbox.invalid)
        m["learner/withheld"] = float(self.gate.withheld)
        m["stream/buffer_size"] = float(len(self.buffer))
        m["time/update_ms"] = 1000 * self._timing["update"] / t.log_every
        pubs = self._timing["publishes"]
        if pubs:
            m["time/publish_ms"] = 1000 * self._timing["publish"] / pubs
        self._timing = {"update": 0.0, "publish": 0.0, "publishes": 0.0}
        self._sums, self._count = {}, 0
        self.log.write(steps_done, m)

    def save(self, step: int) -> None:
        """Write ``checkpoint.pt`` (learner state) and the policy snapshot of ``step``."""
        state = {
            "kind": "learner-state",
            "step": step,
            "updates": self.updates,
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "detector": self.detector.state_dict() if self.detector is not None else {},
            **random_state(self.rng),
            "rolling": self.rolling.state_dict(),
            "sums": dict(self._sums),
            "count": self._count,
            # Publication numbering continues after a resume, so versions never go back.
            "version": self.version,
            "weights_bytes": self.weights_bytes,
            "machine": self.machine,
        }
        save_checkpoint(self.out / "checkpoint.pt", state)
        save_checkpoint(
            self.out / f"policy_step{step:06d}.pt",
            policy_payload(self.cfg, self.agent, self.detector, step, self.buffer),
        )

    def _load_state(self, s: dict[str, Any]) -> None:
        self.agent.load_state_dict(s["agent"])
        self.buffer.load_state_dict(s["buffer"])
        if self.detector is not None and s["detector"]:
            self.detector.load_state_dict(s["detector"])
        self.rolling.load_state_dict(s["rolling"])
        self._sums, self._count = dict(s["sums"]), int(s["count"])
        self.transitions = self._logged = int(s["step"])
        self.updates = self._updates_at_publish = int(s["updates"])
        self.version, self.weights_bytes = int(s["version"]), int(s["weights_bytes"])
        restore_random(self.rng, s)

    # ------------------------------------------------------------------ the loop
    def serve(self, stop: threading.Event | None = None) -> Path:
        """Receive and learn until done; returns the path of ``final.pt``."""
        t = self.cfg.train
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=t.steps, desc=f"learner {t.model}", unit="tr", dynamic_ncols=True)
        failed = False
        try:
            self.publish()
            while self.transitions < t.steps and not (stop is not None and stop.is_set()):
                if not self._pull.poll(100, zmq.POLLIN):
                    continue
                msg = self.inbox.read(self._pull.recv_multipart(copy=False))
                if msg is None:
                    continue
                kind, tr = msg
                if tr is not None:
                    try:
                        self.add(tr)
                    except InvalidTransitionError as exc:
                        self.inbox.refuse("invalid", str(exc))
                        continue
                    if bar is not None:
                        bar.update(1)
                elif kind == "sync":
                    self._republish()
                elif kind == "bye":
                    break
        except Exception:
            # An internal error is not a stop: no final.pt that would look like a finished
            # run, no last publication of weights the error may have left half updated. The
            # last checkpoint stays the place to resume from.
            failed = True
            raise
        finally:
            if bar is not None:
                bar.close()
            if failed:
                self.log.close()
                self._close()
            else:  # finished, stopped or interrupted (KeyboardInterrupt goes on afterwards)
                final = self._finish()
        return final

    def _finish(self) -> Path:
        step = self.transitions
        if self._logged != step:
            self._log(step)
        final = self.out / "final.pt"
        payload = policy_payload(self.cfg, self.agent, self.detector, step, self.buffer)
        self.publish()
        save_checkpoint(final, self.gate.final_payload(payload, self.weights()))
        self.log.close()
        self._close()
        return final

    def _close(self) -> None:
        self._pull.close(linger=0)
        self._pub.close()
        if self._auth is not None:
            self._auth.stop()  # its sockets would keep the context from terminating
        self._ctx.term()


def _check_message_limit(
    config: LearnerConfig, shapes: dict[str, tuple[tuple[int, ...], np.dtype[Any]]]
) -> None:
    """Reject a ``max_message_bytes`` below the run's largest observation array.

    ZeroMQ would disconnect the robot on its first transition rather than fail here.
    """
    largest = max(math.prod(s) * d.itemsize for s, d in shapes.values())
    if config.max_message_bytes < largest:
        raise ValueError(
            f"learner max_message_bytes = {config.max_message_bytes} is below this "
            f"run's largest observation array ({largest} bytes)"
        )


def saved_learner_config(out: str | Path, **changes: Any) -> LearnerConfig:
    """The transport settings saved in a run folder's ``learner.json``, fields replaced.

    Replacing before the settings are built lets a resumed run point at key files that have
    moved (the saved paths are never checked).

    Raises:
        FileNotFoundError: no ``learner.json``.
        ValueError: an unknown field or an unusable value (named).
    """
    path = Path(out) / "learner.json"
    if not path.is_file():
        raise FileNotFoundError(f"cannot resume: {path} does not exist")
    return from_dict(LearnerConfig, {**json.loads(path.read_text()), **changes})


def _resume_state(
    out: Path, config: LearnerConfig | None
) -> tuple[ExperimentConfig, LearnerConfig, dict[str, Any]]:
    """The saved experiment config, transport settings (unless given) and learner state."""
    for name in ("config.json", "learner.json", "checkpoint.pt"):
        if not (out / name).is_file():
            raise FileNotFoundError(f"cannot resume: {out / name} does not exist")
    cfg = experiment_config(saved_config(out))
    lc = config or saved_learner_config(out)
    state = resume_checkpoint(out, "learner-state")
    assert state is not None  # checked above
    return cfg, lc, state
