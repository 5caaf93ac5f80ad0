"""``drmpc experiment --status``: each run's state, time spent and time left."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    pass
from drmpc.experiments.grid.jobs import (
    _checkpoint_step,
    _eval_matches,
    _eval_meta,
    _one_line,
    _plan_run,
    _read_json,
    find_reusable,
)
from drmpc.experiments.grid.locks import _is_locked
from drmpc.experiments.grid.spec import (
    CHECKPOINT_FILE,
    ERROR_FILE,
    EVAL_FILE,
    GRID_FILE,
    PACE_MIN_FRACTION,
    REUSED_FILE,
    TIMING_FILE,
    RunSpec,
)


@dataclass(frozen=True, kw_only=True)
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
    out = [_baseline_status(root / "baselines" / b, b, meta) for b in baselines]
    found = [_find_run(spec, root, base_overrides, meta, reuse) for spec in specs]
    paces = sorted(f.pace for f in found if f.pace is not None and f.settled)
    typical = paces[len(paces) // 2] if paces else None
    out.extend(_run_status(f, typical, root) for f in found)
    return out


class _Found(NamedTuple):
    """What :func:`grid_status` reads of one run, before the time left is estimated."""

    spec: RunSpec
    state: str
    step: int
    logged_step: int
    seconds: float
    pace: float | None  # training seconds per step, from timing.json
    settled: bool  # timed far enough into its budget for its own pace to count
    detail: str
    discarded: float


def _baseline_status(path: Path, name: str, meta: Mapping[str, Any]) -> RunStatus:
    """The status of baseline ``name``: complete (with its success rate) or not started."""
    done = _eval_matches(path, meta)
    sr = (_read_json(path / EVAL_FILE) or {}).get("sr") if done else None
    return RunStatus(
        run_id=name,
        state="complete" if done else "not started",
        step=0,
        logged_step=0,
        steps=0,
        train_seconds=0.0,
        remaining_seconds=None,
        sr=sr,
    )


def _find_run(
    spec: RunSpec,
    root: Path,
    base_overrides: Mapping[str, Any] | None,
    meta: dict[str, Any],
    reuse: Sequence[Path],
) -> _Found:
    """Read where run ``spec`` stands from its folder (and the ``reuse`` grids)."""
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
        detail = _one_line(exc)
        return _Found(spec, "conflict", 0, timed_steps, seconds, pace, settled, detail, discarded)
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
    return _Found(spec, state, step, timed_steps, seconds, pace, settled, detail, discarded)


def _run_status(found: _Found, typical: float | None, root: Path) -> RunStatus:
    """The status of a run, its time left estimated at its own pace or the ``typical`` one."""
    spec = found.spec
    left = spec.steps - found.step
    rate = found.pace if found.pace is not None and (found.settled or typical is None) else typical
    remaining = 0.0 if left <= 0 else (None if rate is None else left * rate)
    sr = None
    if found.state == "complete":
        sr = (_read_json(root / "runs" / spec.run_id / EVAL_FILE) or {}).get("sr")
    return RunStatus(
        run_id=spec.run_id,
        state=found.state,
        step=found.step,
        logged_step=found.logged_step,
        steps=spec.steps,
        train_seconds=found.seconds,
        remaining_seconds=remaining,
        sr=sr,
        detail=found.detail,
        discarded_seconds=found.discarded,
    )
