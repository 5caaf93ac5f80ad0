import copy
import math

import numpy as np
import pytest
import torch

from drmpc.core.config import ObservationConfig
from drmpc.policy.networks import DRMPCActor, DRMPCCritic, NaiveDRLActor, ResidualDRLActor
from drmpc.rl import losses
from drmpc.rl.buffer import ReplayBuffer, batch_to_torch, synthetic_observations
from drmpc.rl.dsac import DSACConfig, DSACLearner, SACLearner


def t(*values):
    return torch.tensor(values, dtype=torch.float64)


# ---------------------------------------------------------------------------- DSAC target


def test_dsac_soft_value_by_hand():
    p = t(0.25, 0.75)[None]
    q1, q2 = t(1.0, 3.0)[None], t(3.0, 5.0)[None]  # mean (2, 4)
    alpha_lp = t(-1.0, 0.5)[None]
    t_cat, t_alpha = torch.tensor(0.1, dtype=torch.float64), t(0.2, 0.4)
    expected = 0.25 * (2.0 - 0.1 * math.log(0.25) - 0.2 * -1.0) + 0.75 * (
        4.0 - 0.1 * math.log(0.75) - 0.4 * 0.5
    )
    v = losses.dsac_soft_value(p, p.log(), q1, q2, alpha_lp, t_cat, t_alpha)
    assert v.shape == (1,)
    assert v.item() == pytest.approx(expected)


def test_double_average_not_min():
    p = t(1.0)[None]
    zero = torch.zeros(1, 1, dtype=torch.float64)
    v = losses.dsac_soft_value(p, zero, t(1.0)[None], t(5.0)[None], zero, zero[0, 0], t(0.0))
    assert v.item() == pytest.approx(3.0)


def test_td_target_terminal_does_not_bootstrap_truncated_does():
    y = losses.td_target(t(1.0, 1.0), t(1.0, 0.0), t(10.0, 10.0), 0.95)
    assert y.tolist() == pytest.approx([1.0, 1.0 + 0.95 * 10.0])


# ---------------------------------------------------------------------------- Q-clip


@pytest.mark.parametrize(
    ("q", "q_targ", "y", "expected", "grad"),
    [
        # |Q - Q'| <= c: both branches equal, plain squared error
        (1.2, 1.0, 3.0, (1.2 - 3.0) ** 2, 2 * (1.2 - 3.0)),
        # Q moved past y by more than c: the clipped branch (Q' + c = 1.5) is larger
        (4.0, 1.0, 3.0, (1.5 - 3.0) ** 2, 0.0),
        # Q moved away from y: the unclipped branch is larger
        (0.0, 1.0, 3.0, (0.0 - 3.0) ** 2, 2 * (0.0 - 3.0)),
        # Q moved toward y by more than c: clipped value 1.5 is still far from y
        (2.0, 1.0, 3.0, (1.5 - 3.0) ** 2, 0.0),
    ],
)
def test_q_clip_loss_by_hand(q, q_targ, y, expected, grad):
    q_t = torch.tensor([[q]], dtype=torch.float64, requires_grad=True)
    loss = losses.q_clip_loss(q_t, t(q_targ)[None], t(y), 0.5)
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    assert q_t.grad.item() == pytest.approx(grad)


def test_q_clip_averages_batch_and_sums_critics():
    q = t(1.0, 2.0, 1.0, 4.0).view(2, 2)
    loss = losses.q_clip_loss(q, q.clone(), t(0.0, 0.0), 0.5)
    assert loss.item() == pytest.approx((1 + 4) / 2 + (1 + 16) / 2)
    assert losses.mse_critic_loss(q, t(0.0, 0.0)).item() == pytest.approx(loss.item())


# ---------------------------------------------------------------------------- actor, temperatures


def test_dsac_actor_loss_by_hand():
    p = t(0.5, 0.5, 0.2, 0.8).view(2, 2)
    q = t(1.0, 2.0, 0.0, -1.0).view(2, 2)
    alpha_lp = t(0.0, 1.0, -1.0, 0.0).view(2, 2)
    t_cat, t_alpha = torch.tensor(0.5, dtype=torch.float64), t(0.1, 0.2)
    s1 = 0.5 * (0.5 * math.log(0.5) + 0.0 - 1.0) + 0.5 * (0.5 * math.log(0.5) + 0.2 - 2.0)
    s2 = 0.2 * (0.5 * math.log(0.2) - 0.1 - 0.0) + 0.8 * (0.5 * math.log(0.8) + 0.0 + 1.0)
    loss = losses.dsac_actor_loss(p, p.log(), q, alpha_lp, t_cat, t_alpha)
    assert loss.item() == pytest.approx((s1 + s2) / 2)


