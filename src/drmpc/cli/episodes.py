"""``drmpc simulate`` and ``drmpc evaluate``: run policies on seeded episodes."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from drmpc.cli.common import (
    CONFIG_HELP,
    MAX_EPISODES,
    MAX_SEED,
    CLIError,
    comma_list,
    env_config,
    eprint,
)
from drmpc.core.files import dumps_json

if TYPE_CHECKING:
    from drmpc.eval.runner import EpisodeRecord

OUTCOME_HOLD_S = 1.5
"""Seconds a video holds each episode's last frame, so its outcome can be read."""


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


def run_policy(
    scenarios: Sequence[str],
    policy_name: str,
    episodes: int,
    seed: int,
    render: str | None,
    env_config: Any = None,
    log: str | None = None,
    sample: bool = False,
    records_out: list[Any] | None = None,
    tanh_beta: float | None = None,
) -> dict[str, Any]:
    """Run ``policy_name`` on seeded episodes of ``scenarios`` and summarise outcomes."""
    from drmpc.eval.runner import summarise_by_scenario

    _check_run_arguments(episodes, seed, render, log)
    frames: list[np.ndarray] = []
    records: list[EpisodeRecord] = []
    steps = None if log is None else _TransitionLog(log, policy_name, scenarios, env_config)
    per = [
        episodes // len(scenarios) + (i < episodes % len(scenarios)) for i in range(len(scenarios))
    ]
    fps = 4
    for name, n in zip(scenarios, per, strict=True):
        if n == 0:
            continue
        got, fps = _run_scenario(
            name, n, policy_name, seed, env_config, sample, tanh_beta, render, frames, steps
        )
        records.extend(got)
    if steps is not None:
        steps.writer.close()
        eprint(f"wrote {log}")
    if render:
        from drmpc.sim.render import save_video

        save_video(frames, render, fps=fps)
        eprint(f"wrote {render} ({len(frames)} frames)")
    if records_out is not None:
        records_out.extend(records)
    return summarise_by_scenario(records)


def _check_run_arguments(episodes: int, seed: int, render: str | None, log: str | None) -> None:
    """Raise :class:`CLIError` for an episode count, seed or output file that is refused."""
    if not 1 <= episodes <= MAX_EPISODES:
        raise CLIError(f"--episodes must be in [1, {MAX_EPISODES:,}], got {episodes}")
    if not 0 <= seed <= MAX_SEED - episodes:
        raise CLIError(f"--seed must be in [0, {MAX_SEED - episodes:,}], got {seed}")
    if render is not None and not render.lower().endswith((".gif", ".mp4")):
        raise CLIError(f"--render must name a .gif or .mp4 file, got {render!r}")
    if log is not None and not log.lower().endswith(".mcap"):
        raise CLIError(f"--log must name a .mcap file, got {log!r}")
    for flag, target in (("--render", render), ("--log", log)):
        # Checked before the episodes run, so a typo does not cost the whole simulation.
        folder = Path(target).parent if target is not None else None
        if folder is not None and not folder.is_dir():
            raise CLIError(f"{flag} {target}: folder {folder} does not exist")


class _TransitionLog:
    """The ``--log`` experience log, and the simulated clock that stamps its transitions.

    One clock runs through every scenario, so the log's time stamps never go back.
    """

    def __init__(
        self, log: str, policy_name: str, scenarios: Sequence[str], env_config: Any
    ) -> None:
        from drmpc.core.config_io import to_dict
        from drmpc.env.config import EnvConfig
        from drmpc.runtime.experience_log import ExperienceLogWriter

        cfg = env_config or EnvConfig()
        self.writer = ExperienceLogWriter(
            log,
            metadata={
                "policy": policy_name,
                "scenarios": json.dumps(list(scenarios)),
                "obs": json.dumps(to_dict(cfg.obs)),
                "robot": json.dumps(to_dict(cfg.robot)),
                "source": "drmpc simulate",
            },
        )
        self.clock = 0.0

    def on_step(self, env: Any, policy: Any) -> Callable[..., None]:
        """The ``on_step`` callback of :func:`run_episodes` that logs ``policy`` in ``env``."""

        def record_step(
            obs: Any, reward: float, next_obs: Any, terminated: bool, truncated: bool, info: Any
        ) -> None:
            self.clock += env.config.robot.dt
            terms = {
                k.removeprefix("reward/"): v for k, v in info.items() if k.startswith("reward/")
            }
            self.writer.log_transition(
                self.clock,
                obs,
                info["executed_action"],
                reward,
                next_obs,
                terminated,
                truncated,
                int(getattr(policy, "last_decision", {}).get("cell", -1)),
                terms,
            )

        return record_step


