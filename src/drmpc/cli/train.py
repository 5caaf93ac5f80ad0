"""``drmpc train``: train a model in the simulator, or offline from experience logs."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from drmpc.cli.common import (
    CONFIG_HELP,
    EXIT_INTERRUPTED,
    CLIError,
    add_experiment_options,
    eprint,
)
from drmpc.core.names import MODELS


def cmd_train(args: argparse.Namespace) -> int:
    """``drmpc train``: train in the simulator (or offline with ``--from-log``)."""
    from drmpc.core.config_io import apply_overrides, overrides_from_args
    from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer, TrainingInterruptedError

    if args.from_log or (args.resume and _is_offline_run(args.resume)):
        return _train_offline(args)
    if args.updates is not None:
        raise CLIError("--updates is for offline training; use it with --from-log")
    if args.restart and not args.resume:
        raise CLIError("--restart goes with --resume DIR (it starts DIR's run over)")
    if args.resume:
        fresh = args.restart and not (Path(args.resume) / "checkpoint.pt").is_file()
        trainer = Trainer(
            ExperimentConfig(),
            args.resume,
            resume=True,
            progress=not args.quiet,
            restart=args.restart,
        )
        if fresh:
            eprint(f"{args.resume} has no checkpoint: starting its run over from step 0")
        _note_machine_changes(args.resume, trainer.machine_changes)
    else:
        cfg = ExperimentConfig(
            train=_options(TrainConfig, model=args.model, steps=args.steps, seed=args.seed)
        )
        cfg = apply_overrides(cfg, overrides_from_args(args))
        out = _out(args, f"runs/{args.model}-seed{args.seed}")
        if (Path(out) / "checkpoint.pt").exists():
            raise CLIError(f"{out} already holds a run; use --resume {out} or another --out")
        trainer = Trainer(cfg, out, progress=not args.quiet)
    t0 = time.perf_counter()
    try:
        final = trainer.run()
    except TrainingInterruptedError as exc:
        eprint(f"drmpc: {exc}")
        return EXIT_INTERRUPTED
    eprint(f"wrote {final} in {time.perf_counter() - t0:.0f} s")
    print(str(final))
    return 0


def _options(cls: Any, **values: Any) -> Any:
    """``cls(**values)`` from same-named options: a bad value names the option (``--seed``)."""
    from drmpc.core.bounds import ConfigValueError

    try:
        return cls(**values)
    except ConfigValueError as exc:
        raise CLIError(f"--{exc.field} {exc.problem}") from None


def _out(args: argparse.Namespace, default: str) -> str:
    if args.out is None:
        return default
    if not str(args.out).strip():
        raise CLIError(f"--out must name a folder, got {args.out!r}")
    return str(args.out)


def _note_machine_changes(folder: str, changes: list[str]) -> None:
    if changes:
        eprint(
            f"note: {Path(folder) / 'checkpoint.pt'} was written on another machine or "
            f"software ({'; '.join(changes)}); the run continues from it, "
            "but need not be bit-identical to an uninterrupted run"
        )


def _is_offline_run(folder: str) -> bool:
    cfg = Path(folder) / "config.json"
    try:
        return cfg.is_file() and "offline" in json.loads(cfg.read_text())
    except json.JSONDecodeError as exc:
        raise CLIError(f"{cfg} is not valid JSON ({exc})") from exc


def _train_offline(args: argparse.Namespace) -> int:
    from drmpc.core.config_io import apply_overrides, overrides_from_args
    from drmpc.rl.offline import OfflineTrainer
    from drmpc.rl.trainer import ExperimentConfig, TrainConfig

    t0 = time.perf_counter()
    if args.resume:
        if args.from_log:
            raise CLIError("--resume continues with the run's own logs; drop --from-log")
        trainer = OfflineTrainer(
            ExperimentConfig(), [], args.resume, resume=True, progress=not args.quiet
        )
        _note_machine_changes(args.resume, trainer.machine_changes)
    else:
        cfg = ExperimentConfig(train=_options(TrainConfig, model=args.model, seed=args.seed))
        cfg = apply_overrides(cfg, overrides_from_args(args))
        out = _out(args, f"runs/{args.model}-offline-seed{args.seed}")
        if (Path(out) / "checkpoint.pt").exists():
            raise CLIError(f"{out} already holds a run; use --resume {out} or another --out")
        trainer = OfflineTrainer(
            cfg, args.from_log, out, updates=args.updates, progress=not args.quiet
        )
    eprint(
        f"{len(trainer.buffer)} logged transitions, {trainer.updates} updates "
        f"({trainer.updates_done} done) into {trainer.out}"
    )
    final = trainer.run()
    eprint(f"wrote {final} in {time.perf_counter() - t0:.0f} s")
    print(str(final))
    return 0


def add_parser(sub: Any, with_train_options: bool, show_all: bool) -> None:
    """Add ``train`` to ``drmpc``'s subparsers (its config options only if asked: torch)."""
    tr = sub.add_parser(
        "train",
        help="train a model (DSAC) and write checkpoints, metrics and config to --out",
        description="Train DR-MPC or a baseline. " + CONFIG_HELP,
    )
    tr.add_argument("--model", choices=MODELS, default="dr-mpc", help="model to train")
    tr.add_argument("--steps", type=int, default=37_500, help="data steps (paper: 37,500)")
    tr.add_argument("--seed", type=int, default=0, help="seed of the run")
    tr.add_argument("--out", default=None, help="run folder (default runs/<model>-seed<seed>)")
    tr.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR")
    tr.add_argument(
        "--restart",
        action="store_true",
        help="with --resume DIR: start DIR's run over if it has no checkpoint yet",
    )
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.add_argument(
        "--from-log",
        nargs="+",
        default=None,
        metavar="FILE.mcap",
        help="train offline on the transitions of these experience logs (no simulator)",
    )
    tr.add_argument(
        "--updates",
        type=int,
        default=None,
        help="with --from-log: gradient updates (default train.updates_per_step per transition)",
    )
    if with_train_options:
        add_experiment_options(tr, show_all)
    tr.set_defaults(func=cmd_train)


