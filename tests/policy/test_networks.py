import math

import numpy as np
import pytest
import torch

from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.policy.config import ActionCellsConfig, DRMPCConfig, NetworkConfig
from drmpc.policy.networks import (
    DRMPCActor,
    DRMPCCritic,
    EnsembleGRU,
    NaiveDRLActor,
    ResidualDRLActor,
    cat_inputs,
    obs_to_tensors,
    prepare_inputs,
)
from drmpc.policy.networks.actor import squashed_gaussian_log_prob
from drmpc.policy.networks.inputs import _gru_plan
from drmpc.policy.networks.kernels import _EnsembleGRUFunction, _SlotAttention
from drmpc.rl.buffer import synthetic_observations

OBS = ObservationConfig()
C = ActionCellsConfig().num_cells


def make_obs(batch, seed=0, config=OBS):
    return obs_to_tensors(synthetic_observations(config, batch, np.random.default_rng(seed)), "cpu")


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# ---------------------------------------------------------------------------- configs


def test_cells_partition_and_count():
    cells = ActionCellsConfig()
    low, high = cells.bounds()
    assert cells.num_cells == 6 == low.shape[0]
    np.testing.assert_allclose(low[0], [0.0, -1.0])
    np.testing.assert_allclose(high[-1], [0.8, 1.0])
    np.testing.assert_allclose(high[1], [0.4, 1.0 / 3.0], rtol=1e-6)


def test_cells_for_robot_scales_reference_partition():
    cells = ActionCellsConfig.for_robot(RobotConfig(v_max=2.0, w_max=1.5))
    assert cells.v_edges == (0.0, 0.8, 1.6)
    assert cells.w_edges == (-1.5, -0.5, 0.5, 1.5)


def test_input_dims_follow_observation_config():
    dims = NetworkConfig.input_dims(ObservationConfig(nodes_behind=4, nodes_ahead=20))
    assert dims.path == 100  # the reference's 25 nodes
    assert NetworkConfig().fusion_input_dim(OBS) == 140


def test_exploration_schedule():
    cfg = DRMPCConfig()
    assert cfg.exploration_std(0) == pytest.approx(0.15)
    assert cfg.exploration_std(249) == pytest.approx(0.15)
    assert cfg.exploration_std(250) == pytest.approx(0.15 * 0.98)
    assert cfg.exploration_std(10**7) == pytest.approx(0.005)


# ---------------------------------------------------------------------------- GRU


def _reference_gru(gru, member, x_seq, lengths):
    ref = torch.nn.GRU(gru.input_size, gru.hidden_size, batch_first=True).double()
    with torch.no_grad():
        ref.weight_ih_l0.copy_(gru.weight_ih[member])
        ref.weight_hh_l0.copy_(gru.weight_hh[member])
        ref.bias_ih_l0.copy_(gru.bias_ih[member])
        ref.bias_hh_l0.copy_(gru.bias_hh[member])
    out, _ = ref(x_seq)
    rows = [
        out[i, lengths[i] - 1] if lengths[i] > 0 else torch.zeros(gru.hidden_size).double()
        for i in range(len(lengths))
    ]
    return torch.stack(rows), ref


@pytest.mark.parametrize(
    "lengths", [[0, 1, 7, 3, 7, 2, 5, 7, 4], [7] * 9, [3, 3, 3, 0, 3, 3, 3, 3, 3]]
)
def test_gru_matches_torch_gru_at_last_valid_step(lengths):
    ens, hidden, n, t = 2, 5, 9, 7
    gru = EnsembleGRU(ens, 2, hidden).double()
    lengths = torch.tensor(lengths)
    x = torch.randn(n, t, 2, dtype=torch.double)
    x = x * (torch.arange(t)[None, :, None] < lengths[:, None, None])
    x_t = x.permute(1, 2, 0).contiguous()
    plan = _gru_plan(lengths, t)
    out = gru(x_t, plan)  # (E, H, N)
    with torch.no_grad():
        out_nograd = gru(x_t, plan)
    torch.testing.assert_close(out, out_nograd)
    loss = (out[1] ** 2).sum()
    loss.backward()
    for member in range(ens):
        expected, ref = _reference_gru(gru, member, x, lengths)
        torch.testing.assert_close(out[member].T, expected)
    expected, ref = _reference_gru(gru, 1, x, lengths)
    (expected**2).sum().backward()
    torch.testing.assert_close(gru.weight_ih.grad[1], ref.weight_ih_l0.grad)
    torch.testing.assert_close(gru.weight_hh.grad[1], ref.weight_hh_l0.grad)
    torch.testing.assert_close(gru.bias_ih.grad[1], ref.bias_ih_l0.grad)
    torch.testing.assert_close(gru.bias_hh.grad[1], ref.bias_hh_l0.grad)
    assert torch.count_nonzero(gru.weight_hh.grad[0]) == 0  # members are independent


