"""Torch's intra-op thread count, set from a ``threads`` setting (see :mod:`drmpc.core.threads`)."""

from __future__ import annotations

import torch

from drmpc.core.threads import resolve_threads


def configure_torch_threads(requested: int) -> int:
    """Set torch's intra-op thread count from a ``threads`` setting; returns the count used."""
    n = resolve_threads(requested)
    torch.set_num_threads(n)
    return n
