"""How the tables show numbers: metric ranges, clipped intervals, legends, durations."""

from __future__ import annotations

RATE = (0.0, 1.0)
"""The range of a share: an outcome rate, a failed share, a CVMM share."""


BOUNDS: dict[str, tuple[float | None, float | None]] = {
    "sr": RATE,
    "edr": RATE,
    "shrr": RATE,
    "scrr": RATE,
    "atr": RATE,
    "nnt": (0.0, None),
    "disturbance": (0.0, None),
    "deviation": (0.0, None),
}
"""The range of each table metric (``None``: unbounded on that side), to which a cell's
interval is clipped; :func:`metric_bounds` adds the shares of the training tables."""


LEGEND = (
    "SR: success rate; EDR: end-deviation rate; SHRR: safety-human raise rate; SCRR: "
    "safety-corridor raise rate; ATR: actuation termination rate (the shares of the evaluation "
    "episodes that ended in each outcome; they sum to 1); NNT: normalised navigation time, "
    "seconds per metre of path over the successful episodes (1.00: the whole path at 1 m/s); "
    "Return: the reward summed over an evaluation episode, under the paper's reward; "
    "↑ higher is better, ↓ lower is better; Runs: training seeds averaged (done/planned when "
    "fewer than planned)."
)
"""The metric legend under the main table."""


INTERVAL_NOTE = (
    "A cell is the mean ± the half-width of the 95% confidence interval across training seeds "
    "(Student's t; one seed: the value alone). Where that interval leaves the metric's range "
    "(a rate below 0 or above 1), the cell gives the mean and the interval clipped to the "
    "range instead, as in 0.02 [0.00, 0.06]."
)
"""How to read a cell, under the main table."""


RETURN_LEGEND = (
    "reward: the training reward summed over the first 5,000 and 10,000 data steps and over "
    "the whole run; failed: the share of the training episodes (path traversals) that ended in "
    "any outcome but success, over the first 10,000 steps and over all."
)
"""The legend under the training-return table."""


CVMM_LEGEND = (
    "of CVMM triggers: the share of the steps at which the CVMM check overrode the policy "
    "where the policy's own action would have raised the safety-human check at the next step; "
    "of heuristic raises: the share of the heuristic's own safety-human raises at which the "
    "policy's action would have raised it too; first / last 10,000: the data steps of training "
    "counted."
)
"""The legend under the CVMM-check table."""


_CLIP_TOLERANCE = 1e-9


def metric_bounds(key: str) -> tuple[float | None, float | None] | None:
    """The range of a table column's metric, ``None`` when it is unbounded (a return)."""
    if key in BOUNDS:
        return BOUNDS[key]
    if key.startswith(("failed_share", "trigger_raise", "heuristic_raise_raise")):
        return RATE
    return None


def format_cell(
    mean: float | None,
    ci: float | None,
    spec: str = ".2f",
    bounds: tuple[float | None, float | None] | None = None,
) -> str:
    """``mean ± ci``, the mean alone without an interval, ``-`` without a value.

    When ``bounds`` is given and ``mean ± ci`` reaches outside it (a rate's interval below 0
    or above 1), the cell is ``mean [low, high]`` with the interval clipped to the range
    instead, so that no cell shows impossible values such as ``5% ± 14%``.

    Args:
        mean: the value.
        ci: the 95% half-width.
        spec: format specification of the numbers.
        bounds: ``(low, high)`` range of the metric, ``None`` on an unbounded side.
    """
    if mean is None:
        return "-"
    if ci is None:
        return f"{mean:{spec}}"
    low, high = mean - ci, mean + ci
    lo, hi = bounds if bounds is not None else (None, None)
    below = lo is not None and low < lo - _CLIP_TOLERANCE
    above = hi is not None and high > hi + _CLIP_TOLERANCE
    if below or above:
        if lo is not None:
            low = max(low, lo)
        if hi is not None:
            high = min(high, hi)
        return f"{mean:{spec}} [{low:{spec}}, {high:{spec}}]"
    return f"{mean:{spec}} ± {ci:{spec}}"


def format_duration(seconds: float) -> str:
    """``42 s``, ``12.5 min`` or ``3.20 h``."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"
