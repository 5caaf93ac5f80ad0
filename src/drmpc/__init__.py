"""drmpc: Deep Residual Model Predictive Control for social navigation.

An implementation of Han et al., "DR-MPC: Deep Residual Model Predictive Control for
Real-world Social Navigation" (RA-L 2025): a path-tracking MPC blended with a discrete
soft actor-critic policy that learns when and how far to depart from it around people.
"""

from gymnasium.envs.registration import register as _register

from drmpc.core.threads import set_omp_defaults as _set_omp_defaults

__version__ = "0.1.0"

# Before anything imports torch or faiss: their OpenMP runtimes read the wait policy once.
_set_omp_defaults()

# Registered on import so that ``gymnasium.make("drmpc/PathCrowd-v0")`` works after
# ``import drmpc``; the entry point is resolved lazily.
_register(id="drmpc/PathCrowd-v0", entry_point="drmpc.env.crowd_env:PathCrowdEnv")
