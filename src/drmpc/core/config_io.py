"""Configs as data: JSON round trips and command-line options for every field.

Each component has a small frozen dataclass whose ``Attributes:`` docstring section documents
every field and where its default comes from. This module turns such a tree of dataclasses
into a plain dict (saved beside every run), back into dataclasses (strictly: an unknown key
is an error naming it), and into ``argparse`` options (``--reward.goal -5``) whose help text
is the field's documentation.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import types
import typing
from collections.abc import Collection
from functools import cache
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

from drmpc.core.bounds import ConfigValueError

T = TypeVar("T")


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-ready dict of a dataclass tree (tuples become lists)."""
    return typing.cast(dict[str, Any], _plain(dataclasses.asdict(cfg)))


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _convert(tp: Any, value: Any, where: str, saved: bool = False) -> Any:
    base, optional = _strip_optional(tp)
    if value is None:
        if optional:
            return None
        raise ValueError(f"config field {where} may not be null")
    if dataclasses.is_dataclass(base) and isinstance(base, type):
        if not isinstance(value, dict):
            raise ValueError(f"config field {where} must be a mapping, got {value!r}")
        return from_dict(base, value, where, saved=saved)
    origin = get_origin(base)
    if origin is tuple:
        args = get_args(base)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"config field {where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ValueError(f"config field {where} needs {len(args)} values, got {value!r}")
        return tuple(
            _convert(a, v, f"{where}[{i}]")
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if base is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f"config field {where} must be true or false, got {value!r}")
    if base is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"config field {where} must be an integer, got {value!r}")
        return value
    if base is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"config field {where} must be a number, got {value!r}")
        return float(value)
    if base is str:
        if not isinstance(value, str):
            raise ValueError(f"config field {where} must be a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[T], data: dict[str, Any], where: str = "", saved: bool = False) -> T:
    """Build dataclass ``cls`` from ``data`` (missing keys keep their defaults).

    Args:
        cls: the config dataclass.
        data: its fields, as plain data.
        where: dotted name of ``data`` in the whole config, for error messages.
        saved: ``data`` is a config a run saved (``config.json``, a checkpoint), which holds
            every field that existed when it was written. A field missing from it was added
            later, so it takes the value those runs ran with: the class's ``LEGACY`` entry
            for it where the default has changed since, else the default. A config a person
            writes (a scenario, an override file) leaves fields out to get the defaults.

    Raises:
        ValueError: an unknown key or a value of the wrong type, naming the field.
    """
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        prefix = f"{where}." if where else ""
        raise ValueError(f"unknown config field {prefix}{unknown[0]}")
    kwargs = {
        k: _convert(hints[k], v, f"{where}.{k}" if where else k, saved) for k, v in data.items()
    }
    if saved:
        legacy: dict[str, Any] = getattr(cls, "LEGACY", {})
        kwargs.update({k: v for k, v in legacy.items() if k not in data})
        for k in names - set(kwargs):
            base, _ = _strip_optional(hints[k])
            if dataclasses.is_dataclass(base) and isinstance(base, type):
                # A whole section added later: its own LEGACY entries apply too.
                kwargs[k] = from_dict(base, {}, f"{where}.{k}" if where else k, saved=True)
    try:
        return cls(**kwargs)
    except ConfigValueError as exc:
        raise (exc.within(where) if where else exc) from None


@cache
def field_docs(cls: type) -> dict[str, str]:
    """Field documentation from the ``Attributes:`` section of a dataclass docstring."""
    doc = cls.__doc__ or ""
    m = re.search(r"Attributes:\n(.*?)(?:\n\s*\n\s*[A-Z][a-z]+:|\Z)", doc, re.S)
    out: dict[str, str] = {}
    if not m:
        return out
    current = None
    for line in m.group(1).splitlines():
        fm = re.match(r"\s{4,8}(\w+):\s*(.*)", line)
        if fm and fm.group(1) in {f.name for f in dataclasses.fields(cls)}:
            current = fm.group(1)
            out[current] = fm.group(2).strip()
        elif current and line.strip():
            out[current] += " " + line.strip()
    return out


def _scalar_parser(tp: Any) -> Any:
    base, optional = _strip_optional(tp)

    def parse(text: str) -> Any:
        if optional and text.lower() in ("none", "null"):
            return None
        if base is bool:
            low = text.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")
        if base is int:
            return int(text)
        if base is float:
            v = float(text)
            if math.isnan(v):
                raise argparse.ArgumentTypeError("NaN is not a valid setting")
            return v
        return text

    parse.__name__ = getattr(base, "__name__", "value")
    return parse


def _list_parser(item: type) -> Any:
    one = _scalar_parser(item)

    def parse(text: str) -> tuple[Any, ...]:
        parts = [p.strip() for p in text.split(",")]
        if not all(parts):
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
        try:
            return tuple(one(p) for p in parts)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"bad list item in {text!r}: {exc}") from None

    parse.__name__ = f"list of {item.__name__}"
    return parse


