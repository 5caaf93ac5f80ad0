"""Training curves from run folders (the paper's Figure of simulation results).

Each run's ``metrics.jsonl`` holds rolling 500-step windows every 250 steps. The figure shows,
per model (runs of the same model are averaged, with a band of one standard deviation across
seeds): the reward collected per window and summed since the start, the outcome rates of the
episodes that ended in the window, and, where logged, the in-distribution fraction, mean alpha
and beta.
:func:`training_return` sums the same windows into the return of the first N data steps: the
paper's claims that DR-MPC starts at MPC-level return and that the OOD pipeline raises the
early return (Section VI) are about it.
"""

from __future__ import annotations

import json
import warnings
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

RATE_KEYS = ("success", "safety_human", "safety_corridor", "actuation", "end_deviation")
OUTCOME_KEYS = (*RATE_KEYS, "timeout")

EARLY_SPANS = (5_000, 10_000)
"""Data steps of the early-return columns: 1/7.5 and 1/3.75 of the paper's 37,500."""


def _read_run(run_dir: str | Path) -> tuple[dict[str, Any], list[dict[str, float]]]:
    """A run's ``train`` config section and its metric records."""
    run = Path(run_dir)
    cfg_file = run / "config.json"
    if not cfg_file.is_file():
        raise FileNotFoundError(f"{run} is not a training run folder (no config.json)")
    from drmpc.core.files import read_metrics

    train: dict[str, Any] = json.loads(cfg_file.read_text())["train"]
    rows = read_metrics(run / "metrics.jsonl")
    if not rows:
        raise ValueError(f"{run}/metrics.jsonl has no records yet")
    return train, rows


def _window_ends(steps: np.ndarray, window: int) -> tuple[np.ndarray, int | None]:
    """Indices of the records ending consecutive windows from the start, and the first gap.

    Returns:
        The indices (in step order) of the records at steps ``window, 2 window, ...`` up to
        the first missing one, and that missing step (``None`` when there is no gap).
    """
    order = np.argsort(steps, kind="stable")
    at_ends = order[steps[order] % window == 0]
    expected = window * np.arange(1, at_ends.size + 1)
    bad = np.flatnonzero(steps[at_ends] != expected)
    if bad.size:
        return at_ends[: bad[0]], int(expected[bad[0]])
    return at_ends, None


SMOOTH_STEPS = 2_500
"""Default span of the figure's pooled reward and outcome rates: five 500-step windows, so
that a rate counts 30-50 episodes instead of 5-10 (one window's)."""


