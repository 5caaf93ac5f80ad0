"""Actor-learner streaming over ZeroMQ: the wire format and the robot-side client.

The paper trains on the robot (Section VII): "real-time training occurs on another
computer. Inference model weights are periodically updated", and "after every 500
experience tuples, we paused data collection to allow the model to update, performing twice
as many training updates as environment samples". Here the robot (or the simulator standing
in for it) streams transitions to a learner service (:mod:`drmpc.rl.remote`) and receives
the learner's newest weights.

Sockets (two per link, derived from one endpoint by :func:`endpoints`)
    transitions: robot ``PUSH`` -> learner ``PULL`` (transitions and small control messages,
    in order); weights: learner ``PUB`` -> robot ``SUB``.

Messages are ZeroMQ multipart messages whose first frame is a JSON header. Nothing received
is unpickled: arrays travel as raw frames described by the header (dtype from a fixed list,
shape, byte count, all checked), and weights as a ``torch.save`` blob read back with
``torch.load(weights_only=True)`` (tensors and plain containers only).

``transition``
    header ``{"protocol", "type": "transition", "seq", "arrays": [{"name", "dtype",
    "shape"}, ...], "reward", "terminated", "cell", "outcome", "info"}`` followed by one frame
    per array: ``obs/<key>`` and ``next_obs/<key>`` for every observation key, ``action``
    (what the learner stores) and ``executed_action`` (what the robot executed), as
    :meth:`drmpc.rl.buffer.ReplayBuffer.add` takes them. ``info`` holds per-step figures for
    the learner's logs (reward terms, OOD flags).
``sync``
    header ``{"protocol", "type": "sync", "sent"}``: the robot waits for weights (at start
    and at a pause); the learner answers by republishing its newest weights. It also defeats
    ZeroMQ's "slow joiner" (a ``SUB`` misses what was published before it connected).
``bye``
    header ``{"protocol", "type": "bye", "sent"}``: the robot is done.
``weights``
    header ``{"protocol", "type": "weights", "version", "model", "transitions", "updates",
    "pause_every", "config", "nbytes"}`` and one frame: ``torch.save({"actor": state_dict,
    "ood": detector state or None})``. ``transitions`` counts the transitions whose updates
    were all done when the weights were published.

The pause schedule (paper): with the learner's ``pause_every`` N > 0, :class:`RobotLink`
blocks after every N-th transition until weights with ``transitions >= k*N`` arrive, i.e.
until the learner has added them, run its two updates per transition and published; a
learner that does not answer within ``weights_timeout_s`` raises ``RuntimeError``.

This module never imports the simulator: a real robot uses it with
:meth:`drmpc.runtime.controller.Controller.load_weights`.
"""

from __future__ import annotations

import io
import json
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import zmq

from drmpc.rl.io import from_storable, to_storable

PROTOCOL = "drmpc-stream/1"
"""Identifies the message layout; bumped when it changes incompatibly."""

ARRAY_DTYPES = ("float32", "float64", "int64", "int32", "bool")
"""The only array dtypes accepted on the wire (never ``object``)."""

MAX_ARRAYS = 64
"""Most array frames a transition may carry (an observation has six keys, so 14 in all)."""


class StreamError(ValueError):
    """A message that does not follow the wire format (the reason is in the message)."""


@dataclass
class Transition:
    """One stored experience tuple, as :meth:`drmpc.rl.buffer.ReplayBuffer.add` takes it.

    Attributes:
        obs: the state s, one array per observation key.
        action: the learner's action (see :func:`drmpc.rl.trainer.stored_action`).
        reward: the reward.
        next_obs: the next state s'.
        terminated: a terminal transition (no bootstrap).
        executed_action: the (v, w) the robot executed.
        cell: the chosen DR-MPC cell, -1 for the baselines.
        outcome: the step's episode outcome (``"success"``, ...), ``None`` while running.
        info: per-step figures for the learner's logs (``reward/<term>``,
            ``ood/in_distribution``, ``ood/overridden``).
    """

    obs: dict[str, np.ndarray]
    action: np.ndarray
    reward: float
    next_obs: dict[str, np.ndarray]
    terminated: bool
    executed_action: np.ndarray
    cell: int = -1
    outcome: str | None = None
    info: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class PolicyWeights:
    """A weight update published by the learner.

    Attributes:
        version: increases with every publication of a learner run (0: the initial weights).
        model: model kind (``dr-mpc``, ``dr-mpc-ood``, ...).
        actor: the actor's state dict.
        ood: the OOD detector's state (``{}``: not fitted yet), ``None`` for models without one.
        transitions: transitions the learner had fully learned from (added, updates done).
        updates: learner updates done so far.
        pause_every: the learner's pause schedule (0: the robot never waits).
        config: the learner's experiment config as a dict (to build the same agent and env).
    """

    version: int
    model: str
    actor: dict[str, torch.Tensor]
    ood: dict[str, Any] | None
    transitions: int
    updates: int
    pause_every: int
    config: dict[str, Any]


