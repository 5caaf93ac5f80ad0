"""Where a scenario's roaming humans spawn and pick goals (the paper's circle, or a box)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Arena:
    """Where roaming humans spawn and pick goals.

    ``kind == "circle"``: the paper's crowd: spawn on a circle of ``radius`` about
    ``center`` with the goal at the antipode, new goals on the same circle.
    ``kind == "box"``: spawn points and goals drawn uniformly in ``bounds``
    (xmin, ymin, xmax, ymax), used by custom scenarios' ``arena``.
    """

    kind: str
    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 5.0
    bounds: tuple[float, float, float, float] = (-5.0, -5.0, 5.0, 5.0)
