"""DSAC update for DR-MPC and continuous SAC for the naive / residual DRL baselines.

One :meth:`DSACLearner.update` is one gradient step of every learned quantity on one batch
(paper Section IV; hyperparameters from the reference implementation):

1. target: the actor at s' (no gradient) gives the C blended candidates, their probabilities
   and alpha log-probs; the target critics score them and the stored action at s, s and s'
   encoded in one batched pass of both target critics; y = r + gamma (1 - d) V(s').
2. critic loss: both critics' Q(s, a_executed) (one batched pass), Q-clipped against the
   target critics' Q'(s, a_executed).
3. actor loss: the actor at s; each cell's blended action is scored by the critics' heads on
   the critics' state encoding from step 2, detached, so the critics' encoders run once per
   batch and only d Q / d a reaches the actor.
4. both backward passes, both optimiser steps (the losses of 2 and 3 see the same critic
   parameters), temperature steps, Polyak update of the target critics.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any, TypeVar

import torch
from torch import Tensor, nn
from torch.profiler import record_function

from drmpc.policy.networks import (
    DRMPCActor,
    DRMPCActorOutput,
    DRMPCCritic,
    EncoderInputs,
    NaiveDRLActor,
    ResidualDRLActor,
    cat_inputs,
    prepare_inputs,
)
from drmpc.rl import losses
from drmpc.rl.buffer import TorchBatch


@dataclass(frozen=True)
class DSACConfig:
    """Hyperparameters of the DR-MPC update.

    Attributes:
        discount: gamma (ref: 0.95 for the continuous task).
        tau: Polyak factor of the target critics, every update (ref: 0.005).
        actor_lr: AdamW learning rate of the actor (ref: 1e-4).
        beta_lr: learning rate of beta (ref: 3e-5).
        critic_lr: AdamW learning rate of the critics (ref: 1e-4).
        weight_decay: AdamW weight decay of actor and critics (ref: 1e-4).
        init_temperature: initial value of every entropy temperature (ref: 0.1).
        temperature_lr_categorical: learning rate of the categorical temperature (ref: 1e-5).
        temperature_lr_alpha: learning rate of the per-cell alpha temperatures (ref: 2e-5).
        temperature_weight_decay: weight decay on the log temperatures (ours: 0; the ref's
            AdamW default of 0.01 pulls the log temperatures toward 0).
        target_entropy_categorical: entropy target of the cell distribution (ref: 0.05).
        target_entropy_alpha: entropy target of each cell's alpha (ref: -1.5).
        q_clip: c of the Q-clip loss; ``None`` for the plain squared TD error (ref: 0.5).
        actor_q: ``"mean"`` or ``"min"`` of the two critics in the actor loss (Zhou et al.'s
            double average Q uses the mean; the ref code uses the min).
        target_q: ``"mean"`` or ``"min"`` of the two target critics in the soft value of s'
            (paper, after Zhou et al.: the mean, "double average"; ``"min"``: clipped double
            Q as in TD3 and continuous SAC, against over-estimation of the blended
            continuous actions the actor optimises).
        beta_decay_every: every this many updates beta is multiplied by ``beta_decay_factor``
            (0 = off; ref: on, every 100 updates, "not necessary").
        beta_decay_factor: the factor (ref: 0.99).
        actor_every: the actor, beta and the temperatures take a step every this many
            updates, the critics every update (paper and ref: 1; TD3's delayed policy
            updates use 2): the critic's advantage of a departure is learned behind a
            moving policy (`drmpc departures`: more critic updates with the policy fixed
            raise its correlation with the true advantage), and a slower actor gives it
            time to catch up.
    """

    discount: float = 0.95
    tau: float = 0.005
    actor_lr: float = 1e-4
    beta_lr: float = 3e-5
    critic_lr: float = 1e-4
    weight_decay: float = 1e-4
    init_temperature: float = 0.1
    temperature_lr_categorical: float = 1e-5
    temperature_lr_alpha: float = 2e-5
    temperature_weight_decay: float = 0.0
    target_entropy_categorical: float = 0.05
    target_entropy_alpha: float = -1.5
    q_clip: float | None = 0.5
    actor_q: str = "mean"
    target_q: str = "mean"
    beta_decay_every: int = 0
    beta_decay_factor: float = 0.99
    actor_every: int = 1

    def __post_init__(self) -> None:
        if not (isinstance(self.actor_every, int) and 1 <= self.actor_every <= 1000):
            raise ValueError(f"agent.dsac.actor_every must be in [1, 1000], got {self.actor_every}")
        for name in ("actor_q", "target_q"):
            if getattr(self, name) not in ("mean", "min"):
                raise ValueError(f"{name} must be 'mean' or 'min', got {getattr(self, name)!r}")
        check_learner_ranges(self, "agent.dsac")
        if self.q_clip is not None and not self.q_clip > 0:
            raise ValueError(f"agent.dsac.q_clip must be > 0 (or null), got {self.q_clip}")
        if self.beta_decay_every < 0 or not 0 < self.beta_decay_factor <= 1:
            raise ValueError(
                "agent.dsac.beta_decay_every must be >= 0 and beta_decay_factor in (0, 1], got "
                f"{self.beta_decay_every} and {self.beta_decay_factor}"
            )


@dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of the continuous SAC baselines (ref values).

    Attributes:
        discount: gamma (ref: 0.95).
        tau: Polyak factor (ref: 0.005).
        actor_lr: AdamW learning rate of the actor (ref: 1e-4).
        critic_lr: AdamW learning rate of the critics (ref: 1e-4).
        weight_decay: AdamW weight decay (ref: 1e-4).
        init_temperature: initial temperature (ref: 0.1).
        temperature_lr: temperature learning rate (ref: 2e-5).
        temperature_weight_decay: weight decay on the log temperature (ours: 0).
        target_entropy: entropy target (ref: -2 = -dim(a)).
    """

    discount: float = 0.95
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    weight_decay: float = 1e-4
    init_temperature: float = 0.1
    temperature_lr: float = 2e-5
    temperature_weight_decay: float = 0.0
    target_entropy: float = -2.0

    def __post_init__(self) -> None:
        check_learner_ranges(self, "agent.sac")


