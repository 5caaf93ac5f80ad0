"""README's commands run as printed.

Every command of a fenced ``bash`` block in README.md and in the documentation pages is
checked against the command line itself: its ``drmpc`` subcommand exists and every
``--option`` it names is one that subcommand takes (``drmpc SUB --help-all``), and every
script it runs exists. The blocks marked ``<!-- runnable -->`` (README's first run) are run
for real in a temporary folder by the slow test (``pytest -m slow tests/test_readme.py``).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
RUNNABLE = "<!-- runnable -->"
FENCE = re.compile(r"^```bash\n(.*?)^```", re.M | re.S)


@dataclass(frozen=True)
class Block:
    """A fenced bash block: the file, its line, its commands and whether it is runnable."""

    file: Path
    line: int
    commands: tuple[tuple[str, ...], ...]
    runnable: bool


def commands_of(text: str) -> list[tuple[str, ...]]:
    """The commands of a bash block: continuation lines joined, comments dropped."""
    out = []
    for line in text.replace("\\\n", " ").splitlines():
        tokens = shlex.split(line, comments=True)
        while tokens and re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S*", tokens[0]):
            tokens = tokens[1:]  # VAR=value before the command
        if tokens:
            out.append(tuple(tokens))
    return out


def bash_blocks(path: Path) -> list[Block]:
    """Every fenced bash block of a Markdown file."""
    text = path.read_text()
    blocks = []
    for m in FENCE.finditer(text):
        before = text[: m.start()].rstrip().rsplit("\n", 1)[-1].strip()
        line = text.count("\n", 0, m.start()) + 1
        blocks.append(Block(path, line, tuple(commands_of(m.group(1))), before == RUNNABLE))
    return blocks


@cache
def help_text(*argv: str) -> str:
    """What ``drmpc ARGV`` prints (a help text), from the package's own entry point."""
    from drmpc.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        main(list(argv))
    return out.getvalue()


def subcommands() -> set[str]:
    """The subcommands ``drmpc --help`` lists."""
    m = re.search(r"\{([a-z,-]+)\}", help_text("--help"))
    assert m, "drmpc --help lists no subcommands"
    return set(m.group(1).split(","))


def drmpc_commands(paths: list[Path]) -> list[tuple[str, tuple[str, ...]]]:
    """``(where, tokens after drmpc)`` of every ``drmpc`` command in the files' bash blocks."""
    found = []
    for path in paths:
        for block in bash_blocks(path):
            for cmd in block.commands:
                if Path(cmd[0]).name == "drmpc":
                    found.append((f"{path.relative_to(ROOT)}:{block.line}", cmd[1:]))
    return found


def test_readme_marks_its_first_run_runnable():
    runnable = [b for b in bash_blocks(README) if b.runnable]
    assert len(runnable) == 1 and len(runnable[0].commands) == 3
    subs = [cmd[1] for cmd in runnable[0].commands]
    assert subs == ["simulate", "train", "evaluate"]


def test_readme_keeps_the_setup_and_test_commands_that_ci_runs():
    commands = {" ".join(c) for b in bash_blocks(README) for c in b.commands}
    assert "python3 -m venv .venv && .venv/bin/pip install -e .[dev]" in commands
    assert ".venv/bin/python -m pytest -q" in commands
    ci = (ROOT / ".ci/run").read_text()
    assert 'python3 -m venv .venv && .venv/bin/pip install -q -e ".[dev]"' in ci
    assert ".venv/bin/python -m pytest -q" in ci


def test_every_documented_drmpc_command_names_real_subcommands_and_options():
    subs = subcommands()
    commands = drmpc_commands([README, *DOCS])
    assert len(commands) > 20
    problems = []
    for where, args in commands:
        if not args or args[0] not in subs:
            problems.append(f"{where}: no subcommand {args[:1]} (drmpc has {sorted(subs)})")
            continue
        text = help_text(args[0], "--help-all")
        for arg in args[1:]:
            if arg.startswith("--"):
                option = arg.split("=", 1)[0]
                if not re.search(rf"(?<![\w-]){re.escape(option)}(?![\w.-])", text):
                    problems.append(f"{where}: drmpc {args[0]} has no option {option}")
    assert not problems, "\n".join(problems)


def test_every_documented_script_exists():
    missing = []
    for path in [README, *DOCS]:
        for block in bash_blocks(path):
            for cmd in block.commands:
                script = cmd[1] if len(cmd) > 1 and cmd[1] != "-m" else None
                python = Path(cmd[0]).name.startswith("python")
                if python and script and not (ROOT / script).is_file():
                    missing.append(f"{path.relative_to(ROOT)}:{block.line}: {script}")
    assert not missing, missing


@pytest.mark.slow
def test_readme_first_run_runs_as_printed(tmp_path):
    # The commands say .venv/bin/...: give the folder this environment's .venv.
    os.symlink(sys.prefix, tmp_path / ".venv")
    (block,) = [b for b in bash_blocks(README) if b.runnable]
    for cmd in block.commands:
        done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=1200)
        assert done.returncode == 0, f"{' '.join(cmd)}:\n{done.stderr[-2000:]}"
    assert (tmp_path / "first.gif").stat().st_size > 0
    assert (tmp_path / "runs/first/final.pt").is_file()
    assert "mpc" in done.stdout
