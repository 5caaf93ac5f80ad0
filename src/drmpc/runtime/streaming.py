"""Actor-learner streaming over ZeroMQ: sockets and the robot-side client.

The messages are those of :mod:`drmpc.runtime.wire`.

The paper trains on the robot (Section VII): "real-time training occurs on another
computer. Inference model weights are periodically updated", and "after every 500
experience tuples, we paused data collection to allow the model to update, performing twice
as many training updates as environment samples". Here the robot (or the simulator standing
in for it) streams transitions to a learner service (:mod:`drmpc.rl.remote`) and receives
the learner's newest weights.

Sockets (two per link, derived from one endpoint by :func:`endpoints`)
    transitions: robot ``PUSH`` -> learner ``PULL`` (transitions and small control messages,
    in order); weights: learner ``PUB`` -> robot ``SUB``. With keys
    (``StreamConfig.curve_*``, :mod:`drmpc.runtime.link_keys`), both are ZeroMQ CURVE
    connections: encrypted, and open only to the robot key the learner allows.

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

import math
import time
from dataclasses import dataclass
from typing import Any

import zmq

from drmpc.runtime.link_keys import CurveKeys, curve_keys, make_client
from drmpc.runtime.wire import (
    PolicyWeights,
    StreamError,
    Transition,
    decode_weights,
    encode_control,
    encode_transition,
)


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
        curve_secret_key: path of the robot's secret certificate (``robot.key_secret``,
            :func:`drmpc.runtime.link_keys.generate_keys`); with ``curve_learner_key``, both
            channels are encrypted and authenticated with ZeroMQ CURVE (``""``, the default:
            unencrypted). Ours.
        curve_learner_key: path of the learner's public certificate (``learner.key``): the
            only learner this robot talks to. Set with ``curve_secret_key`` or not at all.
    """

    weights_timeout_s: float = 60.0
    sync_every_s: float = 0.5
    send_timeout_s: float = 10.0
    queue_limit: int = 10_000
    linger_s: float = 5.0
    curve_secret_key: str = ""
    curve_learner_key: str = ""

    def __post_init__(self) -> None:
        for name in ("weights_timeout_s", "sync_every_s", "send_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"StreamConfig.{name} must be a positive number, got {v!r}")
        if self.queue_limit < 1:
            raise ValueError(f"StreamConfig.queue_limit must be >= 1, got {self.queue_limit}")
        if not (math.isfinite(self.linger_s) and self.linger_s >= 0):
            raise ValueError(f"StreamConfig.linger_s must be >= 0, got {self.linger_s!r}")
        self.curve()

    def curve(self) -> CurveKeys | None:
        """The robot's CURVE keys; ``None``: the link is unencrypted.

        Raises:
            ValueError: only one of the two paths set, or a key file unusable (named).
        """
        return curve_keys(
            self.curve_secret_key,
            self.curve_learner_key,
            ("StreamConfig.curve_secret_key", "StreamConfig.curve_learner_key"),
        )


# A CURVE handshake that fails looks like a learner that is not there: say what to check.
_KEYS_HINT = (
    ". With CURVE keys: does the learner hold this robot's public key, and this robot the "
    "learner's?"
)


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
        keys = self.config.curve()
        self._sock = ctx.socket(zmq.PUSH)
        if keys is not None:
            make_client(self._sock, keys)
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
                f"{_KEYS_HINT if self.config.curve_secret_key else ''}"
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
        keys = self.config.curve()
        self._sock = ctx.socket(zmq.SUB)
        if keys is not None:
            make_client(self._sock, keys)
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
                    f"longer --timeout (now {c.weights_timeout_s:g} s)"
                    f"{_KEYS_HINT if c.curve_secret_key else ''}{reason}"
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