def check_learner_ranges(cfg: DSACConfig | SACConfig, where: str) -> None:
    """Refuse settings no learner can use, naming the field and the allowed range.

    The discount lies in (0, 1), the Polyak factor in (0, 1], the initial temperature above 0;
    learning rates and weight decays are >= 0 (0 freezes what it drives: ``beta_lr 0`` keeps
    beta at its initial value).
    """
    rules = [
        ("discount", 0.0 < cfg.discount < 1.0, "in (0, 1)"),
        ("tau", 0.0 < cfg.tau <= 1.0, "in (0, 1]"),
        ("init_temperature", cfg.init_temperature > 0.0, "> 0"),
    ]
    for f in dataclasses.fields(cfg):
        if f.name.endswith(("_lr", "weight_decay")):
            rules.append((f.name, getattr(cfg, f.name) >= 0.0, ">= 0"))
    for name, ok, allowed in rules:
        if not ok:
            raise ValueError(f"{where}.{name} must be {allowed}, got {getattr(cfg, name)}")


ModuleT = TypeVar("ModuleT", bound=nn.Module)


def _frozen_copy(module: ModuleT) -> ModuleT:
    target = copy.deepcopy(module)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


def _params(module: nn.Module) -> list[nn.Parameter]:
    return [p for p in module.parameters() if p.requires_grad]


_COMPONENTS = (
    "actor",
    "critics",
    "target_critics",
    "actor_optimizer",
    "critic_optimizer",
    "temperature_optimizer",
)
"""Modules and optimisers both learners hold under the same names."""


def _components_state(learner: Any) -> dict[str, Any]:
    """State dicts of the parts both learners share, plus the sampling RNG and update count."""
    state = {name: getattr(learner, name).state_dict() for name in _COMPONENTS}
    state["generator"] = learner.generator.get_state()
    state["updates"] = learner.updates
    return state


