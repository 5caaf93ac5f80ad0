"""The shared encoder: human avoidance network, path encoder and their embeddings."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch.profiler import record_function

from drmpc.core.config import ObservationConfig
from drmpc.policy.config import (
    NetworkConfig,
)
from drmpc.policy.networks.ensemble import EnsembleLinear, EnsembleMLP, broadcast
from drmpc.policy.networks.inputs import EncoderInputs
from drmpc.policy.networks.kernels import EnsembleGRU, slot_attention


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
