"""Does departing from a_MPC pay where the critic says it does?

A DR-MPC policy departs from the MPC action wherever its actor, climbing the critic, finds
Q(s, a_policy) above Q(s, a_MPC). Whether those departures actually pay is measured here
with paired branches of the simulator: at a state where the deterministic policy departs,
the environment is snapshotted, and two rollouts are run from it:

* **depart**: take the policy's action a, then follow the policy;
* **stay**: take a_MPC instead, then follow the same policy.

Both branches share the world's random state (:mod:`drmpc.env.snapshot` restores it), so
their difference isolates the one-step choice: the discounted return difference
``G_depart - G_stay`` is a Monte-Carlo sample of the policy's advantage
``Q^pi(s, a) - Q^pi(s, a_MPC)``, and the critic's own estimate of it is
``Q(s, a) - Q(s, a_MPC)`` (mean of the critics). A critic that says departures pay where they
do not, or far more than they do, is what makes learning move the policy away from MPC at a
loss (issue: learning must pay).

Returns are plain (no entropy bonus); the soft Q also holds the discounted bonus of later
states, which is nearly the same in both branches because both follow the same policy after
the first step.

**Replicates** ask how much of one paired sample the state can predict at all. With
``replicates=K`` the pair is run K times from the same state: once as it is, and K - 1 times
in a perturbed world (the world's random stream reseeded, so people who reach their goals
draw new ones, and every walking person moved by ``jitter`` metres, below what perception
resolves), both branches of a pair in the same perturbed world. The split of the samples'
variance into a between-state part (the advantage the state determines) and a within-state
part (what hidden goals and the crowd's sensitivity decide) gives the intraclass
correlation; its square root is the highest correlation that any function of the state, a
perfect critic included, can reach with a single sample, and the critic is also compared
with each state's mean over its replicates.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from drmpc.core.config_io import from_dict
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.env.snapshot import restore, snapshot
from drmpc.eval.runner import DISTANCE_BANDS, distance_band, evaluation_seeds
from drmpc.obs.builder import Observation
from drmpc.policy.networks import DRMPCCritic, obs_to_tensors, prepare_inputs
from drmpc.rl.agents import Agent
from drmpc.rl.buffer import ReplayBuffer
from drmpc.rl.dsac import DSACConfig
from drmpc.rl.trainer import ExperimentConfig
from drmpc.rl.validate import load_resumable

DEPART_TOLERANCE = 1e-3
"""An action departs from a_MPC when a component differs by more than this (m/s, rad/s)."""


@dataclass(frozen=True)
class DepartureSample:
    """One state where the policy departs, with the critic's and the world's verdicts.

    Attributes:
        predicted: Q(s, a) - Q(s, a_MPC), the critics' mean.
        realised: G_depart - G_stay, the paired discounted returns.
        nearest: edge distance to the nearest observed person, metres (inf with nobody).
        departure: the largest component of |a - a_MPC|.
        replicates: the paired differences of the perturbed worlds (empty without
            replicates); ``realised`` is the unperturbed one.
        inputs: ``(observation, a, a_MPC)`` when asked for (``keep_inputs``), so that a
            critic can be fitted to the samples (:mod:`drmpc.eval.advantage_fit`).
    """

    predicted: float
    realised: float
    nearest: float
    departure: float
    replicates: tuple[float, ...] = ()
    inputs: tuple[Observation, np.ndarray, np.ndarray] | None = field(
        default=None, compare=False, repr=False
    )

    @property
    def samples(self) -> np.ndarray:
        """Every paired difference of this state, the unperturbed one first."""
        return np.array((self.realised, *self.replicates))


def load_training_agent(
    run: str | Path, with_buffer: bool = False
) -> tuple[Agent, ExperimentConfig, ReplayBuffer | None]:
    """The agent (actor and critics) of a run's ``checkpoint.pt``, its config and buffer.

    Args:
        run: the run folder.
        with_buffer: also rebuild the replay buffer (else ``None``).

    Raises:
        CheckpointError: no valid training checkpoint.
        ValueError: the model kind has no critic of (s, a) (only DR-MPC kinds are checked).
    """
    run = Path(run)
    cfg = from_dict(ExperimentConfig, json.loads((run / "config.json").read_text()), saved=True)
    if not cfg.train.model.startswith("dr-mpc"):
        raise ValueError(f"the departure check is for dr-mpc runs, {run} holds {cfg.train.model}")
    state = load_resumable(run / "checkpoint.pt", kind="training-state")
    agent = Agent(
        cfg.train.model, cfg.agent, cfg.env.obs, cfg.env.robot, torch.device("cpu"), seed=0
    )
    agent.load_state_dict(state["agent"])
    buffer = None
    if with_buffer:
        buffer = ReplayBuffer(cfg.env.obs, cfg.train.buffer_capacity)
        buffer.load_state_dict(state["buffer"])
    return agent, cfg, buffer


def refit_critics(
    agent: Agent,
    cfg: ExperimentConfig,
    buffer: ReplayBuffer,
    updates: int,
    seed: int = 0,
    fresh: bool = False,
    critic_lr: float | None = None,
    q_clip: bool = True,
) -> dict[str, float]:
    """Train the critics further on the run's buffer with the policy held fixed.

    The run's own update (same batch size, losses and targets) with the actor's, beta's and
    the temperatures' learning rates set to 0, so only the critics and their targets move:
    a departure check before and after tells a critic that lacks training (its advantages
    improve with more updates on the same data) from one the data cannot teach.

    Args:
        agent: the run's agent; its critics (and their targets) are trained in place.
        cfg: the run's config (batch size).
        buffer: the run's replay buffer.
        updates: critic updates.
        seed: batch sampling (and a fresh critic's initialisation).
        fresh: start from newly initialised critics (and targets, and optimiser state)
            instead of the run's: a critic that never shaped the policy, so the policy's
            departures were not chosen where its errors are optimistic.
        critic_lr: the critics' learning rate (default the run's).
        q_clip: keep the run's Q-clip; ``False`` fits the plain squared TD error.

    Returns:
        The metrics of the last update.
    """
    learner = agent.learner
    if fresh:
        torch.manual_seed(seed)
        new = DRMPCCritic(cfg.env.obs, cfg.agent.network, learner.critics.num_critics)
        learner.critics.load_state_dict(new.state_dict())
        learner.target_critics.load_state_dict(new.state_dict())
        learner.critic_optimizer.state.clear()
    if critic_lr is not None:
        for group in learner.critic_optimizer.param_groups:
            group["lr"] = critic_lr
    if not q_clip:
        if not isinstance(learner.config, DSACConfig):
            raise ValueError("the Q-clip is a DSAC setting; this learner has none")
        learner.config = dataclasses.replace(learner.config, q_clip=None)
    for opt in (learner.actor_optimizer, learner.temperature_optimizer):
        for group in opt.param_groups:
            group["lr"] = 0.0  # AdamW's decoupled weight decay is scaled by lr too
    rng = np.random.default_rng(seed)
    metrics: dict[str, float] = {}
    for _ in range(updates):
        metrics = agent.update(buffer.sample(cfg.train.batch_size, rng))
    return metrics


@torch.no_grad()
def _q(agent: Agent, obs: Observation, actions: np.ndarray) -> np.ndarray:
    """Mean critic Q of each row of ``actions`` in state ``obs``."""
    n = actions.shape[0]
    batch = {k: np.repeat(v[None], n, axis=0) for k, v in obs.items()}
    s = obs_to_tensors(batch, agent.device)
    a = torch.as_tensor(actions, dtype=torch.float32, device=agent.device)[:, None]
    critics = agent.learner.critics
    q = critics.q_values(critics.encode(prepare_inputs(s)), a)
    return q.squeeze(-1).mean(0).cpu().numpy().astype(np.float64)


def _rollout(
    env: PathCrowdEnv, agent: Agent, first: np.ndarray, horizon: int, discount: float
) -> float:
    """Discounted return of ``first`` then the deterministic policy, up to ``horizon`` steps."""
    total, weight, action = 0.0, 1.0, first
    for _ in range(horizon):
        obs, reward, terminated, truncated, _info = env.step(action)
        total += weight * reward
        if terminated or truncated:
            break
        weight *= discount
        action = agent.act(obs, explore=False, step=0).action
    return total


def perturb_world(env: PathCrowdEnv, seed: int, jitter: float) -> None:
    """Reseed the world's random stream and jitter the walking people (see the module doc).

    The same ``seed`` on the same state gives the same world, so both branches of a pair
    see one perturbation.
    """
    rng = np.random.default_rng(seed)
    env.np_random.bit_generator.state = np.random.PCG64(rng.integers(2**63)).state
    if jitter > 0:
        env.humans.jitter(rng, jitter)


def _paired(
    env: PathCrowdEnv,
    agent: Agent,
    actions: tuple[np.ndarray, np.ndarray],
    horizon: int,
    discount: float,
    perturbation: tuple[int, float] | None,
) -> float:
    """G(first action) - G(second action) from the env's state, which is left as found."""
    state = snapshot(env)
    returns = []
    for first in actions:
        if perturbation is not None:
            perturb_world(env, *perturbation)
        returns.append(_rollout(env, agent, first, horizon, discount))
        restore(env, state)
    return returns[0] - returns[1]


