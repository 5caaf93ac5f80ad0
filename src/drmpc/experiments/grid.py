"""Grids of training runs for the paper's tables (Section VI), resumable and fault tolerant.

A grid is a list of :class:`RunSpec` (a model, a seed, a step budget and config overrides).
:func:`run_grid` lays it out under one root folder::

    root/grid.json                     what the grid is (specs, evaluation, overrides, status)
    root/runs/<name>-seed<k>/          a drmpc train run folder, plus
        eval.json                      fixed seeded evaluation of final.pt
        timing.json                    wall time of training and evaluation (and of
                                       starts discarded for want of a checkpoint); per
                                       start, its steps, seconds and machine
        error.txt                      the one-line error of a failed run (then a traceback)
        reused.json                    where a run copied from another grid came from
    root/baselines/<name>/eval.json    non-learned baselines, evaluated once per grid

Re-running the same grid is always safe: a run with ``final.pt`` and a matching
``eval.json`` is skipped, one with ``checkpoint.pt`` is resumed (bit-exactly, see
:mod:`drmpc.rl.trainer`), anything else starts fresh. A failed run is recorded and the rest
of the grid goes on; running the grid again retries it. A process locks a run folder
(``flock`` on ``.lock``) while it works on it and claims local runs one at a time, as it
starts them, so that several processes on one grid folder share its runs.

A run whose config another grid has already trained and evaluated on the same episodes can
be copied from it instead of trained (``reuse``): Table II's ``base`` row is Table I's
DR-MPC w/ OOD, as in the paper, where both tables show the same numbers for it.

Runs go to local worker processes, or, with ``ray_address``, to a Ray cluster as one remote
task per run. Ray workers never touch the grid folder: each task gets the run folder's files
it needs (``checkpoint.pt`` and the rest to resume, ``final.pt`` to evaluate), works in a
private temporary folder and returns its outputs (config.json, metrics.jsonl, policy
snapshots, final.pt, eval.json, timing.json, error.txt; ``checkpoint.pt`` only when training
did not finish), which this process writes atomically into the grid folder. So the grid
folder need not be on storage shared by the cluster, and nodes need only the ``drmpc``
package installed. The price: a run whose Ray task is interrupted (driver stopped, node
lost) loses the checkpoints of that session, and the next call restarts it from the last
checkpoint that reached the grid folder (from scratch for a run started on Ray).

Every run of a grid is evaluated on the same episodes (the same evaluation seeds, in an
environment with the grid's common reward scales), so that model differences are not hidden
by episode noise and Table II's ablated rewards do not change the disturbance yardstick.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drmpc.threads import AUTO_TORCH_THREADS

if TYPE_CHECKING:
    from drmpc.rl.trainer import ExperimentConfig

TABLE1_MODELS = ("drl", "residual-drl", "dr-mpc", "dr-mpc-ood")
"""Table I's learned models, in the paper's row order."""

TABLE1_BASELINES = ("orca", "heuristic")
"""Non-learned policies evaluated beside Table I (the paper shows ORCA; the heuristic
policy is the safety pipeline's fallback alone, a useful floor for DR-MPC w/ OOD)."""

ABLATIONS: dict[str, tuple[str, ...]] = {
    "no-r_pa": ("path_advancement",),
    "no-r_dev": ("deviation_xy", "deviation_theta"),
    "no-r_goal": ("goal",),
    "no-r_cor-col": ("corridor_collision",),
    "no-r_act": ("actuation",),
    "no-r_hum-col": ("human_collision",),
    "no-r_dist": ("disturbance_speed", "disturbance_heading"),
}
"""Table II's rows: run name -> the ``env.reward`` scales set to 0 (paper Section VI-D)."""

IGNORED_FIELDS = ("train.threads", "train.device", "train.tensorboard")
"""Config fields that do not change a run's results, so an existing run folder that differs
only in them still belongs to the grid."""

EVAL_FILE = "eval.json"
TIMING_FILE = "timing.json"
ERROR_FILE = "error.txt"
GRID_FILE = "grid.json"
REUSED_FILE = "reused.json"
CHECKPOINT_FILE = "checkpoint.pt"
PACE_MIN_FRACTION = 0.1
"""Share of its budget a run must have timed before ``grid_status`` trusts its own pace.

A run's first data steps are collected before any update (the warm-up, and until the buffer
holds a batch), so a run a few hundred steps in looks several times faster than it will be:
a fresh Table II run timed its first 250 steps at 0.07 s each, against about 0.3 s
per step once updating.
"""

Override = tuple[str, Any]


@dataclass(frozen=True)
class RunSpec:
    """One training run of a grid.

    Attributes:
        name: the row it belongs to (``dr-mpc``, ``no-r_pa``, ...); seeds of the same name
            are averaged in the tables.
        model: model kind (:data:`drmpc.rl.trainer.MODELS`).
        seed: training seed.
        steps: data steps.
        overrides: ``(dotted config key, value)`` pairs applied on top of the defaults,
            e.g. ``(("env.reward.goal", 0.0),)``.
    """

    name: str
    model: str
    seed: int
    steps: int
    overrides: tuple[Override, ...] = ()

    @property
    def run_id(self) -> str:
        """The run folder's name, ``<name>-seed<seed>``."""
        return f"{self.name}-seed{self.seed}"


@dataclass(frozen=True)
class RunResult:
    """What happened to one run (or baseline) of a grid.

    Attributes:
        run_id: ``<name>-seed<k>`` for runs, the policy name for baselines.
        name: the table row.
        path: the run (or baseline) folder.
        status: ``trained`` (from scratch), ``resumed`` (from its checkpoint), ``evaluated``
            (training was complete, only the evaluation ran), ``skipped`` (complete),
            ``reused`` (copied from another grid's identical run), ``busy`` (left alone:
            another process is working on it) or ``failed``.
        train_seconds: wall time of this call's training, ``None`` when none ran.
        eval_seconds: wall time of this call's evaluation, ``None`` when none ran.
        error: the one-line error of a failed run.
    """

    run_id: str
    name: str
    path: Path
    status: str
    train_seconds: float | None = None
    eval_seconds: float | None = None
    error: str | None = None


@dataclass(frozen=True)
class GridResult:
    """The outcome of :func:`run_grid`.

    Attributes:
        root: the grid's folder.
        runs: one result per :class:`RunSpec`, in grid order.
        baselines: one result per baseline policy.
    """

    root: Path
    runs: tuple[RunResult, ...]
    baselines: tuple[RunResult, ...]

    @property
    def failed(self) -> tuple[RunResult, ...]:
        """Runs and baselines that raised."""
        return tuple(r for r in (*self.runs, *self.baselines) if r.status == "failed")


# ------------------------------------------------------------------------------- grids
TABLE2_ROWS = ("base", *ABLATIONS)
"""Table II's rows in the paper's order: all rewards, then each ablation."""


def table1_grid(
    seeds: int | Iterable[int], steps: int, models: Iterable[str] | None = None
) -> list[RunSpec]:
    """Table I: the learned models for every seed.

    Args:
        seeds: a number of seeds (``0 .. n-1``) or the seeds themselves.
        steps: data steps per run (paper: 37,500).
        models: a subset of :data:`TABLE1_MODELS` (default all), kept in the paper's order.

    Returns:
        Seed-major specs (every model of seed 0 first), so that an interrupted grid has
        complete rows early.

    Raises:
        ValueError: no seeds, or a model that is not one of Table I's.
    """
    chosen = _select("table1", TABLE1_MODELS, models)
    return [RunSpec(m, m, s, steps) for s in _seeds(seeds) for m in chosen]


def table2_grid(
    seeds: int | Iterable[int], steps: int, rows: Iterable[str] | None = None
) -> list[RunSpec]:
    """Table II: DR-MPC w/ OOD with all rewards (``base``) and with each term removed.

    Args:
        seeds: a number of seeds (``0 .. n-1``) or the seeds themselves.
        steps: data steps per run (paper: 37,500).
        rows: a subset of :data:`TABLE2_ROWS` (default all), kept in the paper's order.

    Raises:
        ValueError: no seeds, or a row that is not one of Table II's.
    """
    chosen = _select("table2", TABLE2_ROWS, rows)
    specs = []
    for s in _seeds(seeds):
        for name in chosen:
            ov = tuple((f"env.reward.{t}", 0.0) for t in ABLATIONS.get(name, ()))
            specs.append(RunSpec(name, "dr-mpc-ood", s, steps, ov))
    return specs


def table_grid(
    table: str, seeds: int | Iterable[int], steps: int, rows: Iterable[str] | None = None
) -> tuple[list[RunSpec], tuple[str, ...]]:
    """The runs and baselines of ``table1`` or ``table2``, or of some of its rows.

    Args:
        table: ``table1`` or ``table2``.
        seeds: a number of seeds (``0 .. n-1``) or the seeds themselves.
        steps: data steps per run.
        rows: row names to run (default all): Table I's models and baselines
            (:data:`TABLE1_BASELINES`), or Table II's :data:`TABLE2_ROWS`.

    Returns:
        The run specs and the baseline policies to evaluate.

    Raises:
        ValueError: an unknown table, no seeds, or a row the table does not have.
    """
    if table == "table2":
        return table2_grid(seeds, steps, rows), ()
    if table != "table1":
        raise ValueError(f"unknown table {table!r}; valid: table1, table2")
    if rows is None:
        return table1_grid(seeds, steps), TABLE1_BASELINES
    wanted = list(rows)
    _select("table1", (*TABLE1_BASELINES, *TABLE1_MODELS), wanted)
    models = [m for m in wanted if m in TABLE1_MODELS]
    baselines = tuple(b for b in TABLE1_BASELINES if b in wanted)
    if not models:
        _seeds(seeds)  # still a usage error, even though no run needs a seed
        return [], baselines
    return table1_grid(seeds, steps, models), baselines


def _select(table: str, valid: Sequence[str], names: Iterable[str] | None) -> tuple[str, ...]:
    if names is None:
        return tuple(valid)
    names = list(names)
    unknown = [n for n in names if n not in valid]
    if unknown or not names:
        what = f"unknown row {unknown[0]!r}" if unknown else "no rows chosen"
        raise ValueError(f"{what} for {table}; valid: {', '.join(valid)}")
    return tuple(v for v in valid if v in names)


def _seeds(seeds: int | Iterable[int]) -> list[int]:
    out = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    if not out:
        raise ValueError("a grid needs at least one seed")
    if min(out) < 0:
        raise ValueError(f"seeds must not be negative, got {min(out)}")
    return out


def spec_config(spec: RunSpec, base_overrides: Mapping[str, Any] | None = None) -> ExperimentConfig:
    """The experiment config of ``spec``: defaults, then ``base_overrides``, then its own."""
    from drmpc.config_io import apply_overrides
    from drmpc.rl.trainer import ExperimentConfig, TrainConfig

    cfg = ExperimentConfig(train=TrainConfig(model=spec.model, steps=spec.steps, seed=spec.seed))
    cfg = apply_overrides(cfg, dict(base_overrides or {}))
    return apply_overrides(cfg, dict(spec.overrides))


# ------------------------------------------------------------------------------- jobs
@dataclass(frozen=True)
class _Job:
    """Everything a worker process needs for one run or baseline (picklable)."""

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
    from drmpc.config_io import from_dict
    from drmpc.rl.io import atomic_write_json
    from drmpc.rl.trainer import ExperimentConfig, Trainer

    (job.path / ERROR_FILE).unlink(missing_ok=True)
    timing_path = job.path / TIMING_FILE
    train_s: float | None = None
    status = {"fresh": "trained", "resume": "resumed"}.get(job.action, "evaluated")
    if job.action == "baseline":
        status = "evaluated"
        policy = job.policy
    else:
        policy = str(job.path / "final.pt")
    if job.action in ("fresh", "resume"):
        old = _read_json(timing_path) or {}
        discarded = float(old.get("discarded_seconds", 0.0))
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
        t = trainer.cfg.train
        _say(job, f"{job.action} at step {trainer.start_step} of {t.steps}")
        start: dict[str, Any] = {"from_step": trainer.start_step, "machine": trainer.machine}
        if trainer.machine_changes:
            start["machine_changes"] = trainer.machine_changes
            _say(
                job,
                "checkpoint written on another machine or software "
                f"({'; '.join(trainer.machine_changes)}): not bit-identical to an "
                "uninterrupted run from here",
            )

        def timing_record(step: int, elapsed: float) -> dict[str, Any]:
            # One entry per start, so a run that spans machines shows where each part ran.
            this = {**start, "to_step": step, "seconds": elapsed}
            return {
                "train_seconds": prior + elapsed,
                "sessions": sessions + 1,
                "step": step,
                **extra,
                "starts": [*starts, this],
            }

        t0 = time.perf_counter()
        report_every = max(t.checkpoint_every, t.log_every)

        def on_step(step: int, m: dict[str, float]) -> None:
            # Written every log record, so the wall time of a killed session still counts.
            atomic_write_json(timing_path, timing_record(step, time.perf_counter() - t0))
            if step % report_every < t.log_every or step == t.steps:
                _say(
                    job,
                    f"step {step}/{t.steps}, reward {m.get('rollout/reward_sum', 0.0):.0f}, "
                    f"{m.get('time/steps_per_second', 0.0):.1f} steps/s",
                )

        trainer.run(on_step=on_step)
        train_s = time.perf_counter() - t0
        atomic_write_json(timing_path, timing_record(t.steps, train_s))
    t0 = time.perf_counter()
    summary = _evaluate(policy, job.eval_env, job.eval_meta)
    eval_s = time.perf_counter() - t0
    # Relative to the run folder, so a grid folder can be moved or shared.
    shown = job.policy if job.action == "baseline" else "final.pt"
    meta = {**job.eval_meta, "policy": shown, "seconds": eval_s}
    atomic_write_json(job.path / EVAL_FILE, {**summary, "evaluation": meta})
    if job.action != "baseline":
        timing = _read_json(timing_path) or {}
        atomic_write_json(timing_path, {**timing, "eval_seconds": eval_s})
    nnt = summary["nnt"]
    _say(
        job,
        f"{status}: SR {summary['sr']:.2f}, SHRR {summary['shrr']:.2f}, "
        f"NNT {'-' if nnt is None else f'{nnt:.2f}'} ({eval_s:.0f} s evaluation)",
    )
    return RunResult(job.run_id, job.name, job.path, status, train_s, eval_s)


def _evaluate(policy: str, env_cfg: dict[str, Any], meta: Mapping[str, Any]) -> dict[str, Any]:
    from drmpc.config_io import from_dict
    from drmpc.eval.runner import run_episodes, summarise_by_scenario
    from drmpc.policies import make_policy
    from drmpc.sim.env import EnvConfig, PathCrowdEnv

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


def _eval_matches(path: Path, meta: Mapping[str, Any]) -> bool:
    data = _read_json(path / EVAL_FILE)
    if data is None:
        return False
    got = data.get("evaluation", {})
    return all(got.get(k) == v for k, v in meta.items())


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
    from drmpc.config_io import from_dict, to_dict
    from drmpc.rl.trainer import ExperimentConfig

    a = _flatten(to_dict(from_dict(ExperimentConfig, dict(saved))))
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
    from drmpc.config_io import to_dict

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
        if _eval_matches(path, eval_meta):
            return None, RunResult(spec.run_id, spec.name, path, "skipped")
        action = "evaluate"
    elif (path / "checkpoint.pt").is_file() and saved is not None:
        action = "resume"
    else:
        action = "fresh"
    job = _Job(
        spec.run_id,
        spec.name,
        path,
        action,
        "",
        wanted if action == "fresh" else None,
        eval_env,
        eval_meta,
        verbose,
    )
    return job, None


def _reward_yardstick(base_overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """The reward scales a grid evaluates every run with (see :func:`_plan_run`)."""
    from drmpc.config_io import to_dict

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
    from drmpc.config_io import to_dict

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


LOCK_FILE = ".lock"
"""In a run (or baseline) folder: locked (``flock``) by the process working on it."""


def _lock_run(path: Path, held: contextlib.ExitStack) -> str | None:
    """Lock ``path`` for the life of ``held``; who holds it, if another process does.

    Returns ``None`` once locked (or where ``fcntl`` does not exist, as on Windows, and so
    nothing is locked), else a description of the owner (``pid N``).
    """
    try:
        import fcntl
    except ImportError:
        return None
    path.mkdir(parents=True, exist_ok=True)
    fd = os.open(path / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        owner = os.pread(fd, 64, 0).decode(errors="replace").strip()
        os.close(fd)
        return f"pid {owner}" if owner.isdigit() else "another process"
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    held.callback(os.close, fd)  # closing the file releases the lock
    return None


def _is_locked(path: Path) -> bool:
    """Whether another process holds ``path``'s lock (read-only: nothing is created)."""
    try:
        import fcntl
    except ImportError:
        return False
    try:
        fd = os.open(path / LOCK_FILE, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def available_cores() -> int:
    """CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _import_ray(address: str) -> Any:
    try:
        import ray
    except ImportError:
        raise RuntimeError(
            f"--ray {address}: Ray is an optional extra that is not installed "
            "(pip install 'drmpc[ray]'); without --ray the grid runs in local processes"
        ) from None
    return ray


def run_grid(
    specs: Sequence[RunSpec],
    root: str | Path,
    workers: int = 1,
    *,
    name: str = "grid",
    eval_episodes: int = 100,
    eval_scenario: str = "paper",
    eval_seed: int = 0,
    baselines: Sequence[str] = (),
    base_overrides: Mapping[str, Any] | None = None,
    ray_address: str | None = None,
    ray_cpus: int = 1,
    reuse: Sequence[str | Path] = (),
    verbose: bool = True,
    on_result: Callable[[RunResult], None] | None = None,
) -> GridResult:
    """Train and evaluate every run of a grid that is not complete yet.

    Args:
        specs: the runs (see :func:`table1_grid`, :func:`table2_grid`).
        root: the grid's folder.
        workers: worker processes (``spawn`` start method), each with
            ``max(1, cores // workers)`` torch threads; ``0`` runs everything in this
            process (with its current torch threads).
        name: the grid's name (``table1``, ``table2``), recorded in ``grid.json``.
        eval_episodes: evaluation episodes per run and baseline.
        eval_scenario: scenario of the evaluation (paper: ``paper``, the four paths).
        eval_seed: base seed of the evaluation episodes, the same for every run.
        baselines: non-learned policies (``orca``, ``heuristic``, ``mpc``) to evaluate once.
        base_overrides: dotted config overrides applied to every run before its own
            (e.g. ``{"train.batch_size": 8}`` to make a small grid fast).
        ray_address: run every job as a Ray task instead of in local processes (then
            ``workers`` is ignored: the cluster's free CPUs set how many run at once). Any
            address ``ray.init`` takes: ``auto`` (the cluster this machine belongs to),
            ``ray://host:10001`` (Ray Client), ``host:6379``, or ``local`` (start a Ray
            instance on this machine for this call). If this process is already connected
            (``ray.init`` was called), that connection is used and left open. See the module
            docstring for where the files go.
        ray_cpus: CPUs each Ray task reserves, and its torch and OpenMP threads.
        reuse: other grid folders whose complete runs may stand in for runs of this grid
            that have not started (see :func:`find_reusable`); a copy is recorded in the
            run's ``reused.json`` and its training time stays the source grid's.
        verbose: progress lines on stderr.
        on_result: called in this process with each run's result as it arrives.

    Returns:
        Each run's and baseline's result; failures are in :attr:`GridResult.failed`.

    Raises:
        ValueError: bad arguments, a run folder that holds a run of another config, or a
            ``reuse`` folder that holds no grid or is this grid's own.
        RuntimeError: ``ray_address`` given, and Ray is not installed or cannot connect.
    """
    from drmpc.config_io import to_dict

    ray = _import_ray(ray_address) if ray_address is not None else None
    if ray_cpus < 1:
        raise ValueError(f"ray_cpus must be at least 1, got {ray_cpus}")
    if workers < 0:
        raise ValueError(f"workers must be at least 0, got {workers}")
    if eval_episodes < 1:
        raise ValueError(f"eval_episodes must be at least 1, got {eval_episodes}")
    ids = [s.run_id for s in specs]
    dupes = sorted({i for i in ids if ids.count(i) > 1})
    if dupes:
        raise ValueError(f"the grid has the run {dupes[0]} twice")
    root = Path(root)
    sources = _reuse_sources(reuse, root)
    eval_meta = _eval_meta(eval_scenario, eval_episodes, eval_seed)
    say: Callable[[str], None] = (
        (lambda m: print(m, file=sys.stderr, flush=True)) if verbose else (lambda m: None)
    )

    jobs: list[_Job] = []
    done: dict[str, RunResult] = {}
    base_env = to_dict(spec_config(RunSpec("base", "dr-mpc", 0, 1), base_overrides).env)
    for b in baselines:
        path = root / "baselines" / b
        if _eval_matches(path, eval_meta):
            done[b] = RunResult(b, b, path, "skipped")
        else:
            jobs.append(_Job(b, b, path, "baseline", b, None, base_env, eval_meta, verbose))
    copies: list[tuple[RunSpec, Path]] = []
    for spec in specs:
        job, result = _plan_run(spec, root, base_overrides, eval_meta, verbose)
        source = None
        if job is not None and job.action == "fresh" and sources:
            source = find_reusable(spec, sources, base_overrides, eval_meta)
        if source is not None:
            copies.append((spec, source))
        elif job is not None:
            jobs.append(job)
        if result is not None:
            done[spec.run_id] = result

    # Connected before anything is written, so that a bad address leaves no grid folder.
    started_ray = bool(jobs) and ray_address is not None and _connect_ray(ray, ray_address)
    with contextlib.ExitStack() as held:
        if started_ray and ray is not None:
            held.callback(ray.shutdown)  # last: after every lock is released

        old = _read_json(root / GRID_FILE) or {}
        if (old.get("runs") or old.get("baselines")) and not _same_grid(
            old, name, eval_meta, base_overrides
        ):
            say(
                f"{name}: {root / GRID_FILE} listed a grid of another name, evaluation or base "
                "overrides; its runs are not in this grid's tables"
            )
        backend = f"ray {ray_address}" if ray_address is not None else f"{workers} local workers"
        write = functools.partial(
            _write_grid_json, root, name, specs, baselines, eval_meta, base_overrides, backend
        )

        def record(r: RunResult) -> None:
            done[r.run_id] = r
            if on_result is not None:
                on_result(r)
            write(done)

        # A run folder is locked while this process works on it, so that a second grid
        # process on the same folder (a command started twice or on another machine, two
        # parts that overlap) leaves a run in training alone instead of resuming it from the
        # same checkpoint beside it. Local jobs are claimed one at a time, just before they
        # start, so that such processes share the grid's runs between them.
        specs_by_id = {s.run_id: s for s in specs}
        releases: dict[str, contextlib.ExitStack] = {}

        def busy(run_id: str, name: str, path: Path, owner: str) -> RunResult:
            error = f"running in another process ({owner})"
            return RunResult(run_id, name, path, "busy", error=error)

        def replan(job: _Job) -> tuple[_Job | None, RunResult | None]:
            if job.action != "baseline":
                spec = specs_by_id[job.run_id]
                return _plan_run(spec, root, base_overrides, eval_meta, verbose)
            if _eval_matches(job.path, eval_meta):
                return None, RunResult(job.run_id, job.name, job.path, "skipped")
            return job, None

        def take(job: _Job) -> _Job | None:
            """Lock ``job``'s folder and plan it again (another process may have moved it on)."""
            stack = contextlib.ExitStack()
            held.callback(stack.close)
            owner = _lock_run(job.path, stack)
            if owner is not None:
                record(busy(job.run_id, job.name, job.path, owner))
                return None
            try:
                fresh, result = replan(job)
            except ValueError as exc:  # another process left a run of another config there
                failed = RunResult(job.run_id, job.name, job.path, "failed", error=_one_line(exc))
                fresh, result = None, failed
            if fresh is None:
                stack.close()
                if result is not None:
                    record(result)
                return None
            releases[job.run_id] = stack
            return fresh

        def finish(r: RunResult) -> None:
            record(r)
            stack = releases.pop(r.run_id, None)
            if stack is not None:
                stack.close()

        kept = []
        for spec, source in copies:
            path = root / "runs" / spec.run_id
            owner = _lock_run(path, held)
            if owner is None:
                kept.append((spec, source))
            else:
                done[spec.run_id] = busy(spec.run_id, spec.name, path, owner)
        for spec, source in kept:
            done[spec.run_id] = _reuse_run(spec, source, root / "runs" / spec.run_id)
            say(f"{name}: {spec.run_id} reused from {source} (same config and evaluation)")
        for r in list(done.values()):
            if on_result is not None:
                on_result(r)
        if ray is not None:  # one driver hands every job to the cluster at once
            taken = [take(j) for j in jobs]
            jobs = [j for j in taken if j is not None]
            free = jobs
        else:  # claimed later; split here for the summary only
            free = [j for j in jobs if not _is_locked(j.path)]
        write(done)
        todo = {j.action for j in free}
        n_busy = sum(r.status == "busy" for r in done.values()) + len(jobs) - len(free)
        say(
            f"{name}: {_count(len(specs), 'run')}, {_count(len(baselines), 'baseline')} "
            f"in {root}; "
            f"{sum(r.status not in ('busy', 'failed') for r in done.values())} complete"
            + (f" ({len(kept)} reused)" if kept else "")
            + f", {len(free)} to do"
            + (f" ({', '.join(sorted(todo))})" if todo else "")
            + (f", {n_busy} running in another process" if n_busy else "")
        )

        if ray is not None and jobs:
            _run_ray(ray, jobs, ray_cpus, finish)
        elif workers == 0:
            for job in jobs:
                claimed = take(job)
                if claimed is not None:
                    finish(_execute(claimed))
        elif jobs:
            _run_pool(jobs, workers, take, finish)
        for r in done.values():
            if r.status == "failed":
                say(f"{name}: {r.run_id} failed: {r.error} (details in {r.path / ERROR_FILE})")
            elif r.status == "busy":
                say(f"{name}: {r.run_id} skipped: {r.error}")
    return GridResult(
        root,
        tuple(done[s.run_id] for s in specs),
        tuple(done[b] for b in baselines),
    )


@dataclass(frozen=True)
class RunStatus:
    """Where one run (or baseline) of a grid stands, read from its folder without changing it.

    Attributes:
        run_id: ``<name>-seed<k>`` for runs, the policy name for baselines.
        state: ``complete`` (trained and evaluated for this grid), ``to evaluate`` (trained,
            no matching evaluation), ``running`` (a grid process is working on it now),
            ``resumable`` (a checkpoint to continue from), ``started`` (training time
            recorded but no checkpoint yet: killed before its first checkpoint, or run by
            a process of an older version that takes no lock), ``not started``, ``failed`` (its last
            attempt raised; ``detail`` says how), ``to reuse`` (another grid holds this
            very run; ``detail`` names it) or ``conflict`` (the folder holds a run of
            another config; ``detail`` names the field).
        step: data steps safely done (the checkpoint's step; ``steps`` once trained).
        logged_step: the last step in ``timing.json`` (ahead of ``step`` while a run is
            training, or where a killed session stopped).
        steps: the run's data budget (0 for baselines).
        train_seconds: training wall time spent so far, killed sessions included.
        remaining_seconds: estimated training time left, at this run's own pace so far or,
            before it has timed :data:`PACE_MIN_FRACTION` of its budget, at the median pace
            of the grid's runs that have (its own when none has); ``None`` when nothing is
            known.
        sr: the evaluation's success rate, when evaluated.
        detail: the error or conflict, one line; for a run copied from another grid,
            ``reused from <folder>``.
        discarded_seconds: training time of earlier starts that were redone from scratch
            (``timing.json``'s ``discarded_seconds``; not in ``train_seconds``).
    """

    run_id: str
    state: str
    step: int
    logged_step: int
    steps: int
    train_seconds: float
    remaining_seconds: float | None
    sr: float | None = None
    detail: str = ""
    discarded_seconds: float = 0.0


def _checkpoint_step(path: Path) -> int:
    import torch

    # mmap: the step is read without loading the replay buffer (tens of MB).
    try:
        data = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        return int(data["step"])
    except Exception:  # unreadable: resuming would fail and say why, status just shows 0
        return 0


def _reuse_sources(reuse: Sequence[str | Path], root: Path) -> list[Path]:
    """The ``reuse`` folders as paths; each must hold a grid, and not be ``root`` itself."""
    sources = [Path(r) for r in reuse]
    for src in sources:
        if not (src / GRID_FILE).is_file():
            raise ValueError(f"reuse folder {src} holds no grid ({GRID_FILE} missing)")
        if root.exists() and src.resolve() == root.resolve():
            raise ValueError(f"reuse folder {src} is this grid's own folder")
    return sources


def grid_status(
    specs: Sequence[RunSpec],
    root: str | Path,
    *,
    eval_episodes: int = 100,
    eval_scenario: str = "paper",
    eval_seed: int = 0,
    baselines: Sequence[str] = (),
    base_overrides: Mapping[str, Any] | None = None,
    reuse: Sequence[str | Path] = (),
) -> list[RunStatus]:
    """What :func:`run_grid` with the same arguments would find, and how long the rest takes.

    Reads only (``config.json``, ``timing.json``, ``eval.json``, ``error.txt`` and the
    checkpoint's step), so it is safe beside a running grid.

    Args:
        specs: the runs.
        root: the grid's folder.
        eval_episodes: as for :func:`run_grid`.
        eval_scenario: as for :func:`run_grid`.
        eval_seed: as for :func:`run_grid`.
        baselines: as for :func:`run_grid`.
        base_overrides: as for :func:`run_grid`.
        reuse: as for :func:`run_grid`: a run that a call with it would copy is
            ``to reuse``, and its ``detail`` names the source.

    Returns:
        One status per baseline, then per run, in grid order.

    Raises:
        ValueError: a ``reuse`` folder that holds no grid or is this grid's own.
    """
    root = Path(root)
    reuse = _reuse_sources(reuse, root)
    meta = _eval_meta(eval_scenario, eval_episodes, eval_seed)
    out: list[RunStatus] = []
    for b in baselines:
        path = root / "baselines" / b
        done = _eval_matches(path, meta)
        sr = (_read_json(path / EVAL_FILE) or {}).get("sr") if done else None
        out.append(RunStatus(b, "complete" if done else "not started", 0, 0, 0, 0.0, None, sr))
    raw: list[tuple[RunSpec, str, int, int, float, float | None, bool, str, float]] = []
    for spec in specs:
        path = root / "runs" / spec.run_id
        timing = _read_json(path / TIMING_FILE) or {}
        seconds = float(timing.get("train_seconds", 0.0))
        discarded = float(timing.get("discarded_seconds", 0.0))
        timed_steps = int(timing.get("step", 0))
        pace = seconds / timed_steps if timed_steps > 0 and seconds > 0 else None
        settled = timed_steps >= PACE_MIN_FRACTION * spec.steps
        try:
            job, _ = _plan_run(spec, root, base_overrides, meta, verbose=False)
        except ValueError as exc:
            raw.append(
                (
                    spec,
                    "conflict",
                    0,
                    timed_steps,
                    seconds,
                    pace,
                    settled,
                    _one_line(exc),
                    discarded,
                )
            )
            continue
        action = "skipped" if job is None else job.action
        if action != "skipped" and _is_locked(path):
            action = "running"
        error = path / ERROR_FILE
        detail = error.read_text().splitlines()[0] if error.is_file() else ""
        if action == "fresh" and reuse:
            source = find_reusable(spec, reuse, base_overrides, meta)
            if source is not None:
                action, detail = "reuse", f"from {source}"
        note = _read_json(path / REUSED_FILE)
        if action == "skipped" and note is not None:
            detail = f"reused from {note.get('source')}"
        if action in ("skipped", "evaluate", "reuse"):
            step = spec.steps
        elif action in ("resume", "running") and (path / CHECKPOINT_FILE).is_file():
            step = _checkpoint_step(path / CHECKPOINT_FILE)
        else:
            step = 0
        state = {
            "skipped": "complete",
            "evaluate": "to evaluate",
            "resume": "resumable",
            "fresh": "started" if timed_steps > 0 else "not started",
            "reuse": "to reuse",
            "running": "running",
        }[action]
        if detail and state not in ("complete", "to reuse", "running"):
            state = "failed"
        raw.append((spec, state, step, timed_steps, seconds, pace, settled, detail, discarded))
    paces = sorted(p for *_, p, ok, _, _ in raw if p is not None and ok)
    typical = paces[len(paces) // 2] if paces else None
    for spec, state, step, logged, seconds, pace, settled, detail, discarded in raw:
        left = spec.steps - step
        rate = pace if pace is not None and (settled or typical is None) else typical
        remaining = 0.0 if left <= 0 else (None if rate is None else left * rate)
        sr = None
        if state == "complete":
            sr = (_read_json(root / "runs" / spec.run_id / EVAL_FILE) or {}).get("sr")
        out.append(
            RunStatus(
                spec.run_id,
                state,
                step,
                logged,
                spec.steps,
                seconds,
                remaining,
                sr,
                detail,
                discarded,
            )
        )
    return out


def _run_pool(
    jobs: list[_Job],
    workers: int,
    take: Callable[[_Job], _Job | None],
    record: Callable[[RunResult], None],
) -> None:
    """Run the jobs in ``workers`` processes, each taken (claimed) only as a worker frees up."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

    n = min(workers, len(jobs))
    # Never more than the auto count: a worker beside other programs collapses otherwise.
    threads = min(max(1, available_cores() // n), AUTO_TORCH_THREADS)
    ctx = multiprocessing.get_context("spawn")
    queue = list(reversed(jobs))

    def died(job: _Job, exc: BaseException) -> None:
        line = f"worker process died: {_one_line(exc)}"
        job.path.mkdir(parents=True, exist_ok=True)
        (job.path / ERROR_FILE).write_text(line + "\n")
        record(RunResult(job.run_id, job.name, job.path, "failed", error=line))

    with ProcessPoolExecutor(
        n, mp_context=ctx, initializer=_init_worker, initargs=(threads,)
    ) as ex:
        running: dict[Future[RunResult], _Job] = {}

        def fill() -> None:
            while queue and len(running) < n:
                job = take(queue.pop())
                if job is None:
                    continue
                try:
                    running[ex.submit(_execute, job)] = job
                except Exception as exc:  # the pool broke: an earlier worker process died
                    died(job, exc)

        fill()
        while running:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                job = running.pop(fut)
                try:
                    record(fut.result())
                except Exception as exc:  # the worker process itself died (killed, out of memory)
                    died(job, exc)
            fill()


# ------------------------------------------------------------------------------- Ray


def _connect_ray(ray: Any, address: str) -> bool:
    """Connect to the cluster at ``address``; whether this call started the connection."""
    if ray.is_initialized():
        return False
    # The dashboard of a throw-away local instance only costs start-up time; a cluster's
    # settings are its own (Ray Client forwards unknown options to the server).
    extra = {"include_dashboard": False} if address == "local" else {}
    _check_reachable(address)
    try:
        ray.init(address=address, **extra)
    except Exception as exc:
        raise RuntimeError(f"--ray {address}: cannot connect to Ray: {_one_line(exc)}") from exc
    return True


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a ``host:port`` (or ``ray://host:port``) that nothing answers at.

    ``ray.init`` retries an unreachable cluster for many minutes before it gives up; a
    mistyped address should be a one-line error at once. ``auto``, ``local`` and anything
    that is not ``host:port`` are left to Ray, which rejects them quickly itself.
    """
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise RuntimeError(
            f"--ray {address}: cannot connect to Ray: nothing answers at {host}:{port} ({reason})"
        ) from exc


def _run_ray(ray: Any, jobs: list[_Job], cpus: int, record: Callable[[RunResult], None]) -> None:
    """Run each job as a Ray task and record the results in the order they finish."""
    # One worker environment for every task, so that OpenMP (faiss, torch) starts with the
    # reserved CPUs; no retries, as a crash is recorded like a failure and re-running the
    # grid retries it from what reached the grid folder.
    task = ray.remote(_ray_execute).options(
        num_cpus=cpus,
        max_retries=0,
        runtime_env={"env_vars": {v: str(cpus) for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}},
    )
    pending: dict[Any, _Job] = {}
    try:
        for job in jobs:
            pending[task.remote(job, _inputs(job), cpus)] = job
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                job = pending.pop(ref)
                try:
                    result, outputs = ray.get(ref)
                except Exception as exc:  # the task died (worker killed, node lost, OOM)
                    line = f"Ray task died: {_one_line(exc)}"
                    job.path.mkdir(parents=True, exist_ok=True)
                    (job.path / ERROR_FILE).write_text(f"{line}\n\n{exc}\n")
                    record(RunResult(job.run_id, job.name, job.path, "failed", error=line))
                    continue
                _write_outputs(job.path, outputs, failed=result.status == "failed")
                record(dataclasses.replace(result, path=job.path))
    finally:
        for ref in pending:  # interrupted: do not leave the cluster training for nobody
            with contextlib.suppress(Exception):  # already finished or gone
                ray.cancel(ref, force=True)


def _inputs(job: _Job) -> dict[str, bytes]:
    """The run folder's files a task needs: all of them to resume or evaluate, none else."""
    if job.action not in ("resume", "evaluate") or not job.path.is_dir():
        return {}
    return {
        str(p.relative_to(job.path)): p.read_bytes()
        for p in sorted(job.path.rglob("*"))
        if p.is_file() and not p.name.startswith(".")
    }


def _ray_execute(
    job: _Job, inputs: Mapping[str, bytes], threads: int
) -> tuple[RunResult, dict[str, bytes]]:
    """A Ray task: run ``job`` in a private folder and return its result and new files."""
    import tempfile

    import torch

    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory(prefix="drmpc-ray-") as tmp:
        work = Path(tmp) / job.path.name
        for rel, data in inputs.items():
            (work / rel).parent.mkdir(parents=True, exist_ok=True)
            (work / rel).write_bytes(data)
        before = {p: p.stat().st_mtime_ns for p in work.rglob("*") if p.is_file()}
        result = _execute(dataclasses.replace(job, path=work))
        finished = (work / "final.pt").is_file()
        outputs = {
            str(p.relative_to(work)): p.read_bytes()
            for p in sorted(work.rglob("*"))
            if p.is_file()
            and before.get(p) != p.stat().st_mtime_ns
            # The checkpoint (replay buffer included: tens of MB) only matters to a run
            # that did not finish.
            and not (finished and p.name == CHECKPOINT_FILE)
        }
    return result, outputs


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


def _same_grid(
    old: Mapping[str, Any],
    name: str,
    eval_meta: Mapping[str, Any],
    base_overrides: Mapping[str, Any] | None,
) -> bool:
    """Whether a ``grid.json`` is of the same grid (so its runs are comparable with ours)."""
    return (
        old.get("name") == name
        and old.get("evaluation") == dict(eval_meta)
        and old.get("base_overrides") == json.loads(json.dumps(dict(base_overrides or {})))
    )


@contextlib.contextmanager
def _waiting_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (waiting for it); nothing without ``fcntl``."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing the file releases the lock


def _write_grid_json(
    root: Path,
    name: str,
    specs: Sequence[RunSpec],
    baselines: Sequence[str],
    eval_meta: Mapping[str, Any],
    base_overrides: Mapping[str, Any] | None,
    backend: str,
    results: Mapping[str, RunResult],
) -> None:
    """Write ``grid.json``: this call's runs, plus those of earlier calls on part of the grid.

    A session may run only some rows or seeds (``--models``, ``--seed-list``); the runs that
    earlier calls recorded in the same folder, for the same grid name, evaluation and base
    overrides, stay listed, so that the tables cover everything done so far. The read and
    the write hold the grid folder's ``.lock``, so that two grid processes on one folder
    never write over each other's news.
    """
    from drmpc.rl.io import atomic_write_json

    root.mkdir(parents=True, exist_ok=True)
    with _waiting_lock(root / LOCK_FILE):
        old = _read_json(root / GRID_FILE) or {}
        same = _same_grid(old, name, eval_meta, base_overrides)
        before = {r.get("run_id"): r for r in old.get("runs", [])} if same else {}
        old_bases = {b.get("name"): b for b in old.get("baselines", [])} if same else {}

        def status(key: str) -> dict[str, Any]:
            r = results.get(key)
            if r is not None and r.status == "busy":
                # The process running it records its status; keep what it wrote.
                kept = before.get(key, {})
                theirs = {k: kept[k] for k in ("status", "error") if k in kept}
                return theirs or {"status": "pending"}
            if r is None:
                return {"status": "pending"}
            kept = before.get(key, {}) or old_bases.get(key, {})
            if r.status == "skipped" and kept.get("status") not in (None, "pending", "failed"):
                # Found complete: keep how it was completed, so a re-run changes nothing.
                return {"status": kept["status"]}
            out: dict[str, Any] = {"status": r.status}
            if r.error is not None:
                out["error"] = r.error
            return out

        runs = [
            {
                "run_id": s.run_id,
                "name": s.name,
                "model": s.model,
                "seed": s.seed,
                "steps": s.steps,
                "overrides": [list(o) for o in s.overrides],
                "path": f"runs/{s.run_id}",
                **status(s.run_id),
            }
            for s in specs
        ]
        bases = [{"name": b, "path": f"baselines/{b}", **status(b)} for b in baselines]
        if same:
            ids = {r["run_id"] for r in runs}
            runs = [r for r in old.get("runs", []) if r.get("run_id") not in ids] + runs
            names = set(baselines)
            bases = [b for b in old.get("baselines", []) if b.get("name") not in names] + bases
            order = {n: i for i, n in enumerate((*TABLE1_MODELS, *TABLE2_ROWS))}
            if all(r.get("name") in order for r in runs):
                # Seed-major and in the paper's row order, however the parts were run.
                runs.sort(key=lambda r: (r.get("seed", 0), order[r["name"]]))
            b_order = {n: i for i, n in enumerate(TABLE1_BASELINES)}
            bases.sort(key=lambda b: b_order.get(str(b.get("name")), len(b_order)))
        new = {
            "name": name,
            "runs": runs,
            "baselines": bases,
            "seeds": sorted({int(r["seed"]) for r in runs if "seed" in r}),
            "evaluation": dict(eval_meta),
            "base_overrides": dict(base_overrides or {}),
            "backend": backend,
        }
        volatile = ("updated", "backend")  # how the last call ran, not what the grid holds
        if {k: v for k, v in old.items() if k not in volatile} == json.loads(
            json.dumps({k: v for k, v in new.items() if k not in volatile})
        ):
            return  # nothing changed: leave the file (and its time stamp) as it is
        atomic_write_json(
            root / GRID_FILE, {**new, "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        )