@dataclass(frozen=True)
class StreamConfig:
    """Robot-side transport settings (ours; the paper does not describe its transport).

    Attributes:
        weights_timeout_s: longest wait for weights, at start and at each pause, before the
            learner is declared gone (60 s: a pause covers 1,000 updates, well under a
            minute on a CPU learner at the paper's batch size).
        sync_every_s: while waiting, the robot repeats its ``sync`` request this often (0.5 s),
            in case a publication was missed.
        send_timeout_s: a transition that cannot be queued for this long (the queue is full:
            the learner is gone or far behind) raises (10 s).
        queue_limit: transitions queued on the robot before sending blocks (ZeroMQ's high
            water mark; 10,000: 40 minutes of the paper's 4 Hz experience).
        linger_s: at close, time left to deliver queued messages (5 s).
    """

    weights_timeout_s: float = 60.0
    sync_every_s: float = 0.5
    send_timeout_s: float = 10.0
    queue_limit: int = 10_000
    linger_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("weights_timeout_s", "sync_every_s", "send_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"StreamConfig.{name} must be a positive number, got {v!r}")
        if self.queue_limit < 1:
            raise ValueError(f"StreamConfig.queue_limit must be >= 1, got {self.queue_limit}")
        if not (math.isfinite(self.linger_s) and self.linger_s >= 0):
            raise ValueError(f"StreamConfig.linger_s must be >= 0, got {self.linger_s!r}")


def endpoints(endpoint: str) -> tuple[str, str]:
    """The (transitions, weights) endpoints of a link named by one endpoint.

    ``tcp://HOST:P`` uses port P for transitions and P + 1 for weights; ``ipc://PATH`` uses
    PATH and ``PATH.weights``; ``inproc://NAME`` likewise.

    Raises:
        ValueError: another transport, or a tcp endpoint without a numeric port.
    """
    if endpoint.startswith("tcp://"):
        host, sep, port = endpoint[len("tcp://") :].rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65535:
            raise ValueError(
                f"endpoint {endpoint!r} needs a port below 65535: tcp://HOST:PORT "
                "(PORT + 1 carries the weights)"
            )
        return endpoint, f"tcp://{host}:{int(port) + 1}"
    scheme, _, rest = endpoint.partition("://")
    if scheme in ("ipc", "inproc") and rest:
        return endpoint, endpoint + ".weights"
    raise ValueError(f"endpoint {endpoint!r} is not tcp://HOST:PORT, ipc://PATH or inproc://NAME")


# ------------------------------------------------------------------------ wire format


def _header(frames: list[bytes], kinds: tuple[str, ...]) -> dict[str, Any]:
    if not frames:
        raise StreamError("empty message")
    try:
        head = json.loads(bytes(frames[0]).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StreamError(f"message header is not JSON ({type(exc).__name__})") from None
    if not isinstance(head, dict):
        raise StreamError("message header is not a JSON object")
    if head.get("protocol") != PROTOCOL:
        raise StreamError(f"message protocol is {head.get('protocol')!r}, expected {PROTOCOL!r}")
    if head.get("type") not in kinds:
        raise StreamError(f"message type {head.get('type')!r} is not one of {', '.join(kinds)}")
    return head


def _int(head: Mapping[str, Any], name: str, low: int = 0) -> int:
    v = head.get(name)
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise StreamError(f"message field {name} must be an integer >= {low}, got {v!r}")
    return v


def _dumps(head: Mapping[str, Any]) -> bytes:
    # Infinity stays allowed: configs hold infinite settings (JSON as Python writes it).
    return json.dumps(head, separators=(",", ":")).encode()


def encode_transition(tr: Transition, seq: int) -> list[bytes]:
    """A transition as a multipart message (JSON header, then one frame per array).

    Raises:
        StreamError: a non-finite reward, an unsupported dtype or mismatched obs keys.
    """
    if set(tr.obs) != set(tr.next_obs):
        raise StreamError("obs and next_obs must have the same keys")
    arrays: list[tuple[str, np.ndarray]] = []
    for prefix, obs in (("obs", tr.obs), ("next_obs", tr.next_obs)):
        arrays += [(f"{prefix}/{k}", np.asarray(obs[k])) for k in sorted(obs)]
    arrays += [
        ("action", np.asarray(tr.action, dtype=np.float64)),
        ("executed_action", np.asarray(tr.executed_action, dtype=np.float64)),
    ]
    meta, frames = [], []
    for name, a in arrays:
        if a.dtype.name not in ARRAY_DTYPES:
            raise StreamError(f"array {name} has dtype {a.dtype.name}, not one of {ARRAY_DTYPES}")
        meta.append({"name": name, "dtype": a.dtype.name, "shape": list(a.shape)})
        frames.append(np.ascontiguousarray(a).tobytes())
    reward = float(tr.reward)
    if not math.isfinite(reward):
        raise StreamError(f"reward must be finite, got {reward!r}")
    head = {
        "protocol": PROTOCOL,
        "type": "transition",
        "seq": int(seq),
        "arrays": meta,
        "reward": reward,
        "terminated": bool(tr.terminated),
        "cell": int(tr.cell),
        "outcome": tr.outcome,
        "info": {k: float(v) for k, v in tr.info.items()},
    }
    if not all(math.isfinite(v) for v in head["info"].values()):  # type: ignore[attr-defined]
        raise StreamError("transition info must be finite numbers")
    return [_dumps(head), *frames]


def decode_transition(
    frames: list[bytes],
    expected: Mapping[str, tuple[tuple[int, ...], np.dtype]] | None = None,
) -> tuple[int, Transition]:
    """Read a transition message, checking everything.

    Args:
        frames: the multipart message.
        expected: per observation key its shape and dtype (from
            :func:`drmpc.rl.buffer.observation_shapes`); ``None`` accepts any layout.

    Returns:
        ``(seq, transition)``; the arrays are read-only views of the received frames.

    Raises:
        StreamError: the reason the message is unusable.
    """
    head = _header(frames, ("transition",))
    seq = _int(head, "seq")
    meta = head.get("arrays")
    if not isinstance(meta, list) or len(meta) > MAX_ARRAYS:
        raise StreamError(f"transition field arrays must be a list of at most {MAX_ARRAYS}")
    if len(frames) != len(meta) + 1:
        raise StreamError(
            f"transition announces {len(meta)} arrays but carries {len(frames) - 1} frames"
        )
    arrays: dict[str, np.ndarray] = {}
    for m, frame in zip(meta, frames[1:], strict=True):
        if not isinstance(m, dict) or not isinstance(m.get("name"), str):
            raise StreamError("transition array entries need a name")
        name, dtype, shape = m["name"], m.get("dtype"), m.get("shape")
        if dtype not in ARRAY_DTYPES:
            raise StreamError(f"array {name} has dtype {dtype!r}, not one of {ARRAY_DTYPES}")
        if not (
            isinstance(shape, list)
            and len(shape) <= 8
            and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)
        ):
            raise StreamError(f"array {name} has an invalid shape {shape!r}")
        dt = np.dtype(dtype)
        size = math.prod(shape) * dt.itemsize
        buf = memoryview(frame)
        if buf.nbytes != size:
            raise StreamError(
                f"array {name} of shape {tuple(shape)} {dtype} needs {size} bytes, got {buf.nbytes}"
            )
        if name in arrays:
            raise StreamError(f"array {name} appears twice")
        arrays[name] = np.frombuffer(buf, dtype=dt).reshape(shape)
    obs = {k[4:]: v for k, v in arrays.items() if k.startswith("obs/")}
    next_obs = {k[9:]: v for k, v in arrays.items() if k.startswith("next_obs/")}
    known = {f"obs/{k}" for k in obs} | {f"next_obs/{k}" for k in next_obs}
    extra = sorted(set(arrays) - known - {"action", "executed_action"})
    if extra:
        raise StreamError(f"transition has unknown array {extra[0]}")
    for name in ("action", "executed_action"):
        a = arrays.get(name)
        if a is None:
            raise StreamError(f"transition lacks the array {name}")
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise StreamError(f"{name} must be 2 finite numbers (v, w), got {a.tolist()}")
    if set(obs) != set(next_obs):
        raise StreamError("transition obs and next_obs have different keys")
    if expected is not None:
        missing = sorted(set(expected) - set(obs))
        unknown = sorted(set(obs) - set(expected))
        if missing or unknown:
            raise StreamError(
                "transition observation keys do not match the learner's: "
                + ", ".join([f"missing {k}" for k in missing] + [f"unknown {k}" for k in unknown])
            )
        for key, (shape, dtype) in expected.items():
            for prefix, o in (("obs", obs), ("next_obs", next_obs)):
                a = o[key]
                if a.shape != tuple(shape) or a.dtype != dtype:
                    raise StreamError(
                        f"array {prefix}/{key} is {a.shape} {a.dtype}, the learner expects "
                        f"{tuple(shape)} {np.dtype(dtype).name}"
                    )
    reward = head.get("reward")
    if (
        isinstance(reward, bool)
        or not isinstance(reward, (int, float))
        or not math.isfinite(reward)
    ):
        raise StreamError(f"transition reward must be a finite number, got {reward!r}")
    terminated = head.get("terminated")
    if not isinstance(terminated, bool):
        raise StreamError(f"transition terminated must be true or false, got {terminated!r}")
    cell = head.get("cell")
    if isinstance(cell, bool) or not isinstance(cell, int) or cell < -1:
        raise StreamError(f"transition cell must be an integer >= -1, got {cell!r}")
    outcome = head.get("outcome")
    if outcome is not None and not isinstance(outcome, str):
        raise StreamError(f"transition outcome must be a string or null, got {outcome!r}")
    info = head.get("info", {})
    if not isinstance(info, dict) or not all(
        isinstance(k, str)
        and isinstance(v, (int, float))
        and not isinstance(v, bool)
        and math.isfinite(v)
        for k, v in info.items()
    ):
        raise StreamError("transition info must map names to finite numbers")
    return seq, Transition(
        obs=obs,
        action=arrays["action"],
        reward=float(reward),
        next_obs=next_obs,
        terminated=terminated,
        executed_action=arrays["executed_action"],
        cell=cell,
        outcome=outcome,
        info={k: float(v) for k, v in info.items()},
    )


def encode_control(kind: str, sent: int) -> list[bytes]:
    """A ``sync`` or ``bye`` message (see the module docstring)."""
    if kind not in ("sync", "bye"):
        raise ValueError(f"control messages are sync or bye, not {kind!r}")
    return [_dumps({"protocol": PROTOCOL, "type": kind, "sent": int(sent)})]


def decode_robot_message(
    frames: list[bytes],
    expected: Mapping[str, tuple[tuple[int, ...], np.dtype]] | None = None,
) -> tuple[str, int, Transition | None]:
    """Read any robot-to-learner message.

    Returns:
        ``(type, number, transition)``: for a transition its ``seq`` and the transition; for
        ``sync``/``bye`` the robot's ``sent`` count and ``None``.

    Raises:
        StreamError: the reason the message is unusable.
    """
    head = _header(frames, ("transition", "sync", "bye"))
    if head["type"] == "transition":
        seq, tr = decode_transition(frames, expected)
        return "transition", seq, tr
    if len(frames) != 1:
        raise StreamError(f"a {head['type']} message has one frame, got {len(frames)}")
    return str(head["type"]), _int(head, "sent"), None


def encode_weights(w: PolicyWeights) -> list[bytes]:
    """Weights as a multipart message: JSON header and a ``torch.save`` blob."""
    buf = io.BytesIO()
    ood = None if w.ood is None else to_storable(dict(w.ood))
    torch.save({"actor": {k: v.detach().cpu() for k, v in w.actor.items()}, "ood": ood}, buf)
    blob = buf.getvalue()
    head = {
        "protocol": PROTOCOL,
        "type": "weights",
        "version": int(w.version),
        "model": w.model,
        "transitions": int(w.transitions),
        "updates": int(w.updates),
        "pause_every": int(w.pause_every),
        "config": w.config,
        "nbytes": len(blob),
    }
    return [_dumps(head), blob]


def decode_weights(frames: list[bytes]) -> PolicyWeights:
    """Read a weights message; the blob is loaded with ``torch.load(weights_only=True)``.

    Raises:
        StreamError: the reason the message is unusable (a blob that would need code to
            load is refused by torch and reported here).
    """
    head = _header(frames, ("weights",))
    if len(frames) != 2:
        raise StreamError(f"a weights message has two frames, got {len(frames)}")
    blob = bytes(frames[1])
    if head.get("nbytes") != len(blob):
        raise StreamError(f"weights blob has {len(blob)} bytes, header says {head.get('nbytes')}")
    model, config = head.get("model"), head.get("config")
    if not isinstance(model, str):
        raise StreamError(f"weights field model must be a string, got {model!r}")
    if not isinstance(config, dict):
        raise StreamError("weights field config must be a JSON object")
    try:
        data = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for bad or unsafe blobs
        raise StreamError(
            f"weights blob is not a safe torch payload ({type(exc).__name__})"
        ) from None
    if not isinstance(data, dict) or not isinstance(data.get("actor"), dict):
        raise StreamError("weights blob must hold a dict with an actor state dict")
    actor = data["actor"]
    if not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in actor.items()):
        raise StreamError("weights actor must map parameter names to tensors")
    ood = data.get("ood")
    if ood is not None and not isinstance(ood, dict):
        raise StreamError("weights ood must be a dict or null")
    return PolicyWeights(
        version=_int(head, "version"),
        model=model,
        actor=actor,
        ood=None if ood is None else from_storable(ood),
        transitions=_int(head, "transitions"),
        updates=_int(head, "updates"),
        pause_every=_int(head, "pause_every"),
        config=config,
    )


