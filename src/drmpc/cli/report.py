"""``drmpc report``: the results pages of the documentation, from the committed results."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from drmpc.cli.common import CLIError, eprint


def cmd_report(args: argparse.Namespace) -> int:
    """``drmpc report``: write the results pages; print each file written."""
    from drmpc.experiments.report import write_report

    results, out = Path(args.results), Path(args.out)
    if not results.is_dir():
        raise CLIError(f"{results}: no such folder")
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out}: exists and is not a folder")
    written = write_report(results, out)
    for path in written:
        print(path)
    eprint(f"wrote {len(written)} files into {out}")
    return 0


def add_parser(sub: Any) -> None:
    """Add ``report`` to ``drmpc``'s subparsers."""
    rp = sub.add_parser(
        "report",
        help="write the results pages of the docs from the committed result files",
        description="Regenerate the results pages from RESULTS_DIR: a page per table grid "
        "(<table>/grid.json: the tables from the runs' eval.json and metrics.jsonl, with "
        "their legends, the training curves as <table>_curves.png, and the compute summed "
        "from the runs' timing.json, with the machine each recorded), stress.md (from "
        "stress/stress.md and stress.json) and screens.md (from screens/*/screen.md). Runs "
        "nothing: the same files always give the same bytes. A file that does not load stops "
        "it with one line naming the file.",
    )
    rp.add_argument("results", metavar="RESULTS_DIR", help="the results folder (results)")
    rp.add_argument(
        "--out",
        required=True,
        metavar="DOCS_RESULTS_DIR",
        help="folder of the pages (docs/results), made if missing",
    )
    rp.set_defaults(func=cmd_report)
