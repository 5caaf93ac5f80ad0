"""What a grid is: run specs and results, the paper tables' grids, file names."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from drmpc.rl.config import ExperimentConfig


TABLE1_MODELS = ("drl", "residual-drl", "dr-mpc", "dr-mpc-ood")
"""Table I's learned models, in the paper's row order."""


TABLE_SETTINGS: dict[str, dict[str, Any]] = {
    "table1": {"env.heuristic.rule": "nearest"},
    "table2": {"env.heuristic.rule": "nearest"},
}
"""Settings a table's runs and baselines use unless the command line sets them: the paper's
tables run the paper's heuristic rule (Section V), not the package's default."""

TABLE1_BASELINES = ("mpc", "orca", "heuristic")
"""Non-learned policies evaluated beside Table I on the same episodes: MPC (the tracker
DR-MPC starts from, so a learned row below it has learned nothing useful), ORCA (in the
paper's table) and the heuristic policy (the safety pipeline's fallback alone, a floor for
DR-MPC w/ OOD)."""


ABLATIONS: dict[str, tuple[str, ...]] = {
    "no-r_pa": ("path_advancement",),
    "no-r_dev": ("deviation_xy", "deviation_theta"),
    "no-r_goal": ("goal",),
    "no-r_cor-col": ("corridor_collision",),
    "no-r_act": ("actuation",),
    "no-r_hum-col": ("human_collision",),
    "no-r_dist": ("disturbance_speed", "disturbance_heading"),
}
"""Table II's rows: run name -> the ``env.reward`` scales set to 0 (paper Section VI-D)."""


IGNORED_FIELDS = ("train.threads", "train.device", "train.tensorboard")
"""Config fields that do not change a run's results, so an existing run folder that differs
only in them still belongs to the grid."""


EVAL_FILE = "eval.json"


TIMING_FILE = "timing.json"


ERROR_FILE = "error.txt"


GRID_FILE = "grid.json"


REUSED_FILE = "reused.json"


CHECKPOINT_FILE = "checkpoint.pt"


PACE_MIN_FRACTION = 0.1
"""Share of its budget a run must have timed before ``grid_status`` trusts its own pace.

A run's first data steps are collected before any update (the warm-up, and until the buffer
holds a batch), so a run a few hundred steps in looks several times faster than it will be:
a fresh Table II run timed its first 250 steps at 0.07 s each, against about 0.3 s
per step once updating.
"""


Override = tuple[str, Any]


@dataclass(frozen=True)
class RunSpec:
    """One training run of a grid.

    Attributes:
        name: the row it belongs to (``dr-mpc``, ``no-r_pa``, ...); seeds of the same name
            are averaged in the tables.
        model: model kind (:data:`drmpc.rl.trainer.MODELS`).
        seed: training seed.
        steps: data steps.
        overrides: ``(dotted config key, value)`` pairs applied on top of the defaults,
            e.g. ``(("env.reward.goal", 0.0),)``.
    """

    name: str
    model: str
    seed: int
    steps: int
    overrides: tuple[Override, ...] = ()

    @property
    def run_id(self) -> str:
        """The run folder's name, ``<name>-seed<seed>``."""
        return f"{self.name}-seed{self.seed}"


@dataclass(frozen=True)
class RunResult:
    """What happened to one run (or baseline) of a grid.

    Attributes:
        run_id: ``<name>-seed<k>`` for runs, the policy name for baselines.
        name: the table row.
        path: the run (or baseline) folder.
        status: ``trained`` (from scratch), ``resumed`` (from its checkpoint), ``evaluated``
            (training was complete, only the evaluation ran), ``skipped`` (complete),
            ``reused`` (copied from another grid's identical run), ``busy`` (left alone:
            another process is working on it) or ``failed``.
        train_seconds: wall time of this call's training, ``None`` when none ran.
        eval_seconds: wall time of this call's evaluation, ``None`` when none ran.
        error: the one-line error of a failed run.
    """

    run_id: str
    name: str
    path: Path
    status: str
    train_seconds: float | None = None
    eval_seconds: float | None = None
    error: str | None = None


@dataclass(frozen=True)
class GridResult:
    """The outcome of :func:`run_grid`.

    Attributes:
        root: the grid's folder.
        runs: one result per :class:`RunSpec`, in grid order.
        baselines: one result per baseline policy.
    """

    root: Path
    runs: tuple[RunResult, ...]
    baselines: tuple[RunResult, ...]

    @property
    def failed(self) -> tuple[RunResult, ...]:
        """Runs and baselines that raised."""
        return tuple(r for r in (*self.runs, *self.baselines) if r.status == "failed")


TABLE2_ROWS = ("base", *ABLATIONS)
"""Table II's rows in the paper's order: all rewards, then each ablation."""


MIXTURE_ROWS = ("dr-mpc-ood",)
"""The mixture grid's one row: DR-MPC w/ OOD, named as in Table I (``dr-mpc-ood-seed<k>``)."""


MIXTURE_WEIGHTS: dict[str, float] = {
    "orca": 0.4,
    "social_force": 0.2,
    "standing": 0.2,
    "replay": 0.2,
}
"""``env.crowd.mixture`` weights of the mixture grid: ORCA keeps the largest share so that
the paper's task stays the most common one (the row is judged on ``paper`` too), the social
force crowd, people standing on the path and replayed ETH pedestrians share the rest
equally. A choice, not a measurement: no mixture run has been trained yet."""