FIT_SEED_OFFSET = 100_000
"""The fitted critic's samples come from episodes this far from the check's seed."""


def cmd_departures(args: argparse.Namespace) -> int:
    """``drmpc departures RUN``: does departing from a_MPC pay where the critic says so?"""
    from drmpc.core.files import dumps_json
    from drmpc.eval.departure_check import (
        departure_check,
        load_training_agent,
        refit_critics,
        summarise_departures,
    )

    _check_departure_args(args)
    agent, cfg, buffer = load_training_agent(args.run, with_buffer=args.refit_critic > 0)
    if args.fit_control:
        print(dumps_json(_fit_control(args, agent, cfg)))
        return 0
    fit: dict[str, float] = {}
    if args.fit_advantage:
        from drmpc.eval.advantage_fit import fit_advantage

        eprint(f"fitting new critics to {args.fit_advantage:,} paired samples of other episodes")
        train = _fit_samples(args, agent, cfg)
        fitted = fit_advantage(
            agent, cfg, train, epochs=args.fit_epochs, lr=args.fit_lr, seed=args.seed
        )
        fit = {"fit_states": len(train), "fit_epochs": args.fit_epochs, **fitted}
    if buffer is not None:
        eprint(f"training the critics {args.refit_critic:,} more updates on the run's buffer")
        refit_critics(
            agent,
            cfg,
            buffer,
            args.refit_critic,
            args.seed,
            fresh=args.refit_fresh,
            critic_lr=args.refit_lr,
            q_clip=not args.refit_no_q_clip,
        )
    samples = departure_check(
        agent,
        cfg,
        args.episodes,
        args.seed,
        args.horizon,
        max_states=args.states,
        replicates=args.replicates,
        jitter=args.jitter,
    )
    summary = summarise_departures(samples)
    if fit:
        summary["fit"] = fit
    if args.json:
        print(dumps_json(summary))
        return 0
    _print_departures(args.run, summary)
    return 0


