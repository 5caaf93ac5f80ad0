"""The ``drmpc`` command line (design.md's contract).

Every subcommand writes results to stdout (exactly one JSON object with ``--json``) and
progress to stderr. Bad input exits with status 2 and a one-line message, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
OUTCOME_HOLD_S = 1.5
"""Seconds a video holds each episode's last frame, so its outcome can be read."""


class CLIError(Exception):
    """A problem with the user's input, reported as one line."""


def _eprint(*args: object) -> None:
    print(*args, file=sys.stderr, flush=True)


def _format_summary(summary: dict[str, Any]) -> str:
    def fmt(v: Any) -> str:
        return "-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)

    cols = ["episodes", "sr", "edr", "shrr", "scrr", "atr", "nnt", "disturbance", "deviation"]
    if any("timeout" in s for s in [summary, *summary.get("per_scenario", {}).values()]):
        cols.insert(6, "timeout")
    rows = [["scenario", *cols]]
    for name, s in summary.get("per_scenario", {}).items():
        rows.append([name, *(fmt(s.get(c, 0.0)) for c in cols)])
    rows.append(["all", *(fmt(summary.get(c, 0.0)) for c in cols)])
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def _env_config(args: argparse.Namespace) -> Any:
    from drmpc.config_io import apply_overrides, overrides_from_args
    from drmpc.sim.env import EnvConfig

    over = {k.removeprefix("env."): v for k, v in overrides_from_args(args).items()}
    return apply_overrides(EnvConfig(), over)


class _CaptionedPolicy:
    """A policy that tells the environment's rendering who acts, which episode, what happened.

    Each action sets ``env.render_info``'s marker from the policy's ``last_decision`` (an OOD
    state, a heuristic override) before the step's frame is drawn; each reset advances the
    episode counter.
    """

    def __init__(self, policy: Any, env: Any, episodes: int):
        self.policy, self.env, self.episodes = policy, env, episodes
        name = str(getattr(policy, "name", "policy"))
        parts = Path(name).parts
        self.name = "/".join(parts[-2:]) if len(parts) > 2 else name  # a checkpoint's run/file
        self.done = 0
        env.render_info.update(policy=self.name, episode=f"episode 1/{episodes}", marker=None)

    def reset(self) -> None:
        self.done += 1
        self.env.render_info.update(episode=f"episode {self.done}/{self.episodes}", marker=None)
        self.policy.reset()

    def act(self, obs: Any, env: Any) -> np.ndarray:
        action = self.policy.act(obs, env)
        d = getattr(self.policy, "last_decision", {})
        marker = "override" if d.get("overridden") else None
        if marker is None and d.get("in_distribution") is False:
            marker = "OOD"
        self.env.render_info["marker"] = marker
        return np.asarray(action)


