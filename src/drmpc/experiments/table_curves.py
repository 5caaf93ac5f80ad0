"""The training-curve figure of a table's rows (:func:`plot_curves`), with reference levels.

:func:`drmpc.experiments.tables.write_tables` writes it beside a grid's tables, and
``drmpc report`` beside the results pages.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from drmpc.experiments.tables import TableRow

REFERENCE_LEVELS_FILE = "reference_levels.json"
"""Beside a table's curve figure: the cached reward levels of its reference lines."""


def plot_curves(
    rows: Sequence[TableRow],
    out: str | Path,
    levels_cache: str | Path | None = None,
    run_references: bool = True,
) -> Path | None:
    """The training-curve figure of the rows' complete runs, one line per row.

    :func:`drmpc.eval.curves.plot_training_curves` groups runs by the model in their
    ``config.json``; Table II's rows all train ``dr-mpc-ood``, so there each run is shown to
    it through a stand-in folder whose config names the row instead.

    Args:
        rows: the table's rows.
        out: the PNG to write.
        levels_cache: the reference levels' cache (default: ``reference_levels.json``
            beside ``out``).
        run_references: run the reference policies the cache lacks; ``False`` draws only
            the levels it holds and leaves it unchanged.
    """
    from drmpc.eval.curves import plot_training_curves
    from drmpc.eval.reference import reference_levels

    runs = [(row.name, d) for row in rows for d in row.run_dirs]
    if not runs:
        return None
    # The levels of mpc and heuristic in the same task (under the first row's reward: the
    # rows of a reward ablation each train on another one), kept beside the figure.
    envs = {d: json.loads((d / "config.json").read_text()).get("env") for _, d in runs}
    first_env = envs[runs[0][1]]
    levels = reference_levels(
        [d for _, d in runs if envs[d] == first_env],
        cache=levels_cache or Path(out).with_name(REFERENCE_LEVELS_FILE),
        run_missing=run_references,
    )
    models = {d: json.loads((d / "config.json").read_text())["train"]["model"] for _, d in runs}
    if all(models[d] == name for name, d in runs):
        return plot_training_curves([d for _, d in runs], out, reference_levels=levels)
    with tempfile.TemporaryDirectory(prefix="drmpc-curves-") as tmp:
        stand_ins = []
        for name, d in runs:
            s = Path(tmp) / d.name
            s.mkdir()
            (s / "config.json").write_text(json.dumps({"train": {"model": name}}))
            try:
                (s / "metrics.jsonl").symlink_to((d / "metrics.jsonl").resolve())
            except OSError:  # no symlinks here (some file systems): copy instead
                (s / "metrics.jsonl").write_bytes((d / "metrics.jsonl").read_bytes())
            stand_ins.append(s)
        return plot_training_curves(stand_ins, out, reference_levels=levels)
