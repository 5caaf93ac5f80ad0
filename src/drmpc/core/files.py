"""Crash-safe files: atomic writes, stale temporaries, JSON, reading metrics logs.

Everything is written to a temporary file in the destination folder and renamed into place,
so a process killed mid-write leaves the previous file intact.  No torch here: the numpy
layers, the tables and the CLI's input checks use these too.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (corrupt, wrong kind, mismatched config)."""


def atomic_write(path: Path, write: Any) -> None:
    """Write ``path`` through ``write(binary_file)`` into a temporary file renamed into place."""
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
    atomic_write(path, lambda f: f.write(data))


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON atomically.

    Infinities stay (``Infinity``, which Python's json reads back): configs hold them, such
    as an unbounded disturbance radius. Output meant for other programs goes through
    :func:`dumps_json` instead.
    """
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def json_safe(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float (numpy ones included) replaced by ``None``."""
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    return obj


def dumps_json(obj: Any, **kwargs: Any) -> str:
    """JSON text that any parser reads: no NaN or Infinity tokens (they become ``null``).

    For results printed for other programs (``--json``); not for configs, whose infinities
    must read back as infinities.
    """
    return json.dumps(json_safe(obj), allow_nan=False, default=_json_default, **kwargs)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def read_metrics(path: str | Path) -> list[dict[str, float]]:
    """Read a ``metrics.jsonl`` file written by :class:`MetricsLog`."""
    out = []
    for line in Path(path).read_text().splitlines():
        if line.strip():
            out.append(json.loads(line))
    return out
