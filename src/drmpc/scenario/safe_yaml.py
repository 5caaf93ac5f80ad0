"""YAML parsing for files people share: safe, strict and of bounded cost.

Scenario files come from other people, so parsing one must neither run code nor take
unbounded time or memory:

* a safe loader (plain data only), libyaml's C parser where PyYAML was built with it;
* duplicate keys are errors (PyYAML silently keeps the last one);
* the file size is capped, and the document's size *after* expanding its aliases is counted
  on the composed node graph, before anything is built from it, so that a kilobyte of nested
  aliases (a "billion laughs" document) is refused in microseconds instead of expanding into
  billions of elements.
"""

from __future__ import annotations

from typing import Any

import yaml

MAX_YAML_BYTES = 1 << 20
"""Largest YAML file read (1 MiB: a path of tens of thousands of points)."""
MAX_YAML_ELEMENTS = 200_000
"""Most scalars, lists and mappings a document may hold with its aliases expanded."""

_Base: type = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class YAMLProblemError(ValueError):
    """The text is not valid YAML, repeats a key or exceeds a limit (one line, no content)."""


class _DuplicateKeyError(yaml.YAMLError):
    def __init__(self, key: Any, line: int):
        super().__init__(f"duplicate key {key!r} at line {line}")
        self.key = key
        self.line = line


class _StrictLoader(_Base):
    """Safe YAML loader that rejects duplicate keys and non-scalar keys."""


def _construct_mapping(loader: Any, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    out: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        if not isinstance(key, str | int | float | bool | None):
            raise yaml.constructor.ConstructorError(
                None, None, "a key must be a plain value", key_node.start_mark
            )
        if key in out:
            raise _DuplicateKeyError(key, key_node.start_mark.line + 1)
        out[key] = loader.construct_object(value_node, deep=True)
    return out


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def expanded_size(node: yaml.Node | None, limit: int = MAX_YAML_ELEMENTS) -> int:
    """Elements of the document with aliases expanded, counting stops just above ``limit``.

    Each node's size is computed once (aliases share nodes), so the count costs time in the
    number of distinct nodes, however large the expansion.
    """
    sizes: dict[int, int] = {}

    def size(n: yaml.Node) -> int:
        key = id(n)
        if key in sizes:
            return sizes[key]
        sizes[key] = limit + 1  # a node reached again while being counted: a cycle
        total = 1
        if isinstance(n, yaml.SequenceNode):
            for child in n.value:
                total += size(child)
                if total > limit:
                    break
        elif isinstance(n, yaml.MappingNode):
            for k, v in n.value:
                total += size(k) + size(v)
                if total > limit:
                    break
        sizes[key] = min(total, limit + 1)
        return sizes[key]

    return 0 if node is None else size(node)


def parse_yaml(text: str, max_elements: int = MAX_YAML_ELEMENTS) -> Any:
    """The plain data of one YAML document.

    Raises:
        YAMLProblemError: too long, invalid, a repeated key, or more than ``max_elements``
            elements once aliases are expanded; the message is one line without the file's
            content.
    """
    if len(text) > MAX_YAML_BYTES:
        raise YAMLProblemError(
            f"the file is larger than {MAX_YAML_BYTES // 1024} KiB (scenario files describe "
            "paths and crowds; a longer path belongs in fewer points)"
        )
    loader = _StrictLoader(text)
    try:
        node = loader.get_single_node()
        n = expanded_size(node, max_elements)
        if n > max_elements:
            raise YAMLProblemError(
                f"the document holds more than {max_elements:,} elements once its aliases "
                "are expanded"
            )
        return None if node is None else loader.construct_document(node)
    except _DuplicateKeyError as err:
        raise YAMLProblemError(
            f"{err.key}: duplicate key at line {err.line} (each key may appear once)"
        ) from None
    except RecursionError:
        raise YAMLProblemError("the document is nested too deeply") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err)
        problem = " ".join(str(problem).split())
        raise YAMLProblemError(f"not valid YAML{where}: {problem}") from None
    finally:
        loader.dispose()
