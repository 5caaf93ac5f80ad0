"""The paper's Tables I and II, and the training-curve figure, from a grid's folder.

Reads ``grid.json`` and each run's ``eval.json`` (written by
:func:`drmpc.experiments.grid.run_grid`) and writes, beside them, ``<name>.md`` (Markdown, the
paper's columns), ``<name>.csv`` (the numbers), ``<name>.json`` (the full aggregates and the
wall times) and ``<name>_curves.png``. A cell is ``mean ± half-width`` of the 95% confidence
interval across training seeds (:func:`drmpc.eval.runner.aggregate`), or ``mean [low, high]``
with the interval clipped to the metric's range where it leaves it (a rate's interval below 0
or above 1); with one seed, or for a deterministic baseline evaluated once, it is the value
alone. Each table has a legend of its metrics under it. Only complete runs (``final.pt``
and an ``eval.json`` of the grid's evaluation) count, so tables of a half-finished grid are
honest about their ``n``: a row shows how many seeds it averages, out of the grid's seeds
when it has fewer, and a row without any complete run is left out of the table (and named
under it). A second table gives each learned row's training return
(:func:`drmpc.eval.curves.training_return`): the reward summed over the first 5,000 and 10,000
data steps and over the whole run, and the share of training episodes that failed in the
first 10,000 steps and in all. A run whose ``metrics.jsonl`` cannot give it is named under
that table instead of failing the tables.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drmpc.eval.curves import EARLY_SPANS
from drmpc.experiments.grid import EVAL_FILE, GRID_FILE
from drmpc.experiments.table_curves import REFERENCE_LEVELS_FILE as REFERENCE_LEVELS_FILE
from drmpc.experiments.table_curves import plot_curves as plot_curves
from drmpc.experiments.table_format import (
    CVMM_LEGEND,
    INTERVAL_NOTE,
    LEGEND,
    RETURN_LEGEND,
    format_cell,
    format_duration,
    metric_bounds,
)
from drmpc.experiments.wall_time import _wall_time, _WallTime
from drmpc.experiments.wall_time import reused_source as reused_source
from drmpc.experiments.wall_time import run_discarded_seconds as run_discarded_seconds
from drmpc.experiments.wall_time import run_train_seconds as run_train_seconds

COLUMNS = (
    ("sr", "SR ↑"),
    ("edr", "EDR ↓"),
    ("shrr", "SHRR ↓"),
    ("scrr", "SCRR ↓"),
    ("atr", "ATR ↓"),
    ("nnt", "NNT ↓"),
    ("return", "Return ↑"),
)
"""The paper's columns, then the return per episode under the paper's reward (the objective
the learned rows optimise, measured on the same episodes as every other row): summary key
and header."""


CELL_SPECS = {"return": ".1f"}
"""Number formats other than two decimals."""


CSV_EXTRA = ("disturbance", "deviation", "return_per_step")
"""Also in the CSV (not in the paper's tables, but in the evaluation's summary)."""


LABELS = {
    "orca": "ORCA",
    "heuristic": "Heuristic (MPC + CVMM)",
    "mpc": "MPC",
    "drl": "DRL",
    "residual-drl": "Residual DRL",
    "dr-mpc": "DR-MPC",
    "dr-mpc-ood": "DR-MPC w/ OOD",
    "base": "Base",
    "no-r_pa": "no r_pa",
    "no-r_dev": "no r_dev",
    "no-r_goal": "no r_goal*",
    "no-r_cor-col": "no r_cor-col*",
    "no-r_act": "no r_act*",
    "no-r_hum-col": "no r_hum-col*",
    "no-r_dist": "no r_dist",
}
"""Row labels of the paper's tables (``*`` marks its terminal rewards)."""


@dataclass(frozen=True)
class TableRow:
    """One model (or ablation) of a table.

    Attributes:
        name: the grid's row name (``dr-mpc``, ``no-r_pa``, ``orca``).
        label: the paper's label.
        runs: complete runs averaged (``0``: no result yet).
        expected: runs the row should average: the number of seeds of the whole grid
            (every call on part of it included), ``1`` for a baseline.
        summary: :func:`drmpc.eval.runner.aggregate` of the runs (``None`` without any).
        run_dirs: the complete run folders (empty for baselines).
        train_seconds: summed training wall time of the complete runs.
    """

    name: str
    label: str
    runs: int
    expected: int
    summary: dict[str, Any] | None
    run_dirs: tuple[Path, ...]
    train_seconds: float