def mixture_grid(seeds: int | Iterable[int], steps: int) -> list[RunSpec]:
    """DR-MPC w/ OOD trained on :data:`MIXTURE_WEIGHTS`' crowd mixture, for every seed.

    Args:
        seeds: a number of seeds (``0 .. n-1``) or the seeds themselves.
        steps: data steps per run (paper: 37,500).

    Raises:
        ValueError: no seeds.
    """
    ov = tuple((f"env.crowd.mixture.{k}", v) for k, v in MIXTURE_WEIGHTS.items())
    return [RunSpec("dr-mpc-ood", "dr-mpc-ood", s, steps, ov) for s in _seeds(seeds)]


def table1_grid(
    seeds: int | Iterable[int], steps: int, models: Iterable[str] | None = None
) -> list[RunSpec]:
    """Table I: the learned models for every seed.

    Args:
        seeds: a number of seeds (``0 .. n-1``) or the seeds themselves.
        steps: data steps per run (paper: 37,500).
        models: a subset of :data:`TABLE1_MODELS` (default all), kept in the paper's order.

    Returns:
        Seed-major specs (every model of seed 0 first), so that an interrupted grid has
        complete rows early.

    Raises:
        ValueError: no seeds, or a model that is not one of Table I's.
    """
    chosen = _select("table1", TABLE1_MODELS, models)
    return [RunSpec(m, m, s, steps) for s in _seeds(seeds) for m in chosen]


def table2_grid(
    seeds: int | Iterable[int], steps: int, rows: Iterable[str] | None = None
) -> list[RunSpec]:
    """Table II: DR-MPC w/ OOD with all rewards (``base``) and with each term removed.

    Args:
        seeds: a number of seeds (``0 .. n-1``) or the seeds themselves.
        steps: data steps per run (paper: 37,500).
        rows: a subset of :data:`TABLE2_ROWS` (default all), kept in the paper's order.

    Raises:
        ValueError: no seeds, or a row that is not one of Table II's.
    """
    chosen = _select("table2", TABLE2_ROWS, rows)
    specs = []
    for s in _seeds(seeds):
        for name in chosen:
            ov = tuple((f"env.reward.{t}", 0.0) for t in ABLATIONS.get(name, ()))
            specs.append(RunSpec(name, "dr-mpc-ood", s, steps, ov))
    return specs


def table_grid(
    table: str, seeds: int | Iterable[int], steps: int, rows: Iterable[str] | None = None
) -> tuple[list[RunSpec], tuple[str, ...]]:
    """The runs and baselines of ``table1``, ``table2`` or ``mixture``, or of some rows.

    Args:
        table: ``table1``, ``table2`` or ``mixture`` (:func:`mixture_grid`).
        seeds: a number of seeds (``0 .. n-1``) or the seeds themselves.
        steps: data steps per run.
        rows: row names to run (default all): Table I's models and baselines
            (:data:`TABLE1_BASELINES`), or Table II's :data:`TABLE2_ROWS`.

    Returns:
        The run specs and the baseline policies to evaluate.

    Raises:
        ValueError: an unknown table, no seeds, or a row the table does not have.
    """
    if table == "table2":
        return table2_grid(seeds, steps, rows), ()
    if table == "mixture":
        _select("mixture", MIXTURE_ROWS, rows)
        return mixture_grid(seeds, steps), ()
    if table != "table1":
        raise ValueError(f"unknown table {table!r}; valid: table1, table2, mixture")
    if rows is None:
        return table1_grid(seeds, steps), TABLE1_BASELINES
    wanted = list(rows)
    _select("table1", (*TABLE1_BASELINES, *TABLE1_MODELS), wanted)
    models = [m for m in wanted if m in TABLE1_MODELS]
    baselines = tuple(b for b in TABLE1_BASELINES if b in wanted)
    if not models:
        _seeds(seeds)  # still a usage error, even though no run needs a seed
        return [], baselines
    return table1_grid(seeds, steps, models), baselines


def _select(table: str, valid: Sequence[str], names: Iterable[str] | None) -> tuple[str, ...]:
    if names is None:
        return tuple(valid)
    names = list(names)
    unknown = [n for n in names if n not in valid]
    if unknown or not names:
        what = f"unknown row {unknown[0]!r}" if unknown else "no rows chosen"
        raise ValueError(f"{what} for {table}; valid: {', '.join(valid)}")
    return tuple(v for v in valid if v in names)


def _seeds(seeds: int | Iterable[int]) -> list[int]:
    out = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    if not out:
        raise ValueError("a grid needs at least one seed")
    if min(out) < 0:
        raise ValueError(f"seeds must not be negative, got {min(out)}")
    return out


def spec_config(spec: RunSpec, base_overrides: Mapping[str, Any] | None = None) -> ExperimentConfig:
    """The experiment config of ``spec``: defaults, then ``base_overrides``, then its own."""
    from drmpc.core.config_io import apply_overrides
    from drmpc.rl.config import ExperimentConfig, TrainConfig

    cfg = ExperimentConfig(train=TrainConfig(model=spec.model, steps=spec.steps, seed=spec.seed))
    cfg = apply_overrides(cfg, dict(base_overrides or {}))
    return apply_overrides(cfg, dict(spec.overrides))


LOCK_FILE = ".lock"
"""In a run (or baseline) folder: locked (``flock``) by the process working on it."""
