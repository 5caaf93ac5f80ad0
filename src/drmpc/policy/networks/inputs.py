"""Observations as tensors and the encoder's prepared inputs (paper Section IV-A's state)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from drmpc.policy.config import (
    ACTION_DIM,
)

#: Observation keys (docs/interfaces.md) and their dtypes.
OBS_KEYS: tuple[str, ...] = (
    "path",
    "robot_positions",
    "robot_velocities",
    "humans",
    "human_lengths",
    "mpc_actions",
)
_INT_KEYS = frozenset({"human_lengths"})

# A finite stand-in for -inf in attention masks: exp() of it is exactly 0 in float32, and a row
# with every key masked stays finite (uniform weights) instead of turning into NaN.
_MASK_VALUE = -1e9


# --------------------------------------------------------------------------------------------
# Observation handling
# --------------------------------------------------------------------------------------------


def obs_to_tensors(obs: Mapping[str, np.ndarray], device: torch.device | str) -> dict[str, Tensor]:
    """Convert an observation dict (docs/interfaces.md) to float32 / int64 tensors.

    A single state (``path`` of rank 2) gets a leading batch dimension of one.

    Args:
        obs: the observation arrays, one state or a batch.
        device: where the tensors go.

    Returns:
        The same keys as tensors on ``device``.
    """
    single = np.asarray(obs["path"]).ndim == 2
    out: dict[str, Tensor] = {}
    for key in OBS_KEYS:
        dtype = torch.int64 if key in _INT_KEYS else torch.float32
        value = torch.as_tensor(np.asarray(obs[key]), dtype=dtype, device=device)
        out[key] = value.unsqueeze(0) if single else value
    return out


class GRUPlan(NamedTuple):
    """Which recurrence steps the human GRU runs and where each sequence's output is read.

    Attributes:
        steps: number of steps to run, the longest valid history in the batch.
        lengths: ``(N,)`` valid length of each sequence (0 for an empty slot).
        full: every sequence has length ``steps`` (no gather or masked gradient needed).
        end_masks: for each hidden-state index ``s`` in ``1..steps``, a float ``(N,)`` mask of
            the sequences whose output is ``h_s``, or ``None`` when no sequence ends there.
    """

    steps: int
    lengths: Tensor
    full: bool
    end_masks: tuple[Tensor | None, ...]


class EncoderInputs(NamedTuple):
    """A batch of observations, flattened and prepared once for every network that reads it.

    The human tensors are slot-major and batch-last (sequence index ``n = m * B + b``): the HAN
    works feature-major with the batch as the innermost, vectorised dimension, because its
    attention runs over only M humans.

    Attributes:
        humans_t: ``(H, 2, M*B)`` human positions, time-major and feature-major (the GRU's
            layout), zero beyond each valid length.
        plan: the GRU plan for the ``(M*B,)`` valid lengths.
        key_mask: ``(M, B)`` additive attention mask: 0 for a present human, a large negative
            number for an empty slot.
        any_human: ``(B,)`` float, 1 where at least one human is present.
        robot_positions: ``(B, 2 (H-1))`` past robot positions, flattened.
        robot_velocities: ``(B, 2 (H-1))`` past robot velocities, flattened.
        path: ``(B, 4 (L+1+F))`` path nodes, flattened.
        mpc_actions: ``(B, 2 A)`` the first A MPC actions, flattened; a_MPC is ``[:, :2]``.
    """

    humans_t: Tensor
    plan: GRUPlan
    key_mask: Tensor
    any_human: Tensor
    robot_positions: Tensor
    robot_velocities: Tensor
    path: Tensor
    mpc_actions: Tensor

    @property
    def batch_size(self) -> int:
        """Number of states B."""
        return int(self.path.shape[0])

    @property
    def max_humans(self) -> int:
        """Number of human slots M."""
        return int(self.key_mask.shape[0])

    @property
    def mpc_action(self) -> Tensor:
        """``(B, 2)`` the MPC action a_MPC (the plan's first action)."""
        return self.mpc_actions[:, :ACTION_DIM]


def _gru_plan(lengths: Tensor, history: int) -> GRUPlan:
    counts = torch.bincount(lengths, minlength=history + 1).tolist()
    steps = max((s for s, c in enumerate(counts) if c > 0), default=0)
    full = counts[steps] == lengths.numel()
    masks: list[Tensor | None] = [None] * (steps + 1)
    if not full:
        for s in range(1, steps + 1):
            if counts[s] > 0:
                masks[s] = (lengths == s).to(torch.get_default_dtype())
    return GRUPlan(steps=steps, lengths=lengths, full=full, end_masks=tuple(masks))


def _static_gru_plan(lengths: Tensor, history: int) -> GRUPlan:
    """A plan whose Python-side fields never depend on the data: all ``history`` steps run.

    Each sequence is still read at its own length, so the output equals :func:`_gru_plan`'s;
    only the steps past the longest history are extra work. A graph compiled over it
    (:mod:`drmpc.policy.compiled`) is therefore valid for every input of its shapes.
    """
    dtype = torch.get_default_dtype()
    masks = [None, *((lengths == s).to(dtype) for s in range(1, history + 1))]
    return GRUPlan(steps=history, lengths=lengths, full=False, end_masks=tuple(masks))


def _human_inputs(
    humans: Tensor, lengths: Tensor, static_plan: bool = False
) -> tuple[Tensor, GRUPlan, Tensor, Tensor]:
    """``humans (B, M, H, 2)``, ``lengths (B, M)`` -> GRU inputs, plan, key mask, any-human."""
    history = humans.shape[2]
    steps_valid = torch.arange(history, device=humans.device) < lengths.unsqueeze(-1)
    humans = humans * steps_valid.unsqueeze(-1).to(humans.dtype)
    # (B, M, H, 2) -> (H, 2, M, B) -> (H, 2, M*B)
    humans_t = humans.permute(2, 3, 1, 0).reshape(history, 2, -1).contiguous()
    lengths_mb = lengths.t()
    valid = lengths_mb > 0
    key_mask = torch.zeros(valid.shape, dtype=humans.dtype, device=humans.device)
    key_mask.masked_fill_(~valid, _MASK_VALUE)
    make_plan = _static_gru_plan if static_plan else _gru_plan
    plan = make_plan(lengths_mb.reshape(-1), history)
    return humans_t, plan, key_mask, valid.any(dim=0).to(humans.dtype)


def prepare_inputs(obs: Mapping[str, Tensor], static_plan: bool = False) -> EncoderInputs:
    """Flatten and mask a batch of observation tensors once (see :class:`EncoderInputs`).

    Entries of ``humans`` beyond a slot's valid length are zeroed here, so whatever an empty or
    partly filled slot holds can never reach an output.

    Args:
        obs: observation tensors (see :func:`obs_to_tensors`).
        static_plan: run the human GRU for every history step whatever the valid lengths
            (same outputs, data-independent control flow; for compiled graphs).
    """
    batch = obs["path"].shape[0]
    humans_t, plan, key_mask, any_human = _human_inputs(
        obs["humans"], obs["human_lengths"].to(torch.int64), static_plan
    )
    return EncoderInputs(
        humans_t=humans_t,
        plan=plan,
        key_mask=key_mask,
        any_human=any_human,
        robot_positions=obs["robot_positions"].reshape(batch, -1),
        robot_velocities=obs["robot_velocities"].reshape(batch, -1),
        path=obs["path"].reshape(batch, -1),
        mpc_actions=obs["mpc_actions"].reshape(batch, -1),
    )


def as_inputs(obs: Mapping[str, Tensor] | EncoderInputs) -> EncoderInputs:
    """Accept either raw observation tensors or already prepared inputs."""
    return obs if isinstance(obs, EncoderInputs) else prepare_inputs(obs)


def cat_inputs(first: EncoderInputs, second: EncoderInputs) -> EncoderInputs:
    """Stack two prepared batches along the batch dimension (e.g. s and s' in one pass)."""
    m = first.max_humans
    history = first.humans_t.shape[0]

    def cat_mb(a: Tensor, b: Tensor) -> Tensor:
        # slot-major layouts (..., M*B): concatenate along B inside each slot
        lead = a.shape[:-1]
        return torch.cat([a.view(*lead, m, -1), b.view(*lead, m, -1)], dim=-1).reshape(*lead, -1)

    lengths = cat_mb(first.plan.lengths, second.plan.lengths)
    return EncoderInputs(
        humans_t=cat_mb(first.humans_t, second.humans_t),
        plan=_gru_plan(lengths, history),
        key_mask=torch.cat([first.key_mask, second.key_mask], dim=1),
        any_human=torch.cat([first.any_human, second.any_human]),
        robot_positions=torch.cat([first.robot_positions, second.robot_positions]),
        robot_velocities=torch.cat([first.robot_velocities, second.robot_velocities]),
        path=torch.cat([first.path, second.path]),
        mpc_actions=torch.cat([first.mpc_actions, second.mpc_actions]),
    )
