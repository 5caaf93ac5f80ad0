"""Checkpoint files: tensors, numpy arrays and plain containers, loaded without running code.

Checkpoints are shared between people, so loading never executes code from the file:
``torch.load(..., weights_only=True)`` accepts only tensors and plain containers.  Writes go
through :mod:`drmpc.core.files`' atomic rename.  Every checkpoint carries the SHA-256 of its
content (names, types, shapes and bytes of every entry), checked at load, so that a damaged
or edited file (flipped bytes in the tensor data, a relabelled kind) is refused instead of
silently changing behaviour.  It protects integrity, not authorship: whoever can write the
file can write a matching digest.
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from drmpc.core.files import CheckpointError, atomic_write

CHECKPOINT_FORMAT = 1
"""Version of the checkpoint layout; bumped when it changes incompatibly."""
DIGEST_KEY = "sha256"
"""Top-level entry holding the content digest (absent from checkpoints written before it)."""


def _feed(h: Any, obj: Any) -> None:
    """Feed ``obj`` to the hash ``h`` in a canonical, type-tagged order."""
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous().reshape(-1)
        h.update(f"T{t.dtype}{tuple(obj.shape)}".encode())
        if t.numel():
            h.update(t.view(torch.uint8).numpy().tobytes())
    elif isinstance(obj, Mapping):
        items = sorted(obj.items(), key=lambda kv: (type(kv[0]).__name__, repr(kv[0])))
        h.update(f"D{len(items)}".encode())
        for k, v in items:
            h.update(f"K{type(k).__name__}:{k!r}".encode())
            _feed(h, v)
    elif isinstance(obj, (list, tuple)):
        h.update(f"L{type(obj).__name__}{len(obj)}".encode())
        for v in obj:
            _feed(h, v)
    else:
        h.update(f"S{type(obj).__name__}:{obj!r}".encode())


def content_digest(data: Mapping[str, Any]) -> str:
    """SHA-256 of a stored checkpoint's entries, its own digest entry excluded."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in data.items() if k != DIGEST_KEY})
    return h.hexdigest()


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
    data.pop(DIGEST_KEY, None)
    data[DIGEST_KEY] = content_digest(data)
    atomic_write(Path(path), lambda f: torch.save(data, f))


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict[str, Any]:
    """Load a checkpoint safely.

    Args:
        path: the file.
        kind: expected value of the payload's ``"kind"`` field, or ``None`` for any.

    Raises:
        CheckpointError: missing, corrupt or not a drmpc checkpoint, content that does not
            match its digest, or of another kind.  A checkpoint written before digests were
            stored (no digest entry) loads unchecked.
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"checkpoint {p} does not exist")
    try:
        # A damaged file can make torch warn (an odd pickle protocol) before it fails or
        # loads; the outcome is reported in one line below, so its warnings stay quiet.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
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
    stored = data.get(DIGEST_KEY)
    if stored is not None:
        try:
            actual = content_digest(data)
        except Exception as exc:  # an entry of a type the digest cannot read: not ours
            raise CheckpointError(
                f"checkpoint {p} is corrupt (its content cannot be checked: {type(exc).__name__})"
            ) from exc
        if stored != actual:
            raise CheckpointError(
                f"checkpoint {p} fails its content check (sha256 {str(stored)[:12]}... stored, "
                f"{actual[:12]}... found): the file was damaged or edited after it was written"
            )
    data = from_storable(data)
    data.pop(DIGEST_KEY, None)
    if kind is not None and data.get("kind") != kind:
        raise CheckpointError(f"checkpoint {p} holds a {data.get('kind')!r}, expected a {kind!r}")
    return data
