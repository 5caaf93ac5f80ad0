"""``drmpc experiment``, ``drmpc screen`` and ``drmpc plot``: grids, screens, curves."""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from drmpc.cli.common import MAX_EPISODES, CLIError, add_experiment_options, comma_list, eprint
from drmpc.core.config_io import overrides_from_args
from drmpc.core.names import MODELS


def cmd_plot(args: argparse.Namespace) -> int:
    """``drmpc plot``: training curves of run folders, with reference levels."""
    from drmpc.eval.curves import plot_training_curves

    if args.smooth < 0:
        raise CLIError(f"--smooth must be at least 0, got {args.smooth}")
    levels = None
    refs = [] if args.reference == "none" else comma_list(args.reference, "--reference")
    if args.reference_steps < 1:
        raise CLIError(f"--reference-steps must be at least 1, got {args.reference_steps}")
    if refs:
        from drmpc.eval.reference import reference_levels

        eprint(f"running {', '.join(refs)} in the runs' training task for the reference lines")
        levels = reference_levels(args.runs, refs, steps=args.reference_steps)
    out = plot_training_curves(args.runs, args.out, args.smooth, levels)
    eprint(f"wrote {out}")
    return 0


def cmd_stress(args: argparse.Namespace) -> int:
    """``drmpc experiment stress``: every policy on every stress scenario, one table."""
    from drmpc.experiments.stress import (
        default_policies,
        parse_policies,
        parse_scenarios,
        run_stress,
        stress_status,
    )
    from drmpc.experiments.stress_table import write_stress_tables

    if not 1 <= args.episodes <= MAX_EPISODES:
        raise CLIError(f"--episodes must be in [1, {MAX_EPISODES:,}], got {args.episodes}")
    if args.workers < 0:
        raise CLIError(f"--workers must be at least 0, got {args.workers}")
    policies = parse_policies(comma_list(args.policies, "--policies") or default_policies())
    scenarios = parse_scenarios(comma_list(args.scenarios, "--scenarios"))
    out = Path(args.out or "results/stress")
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out}: exists and is not a folder")
    if args.status:
        st = stress_status(out, policies, scenarios, args.episodes)
        total = len(st.done) + len(st.missing)
        print(f"stress in {out}: {len(st.done)} of {total} evaluations complete")
        for key, scen in st.missing:
            print(f"  to evaluate: {key} on {scen}")
        return 0
    t0 = time.perf_counter()
    n = run_stress(out, policies, scenarios, args.episodes, workers=args.workers, progress=eprint)
    md, text = write_stress_tables(out, policies, scenarios, args.episodes)
    eprint(f"wrote {md} ({n} evaluations in {time.perf_counter() - t0:.0f} s)")
    print(text, end="")
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    """``drmpc experiment``: train, evaluate and tabulate a paper table's grid."""
    from drmpc.experiments.grid import run_grid, table_grid
    from drmpc.experiments.table_format import format_duration
    from drmpc.experiments.tables import write_tables

    if args.table == "stress":
        return cmd_stress(args)
    for opt in ("policies", "scenarios"):
        if getattr(args, opt) is not None:
            raise CLIError(f"--{opt} is an option of 'drmpc experiment stress' only")

    for opt, low in (
        ("seeds", 1), ("steps", 1), ("workers", 0), ("episodes", 1), ("ray_cpus", 1),
    ):  # fmt: skip
        if getattr(args, opt) < low:
            flag = "--" + opt.replace("_", "-")
            raise CLIError(f"{flag} must be at least {low}, got {getattr(args, opt)}")
    seeds: int | list[int] = args.seeds
    seed_list = comma_list(args.seed_list, "--seed-list")
    if seed_list is not None:
        try:
            seeds = sorted({int(s) for s in seed_list})
        except ValueError:
            raise CLIError(f"--seed-list takes integers like 0,2, got {args.seed_list!r}") from None
    rows = comma_list(args.models, "--models")
    specs, baselines = table_grid(args.table, seeds, args.steps, rows)
    out = Path(args.out or f"results/{args.table}")
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out}: exists and is not a folder")
    from drmpc.experiments.grid import TABLE_SETTINGS

    base = {**TABLE_SETTINGS.get(args.table, {}), **overrides_from_args(args)}
    if overrides_from_args(args):
        from drmpc.experiments.grid.spec import spec_config
        from drmpc.rl.config import validate

        for spec in specs:  # a bad setting fails here, in one line, not in every run
            validate(spec_config(spec, base))
    if args.status:
        return print_grid_status(
            args.table, specs, baselines, out, args.episodes, args.reuse, base_overrides=base
        )
    t0 = time.perf_counter()
    result = run_grid(
        specs,
        out,
        args.workers,
        name=args.table,
        eval_episodes=args.episodes,
        baselines=baselines,
        ray_address=args.ray,
        ray_cpus=args.ray_cpus,
        reuse=args.reuse,
        base_overrides=base,
    )
    files = write_tables(out, args.table)
    eprint(
        f"wrote {files.markdown}, {files.csv}"
        + (f", {files.curves}" if files.curves else "")
        + f"; training wall time {format_duration(files.train_seconds)} over the runs, "
        f"{format_duration(time.perf_counter() - t0)} for this call"
    )
    if result.failed:
        eprint(
            f"{len(result.failed)} failed: "
            + ", ".join(f"{r.run_id} ({r.error})" for r in result.failed)
            + "; run the same command again to retry them"
        )
    print(files.text, end="")
    return 1 if result.failed else 0


