"""Torch networks of DR-MPC and its baselines (paper Section IV and the appendix).

Every learnable block is an *ensemble* of ``E`` independent copies whose parameters carry a
leading ``E`` dimension, so the two critics (and the two target critics) run as one batched
computation instead of two: the actor is simply an ensemble of one.  Tensors inside an ensemble
module are laid out ``(E, batch, ..., features)``; inputs shared by all members (the
observation) have no ``E`` dimension and are broadcast at the first layer.

The per-human GRU is the dominant cost (B x M sequences of length H per encoder pass).  It is a
hand-written recurrence with a hand-written backward (:class:`_EnsembleGRUFunction`) that keeps
every elementwise operation on contiguous blocks, folds the biases and the input projection of
the reset/update gates into the recurrent matrix product, and accumulates the weight gradients
step by step instead of materialising per-step gradients.  The attention over the M = 6 humans
runs feature-major with the batch innermost (:class:`_SlotAttention`, also hand-differentiated)
because batched products of 6 x 8 matrices are slow on a CPU.  ``tests/policy/test_networks.py``
checks the GRU against ``torch.nn.GRU``, both with ``torch.autograd.gradcheck``, and the whole
human avoidance network against a textbook one-human-at-a-time implementation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn
from torch.profiler import record_function

from drmpc.policy.config import (
    ACTION_DIM,
    DRMPCConfig,
    NaiveDRLConfig,
    NetworkConfig,
    ResidualDRLConfig,
)
from drmpc.sim.config import ObservationConfig, RobotConfig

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
_LOG2 = math.log(2.0)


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


# --------------------------------------------------------------------------------------------
# Ensemble building blocks
# --------------------------------------------------------------------------------------------


class EnsembleLinear(nn.Module):
    """``E`` independent affine maps ``x @ W_e + b_e`` evaluated in one batched product.

    Args:
        ensemble: number of members E.
        in_features: input width.
        out_features: output width.
        bias: whether the maps have a bias.
    """

    def __init__(self, ensemble: int, in_features: int, out_features: int, bias: bool = True):
        super().__init__()
        self.ensemble = ensemble
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(torch.empty(ensemble, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(ensemble, 1, out_features)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Each member drawn like ``nn.Linear``: U(-1/sqrt(in), 1/sqrt(in))."""
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        """Apply the maps to per-member inputs ``(E, ..., in)``; returns ``(E, ..., out)``.

        Inputs shared by all members are passed through :func:`broadcast` (a stride-0 view).
        """
        lead = x.shape[1:-1]
        # One batched product for every ensemble size (also E = 1: indexing the member out of
        # the weight would add a select node per call and per backward).
        flat = x.reshape(self.ensemble, -1, self.in_features)
        if self.bias is None:
            out = torch.bmm(flat, self.weight)
        else:
            out = torch.baddbmm(self.bias, flat, self.weight)
        return out.view(self.ensemble, *lead, self.out_features)

    def feature_major(self, x: Tensor) -> Tensor:
        """Apply the maps to feature-major inputs ``(E, in, N)``; returns ``(E, out, N)``."""
        w_t = self.weight.transpose(1, 2)
        if self.bias is None:
            return torch.bmm(w_t, x)
        return torch.baddbmm(self.bias.transpose(1, 2), w_t, x)


