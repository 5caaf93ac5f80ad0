"""Which machine and software a training start ran on.

A resumed run is bit-identical to an uninterrupted one on the same machine (the trainer's
resume tests check it), but not necessarily on another: torch's CPU kernels, oneDNN and Faiss
choose instruction paths and blocking by CPU, so the same float32 sums can come out in a
different order and differ in the last bits, and the categorical action sampling can turn such
a difference into a different trajectory within a few hundred steps. Table II's ``no-r_act``
seed 1, resumed at step 5,000 on a different AMD EPYC than the one that wrote its checkpoint,
parted from its twin runs there. Checkpoints therefore record :func:`machine_info`, and a
resume names what changed (:func:`machine_changes`), so that a user comparing runs knows which
ones are exact continuations.
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: Fields that can change floating-point results; the rest (host name, clock) are recorded
#: for the reader but do not make a resume inexact.
NUMERIC_FIELDS = (
    "cpu",
    "cpu_family",
    "cpu_model",
    "torch",
    "torch_cpu_capability",
    "torch_threads",
    "numpy",
    "faiss",
)


def _cpuinfo(path: Path = Path("/proc/cpuinfo")) -> dict[str, str]:
    """The first processor's fields of ``/proc/cpuinfo`` (empty where there is none)."""
    fields: dict[str, str] = {}
    try:
        text = path.read_text()
    except OSError:
        return fields
    for line in text.splitlines():
        if not line.strip():
            break  # the first processor's block ends at the first blank line
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    return fields


def machine_info() -> dict[str, Any]:
    """Describes this process's machine and numeric software.

    Returns:
        A JSON-ready dict: ``host``; ``cpu`` (model name), ``cpu_family``, ``cpu_model``
        and ``cpu_mhz`` from ``/proc/cpuinfo`` where it exists (else ``platform``'s
        processor name and empty fields); ``logical_cpus``; ``python``, ``numpy``, ``torch``
        and ``faiss`` versions; ``torch_cpu_capability`` (the SIMD level torch dispatches
        to, e.g. ``AVX2``) and ``torch_threads``.
    """
    import numpy as np
    import torch

    info = _cpuinfo()
    try:
        import faiss

        faiss_version = str(faiss.__version__)
    except ImportError:  # the OOD detector's dependency; absent only in trimmed installs
        faiss_version = ""
    return {
        "host": platform.node(),
        "cpu": info.get("model name") or platform.processor() or platform.machine(),
        "cpu_family": info.get("cpu family", ""),
        "cpu_model": info.get("model", ""),
        "cpu_mhz": info.get("cpu MHz", ""),
        "logical_cpus": os.cpu_count() or 0,
        "python": platform.python_version(),
        "numpy": str(np.__version__),
        "torch": str(torch.__version__),  # a TorchVersion, which a safe load would refuse
        "torch_cpu_capability": str(torch.backends.cpu.get_cpu_capability()),
        "torch_threads": torch.get_num_threads(),
        "faiss": faiss_version,
        "platform": sys.platform,
    }


def machine_changes(before: Mapping[str, Any] | None, now: Mapping[str, Any]) -> list[str]:
    """The numeric fields that differ between two :func:`machine_info` records.

    Args:
        before: the record saved with a checkpoint (``None`` for a checkpoint written before
            records were kept: nothing can be said, so nothing is reported).
        now: this process's record.

    Returns:
        One ``"field: old -> new"`` string per differing field of :data:`NUMERIC_FIELDS`, in
        that order; empty when the resume runs on the same kind of machine and software.
    """
    if not before:
        return []
    return [
        f"{k}: {before.get(k, '?')!s} -> {now.get(k, '?')!s}"
        for k in NUMERIC_FIELDS
        if str(before.get(k, "")) != str(now.get(k, ""))
    ]


def machine_label(info: Mapping[str, Any] | None) -> str:
    """A :func:`machine_info` record in a few words, as the results pages show machines.

    Only what sets a run's pace is kept (CPU, logical CPUs, torch's SIMD level and threads):
    the host name says nothing to a reader, and the library versions are in the record.

    Args:
        info: the record; ``None`` or empty for a run that recorded none.

    Returns:
        ``"AMD EPYC, 2 logical CPUs, AVX512, 1 torch thread"``, or ``"not recorded"``.
    """
    if not info:
        return "not recorded"
    parts = [str(info.get("cpu") or "unknown CPU")]
    if info.get("logical_cpus"):
        parts.append(f"{info['logical_cpus']} logical CPUs")
    if info.get("torch_cpu_capability"):
        parts.append(str(info["torch_cpu_capability"]))
    threads = info.get("torch_threads")
    if threads:
        parts.append(f"{threads} torch thread{'' if threads == 1 else 's'}")
    return ", ".join(parts)
