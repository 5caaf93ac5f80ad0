"""Named robot policies for ``drmpc simulate`` and ``drmpc evaluate``.

``mpc`` executes a_MPC; ``orca`` drives the robot with ORCA toward a look-ahead point on the
path (the paper's ORCA baseline); ``heuristic`` executes a_MPC when it passes the CVMM safety
check and the heuristic policy's choice otherwise (paper Section VII); a path to a checkpoint
written by ``drmpc train`` loads the learned policy.
"""

from __future__ import annotations

from pathlib import Path as Path

import numpy as np

from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.eval.runner import Policy
from drmpc.obs.builder import Observation
from drmpc.safety.heuristic import HeuristicPolicy
from drmpc.safety.shield import make_heuristic

BUILTIN_POLICIES = ("mpc", "orca", "heuristic")


class MPCPolicy:
    """Pure path tracking: the first action of the MPC plan (a_MPC)."""

    name = "mpc"

    def reset(self) -> None:
        """Nothing to forget: the environment owns the MPC and its warm start."""

    def act(self, obs: Observation, env: PathCrowdEnv) -> np.ndarray:
        """a_MPC, row 0 of ``obs["mpc_actions"]``."""
        return np.asarray(obs["mpc_actions"][0], dtype=np.float64)


def heuristic_policy_for(env: PathCrowdEnv) -> HeuristicPolicy:
    """The heuristic policy with safety margins and rule taken from ``env``'s own config."""
    c = env.config
    width = env.spec_scenario.corridor_width
    return make_heuristic(c.robot, c.crowd.radius, c.termination, width, c.heuristic)


def make_policy(
    name: str, env: PathCrowdEnv, sample: bool = False, tanh_beta: float | None = None
) -> Policy:
    """Build the policy named ``name`` (a built-in name or a checkpoint file) for ``env``.

    ``sample`` makes a checkpoint act as in training (:class:`~drmpc.policy.checkpoint.
    LearnedPolicy`); the built-in policies are deterministic and ignore it. ``tanh_beta``
    replaces a DR-MPC checkpoint's learned tanh(beta) (see :func:`~drmpc.policy.checkpoint.
    load_policy`); a built-in policy with it is an error.

    Raises:
        ValueError: an unknown name that is not an existing file.
        FileNotFoundError: a checkpoint path (``*.pt`` or with a folder) that does not exist.
    """
    if tanh_beta is not None and not Path(name).is_file():
        raise ValueError(f"tanh_beta applies to a DR-MPC checkpoint, not to policy {name!r}")
    if name == "mpc":
        return MPCPolicy()
    if name == "orca":
        from drmpc.eval.orca_robot import OrcaRobotPolicy

        return OrcaRobotPolicy(env)
    if name == "heuristic":
        return heuristic_policy_for(env)
    path = Path(name)
    if path.is_file():
        from drmpc.policy.checkpoint import load_policy

        return load_policy(name, env, sample=sample, tanh_beta=tanh_beta)
    if path.suffix == ".pt" or len(path.parts) > 1:
        raise FileNotFoundError(f"no such file: {name} (policy: a checkpoint of 'drmpc train')")
    raise ValueError(
        f"unknown policy {name!r}: use one of {', '.join(BUILTIN_POLICIES)} "
        "or the path of a checkpoint written by 'drmpc train'"
    )