def cmd_screen(args: argparse.Namespace) -> int:
    """``drmpc screen``: short runs of config variants, paired against references."""
    from drmpc.experiments.screen import parse_variant, run_screen

    if args.model not in MODELS:
        raise CLIError(f"--model {args.model!r}: use one of {', '.join(MODELS)}")
    for opt, low in (("steps", 1), ("episodes", 1), ("workers", 0)):
        if getattr(args, opt) < low:
            raise CLIError(f"--{opt} must be at least {low}, got {getattr(args, opt)}")
    try:
        seeds = sorted({int(s) for s in comma_list(args.seeds, "--seeds") or []})
    except ValueError:
        raise CLIError(f"--seeds takes integers like 0,1,2, got {args.seeds!r}") from None
    variants = [parse_variant(v) for v in args.variant]
    if len({v.name for v in variants}) != len(variants):
        raise CLIError("--variant names must differ")
    baselines = comma_list(args.compare, "--compare") or []
    text = run_screen(
        Path(args.out), variants, args.model, seeds, args.steps, args.episodes, baselines,
        workers=args.workers,
    )  # fmt: skip
    print(text, end="")
    return 0


def print_grid_status(
    table: str,
    specs: Sequence[Any],
    baselines: Sequence[str],
    out: Path,
    episodes: int,
    reuse: Sequence[str] = (),
    base_overrides: dict[str, Any] | None = None,
) -> int:
    """Print each run of a grid with its state, time spent and time left."""
    from drmpc.experiments.grid import grid_status
    from drmpc.experiments.table_format import format_duration

    rows = grid_status(
        specs, out, eval_episodes=episodes, baselines=baselines, reuse=reuse,
        base_overrides=base_overrides,
    )  # fmt: skip
    complete = sum(r.state == "complete" for r in rows)
    copied = [r for r in rows if r.detail.startswith("reused from")]
    spent = sum(r.train_seconds for r in rows if r not in copied)
    left = [r.remaining_seconds for r in rows if r.state not in ("complete", "to reuse")]
    if any(v is None for v in left):
        eta = "time left unknown (no run has a recorded pace yet)"
    else:
        eta = (
            f"about {format_duration(sum(v or 0.0 for v in left))} of training left "
            "(at each run's recorded pace, one run after another)"
        )
    reused = f" ({len(copied)} reused from other grids, their training not counted)"
    discarded = sum(r.discarded_seconds for r in rows if r not in copied)
    redone = f" (and {format_duration(discarded)} on starts redone from scratch)"
    print(
        f"{table} in {out}: {complete} of {len(rows)} complete"
        + (reused if copied else "")
        + f"; {format_duration(spent)} of training so far"
        + (redone if discarded > 0 else "")
        + f", {eta}"
    )
    print(
        f"{'run':<24} {'state':<12} {'saved step':>12} {'logged':>7} {'training':>9} "
        f"{'left':>9} {'SR':>5}"
    )
    for r in rows:
        step = f"{r.step}/{r.steps}" if r.steps else ""
        logged = str(r.logged_step) if r.logged_step else ""
        spent_r = format_duration(r.train_seconds) if r.train_seconds else ""
        left_r = "" if r.remaining_seconds is None else format_duration(r.remaining_seconds)
        if r.state in ("complete", "to reuse") or not r.steps:
            left_r = ""
        sr = "" if r.sr is None else f"{r.sr:.2f}"
        line = f"{r.run_id:<24} {r.state:<12} {step:>12} {logged:>7} {spent_r:>9} {left_r:>9}"
        print(f"{line} {sr:>5}".rstrip())
        if r.detail:
            print(f"    {r.detail}")
    return 0