@pytest.mark.parametrize("lengths", [[0, 1, 4, 2, 3], [4, 4, 4, 4, 4]])
def test_gru_gradcheck(lengths):
    gru = EnsembleGRU(2, 2, 3).double()
    lengths = torch.tensor(lengths)
    x_t = torch.randn(4, 2, 5, dtype=torch.double)
    plan = _gru_plan(lengths, 4)
    w_fwd, w_n = (w.detach().requires_grad_() for w in gru._packed_weights())
    assert torch.autograd.gradcheck(
        lambda a, b: _EnsembleGRUFunction.apply(a, b, x_t, plan), (w_fwd, w_n)
    )


def test_slot_attention_gradcheck_and_masking():
    g, d, m, b = 3, 2, 4, 5
    q, k, v = (torch.randn(g, d, m, b, dtype=torch.double, requires_grad=True) for _ in range(3))
    mask = torch.zeros(m, b, dtype=torch.double)
    mask[-1] = -30.0  # last slot empty (a finite-difference-friendly mask value)
    mask[:, 0] = -30.0  # state 0 has no one: finite, uniform weights
    assert torch.autograd.gradcheck(
        lambda a, c, e: _SlotAttention.apply(a, c, e, mask, 0.7), (q, k, v)
    )
    mask = mask * (1e9 / 30.0)  # the value the networks use
    out = _SlotAttention.apply(q, k, v, mask, 0.7)
    scores = torch.einsum("gcib,gcjb->gijb", q, k) * 0.7 + mask.view(1, 1, m, b)
    expected = torch.einsum("gijb,gcjb->gcib", torch.softmax(scores, dim=2), v)
    torch.testing.assert_close(out, expected)
    v2 = v.detach().clone()
    v2[:, :, -1, 1:] = 1e3  # an empty slot's values never reach a state with someone in it
    torch.testing.assert_close(_SlotAttention.apply(q, k, v2, mask, 0.7)[..., 1:], out[..., 1:])


def _reference_crowd(han, member, obs):
    """HAN from its parameters with textbook operations, one state and human at a time."""
    p = {k: v[member].double() for k, v in han.state_dict().items()}

    def lin(x, name):
        return x @ p[f"{name}.weight"] + p[f"{name}.bias"][0]

    def mlp(x, name, layers):
        for i in range(layers):
            x = lin(x, f"{name}.linears.{i}")
            x = torch.nn.functional.layer_norm(x, x.shape[-1:])
            x = torch.relu(x * p[f"{name}.norms.{i}.weight"][0] + p[f"{name}.norms.{i}.bias"][0])
        return x

    gru = torch.nn.GRUCell(2, han.gru.hidden_size).double()
    with torch.no_grad():
        gru.weight_ih.copy_(p["gru.weight_ih"])
        gru.weight_hh.copy_(p["gru.weight_hh"])
        gru.bias_ih.copy_(p["gru.bias_ih"])
        gru.bias_hh.copy_(p["gru.bias_hh"])
    heads, d = han.hh_heads, han.gru.hidden_size
    dh = d // heads
    out = []
    for b in range(obs["path"].shape[0]):
        lengths = obs["human_lengths"][b]
        present = [i for i in range(len(lengths)) if lengths[i] > 0]
        vel = obs["robot_velocities"][b].reshape(-1).double()
        if not present:
            e_rh = torch.zeros(han.rh_dim, dtype=torch.double)
        else:
            traj = []
            for i in present:
                h = torch.zeros(1, d, dtype=torch.double)
                for t in range(int(lengths[i])):
                    h = gru(obs["humans"][b, i, t].double()[None], h)
                traj.append(h[0])
            x = torch.stack(traj)  # (n, d)
            qkv = lin(x, "hh_qkv")
            q, k, v = qkv[:, :d], qkv[:, d : 2 * d], qkv[:, 2 * d :]
            heads_out = []
            for h in range(heads):
                sl = slice(h * dh, (h + 1) * dh)
                a = torch.softmax(q[:, sl] @ k[:, sl].T / dh**0.5, dim=-1)
                heads_out.append(a @ v[:, sl])
            e_hh = lin(torch.cat(heads_out, dim=-1), "hh_out")
            robot = mlp(obs["robot_positions"][b].reshape(-1).double(), "robot_mlp", 3)
            qr = lin(robot, "rh_query")
            kv = lin(e_hh, "rh_key_value")
            rd, nh = han.rh_dim, han.rh_heads
            pooled = []
            for h in range(nh):
                sl = slice(h * rd, (h + 1) * rd)
                a = torch.softmax(kv[:, sl] @ qr[sl] / rd**0.5, dim=0)
                pooled.append(a @ kv[:, nh * rd :][:, sl])
            e_rh = lin(torch.cat(pooled), "rh_out")
        out.append(mlp(torch.cat([e_rh, vel]), "crowd_mlp", 2))
    return torch.stack(out)