def _run_policy(
    scenarios: Sequence[str],
    policy_name: str,
    episodes: int,
    seed: int,
    render: str | None,
    env_config: Any = None,
    log: str | None = None,
    sample: bool = False,
    records_out: list[Any] | None = None,
) -> dict[str, Any]:
    from drmpc.eval.runner import EpisodeRecord, run_episodes, summarise_by_scenario
    from drmpc.policies import make_policy
    from drmpc.sim.env import PathCrowdEnv

    if episodes < 1:
        raise CLIError(f"--episodes must be at least 1, got {episodes}")
    if render is not None and not render.lower().endswith((".gif", ".mp4")):
        raise CLIError(f"--render must name a .gif or .mp4 file, got {render!r}")
    if log is not None and not log.lower().endswith(".mcap"):
        raise CLIError(f"--log must name a .mcap file, got {log!r}")
    for flag, target in (("--render", render), ("--log", log)):
        # Checked before the episodes run, so a typo does not cost the whole simulation.
        folder = Path(target).parent if target is not None else None
        if folder is not None and not folder.is_dir():
            raise CLIError(f"{flag} {target}: folder {folder} does not exist")
    frames: list[np.ndarray] = []
    records: list[EpisodeRecord] = []
    writer = None
    if log is not None:
        from drmpc.config_io import to_dict
        from drmpc.runtime.experience_log import ExperienceLogWriter
        from drmpc.sim.env import EnvConfig

        cfg = env_config or EnvConfig()
        writer = ExperienceLogWriter(
            log,
            metadata={
                "policy": policy_name,
                "scenarios": json.dumps(list(scenarios)),
                "obs": json.dumps(to_dict(cfg.obs)),
                "robot": json.dumps(to_dict(cfg.robot)),
                "source": "drmpc simulate",
            },
        )
    clock = [0.0]

    def record_step(
        obs: Any, reward: float, next_obs: Any, terminated: bool, truncated: bool, info: Any
    ) -> None:
        assert writer is not None
        clock[0] += env.config.robot.dt
        terms = {k.removeprefix("reward/"): v for k, v in info.items() if k.startswith("reward/")}
        writer.log_transition(
            clock[0],
            obs,
            info["executed_action"],
            reward,
            next_obs,
            terminated,
            truncated,
            int(getattr(policy, "last_decision", {}).get("cell", -1)),
            terms,
        )

    per = [
        episodes // len(scenarios) + (i < episodes % len(scenarios)) for i in range(len(scenarios))
    ]
    fps = 4
    for name, n in zip(scenarios, per, strict=True):
        if n == 0:
            continue
        env = PathCrowdEnv(name, env_config, render_mode="rgb_array" if render else None)
        fps = int(env.metadata["render_fps"])
        policy = make_policy(policy_name, env, sample=sample)

        counter = iter(range(1, n + 1))

        def progress(rec: EpisodeRecord, _n: int = n, _name: str = name, _c: Any = counter) -> None:
            done = next(_c)
            _eprint(
                f"[{_name} {done}/{_n}] leg {rec.leg}: {rec.outcome} in {rec.steps} steps"
                + (f", nnt {rec.nnt:.2f}" if rec.nnt is not None else "")
            )

        on_frame: Callable[[np.ndarray], None] | None = None
        on_episode: Callable[[EpisodeRecord], None] = progress
        actor: Any = policy
        if render:
            on_frame = frames.append
            actor = _CaptionedPolicy(policy, env, n)

            def held(rec: EpisodeRecord, _inner: Any = progress, _f: int = fps) -> None:
                frames.extend([frames[-1]] * int(OUTCOME_HOLD_S * _f))  # hold the outcome
                _inner(rec)

            on_episode = held

        records.extend(
            run_episodes(
                env,
                actor,
                n,
                seed,
                on_frame=on_frame,
                progress=on_episode,
                on_step=record_step if writer is not None else None,
            )
        )
    if writer is not None:
        writer.close()
        _eprint(f"wrote {log}")
    if render:
        from drmpc.sim.render import save_video

        save_video(frames, render, fps=fps)
        _eprint(f"wrote {render} ({len(frames)} frames)")
    if records_out is not None:
        records_out.extend(records)
    return summarise_by_scenario(records)


