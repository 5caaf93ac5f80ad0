"""The actors' deterministic forward pass, compiled with ``torch.compile`` for control ticks.

At batch 1 the eager forward pass is some 1,300 small PyTorch operations, so its time is
dispatch overhead rather than arithmetic. Inductor fuses them into a few generated C++ kernels:
the DR-MPC actor's forward at batch 1 goes from 1.68 ms to 0.61 ms on one core of this
package's development machine (``benchmarks/bench_controller.py --compile`` has the
tick-level figures).

The graph is traced once for the observation layout, over a GRU plan that runs every history
step (:func:`~drmpc.policy.networks.prepare_inputs` with ``static_plan=True``), so no input of
those shapes recompiles it. Parameters are read at every call, so weights copied into the
actor in place (:func:`~drmpc.policy.checkpoint.apply_policy_weights`) take effect at once.

Compiling needs a C++ compiler (Inductor's CPU backend) and takes tens of seconds; Inductor's
on-disk cache makes later compiles of the same network faster. Only the deterministic mode is
compiled: exploring (sampling with a generator) stays eager.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from drmpc.policy.networks import DRMPCActor, obs_to_tensors, prepare_inputs

InferenceFn = Callable[[Mapping[str, Tensor]], Any]
"""Observation tensors (batch first) -> the actor's output tuple, deterministic mode."""

# Dynamo warns that the profiler's record_function ranges are dropped from the graph; that
# is expected here and says nothing to a user.
_QUIET_LOGGERS = ("torch._logging._internal", "torch._dynamo")


def compile_deterministic(
    actor: nn.Module, example: Mapping[str, np.ndarray], device: torch.device | str = "cpu"
) -> InferenceFn:
    """Compile ``actor``'s deterministic forward for observations shaped like ``example``.

    Args:
        actor: a DR-MPC or Gaussian actor (its current and later weights are used).
        example: one observation or a batch (the batch size is part of the compiled shapes);
            it is run once here so that the compile cost is paid before the first real call.
        device: where the actor lives.

    Returns:
        A function of observation tensors that returns what ``actor(obs, deterministic=True)``
        returns, computed with identical arithmetic up to float rounding.
    """
    is_drmpc = isinstance(actor, DRMPCActor)

    def forward(obs: Mapping[str, Tensor]) -> Any:
        inp = prepare_inputs(obs, static_plan=True)
        if is_drmpc:
            return actor(inp, deterministic=True, exploration_std=0.0)
        return actor(inp, deterministic=True)

    graph = torch.compile(forward, dynamic=False, fullgraph=True)

    def compiled(obs: Mapping[str, Tensor]) -> Any:
        # One grad mode for every call: a different one would fail dynamo's guards and
        # compile a second graph.
        with torch.inference_mode():
            return graph(obs)

    loggers = [logging.getLogger(name) for name in _QUIET_LOGGERS]
    levels = [lg.level for lg in loggers]
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        compiled(obs_to_tensors(example, device))
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)
    return compiled
