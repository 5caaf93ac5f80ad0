"""Tiny experiment grids: the overrides that make each run a few seconds long."""

# Tiny runs: a few updates on small batches, a checkpoint half way, no TensorBoard.
FAST = {
    "train.batch_size": 8,
    "train.warmup_steps": 10,
    "train.log_every": 10,
    "train.window": 20,
    "train.checkpoint_every": 20,
    "train.tensorboard": False,
    "train.threads": 1,
    # What the command line pins for the paper's tables, so its grids and these agree.
    "env.heuristic.rule": "nearest",
}
STEPS = 40


def with_fast(kwargs):
    """A grid call's keyword arguments with FAST on top of the base overrides it was given."""
    return {**kwargs, "base_overrides": {**(kwargs.get("base_overrides") or {}), **FAST}}