def _load_components(learner: Any, state: dict[str, Any]) -> None:
    """Inverse of :func:`_components_state`."""
    for name in _COMPONENTS:
        getattr(learner, name).load_state_dict(state[name])
    learner.generator.set_state(state["generator"])
    learner.updates = int(state["updates"])


def _metrics(values: dict[str, Tensor]) -> dict[str, float]:
    # One conversion for all scalars instead of one .item() per metric.
    stacked = torch.stack([v.detach().reshape(()) for v in values.values()]).tolist()
    return dict(zip(values.keys(), stacked, strict=True))


class DSACLearner:
    """The DR-MPC learner: discrete-continuous SAC with double average Q and Q-clip.

    Args:
        actor: the DR-MPC actor (trained in place).
        critics: the critic ensemble (trained in place); the target critics are a copy.
        config: hyperparameters.
        device: where the networks live.
        generator: source of the actor's sampling noise during updates.
    """

    def __init__(
        self,
        actor: DRMPCActor,
        critics: DRMPCCritic,
        config: DSACConfig | None = None,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
    ):
        self.config = config or DSACConfig()
        self.device = torch.device(device)
        self.actor = actor.to(self.device)
        self.critics = critics.to(self.device)
        self.target_critics = _frozen_copy(self.critics)
        self.generator = generator or torch.Generator(self.device).manual_seed(0)
        cfg = self.config
        actor_params = [p for n, p in actor.named_parameters() if n != "beta"]
        groups: list[dict[str, Any]] = [
            {"params": actor_params},
            {"params": [actor.beta], "lr": cfg.beta_lr},
        ]
        self.actor_optimizer = torch.optim.AdamW(
            groups,
            lr=cfg.actor_lr,
            weight_decay=cfg.weight_decay,
            fused=True,
        )
        self.critic_optimizer = torch.optim.AdamW(
            _params(self.critics), lr=cfg.critic_lr, weight_decay=cfg.weight_decay, fused=True
        )
        log_t = torch.log(torch.tensor(cfg.init_temperature, device=self.device))
        self.log_temp_categorical = nn.Parameter(log_t.clone())
        self.log_temp_alpha = nn.Parameter(log_t.repeat(actor.num_cells))
        self.temperature_optimizer = torch.optim.AdamW(
            [
                {"params": [self.log_temp_categorical], "lr": cfg.temperature_lr_categorical},
                {"params": [self.log_temp_alpha], "lr": cfg.temperature_lr_alpha},
            ],
            weight_decay=cfg.temperature_weight_decay,
            fused=True,
        )
        self._actor_params = [p for g in self.actor_optimizer.param_groups for p in g["params"]]
        self._critic_params = list(self.critics.parameters())
        self._target_params = list(self.target_critics.parameters())
        self.exploration_std = actor.config.exploration_std(0)
        self.updates = 0

    def set_data_step(self, data_step: int) -> None:
        """Follow the exploration-std schedule (ref: x0.98 every 250 data steps)."""
        self.exploration_std = self.actor.config.exploration_std(data_step)

    def update(self, batch: TorchBatch) -> dict[str, float]:
        """One DSAC update on a batch; returns scalar metrics under stable names.

        The steps run in the order of the module docstring, each in its own method; the order
        is part of the result (the actor samples from ``self.generator`` in steps 1 and 3).
        """
        s, s_next = prepare_inputs(batch.obs), prepare_inputs(batch.next_obs)
        action = batch.executed_action  # the critics score what the robot did
        t_cat = self.log_temp_categorical.detach().exp()
        t_alpha = self.log_temp_alpha.detach().exp()
        y, q_taken_target = self._td_target(batch, s, s_next, action, t_cat, t_alpha)
        critic_loss, state, q_taken = self._critic_loss(s, action, y, q_taken_target)
        out, q_cells, q_pi, actor_loss = self._actor_loss(s, state, t_cat, t_alpha)
        actor_step = self.updates % self.config.actor_every == 0
        temperature_loss = self._step(critic_loss, actor_loss, out, actor_step)
        self.updates += 1
        cfg = self.config
        if cfg.beta_decay_every > 0 and self.updates % cfg.beta_decay_every == 0:
            with torch.no_grad():
                self.actor.beta.mul_(cfg.beta_decay_factor)
        with torch.no_grad():
            return self._update_metrics(
                {
                    "loss/critic": critic_loss,
                    "loss/actor": actor_loss,
                    "loss/temperature": temperature_loss,
                    "q/taken": q_taken.mean(),
                    "q/target": y.mean(),
                },
                out,
                q_cells,
                q_pi,
                q_taken,
                t_cat,
                t_alpha,
            )

    def _td_target(
        self,
        batch: TorchBatch,
        s: EncoderInputs,
        s_next: EncoderInputs,
        action: Tensor,
        t_cat: Tensor,
        t_alpha: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """Step 1: ``y = r + gamma (1 - d) V(s')`` (double average Q; Zhou et al.).

        Returns:
            ``(y, q_taken_target)``: the TD target ``(B,)`` and the target critics'
            ``Q'(s, a_executed)`` ``(E, B, 1)``, which the Q-clip of step 2 needs.
        """
        b = s.batch_size
        with torch.no_grad(), record_function("dsac/target"):
            nxt = self.actor(s_next, exploration_std=self.exploration_std, generator=self.generator)
            target_state = self.target_critics.encode(cat_inputs(s, s_next))  # (E, 2B, h)
            q_next = self.target_critics.q_values(target_state[:, b:], nxt.actions)  # (E, B, C)
            q_taken_target = self.target_critics.q_values(target_state[:, :b], action[:, None])
            v_next = losses.dsac_soft_value(
                nxt.probs,
                nxt.log_probs,
                q_next[0],
                q_next[1],
                nxt.alpha_log_prob,
                t_cat,
                t_alpha,
                clipped=self.config.target_q == "min",
            )
            y = losses.td_target(batch.reward, batch.terminated, v_next, self.config.discount)
        return y, q_taken_target

    def _critic_loss(
        self, s: EncoderInputs, action: Tensor, y: Tensor, q_taken_target: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Step 2: the loss on ``Q(s, a_executed)``, Q-clipped against the target critics.

        Returns:
            ``(loss, state, q_taken)``: the loss, the critics' encoding of ``s`` ``(E, B, h)``
            (step 3 reuses it) and ``Q(s, a_executed)`` ``(E, B)``.
        """
        cfg = self.config
        with record_function("dsac/critic_forward"):
            state = self.critics.encode(s)  # (E, B, h)
            q_taken = self.critics.q_values(state, action[:, None]).squeeze(-1)  # (E, B)
            if cfg.q_clip is None:
                critic_loss = losses.mse_critic_loss(q_taken, y)
            else:
                q_ref = q_taken_target.squeeze(-1)
                critic_loss = losses.q_clip_loss(q_taken, q_ref, y, cfg.q_clip)
        return critic_loss, state, q_taken

    def _actor_loss(
        self, s: EncoderInputs, state: Tensor, t_cat: Tensor, t_alpha: Tensor
    ) -> tuple[DRMPCActorOutput, Tensor, Tensor, Tensor]:
        """Step 3: the actor loss, from the critics' heads on their detached encoding of s.

        Returns:
            ``(out, q_cells, q_pi, loss)``: the actor's output at ``s``, every cell's Q under
            each critic ``(E, B, C)``, the Q the actor maximises ``(B, C)`` and the loss.
        """
        with record_function("dsac/actor_forward"):
            out = self.actor(s, exploration_std=self.exploration_std, generator=self.generator)
            q_cells = self.critics.q_values(state.detach(), out.actions)  # (E, B, C)
            q_pi = q_cells.mean(0) if self.config.actor_q == "mean" else q_cells.min(0).values
            actor_loss = losses.dsac_actor_loss(
                out.probs, out.log_probs, q_pi, out.alpha_log_prob, t_cat, t_alpha
            )
        return out, q_cells, q_pi, actor_loss

    def _step(
        self,
        critic_loss: Tensor,
        actor_loss: Tensor,
        out: DRMPCActorOutput,
        actor_step: bool = True,
    ) -> Tensor:
        """Step 4: both backward passes, the optimiser and temperature steps, Polyak.

        Both backward passes run before either step because the two losses saw the same
        critic parameters; ``inputs=`` keeps the actor loss's gradient out of the critics'
        heads. Without ``actor_step`` (``actor_every`` > 1) only the critics step. Returns the
        temperature loss.
        """
        cfg = self.config
        with record_function("dsac/backward"):
            self.critic_optimizer.zero_grad(set_to_none=True)
            critic_loss.backward(inputs=self._critic_params)
            if actor_step:
                self.actor_optimizer.zero_grad(set_to_none=True)
                actor_loss.backward(inputs=self._actor_params)
        with record_function("dsac/optimizers_temperatures_polyak"):
            self.critic_optimizer.step()
            if actor_step:
                self.actor_optimizer.step()
            temperature_loss = losses.categorical_temperature_loss(
                self.log_temp_categorical, out.probs, out.log_probs, cfg.target_entropy_categorical
            ) + losses.alpha_temperature_loss(
                self.log_temp_alpha, out.probs, out.alpha_log_prob, cfg.target_entropy_alpha
            )
            if actor_step:
                self.temperature_optimizer.zero_grad(set_to_none=True)
                temperature_loss.backward()
                self.temperature_optimizer.step()
            losses.polyak_update(self._critic_params, self._target_params, cfg.tau)
        return temperature_loss

    def _update_metrics(
        self,
        values: dict[str, Tensor],
        out: DRMPCActorOutput,
        q_cells: Tensor,
        q_pi: Tensor,
        q_taken: Tensor,
        t_cat: Tensor,
        t_alpha: Tensor,
    ) -> dict[str, float]:
        """The update's metrics: ``values`` (losses and Q means) and the policy's figures."""
        entropy = -(out.probs * out.log_probs).sum(-1).mean()
        return _metrics(
            {
                **values,
                "q/policy": (out.probs * q_pi).sum(-1).mean(),
                # Where the actor's actions sit relative to the critics' disagreement: an
                # actor that maximises the critics' mean seeks actions where one of them
                # is optimistic, and |Q1 - Q2| there exceeds that at the stored actions.
                "q/disagreement_policy": (out.probs * (q_cells[0] - q_cells[1]).abs())
                .sum(-1)
                .mean(),
                "q/disagreement_taken": (q_taken[0] - q_taken[1]).abs().mean(),
                "policy/entropy_categorical": entropy,
                "policy/entropy_alpha": -(out.probs * out.alpha_log_prob).sum(-1).mean(),
                "policy/alpha_mean": (out.probs * out.alpha).sum(-1).mean(),
                "policy/beta": self.actor.beta,
                "policy/tanh_beta": self.actor.tanh_beta(),
                "temperature/categorical": t_cat,
                "temperature/alpha_mean": t_alpha.mean(),
            }
        )

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: networks, targets, optimisers, temperatures, RNG."""
        return {
            **_components_state(self),
            "log_temp_categorical": self.log_temp_categorical.detach().clone(),
            "log_temp_alpha": self.log_temp_alpha.detach().clone(),
            "exploration_std": self.exploration_std,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`."""
        _load_components(self, state)
        with torch.no_grad():
            self.log_temp_categorical.copy_(state["log_temp_categorical"])
            self.log_temp_alpha.copy_(state["log_temp_alpha"])
        self.exploration_std = float(state["exploration_std"])


class SACLearner:
    """Continuous SAC (twin critics, learned temperature) for the naive and residual baselines.

    The critics score the learner's action (``batch.action``): the action itself for naive
    DRL, the correction for residual DRL (as the reference implementation).

    Args:
        actor: a :class:`NaiveDRLActor` or :class:`ResidualDRLActor`.
        critics: the critic ensemble; the target critics are a copy.
        config: hyperparameters.
        device: where the networks live.
        generator: source of the actor's sampling noise during updates.
    """

    def __init__(
        self,
        actor: NaiveDRLActor | ResidualDRLActor,
        critics: DRMPCCritic,
        config: SACConfig | None = None,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
    ):
        self.config = config or SACConfig()
        self.device = torch.device(device)
        self.actor = actor.to(self.device)
        self.critics = critics.to(self.device)
        self.target_critics = _frozen_copy(self.critics)
        self.generator = generator or torch.Generator(self.device).manual_seed(0)
        cfg = self.config
        self.actor_optimizer = torch.optim.AdamW(
            _params(self.actor), lr=cfg.actor_lr, weight_decay=cfg.weight_decay, fused=True
        )
        self.critic_optimizer = torch.optim.AdamW(
            _params(self.critics), lr=cfg.critic_lr, weight_decay=cfg.weight_decay, fused=True
        )
        log_t = torch.log(torch.tensor(cfg.init_temperature, device=self.device))
        self.log_temp = nn.Parameter(log_t)
        self.temperature_optimizer = torch.optim.AdamW(
            [self.log_temp],
            lr=cfg.temperature_lr,
            weight_decay=cfg.temperature_weight_decay,
            fused=True,
        )
        self._actor_params = list(self.actor.parameters())
        self._critic_params = list(self.critics.parameters())
        self._target_params = list(self.target_critics.parameters())
        # SAC explores through its own learned std; kept for a uniform learner interface.
        self.exploration_std = 0.0
        self.updates = 0

    def set_data_step(self, data_step: int) -> None:
        """SAC has no exploration schedule; present for a uniform learner interface."""

    def update(self, batch: TorchBatch) -> dict[str, float]:
        """One SAC update on a batch; returns scalar metrics under stable names."""
        cfg = self.config
        s, s_next = prepare_inputs(batch.obs), prepare_inputs(batch.next_obs)
        temp = self.log_temp.detach().exp()

        with torch.no_grad():
            nxt = self.actor(s_next, generator=self.generator)
            q_next = self.target_critics(s_next, nxt.action)  # (E, B)
            v_next = losses.sac_soft_value(q_next[0], q_next[1], nxt.log_prob, temp)
            y = losses.td_target(batch.reward, batch.terminated, v_next, cfg.discount)

        state = self.critics.encode(s)
        q_taken = self.critics.q_values(state, batch.action[:, None]).squeeze(-1)
        critic_loss = losses.mse_critic_loss(q_taken, y)

        out = self.actor(s, generator=self.generator)
        q_pi = self.critics.q_values(state.detach(), out.action[:, None]).squeeze(-1)
        actor_loss = losses.sac_actor_loss(q_pi[0], q_pi[1], out.log_prob, temp)

        self.critic_optimizer.zero_grad(set_to_none=True)
        self.actor_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward(inputs=self._critic_params)
        actor_loss.backward(inputs=self._actor_params)
        self.critic_optimizer.step()
        self.actor_optimizer.step()

        temperature_loss = losses.sac_temperature_loss(
            self.log_temp, out.log_prob, cfg.target_entropy
        )
        self.temperature_optimizer.zero_grad(set_to_none=True)
        temperature_loss.backward()
        self.temperature_optimizer.step()
        losses.polyak_update(self._critic_params, self._target_params, cfg.tau)
        self.updates += 1
        with torch.no_grad():
            return _metrics(
                {
                    "loss/critic": critic_loss,
                    "loss/actor": actor_loss,
                    "loss/temperature": temperature_loss,
                    "q/taken": q_taken.mean(),
                    "q/target": y.mean(),
                    "policy/entropy": -out.log_prob.mean(),
                    "temperature/value": temp,
                }
            )

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume."""
        return {**_components_state(self), "log_temp": self.log_temp.detach().clone()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`."""
        _load_components(self, state)
        with torch.no_grad():
            self.log_temp.copy_(state["log_temp"])
