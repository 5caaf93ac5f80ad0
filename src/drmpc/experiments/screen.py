"""Screens: short training runs of config variants side by side, judged against fixed policies.

A screen trains every variant (a named set of config overrides) at every seed for the same
number of steps, evaluates each final policy on the same seeded episodes as the reference
policies (``mpc`` where DR-MPC starts, ``heuristic`` where it falls back), and reports the
per-episode paired differences (:func:`drmpc.eval.runner.paired_difference`) next to the
training diagnostics (departures from a_MPC, alpha, the critic check). It is the "screen with
short runs, several seeds, paired comparisons" step before a full grid.

Layout of the screen folder::

    <variant>-seed<k>/          a training run (config, metrics, checkpoints, final.pt)
    <variant>-seed<k>/screen_eval.json   its evaluation, with the paired differences
    screen.json, screen.md      the table
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drmpc.core.config_io import add_config_arguments, apply_overrides, overrides_from_args
from drmpc.core.files import atomic_write_json, atomic_write_text, read_metrics
from drmpc.eval.runner import (
    EpisodeRecord,
    mean_ci95,
    paired_difference,
    run_episodes,
    summarise,
)
from drmpc.experiments.table_format import RATE, format_cell

EVAL_FILE = "screen_eval.json"
BASELINE_FOLDER = "baselines"
DIAGNOSTICS = (
    ("rollout/departs_from_mpc", "departs"),
    ("policy/alpha_mean", "alpha"),
    ("critic/overestimation", "Q - G"),
)
"""Training metrics averaged over the run's windows after ``settle`` steps: key, header."""

SHARE_DIAGNOSTICS = ("rollout/departs_from_mpc", "policy/alpha_mean")
"""Diagnostics that lie in [0, 1], whose intervals are clipped to that range."""

LEGEND = (
    "SR, SHRR, SCRR: the success, safety-human raise and safety-corridor raise rates of the "
    "evaluation episodes; Return: the reward summed over an evaluation episode; departs: the "
    "share of training steps whose action departed from a_MPC; alpha: the actor's mean alpha; "
    "Q - G: the critics' over-estimation, their mean Q minus the soft return the states "
    "actually led to."
)
"""The metric legend under the screen's table."""


@dataclass(frozen=True)
class Variant:
    """A named set of config overrides (``{"agent.dsac.actor_q": "min"}``)."""

    name: str
    overrides: dict[str, Any]


def parse_variant(text: str) -> Variant:
    """``NAME`` or ``NAME:key=value;key=value`` (keys are config fields, as CLI options).

    Values are typed as the command line types them (``--agent.dsac.actor_q min``).

    Raises:
        ValueError: a malformed variant or an unknown or ill-typed field, named.
    """
    from drmpc.rl.config import ExperimentConfig

    name, _, rest = text.partition(":")
    if not name or not all(c.isalnum() or c in "-_." for c in name):
        raise ValueError(f"variant {text!r}: the name must be letters, digits, '-', '_', '.'")
    argv: list[str] = []
    for item in filter(None, (p.strip() for p in rest.split(";"))):
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"variant {name}: {item!r} is not key=value")
        argv += [f"--{key.strip()}", value.strip()]
    parser = argparse.ArgumentParser(prog=f"variant {name}", add_help=False, exit_on_error=False)
    add_config_arguments(parser, ExperimentConfig)
    try:
        args, unknown = parser.parse_known_args(argv)
    except argparse.ArgumentError as exc:
        raise ValueError(f"variant {name}: {exc}") from None
    if unknown:
        raise ValueError(f"variant {name}: unknown config field {unknown[0].lstrip('-')}")
    return Variant(name, overrides_from_args(args))


def run_folder(root: Path, variant: str, seed: int) -> Path:
    """Where a variant's run at ``seed`` lives."""
    return root / f"{variant}-seed{seed}"