def test_actor_loss_prefers_the_better_cell():
    logits = torch.zeros(1, 2, dtype=torch.float64, requires_grad=True)
    p = torch.softmax(logits, -1)
    zero = torch.zeros(1, 2, dtype=torch.float64)
    loss = losses.dsac_actor_loss(p, p.log(), t(0.0, 1.0)[None], zero, t(0.0)[0], t(0.0, 0.0))
    loss.backward()
    assert logits.grad[0, 1] < 0 < logits.grad[0, 0]  # descent raises p of the higher-Q cell


def test_categorical_temperature_loss_by_hand():
    log_temp = torch.tensor(math.log(0.1), dtype=torch.float64, requires_grad=True)
    p = t(0.9, 0.1)[None]
    entropy = -(0.9 * math.log(0.9) + 0.1 * math.log(0.1))
    loss = losses.categorical_temperature_loss(log_temp, p, p.log(), 0.5)
    assert loss.item() == pytest.approx(-0.1 * (-entropy + 0.5))
    loss.backward()
    # entropy 0.325 < target 0.5: gradient descent must raise the temperature
    assert log_temp.grad.item() < 0


def test_alpha_temperature_loss_by_hand():
    log_temp = torch.log(t(0.1, 0.2)).requires_grad_()
    p = t(0.5, 0.5, 1.0, 0.0).view(2, 2)
    alpha_lp = t(1.0, -2.0, 3.0, 5.0).view(2, 2)
    target = -1.5
    cell0 = -0.1 * ((0.5 * (1.0 + target) + 1.0 * (3.0 + target)) / 2)
    cell1 = -0.2 * ((0.5 * (-2.0 + target) + 0.0) / 2)
    loss = losses.alpha_temperature_loss(log_temp, p, alpha_lp, target)
    assert loss.item() == pytest.approx(cell0 + cell1)


def test_sac_losses_by_hand():
    q1, q2, lp, temp = (
        t(1.0, 4.0),
        t(2.0, 3.0),
        t(-1.0, 0.5),
        torch.tensor(0.2, dtype=torch.float64),
    )
    assert losses.sac_soft_value(q1, q2, lp, temp).tolist() == pytest.approx([1.2, 2.9])
    assert losses.sac_actor_loss(q1, q2, lp, temp).item() == pytest.approx(
        ((-0.2 - 1) + (0.1 - 3)) / 2
    )
    log_temp = torch.tensor(math.log(0.2), dtype=torch.float64)
    assert losses.sac_temperature_loss(log_temp, lp, -2.0).item() == pytest.approx(
        -0.2 * ((-1.0 - 2.0) + (0.5 - 2.0)) / 2
    )


def test_polyak_update_by_hand():
    src = [torch.tensor([1.0, 2.0]), torch.tensor([[4.0]])]
    dst = [torch.tensor([0.0, 0.0]), torch.tensor([[2.0]])]
    losses.polyak_update(src, dst, 0.25)
    assert dst[0].tolist() == pytest.approx([0.25, 0.5])
    assert dst[1].item() == pytest.approx(2.5)
    with pytest.raises(ValueError):
        losses.polyak_update(src, dst[:1], 0.1)


# ---------------------------------------------------------------------------- learners


def _batch(obs_config, batch, seed):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(obs_config, capacity=batch)
    s = synthetic_observations(obs_config, batch, rng)
    s2 = synthetic_observations(obs_config, batch, rng)
    for i in range(batch):
        buf.add(
            {k: v[i] for k, v in s.items()},
            rng.uniform(-1, 1, 2).astype(np.float32),
            float(rng.normal()),
            {k: v[i] for k, v in s2.items()},
            bool(rng.random() < 0.1),
        )
    return batch_to_torch(buf.sample(batch, rng))