# ------------------------------------------------------------------------ robot side


class TransitionSender:
    """Robot side of the transition channel (``PUSH``, connects to the learner's ``PULL``).

    Args:
        endpoint: the learner's transition endpoint (first of :func:`endpoints`).
        config: transport settings.
        context: ZeroMQ context (default: the process's shared one).
    """

    def __init__(
        self,
        endpoint: str,
        config: StreamConfig | None = None,
        context: zmq.Context[Any] | None = None,
    ):
        self.endpoint = endpoint
        self.config = config or StreamConfig()
        ctx = context or zmq.Context.instance()
        self._sock = ctx.socket(zmq.PUSH)
        self._sock.setsockopt(zmq.SNDHWM, self.config.queue_limit)
        self._sock.setsockopt(zmq.SNDTIMEO, int(1000 * self.config.send_timeout_s))
        self._sock.setsockopt(zmq.LINGER, int(1000 * self.config.linger_s))
        self._sock.connect(endpoint)
        self.sent = 0
        """Transitions sent so far (the next one's ``seq``)."""
        self.bytes_sent = 0
        """Bytes of transition messages sent so far."""

    def _send(self, frames: list[bytes], what: str) -> None:
        try:
            self._sock.send_multipart(frames, copy=False)
        except zmq.Again:
            raise RuntimeError(
                f"could not queue {what} for the learner at {self.endpoint} within "
                f"{self.config.send_timeout_s:g} s (queue full: is the learner running?)"
            ) from None

    def send(self, tr: Transition) -> None:
        """Queue one transition (returns at once unless the queue is full).

        Raises:
            StreamError: a transition that cannot be encoded.
            RuntimeError: the queue stayed full for ``send_timeout_s``.
        """
        frames = encode_transition(tr, self.sent)
        self._send(frames, "a transition")
        self.sent += 1
        self.bytes_sent += sum(len(f) for f in frames)

    def sync(self) -> None:
        """Ask the learner to republish its newest weights."""
        self._send(encode_control("sync", self.sent), "a sync request")

    def bye(self) -> None:
        """Tell the learner this robot is done."""
        self._send(encode_control("bye", self.sent), "the final message")

    def close(self, linger: bool = True) -> None:
        """Close the socket; queued messages get ``linger_s`` to leave (none: ``linger``)."""
        self._sock.close(linger=None if linger else 0)


