"""Every list of names the package accepts, each kept here once.

The command line, the config validators and the scenario parser all read these tuples, so
that adding a model or a pedestrian log is one edit. Nothing here imports torch.
"""

from __future__ import annotations

MODELS: tuple[str, ...] = ("dr-mpc", "dr-mpc-ood", "drl", "residual-drl")
"""Models ``drmpc train --model`` trains and a policy checkpoint may hold (Table I's
learned rows): DR-MPC, DR-MPC with the OOD + CVMM pipeline, naive DRL, residual DRL."""

REMOTE_MODELS: tuple[str, ...] = ("dr-mpc", "dr-mpc-ood")
"""Models the actor-learner mode (``drmpc learner``) trains: the paper's real-robot runs."""

HUMAN_MODELS: tuple[str, ...] = ("orca", "social_force", "replay")
"""Values of ``CrowdConfig.model`` and of a scenario file's ``humans.model``."""

BUILTIN_LOGS: tuple[str, ...] = ("eth", "hotel", "zara1")
"""Pedestrian logs shipped in ``drmpc/data/pedestrians`` (ETH/UCY) that replay may name."""
