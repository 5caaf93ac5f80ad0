"""Can the critic's network represent the departure advantage at all?

The departure check (:mod:`drmpc.eval.departure_check`) finds that a run's critic ranks the
policy's departures no better than chance, even refitted from scratch on the run's buffer
by TD. This separates the two remaining explanations: the network cannot express the
advantage from its observation at this amount of data, or TD on single-action data cannot
teach it. Here the critic architecture, newly initialised, is fitted by plain regression
to paired Monte-Carlo samples of the advantage itself,

    min  mean_i ( Q(s_i, a_i) - Q(s_i, a_MPC,i) - (G_depart,i - G_stay,i) )^2,

supervision far stronger than TD gets from the same number of states (each state comes
with the return of both actions, from the same world). A departure check on other episodes
then reads the fitted critic out: if even this critic cannot rank held-out departures, the
network is the limit; if it can, the learning signal is.
"""

from __future__ import annotations

import numpy as np
import torch

from drmpc.eval.departure_check import DepartureSample
from drmpc.policy.networks import DRMPCCritic, obs_to_tensors, prepare_inputs
from drmpc.rl.agents import Agent
from drmpc.rl.trainer import ExperimentConfig


def _stack(samples: list[DepartureSample]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    obs, pairs = [], []
    for x in samples:
        if x.inputs is None:
            raise ValueError("samples lack their inputs: collect them with keep_inputs=True")
        o, a, mpc = x.inputs
        obs.append(o)
        pairs.append(np.stack([a, mpc]))
    batch = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
    return batch, np.stack(pairs).astype(np.float32)


def fit_advantage(
    agent: Agent,
    cfg: ExperimentConfig,
    samples: list[DepartureSample],
    epochs: int = 200,
    lr: float = 3e-4,
    batch_size: int = 64,
    seed: int = 0,
) -> dict[str, float]:
    """Replace the agent's critics by new ones regressed on ``samples``' paired advantages.

    Args:
        agent: its critics are overwritten (and their targets), the actor is untouched.
        cfg: the run's config (observation layout and network sizes).
        samples: departure samples collected with ``keep_inputs=True``.
        epochs: passes over the samples.
        lr: Adam learning rate.
        batch_size: states per gradient step.
        seed: initialisation and shuffling.

    Returns:
        ``fit_mse`` and ``fit_explained``: the final training error and the share of the
        samples' variance the fitted advantages explain (on the samples themselves);
        ``advantage_std``: the samples' spread; ``departure_size``: the mean distance
        between the departing action and a_MPC ((v, omega) in m/s and rad/s), the input change
        the critic must turn into that spread.
    """
    if not samples:
        raise ValueError("no samples to fit")
    torch.manual_seed(seed)
    learner = agent.learner
    critics = DRMPCCritic(cfg.env.obs, cfg.agent.network, learner.critics.num_critics)
    critics.to(agent.device)
    batch, pairs = _stack(samples)
    target = torch.as_tensor([x.realised for x in samples], dtype=torch.float32)
    s_all = obs_to_tensors(batch, agent.device)
    a_all = torch.as_tensor(pairs, device=agent.device)
    opt = torch.optim.Adam(critics.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    n = len(samples)

    def advantage(idx: torch.Tensor) -> torch.Tensor:
        s = prepare_inputs({k: v[idx] for k, v in s_all.items()})
        q = critics.q_values(critics.encode(s), a_all[idx])  # (E, b, 2)
        return q[..., 0] - q[..., 1]

    for _ in range(epochs):
        for idx in torch.randperm(n, generator=gen).split(batch_size):
            loss = ((advantage(idx) - target[idx]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    with torch.no_grad():
        pred = advantage(torch.arange(n)).mean(0)
        mse = float(((pred - target) ** 2).mean())
        var = float(target.var(unbiased=False))
    learner.critics.load_state_dict(critics.state_dict())
    learner.target_critics.load_state_dict(critics.state_dict())
    size = float(np.linalg.norm(pairs[:, 0] - pairs[:, 1], axis=-1).mean())
    return {
        "fit_mse": mse,
        "fit_explained": 1.0 - mse / var if var > 0 else 0.0,
        "advantage_std": var**0.5,
        "departure_size": size,
    }