@dataclass(frozen=True)
class TableFiles:
    """What :func:`write_tables` wrote.

    Attributes:
        markdown: ``<name>.md``.
        csv: ``<name>.csv``.
        json: ``<name>.json``.
        curves: ``<name>_curves.png``, ``None`` when no run is complete.
        text: the Markdown table.
        train_seconds: training wall time summed over the complete runs, except those
            copied from other grids (their time was spent there). Starts redone from
            scratch are not in it; ``<name>.json`` gives them as ``discarded_seconds``.
    """

    markdown: Path
    csv: Path
    json: Path
    curves: Path | None
    text: str
    train_seconds: float


def load_grid(root: str | Path) -> dict[str, Any]:
    """The ``grid.json`` of a grid folder.

    Raises:
        FileNotFoundError: ``root`` holds no grid.
    """
    path = Path(root) / GRID_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{root} holds no grid ({GRID_FILE} missing)")
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def collect_rows(root: str | Path) -> list[TableRow]:
    """The rows of a grid's table: baselines first, then the runs' names in grid order."""
    from drmpc.eval.runner import aggregate

    root = Path(root)
    grid = load_grid(root)
    wanted = grid.get("evaluation")
    rows: list[TableRow] = []
    for b in grid.get("baselines", []):
        ev = _read_eval(root / b["path"], wanted)
        summary = aggregate({b["name"]: ev}) if ev is not None else None
        rows.append(
            TableRow(b["name"], _label(b["name"]), int(ev is not None), 1, summary, (), 0.0)
        )
    names = list(dict.fromkeys(r["name"] for r in grid.get("runs", [])))
    seeds = {r["seed"] for r in grid.get("runs", []) if "seed" in r}
    for name in names:
        entries = [r for r in grid["runs"] if r["name"] == name]
        evals: dict[str, dict[str, Any]] = {}
        dirs: list[Path] = []
        seconds = 0.0
        for r in entries:
            run = root / r["path"]
            ev = _read_eval(run, wanted) if (run / "final.pt").is_file() else None
            if ev is None:
                continue
            evals[r["run_id"]] = ev
            dirs.append(run)
            seconds += run_train_seconds(run) or 0.0
        summary = aggregate(evals) if evals else None
        expected = max(len(entries), len(seeds))
        rows.append(
            TableRow(name, _label(name), len(evals), expected, summary, tuple(dirs), seconds)
        )
    return rows


def _label(name: str) -> str:
    return LABELS.get(name, name)