def add_parsers(sub: Any, with_config_options: bool = True, show_all: bool = False) -> None:
    """Add ``experiment``, ``screen`` and ``plot`` to ``drmpc``'s subparsers.

    Args:
        sub: the subparsers.
        with_config_options: give ``experiment`` an option for every experiment-config field
            (``--train.episode_ends continue``), applied to every run of the grid.
        show_all: list those options in ``--help`` (``drmpc experiment --help-all``).
    """
    _add_experiment_parser(sub, with_config_options, show_all)
    _add_screen_parser(sub)
    _add_plot_parser(sub)


def _add_experiment_parser(sub: Any, with_config_options: bool, show_all: bool) -> None:
    """Add ``experiment`` (a paper table's grid, or the stress evaluation) to ``sub``."""
    ex = sub.add_parser(
        "experiment",
        help="train and evaluate the grid of a paper table (models x seeds), then tabulate",
        description="Reproduce the paper's Table I (model comparison) or Table II (reward "
        "ablation), or train DR-MPC w/ OOD on a mixture of crowd models (mixture): train "
        "every run of the grid, evaluate each on fixed seeded episodes, and write "
        "<out>/<table>.md, .csv and _curves.png. Re-running skips complete runs and resumes "
        "interrupted ones. 'stress' trains nothing: it evaluates --policies on paper and every "
        "stress scenario into <out>/stress.md, .csv and .json, keeping evaluations already "
        "done. Every config field is also an option applied to every run before its row's own "
        "settings (--train.episode_ends continue, --env.heuristic.rule nearest); --help-all "
        "lists them.",
    )
    ex.add_argument(
        "table",
        choices=("table1", "table2", "mixture", "stress"),
        help="which table: table1, table2, mixture (DR-MPC w/ OOD trained on a mixture of "
        "crowd models) or stress (policies on the stress scenarios, no training)",
    )
    _add_grid_arguments(ex)
    _add_ray_and_reuse_arguments(ex)
    _add_stress_arguments(ex)
    ex.add_argument(
        "--status",
        action="store_true",
        help="train nothing: print each run's state (complete, resumable at step N, ...), "
        "the training time spent and an estimate of the time left, and exit",
    )
    if with_config_options:
        add_experiment_options(ex, show_all)
    ex.set_defaults(func=cmd_experiment)


def _add_grid_arguments(ex: argparse.ArgumentParser) -> None:
    """Add ``experiment``'s options of what a grid holds: seeds, steps, rows, episodes, folder."""
    ex.add_argument("--seeds", type=int, default=3, help="training seeds per row (default 3)")
    ex.add_argument("--steps", type=int, default=37_500, help="data steps per run (paper: 37,500)")
    ex.add_argument(
        "--workers",
        type=int,
        default=1,
        help="runs trained at once in local processes (default 1; 0: in this process)",
    )
    ex.add_argument("--out", default=None, help="output folder (default results/<table>)")
    ex.add_argument(
        "--episodes",
        type=int,
        default=100,
        help="evaluation episodes per run (default 100); for stress, per policy and scenario",
    )
    ex.add_argument(
        "--models",
        default=None,
        metavar="ROWS",
        help="run only these rows, comma-separated: for table1 drl, residual-drl, dr-mpc, "
        "dr-mpc-ood and the baselines orca, heuristic; for table2 base, no-r_pa, no-r_dev, "
        "no-r_goal, no-r_cor-col, no-r_act, no-r_hum-col, no-r_dist (default all). Runs of "
        "earlier calls in the same --out stay in the tables",
    )
    ex.add_argument(
        "--seed-list",
        default=None,
        metavar="SEEDS",
        help="train exactly these seeds, comma-separated (e.g. 0,2), instead of 0..--seeds-1",
    )


