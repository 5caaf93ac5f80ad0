"""What every ``drmpc`` subcommand shares: exit codes, the one-line error, option parsing."""

from __future__ import annotations

import argparse
import sys
from typing import Any

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
MAX_EPISODES = 1_000_000
"""Most episodes one ``--episodes`` may ask for (a run that large takes days)."""
MAX_SEED = 2**32 - 1
"""Largest base seed (episode seeds count up from it, and every RNG takes them)."""

CONFIG_HELP = (
    "Every config field is also an option (--env.reward.goal -5, --agent.dsac.actor_lr 3e-4, "
    "...): --help-all lists them with their sources."
)


class CLIError(Exception):
    """A problem with the user's input, reported as one line."""


def eprint(*args: object) -> None:
    """Print progress or a message to stderr (stdout holds only results)."""
    print(*args, file=sys.stderr, flush=True)


def comma_list(text: str | None, option: str) -> list[str] | None:
    """The items of a comma-separated option value; ``None`` when the option is absent."""
    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise CLIError(f"{option} needs a comma-separated list, got {text!r}")
    return items


def env_config(args: argparse.Namespace) -> Any:
    """The ``EnvConfig`` that the ``--env.*`` options of a subcommand describe."""
    from drmpc.core.config_io import apply_overrides, overrides_from_args
    from drmpc.env.config import EnvConfig

    over = {k.removeprefix("env."): v for k, v in overrides_from_args(args).items()}
    return apply_overrides(EnvConfig(), over, where="env")


def add_experiment_options(parser: argparse.ArgumentParser, show_all: bool) -> None:
    """Give ``parser`` an option for every experiment-config field (imports torch).

    ``train.model``, ``train.steps`` and ``train.seed`` are left out: the subcommands have
    ``--model``, ``--steps`` and ``--seed`` for them.
    """
    from drmpc.core.config_io import add_config_arguments
    from drmpc.rl.config import ExperimentConfig

    skip = ("train.model", "train.steps", "train.seed")
    add_config_arguments(parser, ExperimentConfig, hidden=not show_all, skip=skip)
