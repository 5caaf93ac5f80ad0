"""One run of a grid as a job: plan it (fresh, resume, skip, reuse), train it, evaluate it."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from drmpc.rl.trainer import Trainer
from drmpc.experiments.grid.spec import (
    CHECKPOINT_FILE,
    ERROR_FILE,
    EVAL_FILE,
    GRID_FILE,
    IGNORED_FIELDS,
    REUSED_FILE,
    TIMING_FILE,
    RunResult,
    RunSpec,
    spec_config,
)


@dataclass(frozen=True, kw_only=True)
class _Job:
    """Everything a worker process needs for one run or baseline (picklable).

    Keyword-only: nine fields, several of one type, are too many to pass by position.
    """

    run_id: str
    name: str
    path: Path
    action: str  # "fresh", "resume", "evaluate" (runs) or "baseline"
    policy: str  # baseline policy name; runs evaluate path / "final.pt"
    config: dict[str, Any] | None  # the run's config (fresh runs only)
    eval_env: dict[str, Any]  # EnvConfig of the evaluation, as a dict
    eval_meta: dict[str, Any]  # scenario, episodes, seed
    verbose: bool


def _say(job: _Job, msg: str) -> None:
    if job.verbose:
        print(f"[{job.run_id}] {msg}", file=sys.stderr, flush=True)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _init_worker(threads: int) -> None:
    # Set before torch or faiss is imported in this fresh process, so that their OpenMP pools
    # (faiss refits the OOD index with every core otherwise) share the cores between workers.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    import torch

    torch.set_num_threads(threads)


def _execute(job: _Job) -> RunResult:
    """Train (if needed) and evaluate one job; never raises for an ordinary error."""
    try:
        return _execute_unchecked(job)
    except Exception as exc:
        line = _one_line(exc)
        detail = "".join(traceback.format_exception(exc))
        job.path.mkdir(parents=True, exist_ok=True)
        (job.path / ERROR_FILE).write_text(f"{line}\n\n{detail}")
        _say(job, f"failed: {line}")
        return RunResult(job.run_id, job.name, job.path, "failed", error=line)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    first = text.splitlines()[0] if text else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def _execute_unchecked(job: _Job) -> RunResult:
    """Train ``job`` if it is fresh or resumed, then evaluate it; raises what goes wrong."""
    (job.path / ERROR_FILE).unlink(missing_ok=True)
    train_s: float | None = None
    status = {"fresh": "trained", "resume": "resumed"}.get(job.action, "evaluated")
    if job.action == "baseline":
        status = "evaluated"
        policy = job.policy
    else:
        policy = str(job.path / "final.pt")
    if job.action in ("fresh", "resume"):
        train_s = _train(job)
    return _evaluate_job(job, policy, status, train_s)


@dataclass(frozen=True)
class _Timing:
    """What ``timing.json`` keeps of a run's earlier starts, and this start's beginning."""

    prior: float  # training seconds of the earlier starts continued by this one
    sessions: int
    starts: list[dict[str, Any]]
    extra: dict[str, Any]  # discarded_seconds, when any
    start: dict[str, Any]  # this start: from_step, machine (and machine_changes)

    def record(self, step: int, elapsed: float) -> dict[str, Any]:
        """``timing.json`` once this start has reached ``step`` after ``elapsed`` seconds."""
        # One entry per start, so a run that spans machines shows where each part ran.
        this = {**self.start, "to_step": step, "seconds": elapsed}
        return {
            "train_seconds": self.prior + elapsed,
            "sessions": self.sessions + 1,
            "step": step,
            **self.extra,
            "starts": [*self.starts, this],
        }


def _train(job: _Job) -> float:
    """Train a fresh or resumed job, keeping ``timing.json`` current; its wall time."""
    from drmpc.core.files import atomic_write_json

    timing_path = job.path / TIMING_FILE
    trainer, timing = _start_training(job)
    t = trainer.cfg.train
    t0 = time.perf_counter()
    report_every = max(t.checkpoint_every, t.log_every)

    def on_step(step: int, m: dict[str, float]) -> None:
        # Written every log record, so the wall time of a killed session still counts.
        atomic_write_json(timing_path, timing.record(step, time.perf_counter() - t0))
        if step % report_every < t.log_every or step == t.steps:
            _say(
                job,
                f"step {step}/{t.steps}, reward {m.get('rollout/reward_sum', 0.0):.0f}, "
                f"{m.get('time/steps_per_second', 0.0):.1f} steps/s",
            )

    trainer.run(on_step=on_step)
    train_s = time.perf_counter() - t0
    atomic_write_json(timing_path, timing.record(t.steps, train_s))
    return train_s


def _start_training(job: _Job) -> tuple[Trainer, _Timing]:
    """The trainer of a fresh or resumed job, and its timing so far (from ``timing.json``)."""
    from drmpc.core.config_io import from_dict
    from drmpc.rl.trainer import ExperimentConfig, Trainer

    old = _read_json(job.path / TIMING_FILE) or {}
    discarded = float(old.get("discarded_seconds", 0.0))
    starts: list[dict[str, Any]]
    if job.action == "fresh":
        assert job.config is not None
        trainer = Trainer(from_dict(ExperimentConfig, job.config), job.path, progress=False)
        # Time spent on a start whose checkpoint never came (killed before the first
        # one, or lost with a checkout that kept only committed files) is compute the
        # table still cost; it is kept apart so the run's own time stays its own.
        discarded += float(old.get("train_seconds", 0.0))
        prior, sessions, starts = 0.0, 0, []
    else:
        trainer = Trainer(ExperimentConfig(), job.path, resume=True, progress=False)
        prior, sessions = float(old.get("train_seconds", 0.0)), int(old.get("sessions", 0))
        starts = list(old.get("starts", []))
    extra: dict[str, Any] = {"discarded_seconds": discarded} if discarded > 0 else {}
    _say(job, f"{job.action} at step {trainer.start_step} of {trainer.cfg.train.steps}")
    start: dict[str, Any] = {"from_step": trainer.start_step, "machine": trainer.machine}
    if trainer.machine_changes:
        start["machine_changes"] = trainer.machine_changes
        _say(
            job,
            "checkpoint written on another machine or software "
            f"({'; '.join(trainer.machine_changes)}): not bit-identical to an "
            "uninterrupted run from here",
        )
    return trainer, _Timing(prior, sessions, starts, extra, start)


def _evaluate_job(job: _Job, policy: str, status: str, train_s: float | None) -> RunResult:
    """Evaluate ``policy`` for ``job``, write ``eval.json`` (and the time) and say the scores."""
    from drmpc.core.files import atomic_write_json
    from drmpc.rl.provenance import machine_info

    timing_path = job.path / TIMING_FILE
    t0 = time.perf_counter()
    summary = _evaluate(policy, job.eval_env, job.eval_meta)
    eval_s = time.perf_counter() - t0
    # The machine that evaluated, beside the time it took: the results pages' compute
    # section shows both (a run's ``timing.json``; a baseline has only its ``eval.json``).
    machine = machine_info()
    # Relative to the run folder, so a grid folder can be moved or shared.
    shown = job.policy if job.action == "baseline" else "final.pt"
    meta = {**job.eval_meta, "policy": shown, "seconds": eval_s, "env": job.eval_env}
    if job.action == "baseline":
        meta["machine"] = machine
    atomic_write_json(job.path / EVAL_FILE, {**summary, "evaluation": meta})
    if job.action != "baseline":
        timing = _read_json(timing_path) or {}
        atomic_write_json(timing_path, {**timing, "eval_seconds": eval_s, "eval_machine": machine})
    nnt = summary["nnt"]
    _say(
        job,
        f"{status}: SR {summary['sr']:.2f}, SHRR {summary['shrr']:.2f}, "
        f"NNT {'-' if nnt is None else f'{nnt:.2f}'} ({eval_s:.0f} s evaluation)",
    )
    return RunResult(job.run_id, job.name, job.path, status, train_s, eval_s)


def _evaluate(policy: str, env_cfg: dict[str, Any], meta: Mapping[str, Any]) -> dict[str, Any]:
    from drmpc.core.config_io import from_dict
    from drmpc.env.config import EnvConfig
    from drmpc.env.crowd_env import PathCrowdEnv
    from drmpc.eval.policies import make_policy
    from drmpc.eval.runner import run_episodes, summarise_by_scenario

    env = PathCrowdEnv(meta["scenario"], from_dict(EnvConfig, env_cfg))
    pol = make_policy(policy, env)
    records = run_episodes(env, pol, int(meta["episodes"]), int(meta["seed"]))
    return summarise_by_scenario(records)


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _eval_meta(scenario: str, episodes: int, seed: int) -> dict[str, Any]:
    """What an ``eval.json`` must record to count as this grid's evaluation."""
    return {"scenario": scenario, "episodes": episodes, "seed": seed}


