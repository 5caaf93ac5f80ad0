"""The learner's guard: what it reads from the robot, and what it lets out.

:class:`LearnerInbox` reads one message of the transitions socket at a time, so that no
single message can stop a :class:`~drmpc.rl.remote.LearnerService`: the sender's address is
checked (when a robot address is configured), the frames are decoded with every failure
caught (a header too long or nested too deeply, bad JSON, bad arrays, anything unexpected),
and each refusal is counted and the first of each kind reported on stderr. Transitions are
then checked physically by the learner itself (:func:`drmpc.rl.validate.check_transition`)
before they reach its buffer.

:class:`WeightsGate` holds back any weights with a NaN or an infinity: the robot keeps the
last good version, which is republished instead, and ``final.pt`` is written from it.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
import zmq

from drmpc.rl.validate import TransitionLimits, check_transition, first_nonfinite
from drmpc.runtime.wire import PolicyWeights, Transition, decode_robot_message


def check_streamed(limits: TransitionLimits, tr: Transition) -> None:
    """:func:`~drmpc.rl.validate.check_transition` of a received :class:`Transition`."""
    check_transition(
        limits, tr.obs, tr.action, tr.reward, tr.next_obs, tr.terminated,
        tr.executed_action, tr.cell, tr.outcome, tr.info,
    )  # fmt: skip


def peer_address(frame: Any) -> str:
    """The IP address ZeroMQ reports for the sender of ``frame`` (``""`` when unknown)."""
    try:
        return str(frame.get("Peer-Address") or "")
    except (zmq.ZMQError, AttributeError, TypeError, ValueError):
        return ""


class LearnerInbox:
    """Decodes robot messages, refusing and counting what cannot be used.

    Args:
        expected: per observation key its shape and dtype (the learner's layout).
        robot_address: accept messages only from this IP address (``""``: from anyone).

    Attributes:
        malformed: messages refused because they break the wire format.
        foreign: messages refused because they came from another address.
        invalid: transitions refused by the physical checks (counted by the learner).
        last_rejection: the reason of the last refusal (``None``: none yet).
    """

    def __init__(
        self,
        expected: Mapping[str, tuple[tuple[int, ...], np.dtype]],
        robot_address: str = "",
    ):
        self.expected = expected
        self.robot_address = robot_address
        self.malformed = 0
        self.foreign = 0
        self.invalid = 0
        self.last_rejection: str | None = None
        self._reported: set[str] = set()

    @property
    def rejected(self) -> int:
        """Every message refused, for whatever reason."""
        return self.malformed + self.foreign + self.invalid

    def refuse(self, category: str, reason: str) -> None:
        """Count one refusal; the first of each category is reported on stderr."""
        setattr(self, category, getattr(self, category) + 1)
        self.last_rejection = reason
        if category not in self._reported:
            self._reported.add(category)
            kind = {"malformed": "a message", "foreign": "a message", "invalid": "a transition"}
            print(
                f"drmpc learner: dropped {kind[category]}: {reason} (further ones are counted)",
                file=sys.stderr,
            )

    def read(self, frames: Sequence[Any]) -> tuple[str, Transition | None] | None:
        """``(type, transition or None)`` of one message, or ``None`` when it is refused."""
        if self.robot_address:
            sender = peer_address(frames[0]) if frames else ""
            if sender != self.robot_address:
                self.refuse(
                    "foreign",
                    f"sender {sender or 'unknown'} is not the robot at {self.robot_address}",
                )
                return None
        try:
            kind, _, tr = decode_robot_message(list(frames), self.expected)
        except Exception as exc:  # noqa: BLE001 - no message may stop the learner
            self.refuse("malformed", str(exc)[:200] or type(exc).__name__)
            return None
        return kind, tr


class WeightsGate:
    """Lets out only finite weights and remembers the last good ones.

    Attributes:
        withheld: publications held back because the weights were not finite.
        good: the last weights that went out (``None``: none yet).
    """

    def __init__(self) -> None:
        self.withheld = 0
        self.good: PolicyWeights | None = None

    def admit(self, w: PolicyWeights) -> str | None:
        """``None`` if ``w`` may go out (and is remembered), else the non-finite entry."""
        bad = first_nonfinite({"actor": w.actor, "ood": w.ood or {}})
        if bad is not None:
            if self.withheld == 0:
                keep = "none yet" if self.good is None else f"version {self.good.version}"
                print(
                    f"drmpc learner: weights hold NaN or infinity ({bad}): not published; "
                    f"the robot keeps the last good weights ({keep})",
                    file=sys.stderr,
                )
            self.withheld += 1
            return bad
        actor = {k: v.detach().clone() for k, v in w.actor.items()}
        ood = None if w.ood is None else _copy(w.ood)
        self.good = PolicyWeights(
            version=w.version,
            model=w.model,
            actor=actor,
            ood=ood,
            transitions=w.transitions,
            updates=w.updates,
            pause_every=w.pause_every,
            config=w.config,
        )
        return None

    def final_payload(self, payload: dict[str, Any], current: PolicyWeights) -> dict[str, Any]:
        """The policy checkpoint ``payload`` of ``current``, with the last good weights.

        ``payload`` is returned as it is when ``current`` is finite, so that ``final.pt``
        never holds NaN.

        Raises:
            RuntimeError: no finite weights were ever published.
        """
        good = self.good
        if first_nonfinite({"actor": current.actor, "ood": current.ood or {}}) is None:
            return payload
        if good is None:
            raise RuntimeError("the learner's weights were never finite: no final.pt written")
        out = {**payload, "actor": good.actor, "step": good.transitions}
        if good.ood is not None:
            out["ood"] = good.ood
        return out


def _copy(state: Any) -> Any:
    if isinstance(state, torch.Tensor):
        return state.detach().clone()
    if isinstance(state, np.ndarray):
        return state.copy()
    if isinstance(state, Mapping):
        return {k: _copy(v) for k, v in state.items()}
    if isinstance(state, list):
        return [_copy(v) for v in state]
    return state
