"""The documentation stays short, self-contained and about the repository as it is."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
TEXT_SUFFIXES = {".py", ".md", ".yml", ".yaml", ".toml", ".txt", ".cfg", ".ini", ".js"}
SKIP_DIRS = {".git", ".venv", "site", "__pycache__", ".pytest_cache", ".ruff_cache", ".mypy_cache"}
# Notes that lived outside the repository; spelled in two parts so this file does not match.
OUTSIDE_NOTES = ("design" + ".md", "reference" + "-facts")
# Paths a page may name that are written by a command or at build time, not committed.
GENERATED = ("runs/", "site/")


def repository_text_files() -> list[Path]:
    """The repository's own text files (sources, tests, docs, configs, examples, CI)."""
    files = [ROOT / ".ci" / "run"]
    for path in ROOT.rglob("*"):
        rel = path.relative_to(ROOT)
        if any(p in SKIP_DIRS or p.endswith(".egg-info") for p in rel.parts):
            continue
        if rel.parts[0] == "results" and "runs" in rel.parts:
            continue  # run folders: configs and logs written by the trainer
        if path.is_file() and path.suffix in TEXT_SUFFIXES:
            files.append(path)
    return files


def test_readme_is_at_most_250_lines():
    assert len(README.read_text().splitlines()) <= 250


def test_no_file_mentions_the_notes_that_are_not_in_the_repository():
    hits = []
    for path in repository_text_files():
        text = path.read_text(errors="replace")
        for note in OUTSIDE_NOTES:
            for m in re.finditer(re.escape(note), text):
                line = text.count("\n", 0, m.start()) + 1
                hits.append(f"{path.relative_to(ROOT)}:{line}: {note}")
    assert not hits, "\n".join(hits)


def test_readme_links_point_to_files_in_the_repository():
    text = README.read_text()
    targets = re.findall(r"\]\(([^)#\s]+)", text)
    local = [t for t in targets if not re.match(r"[a-z]+:", t)]
    assert local, "README links no file"
    missing = [t for t in local if not (ROOT / t).exists()]
    assert not missing, missing


def test_repository_paths_named_in_readme_and_docs_exist():
    # `examples/...`, `benchmarks/...`, `results/...`: a path in backticks must be there
    # (placeholders such as <table>, wildcards and {a,b} lists are skipped).
    pattern = re.compile(r"`((?:src|examples|benchmarks|results|docs|tests)/[^`\s]+)`")
    missing = []
    for page in [README, *sorted((ROOT / "docs").glob("*.md"))]:
        for path in pattern.findall(page.read_text()):
            if re.search(r"[<>*{}]", path) or path.startswith(GENERATED):
                continue
            if not (ROOT / path.rstrip("/")).exists():
                missing.append(f"{page.relative_to(ROOT)}: {path}")
    assert not missing, "\n".join(missing)


def test_readme_glossary_defines_every_abbreviation():
    text = README.read_text()
    glossary = text[text.index("## Glossary") :]
    terms = (
        "SR",
        "EDR",
        "SHRR",
        "SCRR",
        "ATR",
        "NNT",
        "CVMM",
        "S_PT",
        "S_HA",
        "a_MPC",
        "alpha",
        "OOD",
        "DSAC",
        "corridor",
        "path advancement",
        "disturbance reward",
    )
    missing = [t for t in terms if not re.search(rf"^\| {re.escape(t)}\b", glossary, re.M)]
    assert not missing, missing


def test_docs_site_has_the_pages_and_generates_the_api_reference():
    config = (ROOT / "mkdocs.yml").read_text()
    for page in (
        "getting-started",
        "concepts",
        "cli",
        "scenarios",
        "training",
        "experiments",
        "runtime",
        "contracts",
        "defaults",
        "performance",
        "diagnostics",
        "results",
    ):
        assert f"{page}.md" in config and (ROOT / "docs" / f"{page}.md").is_file(), page
    assert "reference/" in config and "docs/gen_ref_pages.py" in config
    # The API pages come from walking the sources, never from a hand-written module list.
    script = (ROOT / "docs" / "gen_ref_pages.py").read_text()
    assert 'rglob("*.py")' in script
