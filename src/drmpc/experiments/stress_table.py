"""The stress benchmark's table (:mod:`drmpc.experiments.stress`): Markdown, CSV and JSON.

A row is a policy, or the seeds of one training grid's row; a column is a scenario. A cell
of a single policy is the value over the evaluation episodes with its 95% Wilson score
interval across those episodes (a rate) or Student's t interval over the successful
episodes (NNT): ``0.98 [0.90, 1.00]``. A cell of several seeds is the mean over the seeds
with the 95% Student's t interval across them, as in Tables I and II
(:func:`drmpc.experiments.tables.format_cell`): ``0.50 ± 0.10``, or ``0.50 [0.20, 1.00]``
where that interval leaves the metric's range.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drmpc.experiments.stress import (
    STRESS_FILE,
    StressPolicy,
    eval_meta,
    eval_path,
    read_eval,
)
from drmpc.experiments.table_format import RATE, format_cell
from drmpc.experiments.tables import LABELS

METRICS: tuple[tuple[str, str], ...] = (
    ("sr", "SR ↑"),
    ("edr", "EDR ↓"),
    ("shrr", "SHRR ↓"),
    ("shrr_stopped", "SHRR stopped"),
    ("shrr_moving", "SHRR moving ↓"),
    ("scrr", "SCRR ↓"),
    ("atr", "ATR ↓"),
    ("nnt", "NNT ↓"),
)
"""The metrics of the full table: summary key and header."""

_OUTCOME_OF = {
    "sr": "success",
    "edr": "end_deviation",
    "shrr": "safety_human",
    "scrr": "safety_corridor",
    "atr": "actuation",
}

ROW_LABELS = {
    "mpc": "MPC",
    "heuristic": "Heuristic (commit rule)",
    "heuristic-nearest": "Heuristic (nearest rule, paper)",
    "orca": "ORCA",
}
"""Labels of the built-in rows; a checkpoint row is its model's label and its grid."""

SCENARIO_NOTES = {
    "paper": "the paper's four paths among six ORCA walkers (the reference)",
    "stress-stand-one": "one person standing on the line-up path's centreline, six ORCA walkers",
    "stress-stand-two": "two people standing on the line-up path 3 m apart, six ORCA walkers "
    "(the paper's qualitative OOD test)",
    "stress-stand-sides": "two people standing 0.3 m left and right of a 10 m path, nobody walking",
    "stress-social-force": "the line-up path among six social-force walkers",
    "stress-eth-cross": "recorded ETH pedestrians replayed across the line-up path",
    "stress-hotel-cross": "recorded ETH hotel pedestrians (a quarter standing) replayed across "
    "an 8 m path",
    "stress-zara1-cross": "recorded UCY zara01 pedestrians replayed across the line-up path",
    "stress-dense-orca": "the line-up path among twelve ORCA walkers",
    "stress-narrow": "the line-up path in a 2.0 m corridor among six ORCA walkers",
}
"""One line per scenario, under the table."""

LEGEND = (
    "SR: success rate; EDR: end-deviation rate; SHRR: safety-human raise rate (the paper's); "
    "SHRR stopped: raises at which the robot was (nearly) stopped, executed speed at most "
    "0.1 m/s, and the nearest person was moving toward it (a replayed pedestrian walking into "
    "a waiting robot); SHRR moving: every other raise (the robot faster than 0.1 m/s, "
    "whichever way it drove, or the person not closing in); "
    "stopped + moving = SHRR; SCRR: safety-corridor raise rate; ATR: actuation termination "
    "rate; NNT: normalised navigation time over the successful episodes, seconds per metre "
    "of path (1.00: the whole path at 1 m/s); ↑ higher is better, ↓ lower is better; Seeds: "
    "training seeds averaged (1 for a fixed policy)."
)

INTERVAL_NOTE = (
    "A cell of a fixed policy is the value over the episodes with its 95% interval across "
    "them (Wilson score for a rate, Student's t over the successful episodes for NNT), as in "
    "1.00 [0.93, 1.00]; a cell of several training seeds is their mean ± the half-width of "
    "the 95% Student's t interval across the seeds, or the mean and that interval clipped "
    "to the metric's range, as in 0.50 [0.20, 1.00]."
)