def broadcast(x: Tensor, ensemble: int) -> Tensor:
    """View an input shared by all members as ``(E, ...)`` without copying."""
    return x.unsqueeze(0).expand(ensemble, *x.shape)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the last dimension with a separate affine map per member."""

    def __init__(self, ensemble: int, features: int, eps: float = 1e-5):
        super().__init__()
        self.ensemble = ensemble
        self.features = features
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(ensemble, 1, features))
        self.bias = nn.Parameter(torch.zeros(ensemble, 1, features))

    def forward(self, x: Tensor) -> Tensor:
        """Normalise ``x`` of shape ``(E, ..., features)``."""
        if self.ensemble == 1:
            d = self.features
            return F.layer_norm(x, (d,), self.weight.view(d), self.bias.view(d), self.eps)
        shape = x.shape
        flat = F.layer_norm(x, (self.features,), None, None, self.eps).reshape(
            self.ensemble, -1, self.features
        )
        return torch.addcmul(self.bias, flat, self.weight).view(shape)


class EnsembleMLP(nn.Module):
    """Linear -> [LayerNorm] -> ReLU blocks, then an output linear layer.

    Args:
        ensemble: number of members E.
        in_features: input width.
        hidden: hidden widths.
        out_features: output width.
        layer_norm: LayerNorm after each hidden linear layer.
        output_activation: also apply [LayerNorm] -> ReLU after the output layer (embeddings);
            off for heads that emit parameters or values.
    """

    def __init__(
        self,
        ensemble: int,
        in_features: int,
        hidden: tuple[int, ...],
        out_features: int,
        layer_norm: bool = True,
        output_activation: bool = False,
    ):
        super().__init__()
        widths = (in_features, *hidden, out_features)
        self.linears = nn.ModuleList(
            EnsembleLinear(ensemble, a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)
        )
        n_act = len(hidden) + (1 if output_activation else 0)
        self.norms = nn.ModuleList(
            EnsembleLayerNorm(ensemble, widths[i + 1]) if layer_norm else nn.Identity()
            for i in range(n_act)
        )

    @property
    def output(self) -> EnsembleLinear:
        """The output linear layer."""
        layer = self.linears[-1]
        assert isinstance(layer, EnsembleLinear)
        return layer

    def forward(self, x: Tensor) -> Tensor:
        """Apply the MLP to per-member inputs ``(E, ..., in)``."""
        for i, linear in enumerate(self.linears):
            x = linear(x)
            if i < len(self.norms):
                x = torch.relu(self.norms[i](x))
        return x


def _ensemble_mlp_from(first: Tensor, mlp: EnsembleMLP) -> Tensor:
    """Run ``mlp`` after its first linear layer, whose pre-activation output is ``first``."""
    x = first
    for i, linear in enumerate(mlp.linears):
        if i > 0:
            x = linear(x)
        if i < len(mlp.norms):
            x = torch.relu(mlp.norms[i](x))
    return x


# --------------------------------------------------------------------------------------------
# The human GRU
# --------------------------------------------------------------------------------------------


def _gru_buffers(x_t: Tensor, ensemble: int, hidden: int, steps: int) -> Tensor:
    """``(steps + 1, E, H + 1 + I, N)``: rows ``[h; 1; x_t]`` of every step, h_0 = 0."""
    n_in, n = x_t.shape[1], x_t.shape[2]
    buf = x_t.new_empty(steps + 1, ensemble, hidden + 1 + n_in, n)
    buf[:, :, :hidden].zero_()
    buf[:, :, hidden].fill_(1.0)
    buf[:steps, :, hidden + 1 :] = x_t[:steps].unsqueeze(1)
    buf[steps, :, hidden + 1 :].zero_()
    return buf


def _gru_step(
    w_fwd: Tensor, w_n: Tensor, hx: Tensor, g: Tensor, n_out: Tensor, h_out: Tensor, first: bool
) -> None:
    """One GRU step in place.

    ``hx`` is ``(E, H+1+I, N)`` = ``[h; 1; x]``; ``g`` receives ``[r; z; W_hn h + b_hn]``,
    ``n_out`` the candidate state and ``h_out`` the new hidden state (PyTorch's GRU equations:
    r, z = sigmoid(W_i x + b_i + W_h h + b_h), n = tanh(W_in x + b_in + r * (W_hn h + b_hn)),
    h' = (1 - z) n + z h).
    """
    hidden = h_out.shape[1]
    if first:
        # h_0 = 0: only the bias and input columns contribute.
        torch.bmm(w_fwd[:, :, hidden:], hx[:, hidden:], out=g)
    else:
        torch.bmm(w_fwd, hx, out=g)
    gin = torch.bmm(w_n, hx[:, hidden:])
    g[:, : 2 * hidden].sigmoid_()
    torch.addcmul(gin, g[:, :hidden], g[:, 2 * hidden :], out=n_out).tanh_()
    torch.lerp(n_out, hx[:, :hidden], g[:, hidden : 2 * hidden], out=h_out)


def _gru_gather(h_buf: Tensor, plan: GRUPlan, hidden: int) -> Tensor:
    """``(E, H, N)`` hidden state after each sequence's last valid step (``h_len``)."""
    if plan.full:
        return h_buf[plan.steps, :, :hidden]
    n = plan.lengths.shape[0]
    picked = h_buf[plan.lengths, :, :hidden, torch.arange(n, device=h_buf.device)]  # (N, E, H)
    return picked.permute(1, 2, 0)


def _gru_forward_nograd(w_fwd: Tensor, w_n: Tensor, x_t: Tensor, plan: GRUPlan) -> Tensor:
    ensemble, hidden = w_n.shape[0], w_n.shape[1]
    n = x_t.shape[2]
    if plan.steps == 0:
        return x_t.new_zeros(ensemble, hidden, n)
    if plan.full:
        # Only the final state is read: ping-pong two buffers instead of keeping every step.
        bufs = [_gru_buffers(x_t[:1], ensemble, hidden, 1)[0] for _ in range(2)]
        g = x_t.new_empty(ensemble, 3 * hidden, n)
        n_tmp = x_t.new_empty(ensemble, hidden, n)
        for t in range(plan.steps):
            hx, nxt = bufs[t % 2], bufs[(t + 1) % 2]
            hx[:, hidden + 1 :] = x_t[t]
            _gru_step(w_fwd, w_n, hx, g, n_tmp, nxt[:, :hidden], first=t == 0)
        return bufs[plan.steps % 2][:, :hidden]
    h_buf = _gru_buffers(x_t, ensemble, hidden, plan.steps)
    g = x_t.new_empty(ensemble, 3 * hidden, n)
    n_tmp = x_t.new_empty(ensemble, hidden, n)
    for t in range(plan.steps):
        _gru_step(w_fwd, w_n, h_buf[t], g, n_tmp, h_buf[t + 1, :, :hidden], first=t == 0)
    return _gru_gather(h_buf, plan, hidden)


class _EnsembleGRUFunction(torch.autograd.Function):
    """GRU recurrence over ``plan.steps`` steps with a hand-written backward.

    Inputs: ``w_fwd (E, 3H, H+1+I)`` = ``[W_hh | b_hh + (b_ir, b_iz, 0) | (W_ir, W_iz, 0)]``
    (the recurrent product also applies the reset/update gates' input projection), ``w_n
    (E, H, 1+I)`` = ``[b_in | W_in]``, ``x_t (T, I, N)``; output ``(E, H, N)``.
    """

    @staticmethod
    def forward(ctx: Any, w_fwd: Tensor, w_n: Tensor, x_t: Tensor, plan: GRUPlan) -> Tensor:
        ensemble, hidden = w_n.shape[0], w_n.shape[1]
        n = x_t.shape[2]
        steps = plan.steps
        h_buf = _gru_buffers(x_t, ensemble, hidden, steps)
        g_buf = x_t.new_empty(steps, ensemble, 3 * hidden, n)
        n_buf = x_t.new_empty(steps, ensemble, hidden, n)
        for t in range(steps):
            _gru_step(w_fwd, w_n, h_buf[t], g_buf[t], n_buf[t], h_buf[t + 1, :, :hidden], t == 0)
        ctx.save_for_backward(w_fwd, h_buf, g_buf, n_buf)
        ctx.plan = plan
        return _gru_gather(h_buf, plan, hidden).clone()

    @staticmethod
    def backward(ctx: Any, d_out: Tensor) -> tuple[Tensor, Tensor, None, None]:
        w_fwd, h_buf, g_buf, n_buf = ctx.saved_tensors
        plan: GRUPlan = ctx.plan
        ensemble, hidden3, _ = w_fwd.shape
        hidden = hidden3 // 3
        n = h_buf.shape[-1]
        steps = plan.steps
        d_out = d_out.contiguous()
        dw_fwd = torch.zeros_like(w_fwd)
        dw_n = w_fwd.new_zeros(ensemble, hidden, h_buf.shape[2] - hidden)
        dgh = w_fwd.new_empty(ensemble, hidden3, n)
        w_h_t = w_fwd[:, :, :hidden].transpose(1, 2)
        last = plan.end_masks[steps]
        dh = d_out.clone() if last is None else d_out * last
        for t in range(steps - 1, -1, -1):
            g = g_buf[t]
            r, z, ghn = g[:, :hidden], g[:, hidden : 2 * hidden], g[:, 2 * hidden :]
            cand = n_buf[t]
            hx = h_buf[t]
            dhz = dh * z
            dn = dh - dhz
            dgin = torch.addcmul(dn, dn, cand * cand, value=-1.0)
            torch.mul(dgin, r, out=dgh[:, 2 * hidden :])
            torch.mul(dgin, ghn, out=dgh[:, :hidden])
            torch.mul(dh, hx[:, :hidden] - cand, out=dgh[:, hidden : 2 * hidden])
            # sigmoid': d_pre = d_post * s * (1 - s), for r and z at once.
            drz = dgh[:, : 2 * hidden]
            drz.mul_(g[:, : 2 * hidden])
            drz.addcmul_(drz, g[:, : 2 * hidden], value=-1.0)
            dw_fwd.baddbmm_(dgh, hx.transpose(1, 2))
            dw_n.baddbmm_(dgin, hx[:, hidden:].transpose(1, 2))
            if t > 0:
                dh = torch.baddbmm(dhz, w_h_t, dgh)
                mask = plan.end_masks[t]
                if mask is not None:
                    dh.addcmul_(d_out, mask)
        return dw_fwd, dw_n, None, None


class EnsembleGRU(nn.Module):
    """``E`` independent single-layer GRUs (PyTorch's equations and parameter layout).

    Args:
        ensemble: number of members E.
        input_size: input width I.
        hidden_size: hidden width H.
    """

    def __init__(self, ensemble: int, input_size: int, hidden_size: int):
        super().__init__()
        self.ensemble = ensemble
        self.input_size = input_size
        self.hidden_size = hidden_size
        h3 = 3 * hidden_size
        self.weight_ih = nn.Parameter(torch.empty(ensemble, h3, input_size))
        self.weight_hh = nn.Parameter(torch.empty(ensemble, h3, hidden_size))
        self.bias_ih = nn.Parameter(torch.empty(ensemble, h3))
        self.bias_hh = nn.Parameter(torch.empty(ensemble, h3))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """U(-1/sqrt(H), 1/sqrt(H)) for every parameter, as ``nn.GRU``."""
        bound = 1.0 / math.sqrt(self.hidden_size)
        for p in (self.weight_ih, self.weight_hh, self.bias_ih, self.bias_hh):
            nn.init.uniform_(p, -bound, bound)

    def _packed_weights(self) -> tuple[Tensor, Tensor]:
        h = self.hidden_size
        rz_bias = self.bias_hh[:, : 2 * h] + self.bias_ih[:, : 2 * h]
        bias = torch.cat([rz_bias, self.bias_hh[:, 2 * h :]], dim=1).unsqueeze(-1)
        no_input = self.weight_ih.new_zeros(self.ensemble, h, self.input_size)
        w_in = torch.cat([self.weight_ih[:, : 2 * h], no_input], dim=1)
        w_fwd = torch.cat([self.weight_hh, bias, w_in], dim=2)
        w_n = torch.cat([self.bias_ih[:, 2 * h :].unsqueeze(-1), self.weight_ih[:, 2 * h :]], dim=2)
        return w_fwd, w_n

    def forward(self, x_t: Tensor, plan: GRUPlan) -> Tensor:
        """Run every sequence and read its hidden state after its last valid step.

        Args:
            x_t: ``(T, I, N)`` inputs, time-major and feature-major.
            plan: steps to run and the valid length of each sequence.

        Returns:
            ``(E, H, N)`` (feature-major); zeros for sequences of length 0.
        """
        w_fwd, w_n = self._packed_weights()
        if plan.steps > 0 and torch.is_grad_enabled() and w_fwd.requires_grad:
            out = _EnsembleGRUFunction.apply(w_fwd, w_n, x_t, plan)
        else:
            out = _gru_forward_nograd(w_fwd, w_n, x_t, plan)
        assert isinstance(out, Tensor)
        return out


# --------------------------------------------------------------------------------------------
# Attention over a handful of slots
# --------------------------------------------------------------------------------------------


class _SlotAttention(torch.autograd.Function):
    """softmax(q k^T * scale + mask) v over M slots, batch innermost, hand-written backward.

    ``q, k, v``: ``(G, D, M, B)`` (G = ensemble x heads, feature-major like the projections
    that produce them, so no transposes are needed); ``mask``: ``(M, B)`` additive, over the
    keys.  With M = 6 humans the products are tiny matrices per (g, b): batched matrix products
    of 6 x 8 matrices are slow on a CPU and broadcast products materialise ``(G, M, M, D, B)``
    tensors, so both directions loop over the short D or M axis with fused multiply-adds on
    ``(G, *, M, B)`` blocks that stay in cache.
    """

    @staticmethod
    def forward(ctx: Any, q: Tensor, k: Tensor, v: Tensor, mask: Tensor, scale: float) -> Tensor:
        g, d, m, b = q.shape
        scores = q.new_zeros(g, m, m, b)  # [g, query i, key j, b]
        for c in range(d):
            scores.addcmul_(q[:, c].unsqueeze(2), k[:, c].unsqueeze(1))
        scores.mul_(scale).add_(mask.view(1, 1, m, b))
        attn = torch.softmax(scores, dim=2)
        out = q.new_zeros(g, d, m, b)
        for j in range(m):
            out.addcmul_(attn[:, :, j].unsqueeze(1), v[:, :, j].unsqueeze(2))
        ctx.save_for_backward(q, k, v, attn)
        ctx.scale = scale
        return out

    @staticmethod
    def backward(ctx: Any, d_out: Tensor) -> tuple[Tensor, Tensor, Tensor, None, None]:
        q, k, v, attn = ctx.saved_tensors
        g, d, m, b = q.shape
        d_out = d_out.contiguous()
        d_attn = q.new_zeros(g, m, m, b)
        for c in range(d):
            d_attn.addcmul_(d_out[:, c].unsqueeze(2), v[:, c].unsqueeze(1))
        dv = q.new_zeros(g, d, m, b)
        for i in range(m):
            dv.addcmul_(attn[:, i].unsqueeze(1), d_out[:, :, i].unsqueeze(2))
        # softmax': dS = A * (dA - sum_j A dA), then the scale of the scores
        d_scores = attn * (d_attn - (attn * d_attn).sum(2, keepdim=True))
        d_scores.mul_(ctx.scale)
        dq = q.new_zeros(g, d, m, b)
        dk = q.new_zeros(g, d, m, b)
        for j in range(m):
            dq.addcmul_(d_scores[:, :, j].unsqueeze(1), k[:, :, j].unsqueeze(2))
            dk.addcmul_(d_scores[:, j].unsqueeze(1), q[:, :, j].unsqueeze(2))
        return dq, dk, dv, None, None


def slot_attention(q: Tensor, k: Tensor, v: Tensor, mask: Tensor, scale: float) -> Tensor:
    """Masked softmax attention over slots, ``(G, D, M, B)`` inputs (:class:`_SlotAttention`)."""
    out = _SlotAttention.apply(q, k, v, mask, scale)
    assert isinstance(out, Tensor)
    return out


# --------------------------------------------------------------------------------------------
# Human avoidance network, path encoder, encoder
# --------------------------------------------------------------------------------------------


class HumanAvoidanceNetwork(nn.Module):
    """HAN (paper appendix): GRU per human, human-human MHA, robot-human attention, crowd MLP.

    1. Each human's valid history (left aligned, length ``len``) runs through a GRU; its state
       after the last valid step is the trajectory embedding e_traj (paper: "handles human
       trajectories of varying lengths").
    2. Human-human multi-head self-attention over the present humans (empty slots are masked
       as keys) gives E_HH.
    3. The robot's past positions pass through an MLP (e_robot).  Robot-human attention scores
       each human by the scaled dot product of a robot projection with a human projection and
       averages human projections with the softmax of the scores over the present humans.  The
       paper names the robot projection "keys" and the human ones "queries" and "values"; with
       a single robot vector the softmax over humans is the same computation as the reference
       code's robot-query attention, which is what is implemented.  Heads are concatenated and
       projected to ``rh_dim`` (e_RH).  With no human present e_RH is zero.
    4. e_RH concatenated with the robot's past velocities goes through the crowd MLP to e_HA.

    Args:
        ensemble: number of independent copies E.
        obs: observation layout (input sizes).
        net: layer sizes.
    """

    def __init__(self, ensemble: int, obs: ObservationConfig, net: NetworkConfig):
        super().__init__()
        dims = net.input_dims(obs)
        self.ensemble = ensemble
        self.max_humans = dims.max_humans
        self.hh_heads = net.hh_heads
        self.rh_heads = net.rh_heads
        self.rh_dim = net.rh_dim
        d = net.gru_hidden
        self.robot_mlp = EnsembleMLP(
            ensemble,
            dims.robot_positions,
            net.robot_hidden,
            net.robot_embedding,
            net.layer_norm,
            output_activation=True,
        )
        self.gru = EnsembleGRU(ensemble, 2, d)
        self.hh_qkv = EnsembleLinear(ensemble, d, 3 * d)
        self.hh_out = EnsembleLinear(ensemble, d, d)
        self.rh_query = EnsembleLinear(ensemble, net.robot_embedding, net.rh_heads * net.rh_dim)
        self.rh_key_value = EnsembleLinear(ensemble, d, 2 * net.rh_heads * net.rh_dim)
        self.rh_out = EnsembleLinear(ensemble, net.rh_heads * net.rh_dim, net.rh_dim)
        self.crowd_mlp = EnsembleMLP(
            ensemble,
            net.rh_dim + dims.robot_velocities,
            net.crowd_hidden,
            net.crowd_embedding,
            net.layer_norm,
            output_activation=True,
        )

    def forward(self, inp: EncoderInputs) -> Tensor:
        """Crowd embedding e_HA ``(E, B, crowd_embedding)``.

        Internally feature-major with the batch innermost: attention over M = 6 humans is a
        few broadcast products and reductions over small axes, vectorised along the batch.
        """
        e, b, m = self.ensemble, inp.batch_size, inp.max_humans
        heads, rd = self.rh_heads, self.rh_dim
        with record_function("han/gru"):
            traj = self.gru(inp.humans_t, inp.plan)  # (E, d, M*B)
        d = traj.shape[1]
        dh = d // self.hh_heads
        mask = inp.key_mask  # (M, B), over the keys

        # Human-human self-attention over the present humans (empty slots masked as keys).
        # Separate products for q, k and v keep each output contiguous in the (E*heads, dh,
        # M, B) layout of slot_attention: no transposes, and no concatenation in backward.
        w, bias = self.hh_qkv.weight.transpose(1, 2), self.hh_qkv.bias
        assert bias is not None
        bias_t = bias.transpose(1, 2)
        q, k, v = (
            torch.baddbmm(bias_t[:, i * d : (i + 1) * d], w[:, i * d : (i + 1) * d], traj).view(
                e * self.hh_heads, dh, m, b
            )
            for i in range(3)
        )
        hh = slot_attention(q, k, v, mask, dh**-0.5).view(e, d, m * b)

        # Robot-human attention: one robot vector scores the present humans.  The key and
        # value maps (with the HH output map W_o folded in) are linear, so they are moved
        # off the M*B human columns: q . (W_k x_j + b_k) = (W_k^T q) . x_j + const (the
        # constant cancels in the softmax over j), and sum_j a_j (W_v x_j + b_v) =
        # W_v (sum_j a_j x_j) + b_v because the weights sum to one.
        robot = self.robot_mlp(broadcast(inp.robot_positions, e))  # (E, B, robot_embedding)
        q_r = self.rh_query(robot).view(e, b, heads, rd).permute(0, 2, 3, 1)  # (E, h, rd, B)
        w_o, w_kv = self.hh_out.weight, self.rh_key_value.weight
        b_o, b_kv = self.hh_out.bias, self.rh_key_value.bias
        assert b_o is not None and b_kv is not None
        w_k, w_v = (torch.bmm(w_o, w).view(e, d, heads, rd) for w in w_kv.chunk(2, dim=2))
        b_v = torch.baddbmm(b_kv[..., heads * rd :], b_o, w_kv[..., heads * rd :])
        u = torch.matmul(w_k.permute(0, 2, 1, 3), q_r) * rd**-0.5  # (E, h, d, B)
        x = hh.view(e, 1, d, m, b)
        scores_r = (u.unsqueeze(3) * x).sum(2) + mask  # (E, h, M, B)
        attn_r = torch.softmax(scores_r, dim=2)
        pooled = (attn_r.unsqueeze(2) * x).sum(3)  # (E, h, d, B)
        rh = torch.matmul(w_v.permute(0, 2, 3, 1), pooled)  # (E, h, rd, B)
        rh = rh.reshape(e, heads * rd, b) + b_v.transpose(1, 2)
        e_rh = self.rh_out.feature_major(rh).transpose(1, 2)  # (E, B, rd)
        e_rh = e_rh * inp.any_human.view(1, b, 1)  # no human: no human summary (and no NaN)

        vel = broadcast(inp.robot_velocities, e)
        return self.crowd_mlp(torch.cat([e_rh, vel], dim=-1))


class PathEncoder(nn.Module):
    """MLP embedding of S_PT, the local path nodes (paper Section IV)."""

    def __init__(self, ensemble: int, obs: ObservationConfig, net: NetworkConfig):
        super().__init__()
        self.ensemble = ensemble
        self.mlp = EnsembleMLP(
            ensemble,
            net.input_dims(obs).path,
            net.path_hidden,
            net.path_embedding,
            net.layer_norm,
            output_activation=True,
        )

    def forward(self, inp: EncoderInputs) -> Tensor:
        """Path embedding ``(E, B, path_embedding)``."""
        return self.mlp(broadcast(inp.path, self.ensemble))


class Embeddings(NamedTuple):
    """The two state embeddings of an :class:`Encoder`, each ``(E, B, width)``."""

    crowd: Tensor
    path: Tensor


class Encoder(nn.Module):
    """HAN + path MLP: the state processing shared by the actor and critic architectures."""

    def __init__(self, ensemble: int, obs: ObservationConfig, net: NetworkConfig):
        super().__init__()
        self.ensemble = ensemble
        self.han = HumanAvoidanceNetwork(ensemble, obs, net)
        self.path = PathEncoder(ensemble, obs, net)

    def forward(self, inp: EncoderInputs) -> Embeddings:
        """Crowd and path embeddings of a prepared batch."""
        return Embeddings(crowd=self.han(inp), path=self.path(inp))

    @staticmethod
    def fusion_input(emb: Embeddings, inp: EncoderInputs) -> Tensor:
        """``[e_HA, e_PT, past velocities]`` ``(E, B, 140)``, the fusion MLP's input."""
        vel = broadcast(inp.robot_velocities, emb.crowd.shape[0])
        return torch.cat([emb.crowd, emb.path, vel], dim=-1)


def _shrink_output(mlp: EnsembleMLP, scale: float) -> None:
    with torch.no_grad():
        mlp.output.weight.mul_(scale)
        if mlp.output.bias is not None:
            mlp.output.bias.zero_()


def _squashed_gaussian_log_prob(mean: Tensor, log_std: Tensor, u: Tensor) -> Tensor:
    """Log density of tanh(u), u ~ N(mean, exp(log_std)) (SAC's change of variables).

    Uses log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) for stability.  The density is of
    the tanh variable in (-1, 1); an affine map afterwards only shifts it by a constant, which
    is left out as in the reference implementation, so target entropies keep their meaning.
    """
    normal = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2.0 * math.pi)
    return normal - 2.0 * (_LOG2 - u - F.softplus(-2.0 * u))