def train_run(
    root: Path, variant: Variant, model: str, seed: int, steps: int, progress: bool = False
) -> Path:
    """Train (or resume, or skip if done) one run of the screen; returns its ``final.pt``."""
    from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer

    out = run_folder(root, variant.name, seed)
    final = out / "final.pt"
    if final.is_file():
        return final
    if (out / "checkpoint.pt").is_file():
        return Trainer(ExperimentConfig(), out, resume=True, progress=progress).run()
    cfg = ExperimentConfig(train=TrainConfig(model=model, steps=steps, seed=seed))
    cfg = apply_overrides(cfg, variant.overrides)
    return Trainer(cfg, out, progress=progress).run()


def _baseline_records(root: Path, name: str, episodes: int, seed: int) -> list[EpisodeRecord]:
    """A reference policy's evaluation episodes, computed once per screen folder."""
    from drmpc.env.crowd_env import PathCrowdEnv
    from drmpc.eval.policies import make_policy

    path = root / BASELINE_FOLDER / f"{name}-{episodes}-seed{seed}.json"
    if path.is_file():
        return [EpisodeRecord(**r) for r in json.loads(path.read_text())]
    env = PathCrowdEnv("paper")
    recs = run_episodes(env, make_policy(name, env), episodes, seed)
    atomic_write_json(path, [r.__dict__ for r in recs])
    return recs


def evaluate_run(
    root: Path, folder: Path, baselines: Sequence[str], episodes: int, seed: int = 0
) -> dict[str, Any]:
    """Evaluate a run's ``final.pt`` on ``paper`` and pair it with each baseline."""
    from drmpc.env.crowd_env import PathCrowdEnv
    from drmpc.eval.policies import make_policy

    path = folder / EVAL_FILE
    if path.is_file():
        old = json.loads(path.read_text())
        if old.get("episodes") == episodes and set(old.get("paired", {})) >= set(baselines):
            return dict(old)
    env = PathCrowdEnv("paper")
    recs = run_episodes(env, make_policy(str(folder / "final.pt"), env), episodes, seed)
    out = summarise(recs)
    out["paired"] = {
        b: paired_difference(recs, _baseline_records(root, b, episodes, seed)) for b in baselines
    }
    out["baselines"] = {b: summarise(_baseline_records(root, b, episodes, seed)) for b in baselines}
    atomic_write_json(path, out)
    return out


def _diagnostics(folder: Path, settle: int) -> dict[str, float | None]:
    rows = read_metrics(folder / "metrics.jsonl")
    out: dict[str, float | None] = {}
    for key, _ in DIAGNOSTICS:
        vals = [r[key] for r in rows if r["step"] > settle and key in r]
        out[key] = float(np.mean(vals)) if vals else None
    return out


