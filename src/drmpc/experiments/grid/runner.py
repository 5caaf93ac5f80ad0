"""``run_grid``: lay out a grid, hand its jobs to a back end, record grid.json."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    pass
from drmpc.experiments.grid.backends import _connect_ray, _import_ray, _run_pool, _run_ray
from drmpc.experiments.grid.jobs import (
    _count,
    _eval_matches,
    _eval_meta,
    _execute,
    _Job,
    _one_line,
    _plan_run,
    _read_json,
    _reuse_run,
    find_reusable,
)
from drmpc.experiments.grid.locks import _is_locked, _lock_run, _waiting_lock
from drmpc.experiments.grid.spec import (
    ERROR_FILE,
    GRID_FILE,
    LOCK_FILE,
    TABLE1_BASELINES,
    TABLE1_MODELS,
    TABLE2_ROWS,
    GridResult,
    RunResult,
    RunSpec,
    spec_config,
)
from drmpc.experiments.grid.status import _reuse_sources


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
    ray = _import_ray(ray_address) if ray_address is not None else None
    _check_arguments(specs, workers, eval_episodes, ray_cpus)
    root = Path(root)
    sources = _reuse_sources(reuse, root)
    eval_meta = _eval_meta(eval_scenario, eval_episodes, eval_seed)
    jobs, done, copies = _plan_grid(
        specs, root, baselines, base_overrides, eval_meta, sources, verbose
    )
    # Connected before anything is written, so that a bad address leaves no grid folder.
    started_ray = bool(jobs) and ray_address is not None and _connect_ray(ray, ray_address)
    backend = f"ray {ray_address}" if ray_address is not None else f"{workers} local workers"
    with contextlib.ExitStack() as held:
        if started_ray and ray is not None:
            held.callback(ray.shutdown)  # last: after every lock is released
        call = _GridCall(
            root, name, specs, baselines, eval_meta, base_overrides, backend, verbose,
            on_result, held, done,
        )  # fmt: skip
        call.run(jobs, copies, ray, ray_cpus, workers)
    return GridResult(
        root,
        tuple(done[s.run_id] for s in specs),
        tuple(done[b] for b in baselines),
    )


def _check_arguments(
    specs: Sequence[RunSpec], workers: int, eval_episodes: int, ray_cpus: int
) -> None:
    """Raise ``ValueError`` for a bad count or a run that the grid lists twice."""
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


def _plan_grid(
    specs: Sequence[RunSpec],
    root: Path,
    baselines: Sequence[str],
    base_overrides: Mapping[str, Any] | None,
    eval_meta: dict[str, Any],
    sources: Sequence[Path],
    verbose: bool,
) -> tuple[list[_Job], dict[str, RunResult], list[tuple[RunSpec, Path]]]:
    """Sort the baselines and runs, from their folders, into jobs, results and copies.

    Returns the jobs to run (baselines first), the results of those already complete (or
    of a run folder that cannot be used), and the runs to copy from a ``sources`` grid.
    Reads only: nothing is locked or written.
    """
    from drmpc.core.config_io import to_dict

    jobs: list[_Job] = []
    done: dict[str, RunResult] = {}
    base_env = to_dict(spec_config(RunSpec("base", "dr-mpc", 0, 1), base_overrides).env)
    for b in baselines:
        path = root / "baselines" / b
        if _eval_matches(path, eval_meta, base_env):
            done[b] = RunResult(b, b, path, "skipped")
        else:
            baseline = _Job(
                run_id=b,
                name=b,
                path=path,
                action="baseline",
                policy=b,
                config=None,
                eval_env=base_env,
                eval_meta=eval_meta,
                verbose=verbose,
            )
            jobs.append(baseline)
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
    return jobs, done, copies


def _busy(run_id: str, name: str, path: Path, owner: str) -> RunResult:
    """The result of a run left alone because ``owner`` (another process) holds its lock."""
    error = f"running in another process ({owner})"
    return RunResult(run_id, name, path, "busy", error=error)


@dataclass
class _GridCall:
    """One :func:`run_grid` call once planned: its results so far and the run locks it holds.

    A run folder is locked while this process works on it, so that a second grid process
    on the same folder (a command started twice or on another machine, two parts that
    overlap) leaves a run in training alone instead of resuming it from the same
    checkpoint beside it. Local jobs are claimed one at a time, just before they start, so
    that such processes share the grid's runs between them.
    """

    root: Path
    name: str
    specs: Sequence[RunSpec]
    baselines: Sequence[str]
    eval_meta: dict[str, Any]
    base_overrides: Mapping[str, Any] | None
    backend: str
    verbose: bool
    on_result: Callable[[RunResult], None] | None
    held: contextlib.ExitStack
    done: dict[str, RunResult]
    releases: dict[str, contextlib.ExitStack] = field(default_factory=dict)
    specs_by_id: dict[str, RunSpec] = field(init=False)

    def __post_init__(self) -> None:
        self.specs_by_id = {s.run_id: s for s in self.specs}

    def say(self, message: str) -> None:
        """A progress line on stderr, when verbose."""
        if self.verbose:
            print(message, file=sys.stderr, flush=True)

    def write(self) -> None:
        """Record the results so far in ``grid.json``."""
        _write_grid_json(
            self.root, self.name, self.specs, self.baselines, self.eval_meta,
            self.base_overrides, self.backend, self.done,
        )  # fmt: skip

    def record(self, r: RunResult) -> None:
        """Keep ``r``, hand it to ``on_result`` and record it in ``grid.json``."""
        self.done[r.run_id] = r
        if self.on_result is not None:
            self.on_result(r)
        self.write()

    def replan(self, job: _Job) -> tuple[_Job | None, RunResult | None]:
        """Plan ``job`` again from its folder as it is now, as :func:`_plan_grid` did."""
        if job.action != "baseline":
            spec = self.specs_by_id[job.run_id]
            return _plan_run(spec, self.root, self.base_overrides, self.eval_meta, self.verbose)
        if _eval_matches(job.path, self.eval_meta, job.eval_env):
            return None, RunResult(job.run_id, job.name, job.path, "skipped")
        return job, None

    def take(self, job: _Job) -> _Job | None:
        """Lock ``job``'s folder and plan it again (another process may have moved it on)."""
        stack = contextlib.ExitStack()
        self.held.callback(stack.close)
        owner = _lock_run(job.path, stack)
        if owner is not None:
            self.record(_busy(job.run_id, job.name, job.path, owner))
            return None
        try:
            fresh, result = self.replan(job)
        except ValueError as exc:  # another process left a run of another config there
            failed = RunResult(job.run_id, job.name, job.path, "failed", error=_one_line(exc))
            fresh, result = None, failed
        if fresh is None:
            stack.close()
            if result is not None:
                self.record(result)
            return None
        self.releases[job.run_id] = stack
        return fresh

    def finish(self, r: RunResult) -> None:
        """Record a job's result and release its run folder."""
        self.record(r)
        stack = self.releases.pop(r.run_id, None)
        if stack is not None:
            stack.close()

    def run(
        self,
        jobs: list[_Job],
        copies: Sequence[tuple[RunSpec, Path]],
        ray: Any,
        ray_cpus: int,
        workers: int,
    ) -> None:
        """Copy the reusable runs, claim (Ray) or count the jobs, run them and report."""
        self.warn_other_grid()
        n_reused = self.copy_runs(copies)
        for r in list(self.done.values()):
            if self.on_result is not None:
                self.on_result(r)
        if ray is not None:  # one driver hands every job to the cluster at once
            taken = [self.take(j) for j in jobs]
            jobs = [j for j in taken if j is not None]
            free = jobs
        else:  # claimed later; split here for the summary only
            free = [j for j in jobs if not _is_locked(j.path)]
        self.write()
        self.say(self.summary(free, len(jobs) - len(free), n_reused))
        self.execute(jobs, ray, ray_cpus, workers)
        self.report()

    def execute(self, jobs: list[_Job], ray: Any, ray_cpus: int, workers: int) -> None:
        """Run the jobs: as Ray tasks, in this process (``workers == 0``) or in a pool."""
        if ray is not None and jobs:
            _run_ray(ray, jobs, ray_cpus, self.finish)
        elif workers == 0:
            for job in jobs:
                claimed = self.take(job)
                if claimed is not None:
                    self.finish(_execute(claimed))
        elif jobs:
            _run_pool(jobs, workers, self.take, self.finish)

    def report(self) -> None:
        """Say which runs failed and which another process held."""
        for r in self.done.values():
            if r.status == "failed":
                self.say(
                    f"{self.name}: {r.run_id} failed: {r.error} (details in {r.path / ERROR_FILE})"
                )
            elif r.status == "busy":
                self.say(f"{self.name}: {r.run_id} skipped: {r.error}")

    def warn_other_grid(self) -> None:
        """Say so when ``grid.json`` lists another grid, whose runs our tables leave out."""
        old = _read_json(self.root / GRID_FILE) or {}
        if (old.get("runs") or old.get("baselines")) and not _same_grid(
            old, self.name, self.eval_meta, self.base_overrides
        ):
            self.say(
                f"{self.name}: {self.root / GRID_FILE} listed a grid of another name, "
                "evaluation or base overrides; its runs are not in this grid's tables"
            )

    def copy_runs(self, copies: Sequence[tuple[RunSpec, Path]]) -> int:
        """Lock the run folders of ``copies`` and copy the runs; how many were copied.

        The locks stay held to the end of the call; a folder another process holds is
        recorded as busy and left alone.
        """
        kept = []
        for spec, source in copies:
            path = self.root / "runs" / spec.run_id
            owner = _lock_run(path, self.held)
            if owner is None:
                kept.append((spec, source))
            else:
                self.done[spec.run_id] = _busy(spec.run_id, spec.name, path, owner)
        for spec, source in kept:
            self.done[spec.run_id] = _reuse_run(spec, source, self.root / "runs" / spec.run_id)
            self.say(
                f"{self.name}: {spec.run_id} reused from {source} (same config and evaluation)"
            )
        return len(kept)

    def summary(self, free: Sequence[_Job], n_locked: int, n_reused: int) -> str:
        """The progress line before the jobs start: what is complete, to do and busy."""
        done = self.done
        todo = {j.action for j in free}
        n_busy = sum(r.status == "busy" for r in done.values()) + n_locked
        return (
            f"{self.name}: {_count(len(self.specs), 'run')}, "
            f"{_count(len(self.baselines), 'baseline')} in {self.root}; "
            f"{sum(r.status not in ('busy', 'failed') for r in done.values())} complete"
            + (f" ({n_reused} reused)" if n_reused else "")
            + f", {len(free)} to do"
            + (f" ({', '.join(sorted(todo))})" if todo else "")
            + (f", {n_busy} running in another process" if n_busy else "")
        )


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
    from drmpc.core.files import atomic_write_json

    root.mkdir(parents=True, exist_ok=True)
    with _waiting_lock(root / LOCK_FILE):
        old = _read_json(root / GRID_FILE) or {}
        same = _same_grid(old, name, eval_meta, base_overrides)
        before = {r.get("run_id"): r for r in old.get("runs", [])} if same else {}
        old_bases = {b.get("name"): b for b in old.get("baselines", [])} if same else {}

        def status(key: str) -> dict[str, Any]:
            return _entry_status(results.get(key), before.get(key, {}), old_bases.get(key, {}))

        runs = [{**_spec_entry(s), **status(s.run_id)} for s in specs]
        bases = [{"name": b, "path": f"baselines/{b}", **status(b)} for b in baselines]
        if same:
            runs, bases = _merge_entries(old, runs, bases, baselines)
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


