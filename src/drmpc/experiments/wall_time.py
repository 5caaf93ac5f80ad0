"""Training wall time of a grid's runs: recorded, estimated, copied and discarded.

Read from each run folder's ``timing.json`` (written by :func:`drmpc.experiments.grid.run_grid`),
its ``metrics.jsonl`` and ``reused.json``; :func:`drmpc.experiments.tables.write_tables`
reports the sums under a table.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from drmpc.experiments.grid import REUSED_FILE, TIMING_FILE

if TYPE_CHECKING:
    from drmpc.experiments.tables import TableRow


def run_train_seconds(run_dir: str | Path) -> float | None:
    """A run's training wall time: ``timing.json``, else estimated from ``metrics.jsonl``.

    The estimate (last record's step over its steps per second) is exact for a run trained
    in one session; a resumed run's rate only covers its last session.
    """
    run = Path(run_dir)
    try:
        return float(json.loads((run / TIMING_FILE).read_text())["train_seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    try:
        lines = (run / "metrics.jsonl").read_text().splitlines()
        last = json.loads(next(line for line in reversed(lines) if line.strip()))
        return float(last["step"]) / float(last["time/steps_per_second"])
    except (OSError, ValueError, KeyError, StopIteration, ZeroDivisionError):
        return None


def run_discarded_seconds(run_dir: str | Path) -> float:
    """Training time a run spent on starts it had to redo from scratch (``timing.json``).

    A start that was killed before its first checkpoint, or whose checkpoint was lost, is
    restarted fresh; the grid keeps its time as ``discarded_seconds`` (0 when none).
    """
    try:
        return float(json.loads((Path(run_dir) / TIMING_FILE).read_text())["discarded_seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


def reused_source(run_dir: str | Path) -> str | None:
    """The run folder a run was copied from (its ``reused.json``), ``None`` if trained here."""
    try:
        note = json.loads((Path(run_dir) / REUSED_FILE).read_text())
    except (OSError, ValueError):
        return None
    return str(note.get("source")) if isinstance(note, dict) else None


class _WallTime(NamedTuple):
    """Training wall time of a table's complete runs (see :class:`TableFiles`)."""

    copied: dict[Path, str]  # run folder -> the grid folder it was copied from
    copied_seconds: float  # training time the copies took in their own grids
    total: float  # summed over the runs trained here
    n_runs: int  # complete runs trained here
    discarded: float  # of starts redone from scratch, runs trained here


def _wall_time(rows: Sequence[TableRow]) -> _WallTime:
    """Sum the training wall time of ``rows``' run folders, the copied ones apart."""
    copied = {d: src for r in rows for d in r.run_dirs if (src := reused_source(d)) is not None}
    copied_seconds = sum(run_train_seconds(d) or 0.0 for d in copied)
    total = sum(r.train_seconds for r in rows) - copied_seconds
    n_runs = sum(r.runs for r in rows if r.run_dirs) - len(copied)
    discarded = sum(run_discarded_seconds(d) for r in rows for d in r.run_dirs if d not in copied)
    return _WallTime(copied, copied_seconds, total, n_runs, discarded)