def _cmd_simulate(args: argparse.Namespace) -> int:
    summary = _run_policy(
        [args.scenario],
        args.policy,
        args.episodes,
        args.seed,
        args.render,
        _env_config(args),
        args.log,
    )
    print(json.dumps(summary) if args.json else _format_summary(summary))
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from drmpc.eval.runner import aggregate

    scenarios = args.scenario or ["paper"]
    compare = _comma_list(args.compare, "--compare") or []
    if compare and len(args.policy) != 1:
        raise CLIError("--compare goes with a single --policy")
    if len(args.policy) == 1:
        env_cfg = _env_config(args)
        records: list[Any] = []
        summary = _run_policy(
            scenarios, args.policy[0], args.episodes, args.seed, None, env_cfg,
            sample=args.sample, records_out=records,
        )  # fmt: skip
        if compare:
            from drmpc.eval.runner import paired_difference

            summary["paired"] = {}
            for other in compare:
                base: list[Any] = []
                _run_policy(
                    scenarios, other, args.episodes, args.seed, None, env_cfg, records_out=base
                )
                summary["paired"][other] = paired_difference(records, base)
        if args.json:
            print(json.dumps(summary))
        else:
            print(_format_summary(summary))
            for other, p in summary.get("paired", {}).items():
                print(f"paired against {other} ({p['episodes']} episodes): " + ", ".join(
                    f"{k} {v['diff']:+.3f} +- {v['ci95'] or 0:.3f}" for k, v in p.items()
                    if isinstance(v, dict) and v["diff"] is not None
                ))  # fmt: skip
        return 0
    env_cfg = _env_config(args)
    per = {
        p: _run_policy(scenarios, p, args.episodes, args.seed, None, env_cfg) for p in args.policy
    }
    summary = aggregate(per)
    if args.json:
        print(json.dumps(summary))
    else:
        for name, s in per.items():
            print(f"{name}\n{_format_summary(s)}\n")
        ci = summary["ci95"]
        print(
            "mean over policies (95% CI): "
            + ", ".join(
                f"{k} {summary[k]:.3f} +- {ci[k]:.3f}"
                for k in ("sr", "edr", "shrr", "scrr", "atr", "nnt")
                if summary[k] is not None and ci[k] is not None
            )
        )
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from drmpc.config_io import apply_overrides, overrides_from_args
    from drmpc.rl.trainer import (
        ExperimentConfig,
        TrainConfig,
        Trainer,
        TrainingInterruptedError,
    )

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
            _eprint(f"{args.resume} has no checkpoint: starting its run over from step 0")
        _note_machine_changes(args.resume, trainer.machine_changes)
    else:
        cfg = ExperimentConfig(
            train=TrainConfig(model=args.model, steps=args.steps, seed=args.seed)
        )
        cfg = apply_overrides(cfg, overrides_from_args(args))
        out = args.out or f"runs/{args.model}-seed{args.seed}"
        if (Path(out) / "checkpoint.pt").exists():
            raise CLIError(f"{out} already holds a run; use --resume {out} or another --out")
        trainer = Trainer(cfg, out, progress=not args.quiet)
    t0 = time.perf_counter()
    try:
        final = trainer.run()
    except TrainingInterruptedError as exc:
        _eprint(f"drmpc: {exc}")
        return EXIT_INTERRUPTED
    _eprint(f"wrote {final} in {time.perf_counter() - t0:.0f} s")
    print(str(final))
    return 0


def _note_machine_changes(folder: str, changes: list[str]) -> None:
    if changes:
        _eprint(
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
    from drmpc.config_io import apply_overrides, overrides_from_args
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
        cfg = ExperimentConfig(train=TrainConfig(model=args.model, seed=args.seed))
        cfg = apply_overrides(cfg, overrides_from_args(args))
        out = args.out or f"runs/{args.model}-offline-seed{args.seed}"
        if (Path(out) / "checkpoint.pt").exists():
            raise CLIError(f"{out} already holds a run; use --resume {out} or another --out")
        trainer = OfflineTrainer(
            cfg, args.from_log, out, updates=args.updates, progress=not args.quiet
        )
    _eprint(
        f"{len(trainer.buffer)} logged transitions, {trainer.updates} updates "
        f"({trainer.done} done) into {trainer.out}"
    )
    final = trainer.run()
    _eprint(f"wrote {final} in {time.perf_counter() - t0:.0f} s")
    print(str(final))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from drmpc.eval.curves import plot_training_curves

    if args.smooth < 0:
        raise CLIError(f"--smooth must be at least 0, got {args.smooth}")
    levels = None
    refs = [] if args.reference == "none" else _comma_list(args.reference, "--reference")
    if args.reference_steps < 1:
        raise CLIError(f"--reference-steps must be at least 1, got {args.reference_steps}")
    if refs:
        from drmpc.eval.reference import reference_levels

        _eprint(f"running {', '.join(refs)} in the runs' training task for the reference lines")
        levels = reference_levels(args.runs, refs, steps=args.reference_steps)
    out = plot_training_curves(args.runs, args.out, args.smooth, levels)
    _eprint(f"wrote {out}")
    return 0


def _comma_list(text: str | None, option: str) -> list[str] | None:
    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise CLIError(f"{option} needs a comma-separated list, got {text!r}")
    return items


def _cmd_experiment(args: argparse.Namespace) -> int:
    from drmpc.experiments.grid import run_grid, table_grid
    from drmpc.experiments.tables import format_duration, write_tables

    for opt, low in (
        ("seeds", 1), ("steps", 1), ("workers", 0), ("episodes", 1), ("ray_cpus", 1),
    ):  # fmt: skip
        if getattr(args, opt) < low:
            flag = "--" + opt.replace("_", "-")
            raise CLIError(f"{flag} must be at least {low}, got {getattr(args, opt)}")
    seeds: int | list[int] = args.seeds
    seed_list = _comma_list(args.seed_list, "--seed-list")
    if seed_list is not None:
        try:
            seeds = sorted({int(s) for s in seed_list})
        except ValueError:
            raise CLIError(f"--seed-list takes integers like 0,2, got {args.seed_list!r}") from None
    rows = _comma_list(args.models, "--models")
    specs, baselines = table_grid(args.table, seeds, args.steps, rows)
    out = Path(args.out or f"results/{args.table}")
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out}: exists and is not a folder")
    if args.status:
        return _print_grid_status(args.table, specs, baselines, out, args.episodes, args.reuse)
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
    )
    files = write_tables(out, args.table)
    _eprint(
        f"wrote {files.markdown}, {files.csv}"
        + (f", {files.curves}" if files.curves else "")
        + f"; training wall time {format_duration(files.train_seconds)} over the runs, "
        f"{format_duration(time.perf_counter() - t0)} for this call"
    )
    if result.failed:
        _eprint(
            f"{len(result.failed)} failed: "
            + ", ".join(f"{r.run_id} ({r.error})" for r in result.failed)
            + "; run the same command again to retry them"
        )
    print(files.text, end="")
    return 1 if result.failed else 0