def _inputs(
    obs: Observation, action: np.ndarray, mpc: np.ndarray
) -> tuple[Observation, np.ndarray, np.ndarray]:
    # the environment reuses its observation arrays from step to step
    return {k: v.copy() for k, v in obs.items()}, action.copy(), mpc.copy()


def _nearest(obs: Observation, radii: float) -> float:
    """Edge distance to the nearest observed person (slot 0; histories oldest first)."""
    n = int(obs["human_lengths"][0])
    if n == 0:
        return math.inf
    return float(np.linalg.norm(obs["humans"][0, n - 1])) - radii


def departure_check(
    agent: Agent,
    cfg: ExperimentConfig,
    episodes: int = 10,
    seed: int = 0,
    horizon: int = 60,
    every: int = 3,
    max_states: int = 150,
    replicates: int = 1,
    jitter: float = 0.01,
    keep_inputs: bool = False,
) -> list[DepartureSample]:
    """Paired depart/stay branches at the states where the policy departs from a_MPC.

    Args:
        agent: the trained agent (its critics give the prediction).
        cfg: the run's config (environment, scenario, discount).
        episodes: seeded evaluation episodes walked by the deterministic policy.
        seed: base seed of the episodes (those of ``drmpc evaluate``).
        horizon: steps per branch (gamma ** 60 = 0.05 at the paper's 0.95).
        every: a departing state is branched every ``every``-th step at most.
        max_states: stop after this many branched states.
        replicates: paired samples per state, the first in the world as it is, the others
            perturbed (see the module doc).
        jitter: standard deviation of the perturbed worlds' position offsets, metres.
        keep_inputs: keep each sample's observation and action pair in ``inputs``.
    """
    discount = cfg.agent.dsac.discount
    env = PathCrowdEnv(cfg.train.scenario, cfg.env)
    radii = cfg.env.robot.radius + cfg.env.crowd.radius
    samples: list[DepartureSample] = []
    for i, s in enumerate(evaluation_seeds(seed, episodes)):
        obs, _ = env.reset(seed=s, options={"leg": i % len(env.paths)})
        since = every
        while len(samples) < max_states:
            action = agent.act(obs, explore=False, step=0).action
            mpc = obs["mpc_actions"][0].astype(np.float64)
            departure = float(np.abs(action - mpc).max())
            since += 1
            if departure > DEPART_TOLERANCE and since >= every:
                since = 0
                q = _q(agent, obs, np.stack([action, mpc]))
                pair = (action, mpc)
                diffs = [
                    _paired(env, agent, pair, horizon, discount, None if k == 0 else (
                        seed * 1_000_003 + len(samples) * 1_009 + k, jitter))
                    for k in range(replicates)
                ]  # fmt: skip
                samples.append(
                    DepartureSample(
                        float(q[0] - q[1]),
                        diffs[0],
                        _nearest(obs, radii),
                        departure,
                        tuple(diffs[1:]),
                        _inputs(obs, action, mpc) if keep_inputs else None,
                    )
                )
            obs, _r, terminated, truncated, _info = env.step(action)
            if terminated or truncated:
                break
        if len(samples) >= max_states:
            break
    return samples