def _add_ray_and_reuse_arguments(ex: argparse.ArgumentParser) -> None:
    """Add ``experiment``'s options of where runs come from: a Ray cluster, another grid."""
    ex.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run each job as a task on a Ray cluster (needs the ray extra): auto, "
        "ray://HOST:10001, HOST:6379, or local (a Ray instance on this machine). Workers need "
        "drmpc installed, not the --out folder: files travel through Ray",
    )
    ex.add_argument(
        "--ray-cpus",
        type=int,
        default=1,
        help="CPUs (and torch threads) each Ray task reserves (default 1)",
    )
    ex.add_argument(
        "--reuse",
        action="append",
        default=[],
        metavar="GRID",
        help="copy a run that this grid folder has not started from another grid folder "
        "holding the very same run (same config, same evaluation episodes) instead of "
        "training it, e.g. --reuse results/table1 for table2's base row (Table I's "
        "DR-MPC w/ OOD); repeatable",
    )


def _add_stress_arguments(ex: argparse.ArgumentParser) -> None:
    """Add ``experiment stress``'s options: the policies and scenarios it evaluates."""
    ex.add_argument(
        "--policies",
        default=None,
        metavar="POLICY,...",
        help="stress only: built-in policies (mpc, heuristic, heuristic-nearest, orca) and "
        "checkpoints, comma-separated (default: the built-ins and the committed "
        "results/table1 dr-mpc-ood seeds 0-2 and dr-mpc seed 0, and results/mixture's runs, "
        "where present); the seeds of one grid row are averaged",
    )
    ex.add_argument(
        "--scenarios",
        default=None,
        metavar="SCENARIO,...",
        help="stress only: scenarios, comma-separated (default paper and every stress-* scenario)",
    )


def _add_screen_parser(sub: Any) -> None:
    """Add ``screen`` (short runs of config variants, paired against fixed policies)."""
    sc = sub.add_parser(
        "screen",
        help="short runs of config variants side by side, paired against fixed policies",
        description="Train each --variant at each seed, evaluate every final policy and the "
        "--compare policies on the same episodes, and write screen.md/screen.json with the "
        "paired differences and training diagnostics. Re-running continues a screen.",
    )
    sc.add_argument(
        "--variant",
        action="append",
        required=True,
        metavar="NAME[:KEY=VALUE;...]",
        help="a named set of config overrides, e.g. paper or minq:agent.dsac.actor_q=min "
        "(repeatable)",
    )
    sc.add_argument("--model", default="dr-mpc", help="model kind (default dr-mpc)")
    sc.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    sc.add_argument("--steps", type=int, default=3_000, help="data steps per run (default 3000)")
    sc.add_argument("--episodes", type=int, default=60, help="evaluation episodes (default 60)")
    sc.add_argument(
        "--compare", default="mpc,heuristic", help="reference policies (default mpc,heuristic)"
    )
    sc.add_argument("--workers", type=int, default=2, help="training processes (default 2)")
    sc.add_argument("--out", required=True, help="screen folder")
    sc.set_defaults(func=cmd_screen)


def _add_plot_parser(sub: Any) -> None:
    """Add ``plot`` (training curves of run folders as a PNG)."""
    pl = sub.add_parser("plot", help="training curves of run folders as a PNG")
    pl.add_argument("runs", nargs="+", help="run folders written by drmpc train")
    pl.add_argument("--out", default="training_curves.png", help="PNG file to write")
    pl.add_argument(
        "--smooth",
        type=int,
        default=2_500,
        metavar="STEPS",
        help="pool the reward and outcome rates over the last STEPS data steps at each point "
        "(default 2500: five 500-step windows; 0: each window alone)",
    )
    pl.add_argument(
        "--reference",
        default="mpc,heuristic",
        metavar="POLICY,...",
        help="fixed policies run in the same training task, drawn as reward levels "
        "(default mpc,heuristic; 'none' for none)",
    )
    pl.add_argument(
        "--reference-steps",
        type=int,
        default=10_000,
        metavar="STEPS",
        help="data steps of each reference run (default 10000)",
    )
    pl.set_defaults(func=cmd_plot)
