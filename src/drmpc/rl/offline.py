"""Training from recorded experience (``drmpc train --from-log``).

A robot that ran the controller leaves MCAP experience logs (:mod:`drmpc.runtime.experience_log`)
whose ``/drmpc/transition`` messages are (s, a, r, s') tuples. :class:`OfflineTrainer` loads
every transition of one or more logs into a replay buffer and runs DSAC (or SAC) updates on
it, with the paper's ratio of two updates per transition by default, so the same learner that
trains online learns from what the robot actually experienced (paper Section VII trains on
real transitions). No simulator is involved.

The stored action is the executed one, as in online training: DR-MPC and naive DRL learn
from it directly; residual DRL learns from the correction ``a - a_MPC`` (clipped to its
residual bounds), the correction that reproduces the executed action.

A run folder holds ``config.json`` (with the logs and the update budget under
``"offline"``), ``metrics.jsonl`` (and TensorBoard events), ``checkpoint.pt`` every
``train.checkpoint_every`` updates (networks, optimisers, random state; the buffer is rebuilt
from the logs, which are checked to be unchanged by their size and transition count) and
``final.pt``, a policy checkpoint like online training's. For ``dr-mpc-ood`` the OOD index of
``final.pt`` is fitted on the buffer's embeddings under the final actor.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drmpc.core.config_io import to_dict
from drmpc.core.files import atomic_write_json
from drmpc.policy.store import save_checkpoint
from drmpc.rl.buffer import ReplayBuffer
from drmpc.rl.config import ExperimentConfig
from drmpc.rl.metrics_log import MetricsLog
from drmpc.rl.setup import (
    build_agent,
    experiment_config,
    random_state,
    restore_random,
    resume_checkpoint,
    saved_config,
    start_run,
)
from drmpc.rl.validate import InvalidTransitionError, check_transition, transition_limits
from drmpc.runtime.experience_log import load_transitions, read_metadata
from drmpc.safety.ood import KNNOODDetector

STATE_KIND = "offline-training-state"


def _log_record(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    return [{"path": str(p), "bytes": Path(p).stat().st_size} for p in paths]


def check_log_observations(path: str | Path, cfg: ExperimentConfig) -> None:
    """Reject a log recorded with another observation layout than ``cfg``'s.

    Uses the ``obs`` entry of the log's metadata when present (written by ``drmpc simulate
    --log``); the shapes of each transition are checked on loading regardless.

    Raises:
        ValueError: the layouts differ (the differing field is named).
    """
    meta = read_metadata(path)
    if "obs" not in meta:
        return
    try:
        logged = json.loads(meta["obs"])
    except json.JSONDecodeError as exc:
        raise ValueError(f"experience log {path}: metadata field obs is not JSON") from exc
    want = to_dict(cfg.env.obs)
    for key in ("history", "nodes_behind", "nodes_ahead", "max_humans", "mpc_actions"):
        if key in logged and logged[key] != want[key]:
            raise ValueError(
                f"experience log {path} was recorded with obs.{key} = {logged[key]!r}, "
                f"the run uses {want[key]!r} (set --env.obs.{key} to match)"
            )


def fill_buffer(
    paths: Sequence[str | Path], cfg: ExperimentConfig, agent_kind: str
) -> ReplayBuffer:
    """A replay buffer holding every transition of the logs, in order.

    Raises:
        ValueError: no transitions, more than ``train.buffer_capacity``, or a transition
            whose arrays do not fit the observation layout or hold non-finite or physically
            impossible values (:mod:`drmpc.rl.validate`; file, index, field and range named).
    """
    limits = transition_limits(cfg)
    transitions = []
    for p in paths:
        check_log_observations(p, cfg)
        for i, tr in enumerate(load_transitions(p)):
            try:
                # The logged action is the executed one (the residual is derived below).
                check_transition(
                    limits, tr.obs, None, tr.reward, tr.next_obs, tr.terminated,
                    executed_action=tr.action, cell=tr.cell,
                    info={f"reward/{k}": v for k, v in tr.reward_terms.items()},
                )  # fmt: skip
            except InvalidTransitionError as exc:
                raise ValueError(f"experience log {p}, transition {i}: {exc}") from None
            transitions.append(tr)
    if not transitions:
        raise ValueError(
            f"no transitions in {', '.join(map(str, paths))} (record them with "
            "ExperienceLogWriter.log_transition or drmpc simulate --log)"
        )
    if len(transitions) > cfg.train.buffer_capacity:
        raise ValueError(
            f"the logs hold {len(transitions)} transitions, more than "
            f"train.buffer_capacity = {cfg.train.buffer_capacity}"
        )
    buf = ReplayBuffer(cfg.env.obs, cfg.train.buffer_capacity)
    r = cfg.agent.residual
    for tr in transitions:
        learner_action = tr.action
        if agent_kind == "residual-drl":
            # The residual range is open at its ends for the tanh-Gaussian's log-prob.
            lim = np.array([r.v_range, r.w_range], dtype=np.float32) * (1 - 1e-4)
            correction = tr.action - tr.obs["mpc_actions"][0]
            learner_action = np.clip(correction, -lim, lim).astype(np.float32)
        buf.add(
            tr.obs,
            learner_action,
            tr.reward,
            tr.next_obs,
            tr.terminated,
            executed_action=tr.action,
            cell=tr.cell,
        )
    return buf


class OfflineTrainer:
    """Trains a model on logged transitions only.

    Args:
        cfg: the experiment configuration (``train.model``, ``train.seed``,
            ``train.batch_size``, ``train.updates_per_step``, ``train.log_every``,
            ``train.checkpoint_every``, ``train.device``, ``train.threads``, ``agent``,
            ``ood`` and ``env.obs``/``env.robot`` are used; the simulator settings are not).
        logs: the MCAP experience logs.
        out_dir: run folder (created).
        updates: gradient updates to run; ``None`` gives ``train.updates_per_step`` per
            logged transition (paper: two updates per transition).
        resume: continue from ``out_dir/checkpoint.pt`` (the saved config and logs are used).
        progress: show a progress bar on stderr.
    """

    def __init__(
        self,
        cfg: ExperimentConfig,
        logs: Sequence[str | Path],
        out_dir: str | Path,
        updates: int | None = None,
        resume: bool = False,
        progress: bool = True,
    ):
        self.out = Path(out_dir)
        state: dict[str, Any] | None = None
        if resume:
            saved = saved_config(self.out)
            offline = saved.pop("offline", None)
            if not isinstance(offline, dict):
                raise ValueError(
                    f"{self.out / 'config.json'} is not the config of an offline (--from-log) run"
                )
            cfg = experiment_config(saved)
            logs = [r["path"] for r in offline["logs"]]
            if _log_record(logs) != offline["logs"]:
                raise ValueError(f"the experience logs of {self.out} changed since the run began")
            updates = int(offline["updates"])
            state = resume_checkpoint(self.out, STATE_KIND)
        setup = start_run(cfg, self.out, state)
        for p in logs:
            if not Path(p).is_file():
                raise FileNotFoundError(f"experience log {p} does not exist")
        self.cfg = cfg
        self.logs = [str(p) for p in logs]
        t = cfg.train
        self.machine = setup.machine
        #: What differs from the machine that wrote the resumed checkpoint; empty when fresh.
        self.machine_changes = setup.machine_changes
        self.rng = setup.rng
        self.device = setup.device
        self.buffer = fill_buffer(self.logs, cfg, t.model)
        self.updates = t.updates_per_step * len(self.buffer) if updates is None else int(updates)
        if self.updates < 1:
            raise ValueError(f"the number of updates must be at least 1, got {self.updates}")
        self.agent = build_agent(setup)
        self.updates_done = 0
        self.progress = progress
        self.out.mkdir(parents=True, exist_ok=True)
        if state is None:
            atomic_write_json(
                self.out / "config.json",
                {
                    **to_dict(cfg),
                    "offline": {"logs": _log_record(self.logs), "updates": self.updates},
                },
            )
        else:
            self.agent.load_state_dict(state["agent"])
            self.updates_done = int(state["updates_done"])
            restore_random(self.rng, state)
        self.log = MetricsLog(
            self.out,
            resume_step=self.updates_done if state is not None else None,
            tensorboard=t.tensorboard,
        )

    def _save(self) -> None:
        save_checkpoint(
            self.out / "checkpoint.pt",
            {
                "kind": STATE_KIND,
                "updates_done": self.updates_done,
                "agent": self.agent.state_dict(),
                **random_state(self.rng),
                "machine": self.machine,
            },
        )

    def run(self) -> Path:
        """Run the remaining updates; returns the path of ``final.pt``."""
        t = self.cfg.train
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(
                total=self.updates,
                initial=self.updates_done,
                desc=f"{t.model} offline",
                unit="update",
            )
        sums: dict[str, float] = {}
        count = 0
        t0 = time.perf_counter()
        while self.updates_done < self.updates:
            batch = self.buffer.sample(t.batch_size, self.rng)
            for k, v in self.agent.update(batch).items():
                sums[k] = sums.get(k, 0.0) + float(v)
            count += 1
            self.updates_done += 1
            if self.updates_done % t.log_every == 0 or self.updates_done == self.updates:
                metrics = {k: v / count for k, v in sums.items()}
                metrics["time/update_ms"] = 1000 * (time.perf_counter() - t0) / count
                metrics["offline/transitions"] = float(len(self.buffer))
                self.log.write(self.updates_done, metrics)
                sums, count, t0 = {}, 0, time.perf_counter()
            if self.updates_done % t.checkpoint_every == 0 and self.updates_done < self.updates:
                self._save()
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
        self._save()
        payload: dict[str, Any] = {
            "kind": "policy",
            "model": t.model,
            "step": self.updates_done,
            "config": to_dict(self.cfg),
            "actor": self.agent.policy_state_dict(),
        }
        if t.model == "dr-mpc-ood":
            detector = KNNOODDetector(self.cfg.ood, self.cfg.agent.network.fused_dim)
            n = len(self.buffer)
            s = {k: v[:n] for k, v in self.buffer.obs.items()}
            s2 = {k: v[:n] for k, v in self.buffer.next_obs.items()}
            detector.fit(self.agent.embed(s), self.agent.embed(s2))
            payload["ood"] = detector.state_dict()
        final = self.out / "final.pt"
        save_checkpoint(final, payload)
        self.log.close()
        return final