def summarise_departures(samples: list[DepartureSample]) -> dict[str, Any]:
    """Means with 95% t half-widths, the share where the critic's sign is right, by distance."""
    if not samples:
        return {"states": 0}
    pred = np.array([x.predicted for x in samples])
    real = np.array([x.realised for x in samples])
    near = np.array([x.nearest for x in samples])

    replicated = all(x.replicates for x in samples)

    def stats(mask: np.ndarray) -> dict[str, Any]:
        n = int(mask.sum())
        if n == 0:
            return {"states": 0}
        p, r = pred[mask], real[mask]
        half = 1.96 * float(r.std(ddof=1)) / math.sqrt(n) if n > 1 else None
        extra: dict[str, Any] = {}
        if replicated and n > 2:
            extra["predictability"] = predictability(
                p, [x.samples for x, m in zip(samples, mask, strict=True) if m]
            )
        return {
            **extra,
            "states": n,
            "predicted": float(p.mean()),
            "realised": float(r.mean()),
            "realised_ci95": half,
            "critic_says_pays": float((p > 0).mean()),
            "actually_pays": float((r > 0).mean()),
            "sign_agrees": float((np.sign(p) == np.sign(r)).mean()),
        }

    out: dict[str, Any] = {"all": stats(np.ones_like(pred, bool))}
    band = np.array([distance_band(d) for d in near])
    for name in DISTANCE_BANDS:
        out[name] = stats(band == name)
    if len(samples) > 2 and pred.std() > 0 and real.std() > 0:
        out["correlation"] = float(np.corrcoef(pred, real)[0, 1])
    if "predictability" in out["all"]:
        out["predictability"] = out["all"].pop("predictability")
    return out