# --------------------------------------------------------------------------------------------
# DR-MPC actor
# --------------------------------------------------------------------------------------------


class DRMPCActorOutput(NamedTuple):
    """Everything the DR-MPC actor computes for a batch (shapes with C cells).

    Attributes:
        ha_actions: ``(B, C, 2)`` candidate human-avoidance actions, exploration noise included.
        ha_means: ``(B, C, 2)`` the noise-free candidates (squashed means), each in its cell.
        alpha_u: ``(B, C)`` the pre-tanh Gaussian sample u of each cell.
        alpha_mean: ``(B, C)`` its mean.
        alpha_log_std: ``(B, C)`` its clamped log-std.
        alpha_raw: ``(B, C)`` 0.5 tanh(u) + 0.5, in [0, 1].
        alpha_log_prob: ``(B, C)`` log pi(alpha_raw) of the tanh variable (see
            :func:`_squashed_gaussian_log_prob`).
        alpha: ``(B, C)`` clip(alpha_raw + tanh(beta), 0, 1).
        probs: ``(B, C)`` categorical cell probabilities p.
        log_probs: ``(B, C)`` log p.
        actions: ``(B, C, 2)`` blended actions a_j = alpha_j a_HA_j + (1 - alpha_j) a_MPC.
        mpc_action: ``(B, 2)`` a_MPC.
        embedding: ``(B, fused_dim)`` fused embedding (the OOD feature).
    """

    ha_actions: Tensor
    ha_means: Tensor
    alpha_u: Tensor
    alpha_mean: Tensor
    alpha_log_std: Tensor
    alpha_raw: Tensor
    alpha_log_prob: Tensor
    alpha: Tensor
    probs: Tensor
    log_probs: Tensor
    actions: Tensor
    mpc_action: Tensor
    embedding: Tensor