def test_han_matches_a_textbook_implementation():
    critics = DRMPCCritic().double()
    obs = {k: (v.double() if v.is_floating_point() else v) for k, v in make_obs(6, seed=4).items()}
    obs["human_lengths"][0] = 0  # an empty crowd
    obs["human_lengths"][1, 1:] = 0  # a single human
    crowd = critics.encoder.han(prepare_inputs(obs))
    for member in range(2):
        torch.testing.assert_close(
            crowd[member], _reference_crowd(critics.encoder.han, member, obs)
        )


# ---------------------------------------------------------------------------- actor


def test_actor_output_shapes():
    actor = DRMPCActor()
    out = actor(make_obs(5), exploration_std=0.15)
    assert out.ha_actions.shape == (5, C, 2)
    assert out.actions.shape == (5, C, 2)
    for name in ("alpha_u", "alpha_mean", "alpha_raw", "alpha_log_prob", "alpha", "probs"):
        assert getattr(out, name).shape == (5, C), name
    assert out.embedding.shape == (5, NetworkConfig().fused_dim)
    assert out.mpc_action.shape == (5, 2)
    torch.testing.assert_close(out.probs.sum(-1), torch.ones(5))
    assert ((out.alpha >= 0) & (out.alpha <= 1)).all()


def test_blend_equation():
    out = DRMPCActor()(make_obs(4), exploration_std=0.15)
    w = out.alpha.unsqueeze(-1)
    torch.testing.assert_close(
        out.actions, w * out.ha_actions + (1 - w) * out.mpc_action.unsqueeze(1)
    )
    tb = math.tanh(-0.8)
    torch.testing.assert_close(out.alpha, (out.alpha_raw + tb).clamp(0, 1))
    torch.testing.assert_close(out.alpha_raw, 0.5 * torch.tanh(out.alpha_u) + 0.5)


@pytest.mark.parametrize("std", [0.0, 0.15, 3.0])
def test_candidates_lie_in_their_cells(std):
    actor = DRMPCActor()
    with torch.no_grad():  # push the means far out so the squashing is exercised
        actor.ha_head.output.weight.mul_(200.0)
    out = actor(make_obs(64), exploration_std=std)
    low, high = (torch.as_tensor(a) for a in ActionCellsConfig().bounds())
    for cand in (out.ha_actions, out.ha_means):
        assert (cand >= low - 1e-6).all() and (cand <= high + 1e-6).all()


def test_initial_policy_stays_near_mpc():
    # beta = -0.8 suppresses alpha at initialisation (paper Section IV).
    actor = DRMPCActor()
    obs = make_obs(2000, seed=3)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        step = actor.act(obs, exploration_std=0.15, generator=g)
        det = actor(obs, deterministic=True)
    deviation = (step.action - obs["mpc_actions"][:, 0]).abs()
    close = (deviation <= 0.1).all(dim=-1).float().mean().item()
    assert close >= 0.95, close
    # deterministic: u = mean ~ 0, alpha_raw ~ 0.5 < -tanh(beta) = 0.66, so a = a_MPC exactly
    torch.testing.assert_close(det.actions, det.mpc_action.unsqueeze(1).expand_as(det.actions))