def test_dsac_update_trains_everything_and_moves_targets_by_tau():
    torch.manual_seed(0)
    obs = ObservationConfig()
    learner = DSACLearner(DRMPCActor(obs), DRMPCCritic(obs), DSACConfig(tau=0.25))
    actor0 = copy.deepcopy(learner.actor.state_dict())
    critics0 = copy.deepcopy(learner.critics.state_dict())
    target0 = copy.deepcopy(learner.target_critics.state_dict())
    metrics = learner.update(_batch(obs, 16, 0))
    assert all(math.isfinite(v) for v in metrics.values())
    for key in ("loss/critic", "loss/actor", "policy/beta", "temperature/categorical"):
        assert key in metrics
    assert any(not torch.equal(actor0[k], v) for k, v in learner.actor.state_dict().items())
    assert learner.actor.beta.item() != -0.8
    new = learner.critics.state_dict()
    for k, v in learner.target_critics.state_dict().items():
        torch.testing.assert_close(v, 0.75 * target0[k] + 0.25 * new[k])
    assert any(not torch.equal(critics0[k], v) for k, v in new.items())


def test_dsac_state_dict_round_trip_reproduces_updates():
    torch.manual_seed(0)
    obs = ObservationConfig()
    batch = _batch(obs, 8, 1)
    a = DSACLearner(DRMPCActor(obs), DRMPCCritic(obs))
    a.update(batch)
    state = copy.deepcopy(a.state_dict())
    b = DSACLearner(DRMPCActor(obs), DRMPCCritic(obs))
    b.load_state_dict(state)
    ma, mb = a.update(batch), b.update(batch)
    assert ma == mb


@pytest.mark.parametrize("actor_cls", [NaiveDRLActor, ResidualDRLActor])
def test_sac_update_runs(actor_cls):
    torch.manual_seed(0)
    obs = ObservationConfig()
    learner = SACLearner(actor_cls(obs), DRMPCCritic(obs))
    before = copy.deepcopy(learner.actor.state_dict())
    metrics = learner.update(_batch(obs, 8, 2))
    assert all(math.isfinite(v) for v in metrics.values())
    assert any(not torch.equal(before[k], v) for k, v in learner.actor.state_dict().items())


def test_clipped_soft_value_takes_the_min_of_the_critics():
    import torch

    from drmpc.rl.losses import dsac_soft_value

    probs = torch.tensor([[0.25, 0.75]])
    logp = probs.log()
    q1, q2 = torch.tensor([[1.0, 4.0]]), torch.tensor([[3.0, 2.0]])
    zero = torch.zeros(1, 2)
    t = torch.tensor(0.0)
    mean = dsac_soft_value(probs, logp, q1, q2, zero, t, torch.zeros(2))
    low = dsac_soft_value(probs, logp, q1, q2, zero, t, torch.zeros(2), clipped=True)
    assert mean.item() == pytest.approx(0.25 * 2.0 + 0.75 * 3.0)
    assert low.item() == pytest.approx(0.25 * 1.0 + 0.75 * 2.0)


def test_a_delayed_actor_steps_every_kth_update_while_the_critics_step_every_time():
    torch.manual_seed(0)
    obs = ObservationConfig()
    batch = _batch(obs, 8, 2)
    learner = DSACLearner(DRMPCActor(obs), DRMPCCritic(obs), DSACConfig(actor_every=3))
    learner.update(batch)  # update 0 steps the actor
    actor = copy.deepcopy(learner.actor.state_dict())
    temps = learner.log_temp_alpha.detach().clone()
    for _ in range(2):  # updates 1 and 2 do not
        critics = copy.deepcopy(learner.critics.state_dict())
        learner.update(batch)
        assert any(not torch.equal(critics[k], v) for k, v in learner.critics.state_dict().items())
    assert all(torch.equal(actor[k], v) for k, v in learner.actor.state_dict().items())
    assert torch.equal(temps, learner.log_temp_alpha.detach())
    learner.update(batch)  # update 3 does
    assert any(not torch.equal(actor[k], v) for k, v in learner.actor.state_dict().items())
    assert not torch.equal(temps, learner.log_temp_alpha.detach())
    with pytest.raises(ValueError, match=r"agent.dsac.actor_every must be in \[1, 1000\], got 0"):
        DSACConfig(actor_every=0)
