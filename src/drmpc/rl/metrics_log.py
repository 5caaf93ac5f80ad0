"""Training metrics as JSON lines (and TensorBoard events when enabled)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

from drmpc.core.files import atomic_write_text


class MetricsLog:
    """Training metrics as JSON lines (and TensorBoard events when enabled).

    On resume, lines written after the checkpoint being resumed are dropped, so the log of a
    resumed run equals that of an uninterrupted one.

    Args:
        out_dir: the run folder.
        resume_step: drop records with ``step > resume_step`` (``None``: start fresh).
        tensorboard: also write TensorBoard event files under ``out_dir/tb``.
    """

    def __init__(
        self, out_dir: str | Path, resume_step: int | None = None, tensorboard: bool = True
    ):
        self.path = Path(out_dir) / "metrics.jsonl"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        kept: list[str] = []
        if resume_step is not None and self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    if json.loads(line)["step"] <= resume_step:
                        kept.append(line)
                except (ValueError, KeyError):
                    break  # a torn last line from a crash
        atomic_write_text(self.path, "".join(k + "\n" for k in kept))
        self._file = self.path.open("a")
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # One event file per run: a resume rewrites the kept records into a new file and
            # removes the old ones, instead of adding a file per restart.
            tb_dir = Path(out_dir) / "tb"
            old = sorted(tb_dir.glob("events.out.tfevents.*")) if tb_dir.is_dir() else []
            self._tb = SummaryWriter(str(tb_dir))
            for line in kept:
                rec = json.loads(line)
                step = int(rec.pop("step"))
                for k, v in rec.items():
                    self._tb.add_scalar(k, float(v), step)
            self._tb.flush()
            for f in old:
                f.unlink(missing_ok=True)

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        """Append one record."""
        rec = {"step": step, **{k: float(v) for k, v in metrics.items()}}
        self._file.write(json.dumps(rec, sort_keys=True) + "\n")
        self._file.flush()
        if self._tb is not None:
            for k, v in metrics.items():
                self._tb.add_scalar(k, float(v), step)

    def close(self) -> None:
        """Flush and close the files."""
        self._file.close()
        if self._tb is not None:
            self._tb.close()
