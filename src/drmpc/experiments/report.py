"""The results pages of the documentation, written from the committed result files.

``drmpc report RESULTS_DIR --out DOCS_RESULTS_DIR`` (:func:`write_report`) reads a results
folder as the experiments lay it out::

    <table>/grid.json, runs/*/, baselines/*/eval.json, reference_levels.json   (any grid)
    stress/stress.md, stress.json                                     (the stress benchmark)
    screens/<screen>/screen.md                                        (screens)

and writes, per grid, ``<table>.md`` (the tables as :func:`~drmpc.experiments.tables.build_tables`
builds them from the runs' ``eval.json`` and ``metrics.jsonl``, with their legends; the
training curves ``<table>_curves.png``; and the compute the table took, summed from the
runs' ``timing.json`` with the machine each recorded), ``stress.md`` (the benchmark's table
and its compute) and ``screens.md``. So no number about results is typed by hand in the docs.

Nothing is computed that the files do not hold: the figures' reference levels come from
the grid's committed ``reference_levels.json`` and are never run, and the figures carry no
version or date, so the same files always give the same bytes (CI regenerates the pages and
compares them with the committed ones). A damaged input file stops the report with one line
naming it (:class:`ReportError`) rather than leaving a row out of a page.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drmpc.eval.curves import SMOOTH_STEPS
from drmpc.experiments.grid import EVAL_FILE, GRID_FILE, REUSED_FILE, TIMING_FILE
from drmpc.experiments.table_curves import REFERENCE_LEVELS_FILE, plot_curves
from drmpc.experiments.table_format import format_duration
from drmpc.experiments.tables import TITLES, TableRow, build_tables, load_grid
from drmpc.experiments.wall_time import reused_source, run_discarded_seconds, run_train_seconds
from drmpc.rl.provenance import machine_label

NOT_RECORDED = machine_label(None)
"""The machine of time that no record names."""

_UNRECORDED_TOLERANCE = 1.0
"""Seconds of a run's training that its recorded starts may miss by rounding alone."""


class ReportError(ValueError):
    """A results folder that cannot be reported: one line naming the file."""


def _note(source: str) -> str:
    return (
        f"<!-- Written by `drmpc report` from {source}: change the result files or the code "
        "that formats them, not this page. -->\n"
    )


