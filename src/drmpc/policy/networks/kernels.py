"""The hand-differentiated per-human GRU and slot attention (the encoder's hot loops)."""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from drmpc.policy.networks.inputs import GRUPlan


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