def _cmd_screen(args: argparse.Namespace) -> int:
    from drmpc.experiments.screen import parse_variant, run_screen
    from drmpc.rl.trainer import MODELS

    if args.model not in MODELS:
        raise CLIError(f"--model {args.model!r}: use one of {', '.join(MODELS)}")
    for opt, low in (("steps", 1), ("episodes", 1), ("workers", 0)):
        if getattr(args, opt) < low:
            raise CLIError(f"--{opt} must be at least {low}, got {getattr(args, opt)}")
    try:
        seeds = sorted({int(s) for s in _comma_list(args.seeds, "--seeds") or []})
    except ValueError:
        raise CLIError(f"--seeds takes integers like 0,1,2, got {args.seeds!r}") from None
    variants = [parse_variant(v) for v in args.variant]
    if len({v.name for v in variants}) != len(variants):
        raise CLIError("--variant names must differ")
    baselines = _comma_list(args.compare, "--compare") or []
    text = run_screen(
        Path(args.out), variants, args.model, seeds, args.steps, args.episodes, baselines,
        workers=args.workers,
    )  # fmt: skip
    print(text, end="")
    return 0


def _print_grid_status(
    table: str,
    specs: Sequence[Any],
    baselines: Sequence[str],
    out: Path,
    episodes: int,
    reuse: Sequence[str] = (),
) -> int:
    from drmpc.experiments.grid import grid_status
    from drmpc.experiments.tables import format_duration

    rows = grid_status(specs, out, eval_episodes=episodes, baselines=baselines, reuse=reuse)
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


CONFIG_HELP = (
    "Every config field is also an option (--env.reward.goal -5, --agent.dsac.actor_lr 3e-4, "
    "...): --help-all lists them with their sources."
)


