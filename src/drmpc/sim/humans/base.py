"""The small interface every human motion model implements.

A model owns a fixed number of *slots*. Each slot holds at most one human at a time; its
``ids`` entry names who is in it (stable across steps, ``-1`` when the slot is empty), so the
observation builder can keep per-person histories and restart one when a new person takes
a slot (replayed pedestrians enter and leave).

Step order (ref): :meth:`HumanModel.plan` computes every human's velocity from the current
state S, the robot then moves, then :meth:`HumanModel.advance` moves the humans.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class HumanPlan:
    """Velocities the humans chose for this step.

    Attributes:
        velocities: ``(n, 2)`` velocities with the robot present (what they will do).
        counterfactual: ``(n, 2)`` velocities they would have chosen without the robot;
            the disturbance reward compares the two. Equal to ``velocities`` for models that
            do not react to the robot (replay, static).
    """

    velocities: FloatArray
    counterfactual: FloatArray


class HumanModel(ABC):
    """A group of humans simulated together (roaming humans plus any static ones)."""

    radius: float

    @property
    @abstractmethod
    def num_slots(self) -> int:
        """Number of slots (fixed for the model's lifetime)."""

    @property
    @abstractmethod
    def positions(self) -> FloatArray:
        """``(num_slots, 2)`` current positions (meaningless where not ``active``)."""

    @property
    @abstractmethod
    def velocities(self) -> FloatArray:
        """``(num_slots, 2)`` velocities of the last step (of the warm start after a reset)."""

    @property
    @abstractmethod
    def active(self) -> NDArray[np.bool_]:
        """``(num_slots,)`` which slots hold a human now."""

    @property
    @abstractmethod
    def ids(self) -> NDArray[np.int64]:
        """``(num_slots,)`` identity of the human in each slot, ``-1`` for an empty slot."""

    @abstractmethod
    def reset(self, rng: np.random.Generator, robot_xy: FloatArray, robot_radius: float) -> None:
        """Place the humans for a new run; all randomness comes from ``rng``."""

    @abstractmethod
    def plan(self, robot_xy: FloatArray, robot_velocity: FloatArray, dt: float) -> HumanPlan:
        """Choose every human's velocity for the next ``dt`` from the current state.

        Args:
            robot_xy: robot position.
            robot_velocity: robot's current world-frame velocity (the humans see it as an
                agent moving with its real velocity).
            dt: step length in seconds.
        """

    def new_traversal(
        self, rng: np.random.Generator, robot_xy: FloatArray, robot_radius: float
    ) -> bool:
        """Hear that the continuous task starts its next path; the crowd carries on.

        Called after a success, an end deviation or a timeout. Nothing happens here;
        :class:`~drmpc.sim.humans.mixture.MixtureHumans` draws its next crowd.

        Returns:
            Whether the people changed (then the caller observes them afresh).
        """
        return False

    def jitter(self, rng: np.random.Generator, std: float) -> None:
        """Move every walking human by a normal offset of ``std`` metres per axis.

        A diagnostic perturbation (how sensitive is the future to where people are, to
        within perception's precision?); models whose people do not walk on their own
        (replayed, standing) keep them where they are.
        """
        return None

    @abstractmethod
    def advance(self, velocities: FloatArray, dt: float) -> None:
        """Move the humans with ``velocities`` for ``dt`` and update goals / entries."""
