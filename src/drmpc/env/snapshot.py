"""Snapshots of a running simulation, so that a killed training run resumes exactly.

The simulator keeps its state in numpy arrays, Python scalars, dicts, deques, numpy random
generators, objects of this package and frozen dataclasses of this package (a robot's path
localisation, the MPC's last plan) that its attributes rebind at every step. The RVO2
simulators inside the ORCA model are re-synchronised from those arrays on every step; OSQP
inside the MPC is rebuilt by its tracker's ``after_restore``. Only objects of this package
are walked into; anything else is not simulation state.

:func:`snapshot` walks an object's attributes and copies that state into plain containers
(dicts, lists, numpy arrays, numbers, strings), which the checkpoint code stores without
pickling arbitrary objects; :func:`restore` writes it back in place.

- Mutable objects of this package are restored in place, attribute by attribute.
- Frozen dataclasses of this package are stored field by field with their type's name and
  rebuilt on restore (without running their ``__post_init__``); only frozen dataclasses
  defined in ``drmpc.*`` modules are ever rebuilt, so a snapshot names no other code.
- Sharing is kept: an object reached a second time (the MPC's warm-start path is one of the
  environment's paths) is stored as a reference to where it was first reached and restored
  as that same object, so identity checks (``path is self._prev_path``) behave as before.
- An object with an ``after_restore()`` method has it called once its attributes are
  written, to rebuild what lives outside Python (the MPC replays its solves since its last
  reset into a new OSQP workspace, see :meth:`drmpc.control.mpc.MPCTracker.after_restore`).
- A value that is not state (a solver handle, a callable, a dict with non-plain keys) is
  skipped, and so is any list, tuple, dict or frozen dataclass that holds one: the resumed
  object keeps the value it was rebuilt with.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections import deque
from typing import Any

import numpy as np

_SCALARS = (bool, int, float, str, type(None))
_MARK = "__kind__"
_MAX_DEPTH = 12
"""Object nesting walked into; deeper objects are skipped (the simulator nests about five)."""


class _Skip:
    pass


_SKIP = _Skip()


def _is_frozen_dataclass(obj: Any) -> bool:
    params = getattr(obj, "__dataclass_params__", None)
    return (
        dataclasses.is_dataclass(obj)
        and not isinstance(obj, type)
        and params is not None
        and bool(params.frozen)
    )


def _ours(value: Any) -> bool:
    return not isinstance(value, type) and type(value).__module__.startswith("drmpc.")


def _type_name(value: Any) -> str:
    return f"{type(value).__module__}:{type(value).__qualname__}"


class _Encoder:
    """One snapshot: remembers where each object was first reached."""

    def __init__(self) -> None:
        self.where: dict[int, list[Any]] = {}
        self.order: list[int] = []
        self.keep: list[Any] = []  # keeps ids unique while the snapshot is taken

    def _enter(self, value: Any, path: list[Any]) -> int:
        mark = len(self.order)
        self.where[id(value)] = path
        self.order.append(id(value))
        self.keep.append(value)
        return mark

    def _forget_since(self, mark: int) -> None:
        # A skipped container does not exist in the snapshot: nothing may refer into it.
        for i in self.order[mark:]:
            self.where.pop(i, None)
        del self.order[mark:]

    def attrs(self, obj: Any, path: list[Any], depth: int) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, value in vars(obj).items():
            enc = self.encode(value, [*path, ["a", name]], depth)
            if enc is not _SKIP:
                out[name] = enc
        return out

    def encode(self, value: Any, path: list[Any], depth: int) -> Any:
        """Plain-container copy of ``value``; ``_SKIP`` for what is not simulation state."""
        if isinstance(value, (*_SCALARS, np.generic)):
            return value.item() if isinstance(value, np.generic) else value
        if isinstance(value, np.ndarray):
            return value.copy() if value.dtype != object else _SKIP
        if isinstance(value, np.random.Generator):
            return {_MARK: "generator", "state": value.bit_generator.state}
        if id(value) in self.where:
            return {_MARK: "ref", "path": self.where[id(value)]}
        if depth >= _MAX_DEPTH:
            return _SKIP
        if isinstance(value, (deque, list, tuple, dict)) or _ours(value):
            mark = self._enter(value, path)
            enc = self._encode_container(value, path, depth)
            if enc is _SKIP:
                self._forget_since(mark)
            return enc
        return _SKIP

    def _encode_container(self, value: Any, path: list[Any], depth: int) -> Any:
        if isinstance(value, (deque, list, tuple)):
            items = [self.encode(v, [*path, ["i", i]], depth + 1) for i, v in enumerate(value)]
            if any(i is _SKIP for i in items):
                return _SKIP
            if isinstance(value, deque):
                return {_MARK: "deque", "maxlen": value.maxlen, "items": items}
            return {_MARK: "list" if isinstance(value, list) else "tuple", "items": items}
        if isinstance(value, dict):
            if not all(isinstance(k, (str, int, bool)) for k in value):
                return _SKIP
            pairs = [[k, self.encode(v, [*path, ["k", k]], depth + 1)] for k, v in value.items()]
            if any(p[1] is _SKIP for p in pairs):
                return _SKIP
            return {_MARK: "dict", "items": pairs}
        if _is_frozen_dataclass(value):
            fields = {}
            for f in dataclasses.fields(value):
                enc = self.encode(getattr(value, f.name), [*path, ["a", f.name]], depth + 1)
                if enc is _SKIP:
                    return _SKIP
                fields[f.name] = enc
            return {_MARK: "frozen", "type": _type_name(value), "fields": fields}
        if hasattr(value, "__dict__"):
            return {
                _MARK: "object",
                "type": _type_name(value),
                "attrs": self.attrs(value, path, depth + 1),
            }
        return _SKIP


def snapshot(obj: Any) -> dict[str, Any]:
    """The mutable simulation state of ``obj`` as plain containers (see the module docs)."""
    enc = _Encoder()
    enc.where[id(obj)] = []
    enc.keep.append(obj)
    return enc.attrs(obj, [], 0)


# Where types named by snapshots written before the package's layers were reorganised live
# now, so that a run checkpointed then still resumes.
_MOVED_MODULES = {
    "drmpc." + "sim.config": "drmpc.core.config",
    "drmpc." + "sim.geometry": "drmpc.core.geometry",
    "drmpc." + "sim.env_config": "drmpc.env.config",
    "drmpc." + "sim.env": "drmpc.env.crowd_env",
    "drmpc." + "sim.snapshot": "drmpc.env.snapshot",
    "drmpc." + "control.orca_robot": "drmpc.eval.orca_robot",
    "drmpc." + "policies": "drmpc.eval.policies",
}
_MOVED_TYPES = {"drmpc." + "sim.humans.base:Arena": "drmpc.scenario.arena:Arena"}


def _frozen_type(name: str) -> type:
    """The frozen dataclass a snapshot names; only ``drmpc.*`` ones are accepted."""
    name = _MOVED_TYPES.get(str(name), str(name))
    module, _, qualname = name.partition(":")
    module = _MOVED_MODULES.get(module, module)
    if not module.startswith("drmpc.") or not qualname:
        raise ValueError(f"snapshot names a type outside drmpc: {name!r}")
    try:
        cls: Any = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"snapshot names an unknown type {name!r}") from exc
    params = getattr(cls, "__dataclass_params__", None)
    if not (isinstance(cls, type) and params is not None and params.frozen):
        raise ValueError(f"snapshot names {name!r}, which is not a frozen dataclass")
    return cls


class _Decoder:
    def __init__(self, root: Any):
        self.root = root

    def resolve(self, path: list[Any]) -> Any:
        cur = self.root
        try:
            for step, key in path:
                if step == "a":
                    cur = getattr(cur, key)
                elif step == "i":
                    cur = cur[int(key)]
                elif step == "k":
                    cur = cur[key]
                else:
                    raise ValueError(f"bad snapshot reference step {step!r}")
        except (AttributeError, IndexError, KeyError, TypeError) as exc:
            raise ValueError(f"snapshot reference {path!r} does not resolve") from exc
        return cur

    def decode(self, current: Any, enc: Any, fresh: bool = False) -> Any:
        """``enc`` written into ``current`` where possible (``fresh``: never in place)."""
        if isinstance(enc, dict) and _MARK in enc:
            return self._decode_marked(current, enc, fresh)
        if isinstance(enc, np.ndarray):
            if not fresh and isinstance(current, np.ndarray) and current.shape == enc.shape:
                if not current.flags.writeable:
                    # A read-only view of another attribute: restoring that one restores it.
                    return current if current.base is not None else enc.copy()
                if current.dtype == enc.dtype:
                    current[...] = enc
                    return current
            return enc.copy()
        return enc

    def _decode_marked(self, current: Any, enc: dict[str, Any], fresh: bool) -> Any:
        kind = enc[_MARK]
        if kind == "ref":
            return self.resolve(enc["path"])
        if kind == "generator":
            gen = current if isinstance(current, np.random.Generator) else None
            if gen is None:
                gen = np.random.default_rng()
            gen.bit_generator.state = enc["state"]
            return gen
        if kind == "deque":
            return deque((self.decode(None, v) for v in enc["items"]), maxlen=enc["maxlen"])
        if kind in ("list", "tuple"):
            # Decode into the existing elements so that objects are restored in place.
            items = enc["items"]
            same = isinstance(current, (list, tuple)) and len(current) == len(items)
            out = [self.decode(current[i] if same else None, v, fresh) for i, v in enumerate(items)]
            if kind == "tuple":
                return tuple(out)
            if isinstance(current, list) and not fresh:
                current[:] = out  # the same list object, for anything that shares it
                return current
            return out
        if kind == "dict":
            old = current if isinstance(current, dict) else {}
            new = {k: self.decode(old.get(k), v, fresh) for k, v in enc["items"]}
            if isinstance(current, dict) and not fresh:
                current.clear()
                current.update(new)
                return current
            return new
        if kind == "frozen":
            cls = _frozen_type(enc["type"])
            obj: Any = object.__new__(cls)
            same = type(current) is cls
            for name, v in enc["fields"].items():
                object.__setattr__(
                    obj, name, self.decode(getattr(current, name, None) if same else None, v, True)
                )
            return obj
        if kind == "object":
            if current is None or _type_name(current) != enc.get("type", _type_name(current)):
                got = "nothing" if current is None else _type_name(current)
                raise ValueError(f"snapshot holds a {enc.get('type')} where the target has {got}")
            for name, v in enc["attrs"].items():
                setattr(current, name, self.decode(getattr(current, name, None), v))
            hook = getattr(current, "after_restore", None)
            if callable(hook):
                hook()
            return current
        raise ValueError(f"unknown snapshot entry {kind!r}")


def restore(obj: Any, state: dict[str, Any]) -> None:
    """Write a :func:`snapshot` back into ``obj`` in place.

    Raises:
        ValueError: the snapshot does not fit ``obj`` (an object where it has none or one of
            another type, a reference that does not resolve, a type outside ``drmpc``).
    """
    dec = _Decoder(obj)
    for name, enc in state.items():
        setattr(obj, name, dec.decode(getattr(obj, name, None), enc))
