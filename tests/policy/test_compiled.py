"""The static GRU plan and the compiled deterministic actor (drmpc.policy.compiled)."""

import numpy as np
import pytest
import torch

from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.policy.networks import (
    DRMPCActor,
    DRMPCCritic,
    NaiveDRLActor,
    obs_to_tensors,
    prepare_inputs,
)
from drmpc.rl.agents import Agent, AgentConfig
from drmpc.rl.buffer import synthetic_observations
from drmpc.runtime import ControllerConfig

OBS = ObservationConfig()


def make_obs(batch, seed):
    return obs_to_tensors(synthetic_observations(OBS, batch, np.random.default_rng(seed)), "cpu")


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _short_histories(batch, seed):
    # Every history shorter than the maximum: the dynamic plan runs fewer steps.
    obs = make_obs(batch, seed)
    obs["human_lengths"] = obs["human_lengths"].clamp(max=OBS.history - 3)
    valid = torch.arange(OBS.history) < obs["human_lengths"][..., None]
    obs["humans"] = obs["humans"] * valid[..., None]
    return obs


def test_static_plan_runs_every_step_and_reads_each_sequence_at_its_length():
    obs = _short_histories(16, 1)
    dynamic, static = prepare_inputs(obs), prepare_inputs(obs, static_plan=True)
    assert dynamic.plan.steps < OBS.history
    assert static.plan.steps == OBS.history and not static.plan.full
    actor = DRMPCActor(OBS)
    with torch.no_grad():
        a, b = actor(dynamic, deterministic=True), actor(static, deterministic=True)
    for name in ("actions", "probs", "alpha", "embedding"):
        torch.testing.assert_close(getattr(b, name), getattr(a, name), rtol=1e-5, atol=1e-6)


def test_static_plan_gives_the_same_gradients():
    obs = _short_histories(8, 2)
    critic = DRMPCCritic(OBS)
    grads = []
    for static in (False, True):
        critic.zero_grad()
        q = critic(prepare_inputs(obs, static_plan=static), torch.zeros(8, 2))
        q.sum().backward()
        grads.append([p.grad.clone() for p in critic.parameters() if p.grad is not None])
    assert len(grads[0]) == len(grads[1]) > 0
    for g0, g1 in zip(*grads, strict=True):
        torch.testing.assert_close(g1, g0, rtol=1e-4, atol=1e-6)


def _agent(kind):
    return Agent(kind, AgentConfig(), OBS, RobotConfig(), torch.device("cpu"), seed=0)


def _single_states(n, seed):
    batch = synthetic_observations(OBS, n, np.random.default_rng(seed))
    batch["human_lengths"][0] = 0  # one state with nobody in it
    return [{k: v[i] for k, v in batch.items()} for i in range(n)]


@pytest.mark.parametrize("kind", ["dr-mpc", "drl"])
def test_compiled_actor_matches_eager_and_follows_weight_changes(kind):
    agent = _agent(kind)
    states = _single_states(12, 3)
    eager = [agent.act(s, explore=False, step=0) for s in states]
    agent.compile_inference()
    assert agent.compiled
    for s, ref in zip(states, eager, strict=True):
        got = agent.act(s, explore=False, step=0)
        np.testing.assert_allclose(got.action, ref.action, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got.embedding, ref.embedding, rtol=1e-5, atol=1e-5)
        assert got.cell == ref.cell

    # Weights swapped in place (as apply_policy_weights does) reach the compiled graph.
    perturbed = {
        k: v + 0.05 * torch.randn_like(v) if v.is_floating_point() else v
        for k, v in agent.actor.state_dict().items()
    }
    agent.actor.load_state_dict(perturbed)
    compiled = [agent.act(s, explore=False, step=0) for s in states]
    agent._deterministic = None
    eager_after = [agent.act(s, explore=False, step=0) for s in states]
    moved = 0
    for got, ref, before in zip(compiled, eager_after, eager, strict=True):
        np.testing.assert_allclose(got.action, ref.action, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got.embedding, ref.embedding, rtol=1e-5, atol=1e-5)
        # an untrained DR-MPC actor's action is a_MPC (alpha clipped at 0): watch the latent
        moved += not np.allclose(got.embedding, before.embedding, atol=1e-3)
    assert moved == len(states)


def test_exploring_actions_do_not_use_the_compiled_graph():
    agent = _agent("dr-mpc")
    agent._deterministic = lambda obs: (_ for _ in ()).throw(AssertionError("compiled used"))
    state = _single_states(1, 4)[0]
    agent.act(state, explore=True, step=0)  # eager path: no AssertionError
    with pytest.raises(AssertionError, match="compiled used"):
        agent.act(state, explore=False, step=0)


def test_compile_with_explore_is_refused():
    with pytest.raises(ValueError, match="compile"):
        ControllerConfig(compile=True, explore=True)


def test_naive_actor_static_plan_matches():
    obs = _short_histories(4, 5)
    actor = NaiveDRLActor(OBS, robot=RobotConfig())
    with torch.no_grad():
        a = actor(prepare_inputs(obs), deterministic=True)
        b = actor(prepare_inputs(obs, static_plan=True), deterministic=True)
    torch.testing.assert_close(b.action, a.action, rtol=1e-5, atol=1e-6)
