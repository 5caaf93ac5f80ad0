"""Generate the parts of the docs that are read from the code.

Run by the mkdocs-gen-files plugin on every ``mkdocs build``: ``defaults.md`` gets, below its
hand-written introduction, one table per config dataclass listing every field whose
documentation gives the authors' reference implementation (``ref``) or this package
(``ours``, ``here``) as the source of its default. The fields, defaults and texts are read
statically (griffe) from the docstrings under ``src/drmpc``, the same texts that
``drmpc train --help-all`` prints, so the page follows the code.

The results pages (``docs/results/``) are not generated here: ``drmpc report`` writes them
from the committed results, and CI checks that they match.
"""

from __future__ import annotations

import re
from pathlib import Path

import griffe
import mkdocs_gen_files

ROOT = Path(__file__).resolve().parent.parent
SOURCE_MARKS = {
    "ref": re.compile(r"\bref\b"),
    "ours": re.compile(r"\b(ours|here)\b"),
}
HEADINGS = {
    "ref": "From the authors' reference implementation",
    "ours": "Chosen in this package",
}
INTROS = {
    "ref": (
        "Fields whose default the paper does not give, or gives differently, and which "
        "follow the authors' reference implementation (marked `ref` in the documentation)."
    ),
    "ours": (
        "Fields that neither the paper nor the reference implementation fixes (marked `ours` "
        "or `here`): choices of this package, documented where they are made."
    ),
}


def _classes(obj: griffe.Object) -> list[griffe.Class]:
    out: list[griffe.Class] = []
    for member in obj.members.values():
        if member.is_alias or member.name.startswith("_"):
            continue
        if member.is_module:
            out += _classes(member)  # type: ignore[arg-type]
        elif member.is_class:
            out.append(member)  # type: ignore[arg-type]
    return out


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def config_defaults() -> dict[str, list[tuple[str, list[tuple[str, str, str]]]]]:
    """Per source mark: ``[(class path, [(field, default, documentation), ...]), ...]``."""
    package = griffe.load("drmpc", search_paths=[str(ROOT / "src")], docstring_parser="google")
    found: dict[str, list[tuple[str, list[tuple[str, str, str]]]]] = {k: [] for k in SOURCE_MARKS}
    for cls in sorted(_classes(package), key=lambda c: c.path):
        if "dataclass" not in cls.labels or cls.docstring is None:
            continue
        rows: dict[str, list[tuple[str, str, str]]] = {k: [] for k in SOURCE_MARKS}
        for section in cls.docstring.parse("google"):
            if section.kind.value != "attributes":
                continue
            for item in section.value:
                mark = next(
                    (k for k, rx in SOURCE_MARKS.items() if rx.search(item.description)), None
                )
                if mark is None:
                    continue
                attr = cls.members.get(item.name)
                value = getattr(attr, "value", None)
                default = f"`{_cell(value)}`" if value is not None else "-"
                rows[mark].append((f"`{item.name}`", default, _cell(item.description)))
        for mark, items in rows.items():
            if items:
                found[mark].append((cls.path, items))
    return found


def write_defaults() -> None:
    """Append the generated tables to ``defaults.md``."""
    found = config_defaults()
    with mkdocs_gen_files.open("defaults.md", "a") as fd:
        for mark, classes in found.items():
            fd.write(f"\n## {HEADINGS[mark]}\n\n{INTROS[mark]}\n")
            for path, items in classes:
                fd.write(f"\n### `{path.rsplit('.', 1)[1]}`\n\n`{path}`\n\n")
                fd.write("| field | default | documentation |\n|---|---|---|\n")
                for name, default, doc in items:
                    fd.write(f"| {name} | {default} | {doc} |\n")


write_defaults()