@dataclass(frozen=True)
class Cell:
    """One metric of one row on one scenario.

    Attributes:
        mean: the value (the mean over seeds for several); ``None`` without any.
        low: the 95% interval's lower end (``None`` when it cannot be computed).
        high: its upper end.
        text: the cell as the Markdown table shows it.
    """

    mean: float | None
    low: float | None
    high: float | None
    text: str


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The 95% Wilson score interval of a share ``successes / n`` (``(0, 1)`` for ``n = 0``)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At 0 or n the interval ends exactly at the range's end (no rounding residue).
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def _episode_cell(summary: dict[str, Any], key: str) -> Cell:
    from drmpc.eval.runner import mean_ci95

    outcomes = summary.get("episode_outcomes") or []
    n = len(outcomes)
    if key == "nnt":
        mean, half = mean_ci95([o[1] for o in outcomes if o[1] is not None])
        if mean is None:
            return Cell(None, None, None, "-")
        low, high = (None, None) if half is None else (max(mean - half, 0.0), mean + half)
        text = f"{mean:.2f}" if low is None else f"{mean:.2f} [{low:.2f}, {high:.2f}]"
        return Cell(mean, low, high, text)
    if key in ("shrr_stopped", "shrr_moving"):
        cause = key.removeprefix("shrr_")
        hits = sum(o[0] == "safety_human" and o[2] == cause for o in outcomes)
    else:
        hits = sum(o[0] == _OUTCOME_OF[key] for o in outcomes)
    mean = hits / n if n else float(summary.get(key) or 0.0)
    low, high = wilson(hits, n)
    return Cell(mean, low, high, f"{mean:.2f} [{low:.2f}, {high:.2f}]")


def _seed_cell(summaries: Sequence[dict[str, Any]], key: str) -> Cell:
    from drmpc.eval.runner import mean_ci95

    vals = [float(s[key]) for s in summaries if s.get(key) is not None]
    mean, half = mean_ci95(vals)
    if mean is None:
        return Cell(None, None, None, "-")
    bounds = (0.0, None) if key == "nnt" else RATE
    low = None if half is None else max(mean - half, bounds[0])
    high = None if half is None else mean + half
    if high is not None and bounds[1] is not None:
        high = min(high, bounds[1])
    return Cell(mean, low, high, format_cell(mean, half, ".2f", bounds))


def cell(summaries: Sequence[dict[str, Any]], key: str) -> Cell:
    """A row's cell from its policies' summaries on one scenario (one per seed)."""
    if not summaries:
        return Cell(None, None, None, "-")
    if len(summaries) == 1:
        return _episode_cell(summaries[0], key)
    return _seed_cell(summaries, key)


@dataclass(frozen=True)
class StressRow:
    """One row of the benchmark.

    Attributes:
        name: the row (``heuristic``, ``dr-mpc-ood (table1)``).
        label: its label in the table.
        keys: the policies (seeds) it averages.
        summaries: ``{scenario: [summary per policy with a matching evaluation]}``.
    """

    name: str
    label: str
    keys: tuple[str, ...]
    summaries: dict[str, list[dict[str, Any]]]

    def cell(self, scenario: str, key: str) -> Cell:
        """The row's cell for ``key`` on ``scenario``."""
        return cell(self.summaries.get(scenario, []), key)

    def runs(self, scenario: str) -> int:
        """Policies (seeds) evaluated on ``scenario``."""
        return len(self.summaries.get(scenario, []))


def row_label(policy: StressPolicy) -> str:
    """``MPC``, ``DR-MPC w/ OOD (table1 runs)``, ..."""
    if policy.row in ROW_LABELS:
        return ROW_LABELS[policy.row]
    name, _, rest = policy.row.partition(" (")
    base = ROW_LABELS.get(name) or LABELS.get(name, name)
    if not rest:
        return base
    if not policy.is_checkpoint:
        return f"{base} ({rest.rstrip(')')})"
    grid, _, tag = rest.rstrip(")").partition(", ")
    return f"{base} ({grid} runs" + (f", {tag})" if tag else ")")


def collect(
    out: str | Path,
    policies: Sequence[StressPolicy],
    scenarios: Sequence[str],
    episodes: int,
    seed: int = 0,
) -> list[StressRow]:
    """The rows, from the evaluations in ``out`` that match (others are left out)."""
    root = Path(out)
    rows: dict[str, StressRow] = {}
    for p in policies:
        row = rows.setdefault(p.row, StressRow(p.row, row_label(p), (), {}))
        rows[p.row] = StressRow(row.name, row.label, (*row.keys, p.key), row.summaries)
        for s in scenarios:
            data = read_eval(eval_path(root, p, s), eval_meta(p, s, episodes, seed))
            if data is not None:
                row.summaries.setdefault(s, []).append(data)
    return list(rows.values())


def _short(scenario: str) -> str:
    return Path(scenario).stem.removeprefix("stress-")


def _pivot(rows: Sequence[StressRow], scenarios: Sequence[str], key: str, title: str) -> list[str]:
    head = ["Policy", *(_short(s) for s in scenarios), "Seeds"]
    lines = [title, "", "| " + " | ".join(head) + " |"]
    lines.append("|" + "|".join(["---", *(":---:" for _ in scenarios), "---:"]) + "|")
    for r in rows:
        seeds = max((r.runs(s) for s in scenarios), default=0)
        cells = [r.cell(s, key).text for s in scenarios]
        lines.append("| " + " | ".join([r.label, *cells, str(seeds)]) + " |")
    return lines


