"""Crash-safe files for training runs: atomic writes, safe checkpoint loading, metrics.

Checkpoints are shared between people, so loading never executes code from the file:
``torch.load(..., weights_only=True)`` accepts only tensors and plain containers.
Everything is written to a temporary file in the destination folder and renamed into place,
so a run killed mid-write leaves the previous file intact.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

CHECKPOINT_FORMAT = 1
"""Version of the checkpoint layout; bumped when it changes incompatibly."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (corrupt, wrong kind, mismatched config)."""


def _atomic_write(path: Path, write: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates 0600 files; give the result the usual permissions (umask applied).
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Delete the temporary files that writes killed mid-way left in ``folder``.

    Only names of this module's own temporaries (``.<name>.<random>.tmp``) are touched; call
    it when a run starts, while no other process writes into the folder.

    Returns:
        The files removed.
    """
    removed = []
    root = Path(folder)
    if root.is_dir():
        for f in root.glob(".*.tmp"):
            if f.is_file():
                f.unlink(missing_ok=True)
                removed.append(f)
    return removed


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically; a file that already holds it is left untouched.

    Leaving an identical file alone keeps committed outputs (tables, ``grid.json``) unchanged
    when a command is re-run and nothing changed.
    """
    path = Path(path)
    data = text.encode()
    try:
        if path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data:
            return
    except OSError:
        pass  # unreadable: write it
    _atomic_write(path, lambda f: f.write(data))


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON atomically."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def to_storable(obj: Any) -> Any:
    """Convert numpy arrays (recursively) to tensors so ``weights_only`` loading accepts them."""
    if isinstance(obj, np.ndarray):
        # np.array, not np.ascontiguousarray, which turns 0-d arrays into 1-d ones.
        return {"__ndarray__": torch.from_numpy(np.array(obj, order="C", copy=True))}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Mapping):
        # Keys stay as they are: optimiser state dicts are keyed by parameter index (int).
        return {k: to_storable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return (
            [to_storable(v) for v in obj]
            if isinstance(obj, list)
            else {"__tuple__": [to_storable(v) for v in obj]}
        )
    return obj


def from_storable(obj: Any) -> Any:
    """Inverse of :func:`to_storable`."""
    if isinstance(obj, dict):
        if "__ndarray__" in obj and len(obj) == 1:
            return obj["__ndarray__"].numpy().copy()
        if "__tuple__" in obj and len(obj) == 1:
            return tuple(from_storable(v) for v in obj["__tuple__"])
        return {k: from_storable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_storable(v) for v in obj]
    return obj


def save_checkpoint(path: str | Path, payload: Mapping[str, Any]) -> None:
    """Atomically save ``payload`` (tensors, numpy arrays and plain containers)."""
    data = {"format": CHECKPOINT_FORMAT, **to_storable(dict(payload))}
    _atomic_write(Path(path), lambda f: torch.save(data, f))


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict[str, Any]:
    """Load a checkpoint safely.

    Args:
        path: the file.
        kind: expected value of the payload's ``"kind"`` field, or ``None`` for any.

    Raises:
        CheckpointError: missing, corrupt or not a drmpc checkpoint, or of another kind.
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"checkpoint {p} does not exist")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        # torch's own message for a non-checkpoint suggests weights_only=False: never do that.
        raise CheckpointError(
            f"checkpoint {p} is corrupt or not a drmpc checkpoint "
            f"(unreadable as a safe torch file: {type(exc).__name__})"
        ) from exc
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {p} is not a drmpc checkpoint (format {CHECKPOINT_FORMAT})"
        )
    data = from_storable(data)
    if kind is not None and data.get("kind") != kind:
        raise CheckpointError(f"checkpoint {p} holds a {data.get('kind')!r}, expected a {kind!r}")
    return data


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


def read_metrics(path: str | Path) -> list[dict[str, float]]:
    """Read a ``metrics.jsonl`` file written by :class:`MetricsLog`."""
    out = []
    for line in Path(path).read_text().splitlines():
        if line.strip():
            out.append(json.loads(line))
    return out