def _spec_entry(spec: RunSpec) -> dict[str, Any]:
    """What ``grid.json`` lists of run ``spec``, less its status."""
    return {
        "run_id": spec.run_id,
        "name": spec.name,
        "model": spec.model,
        "seed": spec.seed,
        "steps": spec.steps,
        "overrides": [list(o) for o in spec.overrides],
        "path": f"runs/{spec.run_id}",
    }


def _entry_status(
    r: RunResult | None, old_run: Mapping[str, Any], old_base: Mapping[str, Any]
) -> dict[str, Any]:
    """The ``status`` (and ``error``) that ``grid.json`` records for a run or baseline.

    ``r`` is this call's result, if any; ``old_run`` and ``old_base`` are the entries of the
    same name in the ``grid.json`` of the same grid found there (empty when none).
    """
    if r is not None and r.status == "busy":
        # The process running it records its status; keep what it wrote.
        theirs = {k: old_run[k] for k in ("status", "error") if k in old_run}
        return theirs or {"status": "pending"}
    if r is None:
        return {"status": "pending"}
    kept = old_run or old_base
    if r.status == "skipped" and kept.get("status") not in (None, "pending", "failed"):
        # Found complete: keep how it was completed, so a re-run changes nothing.
        return {"status": kept["status"]}
    out: dict[str, Any] = {"status": r.status}
    if r.error is not None:
        out["error"] = r.error
    return out


def _merge_entries(
    old: Mapping[str, Any],
    runs: list[dict[str, Any]],
    bases: list[dict[str, Any]],
    baselines: Sequence[str],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """This call's runs and baselines, after those that only an ``old`` grid.json lists."""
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
    return runs, bases
