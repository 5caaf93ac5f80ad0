"""The ``drmpc`` command line (the contract: docs/contracts.md).

Every subcommand writes results to stdout (exactly one JSON object with ``--json``) and
progress to stderr. Bad input exits with status 2 and a one-line message, never a traceback.
Each subcommand lives in its own module with its parser: :mod:`drmpc.cli.episodes`
(simulate, evaluate), :mod:`drmpc.cli.train`, :mod:`drmpc.cli.experiments` (experiment,
screen, plot), :mod:`drmpc.cli.actor_learner` (learner, actor), :mod:`drmpc.cli.keys` (keys) and
:mod:`drmpc.cli.report` (report).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from drmpc.cli import actor_learner, episodes, experiments, keys, report, train
from drmpc.cli.common import EXIT_INTERRUPTED, EXIT_USAGE, CLIError, eprint
from drmpc.cli.experiments import print_grid_status

__all__ = ["CLIError", "build_parser", "main", "print_grid_status"]


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (the usage is one --help away)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(
    with_train_options: bool = True, show_all: bool = False
) -> argparse.ArgumentParser:
    """The argument parser of ``drmpc``.

    Args:
        with_train_options: add an option for every config field to ``train``, ``learner``
            and ``experiment`` (imports torch, so the other subcommands skip it to start
            fast).
        show_all: list the config-field options in ``--help`` (what ``--help-all`` asks).
    """
    parser = _Parser(
        prog="drmpc", description="DR-MPC social navigation: simulate, train, evaluate."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    episodes.add_parsers(sub, show_all)
    train.add_parser(sub, with_train_options, show_all)
    train.add_departures_parser(sub)
    experiments.add_parsers(sub, with_train_options, show_all)
    actor_learner.add_parsers(sub, with_config_options=with_train_options, show_all=show_all)
    keys.add_parser(sub)
    report.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``drmpc`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    show_all = "--help-all" in argv
    argv = ["--help" if a == "--help-all" else a for a in argv]
    parser = build_parser(
        with_train_options=bool(argv) and argv[0] in ("train", "learner", "experiment"),
        show_all=show_all,
    )
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (CLIError, ValueError, FileNotFoundError, RuntimeError, OSError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        eprint(f"drmpc: error: {msg}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        eprint("drmpc: interrupted")
        return EXIT_INTERRUPTED
    except Exception as exc:  # an internal error: still one line unless asked for more
        if os.environ.get("DRMPC_DEBUG"):
            raise
        eprint(
            f"drmpc: internal error: {type(exc).__name__}: {exc} "
            "(DRMPC_DEBUG=1 shows the traceback)"
        )
        return 1
