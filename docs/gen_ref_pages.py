"""Generate the API reference pages: one page per public module under src/drmpc.

Run by the mkdocs-gen-files plugin on every ``mkdocs build``. The module list is never
written by hand: this walks ``src/drmpc/**/*.py``, so a module that is added, moved or split
gets its page (and a removed one loses it) on the next build. Private modules (a name
starting with ``_``) and ``__main__`` are left out.
"""

from __future__ import annotations

from pathlib import Path

import mkdocs_gen_files

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "src"
PACKAGE = "drmpc"


def public_modules(src: Path = SRC, package: str = PACKAGE) -> list[tuple[str, ...]]:
    """Dotted-name parts of every public module and package under ``src/<package>``."""
    found: list[tuple[str, ...]] = []
    for path in sorted((src / package).rglob("*.py")):
        parts = path.relative_to(src).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts[-1] == "__main__" or any(p.startswith("_") for p in parts):
            continue
        found.append(parts)
    return found


def main() -> None:
    """Write ``reference/<module path>.md`` pages and the literate-nav ``SUMMARY.md``."""
    nav = mkdocs_gen_files.Nav()
    for parts in public_modules():
        is_package = (SRC.joinpath(*parts) / "__init__.py").is_file()
        doc = Path(*parts, "index.md") if is_package else Path(*parts).with_suffix(".md")
        nav[parts] = doc.as_posix()
        with mkdocs_gen_files.open(Path("reference", doc), "w") as fd:
            fd.write(f"::: {'.'.join(parts)}\n")
        source = SRC.joinpath(*parts) / "__init__.py" if is_package else None
        source = source or SRC.joinpath(*parts).with_suffix(".py")
        mkdocs_gen_files.set_edit_path(Path("reference", doc), source.relative_to(ROOT))
    with mkdocs_gen_files.open("reference/SUMMARY.md", "w") as fd:
        fd.writelines(nav.build_literate_nav())


main()