def build_parser(
    with_train_options: bool = True, show_all: bool = False
) -> argparse.ArgumentParser:
    """The argument parser of ``drmpc``.

    Args:
        with_train_options: add an option for every config field to ``train`` (imports
            torch, so the other subcommands skip it to start fast).
        show_all: list the config-field options in ``--help`` (what ``--help-all`` asks).
    """
    parser = argparse.ArgumentParser(
        prog="drmpc", description="DR-MPC social navigation: simulate, train, evaluate."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser(
        "simulate",
        help="run a policy in a scenario and report outcomes",
        description="Run a policy in a scenario and report outcomes. " + CONFIG_HELP,
    )
    sim.add_argument("--scenario", default="paper", help="built-in name or YAML file")
    sim.add_argument("--policy", default="mpc", help="mpc, orca, heuristic or a checkpoint")
    sim.add_argument("--episodes", type=int, default=4, help="episodes to run (default 4)")
    sim.add_argument("--seed", type=int, default=0, help="base seed of the episodes")
    sim.add_argument("--render", default=None, help="write the episodes to a .gif or .mp4")
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.add_argument(
        "--log",
        default=None,
        metavar="FILE.mcap",
        help="record every step's transition (s, a, r, s') in an MCAP experience log",
    )
    sim.set_defaults(func=_cmd_simulate)
    from drmpc.config_io import add_config_arguments
    from drmpc.sim.env import EnvConfig

    add_config_arguments(sim, EnvConfig, "env.", hidden=not show_all)

    ev = sub.add_parser(
        "evaluate",
        help="fixed seeded evaluation of a policy",
        description="Fixed seeded evaluation of policies. " + CONFIG_HELP,
    )
    ev.add_argument(
        "--policy",
        required=True,
        nargs="+",
        help="mpc, orca, heuristic or checkpoints; several (e.g. one per training seed) "
        "are averaged with 95%% confidence intervals",
    )
    ev.add_argument(
        "--scenario", action="append", help="built-in name or YAML file (repeatable; default paper)"
    )
    ev.add_argument("--episodes", type=int, default=100, help="episodes in all (default 100)")
    ev.add_argument("--seed", type=int, default=0, help="base seed of the evaluation")
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    ev.add_argument(
        "--sample",
        action="store_true",
        help="checkpoints act as in training (sampled cell, alpha and candidates) instead of "
        "deterministically",
    )
    ev.add_argument(
        "--compare",
        default=None,
        metavar="POLICY,...",
        help="also run these policies on the same episodes and report paired differences "
        "(e.g. mpc,heuristic)",
    )
    ev.set_defaults(func=_cmd_evaluate)
    add_config_arguments(ev, EnvConfig, "env.", hidden=not show_all)

    tr = sub.add_parser(
        "train",
        help="train a model (DSAC) and write checkpoints, metrics and config to --out",
        description="Train DR-MPC or a baseline. " + CONFIG_HELP,
    )
    models = ("dr-mpc", "dr-mpc-ood", "drl", "residual-drl")
    tr.add_argument("--model", choices=models, default="dr-mpc", help="model to train")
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
        from drmpc.config_io import add_config_arguments
        from drmpc.rl.trainer import ExperimentConfig

        duplicates = ("train.model", "train.steps", "train.seed")  # --model, --steps, --seed
        add_config_arguments(tr, ExperimentConfig, hidden=not show_all, skip=duplicates)
    tr.set_defaults(func=_cmd_train)

    ex = sub.add_parser(
        "experiment",
        help="train and evaluate the grid of a paper table (models x seeds), then tabulate",
        description="Reproduce the paper's Table I (model comparison) or Table II (reward "
        "ablation): train every run of the grid, evaluate each on fixed seeded episodes, and "
        "write <out>/<table>.md, .csv and _curves.png. Re-running skips complete runs and "
        "resumes interrupted ones.",
    )
    ex.add_argument("table", choices=("table1", "table2"), help="which table")
    ex.add_argument("--seeds", type=int, default=3, help="training seeds per row (default 3)")
    ex.add_argument("--steps", type=int, default=37_500, help="data steps per run (paper: 37,500)")
    ex.add_argument(
        "--workers",
        type=int,
        default=1,
        help="runs trained at once in local processes (default 1; 0: in this process)",
    )
    ex.add_argument("--out", default=None, help="grid folder (default results/<table>)")
    ex.add_argument(
        "--episodes", type=int, default=100, help="evaluation episodes per run (default 100)"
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
    ex.add_argument(
        "--status",
        action="store_true",
        help="train nothing: print each run's state (complete, resumable at step N, ...), "
        "the training time spent and an estimate of the time left, and exit",
    )
    ex.set_defaults(func=_cmd_experiment)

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
    sc.set_defaults(func=_cmd_screen)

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
    pl.set_defaults(func=_cmd_plot)
    from drmpc.actor_learner_cli import add_subcommands

    add_subcommands(sub, with_config_options=with_train_options, show_all=show_all)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``drmpc`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    show_all = "--help-all" in argv
    argv = ["--help" if a == "--help-all" else a for a in argv]
    parser = build_parser(
        with_train_options=bool(argv) and argv[0] in ("train", "learner"), show_all=show_all
    )
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (CLIError, ValueError, FileNotFoundError, RuntimeError, OSError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        _eprint(f"drmpc: error: {msg}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        _eprint("drmpc: interrupted")
        return EXIT_INTERRUPTED
    except Exception as exc:  # an internal error: still one line unless asked for more
        if os.environ.get("DRMPC_DEBUG"):
            raise
        _eprint(
            f"drmpc: internal error: {type(exc).__name__}: {exc} "
            "(DRMPC_DEBUG=1 shows the traceback)"
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