def load_run(run_dir: str | Path, smooth_steps: int = 0) -> tuple[str, dict[str, np.ndarray]]:
    """A run's model name and its metrics as arrays keyed by metric name (plus ``step``).

    Adds ``rate/<outcome>`` (share of the window's ended episodes) and
    ``rollout/reward_total`` (reward summed since the start, at the records ending each
    non-overlapping window; NaN at the others).

    Args:
        run_dir: a training run's folder.
        smooth_steps: when above the run's window, pool the last ``smooth_steps //
            window`` non-overlapping windows at each record: ``rollout/reward_sum`` becomes
            their mean reward per window and each rate their outcome counts over their
            ended episodes (fewer windows at the start of the log). Other metrics are kept.
    """
    train, rows = _read_run(run_dir)
    window = int(train.get("window", 500))
    keys = sorted({k for r in rows for k in r})
    data = {k: np.array([r.get(k, np.nan) for r in rows], dtype=np.float64) for k in keys}
    n = max(1, smooth_steps // window)
    # pool[i, j]: record j ends one of the n non-overlapping windows that end by record i
    lag = data["step"][:, None] - data["step"][None, :]
    pool = ((lag >= 0) & (lag < n * window) & (lag % window == 0)).astype(np.float64)
    none = np.zeros(len(rows))
    counts = {o: pool @ np.nan_to_num(data.get(f"outcomes/{o}", none)) for o in OUTCOME_KEYS}
    ended = sum(counts.values())
    for o in RATE_KEYS:
        with np.errstate(invalid="ignore", divide="ignore"):
            data[f"rate/{o}"] = np.where(ended > 0, counts[o] / ended, np.nan)
    if "rollout/reward_sum" in data:
        reward = data["rollout/reward_sum"]
        ends, _ = _window_ends(data["step"], window)
        total = np.full(data["step"].shape, np.nan)
        total[ends] = np.cumsum(reward[ends])
        data["rollout/reward_total"] = total
        if n > 1:
            have = pool * np.isfinite(reward)[None, :]
            with np.errstate(invalid="ignore", divide="ignore"):
                data["rollout/reward_sum"] = (have @ np.nan_to_num(reward)) / have.sum(axis=1)
    return str(train["model"]), data


def plot_training_curves(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    smooth_steps: int = SMOOTH_STEPS,
    reference_levels: Mapping[str, float] | None = None,
) -> Path:
    """Write the training-curve figure of ``run_dirs`` to ``out`` (PNG).

    Args:
        run_dirs: training run folders; runs of the same model are one line (their mean)
            with a band of one standard deviation.
        out: the PNG to write.
        smooth_steps: span the reward and rate panels pool (see :func:`load_run`); ``0``
            or one window: each window alone.
        reference_levels: mean reward per window of fixed policies in the same task (see
            :func:`drmpc.eval.reference.reference_levels`), drawn as dashed lines in the
            reward panel.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_model: dict[str, list[dict[str, np.ndarray]]] = defaultdict(list)
    for d in run_dirs:
        model, data = load_run(d, smooth_steps)
        by_model[model].append(data)
    pooled = f" (last {smooth_steps:,} steps)" if smooth_steps > 500 else ""
    panels = [
        ("rollout/reward_sum", "reward per 500 steps" + pooled.replace("(", "(mean, ")),
        ("rollout/reward_total", "reward summed since the start"),
        ("rate/success", "success rate" + pooled),
        ("rate/safety_human", "safety-human raise rate" + pooled),
        ("rate/safety_corridor", "safety-corridor raise rate" + pooled),
        ("ood/in_distribution_fraction", "in-distribution fraction"),
        ("policy/alpha_mean", "mean alpha"),
        ("policy/tanh_beta", "tanh(beta)"),
        ("rollout/departs_from_mpc", "share of steps departing from a_MPC"),
        ("critic/q", "critic Q(s, a) on visited states"),
        ("critic/return_soft", "realised soft return on those states"),
        ("critic/overestimation", "critic over-estimation (Q - realised)"),
    ]
    colours = {model: f"C{i}" for i, model in enumerate(sorted(by_model))}
    fig, axes = plt.subplots(3, 4, figsize=(16, 10.5), constrained_layout=True)
    for j, (name, level) in enumerate(sorted((reference_levels or {}).items())):
        axes.flat[0].axhline(level, color=f"C{len(colours) + j}", ls="--", lw=1.2, label=name)
    for ax, (key, title) in zip(axes.flat, panels, strict=False):
        _draw_panel(ax, key, by_model, colours)
        ax.set_title(title)
        ax.set_xlabel("data steps")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # No "Software" key (matplotlib's version): the same runs give the same bytes, so that
    # the committed figures (``drmpc report``) are checked by comparing files.
    fig.savefig(out, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return out


def _draw_panel(
    ax: Any, key: str, by_model: Mapping[str, list[dict[str, np.ndarray]]], colours: dict[str, str]
) -> None:
    """Draw ``key`` of every model's runs on ``ax``: their mean, and one std band for several."""
    for model, runs in sorted(by_model.items()):
        runs_k = [r for r in runs if key in r]
        if not runs_k:
            continue
        n = min(len(r["step"]) for r in runs_k)
        steps = runs_k[0]["step"][:n]
        ys = np.stack([r[key][:n] for r in runs_k])
        with np.errstate(all="ignore"), warnings.catch_warnings():
            # windows without an ended episode have no rate (NaN): a gap in the line
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(ys, axis=0)
        if key == "rollout/reward_total":
            # defined at window ends only: join those points
            keep = np.isfinite(mean)
            steps, mean, ys = steps[keep], mean[keep], ys[:, keep]
        ax.plot(steps, mean, color=colours[model], label=f"{model} ({len(runs_k)})")
        if len(runs_k) > 1:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                sd = np.nanstd(ys, axis=0)
            ax.fill_between(steps, mean - sd, mean + sd, color=colours[model], alpha=0.2)


def training_return(
    run_dir: str | Path, spans: Sequence[int] = EARLY_SPANS
) -> dict[str, float | int]:
    """The reward a run collected while training, over its first data steps and in all.

    Sums the run's non-overlapping windows: the records at multiples of ``train.window`` in
    ``metrics.jsonl`` (every other record with the default 250-step logging of 500-step
    windows).

    Args:
        run_dir: a training run's folder.
        spans: first-N-steps sums to report; a span is left out when it is not a multiple of
            the window or the run has not got that far.

    Returns:
        ``reward_all`` and ``steps`` (the steps the windows cover), ``episodes`` (ended during
        training) and ``failed`` (of them, every outcome but success, timeouts included);
        ``reward_first_<N>``, ``episodes_first_<N>`` and ``failed_first_<N>`` the same over
        the first N steps, for each span reached.

    Raises:
        FileNotFoundError: ``run_dir`` is not a run folder.
        ValueError: the log has no complete window, or one is missing (the step is named).
    """
    train, rows = _read_run(run_dir)
    window = int(train.get("window", 500))
    steps = np.array([r["step"] for r in rows], dtype=np.int64)
    ends, gap = _window_ends(steps, window)
    log = Path(run_dir) / "metrics.jsonl"
    if gap is not None:
        raise ValueError(f"{log} lacks the window ending at step {gap}")
    if not ends.size:
        raise ValueError(f"{log} has no complete {window}-step window yet")
    windows = [rows[i] for i in ends]
    rewards = np.cumsum([r["rollout/reward_sum"] for r in windows])
    episodes = np.cumsum([sum(r.get(f"outcomes/{o}", 0) for o in OUTCOME_KEYS) for r in windows])
    failed = episodes - np.cumsum([r.get("outcomes/success", 0) for r in windows])
    out: dict[str, float | int] = {}
    for span in spans:
        if span % window == 0 and span <= windows[-1]["step"]:
            i = span // window - 1
            out[f"reward_first_{span}"] = float(rewards[i])
            out[f"episodes_first_{span}"] = int(episodes[i])
            out[f"failed_first_{span}"] = int(failed[i])
    out["reward_all"] = float(rewards[-1])
    out["steps"] = int(windows[-1]["step"])
    out["episodes"] = int(episodes[-1])
    out["failed"] = int(failed[-1])
    return out


CVMM_KEYS = (
    "cvmm_triggers",
    "cvmm_trigger_drmpc_raise",
    "heuristic_raise",
    "heuristic_raise_drmpc_raise",
)
"""The trainer's per-window CVMM counts (``ood/<key>``; see ``drmpc.rl.trainer.CVMM_COUNTS``)."""


def cvmm_check(run_dir: str | Path, span: int = 10_000) -> dict[str, float] | None:
    """How often the CVMM check was right to step in, early and late in a run.

    The paper's two figures (Section VI-C) over the first and the last ``span`` data steps
    (non-overlapping windows): ``trigger_raise_<part>``, the share of CVMM triggers at which
    the policy's own action would have raised the human safety check at the next step ("21%
    ... early in training, dropping to 5%"), and ``heuristic_raise_raise_<part>``, the share
    of the heuristic's raises at which the policy's action would have raised it too ("90%
    ... decreases to 3%"); ``<part>`` is ``first`` or ``last`` (``first`` only when the
    counts start with the run). The counts behind them are returned as ``<key>_<part>``
    (:data:`CVMM_KEYS`); a share is NaN without any count.

    Args:
        run_dir: a training run's folder.
        span: data steps of each part; a multiple of the run's window.

    Returns:
        The shares and counts, or ``None`` when the log holds no CVMM counts (runs without
        OOD detection, or logged before the counts existed).

    Raises:
        FileNotFoundError: ``run_dir`` is not a run folder.
        ValueError: ``span`` is not a multiple of the window, or a window is missing.
    """
    train, rows = _read_run(run_dir)
    window = int(train.get("window", 500))
    if span < window or span % window:
        raise ValueError(f"span must be a multiple of the {window}-step window, got {span}")
    steps = np.array([r["step"] for r in rows], dtype=np.int64)
    ends, gap = _window_ends(steps, window)
    if gap is not None:
        raise ValueError(f"{Path(run_dir) / 'metrics.jsonl'} lacks the window ending at step {gap}")
    windows = [rows[i] for i in ends if all(f"ood/{k}" in rows[i] for k in CVMM_KEYS)]
    if not windows:
        return None
    n = span // window
    parts = {"last": windows[-n:]}
    if int(windows[0]["step"]) == window:  # else the run began before the counts existed
        parts["first"] = windows[:n]
    out: dict[str, float] = {}
    for part, chosen in parts.items():
        c = {k: float(sum(w[f"ood/{k}"] for w in chosen)) for k in CVMM_KEYS}
        out.update({f"{k}_{part}": v for k, v in c.items()})
        out[f"trigger_raise_{part}"] = _share(c["cvmm_trigger_drmpc_raise"], c["cvmm_triggers"])
        out[f"heuristic_raise_raise_{part}"] = _share(
            c["heuristic_raise_drmpc_raise"], c["heuristic_raise"]
        )
    return out


def _share(part: float, whole: float) -> float:
    return part / whole if whole else float("nan")
