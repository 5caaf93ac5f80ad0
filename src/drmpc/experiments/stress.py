"""The stress benchmark: a set of policies on every stress scenario, into one table.

``drmpc experiment stress`` evaluates each policy on ``paper`` (the reference) and on every
scenario of :data:`~drmpc.scenario.spec.STRESS_SCENARIOS` (people standing on the path,
crowds that do not give way as ORCA's do, recorded pedestrians, a dense crowd, a narrow
corridor), all on the same seeded episodes, and writes :mod:`drmpc.experiments.stress_table`'s
Markdown, CSV and JSON. Layout of the output folder::

    <out>/evals/<policy key>/<scenario>/eval.json   one policy on one scenario
    <out>/stress.md, stress.csv, stress.json        the table

A policy is a built-in (:data:`BUILTIN_ROWS`: ``mpc``, ``heuristic`` with the default
``commit`` rule, ``heuristic-nearest`` with the paper's rule, ``orca``) or a checkpoint. The
checkpoints of one training grid's row (``.../<grid>/runs/<name>-seed<k>/final.pt``) form one
table row, averaged over their seeds. Re-running is idempotent: an ``eval.json`` whose
recorded evaluation (scenario, episodes, seed, policy, config overrides, checkpoint digest)
matches is kept, anything else is evaluated again.

Every policy runs in the package's default environment (the paper's settings) with the
scenario's crowd, so a learned policy meets the stress scenarios as deployed, its
``dr-mpc-ood`` fallback following ``--env.heuristic.rule`` (``commit`` by default).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from drmpc.scenario.spec import STRESS_SCENARIOS

STRESS_FILE = "stress"
"""Prefix of the table files in the output folder."""

EVAL_FILE = "eval.json"

TABLE_SCENARIOS: tuple[str, ...] = ("paper", *STRESS_SCENARIOS)
"""The table's scenarios: the paper's task as the reference, then the stress set."""

BUILTIN_ROWS: dict[str, tuple[str, tuple[tuple[str, Any], ...]]] = {
    "mpc": ("mpc", ()),
    "heuristic": ("heuristic", ()),
    "heuristic-nearest": ("heuristic", (("heuristic.rule", "nearest"),)),
    "orca": ("orca", ()),
}
"""Built-in rows: row name -> (the ``make_policy`` name, ``EnvConfig`` overrides)."""

DEFAULT_CHECKPOINTS: tuple[str, ...] = (
    "results/table1/runs/dr-mpc-ood-seed0/final.pt",
    "results/table1/runs/dr-mpc-ood-seed1/final.pt",
    "results/table1/runs/dr-mpc-ood-seed2/final.pt",
    "results/table1/runs/dr-mpc-seed0/final.pt",
    "results/mixture/runs/dr-mpc-ood-seed0/final.pt",
    "results/mixture/runs/dr-mpc-ood-seed1/final.pt",
    "results/mixture/runs/dr-mpc-ood-seed2/final.pt",
)
"""Checkpoints in the default set when present: Table I's DR-MPC w/ OOD (3 seeds) and
DR-MPC (seed 0), and DR-MPC w/ OOD trained on the crowd mixture (``drmpc experiment
mixture``) once trained."""

_SEED = re.compile(r"^(?P<name>.+)-seed(?P<seed>\d+)$")


@dataclass(frozen=True)
class StressPolicy:
    """One policy of the benchmark.

    Attributes:
        row: the table row (a built-in name, or ``<run name> (<grid>)`` for a checkpoint of
            a grid's run); the seeds of one row are averaged.
        key: its folder under ``evals/`` (unique per policy).
        policy: the ``make_policy`` name or the checkpoint's path.
        overrides: ``EnvConfig`` fields set for it (``heuristic.rule`` for
            ``heuristic-nearest``).
        seed: the training seed of a checkpoint, ``None`` for a built-in.
    """

    row: str
    key: str
    policy: str
    overrides: tuple[tuple[str, Any], ...] = ()
    seed: int | None = None

    @property
    def is_checkpoint(self) -> bool:
        """Whether the policy is a checkpoint file."""
        return self.policy not in {name for name, _ in BUILTIN_ROWS.values()}


def default_policies() -> list[str]:
    """The default ``--policies``: the built-ins and the :data:`DEFAULT_CHECKPOINTS` present."""
    return [*BUILTIN_ROWS, *(c for c in DEFAULT_CHECKPOINTS if Path(c).is_file())]


def _split_overrides(text: str) -> tuple[str, tuple[tuple[str, Any], ...]]:
    """``POLICY[:FIELD=VALUE;...]`` -> the policy and its ``EnvConfig`` overrides."""
    import yaml

    head, sep, tail = text.rpartition(":")
    if not sep or "=" not in tail:
        return text, ()
    pairs = []
    for item in tail.split(";"):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"--policies: {item!r} in {text!r} is not FIELD=VALUE")
        pairs.append((key.strip(), yaml.safe_load(value.strip())))
    return head, tuple(pairs)


def parse_policy(text: str) -> StressPolicy:
    """A ``--policies`` item: a built-in row name or a checkpoint path.

    ``EnvConfig`` overrides may follow a colon: ``final.pt:heuristic.rule=nearest``.

    Raises:
        ValueError: neither a built-in name nor an existing file, or a bad override (one
            line naming it).
    """
    from drmpc.core.config_io import apply_overrides
    from drmpc.env.config import EnvConfig

    base, extra = _split_overrides(text)
    if extra:
        try:
            apply_overrides(EnvConfig(), dict(extra))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"--policies: {text!r}: {exc}") from None
        p = parse_policy(base)
        tag = ";".join(f"{k}={v}" for k, v in extra)
        slug = re.sub(r"[^A-Za-z0-9._-]+", "-", f"{p.key}-{tag}").strip("-")
        row = f"{p.row[:-1]}, {tag})" if p.row.endswith(")") else f"{p.row} ({tag})"
        return StressPolicy(row, slug, p.policy, (*p.overrides, *extra), p.seed)
    if text in BUILTIN_ROWS:
        name, overrides = BUILTIN_ROWS[text]
        return StressPolicy(text, text, name, overrides)
    path = Path(text)
    if not path.is_file():
        raise ValueError(
            f"--policies: {text!r} is neither a built-in policy ({', '.join(BUILTIN_ROWS)}) "
            "nor a checkpoint file"
        )
    run = path.parent.name
    m = _SEED.match(run)
    name, seed = (m["name"], int(m["seed"])) if m else (path.stem, None)
    grid = path.parent.parent.parent.name if path.parent.parent.name == "runs" else ""
    row = f"{name} ({grid})" if grid else name
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", f"{grid}-{run}" if grid else f"{run}-{path.stem}")
    return StressPolicy(row, slug.strip("-"), str(path), (), seed)


def parse_policies(items: Sequence[str]) -> list[StressPolicy]:
    """Parse ``--policies`` items; keys must be distinct.

    Raises:
        ValueError: an unknown policy, or two items that name the same policy.
    """
    out = [parse_policy(t) for t in items]
    keys = [p.key for p in out]
    dup = next((k for k in keys if keys.count(k) > 1), None)
    if dup is not None:
        raise ValueError(f"--policies names {dup!r} twice")
    return out


def parse_scenarios(items: Sequence[str] | None) -> list[str]:
    """``--scenarios`` (default :data:`TABLE_SCENARIOS`); each must load.

    Raises:
        ValueError: a scenario that does not load (the scenario error's one line).
    """
    from drmpc.scenario.spec import load_scenario

    chosen = list(items) if items else list(TABLE_SCENARIOS)
    for s in chosen:
        load_scenario(s)
    if len(set(chosen)) != len(chosen):
        raise ValueError("--scenarios names a scenario twice")
    return chosen


def _digest(path: str) -> str:
    st = Path(path).stat()
    return _digest_cached(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=64)
def _digest_cached(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def eval_meta(policy: StressPolicy, scenario: str, episodes: int, seed: int) -> dict[str, Any]:
    """What an ``eval.json`` records, and must match to be kept."""
    return {
        "scenario": scenario,
        "episodes": episodes,
        "seed": seed,
        "policy": policy.policy,
        "overrides": {k: v for k, v in policy.overrides},
        "checkpoint_sha256": _digest(policy.policy) if policy.is_checkpoint else None,
    }


def eval_path(out: Path, policy: StressPolicy, scenario: str) -> Path:
    """``<out>/evals/<key>/<scenario>/eval.json`` (a scenario file goes by its stem)."""
    folder = Path(scenario).stem if scenario.endswith((".yaml", ".yml")) else scenario
    return out / "evals" / policy.key / folder / EVAL_FILE


def read_eval(path: Path, meta: dict[str, Any]) -> dict[str, Any] | None:
    """The stored evaluation if its metadata matches ``meta``, else ``None``."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("evaluation") != meta:
        return None
    return data


def evaluate(policy: StressPolicy, scenario: str, episodes: int, seed: int) -> dict[str, Any]:
    """Run one policy on one scenario: the summary plus each episode's outcome.

    Returns:
        :func:`~drmpc.eval.runner.summarise` of the episodes, with ``episode_outcomes``:
        ``[outcome, nnt, human_raise]`` per episode (for the intervals across episodes).
    """
    from drmpc.core.config_io import apply_overrides
    from drmpc.env.config import EnvConfig
    from drmpc.env.crowd_env import PathCrowdEnv
    from drmpc.eval.policies import make_policy
    from drmpc.eval.runner import run_episodes, summarise

    env = PathCrowdEnv(scenario, apply_overrides(EnvConfig(), dict(policy.overrides)))
    records = run_episodes(env, make_policy(policy.policy, env), episodes, seed)
    out = summarise(records)
    out["episode_outcomes"] = [[r.outcome, r.nnt, r.human_raise] for r in records]
    return out


@dataclass(frozen=True, kw_only=True)
class _Job:
    policy: StressPolicy
    scenario: str
    episodes: int
    seed: int
    path: Path
    meta: dict[str, Any] = field(hash=False)


def _run_job(job: _Job) -> tuple[str, str, float]:
    import time

    from drmpc.core.files import atomic_write_json
    from drmpc.rl.provenance import machine_info

    t0 = time.perf_counter()
    summary = evaluate(job.policy, job.scenario, job.episodes, job.seed)
    seconds = time.perf_counter() - t0
    job.path.parent.mkdir(parents=True, exist_ok=True)
    # Outside ``evaluation``, which must match to keep the file: the machine is a record of
    # where the time was spent (the results pages' compute section), not part of the result.
    record = {**summary, "seconds": seconds, "machine": machine_info(), "evaluation": job.meta}
    atomic_write_json(job.path, record)
    return job.policy.key, job.scenario, float(summary["sr"])


def _init_worker() -> None:
    import os

    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


@dataclass(frozen=True)
class StressStatus:
    """Which evaluations of a benchmark are done.

    Attributes:
        done: ``(policy key, scenario)`` pairs with a matching ``eval.json``.
        missing: the pairs still to evaluate.
    """

    done: tuple[tuple[str, str], ...]
    missing: tuple[tuple[str, str], ...]


def _jobs(
    out: Path, policies: Sequence[StressPolicy], scenarios: Sequence[str], episodes: int, seed: int
) -> tuple[list[_Job], list[tuple[str, str]]]:
    todo, done = [], []
    for p in policies:
        for s in scenarios:
            meta = eval_meta(p, s, episodes, seed)
            path = eval_path(out, p, s)
            if read_eval(path, meta) is not None:
                done.append((p.key, s))
            else:
                todo.append(
                    _Job(policy=p, scenario=s, episodes=episodes, seed=seed, path=path, meta=meta)
                )
    return todo, done


def stress_status(
    out: str | Path,
    policies: Sequence[StressPolicy],
    scenarios: Sequence[str],
    episodes: int,
    seed: int = 0,
) -> StressStatus:
    """The benchmark's state in ``out``, read without changing anything."""
    todo, done = _jobs(Path(out), policies, scenarios, episodes, seed)
    return StressStatus(tuple(done), tuple((j.policy.key, j.scenario) for j in todo))


def run_stress(
    out: str | Path,
    policies: Sequence[StressPolicy],
    scenarios: Sequence[str],
    episodes: int,
    seed: int = 0,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
) -> int:
    """Evaluate every policy on every scenario not done yet; returns the number evaluated.

    Args:
        out: the output folder.
        policies: the policies (:func:`parse_policies`).
        scenarios: the scenarios (:func:`parse_scenarios`).
        episodes: episodes per policy and scenario.
        seed: base seed of the evaluation episodes (the same episodes for every policy).
        workers: evaluations at once in worker processes (``<= 1``: in this process).
        progress: receives a line per finished evaluation.
    """
    root = Path(out)
    todo, _ = _jobs(root, policies, scenarios, episodes, seed)
    say = progress or (lambda _msg: None)
    if workers <= 1 or len(todo) <= 1:
        for i, job in enumerate(todo, 1):
            key, scen, sr = _run_job(job)
            say(f"[{i}/{len(todo)}] {key} on {scen}: SR {sr:.2f}")
        return len(todo)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker) as pool:
        futures = [pool.submit(_run_job, job) for job in todo]
        for i, fut in enumerate(as_completed(futures), 1):
            key, scen, sr = fut.result()
            say(f"[{i}/{len(todo)}] {key} on {scen}: SR {sr:.2f}")
    return len(todo)