def predictability(predicted: np.ndarray, per_state: list[np.ndarray]) -> dict[str, Any]:
    """How much of one paired sample its state decides, and how the critic tracks that part.

    One-way random-effects split of the samples (each state's replicates a group): the
    within-state variance, the between-state variance of the state's true mean advantage
    (the spread of the group means less the part their own noise explains), their
    intraclass correlation and its square root, the ceiling on any state function's
    correlation with a single sample.
    """
    k = min(len(x) for x in per_state)
    x = np.stack([s[:k] for s in per_state])  # equal replicates per state
    means = x.mean(axis=1)
    within = float(x.var(axis=1, ddof=1).mean())
    between = max(float(means.var(ddof=1)) - within / k, 0.0)
    icc = between / (between + within) if between + within > 0 else 0.0
    se = np.sqrt(x.var(axis=1, ddof=1) / k)
    out: dict[str, Any] = {
        "replicates": k,
        "within_std": math.sqrt(within),
        "between_std": math.sqrt(between),
        "intraclass_correlation": icc,
        "ceiling_correlation": math.sqrt(icc),
        "mean_pays": float((means > 0).mean()),
        "mean_pays_surely": float((means - 1.96 * se > 0).mean()),
        "mean_costs_surely": float((means + 1.96 * se < 0).mean()),
        "sign_agrees_with_mean": float((np.sign(predicted) == np.sign(means)).mean()),
    }
    if predicted.std() > 0 and means.std() > 0:
        out["correlation_with_mean"] = float(np.corrcoef(predicted, means)[0, 1])
    return out
