"""The actor-learner wire format: transitions, weights and control messages as ZeroMQ frames."""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from drmpc.policy.store import from_storable, to_storable

PROTOCOL = "drmpc-stream/1"
"""Identifies the message layout; bumped when it changes incompatibly."""


ARRAY_DTYPES = ("float32", "float64", "int64", "int32", "bool")
"""The only array dtypes accepted on the wire (never ``object``)."""


MAX_ARRAYS = 64
"""Most array frames a transition may carry (an observation has six keys, so 14 in all)."""


MAX_HEADER_BYTES = 64 * 1024
"""Largest JSON header read (a weights header, which holds the whole experiment config, has
about 6 KB; a transition's about 2 KB). Longer headers are refused unread, and one nested
too deeply for the JSON parser is refused too."""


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


def _header(frames: list[bytes], kinds: tuple[str, ...]) -> dict[str, Any]:
    if not frames:
        raise StreamError("empty message")
    raw = memoryview(frames[0])
    if raw.nbytes > MAX_HEADER_BYTES:
        raise StreamError(f"message header has {raw.nbytes} bytes, more than {MAX_HEADER_BYTES}")
    try:
        head = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StreamError(f"message header is not JSON ({type(exc).__name__})") from None
    except RecursionError:
        raise StreamError("message header is nested too deeply to read") from None
    if not isinstance(head, dict):
        raise StreamError("message header is not a JSON object")
    if head.get("protocol") != PROTOCOL:
        raise StreamError(f"message protocol is {head.get('protocol')!r}, expected {PROTOCOL!r}")
    if head.get("type") not in kinds:
        raise StreamError(f"message type {head.get('type')!r} is not one of {', '.join(kinds)}")
    return head


def _finite_number(v: Any) -> bool:
    """A JSON number that is a finite float (an integer beyond float range is not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _int(head: Mapping[str, Any], name: str, low: int = 0) -> int:
    v = head.get(name)
    if isinstance(v, bool) or not isinstance(v, int) or not low <= v < 2**63:
        raise StreamError(
            f"message field {name} must be an integer in [{low}, 2^63), got {v!r:.40}"
        )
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
    arrays = _decode_arrays(head.get("arrays"), frames)
    obs, next_obs = _observations(arrays, expected)
    reward, terminated, cell, outcome, info = _decode_fields(head)
    return seq, Transition(
        obs=obs,
        action=arrays["action"],
        reward=reward,
        next_obs=next_obs,
        terminated=terminated,
        executed_action=arrays["executed_action"],
        cell=cell,
        outcome=outcome,
        info=info,
    )


def _decode_arrays(meta: Any, frames: list[bytes]) -> dict[str, np.ndarray]:
    """The announced arrays as read-only views of their frames, each checked against its entry."""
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
            raise StreamError(f"array {name} has dtype {dtype!r:.40}, not one of {ARRAY_DTYPES}")
        if not (
            isinstance(shape, list)
            and len(shape) <= 8
            and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)
        ):
            raise StreamError(f"array {name} has an invalid shape {shape!r:.60}")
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
    return arrays


def _observations(
    arrays: dict[str, np.ndarray],
    expected: Mapping[str, tuple[tuple[int, ...], np.dtype]] | None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``(obs, next_obs)`` from the arrays, the actions checked, in ``expected``'s layout."""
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
    if expected is None:
        return obs, next_obs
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
    return obs, next_obs


def _decode_fields(
    head: Mapping[str, Any],
) -> tuple[float, bool, int, str | None, dict[str, float]]:
    """The header's reward, terminated flag, cell, outcome and info, each checked."""
    reward: Any = head.get("reward")
    if not _finite_number(reward):
        raise StreamError(f"transition reward must be a finite number, got {reward!r:.40}")
    terminated = head.get("terminated")
    if not isinstance(terminated, bool):
        raise StreamError(f"transition terminated must be true or false, got {terminated!r:.40}")
    cell = head.get("cell")
    if isinstance(cell, bool) or not isinstance(cell, int) or not -1 <= cell < 2**63:
        raise StreamError(f"transition cell must be an integer >= -1, got {cell!r:.40}")
    outcome = head.get("outcome")
    if outcome is not None and not isinstance(outcome, str):
        raise StreamError(f"transition outcome must be a string or null, got {outcome!r:.40}")
    info = head.get("info", {})
    if not isinstance(info, dict) or not all(
        isinstance(k, str) and _finite_number(v) for k, v in info.items()
    ):
        raise StreamError("transition info must map names to finite numbers")
    return float(reward), terminated, cell, outcome, {k: float(v) for k, v in info.items()}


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