def format_markdown(
    rows: Sequence[StressRow], scenarios: Sequence[str], episodes: int, seed: int
) -> str:
    """The benchmark's Markdown: SR and SHRR by scenario, the raise split, every metric."""
    lines = _pivot(rows, scenarios, "sr", "**Stress benchmark: success rate (SR ↑)**")
    lines += [""]
    lines += _pivot(rows, scenarios, "shrr", "**Safety-human raise rate (SHRR ↓, the paper's)**")
    lines += ["", "**Safety-human raises by who closed the gap (SHRR stopped / SHRR moving)**", ""]
    lines.append("| " + " | ".join(["Policy", *(_short(s) for s in scenarios)]) + " |")
    lines.append("|" + "|".join(["---", *(":---:" for _ in scenarios)]) + "|")
    for r in rows:
        cells = []
        for s in scenarios:
            a, b = r.cell(s, "shrr_stopped").mean, r.cell(s, "shrr_moving").mean
            cells.append("-" if a is None or b is None else f"{a:.2f} / {b:.2f}")
        lines.append("| " + " | ".join([r.label, *cells]) + " |")
    lines += ["", "**Every metric, scenario by scenario**", ""]
    head = ["Scenario", "Policy", *(h for _, h in METRICS), "Seeds"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "|".join(["---", "---", *(":---:" for _ in METRICS), "---:"]) + "|")
    for s in scenarios:
        for r in rows:
            if not r.runs(s):
                continue
            cells = [r.cell(s, k).text for k, _ in METRICS]
            lines.append("| " + " | ".join([_short(s), r.label, *cells, str(r.runs(s))]) + " |")
    lines += ["", LEGEND, "", INTERVAL_NOTE, ""]
    lines.append(
        f"{episodes} episodes per policy and scenario, the same episodes for every policy "
        f"(evaluation seed {seed}), each policy in the package's default environment (the "
        "paper's settings) with the scenario's crowd; the learned DR-MPC w/ OOD rows fall back "
        "on the heuristic's default commit rule, except where a row names "
        "heuristic.rule=nearest (the paper's rule)."
    )
    lines += ["", "Scenarios:", ""]
    lines += [f"- `{s}`: {SCENARIO_NOTES.get(s, 'a scenario file')}" for s in scenarios]
    missing = [f"{r.label} on {_short(s)}" for r in rows for s in scenarios if not r.runs(s)]
    if missing:
        lines += ["", f"Not evaluated yet: {', '.join(missing)}."]
    return "\n".join(lines) + "\n"


def format_csv(rows: Sequence[StressRow], scenarios: Sequence[str]) -> str:
    """One line per scenario and row: each metric's value and 95% interval."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = [f"{k}{x}" for k, _ in METRICS for x in ("", "_low", "_high")]
    w.writerow(["scenario", "row", "label", "seeds", *cols])
    for s in scenarios:
        for r in rows:
            if not r.runs(s):
                continue
            vals: list[str] = []
            for k, _ in METRICS:
                c = r.cell(s, k)
                vals += ["" if v is None else f"{v:.6g}" for v in (c.mean, c.low, c.high)]
            w.writerow([s, r.name, r.label, r.runs(s), *vals])
    return buf.getvalue()


def _plain(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in summary.items() if k not in ("episode_outcomes", "evaluation")}


def write_stress_tables(
    out: str | Path,
    policies: Sequence[StressPolicy],
    scenarios: Sequence[str],
    episodes: int,
    seed: int = 0,
) -> tuple[Path, str]:
    """Write ``stress.md``, ``stress.csv`` and ``stress.json`` into ``out``.

    Returns:
        ``(the Markdown file, its text)``.
    """
    from drmpc.core.files import atomic_write_json, atomic_write_text

    root = Path(out)
    rows = collect(root, policies, scenarios, episodes, seed)
    text = format_markdown(rows, scenarios, episodes, seed)
    md = root / f"{STRESS_FILE}.md"
    atomic_write_text(md, text)
    atomic_write_text(root / f"{STRESS_FILE}.csv", format_csv(rows, scenarios))
    by_key = {p.key: p for p in policies}
    atomic_write_json(
        root / f"{STRESS_FILE}.json",
        {
            "episodes": episodes,
            "seed": seed,
            "scenarios": list(scenarios),
            "rows": [
                {
                    "name": r.name,
                    "label": r.label,
                    "policies": {k: by_key[k].policy for k in r.keys},
                    "cells": {
                        s: {
                            k: {"mean": c.mean, "low": c.low, "high": c.high}
                            for k, _ in METRICS
                            for c in [r.cell(s, k)]
                        }
                        for s in scenarios
                        if r.runs(s)
                    },
                    "summaries": {
                        s: [_plain(x) for x in r.summaries.get(s, [])] for s in scenarios
                    },
                }
                for r in rows
            ],
        },
    )
    return md, text