class WeightSubscriber:
    """Robot side of the weight channel (``SUB``, connects to the learner's ``PUB``).

    Args:
        endpoint: the learner's weight endpoint (second of :func:`endpoints`).
        config: transport settings.
        context: ZeroMQ context (default: the process's shared one).
    """

    def __init__(
        self,
        endpoint: str,
        config: StreamConfig | None = None,
        context: zmq.Context[Any] | None = None,
    ):
        self.endpoint = endpoint
        self.config = config or StreamConfig()
        ctx = context or zmq.Context.instance()
        self._sock = ctx.socket(zmq.SUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.SUBSCRIBE, b"")
        self._sock.connect(endpoint)
        self.rejected = 0
        """Weight messages dropped as malformed."""
        self.last_error: str | None = None
        """Why the last dropped message was rejected."""

    def poll(self, timeout_s: float = 0.0) -> PolicyWeights | None:
        """The newest weights received since the last call (waits up to ``timeout_s``).

        Returns ``None`` when nothing usable arrived. Older pending updates are discarded
        unread; malformed ones are counted in :attr:`rejected` (the robot keeps its current
        weights).
        """
        newest: list[bytes] | None = None
        if self._sock.poll(int(1000 * timeout_s), zmq.POLLIN):
            while True:
                try:
                    newest = self._sock.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
        if newest is None:
            return None
        try:
            return decode_weights(newest)
        except StreamError as exc:
            self.rejected += 1
            self.last_error = str(exc)
            return None

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


