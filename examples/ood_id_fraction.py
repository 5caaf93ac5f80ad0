"""How many recent states a trained DR-MPC w/ OOD checkpoint counts as in-distribution.

The checkpoint carries the OOD index of its last refit: the L2-normalised latent of every
replay state, in buffer order. The newest ``--holdout`` states are queried against the older
ones (K-th neighbour distance against the mean (s, s') distance at ``--progress``), once with
the paper's like-for-like Euclidean comparison and once with the reference code's comparison
of faiss's squared distance against the Euclidean threshold.

    .venv/bin/python examples/ood_id_fraction.py results/table1/runs/dr-mpc-ood-seed0/final.pt
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from drmpc.policy.checkpoint import CheckpointError, load_policy_checkpoint
from drmpc.safety.ood import KNNOODDetector


def main(argv: list[str] | None = None) -> int:
    """Print the ID fraction of the held-out states under both comparisons."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="a dr-mpc-ood policy checkpoint (final.pt)")
    parser.add_argument("--holdout", type=int, default=500, help="newest states queried")
    parser.add_argument("--progress", type=float, default=1.0, help="training progress 0-1")
    args = parser.parse_args(argv)
    try:
        policy = load_policy_checkpoint(args.checkpoint)
    except CheckpointError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    if policy.detector is None or not policy.detector.fitted:
        parser.exit(2, f"{parser.prog}: error: {args.checkpoint} has no fitted OOD index\n")
    state = policy.detector.state_dict()
    vectors = np.asarray(state["vectors"], dtype=np.float32)
    most = len(vectors) - policy.detector.config.k
    if not 0 < args.holdout <= most:
        parser.exit(2, f"{parser.prog}: error: --holdout must be in 1..{most}\n")
    older, newest = vectors[: -args.holdout], vectors[-args.holdout :]
    print(f"{args.checkpoint}: {len(vectors)} indexed states, newest {args.holdout} queried")
    for squared in (False, True):
        cfg = dataclasses.replace(policy.detector.config, compare_squared_distance=squared)
        det = KNNOODDetector(cfg, dim=policy.detector.dim)
        det.load_state_dict({"vectors": older, "pair_distance": state["pair_distance"]})
        ident = det.is_in_distribution(newest, args.progress)
        kth = det.kth_distance(newest)
        name = "squared vs Euclidean (reference code)" if squared else "Euclidean (paper)"
        print(
            f"  {name}: ID fraction {ident.mean():.2f}; K = {cfg.k}, K-th distance median "
            f"{np.median(kth):.3f}, threshold {det.threshold(args.progress):.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
