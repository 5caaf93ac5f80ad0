"""Thread settings that hold up on a machine shared with other programs.

PyTorch's CPU default is one intra-op thread per core, and its OpenMP runtime (GNU libgomp)
spin-waits between parallel regions. Beside another CPU-bound program that is the worst
case: each update's small matrix products fork onto a core the other program holds, and
every join waits for a descheduled thread (measured: 10-20 s per update step instead of
0.25 s, see ``benchmarks/bench_threads.py``). At the paper's network sizes (batch 200,
hidden 64-128) a second thread buys little even on an idle machine, so the package's default
is one intra-op thread per training process, with a passive OpenMP wait policy for whatever
parallel regions remain (faiss's index rebuilds).
"""

from __future__ import annotations

import os

AUTO_TORCH_THREADS = 1
"""Intra-op threads a training process uses when its ``threads`` setting is ``0`` (auto)."""

MAX_THREADS = 256
"""Most threads a setting may ask for (OpenMP aborts the process on absurd counts)."""

OMP_DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE"}
"""OpenMP settings applied (unless the user set them) before torch or faiss start OpenMP."""


def set_omp_defaults() -> None:
    """Apply :data:`OMP_DEFAULTS` to this process's environment, keeping the user's values.

    Takes effect only if OpenMP has not started yet, so ``drmpc`` calls it on import.
    """
    for key, value in OMP_DEFAULTS.items():
        os.environ.setdefault(key, value)


def resolve_threads(requested: int) -> int:
    """Intra-op threads for a ``threads`` setting: ``requested`` if positive, else auto.

    Args:
        requested: the configured count; ``0`` means :data:`AUTO_TORCH_THREADS`.

    Raises:
        ValueError: for a negative count.
    """
    if requested < 0:
        raise ValueError(f"train.threads must be >= 0 (0 = auto), got {requested}")
    return requested if requested > 0 else AUTO_TORCH_THREADS


def physical_memory() -> int:
    """This machine's physical memory in bytes (0 where the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 0