class RobotLink:
    """A robot's link to a learner: send transitions, receive weights, pause on schedule.

    Args:
        learner: the learner's endpoint (``tcp://HOST:PORT``; see :func:`endpoints`).
        config: transport settings.
    """

    def __init__(self, learner: str, config: StreamConfig | None = None):
        self.config = config or StreamConfig()
        t_ep, w_ep = endpoints(learner)
        self.learner = learner
        self.sender = TransitionSender(t_ep, self.config)
        self.weights = WeightSubscriber(w_ep, self.config)
        self.pause_every = 0
        """The learner's pause schedule (known after :meth:`connect`)."""
        self.newest: PolicyWeights | None = None
        """The newest weights received."""
        self.pause_s = 0.0
        """Seconds spent waiting for the learner at pauses."""

    def connect(self) -> PolicyWeights:
        """Wait for the learner's current weights (and its config and schedule).

        Raises:
            RuntimeError: no weights within ``weights_timeout_s``.
        """
        w = self.wait(0, "its first weights")
        self.pause_every = w.pause_every
        return w

    def wait(self, transitions: int, what: str) -> PolicyWeights:
        """Block until weights covering ``transitions`` transitions arrive.

        Raises:
            RuntimeError: none within ``weights_timeout_s``.
        """
        c = self.config
        deadline = time.monotonic() + c.weights_timeout_s
        next_sync = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                reason = (
                    f"; last rejected message: {self.weights.last_error}"
                    if self.weights.last_error
                    else ""
                )
                raise RuntimeError(
                    f"no weights from the learner at {self.learner} within "
                    f"{c.weights_timeout_s:g} s (waiting for {what}): is 'drmpc learner' "
                    f"running and reachable at {self.learner}? A busy learner may need a "
                    f"longer --timeout (now {c.weights_timeout_s:g} s){reason}"
                )
            if now >= next_sync:
                self.sender.sync()
                next_sync = now + c.sync_every_s
            w = self.weights.poll(min(c.sync_every_s, max(deadline - now, 0.0)))
            if w is not None:
                self.newest = w
                if w.transitions >= transitions:
                    return w

    def send(self, tr: Transition) -> PolicyWeights | None:
        """Send a transition; at a pause, wait for the learner's weights and return them.

        Returns:
            The weights received at a pause, else ``None`` (use :meth:`poll` between steps).

        Raises:
            RuntimeError: the queue is full, or a pause outlasted ``weights_timeout_s``.
        """
        self.sender.send(tr)
        n = self.sender.sent
        if self.pause_every > 0 and n % self.pause_every == 0:
            t0 = time.monotonic()
            w = self.wait(n, f"the updates of {n} transitions")
            self.pause_s += time.monotonic() - t0
            return w
        return None

    def poll(self) -> PolicyWeights | None:
        """The newest weights received since the last call, else ``None`` (never blocks)."""
        w = self.weights.poll()
        if w is not None:
            self.newest = w
        return w

    def close(self, bye: bool = True) -> None:
        """Tell the learner this robot is done (``bye``) and close both sockets."""
        try:
            if bye:
                self.sender.bye()
        finally:
            self.sender.close(linger=bye)
            self.weights.close()