def screen_table(
    root: Path, variants: Sequence[str], seeds: Sequence[int], baselines: Sequence[str],
    settle: int = 1000,
) -> tuple[dict[str, Any], str]:  # fmt: skip
    """The screen's table (JSON-ready dict and Markdown) from its evaluated runs.

    Each variant's cells are the mean over its seeds with a 95% interval across seeds
    (Student's t); the paired columns average each seed's mean per-episode difference.
    """
    table: dict[str, Any] = {"variants": {}, "baselines": list(baselines), "seeds": list(seeds)}
    head = ["Variant", "Seeds", "SR", "SHRR", "SCRR", "Return"]
    head += [f"Return - {b}" for b in baselines] + ["Progress - mpc" if "mpc" in baselines else ""]
    head = [h for h in head if h] + [h for _, h in DIAGNOSTICS]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + [":---:"] * (len(head) - 1)) + "|",
    ]
    for v in variants:
        evals, diags = [], []
        for s in seeds:
            f = run_folder(root, v, s)
            if (f / EVAL_FILE).is_file():
                evals.append(json.loads((f / EVAL_FILE).read_text()))
                diags.append(_diagnostics(f, settle))
        if not evals:
            continue
        row: dict[str, Any] = {"seeds": len(evals)}
        for key in ("sr", "shrr", "scrr", "return"):
            row[key] = mean_ci95([e[key] for e in evals])
        for b in baselines:
            row[f"return_vs_{b}"] = mean_ci95([e["paired"][b]["return"]["diff"] for e in evals])
            row[f"progress_vs_{b}"] = mean_ci95(
                [e["paired"][b]["progress_rate"]["diff"] for e in evals]
            )
        for key, _ in DIAGNOSTICS:
            row[key] = mean_ci95([x for d in diags if (x := d[key]) is not None])
        table["variants"][v] = row

        def cell(
            pair: tuple[float | None, float | None], spec: str = ".2f", share: bool = False
        ) -> str:
            return format_cell(*pair, spec, RATE if share else None)

        cells = [v, str(len(evals)), cell(row["sr"], share=True), cell(row["shrr"], share=True),
                 cell(row["scrr"], share=True), cell(row["return"], ".1f")]  # fmt: skip
        cells += [cell(row[f"return_vs_{b}"], ".1f") for b in baselines]
        if "mpc" in baselines:
            cells.append(cell(row["progress_vs_mpc"], ".3f"))
        cells += [cell(row[k], share=k in SHARE_DIAGNOSTICS) for k, _ in DIAGNOSTICS]
        lines.append("| " + " | ".join(cells) + " |")
    md = "\n".join(lines) + "\n"
    return table, md


def write_screen(
    root: Path, variants: Sequence[str], seeds: Sequence[int], baselines: Sequence[str],
    meta: dict[str, Any],
) -> str:  # fmt: skip
    """Write ``screen.json`` and ``screen.md``; returns the Markdown."""
    table, md = screen_table(root, variants, seeds, baselines)
    note = (
        f"\n{meta['model']} runs of {meta['steps']:,} steps; each final policy and each "
        f"reference policy on the same {meta['episodes']} episodes of `paper` (evaluation "
        f"seed 0). Mean ± 95% interval across seeds (clipped to the range of a rate or share "
        "where it leaves it, as in 0.02 [0.00, 0.06]); `Return - X` is the mean per-episode "
        "difference from X on the same episodes, `Progress - mpc` the path-advancement reward "
        f"per step against MPC's; training diagnostics are window means after step 1,000.\n"
        f"\n{LEGEND}\n"
    )
    atomic_write_json(root / "screen.json", {**meta, **table})
    atomic_write_text(root / "screen.md", md + note)
    return md + note


def _worker_init() -> None:
    from drmpc.policy.threads import configure_torch_threads

    configure_torch_threads(0)


def _train_job(args: tuple[str, Variant, str, int, int]) -> str:
    root, variant, model, seed, steps = args
    return str(train_run(Path(root), variant, model, seed, steps))


def run_screen(
    root: Path,
    variants: Sequence[Variant],
    model: str,
    seeds: Sequence[int],
    steps: int,
    episodes: int,
    baselines: Sequence[str],
    workers: int = 1,
) -> str:
    """Train what is missing, evaluate what is not evaluated, write the table; returns it.

    ``workers`` training processes run at once (one torch thread each); ``0`` trains in this
    process. Runs that exist are resumed or skipped, so the same call continues a screen.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    root.mkdir(parents=True, exist_ok=True)
    jobs = [(str(root), v, model, s, steps) for v in variants for s in seeds]
    if workers > 0:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init) as ex:
            list(ex.map(_train_job, jobs))
    else:
        for job in jobs:
            _train_job(job)
    for v in variants:
        for s in seeds:
            evaluate_run(root, run_folder(root, v.name, s), baselines, episodes)
    meta = {
        "model": model,
        "steps": steps,
        "episodes": episodes,
        "overrides": {v.name: v.overrides for v in variants},
    }
    return write_screen(root, [v.name for v in variants], seeds, baselines, meta)