def _fit_samples(args: argparse.Namespace, agent: Any, cfg: Any) -> list[Any]:
    """The ``--fit-advantage N`` paired samples, with inputs, on episodes apart from the check's."""
    from drmpc.eval.departure_check import departure_check

    return departure_check(
        agent,
        cfg,
        episodes=10**4,
        seed=args.seed + FIT_SEED_OFFSET,
        horizon=args.horizon,
        max_states=args.fit_advantage,
        keep_inputs=True,
    )


def _fit_control(args: argparse.Namespace, agent: Any, cfg: Any) -> dict[str, Any]:
    """``--fit-advantage N --fit-control``: the critic against a plain MLP on held-out samples."""
    from drmpc.eval.advantage_fit import fit_control

    eprint(f"fitting the critic and an MLP to {args.fit_advantage:,} paired samples")
    samples = _fit_samples(args, agent, cfg)
    if len(samples) < 8:
        raise CLIError(f"--fit-control needs at least 8 departing states, found {len(samples)}")
    scores = fit_control(
        agent, cfg, samples, epochs=args.fit_epochs, lr=args.fit_lr, seed=args.seed
    )
    return {"fit_states": len(samples), "fit_epochs": args.fit_epochs, "fit_control": scores}


def _check_departure_args(args: argparse.Namespace) -> None:
    """Reject ``drmpc departures`` options out of range or that do not go together."""
    for flag, value, hi in (
        ("--episodes", args.episodes, 10_000),
        ("--states", args.states, 10**6),
    ):
        if not 1 <= value <= hi:
            raise CLIError(f"{flag} must be in [1, {hi:,}], got {value}")
    if not 1 <= args.horizon <= 10_000:
        raise CLIError(f"--horizon must be in [1, 10,000], got {args.horizon}")
    if not (Path(args.run) / "config.json").is_file():
        raise CLIError(f"{args.run} is not a run folder (no config.json)")
    if not 1 <= args.replicates <= 1_000:
        raise CLIError(f"--replicates must be in [1, 1,000], got {args.replicates}")
    if not 0 <= args.jitter <= 1.0:
        raise CLIError(f"--jitter must be in [0, 1] metres, got {args.jitter}")
    if not 0 <= args.refit_critic <= 10**7:
        raise CLIError(f"--refit-critic must be in [0, 10,000,000], got {args.refit_critic}")
    if args.refit_lr is not None and not 0 < args.refit_lr <= 1.0:
        raise CLIError(f"--refit-lr must be in (0, 1], got {args.refit_lr}")
    if (args.refit_fresh or args.refit_lr is not None or args.refit_no_q_clip) and not (
        args.refit_critic
    ):
        raise CLIError("--refit-fresh, --refit-lr and --refit-no-q-clip need --refit-critic N")
    if not 0 <= args.fit_advantage <= 10**6:
        raise CLIError(f"--fit-advantage must be in [0, 1,000,000], got {args.fit_advantage}")
    if args.fit_advantage and args.refit_critic:
        raise CLIError("--fit-advantage and --refit-critic are two different critics: pick one")
    if args.fit_control and not args.fit_advantage:
        raise CLIError("--fit-control needs --fit-advantage N (the samples to fit)")
    if not 1 <= args.fit_epochs <= 100_000:
        raise CLIError(f"--fit-epochs must be in [1, 100,000], got {args.fit_epochs}")
    if not 0 < args.fit_lr <= 1.0:
        raise CLIError(f"--fit-lr must be in (0, 1], got {args.fit_lr}")