def test_deterministic_mode_is_deterministic_and_sampling_is_seeded():
    actor = DRMPCActor()
    obs = make_obs(8)
    a, b = actor(obs, deterministic=True), actor(obs, deterministic=True)
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y)
    g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    s1 = actor.act(obs, exploration_std=0.15, generator=g1)
    s2 = actor.act(obs, exploration_std=0.15, generator=g2)
    torch.testing.assert_close(s1.action, s2.action)
    assert torch.equal(s1.cell, s2.cell)
    s3 = actor(obs, exploration_std=0.15, generator=torch.Generator().manual_seed(8))
    assert not torch.allclose(s3.ha_actions, a.ha_actions)


def test_act_deterministic_picks_argmax_cell():
    actor = DRMPCActor()
    obs = make_obs(6)
    step = actor.act(obs, deterministic=True)
    out = actor(obs, deterministic=True)
    assert torch.equal(step.cell, out.probs.argmax(-1))
    torch.testing.assert_close(step.action, out.actions[torch.arange(6), step.cell])


def test_squashed_log_prob_matches_torch_distributions():
    # double precision: the reference inverts tanh, which loses digits in float32
    mean = torch.randn(50, dtype=torch.double)
    log_std = 0.5 * torch.randn(50, dtype=torch.double)
    u = mean + log_std.exp() * torch.randn(50, dtype=torch.double)
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()),
        [torch.distributions.TanhTransform()],
    )
    torch.testing.assert_close(
        squashed_gaussian_log_prob(mean, log_std, u), dist.log_prob(torch.tanh(u))
    )


# ---------------------------------------------------------------------------- masking


def _crowd(actor, obs):
    return actor.encoder.han(prepare_inputs(obs))[0]


def test_empty_slot_content_does_not_change_outputs():
    actor = DRMPCActor()
    obs = make_obs(4)
    obs["human_lengths"][:, -1] = 0
    obs["human_lengths"][:, 0] = 3
    base = actor(obs, deterministic=True)
    noisy = {k: v.clone() for k, v in obs.items()}
    noisy["humans"][:, -1] = 1e4 * torch.randn_like(noisy["humans"][:, -1])
    noisy["humans"][:, 0, 3:] = float("nan")  # beyond slot 0's valid length
    other = actor(noisy, deterministic=True)
    for x, y in zip(base, other, strict=True):
        torch.testing.assert_close(x, y)


def test_permuting_humans_keeps_the_crowd_embedding():
    actor = DRMPCActor()
    obs = make_obs(5)
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    permuted = dict(obs)
    permuted["humans"] = obs["humans"][:, perm]
    permuted["human_lengths"] = obs["human_lengths"][:, perm]
    torch.testing.assert_close(_crowd(actor, obs), _crowd(actor, permuted), atol=1e-5, rtol=1e-5)


def test_all_empty_crowd_is_finite_and_ignores_positions():
    actor, critics = DRMPCActor(), DRMPCCritic()
    obs = make_obs(3)
    obs["human_lengths"].zero_()
    obs["humans"].normal_()
    out = actor(obs, exploration_std=0.15)
    assert all(torch.isfinite(t).all() for t in out)
    assert torch.isfinite(critics(obs, out.actions)).all()
    obs2 = dict(obs, humans=torch.randn_like(obs["humans"]))
    torch.testing.assert_close(_crowd(actor, obs), _crowd(actor, obs2))
    loss = actor(obs, exploration_std=0.15).actions.sum() + critics(obs, out.actions.detach()).sum()
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in actor.parameters() if p.grad is not None)


def test_cat_inputs_equals_concatenated_batch():
    critics = DRMPCCritic()
    a, b = make_obs(3, seed=1), make_obs(4, seed=2)
    joint = {k: torch.cat([a[k], b[k]]) for k in a}
    torch.testing.assert_close(
        critics.encode(cat_inputs(prepare_inputs(a), prepare_inputs(b))), critics.encode(joint)
    )


# ---------------------------------------------------------------------------- critics