def read_json(path: Path) -> dict[str, Any]:
    """A result file's JSON object.

    Raises:
        ReportError: the file cannot be read, is not JSON or holds no object (the file and
            what is wrong with it, in one line).
    """
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ReportError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise ReportError(f"{path}: malformed JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ReportError(f"{path}: malformed JSON (not an object)")
    return data


def check_jsonl(path: Path) -> None:
    """Check that every line of a ``metrics.jsonl`` is a JSON object.

    Raises:
        ReportError: the first line that is not (file and line number).
    """
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except ValueError as exc:
            raise ReportError(f"{path}:{number}: malformed JSON ({exc})") from None
        if not isinstance(record, dict):
            raise ReportError(f"{path}:{number}: malformed JSON (not an object)")


def check_grid(root: Path) -> dict[str, Any]:
    """Read every JSON file of a grid folder that its page uses; its ``grid.json``.

    The tables skip a run whose ``eval.json`` does not load (a grid in progress may be
    writing it); committed results should have none, so here it is an error.

    Raises:
        ReportError: a file that does not load, named.
    """
    grid = read_json(root / GRID_FILE)
    folders = [root / str(b.get("path", "")) for b in grid.get("baselines", [])]
    folders += [root / str(r.get("path", "")) for r in grid.get("runs", [])]
    for folder in folders:
        for name in ("config.json", EVAL_FILE, TIMING_FILE, REUSED_FILE):
            if (folder / name).is_file():
                read_json(folder / name)
        if (folder / "metrics.jsonl").is_file():
            check_jsonl(folder / "metrics.jsonl")
    return grid


@dataclass
class Compute:
    """Where a table's time went: seconds per machine, for training and for evaluation.

    Attributes:
        train: machine label -> training seconds.
        evaluate: machine label -> evaluation seconds.
    """

    train: dict[str, float] = field(default_factory=dict)
    evaluate: dict[str, float] = field(default_factory=dict)

    def add(self, part: dict[str, float], label: str, seconds: float) -> None:
        """Count ``seconds`` on ``label`` in ``part`` (:attr:`train` or :attr:`evaluate`)."""
        part[label] = part.get(label, 0.0) + seconds


@dataclass(frozen=True)
class RunCompute:
    """One complete run's training and evaluation time, and where each was spent.

    Attributes:
        name: the run folder's name.
        train_seconds: training wall time (``None``: not recorded nor estimable).
        estimated: ``train_seconds`` is estimated from ``metrics.jsonl`` (no ``timing.json``).
        train_machines: machine label -> training seconds; time of starts without a
            machine record is under :data:`NOT_RECORDED`.
        eval_seconds: the evaluation's wall time (``None``: not recorded).
        eval_machine: the evaluation's machine label.
        copied_from: the run this one was copied from (``reused.json``), else ``None``.
    """

    name: str
    train_seconds: float | None
    estimated: bool
    train_machines: dict[str, float]
    eval_seconds: float | None
    eval_machine: str
    copied_from: str | None


def run_compute(run: Path) -> RunCompute:
    """A run folder's :class:`RunCompute`, from its ``timing.json`` (and ``eval.json``)."""
    timing = read_json(run / TIMING_FILE) if (run / TIMING_FILE).is_file() else {}
    train = run_train_seconds(run)
    machines: dict[str, float] = {}
    for start in timing.get("starts", []):
        if isinstance(start, Mapping) and start.get("machine"):
            label = machine_label(start["machine"])
            machines[label] = machines.get(label, 0.0) + float(start.get("seconds", 0.0))
    rest = (train or 0.0) - sum(machines.values())
    if rest > _UNRECORDED_TOLERANCE:
        machines[NOT_RECORDED] = rest
    ev = read_json(run / EVAL_FILE).get("evaluation", {}) if (run / EVAL_FILE).is_file() else {}
    eval_s = timing.get("eval_seconds", ev.get("seconds") if isinstance(ev, Mapping) else None)
    return RunCompute(
        run.name,
        train,
        "train_seconds" not in timing,
        machines,
        None if eval_s is None else float(eval_s),
        machine_label(timing.get("eval_machine")),
        reused_source(run),
    )


def _machine_cell(seconds_by_label: Mapping[str, float]) -> str:
    return "; ".join(sorted(seconds_by_label)) or NOT_RECORDED


def _duration(seconds: float | None) -> str:
    return "-" if seconds is None else format_duration(seconds)


def _machine_table(compute: Compute) -> list[str]:
    lines = ["| Machine | Training | Evaluation |", "|---|---:|---:|"]
    for label in sorted({*compute.train, *compute.evaluate}):
        train, ev = compute.train.get(label), compute.evaluate.get(label)
        lines.append(f"| {label} | {_duration(train)} | {_duration(ev)} |")
    return lines


def format_compute(root: Path, rows: Sequence[TableRow]) -> str:
    """The compute section of a table's page: sums, time per machine and per run.

    Training time counts the complete runs trained in this grid (a run copied from another
    grid was trained and evaluated there, so it counts in that grid's page); evaluation time
    counts the same runs and the baselines (each evaluated once, its time in its
    ``eval.json``).
    """
    runs = [run_compute(d) for r in rows for d in r.run_dirs]
    own = [c for c in runs if c.copied_from is None]
    compute = Compute()
    for c in own:
        for label, seconds in c.train_machines.items():
            compute.add(compute.train, label, seconds)
        if c.eval_seconds is not None:
            compute.add(compute.evaluate, c.eval_machine, c.eval_seconds)
    base_s = 0.0
    paths = {b["name"]: root / b["path"] for b in load_grid(root).get("baselines", [])}
    baselines = [r for r in rows if r.runs and r.name in paths]
    for r in baselines:
        ev = read_json(paths[r.name] / EVAL_FILE).get("evaluation", {})
        if isinstance(ev, Mapping) and ev.get("seconds") is not None:
            base_s += float(ev["seconds"])
            compute.add(compute.evaluate, machine_label(ev.get("machine")), float(ev["seconds"]))
    train_s = sum(c.train_seconds or 0.0 for c in own)
    eval_s = sum(c.eval_seconds or 0.0 for c in own)
    dirs = [d for r in rows for d in r.run_dirs if reused_source(d) is None]
    discarded = sum(run_discarded_seconds(d) for d in dirs)
    sums = _compute_sums(runs, (train_s, eval_s, base_s, discarded), len(baselines))
    lines = ["## Compute", "", sums]
    lines += ["", *_machine_table(compute), ""]
    lines.append(
        "Each start of a run's training records its machine in the run's `timing.json` "
        "(`starts`), each evaluation its own (`eval_machine`; a baseline's is in its "
        f"`eval.json`); time without such a record is counted as {NOT_RECORDED}."
    )
    lines += ["", "| Run | Training | Evaluation | Training machine | Evaluation machine |"]
    lines.append("|---|---:|---:|---|---|")
    for c in runs:
        if c.copied_from is not None:
            lines.append(f"| {c.name} | copied from `{c.copied_from}` | | | |")
            continue
        train = _duration(c.train_seconds) + (" (estimated)" if c.estimated else "")
        cells = [c.name, train, _duration(c.eval_seconds), _machine_cell(c.train_machines)]
        lines.append("| " + " | ".join([*cells, c.eval_machine]) + " |")
    return "\n".join(lines) + "\n"


def _compute_sums(
    runs: Sequence[RunCompute], seconds: tuple[float, float, float, float], n_baselines: int
) -> str:
    """The sentence of a table's compute sums.

    Args:
        runs: the complete runs, copies included.
        seconds: training and evaluation of the runs trained here, evaluation of the
            baselines, and training discarded on starts redone from scratch.
        n_baselines: the baselines evaluated.
    """
    train_s, eval_s, base_s, discarded = seconds
    own = [c for c in runs if c.copied_from is None]
    copied = len(runs) - len(own)
    estimated = sum(c.estimated and c.train_seconds is not None for c in own)
    text = (
        f"Training: {format_duration(train_s)} summed over {len(own)} complete "
        f"run{'' if len(own) == 1 else 's'} (each run's `timing.json`"
        + (f"; estimated from `metrics.jsonl` for {estimated} without one" if estimated else "")
        + ")"
        + (f", not counting {copied} copied from other grids" if copied else "")
        + (
            f"; another {format_duration(discarded)} went to starts redone from scratch"
            if discarded > 0
            else ""
        )
        + f". Evaluation: {format_duration(eval_s)} for the same runs"
    )
    if n_baselines:
        text += (
            f" and {format_duration(base_s)} for the {n_baselines} "
            f"baseline{'' if n_baselines == 1 else 's'}"
        )
    return text + "."


CURVES_NOTE = (
    "Per row, the mean over its seeds (with a band of one standard deviation where it has "
    "several) against the data steps of training: the reward and the outcome rates pooled "
    f"over the last {SMOOTH_STEPS:,} steps, the reward summed since the start, and the "
    "diagnostics the "
    "runs logged. Dashed lines, where drawn, are the reward levels of MPC and the heuristic "
    "policy in the same task (cached in the grids' `reference_levels.json`)."
)
"""Under a table's training-curve figure."""


def known_levels(grids: Sequence[Path]) -> dict[str, float]:
    """Every reference level cached by ``grids`` (their ``reference_levels.json``).

    A level's key names the policy, the training seed, the steps, the window and a digest of
    the task (environment and scenario), so a level is the same whichever grid ran it: Table
    II's base row trains in Table I's task, and its figure may draw the levels that Table I's
    cache holds. Where two caches disagree, the first grid's (in folder order) is kept.
    """
    levels: dict[str, float] = {}
    for root in grids:
        if (root / REFERENCE_LEVELS_FILE).is_file():
            for key, value in sorted(read_json(root / REFERENCE_LEVELS_FILE).items()):
                if isinstance(value, int | float):
                    levels.setdefault(str(key), float(value))
    return levels


def table_page(root: Path, source: str, out: Path, levels: Mapping[str, float]) -> list[Path]:
    """Write a grid's page (``<folder>.md``) and its curve figure into ``out``.

    The grid's files are read as they are: :func:`write_report` checks them first
    (:func:`check_grid`).

    Args:
        root: the grid's folder.
        source: how the page names it (``results/table1``).
        out: the pages' folder.
        levels: the reference levels known (:func:`known_levels`); none is run.

    Returns:
        The files written.
    """
    from drmpc.core.files import atomic_write_text

    tables = build_tables(root, titled=False)
    title = TITLES.get(tables.name, tables.name)
    lines = [
        _note(f"{source}/"),
        f"# {title}",
        "",
        f"The runs of `{source}/` (its `grid.json`, each run's `eval.json`, `metrics.jsonl` "
        f"and `timing.json`), tabulated as `drmpc experiment {tables.name}` tabulates them. "
        "How to reproduce them: [Experiments](../experiments.md).",
        "",
        tables.text,
    ]
    written = []
    png = out / f"{root.name}_curves.png"
    with tempfile.TemporaryDirectory(prefix="drmpc-report-") as tmp:
        cache = Path(tmp) / REFERENCE_LEVELS_FILE
        cache.write_text(json.dumps(levels))
        curves = plot_curves(tables.rows, png, levels_cache=cache, run_references=False)
    if curves is not None:
        lines += ["## Training curves", "", f"![{title}: training curves]({png.name})", ""]
        lines += [CURVES_NOTE, ""]
        written.append(curves)
    lines.append(format_compute(root, tables.rows))
    page = out / f"{root.name}.md"
    atomic_write_text(page, "\n".join(lines))
    return [page, *written]


def stress_page(folder: Path, source: str, out: Path) -> Path:
    """Write ``stress.md``: the benchmark's table as it was written, and its compute."""
    from drmpc.core.files import atomic_write_text

    data = read_json(folder / "stress.json")
    compute = Compute()
    n = 0
    for row in data.get("rows", []):
        for summaries in (row.get("summaries") or {}).values():
            for s in summaries:
                if isinstance(s, Mapping) and isinstance(s.get("seconds"), int | float):
                    n += 1
                    label = machine_label(s.get("machine"))
                    compute.add(compute.evaluate, label, float(s["seconds"]))
    table = (folder / "stress.md").read_text()
    lines = [
        _note(f"{source}/"),
        "# Stress benchmark",
        "",
        f"`{source}/stress.md`, as `drmpc experiment stress` wrote it from the evaluations "
        f"under `{source}/evals/` ([Experiments](../experiments.md#the-stress-benchmark)).",
        "",
        table.rstrip("\n"),
        "",
        "## Compute",
        "",
        f"Evaluation: {format_duration(sum(compute.evaluate.values()))} summed over the "
        f"table's {n} evaluations (one policy on one scenario; each one's `seconds` in "
        "`stress.json`), by the machine each recorded (`machine`).",
        "",
        "| Machine | Evaluation |",
        "|---|---:|",
        *(f"| {m} | {format_duration(s)} |" for m, s in sorted(compute.evaluate.items())),
        "",
    ]
    page = out / "stress.md"
    atomic_write_text(page, "\n".join(lines))
    return page


def screens_page(screens: Sequence[Path], source: str, out: Path) -> Path:
    """Write ``screens.md``: each screen's ``screen.md`` (with its legend), by folder name."""
    from drmpc.core.files import atomic_write_text

    lines = [
        _note(f"{source}/"),
        "# Screens",
        "",
        "Short runs of config variants at several seeds, each final policy paired against the "
        "fixed policies on the same episodes; each table is the `screen.md` that `drmpc screen` "
        "wrote ([Diagnostics](../diagnostics.md#screens)).",
    ]
    for folder in screens:
        lines += ["", f"## {folder.name}", "", f"`{source}/{folder.name}/screen.md`:", ""]
        lines.append((folder / "screen.md").read_text().rstrip("\n"))
    page = out / "screens.md"
    atomic_write_text(page, "\n".join(lines) + "\n")
    return page


def write_report(results: str | Path, out: str | Path) -> list[Path]:
    """Write the results pages of ``results`` into ``out``.

    Args:
        results: the results folder (``results``).
        out: the pages' folder (``docs/results``), made if missing. Only the report's own
            files are written; a page of a table no longer in ``results`` is not removed.

    Returns:
        The files written, in the order written.

    Raises:
        ReportError: ``results`` is not a folder, holds nothing to report, or holds a file
            that does not load (named).
    """
    results, out = Path(results), Path(out)
    if not results.is_dir():
        raise ReportError(f"{results}: no such folder")
    name = results.resolve().name
    grids = sorted(p.parent for p in results.glob(f"*/{GRID_FILE}"))
    stress = results / "stress"
    screens = sorted(p.parent for p in results.glob("screens/*/screen.md"))
    has_stress = (stress / "stress.md").is_file()
    if not grids and not has_stress and not screens:
        raise ReportError(
            f"{results}: nothing to report (no <table>/{GRID_FILE}, stress/stress.md or "
            "screens/<screen>/screen.md)"
        )
    # Every input is read before anything is written, so that a damaged file leaves the
    # pages as they were instead of half of them regenerated.
    levels = known_levels(grids)
    for root in grids:
        check_grid(root)
    if has_stress:
        read_json(stress / "stress.json")
    for folder in screens:
        read_json(folder / "screen.json")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for root in grids:
        written += table_page(root, f"{name}/{root.name}", out, levels)
    if has_stress:
        written.append(stress_page(stress, f"{name}/stress", out))
    if screens:
        written.append(screens_page(screens, f"{name}/screens", out))
    return written
