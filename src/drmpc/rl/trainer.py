"""The training loop: collect one transition, update twice, log, checkpoint (paper Section IV).

One data step: the agent acts on the current state (in DR-MPC w/ OOD the safety pipeline of
Section V may override the action), the environment steps, the *executed* transition goes
into the replay buffer, and the learner performs ``updates_per_step`` DSAC updates. Terminal
events are followed by a soft reset (the task is continuous); the scripted recovery happens
inside the environment and never reaches the buffer.

A run folder holds ``config.json`` (the whole experiment config), ``metrics.jsonl`` and
TensorBoard events, ``checkpoint.pt`` (everything needed to resume: networks, optimisers,
replay buffer, simulator snapshot, random states; written atomically), policy snapshots
``policy_step<N>.pt`` and finally ``final.pt``. A resumed run continues from the checkpoint
and, with the same seed, reproduces the uninterrupted run.

The run's configuration (:class:`~drmpc.rl.config.ExperimentConfig`) lives in
:mod:`drmpc.rl.config`; it is importable from here too, beside the :class:`Trainer` it
configures.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from drmpc.core.config_io import to_dict
from drmpc.core.files import atomic_write_json
from drmpc.env.config import OUTCOMES
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.env.snapshot import restore, snapshot
from drmpc.obs.builder import Observation
from drmpc.policy.acting import Decision
from drmpc.policy.store import save_checkpoint
from drmpc.rl.agents import Agent
from drmpc.rl.buffer import ReplayBuffer
from drmpc.rl.config import ExperimentConfig, TrainConfig
from drmpc.rl.diagnostics import critic_check, horizon_steps
from drmpc.rl.interrupt import TrainingInterruptedError, stop_requests
from drmpc.rl.metrics_log import MetricsLog
from drmpc.rl.rolling import CVMM_COUNTS, DEPART_TOLERANCE, Rolling
from drmpc.rl.setup import (
    build_agent,
    experiment_config,
    random_state,
    restore_random,
    resume_checkpoint,
    saved_config,
    start_run,
)
from drmpc.rl.transitions import stored_action, stored_end
from drmpc.safety.ood import KNNOODDetector
from drmpc.safety.shield import SafetyShield, ShieldOutcome, make_heuristic, threshold_progress
from drmpc.sim.rewards import REWARD_TERMS

EARLY_LOG_STEPS = (10, 50, 100)
"""Data steps with a metrics record before the first ``log_every`` one, so that a new run
shows its pace and first rewards within seconds."""


def env_shield(detector: KNNOODDetector | None, env: PathCrowdEnv) -> SafetyShield:
    """The safety step for ``env``: ``detector`` (``dr-mpc-ood``) with a matching heuristic."""
    c = env.config
    heuristic = None
    if detector is not None:
        heuristic = make_heuristic(
            c.robot, c.crowd.radius, c.termination, env.spec_scenario.corridor_width, c.heuristic
        )
    return SafetyShield(detector, heuristic)


def choose_action(
    agent: Agent, obs: Observation, step: int, total_steps: int, shield: SafetyShield
) -> tuple[np.ndarray, Decision, ShieldOutcome]:
    """The exploring action of one data step, through the safety step (``dr-mpc-ood``).

    Args:
        agent: the acting agent.
        obs: the current state.
        step: the data step (sets the exploration schedule and the OOD threshold's progress).
        total_steps: data steps of the whole run (the threshold schedule's length).
        shield: the safety step; without a detector it passes every action through.

    Returns:
        ``(action, decision, outcome)``: the action to execute, the agent's decision and the
        safety step's outcome (``in_distribution`` is ``None`` without a detector).
    """
    decision = agent.act(obs, explore=True, step=step)
    if shield.active:
        assert decision.embedding is not None, "the dr-mpc-ood agent must return its embedding"
    outcome = shield.step(
        obs, decision.action, decision.embedding, threshold_progress(step, total_steps)
    )
    return outcome.action, decision, outcome


def refit_ood(detector: KNNOODDetector, agent: Agent, buffer: ReplayBuffer) -> None:
    """Rebuild the OOD index from the embeddings of every stored (s, s') pair."""
    n = len(buffer)
    if n == 0:
        return
    s = {k: v[:n] for k, v in buffer.obs.items()}
    s2 = {k: v[:n] for k, v in buffer.next_obs.items()}
    detector.fit(agent.embed(s), agent.embed(s2))


def learn(
    agent: Agent,
    buffer: ReplayBuffer,
    rng: np.random.Generator,
    t: TrainConfig,
    steps_done: int,
    sums: dict[str, float],
) -> int:
    """The updates that follow data step ``steps_done - 1``; returns how many ran.

    None during warm-up (the first ``warmup_steps`` data steps) or while the buffer holds
    fewer than a batch, else ``updates_per_step``. Loss metrics are added to ``sums``.
    """
    if not (steps_done > t.warmup_steps and len(buffer) >= t.batch_size):
        return 0
    for _ in range(t.updates_per_step):
        batch = buffer.sample(t.batch_size, rng)
        m = agent.update(batch)
        for k, v in m.items():
            sums[k] = sums.get(k, 0.0) + float(v)
    return t.updates_per_step


def policy_payload(
    cfg: ExperimentConfig,
    agent: Agent,
    detector: KNNOODDetector | None,
    step: int,
    buffer: ReplayBuffer | None = None,
) -> dict[str, Any]:
    """A policy checkpoint's content (what ``simulate``, ``evaluate`` and the controller load).

    A ``dr-mpc-ood`` policy needs an OOD index to load; before the detector's first refit
    (a run shorter than ``ood.refit_every``) the index is fitted on ``buffer`` for the file
    alone, leaving the training detector as it is.
    """
    payload = {
        "kind": "policy",
        "model": cfg.train.model,
        "step": step,
        "config": to_dict(cfg),
        "actor": agent.policy_state_dict(),
    }
    if detector is not None:
        ood = detector.state_dict()
        if not ood and buffer is not None and len(buffer):
            spare = KNNOODDetector(cfg.ood, cfg.agent.network.fused_dim)
            refit_ood(spare, agent, buffer)
            ood = spare.state_dict()
        payload["ood"] = ood
    return payload


@dataclass
class _Clock:
    """Wall-clock bookkeeping of one :meth:`Trainer.run` call.

    Not part of the checkpoint: a resumed run measures its own pace from its first step.

    Attributes:
        start: when this process's first step began.
        last_record: when the last metrics record was written.
        paced: the data step the window's pace is measured from.
        logged: the data step of the last metrics record (``act/*`` sums average since then).
        env: seconds spent acting and stepping the environment since the last record.
        update: seconds spent in learner updates since the last record.
    """

    start: float
    last_record: float
    paced: int
    logged: int
    env: float = 0.0
    update: float = 0.0


class Trainer:
    """Runs one training job into a folder.

    Args:
        cfg: the experiment configuration.
        out_dir: run folder (created).
        resume: continue from ``out_dir/checkpoint.pt`` (the saved config is used).
        progress: show a progress bar on stderr.
        restart: with ``resume``, start the saved config over from step 0 when the folder has
            no checkpoint yet (otherwise that is an error).
    """

    def __init__(
        self,
        cfg: ExperimentConfig,
        out_dir: str | Path,
        resume: bool = False,
        progress: bool = True,
        restart: bool = False,
    ):
        self.out = Path(out_dir)
        state: dict[str, Any] | None = None
        if resume:
            cfg = experiment_config(saved_config(self.out))
            state = resume_checkpoint(self.out, "training-state")
            if state is None and not restart:
                raise FileNotFoundError(
                    f"cannot resume: {self.out / 'checkpoint.pt'} does not exist (the run "
                    "stopped before its first checkpoint); add --restart to start it over "
                    "from step 0"
                )
        self.start_step = 0 if state is None else int(state["step"])
        setup = start_run(cfg, self.out, state)
        self.cfg = cfg
        t = cfg.train
        self.machine = setup.machine
        #: What differs from the machine that wrote the resumed checkpoint (see
        #: :func:`drmpc.rl.provenance.machine_changes`); empty for a fresh run.
        self.machine_changes = setup.machine_changes
        self.device = setup.device
        self.rng = setup.rng
        self.env = PathCrowdEnv(t.scenario, cfg.env)
        self.agent = build_agent(setup)
        self.buffer = ReplayBuffer(cfg.env.obs, t.buffer_capacity)
        self.use_ood = t.model == "dr-mpc-ood"
        self.detector = (
            KNNOODDetector(cfg.ood, cfg.agent.network.fused_dim) if self.use_ood else None
        )
        self.shield = env_shield(self.detector, self.env)
        self.rolling = Rolling(t.window)
        self.learner_sums: dict[str, float] = {}
        self.learner_count = 0
        self.episode_returns: deque[float] = deque(maxlen=100)
        self.episode_return = 0.0
        #: The data step of the last metrics record (``act/*`` sums are averaged since then).
        self._logged = 0
        self.progress = progress
        self.out.mkdir(parents=True, exist_ok=True)
        if state is None:
            atomic_write_json(self.out / "config.json", to_dict(cfg))
            self.obs, _ = self.env.reset(seed=t.seed)
        else:
            # A reset builds every piece of simulator state; the snapshot then overwrites it.
            self.env.reset(seed=t.seed)
            self._load_state(state)
        self.log = MetricsLog(
            self.out, resume_step=self.start_step if resume else None, tensorboard=t.tensorboard
        )

    # --------------------------------------------------------------- state
    def _state(self, step: int) -> dict[str, Any]:
        return {
            "kind": "training-state",
            "step": step,
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "env": snapshot(self.env),
            "obs": self.obs,
            **random_state(self.rng),
            "detector": self.detector.state_dict() if self.detector is not None else {},
            "rolling": self.rolling.state_dict(),
            "learner_sums": dict(self.learner_sums),
            "learner_count": self.learner_count,
            "episode_returns": list(self.episode_returns),
            "episode_return": self.episode_return,
            "logged": self._logged,
            # The heuristic fallback of dr-mpc-ood may keep memory between steps.
            "shield": snapshot(self.shield.heuristic) if self.shield.heuristic else {},
            "cuda_rng": torch.cuda.get_rng_state_all() if self.device.type == "cuda" else [],
            "machine": self.machine,
        }

    def _load_state(self, s: dict[str, Any]) -> None:
        self.agent.load_state_dict(s["agent"])
        self.buffer.load_state_dict(s["buffer"])
        restore(self.env, s["env"])
        self.obs = s["obs"]
        if self.detector is not None and s["detector"]:
            self.detector.load_state_dict(s["detector"])
        self.rolling.load_state_dict(s["rolling"])
        self.learner_sums = dict(s["learner_sums"])
        self.learner_count = int(s["learner_count"])
        self.episode_returns.extend(s["episode_returns"])
        self.episode_return = float(s["episode_return"])
        # Checkpoints from before these entries were written at metrics records.
        self._logged = int(s.get("logged", self.start_step))
        if self.shield.heuristic is not None and s.get("shield"):
            restore(self.shield.heuristic, s["shield"])
        restore_random(self.rng, s)
        if s.get("cuda_rng") and self.device.type == "cuda":
            torch.cuda.set_rng_state_all(s["cuda_rng"])

    def _policy_payload(self, step: int) -> dict[str, Any]:
        return policy_payload(self.cfg, self.agent, self.detector, step, self.buffer)

    def save(self, step: int, snapshot_policy: bool = True) -> None:
        """Write the resumable checkpoint (and a policy snapshot) for ``step``."""
        save_checkpoint(self.out / "checkpoint.pt", self._state(step))
        if snapshot_policy:
            save_checkpoint(self.out / f"policy_step{step:06d}.pt", self._policy_payload(step))
        self._last_save = time.monotonic()

    # --------------------------------------------------------------- loop
    def _refit_ood(self, step: int) -> None:
        assert self.detector is not None
        refit_ood(self.detector, self.agent, self.buffer)

    def _choose(self, step: int) -> tuple[np.ndarray, Decision, bool | None]:
        """The step's action and decision, and whether CVMM overrode it (``None``: no OOD)."""
        action, decision, out = choose_action(
            self.agent, self.obs, step, self.cfg.train.steps, self.shield
        )
        if out.in_distribution is None:
            return action, decision, None
        self.rolling.in_dist.append(float(out.in_distribution))
        self.rolling.overridden.append(float(out.overridden))
        return action, decision, out.overridden

    def _count_cvmm(self, overridden: bool, decision: Decision, executed: np.ndarray) -> None:
        """After an OOD step: the counterfactual answers of :data:`CVMM_COUNTS`."""
        policy = heuristic = False
        if overridden:
            policy = self.env.counterfactual_human_check(decision.action)[0]
            heuristic = self.env.counterfactual_human_check(executed)[0]
        answers = (policy, heuristic, policy and heuristic)
        for k, v in zip(CVMM_COUNTS, answers, strict=True):
            self.rolling.cvmm[k].append(float(v))

    def _critic_check(self, steps_done: int) -> dict[str, float]:
        """Q against the realised soft return over the last full window (``critic/*``).

        The window ends :func:`~drmpc.rl.diagnostics.horizon_steps` before ``steps_done`` so that
        every scored state has the rewards that make up its return; needs an unwrapped buffer.
        """
        t = self.cfg.train
        if self.learner_count == 0 or len(self.buffer) != steps_done:
            return {}
        h = horizon_steps(self.agent.learner.config.discount)
        return critic_check(
            self.agent,
            self.buffer,
            steps_done - h - t.window,
            steps_done - h,
            self.agent.learner.config.discount,
        )

    def run(self, on_step: Callable[[int, dict[str, float]], None] | None = None) -> Path:
        """Train to ``cfg.train.steps`` data steps; returns the path of ``final.pt``.

        Raises:
            TrainingInterruptedError: on SIGINT or SIGTERM, after checkpointing the current step.
        """
        with stop_requests() as stop:
            return self._run(on_step, stop)

    def _run(
        self, on_step: Callable[[int, dict[str, float]], None] | None, stop: list[int]
    ) -> Path:
        t = self.cfg.train
        self._last_save = time.monotonic()
        bar = self._progress_bar()
        now = time.perf_counter()
        clock = _Clock(start=now, last_record=now, paced=self.start_step, logged=self._logged)
        for step in range(self.start_step, t.steps):
            if self.detector is not None and step % self.cfg.ood.refit_every == 0:
                self._refit_ood(step)
            self._data_step(step, clock)
            steps_done = step + 1
            early = steps_done in EARLY_LOG_STEPS and steps_done < t.log_every
            if steps_done % t.log_every == 0 or steps_done == t.steps or early:
                metrics = self._record(steps_done, clock)
                if bar is not None:
                    bar.set_postfix(_postfix(metrics), refresh=False)
                if on_step is not None:
                    on_step(steps_done, metrics)
            if bar is not None:
                bar.update(1)
            self._checkpoint_or_stop(steps_done, stop, bar)
        if bar is not None:
            bar.close()
        self.save(t.steps)
        final = self.out / "final.pt"
        save_checkpoint(final, self._policy_payload(t.steps))
        self.log.close()
        return final

    def _progress_bar(self) -> Any:
        """A tqdm bar over the run's data steps, or ``None`` without ``progress``."""
        if not self.progress:
            return None
        from tqdm import tqdm

        t = self.cfg.train
        return tqdm(
            total=t.steps, initial=self.start_step, desc=t.model, unit="step", dynamic_ncols=True
        )

    def _data_step(self, step: int, clock: _Clock) -> None:
        """Act, step the environment, store the executed transition, then learn.

        Updates the rolling counts, the episode return and ``self.obs`` (the soft-reset state
        after an episode's end), and adds the step's wall-clock time to ``clock``.
        """
        t = self.cfg.train
        te = time.perf_counter()
        action, decision, overridden = self._choose(step)
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        executed = info["executed_action"]
        a_mpc = np.asarray(self.obs["mpc_actions"][0], dtype=np.float64)
        departed = float(np.abs(executed - a_mpc).max() > DEPART_TOLERANCE)
        self.rolling.departed.append(departed)
        if overridden is not None:
            self._count_cvmm(overridden, decision, executed)
        ended = terminated or truncated
        reset_obs = self.env.reset(options={"soft": True})[0] if ended else None
        s2, term = stored_end(t.episode_ends, terminated, truncated, next_obs, reset_obs)
        self.buffer.add(
            self.obs,
            stored_action(self.agent, action, decision, executed),
            reward,
            s2,
            term,
            executed_action=executed,
            cell=decision.cell,
        )
        self.rolling.outcomes.append(info["outcome"])
        self.rolling.rewards.append(reward)
        for k in REWARD_TERMS:
            self.rolling.terms[k].append(info[f"reward/{k}"])
        self.episode_return += reward
        if reset_obs is not None:
            self.episode_returns.append(self.episode_return)
            self.episode_return = 0.0
            self.obs = reset_obs
        else:
            self.obs = next_obs
        tu = time.perf_counter()
        clock.env += tu - te
        self.learner_count += learn(
            self.agent, self.buffer, self.rng, t, step + 1, self.learner_sums
        )
        clock.update += time.perf_counter() - tu
        for k, v in decision.metrics.items():
            self.learner_sums["act/" + k] = self.learner_sums.get("act/" + k, 0.0) + v

    def _record(self, steps_done: int, clock: _Clock) -> dict[str, float]:
        """Write the metrics record of data step ``steps_done`` and start the next window."""
        metrics = self.rolling.metrics()
        n = max(self.learner_count, 1)
        since = steps_done - clock.logged
        window = steps_done - clock.paced
        for k, v in self.learner_sums.items():
            metrics[k] = v / (since if k.startswith("act/") else n)
        if self.episode_returns:
            metrics["rollout/episode_return_mean"] = float(np.mean(self.episode_returns))
        metrics.update(self._critic_check(steps_done))
        now = time.perf_counter()
        metrics["time/steps_per_second"] = (steps_done - self.start_step) / max(
            now - clock.start, 1e-9
        )
        # The since-start average hides a machine that slows down mid-run; this is the pace
        # of the steps since the last record alone.
        metrics["time/window_steps_per_second"] = window / max(now - clock.last_record, 1e-9)
        clock.last_record, clock.paced, clock.logged = now, steps_done, steps_done
        self._logged = steps_done
        metrics["time/env_ms"] = 1000 * clock.env / window
        metrics["time/update_ms"] = 1000 * clock.update / window
        clock.env = clock.update = 0.0
        self.learner_sums, self.learner_count = {}, 0
        self.log.write(steps_done, metrics)
        return metrics

    def _checkpoint_or_stop(self, steps_done: int, stop: list[int], bar: Any) -> None:
        """After data step ``steps_done``: checkpoint when due, or checkpoint and stop on a signal.

        Raises:
            TrainingInterruptedError: a stop was requested (the checkpoint is written first).
        """
        t = self.cfg.train
        if steps_done < t.steps and stop:
            if bar is not None:
                bar.close()
            self.save(steps_done, snapshot_policy=False)
            self.log.close()
            raise TrainingInterruptedError(steps_done, self.out)
        if steps_done % t.checkpoint_every == 0 and steps_done < t.steps:
            self.save(steps_done)
        elif (
            t.checkpoint_minutes > 0
            and steps_done < t.steps
            and time.monotonic() - self._last_save >= 60.0 * t.checkpoint_minutes
        ):
            self.save(steps_done, snapshot_policy=False)


def _postfix(m: dict[str, float]) -> dict[str, str]:
    ends = sum(m.get(f"outcomes/{o}", 0.0) for o in OUTCOMES)
    out = {
        "R": f"{m.get('rollout/reward_sum', 0.0):.0f}",
        "succ": f"{m.get('outcomes/success', 0.0):.0f}/{ends:.0f}",
        "hum": f"{m.get('outcomes/safety_human', 0.0):.0f}",
    }
    if "policy/alpha_mean" in m:
        out["alpha"] = f"{m['policy/alpha_mean']:.2f}"
    if "ood/in_distribution_fraction" in m:
        out["ID"] = f"{m['ood/in_distribution_fraction']:.2f}"
    out["ms/step"] = f"{m['time/env_ms'] + m['time/update_ms']:.0f}"
    return out