def _eval_matches(
    path: Path, meta: Mapping[str, Any], env: Mapping[str, Any] | None = None
) -> bool:
    data = _read_json(path / EVAL_FILE)
    if data is None:
        return False
    got = data.get("evaluation", {})
    # Evaluations written before the summary had the episode return are redone, so that
    # every row of a table has its Return; those written before the evaluation recorded its
    # environment are kept as they are.
    same_env = env is None or "env" not in got or _flatten(got["env"]) == _flatten(env)
    return "return" in data and same_env and all(got.get(k) == v for k, v in meta.items())


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{key}."))
        else:
            out[key] = v
    return out


def _config_diff(saved: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    """Dotted fields whose values differ, after normalising both through the dataclasses."""
    from drmpc.core.config_io import from_dict, to_dict
    from drmpc.rl.config import ExperimentConfig

    a = _flatten(to_dict(from_dict(ExperimentConfig, dict(saved), saved=True)))
    b = _flatten(to_dict(from_dict(ExperimentConfig, dict(wanted))))
    return sorted(
        k for k in a.keys() | b.keys() if k not in IGNORED_FIELDS and a.get(k) != b.get(k)
    )


def _plan_run(
    spec: RunSpec,
    root: Path,
    base_overrides: Mapping[str, Any] | None,
    eval_meta: dict[str, Any],
    verbose: bool,
) -> tuple[_Job | None, RunResult | None]:
    """The job ``spec`` needs, or its result when it is already complete.

    Raises:
        ValueError: the run folder holds a run with another config (which resuming or
            skipping would silently mix into this grid).
    """
    from drmpc.core.config_io import to_dict

    path = root / "runs" / spec.run_id
    cfg = spec_config(spec, base_overrides)
    wanted = to_dict(cfg)
    saved = _read_json(path / "config.json")
    has_state = (path / "final.pt").is_file() or (path / "checkpoint.pt").is_file()
    if saved is not None and has_state:
        try:
            diff = _config_diff(saved, wanted)
        except ValueError as exc:
            raise ValueError(f"{path}/config.json is unreadable: {exc}") from exc
        if diff:
            f = diff[0]
            raise ValueError(
                f"{path} holds a run with a different config ({f}: "
                f"{_flatten(saved).get(f)!r} there, {_flatten(wanted).get(f)!r} here); "
                "use another --out or remove that folder"
            )
    # The evaluation environment is the run's own (the policy must see the states it was
    # trained on) with the grid's common rewards (the yardstick of the disturbance metric).
    base_env = to_dict(spec_config(dataclasses.replace(spec, overrides=()), base_overrides).env)
    eval_env = {**wanted["env"], "reward": base_env["reward"]}
    if (path / "final.pt").is_file():
        if _eval_matches(path, eval_meta, eval_env):
            return None, RunResult(spec.run_id, spec.name, path, "skipped")
        action = "evaluate"
    elif (path / "checkpoint.pt").is_file() and saved is not None:
        action = "resume"
    else:
        action = "fresh"
    job = _Job(
        run_id=spec.run_id,
        name=spec.name,
        path=path,
        action=action,
        policy="",
        config=wanted if action == "fresh" else None,
        eval_env=eval_env,
        eval_meta=eval_meta,
        verbose=verbose,
    )
    return job, None


def _reward_yardstick(base_overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """The reward scales a grid evaluates every run with (see :func:`_plan_run`)."""
    from drmpc.core.config_io import to_dict

    base = spec_config(RunSpec("base", "dr-mpc", 0, 1), base_overrides)
    return dict(to_dict(base.env)["reward"])


def find_reusable(
    spec: RunSpec,
    sources: Sequence[str | Path],
    base_overrides: Mapping[str, Any] | None = None,
    eval_meta: Mapping[str, Any] | None = None,
) -> Path | None:
    """A complete run of another grid that is exactly the run ``spec`` asks for.

    A run qualifies when its config equals ``spec``'s (up to :data:`IGNORED_FIELDS`), it
    has ``final.pt``, its ``eval.json`` is of the same episodes, and its grid scores the
    disturbance with the same reward scales, so that its evaluation is the one this grid
    would compute.

    Args:
        spec: the run wanted.
        sources: grid folders to search (each with ``grid.json`` and ``runs/``), in order.
        base_overrides: this grid's base overrides.
        eval_meta: this grid's evaluation (default: 100 episodes of ``paper``, seed 0).

    Returns:
        The first qualifying run folder, or ``None``.
    """
    from drmpc.core.config_io import to_dict

    meta = dict(eval_meta or _eval_meta("paper", 100, 0))
    wanted = to_dict(spec_config(spec, base_overrides))
    yardstick = _reward_yardstick(base_overrides)
    for src in map(Path, sources):
        grid = _read_json(src / GRID_FILE)
        if grid is None or not (src / "runs").is_dir():
            continue
        try:
            if _reward_yardstick(grid.get("base_overrides") or {}) != yardstick:
                continue
        except (ValueError, TypeError):  # a grid.json this version cannot read
            continue
        for run in sorted((src / "runs").iterdir()):
            saved = _read_json(run / "config.json")
            if saved is None or not (run / "final.pt").is_file():
                continue
            if not _eval_matches(run, meta) or (run / REUSED_FILE).is_file():
                continue  # a copy's original is found in its own grid
            try:
                if _config_diff(saved, wanted):
                    continue
            except ValueError:
                continue
            return run
    return None


_NOT_COPIED = (CHECKPOINT_FILE, ERROR_FILE, REUSED_FILE)


def _reuse_run(spec: RunSpec, source: Path, path: Path) -> RunResult:
    """Copy a complete run's outputs into ``path`` (the completing files last)."""
    outputs = {
        str(p.relative_to(source)): p.read_bytes()
        for p in sorted(source.rglob("*"))
        if p.is_file()
        and not p.name.startswith(".")
        and p.name not in _NOT_COPIED
        # Intermediate snapshots are local state, as in the grid they come from.
        and not (p.name.startswith("policy_step") and p.suffix == ".pt")
    }
    source_grid = _read_json(source.parent.parent / GRID_FILE) or {}
    note = {"source": str(source), "grid": source_grid.get("name"), "run_id": source.name}
    outputs[REUSED_FILE] = (json.dumps(note, indent=2) + "\n").encode()
    _write_outputs(path, outputs, failed=False)
    return RunResult(spec.run_id, spec.name, path, "reused")


def _checkpoint_step(path: Path) -> int:
    import torch

    # mmap: the step is read without loading the replay buffer (tens of MB).
    try:
        data = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        return int(data["step"])
    except Exception:  # unreadable: resuming would fail and say why, status just shows 0
        return 0


def _write_outputs(path: Path, outputs: Mapping[str, bytes], failed: bool) -> None:
    """Write a task's files into the run folder, each atomically, the completing ones last.

    ``final.pt`` and then ``eval.json`` go last, so that a driver stopped half way leaves a
    run that the next call evaluates or trains again, never one that looks complete.
    """
    last = {"final.pt": 1, EVAL_FILE: 2}
    for rel in sorted(outputs, key=lambda r: (last.get(r, 0), r)):
        _write_bytes_atomic(path / rel, outputs[rel])
    if not failed:
        (path / ERROR_FILE).unlink(missing_ok=True)


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