def _read_eval(folder: Path, wanted: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """``eval.json``, unless missing or of another evaluation than ``wanted``."""
    try:
        data = json.loads((folder / EVAL_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict):
        return None
    # A run evaluated for an earlier grid on other episodes is not comparable.
    got = data.get("evaluation", {})
    if wanted and isinstance(got, dict) and any(got.get(k) != v for k, v in wanted.items()):
        return None
    return data


def format_markdown(rows: Sequence[TableRow], title: str | None = None) -> str:
    """The table in the paper's layout, with a ``Runs`` column saying what each row averages."""
    header = ["Model", *(h for _, h in COLUMNS), "Runs"]
    lines = []
    if title:
        lines += [f"**{title}**", ""]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "|".join(["---", *(":---:" for _ in COLUMNS), "---:"]) + "|")
    for row in rows:
        s = row.summary
        cells = [
            format_cell(s.get(k) if s else None, s["ci95"].get(k) if s else None,
                        CELL_SPECS.get(k, ".2f"), metric_bounds(k))
            for k, _ in COLUMNS
        ]  # fmt: skip
        runs = str(row.runs) if row.runs == row.expected else f"{row.runs}/{row.expected}"
        lines.append("| " + " | ".join([row.label, *cells, runs]) + " |")
    return "\n".join(lines) + "\n"


def format_csv(rows: Sequence[TableRow]) -> str:
    """The numbers of the table: mean and 95% half-width columns for every metric."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    keys = [k for k, _ in COLUMNS] + list(CSV_EXTRA)
    w.writerow(
        ["name", "label", "runs", "expected", *(f"{k}{s}" for k in keys for s in ("", "_ci95"))]
    )
    for row in rows:
        s = row.summary
        vals: list[str] = []
        for k in keys:
            mean = s[k] if s else None
            ci = s["ci95"][k] if s else None
            vals += ["" if mean is None else f"{mean:.6g}", "" if ci is None else f"{ci:.6g}"]
        w.writerow([row.name, row.label, row.runs, row.expected, *vals])
    return buf.getvalue()


def training_returns(rows: Sequence[TableRow]) -> dict[str, dict[str, Any]]:
    """Per learned row: each complete run's training return and their mean and 95% CI.

    Returns:
        ``{row name: {"runs": {run folder name: training_return}, "mean": {...},
        "ci95": {...}, "unreadable": {run folder name: reason}}}``, where ``failed_share``
        (failed / ended episodes) and ``failed_share_first_<N>`` join
        :func:`drmpc.eval.curves.training_return`'s keys (when any episode ended); a key is
        averaged only when every readable run has it.
    """
    from drmpc.eval.curves import training_return
    from drmpc.eval.runner import mean_ci95

    out: dict[str, dict[str, Any]] = {}
    for row in rows:
        if not row.run_dirs:
            continue
        per_run: dict[str, dict[str, float]] = {}
        unreadable: dict[str, str] = {}
        for d in row.run_dirs:
            try:
                tr: dict[str, float] = {k: float(v) for k, v in training_return(d).items()}
            except (OSError, ValueError, KeyError) as exc:
                unreadable[d.name] = str(exc)
                continue
            for key in [k for k in tr if k.startswith("failed")]:
                ended = tr[key.replace("failed", "episodes")]
                if ended:
                    tr[key.replace("failed", "failed_share")] = tr[key] / ended
            per_run[d.name] = tr
        first = next(iter(per_run.values()), {})
        keys = [k for k in first if all(k in r for r in per_run.values())]
        stats = {k: mean_ci95([r[k] for r in per_run.values()]) for k in keys}
        out[row.name] = {
            "runs": per_run,
            "mean": {k: m for k, (m, _) in stats.items()},
            "ci95": {k: c for k, (_, c) in stats.items()},
            "unreadable": unreadable,
        }
    return out


RETURN_COLUMNS = (
    *(
        (f"reward_first_{n}", f"{'reward: ' if i == 0 else ''}first {n:,} steps", ",.0f")
        for i, n in enumerate(EARLY_SPANS)
    ),
    ("reward_all", "all steps", ",.0f"),
    (f"failed_share_first_{EARLY_SPANS[-1]}", f"failed: first {EARLY_SPANS[-1]:,}", ".0%"),
    ("failed_share", "all steps", ".0%"),
)
"""Training-return columns: key of :func:`training_returns`, header, number format."""


def _stats_table(
    title: str,
    columns: Sequence[tuple[str, str, str]],
    rows: Sequence[TableRow],
    stats: dict[str, dict[str, Any]],
) -> list[str]:
    """Markdown lines: ``title``, then one line per row in ``stats`` (mean ± CI per column)."""
    lines = [
        title,
        "",
        "| " + " | ".join(["Model", *(h for _, h, _ in columns), "Runs"]) + " |",
        "|" + "|".join(["---", *(":---:" for _ in columns), "---:"]) + "|",
    ]
    for row in rows:
        if row.name not in stats:
            continue
        mean, ci = stats[row.name]["mean"], stats[row.name]["ci95"]
        cells = [
            format_cell(mean.get(k), ci.get(k), spec, metric_bounds(k)) for k, _, spec in columns
        ]
        n = len(stats[row.name]["runs"])
        runs = str(n) if n == row.expected else f"{n}/{row.expected}"
        lines.append("| " + " | ".join([row.label, *cells, runs]) + " |")
    return lines


def format_returns(rows: Sequence[TableRow], returns: dict[str, dict[str, Any]]) -> str:
    """Markdown of the training returns: summed reward, failed share, runs averaged."""
    lines = _stats_table(
        "**Training return** (reward summed over the training steps; share of the training "
        "episodes that failed)",
        RETURN_COLUMNS,
        rows,
        returns,
    )
    lines += ["", RETURN_LEGEND]
    bad = [f"{run} ({why})" for r in returns.values() for run, why in r["unreadable"].items()]
    if bad:
        lines += ["", f"Left out, no training return from the log: {'; '.join(bad)}."]
    return "\n".join(lines) + "\n"


CVMM_COLUMNS = tuple(
    (f"{share}_{part}", f"{head if part == 'first' else ''}{part} {EARLY_SPANS[-1]:,}", ".0%")
    for share, head in (
        ("trigger_raise", "of CVMM triggers: "),
        ("heuristic_raise_raise", "of heuristic raises: "),
    )
    for part in ("first", "last")
)
"""CVMM-check columns: key of :func:`drmpc.eval.curves.cvmm_check`, header, number format."""


def cvmm_checks(rows: Sequence[TableRow]) -> dict[str, dict[str, Any]]:
    """Each run's :func:`~drmpc.eval.curves.cvmm_check` and their mean, per row that has it.

    Over the first and last 10,000 steps; a share's mean and 95% CI are over the runs that
    have it (a run without a count for a share is left out of that share). Rows whose runs
    logged no CVMM counts are left out.

    Returns:
        ``{row name: {"runs": {run folder name: cvmm_check}, "mean": {...}, "ci95": {...}}}``.
    """
    from drmpc.eval.curves import cvmm_check
    from drmpc.eval.runner import mean_ci95

    out: dict[str, dict[str, Any]] = {}
    for row in rows:
        per_run: dict[str, dict[str, float]] = {}
        for d in row.run_dirs:
            try:
                got = cvmm_check(d, EARLY_SPANS[-1])
            except (OSError, ValueError, KeyError):
                continue  # the training-return table names unreadable logs
            if got is not None:
                per_run[d.name] = got
        if not per_run:
            continue
        stats = {
            k: mean_ci95([r[k] for r in per_run.values() if k in r and np.isfinite(r[k])])
            for k, _, _ in CVMM_COLUMNS
        }
        out[row.name] = {
            "runs": per_run,
            "mean": {k: m for k, (m, _) in stats.items()},
            "ci95": {k: c for k, (_, c) in stats.items()},
        }
    return out


def format_cvmm(rows: Sequence[TableRow], checks: dict[str, dict[str, Any]]) -> str:
    """Markdown of :func:`cvmm_checks`: how often the policy's own action would have raised."""
    lines = _stats_table(
        "**CVMM check** (share of the steps at which the policy's own action would have "
        "raised the human safety check at the next step; paper: 21% of CVMM triggers early "
        "in training, 5% at the end; 90% of the heuristic's raises early, 3% at the end)",
        CVMM_COLUMNS,
        rows,
        checks,
    )
    lines += ["", CVMM_LEGEND]
    return "\n".join(lines) + "\n"


TITLES = {
    "table1": "Table I: performance comparison",
    "table2": "Table II: reward ablation on DR-MPC w/ OOD",
    "mixture": "DR-MPC w/ OOD trained on a mixture of crowd models",
}


@dataclass(frozen=True)
class Tables:
    """A grid's tables, built from its folder but not written (see :func:`build_tables`).

    Attributes:
        name: the table's name (``table1``).
        rows: every row, those without a complete run included.
        text: the Markdown: the main table, its legend and notes, the training return and
            the CVMM check.
        returns: :func:`training_returns` of the rows shown.
        checks: :func:`cvmm_checks` of the rows shown.
    """

    name: str
    rows: list[TableRow]
    text: str
    returns: dict[str, dict[str, Any]]
    checks: dict[str, dict[str, Any]]
    wall: _WallTime


def build_tables(root: str | Path, name: str | None = None, titled: bool = True) -> Tables:
    """A grid's tables from its ``grid.json`` and run folders, as :func:`write_tables` writes.

    Args:
        root: the grid's folder (holding ``grid.json``).
        name: the table's name; default the grid's name (``table1``, ``table2``).
        titled: start the Markdown with the table's title (a page that has it as its
            heading leaves it out).

    Raises:
        FileNotFoundError: ``root`` holds no grid.
    """
    root = Path(root)
    grid = load_grid(root)
    name = name or str(grid.get("name") or "grid")
    rows = collect_rows(root)
    wall = _wall_time(rows)
    notes = _notes(grid, rows, wall)
    shown = [r for r in rows if r.runs > 0]
    title = TITLES.get(name) if titled else None
    text = format_markdown(shown, title) + "\n".join(notes) + "\n"
    returns = training_returns(shown)
    if returns:
        text += "\n" + format_returns(shown, returns)
    checks = cvmm_checks(shown)
    if checks:
        text += "\n" + format_cvmm(shown, checks)
    return Tables(name, rows, text, returns, checks, wall)


def write_tables(root: str | Path, name: str | None = None) -> TableFiles:
    """Write ``<name>.md``, ``.csv``, ``.json`` and ``_curves.png`` into a grid's folder.

    Args:
        root: the grid's folder (holding ``grid.json``).
        name: file prefix; default the grid's name (``table1``, ``table2``).

    Raises:
        FileNotFoundError: ``root`` holds no grid.
    """
    from drmpc.core.files import atomic_write_json, atomic_write_text

    root = Path(root)
    tables = build_tables(root, name)
    shown = [r for r in tables.rows if r.runs > 0]
    md, csv_path, js = (
        root / f"{tables.name}.md",
        root / f"{tables.name}.csv",
        root / f"{tables.name}.json",
    )
    atomic_write_text(md, tables.text)
    atomic_write_text(csv_path, format_csv(shown))
    atomic_write_json(
        js, _tables_json(tables.name, root, tables.rows, tables.wall, tables.returns, tables.checks)
    )
    curves = plot_curves(tables.rows, root / f"{tables.name}_curves.png")
    return TableFiles(md, csv_path, js, curves, tables.text, tables.wall.total)


def _notes(grid: dict[str, Any], rows: Sequence[TableRow], wall: _WallTime) -> list[str]:
    """The lines under the table: legend, evaluation, wall time and the rows short of runs."""
    ev = grid.get("evaluation", {})
    steps = sorted({int(r["steps"]) for r in grid.get("runs", [])})
    copied = wall.copied
    notes = [
        "",
        LEGEND,
        "",
        INTERVAL_NOTE,
        f"Runs of {', '.join(f'{s:,}' for s in steps) or '-'} steps, each evaluated on the same "
        f"{ev.get('episodes', '?')} episode{'' if ev.get('episodes') == 1 else 's'} of "
        f"`{ev.get('scenario', '?')}` "
        f"(evaluation seed {ev.get('seed', '?')}).",
        f"Training wall time: {format_duration(wall.total)} summed over {wall.n_runs} complete "
        "runs"
        + (
            f", not counting {len(copied)} copied from other grids "
            f"({format_duration(wall.copied_seconds)} of training there): "
            + ", ".join(f"{d.name} from {src}" for d, src in copied.items())
            if copied
            else ""
        )
        + (
            f"; another {format_duration(wall.discarded)} went to starts redone from scratch "
            "(killed before their first checkpoint, or their checkpoint lost)"
            if wall.discarded > 0
            else ""
        )
        + ".",
    ]
    partial = [f"{r.label} ({r.runs}/{r.expected})" for r in rows if 0 < r.runs < r.expected]
    if partial:
        notes.append(f"Rows with fewer seeds than the grid's (done/planned): {', '.join(partial)}.")
    empty = [r.label for r in rows if r.runs == 0]
    if empty:
        notes.append(f"Not shown, no complete run yet: {', '.join(empty)}.")
    return notes


def _tables_json(
    name: str,
    root: Path,
    rows: Sequence[TableRow],
    wall: _WallTime,
    returns: dict[str, dict[str, Any]],
    checks: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    """The content of ``<name>.json``: every row's aggregates, with the wall times."""
    return {
        "name": name,
        "train_seconds": wall.total,
        "discarded_seconds": wall.discarded,
        "reused": {str(d.relative_to(root)): src for d, src in wall.copied.items()},
        "rows": [
            {
                "name": r.name,
                "label": r.label,
                "runs": r.runs,
                "expected": r.expected,
                "train_seconds": r.train_seconds,
                "run_dirs": [str(d.relative_to(root)) for d in r.run_dirs],
                "summary": r.summary,
                "training_return": returns.get(r.name),
                "cvmm_check": checks.get(r.name),
            }
            for r in rows
        ],
    }
