"""Human motion models behind the :class:`~drmpc.sim.humans.base.HumanModel` interface.

``orca`` (the paper's crowd), ``social_force`` (for sim-to-sim checks), ``replay`` (recorded
ETH/UCY pedestrians) and standing people only; :func:`make_human_model` picks one from the
crowd configuration.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from drmpc.core.config import CrowdConfig
from drmpc.core.names import HUMAN_MODELS
from drmpc.scenario.arena import Arena
from drmpc.sim.humans.base import HumanModel, HumanPlan
from drmpc.sim.humans.mixture import MixtureHumans, PathStandingHumans
from drmpc.sim.humans.orca import OrcaHumans
from drmpc.sim.humans.pedestrians import (
    BUILTIN_LOGS,
    PedestrianLog,
    PedestrianLogError,
    builtin_log,
    load_pedestrian_log,
)
from drmpc.sim.humans.replay import ReplayHumans, ReplaySpec
from drmpc.sim.humans.social_force import SocialForceHumans
from drmpc.sim.humans.spawn import SpawnError
from drmpc.sim.humans.static import StaticHumans

if TYPE_CHECKING:
    from collections.abc import Callable

    from drmpc.scenario.path import ReferencePath

__all__ = [
    "BUILTIN_LOGS",
    "HUMAN_MODELS",
    "HumanModel",
    "HumanPlan",
    "MixtureHumans",
    "OrcaHumans",
    "PedestrianLog",
    "PathStandingHumans",
    "PedestrianLogError",
    "ReplayHumans",
    "ReplaySpec",
    "SocialForceHumans",
    "SpawnError",
    "StaticHumans",
    "builtin_log",
    "load_pedestrian_log",
    "make_human_model",
]


def make_human_model(
    crowd: CrowdConfig,
    arena: Arena,
    static: ArrayLike | None = None,
    replay: ReplaySpec | None = None,
    *,
    dt: float = 0.25,
    current_path: Callable[[], ReferencePath] | None = None,
) -> HumanModel:
    """Build the human model a scenario asks for.

    Args:
        crowd: the crowd configuration; ``crowd.model`` selects the model.
        arena: where roaming humans spawn and pick goals (unused by replay).
        static: ``(k, 2)`` standing humans, extra slots in every model.
        replay: the log to replay; required when ``crowd.model == "replay"``.
        dt: step length of the warm-start steps run inside ``reset`` (the control period).
        current_path: returns the path of the traversal being started; needed by a crowd
            mixture that can put people on the path (``crowd.mixture.standing > 0``).

    Returns:
        ``MixtureHumans`` when ``crowd.mixture`` can draw another crowd than ORCA;
        ``ReplayHumans`` for ``replay``; ``StaticHumans`` when ``crowd.count`` is 0 (only
        standing people, possibly none); otherwise ``OrcaHumans`` or ``SocialForceHumans``.

    Raises:
        ValueError: unknown model, ``replay`` without a spec, or a mixture with standing
            people and no ``current_path``.

    """
    if crowd.model not in HUMAN_MODELS:
        raise ValueError(
            f"unknown human model {crowd.model!r}; expected one of {', '.join(HUMAN_MODELS)}"
        )
    static_xy = np.zeros((0, 2)) if static is None else static
    if crowd.mixture.active:
        if current_path is None and crowd.mixture.standing > 0:
            raise ValueError("a crowd mixture with standing people needs current_path")
        return MixtureHumans(crowd, arena, static_xy, current_path or _no_path, dt=dt)
    if crowd.model == "replay":
        if replay is None:
            raise ValueError("human model 'replay' needs a replay log (ReplaySpec)")
        return ReplayHumans(
            replay, crowd.radius, static_xy, min_spacing_robot=crowd.min_spacing_robot
        )
    if crowd.count == 0:
        return StaticHumans(static_xy, crowd.radius)
    if crowd.model == "orca":
        return OrcaHumans(crowd, arena, static_xy, warm_start_dt=dt)
    return SocialForceHumans(crowd, arena, static_xy, warm_start_dt=dt)


def _no_path() -> ReferencePath:
    raise RuntimeError("this crowd mixture was built without current_path")