def test_critic_scores_many_actions_from_one_encoding():
    critics = DRMPCCritic()
    obs = make_obs(5)
    actions = torch.rand(5, C, 2)
    q = critics.q_values(critics.encode(obs), actions)
    assert q.shape == (2, 5, C)
    for k in range(C):
        torch.testing.assert_close(q[:, :, k], critics(obs, actions[:, k]))
    assert not torch.allclose(q[0], q[1])  # independent members


def test_critic_ensemble_equals_separate_critics():
    critics = DRMPCCritic(num_critics=2)
    obs = make_obs(4)
    actions = torch.rand(4, 2)
    q = critics(obs, actions)
    for member in range(2):
        single = DRMPCCritic(num_critics=1)
        single.load_state_dict({k: v[member : member + 1] for k, v in critics.state_dict().items()})
        torch.testing.assert_close(single(obs, actions)[0], q[member], atol=1e-5, rtol=1e-5)


# ---------------------------------------------------------------------------- baselines


def test_naive_actor_covers_the_action_space():
    robot = RobotConfig()
    actor = NaiveDRLActor(robot=robot)
    out = actor(make_obs(64), generator=torch.Generator().manual_seed(0))
    assert out.action.shape == (64, 2) and out.log_prob.shape == (64,)
    torch.testing.assert_close(out.action, out.executed)
    assert (out.action[:, 0] >= robot.v_min).all() and (out.action[:, 0] <= robot.v_max).all()
    assert (out.action[:, 1].abs() <= robot.w_max).all()
    assert torch.isfinite(out.log_prob).all()


def test_residual_actor_adds_a_bounded_correction_and_clips():
    robot = RobotConfig()
    actor = ResidualDRLActor(robot=robot)
    with torch.no_grad():  # large corrections so that clipping happens
        actor.head.output.weight.mul_(100.0)
    obs = make_obs(128)
    out = actor(obs, generator=torch.Generator().manual_seed(0))
    assert (out.action[:, 0].abs() <= 1.0).all() and (out.action[:, 1].abs() <= 2.0).all()
    expected = obs["mpc_actions"][:, 0] + out.action
    expected = torch.stack(
        [
            expected[:, 0].clamp(robot.v_min, robot.v_max),
            expected[:, 1].clamp(-robot.w_max, robot.w_max),
        ],
        dim=-1,
    )
    torch.testing.assert_close(out.executed, expected)
    assert (out.executed != obs["mpc_actions"][:, 0] + out.action).any()


def test_residual_actor_reads_the_mpc_action():
    actor = ResidualDRLActor()
    obs = make_obs(4)
    other = dict(obs, mpc_actions=obs["mpc_actions"].clone())
    other["mpc_actions"][:, 0] = torch.tensor([0.9, -0.9])
    assert not torch.allclose(actor(obs, True).action, actor(other, True).action)


def test_obs_to_tensors_dtypes_and_single_state():
    single = {k: v[0] for k, v in synthetic_observations(OBS, 1, np.random.default_rng(0)).items()}
    t = obs_to_tensors(single, "cpu")
    assert t["path"].shape == (1, 26, 4) and t["path"].dtype == torch.float32
    assert t["human_lengths"].dtype == torch.int64
    step = DRMPCActor().act(t, exploration_std=0.15)
    assert step.action.shape == (1, 2) and step.cell.shape == (1,)


def test_critic_that_sees_mpc_depends_on_the_mpc_actions():
    import numpy as np
    import torch

    from drmpc.core.config import ObservationConfig
    from drmpc.policy.config import NetworkConfig
    from drmpc.policy.networks import DRMPCCritic, obs_to_tensors
    from drmpc.rl.buffer import synthetic_observations

    torch.manual_seed(0)
    obs = obs_to_tensors(
        synthetic_observations(ObservationConfig(), 4, np.random.default_rng(0)), "cpu"
    )
    other = dict(obs, mpc_actions=torch.zeros_like(obs["mpc_actions"]))
    a = torch.full((4, 2), 0.3)
    plain = DRMPCCritic()
    assert torch.equal(plain(obs, a), plain(other, a))  # the paper's critic ignores a_MPC
    sees = DRMPCCritic(net=NetworkConfig(critic_sees_mpc=True))
    assert sees.state_dim == plain.state_dim + 8
    assert not torch.allclose(sees(obs, a), sees(other, a))