class ActorStep(NamedTuple):
    """One sampled decision of an actor.

    Attributes:
        action: ``(B, 2)`` the action to execute.
        cell: ``(B,)`` the chosen cell (DR-MPC) or ``-1`` (Gaussian baselines).
        embedding: ``(B, fused_dim)`` the fused embedding (the OOD feature).
    """

    action: Tensor
    cell: Tensor
    embedding: Tensor


class DRMPCActor(nn.Module):
    """The DR-MPC actor (paper Section IV, Fig. 3).

    HAN -> crowd embedding -> HA head: one mean action per cell, squashed into its cell by
    tanh + affine; TD3-style Gaussian noise of a given std is added before the tanh.  Fusion MLP
    over [crowd, path, past velocities] -> fused embedding.  Alpha head over [fused, MPC
    actions, HA actions] -> per-cell Gaussian (mean, log-std) -> alpha_raw = 0.5 tanh(u) + 0.5
    (SAC squashing), alpha = clip(alpha_raw + tanh(beta), 0, 1).  Probability head over [alpha
    head input, alpha] -> softmax p.  Final action a = alpha_j a_HA_j + (1 - alpha_j) a_MPC with
    j ~ p.

    Args:
        obs: observation layout.
        net: layer sizes.
        config: cells, beta and exploration settings.
    """

    cell_center: Tensor
    cell_half_width: Tensor

    def __init__(
        self,
        obs: ObservationConfig | None = None,
        net: NetworkConfig | None = None,
        config: DRMPCConfig | None = None,
    ):
        super().__init__()
        obs = obs or ObservationConfig()
        net = net or NetworkConfig()
        config = config or DRMPCConfig()
        self.obs_config, self.net_config, self.config = obs, net, config
        dims = net.input_dims(obs)
        cells = config.cells.num_cells
        self.num_cells = cells
        self.encoder = Encoder(1, obs, net)
        self.fusion = EnsembleMLP(
            1,
            net.fusion_input_dim(obs),
            net.fusion_hidden,
            net.fused_dim,
            net.layer_norm,
            output_activation=True,
        )
        self.ha_head = EnsembleMLP(
            1, net.crowd_embedding, net.head_hidden, 2 * cells, net.layer_norm
        )
        alpha_in = net.fused_dim + dims.mpc_actions + 2 * cells
        self.alpha_head = EnsembleMLP(1, alpha_in, net.head_hidden, 2 * cells, net.layer_norm)
        self.prob_head = EnsembleMLP(1, alpha_in + cells, net.head_hidden, cells, net.layer_norm)
        self.beta = nn.Parameter(torch.tensor(float(config.beta_init)))
        low, high = config.cells.bounds()
        self.register_buffer("cell_center", torch.as_tensor((low + high) / 2.0))
        self.register_buffer("cell_half_width", torch.as_tensor((high - low) / 2.0))
        for head in (self.ha_head, self.alpha_head, self.prob_head):
            _shrink_output(head, net.head_init_scale)
        alpha_bias = self.alpha_head.output.bias
        assert alpha_bias is not None
        with torch.no_grad():
            alpha_bias[..., cells:] = config.alpha_log_std_init

    def tanh_beta(self) -> Tensor:
        """tanh(beta), clamped when the config asks for it (ref)."""
        value = torch.tanh(self.beta)
        clamp = self.config.beta_clamp
        return value if clamp is None else value.clamp(-clamp, clamp)

    def forward(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        exploration_std: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> DRMPCActorOutput:
        """Evaluate the actor on a batch.

        Args:
            obs: observation tensors (see :func:`obs_to_tensors`) or prepared inputs.
            deterministic: no noise anywhere: candidates at their means and u = mean.
            exploration_std: std of the pre-tanh noise on the HA-action means (TD3).
            generator: source of the noise (seeded by the caller).

        Returns:
            See :class:`DRMPCActorOutput`.
        """
        inp = as_inputs(obs)
        b, c = inp.batch_size, self.num_cells
        emb = self.encoder(inp)
        fused = self.fusion(Encoder.fusion_input(emb, inp))[0]

        mu = self.ha_head(emb.crowd)[0].view(b, c, 2)
        ha_means = self.cell_center + self.cell_half_width * torch.tanh(mu)
        if deterministic or exploration_std <= 0.0:
            ha_actions = ha_means
        else:
            noise = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
            ha_actions = self.cell_center + self.cell_half_width * torch.tanh(
                mu + exploration_std * noise
            )

        alpha_in = torch.cat([fused, inp.mpc_actions, ha_actions.reshape(b, 2 * c)], dim=-1)
        params = self.alpha_head(alpha_in.unsqueeze(0))[0]
        mean = params[:, :c]
        log_std = params[:, c:].clamp(self.config.alpha_log_std_min, self.config.alpha_log_std_max)
        if deterministic:
            u = mean
        else:
            eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            u = mean + log_std.exp() * eps
        alpha_log_prob = _squashed_gaussian_log_prob(mean, log_std, u)
        alpha_raw = 0.5 * torch.tanh(u) + 0.5
        alpha = (alpha_raw + self.tanh_beta()).clamp(0.0, 1.0)

        logits = self.prob_head(torch.cat([alpha_in, alpha], dim=-1).unsqueeze(0))[0]
        log_probs = torch.log_softmax(logits, dim=-1)
        a_mpc = inp.mpc_action
        w = alpha.unsqueeze(-1)
        actions = w * ha_actions + (1.0 - w) * a_mpc.unsqueeze(1)
        return DRMPCActorOutput(
            ha_actions=ha_actions,
            ha_means=ha_means,
            alpha_u=u,
            alpha_mean=mean,
            alpha_log_std=log_std,
            alpha_raw=alpha_raw,
            alpha_log_prob=alpha_log_prob,
            alpha=alpha,
            probs=log_probs.exp(),
            log_probs=log_probs,
            actions=actions,
            mpc_action=a_mpc,
            embedding=fused,
        )

    @torch.no_grad()
    def act(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        exploration_std: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> ActorStep:
        """Sample a cell j ~ p (argmax when deterministic) and return its blended action."""
        out = self.forward(obs, deterministic, exploration_std, generator)
        if deterministic:
            cell = out.probs.argmax(dim=-1)
        else:
            cell = torch.multinomial(out.probs, 1, generator=generator).squeeze(-1)
        action = out.actions[torch.arange(cell.shape[0], device=cell.device), cell]
        return ActorStep(action=action, cell=cell, embedding=out.embedding)


# --------------------------------------------------------------------------------------------
# Critics
# --------------------------------------------------------------------------------------------


class DRMPCCritic(nn.Module):
    """``E`` independent critics Q(s, a) (paper Section IV), evaluated together.

    Each member has its own HAN and path MLP; its fusion MLP takes [crowd, path, past
    velocities, action] and ends in the Q-value.  The first fusion layer is split into its
    state and action blocks so that a state is encoded once and scored against any number of
    actions: :meth:`encode` returns the state block's contribution, :meth:`q_values`
    broadcasts it over ``K`` actions per state.  The naive and residual DRL baselines use the
    same critic.

    Args:
        obs: observation layout.
        net: layer sizes.
        num_critics: ensemble size (paper: two critics).
    """

    def __init__(
        self,
        obs: ObservationConfig | None = None,
        net: NetworkConfig | None = None,
        num_critics: int = 2,
    ):
        super().__init__()
        obs = obs or ObservationConfig()
        net = net or NetworkConfig()
        self.num_critics = num_critics
        self.sees_mpc = net.critic_sees_mpc
        self.state_dim = net.fusion_input_dim(obs) + (
            net.input_dims(obs).mpc_actions if self.sees_mpc else 0
        )
        self.encoder = Encoder(num_critics, obs, net)
        self.q_mlp = EnsembleMLP(
            num_critics, self.state_dim + ACTION_DIM, net.critic_hidden, 1, net.layer_norm
        )

    def encode(self, obs: Mapping[str, Tensor] | EncoderInputs) -> Tensor:
        """State contribution to the first fusion layer, ``(E, B, critic_hidden[0])``."""
        inp = as_inputs(obs)
        x = Encoder.fusion_input(self.encoder(inp), inp)
        if self.sees_mpc:
            x = torch.cat([x, broadcast(inp.mpc_actions, x.shape[0])], dim=-1)
        first = self.q_mlp.linears[0]
        assert isinstance(first, EnsembleLinear) and first.bias is not None
        return torch.baddbmm(first.bias, x, first.weight[:, : self.state_dim])

    def q_values(self, state: Tensor, actions: Tensor) -> Tensor:
        """Q of each state against ``K`` actions.

        Args:
            state: ``(E, B, h)`` from :meth:`encode`.
            actions: ``(B, K, 2)`` shared by the members.

        Returns:
            ``(E, B, K)``.
        """
        first = self.q_mlp.linears[0]
        assert isinstance(first, EnsembleLinear)
        w_action = first.weight[:, self.state_dim :]  # (E, 2, h)
        e, b, h = state.shape
        k = actions.shape[1]
        act = torch.matmul(actions.reshape(1, b * k, ACTION_DIM), w_action)  # (E, B*K, h)
        pre = act.view(e, b, k, h) + state.unsqueeze(2)
        return _ensemble_mlp_from(pre, self.q_mlp).squeeze(-1)

    def forward(self, obs: Mapping[str, Tensor] | EncoderInputs, actions: Tensor) -> Tensor:
        """Q(s, a): ``actions`` ``(B, 2)`` gives ``(E, B)``; ``(B, K, 2)`` gives ``(E, B, K)``."""
        single = actions.dim() == 2
        q = self.q_values(self.encode(obs), actions.unsqueeze(1) if single else actions)
        return q.squeeze(-1) if single else q


# --------------------------------------------------------------------------------------------
# Gaussian baselines: naive DRL and residual DRL
# --------------------------------------------------------------------------------------------


class GaussianActorOutput(NamedTuple):
    """Output of a tanh-Gaussian baseline actor.

    Attributes:
        action: ``(B, 2)`` the learner's action, what the critic scores: the action itself
            (naive DRL) or the correction (residual DRL).
        executed: ``(B, 2)`` the action sent to the robot.
        log_prob: ``(B,)`` log pi of the tanh variable (see
            :func:`_squashed_gaussian_log_prob`), summed over (v, w).
        mean_action: ``(B, 2)`` the noise-free learner action.
        embedding: ``(B, fused_dim)`` fused embedding.
    """

    action: Tensor
    executed: Tensor
    log_prob: Tensor
    mean_action: Tensor
    embedding: Tensor


class _GaussianActor(nn.Module):
    """Encoder + fusion + head MLP -> tanh-Gaussian over an affine box."""

    center: Tensor
    half_width: Tensor

    def __init__(
        self,
        obs: ObservationConfig,
        net: NetworkConfig,
        extra_inputs: int,
        low: tuple[float, float],
        high: tuple[float, float],
        log_std_bounds: tuple[float, float],
    ):
        super().__init__()
        self.encoder = Encoder(1, obs, net)
        self.fusion = EnsembleMLP(
            1,
            net.fusion_input_dim(obs),
            net.fusion_hidden,
            net.fused_dim,
            net.layer_norm,
            output_activation=True,
        )
        self.head = EnsembleMLP(
            1, net.fused_dim + extra_inputs, net.head_hidden, 2 * ACTION_DIM, net.layer_norm
        )
        self.log_std_bounds = log_std_bounds
        lo, hi = torch.tensor(low), torch.tensor(high)
        self.register_buffer("center", (lo + hi) / 2.0)
        self.register_buffer("half_width", (hi - lo) / 2.0)

    def _sample(
        self,
        inp: EncoderInputs,
        extra: Tensor | None,
        deterministic: bool,
        generator: torch.Generator | None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        fused = self.fusion(Encoder.fusion_input(self.encoder(inp), inp))[0]
        x = fused if extra is None else torch.cat([fused, extra], dim=-1)
        params = self.head(x.unsqueeze(0))[0]
        mean, log_std = params[:, :ACTION_DIM], params[:, ACTION_DIM:]
        log_std = log_std.clamp(*self.log_std_bounds)
        if deterministic:
            u = mean
        else:
            eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            u = mean + log_std.exp() * eps
        log_prob = _squashed_gaussian_log_prob(mean, log_std, u).sum(-1)
        action = self.center + self.half_width * torch.tanh(u)
        mean_action = self.center + self.half_width * torch.tanh(mean)
        return action, log_prob, mean_action, fused

    @torch.no_grad()
    def act(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        exploration_std: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> ActorStep:
        """Sample an action (``exploration_std`` is unused: SAC explores by its own std)."""
        out = self(obs, deterministic, generator=generator)
        cell = torch.full(
            (out.executed.shape[0],), -1, dtype=torch.int64, device=out.executed.device
        )
        return ActorStep(action=out.executed, cell=cell, embedding=out.embedding)


class NaiveDRLActor(_GaussianActor):
    """The naive DRL baseline (paper VI-B): the DR-MPC backbone, one tanh-Gaussian action.

    Args:
        obs: observation layout.
        net: layer sizes.
        config: log-std bounds.
        robot: action limits (v in [v_min, v_max], w in [-w_max, w_max]).
    """

    def __init__(
        self,
        obs: ObservationConfig | None = None,
        net: NetworkConfig | None = None,
        config: NaiveDRLConfig | None = None,
        robot: RobotConfig | None = None,
    ):
        obs, net = obs or ObservationConfig(), net or NetworkConfig()
        config, robot = config or NaiveDRLConfig(), robot or RobotConfig()
        super().__init__(
            obs,
            net,
            0,
            (robot.v_min, -robot.w_max),
            (robot.v_max, robot.w_max),
            (config.log_std_min, config.log_std_max),
        )

    def forward(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> GaussianActorOutput:
        """Sample (or take the mean of) the action distribution."""
        action, log_prob, mean_action, fused = self._sample(
            as_inputs(obs), None, deterministic, generator
        )
        return GaussianActorOutput(action, action, log_prob, mean_action, fused)


class ResidualDRLActor(_GaussianActor):
    """The residual DRL baseline (paper VI-B): a correction added to a_MPC.

    The correction lies in v in [-v_range, v_range], w in [-w_range, w_range]; a_MPC is also an
    input of the final MLP; the executed action a_MPC + correction is clipped to the robot's
    feasible set.

    Args:
        obs: observation layout.
        net: layer sizes.
        config: correction ranges and log-std bounds.
        robot: action limits of the executed action.
    """

    action_low: Tensor
    action_high: Tensor

    def __init__(
        self,
        obs: ObservationConfig | None = None,
        net: NetworkConfig | None = None,
        config: ResidualDRLConfig | None = None,
        robot: RobotConfig | None = None,
    ):
        obs, net = obs or ObservationConfig(), net or NetworkConfig()
        config, robot = config or ResidualDRLConfig(), robot or RobotConfig()
        super().__init__(
            obs,
            net,
            ACTION_DIM,
            (-config.v_range, -config.w_range),
            (config.v_range, config.w_range),
            (config.log_std_min, config.log_std_max),
        )
        self.register_buffer("action_low", torch.tensor([robot.v_min, -robot.w_max]))
        self.register_buffer("action_high", torch.tensor([robot.v_max, robot.w_max]))

    def forward(
        self,
        obs: Mapping[str, Tensor] | EncoderInputs,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> GaussianActorOutput:
        """Sample a correction and the clipped executed action."""
        inp = as_inputs(obs)
        a_mpc = inp.mpc_action
        correction, log_prob, mean_correction, fused = self._sample(
            inp, a_mpc, deterministic, generator
        )
        executed = torch.clamp(a_mpc + correction, self.action_low, self.action_high)
        return GaussianActorOutput(correction, executed, log_prob, mean_correction, fused)