def _run_scenario(
    name: str,
    n: int,
    policy_name: str,
    seed: int,
    env_config: Any,
    sample: bool,
    tanh_beta: float | None,
    render: str | None,
    frames: list[np.ndarray],
    steps: _TransitionLog | None,
) -> tuple[list[EpisodeRecord], int]:
    """Run ``n`` seeded episodes of scenario ``name``; their records and the video's fps.

    With ``render``, the frames (each episode's last one held) are appended to ``frames``;
    with ``steps``, every transition goes to the experience log.
    """
    from drmpc.env.crowd_env import PathCrowdEnv
    from drmpc.eval.policies import make_policy
    from drmpc.eval.runner import run_episodes

    env = PathCrowdEnv(name, env_config, render_mode="rgb_array" if render else None)
    fps = int(env.metadata["render_fps"])
    policy = make_policy(policy_name, env, sample=sample, tanh_beta=tanh_beta)
    counter = iter(range(1, n + 1))

    def progress(rec: EpisodeRecord) -> None:
        done = next(counter)
        eprint(
            f"[{name} {done}/{n}] leg {rec.leg}: {rec.outcome} in {rec.steps} steps"
            + (f", nnt {rec.nnt:.2f}" if rec.nnt is not None else "")
        )

    on_frame: Callable[[np.ndarray], None] | None = None
    on_episode: Callable[[EpisodeRecord], None] = progress
    actor: Any = policy
    if render:
        on_frame = frames.append
        actor = _CaptionedPolicy(policy, env, n)

        def held(rec: EpisodeRecord) -> None:
            frames.extend([frames[-1]] * int(OUTCOME_HOLD_S * fps))  # hold the outcome
            progress(rec)

        on_episode = held

    records = run_episodes(
        env,
        actor,
        n,
        seed,
        on_frame=on_frame,
        progress=on_episode,
        on_step=steps.on_step(env, policy) if steps is not None else None,
    )
    return records, fps


def cmd_simulate(args: argparse.Namespace) -> int:
    """``drmpc simulate``: run a policy in one scenario and print its outcomes."""
    summary = run_policy(
        [args.scenario],
        args.policy,
        args.episodes,
        args.seed,
        args.render,
        env_config(args),
        args.log,
    )
    print(dumps_json(summary) if args.json else _format_summary(summary))
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    """``drmpc evaluate``: fixed seeded evaluation, paired against ``--compare``."""
    from drmpc.eval.runner import aggregate

    scenarios = args.scenario or ["paper"]
    compare = comma_list(args.compare, "--compare") or []
    if args.tanh_beta is not None:
        if len(args.policy) != 1:
            raise CLIError("--tanh-beta goes with a single --policy")
        if not -1.0 < args.tanh_beta < 1.0:
            raise CLIError(f"--tanh-beta must lie in (-1, 1), got {args.tanh_beta}")
    if compare and len(args.policy) != 1:
        raise CLIError("--compare goes with a single --policy")
    if len(args.policy) == 1:
        env_cfg = env_config(args)
        records: list[Any] = []
        summary = run_policy(
            scenarios, args.policy[0], args.episodes, args.seed, None, env_cfg,
            sample=args.sample, records_out=records, tanh_beta=args.tanh_beta,
        )  # fmt: skip
        if compare:
            from drmpc.eval.runner import paired_difference

            summary["paired"] = {}
            for other in compare:
                base: list[Any] = []
                run_policy(
                    scenarios, other, args.episodes, args.seed, None, env_cfg, records_out=base
                )
                summary["paired"][other] = paired_difference(records, base)
        if args.json:
            print(dumps_json(summary))
        else:
            print(_format_summary(summary))
            for other, p in summary.get("paired", {}).items():
                print(f"paired against {other} ({p['episodes']} episodes): " + ", ".join(
                    f"{k} {v['diff']:+.3f} +- {v['ci95'] or 0:.3f}" for k, v in p.items()
                    if isinstance(v, dict) and v["diff"] is not None
                ))  # fmt: skip
        return 0
    env_cfg = env_config(args)
    per = {
        p: run_policy(scenarios, p, args.episodes, args.seed, None, env_cfg) for p in args.policy
    }
    summary = aggregate(per)
    if args.json:
        print(dumps_json(summary))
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


def add_parsers(sub: Any, show_all: bool) -> None:
    """Add ``simulate`` and ``evaluate`` to ``drmpc``'s subparsers."""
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
    sim.set_defaults(func=cmd_simulate)
    from drmpc.core.config_io import add_config_arguments
    from drmpc.env.config import EnvConfig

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
        "--tanh-beta",
        type=float,
        default=None,
        metavar="X",
        help="evaluate a DR-MPC checkpoint (one --policy) with tanh(beta) set to X in (-1, 1): "
        "alpha = clip(alpha_raw + X, 0, 1), so a lower X widens the dead zone in which the "
        "residual is off (the paper starts at tanh(-0.8) = -0.66)",
    )
    ev.add_argument(
        "--compare",
        default=None,
        metavar="POLICY,...",
        help="also run these policies on the same episodes and report paired differences "
        "(e.g. mpc,heuristic)",
    )
    ev.set_defaults(func=cmd_evaluate)
    add_config_arguments(ev, EnvConfig, "env.", hidden=not show_all)
