"""Allowed ranges of configuration fields, checked when a config is constructed.

Each frozen config dataclass lists its numeric fields' ranges in a ``BOUNDS`` class variable
and calls :func:`check_bounds` from ``__post_init__``, so a value that cannot run (a zero
time step, a NaN radius, a history that would need terabytes, a negative seed) is refused
before anything heavy starts, in one line that names the field, the value and the range.

Ranges are the physically or computationally meaningful ones, not the paper's values: the
upper limits are far above any setting in the paper or the reference code and exist so that
a setting cannot imply an impossible allocation or a run that never ends.

The error names the field by its class (``RobotConfig.dt``) when the config is built in
Python; :func:`drmpc.core.config_io.from_dict` and the command line's overrides rename it by
its place in the whole config (``env.robot.dt``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


class ConfigValueError(ValueError):
    """A config field holds a value outside its allowed range.

    Args:
        owner: where the field lives (a class name, or a dotted path such as ``env.robot``).
        field: the field's name.
        problem: what is wrong, starting with "must" (``must be > 0, got 0``).
    """

    def __init__(self, owner: str, field: str, problem: str):
        self.owner, self.field, self.problem = owner, field, problem
        super().__init__(f"{owner}.{field} {problem}" if owner else f"{field} {problem}")

    def within(self, owner: str) -> ConfigValueError:
        """The same error, the field named by its place ``owner`` in the whole config."""
        return ConfigValueError(owner, self.field, self.problem)


@dataclass(frozen=True)
class Bound:
    """The allowed values of one numeric field (or of each item of a tuple field).

    Attributes:
        lo: the lower limit.
        hi: the upper limit (``math.inf`` for none).
        lo_open: ``lo`` itself is excluded.
        hi_open: ``hi`` itself is excluded.
        integer: the value must be an integer (``bool`` is not).
        optional: ``None`` is allowed (it means "off" for that field).
        allow_inf: ``+inf`` is allowed (it means "unlimited", as a sensor range may).
        max_items: for a tuple field, its most items (its items are checked against the
            range); 0 for a scalar field.
    """

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    optional: bool = False
    allow_inf: bool = False
    max_items: int = 0

    def describe(self) -> str:
        """The range in words: ``an integer in [1, 1000]``, ``> 0``, ``in (0, 1]``."""
        kind = "an integer " if self.integer else ""
        if math.isinf(self.lo) and math.isinf(self.hi):
            text = "an integer" if self.integer else "a finite number"
        elif math.isinf(self.hi):
            op = ">" if self.lo_open else ">="
            text = f"{kind}{op} {_num(self.lo)}"
        elif math.isinf(self.lo):
            op = "<" if self.hi_open else "<="
            text = f"{kind}{op} {_num(self.hi)}"
        else:
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            text = f"{kind}in {left}{_num(self.lo)}, {_num(self.hi)}{right}"
        if self.allow_inf:
            text += " or inf"
        if self.optional:
            text += " or null"
        return text

    def admits(self, value: Any) -> bool:
        """Whether ``value`` lies in the range."""
        if value is None:
            return self.optional
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if self.integer and not isinstance(value, int):
            return False
        if isinstance(value, int):  # exact: a huge integer overflows math.isnan
            above = value > self.lo if self.lo_open else value >= self.lo
            return above and (value < self.hi if self.hi_open else value <= self.hi)
        if math.isnan(value):
            return False
        if math.isinf(value):
            return self.allow_inf and value > 0
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below


def _num(x: float) -> str:
    if float(x).is_integer() and abs(x) < 1e16:
        return f"{int(x):,}" if abs(x) >= 10_000 else str(int(x))
    return f"{x:g}"


def positive(
    hi: float = math.inf, integer: bool = False, optional: bool = False, allow_inf: bool = False
) -> Bound:
    """A value > 0 (or >= 1 for an integer), at most ``hi``."""
    if integer:
        return Bound(1, hi, integer=True, optional=optional)
    return Bound(0.0, hi, lo_open=True, optional=optional, allow_inf=allow_inf)


def non_negative(hi: float = math.inf, integer: bool = False) -> Bound:
    """A value >= 0, at most ``hi``."""
    return Bound(0, hi, integer=integer)


def finite(limit: float = 1e6) -> Bound:
    """Any finite value of magnitude at most ``limit``."""
    return Bound(-limit, limit)


def widths(hi: int = 4096, max_items: int = 16) -> Bound:
    """A tuple of layer widths, each an integer in [1, hi]."""
    return Bound(1, hi, integer=True, max_items=max_items)


def check_bounds(cfg: Any, bounds: Mapping[str, Bound] | None = None) -> None:
    """Refuse a field of ``cfg`` outside its range (``bounds``, default ``cfg.BOUNDS``).

    Raises:
        ConfigValueError: the first field out of range, with its value and range.
    """
    owner = type(cfg).__name__
    for name, bound in (bounds if bounds is not None else cfg.BOUNDS).items():
        value = getattr(cfg, name)
        if bound.max_items:
            items = value if isinstance(value, tuple | list) else None
            if items is None or len(items) > bound.max_items:
                raise ConfigValueError(
                    owner,
                    name,
                    f"must be a list of at most {bound.max_items} values, each "
                    f"{bound.describe()}, got {_shown(value)}",
                )
            bad = next((v for v in items if not bound.admits(v)), _OK)
            if bad is not _OK:
                raise ConfigValueError(
                    owner, name, f"must hold values {bound.describe()}, got {_shown(bad)}"
                )
        elif not bound.admits(value):
            raise ConfigValueError(owner, name, f"must be {bound.describe()}, got {_shown(value)}")


def require(cfg: Any, ok: bool, field: str, problem: str) -> None:
    """Refuse a relation between fields (``v_min < v_max``) that does not hold."""
    if not ok:
        raise ConfigValueError(type(cfg).__name__, field, problem)


_OK = object()


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
