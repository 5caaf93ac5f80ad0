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

from collections.abc import Callable, Iterable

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
    gen = torch.Generator().manual_seed(seed)
    n = len(samples)
    advantage = _critic_advantage(critics, s_all, a_all)
    all_idx = torch.arange(n)
    _regress(advantage, critics.parameters(), target, all_idx, (epochs, lr, batch_size), gen)
    with torch.no_grad():
        pred = _mean_prediction(advantage, all_idx)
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


Advantage = Callable[[torch.Tensor], torch.Tensor]
"""Sample indices -> the model's advantage of a over a_MPC at them (any leading dims)."""


def _critic_advantage(
    critics: DRMPCCritic, s_all: dict[str, torch.Tensor], a_all: torch.Tensor
) -> Advantage:
    def advantage(idx: torch.Tensor) -> torch.Tensor:
        s = prepare_inputs({k: v[idx] for k, v in s_all.items()})
        q = critics.q_values(critics.encode(s), a_all[idx])  # (E, b, 2)
        return q[..., 0] - q[..., 1]

    return advantage


def _mlp_advantage(
    s_all: dict[str, torch.Tensor], a_all: torch.Tensor, hidden: int
) -> tuple[Advantage, torch.nn.Module]:
    """A plain MLP on the flattened observation and the action: the control critic."""
    flat = torch.cat([s_all[k].reshape(len(a_all), -1).float() for k in sorted(s_all)], -1)
    mlp = torch.nn.Sequential(
        torch.nn.Linear(flat.shape[1] + a_all.shape[-1], hidden),
        torch.nn.ReLU(),
        torch.nn.Linear(hidden, hidden),
        torch.nn.ReLU(),
        torch.nn.Linear(hidden, 1),
    ).to(a_all.device)

    def advantage(idx: torch.Tensor) -> torch.Tensor:
        q = [mlp(torch.cat([flat[idx], a_all[idx, j]], -1))[:, 0] for j in (0, 1)]
        return q[0] - q[1]

    return advantage, mlp


def _regress(
    advantage: Advantage,
    params: Iterable[torch.nn.Parameter],
    target: torch.Tensor,
    train_idx: torch.Tensor,
    schedule: tuple[int, float, int],
    gen: torch.Generator,
) -> None:
    """Adam on the squared error of ``advantage`` against ``target`` over ``train_idx``.

    ``schedule`` is (epochs, learning rate, batch size).
    """
    epochs, lr, batch_size = schedule
    opt = torch.optim.Adam(params, lr=lr)
    for _ in range(epochs):
        for idx in train_idx[torch.randperm(len(train_idx), generator=gen)].split(batch_size):
            loss = ((advantage(idx) - target[idx]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()


def _mean_prediction(advantage: Advantage, idx: torch.Tensor) -> torch.Tensor:
    return advantage(idx).reshape(-1, len(idx)).mean(0)


def _explained(pred: torch.Tensor, target: torch.Tensor) -> float:
    var = float(target.var(unbiased=False))
    return 1.0 - float(((pred - target) ** 2).mean()) / var if var > 0 else 0.0


def fit_control(
    agent: Agent,
    cfg: ExperimentConfig,
    samples: list[DepartureSample],
    holdout: float = 0.25,
    epochs: int = 200,
    lr: float = 3e-4,
    batch_size: int = 64,
    seed: int = 0,
    hidden: int = 256,
) -> dict[str, dict[str, float]]:
    """The critic architecture against a plain MLP, fitted to the same paired advantages.

    Both are newly initialised and regressed, as in :func:`fit_advantage`, on the same
    ``1 - holdout`` share of ``samples``, then scored on the rest: if the MLP predicts the
    held-out advantages and the critic does not, the critic's features are the limit; if
    neither does, the samples are (too few, or the advantage too erratic in (s, a)). The
    agent is left as it is.

    Returns:
        Per model (``critic``, ``mlp``): ``train_explained``, ``holdout_explained`` and
        ``holdout_correlation``.

    Raises:
        ValueError: fewer than 8 samples, or ``holdout`` outside (0, 1).
    """
    if len(samples) < 8 or not 0.0 < holdout < 1.0:
        raise ValueError("fit_control needs at least 8 samples and a holdout in (0, 1)")
    torch.manual_seed(seed)
    batch, pairs = _stack(samples)
    target = torch.as_tensor([x.realised for x in samples], dtype=torch.float32)
    s_all = obs_to_tensors(batch, agent.device)
    a_all = torch.as_tensor(pairs, device=agent.device)
    gen = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(samples), generator=gen)
    cut = max(1, round(len(samples) * holdout))
    held, train = order[:cut], order[cut:]
    critics = DRMPCCritic(cfg.env.obs, cfg.agent.network, agent.learner.critics.num_critics).to(
        agent.device
    )
    mlp_advantage, mlp = _mlp_advantage(s_all, a_all, hidden)
    models: dict[str, tuple[Advantage, Iterable[torch.nn.Parameter]]] = {
        "critic": (_critic_advantage(critics, s_all, a_all), critics.parameters()),
        "mlp": (mlp_advantage, mlp.parameters()),
    }
    out: dict[str, dict[str, float]] = {}
    for name, (advantage, params) in models.items():
        _regress(advantage, params, target, train, (epochs, lr, batch_size), gen)
        with torch.no_grad():
            fit, pred = _mean_prediction(advantage, train), _mean_prediction(advantage, held)
        corr = np.corrcoef(pred.cpu().numpy(), target[held].numpy())[0, 1]
        out[name] = {
            "train_explained": _explained(fit.cpu(), target[train]),
            "holdout_explained": _explained(pred.cpu(), target[held]),
            "holdout_correlation": float(corr) if np.isfinite(corr) else 0.0,
        }
    return out