def add_config_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    prefix: str = "",
    hidden: bool = False,
    skip: Collection[str] = (),
) -> None:
    """Add ``--<prefix><field>`` options for every scalar field of a dataclass tree.

    Args:
        parser: where the options go.
        cls: the config dataclass.
        prefix: dotted prefix of the options (``"env."``).
        hidden: accept the options but leave them out of ``--help`` (``--help-all`` shows
            them).
        skip: dotted names (with the prefix) that get no option, because the command has its
            own (``train.steps`` under ``--steps``).
    """
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        base, _ = _strip_optional(tp)
        name = f"{prefix}{f.name}"
        if name in skip:
            continue
        if dataclasses.is_dataclass(base):
            add_config_arguments(parser, typing.cast(type, base), f"{name}.", hidden, skip)
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        if get_origin(base) is tuple:
            # A tuple of one scalar type (``tuple[float, ...]``): a comma-separated list.
            args = [a for a in typing.get_args(base) if a is not Ellipsis]
            if len(set(args)) != 1 or args[0] not in (int, float, str):
                continue  # other tuples are set through a config file
            parse, metavar = _list_parser(args[0]), f"{args[0].__name__.upper()},..."
        else:
            parse, metavar = _scalar_parser(tp), getattr(base, "__name__", "VALUE").upper()
        parser.add_argument(
            f"--{name}",
            dest=f"cfg:{name}",
            type=parse,
            default=argparse.SUPPRESS,
            metavar=metavar,
            # argparse %-formats help strings: escape the docstrings' own percent signs.
            help=argparse.SUPPRESS
            if hidden
            else f"{docs.get(f.name, '')} [default: {default}]".strip().replace("%", "%%"),
        )


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--a.b.c`` options given on the command line, as ``{"a.b.c": value}``."""
    return {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg:")}


def apply_overrides(cfg: T, overrides: dict[str, Any], where: str = "") -> T:
    """Return ``cfg`` with dotted-path fields replaced (``{"reward.goal": -5.0}``).

    Args:
        cfg: the config.
        overrides: dotted field paths relative to ``cfg`` and their values.
        where: ``cfg``'s own place in the whole config (``env``), for error messages.

    Raises:
        ValueError: an unknown field, or a value out of its range (named by its full path).
    """
    for dotted, value in overrides.items():
        full = f"{where}.{dotted}" if where else dotted
        cfg = _replace_path(cfg, dotted.split("."), value, full)
    return cfg


def _replace_path(obj: Any, parts: list[str], value: Any, dotted: str) -> Any:
    if not dataclasses.is_dataclass(obj) or not hasattr(obj, parts[0]):
        raise ValueError(f"unknown config field {dotted}")
    new = (
        value
        if len(parts) == 1
        else _replace_path(getattr(obj, parts[0]), parts[1:], value, dotted)
    )
    try:
        return dataclasses.replace(obj, **{parts[0]: new})  # type: ignore[type-var]
    except ConfigValueError as exc:
        # Name the field by its place in the whole config: env.robot.dt, not RobotConfig.dt.
        owner = ".".join(dotted.split(".")[: -len(parts)])
        raise (exc.within(owner) if owner else exc) from None