def _print_departures(run: str, summary: dict[str, Any]) -> None:
    """Print the departure check's summary: a row per band, then the correlations."""
    print(f"{run}: {summary.get('all', {}).get('states', 0)} departing states")
    print("band      states  critic: Q(a)-Q(a_MPC)  world: G(a)-G(a_MPC) [95%]  sign agrees")
    for band, s in summary.items():
        if not isinstance(s, dict) or not s.get("states"):
            continue
        ci = s["realised_ci95"]
        print(
            f"{band:8s} {s['states']:7d}  {s['predicted']:+21.2f}  {s['realised']:+11.2f}"
            f" +- {ci if ci is not None else float('nan'):<10.2f}  {s['sign_agrees']:11.0%}"
        )
    if "correlation" in summary:
        print(f"correlation of predicted and realised advantage: {summary['correlation']:+.2f}")
    pr = summary.get("predictability")
    if pr:
        print(
            f"over {pr['replicates']} perturbed worlds per state: within-state std "
            f"{pr['within_std']:.2f}, between-state std {pr['between_std']:.2f}, so a state "
            f"decides {pr['intraclass_correlation']:.0%} of a sample's variance (best possible "
            f"correlation with one sample {pr['ceiling_correlation']:+.2f})"
        )
        if "correlation_with_mean" in pr:
            r = pr["correlation_with_mean"]
            print(f"correlation of predicted and mean advantage: {r:+.2f}")


def add_departures_parser(sub: Any) -> None:
    """Add ``departures`` (a learning diagnostic of a run's critic) to the subparsers."""
    dp = sub.add_parser(
        "departures",
        help="check a DR-MPC run's critic: do its departures from a_MPC pay?",
        description="At states where the run's deterministic policy departs from a_MPC, "
        "compare the critic's Q(s, a) - Q(s, a_MPC) with the paired return difference of "
        "two simulator branches (take a, or a_MPC, then follow the policy). Reads the run's "
        "checkpoint.pt; see docs/diagnostics.md.",
    )
    dp.add_argument("run", help="a dr-mpc or dr-mpc-ood run folder with a checkpoint.pt")
    dp.add_argument("--episodes", type=int, default=10, help="episodes walked (default 10)")
    dp.add_argument("--states", type=int, default=150, help="most states branched (default 150)")
    dp.add_argument("--horizon", type=int, default=60, help="steps per branch (default 60)")
    dp.add_argument("--seed", type=int, default=0, help="base seed of the episodes")
    dp.add_argument(
        "--refit-critic",
        type=int,
        default=0,
        metavar="N",
        help="first train the critics N more updates on the run's buffer, the policy fixed "
        "(does more training on the same data make the critic's advantages right?)",
    )
    dp.add_argument(
        "--refit-fresh",
        action="store_true",
        help="with --refit-critic: fit newly initialised critics instead of the run's",
    )
    dp.add_argument(
        "--refit-lr",
        type=float,
        default=None,
        metavar="X",
        help="with --refit-critic: the critics' learning rate (default the run's)",
    )
    dp.add_argument(
        "--refit-no-q-clip",
        action="store_true",
        help="with --refit-critic: the plain squared TD error instead of the run's Q-clip",
    )
    _add_fit_arguments(dp)
    dp.add_argument(
        "--replicates",
        type=int,
        default=1,
        metavar="K",
        help="paired samples per state, K - 1 of them in perturbed worlds (world's random "
        "stream reseeded, people moved by --jitter): how much of a sample the state decides",
    )
    dp.add_argument(
        "--jitter",
        type=float,
        default=0.01,
        metavar="M",
        help="std of the perturbed worlds' position offsets, metres (default 0.01)",
    )
    dp.add_argument("--json", action="store_true", help="print one JSON object")
    dp.set_defaults(func=cmd_departures)


def _add_fit_arguments(dp: Any) -> None:
    """``drmpc departures``' options of the advantage fit."""
    dp.add_argument(
        "--fit-advantage",
        type=int,
        default=0,
        metavar="N",
        help="first fit new critics by regression to N paired depart/stay samples of other "
        "episodes, then check them (can the network represent the advantage at all?)",
    )
    dp.add_argument(
        "--fit-control",
        action="store_true",
        help="with --fit-advantage: instead, fit the critic and a plain MLP to the same 75%% of "
        "the samples and score both on the other 25%% (is the critic's network the limit?); "
        "prints JSON and runs no check",
    )
    dp.add_argument(
        "--fit-epochs",
        type=int,
        default=200,
        metavar="E",
        help="with --fit-advantage: passes over the samples (default 200)",
    )
    dp.add_argument(
        "--fit-lr",
        type=float,
        default=3e-4,
        metavar="X",
        help="with --fit-advantage: the fit's Adam learning rate (default 3e-4, the paper's)",
    )
