"""Reference training curves: a fixed policy run through the training loop's task.

A learned run is judged against the policies it starts from (``mpc``) and falls back on
(``heuristic``), measured the same way: the same continuous task with soft resets, the same
seed (hence the same crowd at the start), the same rolling windows and reward terms as
``metrics.jsonl`` of ``drmpc train``. The curve figure draws these as reference lines.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drmpc.core.config_io import to_dict
from drmpc.core.files import atomic_write_json
from drmpc.env.config import EnvConfig
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.eval.policies import make_policy
from drmpc.rl.rolling import DEPART_TOLERANCE, Rolling
from drmpc.sim.rewards import REWARD_TERMS

REFERENCE_POLICIES = ("mpc", "heuristic")
"""Policies :func:`reference_curve` runs (the start and the fallback of DR-MPC)."""


def reference_curve(
    policy: str,
    steps: int,
    seed: int = 0,
    scenario: str = "paper",
    env_config: EnvConfig | None = None,
    window: int = 500,
    log_every: int = 250,
    on_record: Callable[[dict[str, float]], None] | None = None,
) -> list[dict[str, float]]:
    """Run ``policy`` for ``steps`` data steps of the training task; one record per log.

    Args:
        policy: ``mpc`` or ``heuristic`` (any name :func:`drmpc.eval.policies.make_policy` knows).
        steps: data steps.
        seed: the training seed to pair with (``env.reset(seed=seed)`` as the trainer does).
        scenario: the training scenario.
        env_config: the simulator configuration (the run's ``env`` config).
        window: steps of the rolling sums (as ``train.window``).
        log_every: steps between records (as ``train.log_every``).
        on_record: receives each record as it is made.

    Returns:
        Records with ``step`` and the trainer's ``rollout/*``, ``reward/*`` and
        ``outcomes/*`` keys.
    """
    if steps < 1 or window < 1 or log_every < 1:
        raise ValueError("steps, window and log_every must be at least 1")
    env = PathCrowdEnv(scenario, env_config or EnvConfig())
    pol = make_policy(policy, env)
    rolling = Rolling(window)
    obs, _ = env.reset(seed=seed)
    pol.reset()
    records: list[dict[str, float]] = []
    for step in range(steps):
        action = pol.act(obs, env)
        a_mpc = np.asarray(obs["mpc_actions"][0], dtype=np.float64)
        obs_next, reward, terminated, truncated, info = env.step(action)
        executed = info["executed_action"]
        rolling.departed.append(float(np.abs(executed - a_mpc).max() > DEPART_TOLERANCE))
        rolling.outcomes.append(info["outcome"])
        rolling.rewards.append(reward)
        for k in REWARD_TERMS:
            rolling.terms[k].append(info[f"reward/{k}"])
        if terminated or truncated:
            obs, _ = env.reset(options={"soft": True})
            pol.reset()
        else:
            obs = obs_next
        done = step + 1
        if done % log_every == 0 or done == steps:
            rec: dict[str, float] = {"step": float(done), **rolling.metrics()}
            records.append(rec)
            if on_record is not None:
                on_record(rec)
    return records


def write_reference_curve(
    path: str | Path, policy: str, records: list[dict[str, float]], **meta: Any
) -> None:
    """Save a curve as JSON (``{"policy", "records", **meta}``), atomically."""
    atomic_write_json(Path(path), {"policy": policy, **meta, "records": records})


def reference_levels(
    run_dirs: Sequence[str | Path],
    policies: Sequence[str] = REFERENCE_POLICIES,
    steps: int = 10_000,
    cache: str | Path | None = None,
    run_missing: bool = True,
) -> dict[str, float]:
    """Mean reward per window of each policy in the training task of ``run_dirs``.

    Each run's own configuration (environment, scenario, seed, window) is replayed with the
    fixed policy for ``steps`` data steps (at most the run's own length); the level is the
    mean over complete windows and over the runs (the levels the curve figure draws beside
    the learned runs).

    Args:
        run_dirs: training run folders.
        policies: the fixed policies.
        steps: data steps of each reference run.
        cache: a JSON file keeping each (policy, seed, task) level, so that redrawing a
            figure does not run the references again.
        run_missing: run the references that ``cache`` lacks (and write it). ``False``:
            only read it, and leave out a policy that it lacks for any run (a figure drawn
            from committed files alone, as ``drmpc report`` draws them).
    """
    from drmpc.core.config_io import from_dict
    from drmpc.rl.config import ExperimentConfig

    configs = []
    for d in run_dirs:
        path = Path(d) / "config.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist")
        configs.append(from_dict(ExperimentConfig, json.loads(path.read_text()), saved=True))
    cache_path = Path(cache) if cache is not None else None
    seen: dict[str, float] = {}
    if cache_path is not None and cache_path.is_file():
        try:
            seen = {str(k): float(v) for k, v in json.loads(cache_path.read_text()).items()}
        except (ValueError, AttributeError):
            seen = {}  # unreadable: recompute
    out: dict[str, float] = {}
    for pol in policies:
        levels = []
        for cfg in configs:
            t = cfg.train
            n = max(min(steps, t.steps), t.window)
            task = hashlib.sha1(
                (json.dumps(to_dict(cfg.env), sort_keys=True) + t.scenario).encode()
            ).hexdigest()[:12]
            key = f"{pol}|seed {t.seed}|{n} steps|window {t.window}|task {task}"
            if key not in seen:
                if not run_missing:
                    break
                recs = reference_curve(pol, n, t.seed, t.scenario, cfg.env, t.window, t.window)
                windows = [r["rollout/reward_sum"] for r in recs if int(r["step"]) % t.window == 0]
                seen[key] = float(np.mean(windows))
            levels.append(seen[key])
        else:
            out[pol] = float(np.mean(levels))
    if cache_path is not None and run_missing:
        atomic_write_json(cache_path, seen)
    return out
