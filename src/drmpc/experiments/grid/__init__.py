"""Grids of training runs for the paper's tables (Section VI), resumable and fault tolerant.

A grid is a list of :class:`RunSpec` (a model, a seed, a step budget and config overrides).
:func:`run_grid` lays it out under one root folder::

    root/grid.json                     what the grid is (specs, evaluation, overrides, status)
    root/runs/<name>-seed<k>/          a drmpc train run folder, plus
        eval.json                      fixed seeded evaluation of final.pt
        timing.json                    wall time of training and evaluation (and of
                                       starts discarded for want of a checkpoint); per
                                       start, its steps, seconds and machine; the
                                       evaluation's machine
        error.txt                      the one-line error of a failed run (then a traceback)
        reused.json                    where a run copied from another grid came from
    root/baselines/<name>/eval.json    non-learned baselines, evaluated once per grid

Re-running the same grid is always safe: a run with ``final.pt`` and a matching
``eval.json`` is skipped, one with ``checkpoint.pt`` is resumed (bit-exactly, see
:mod:`drmpc.rl.trainer`), anything else starts fresh. A failed run is recorded and the rest
of the grid goes on; running the grid again retries it. A process locks a run folder
(``flock`` on ``.lock``) while it works on it and claims local runs one at a time, as it
starts them, so that several processes on one grid folder share its runs.

A run whose config another grid has already trained and evaluated on the same episodes can
be copied from it instead of trained (``reuse``): Table II's ``base`` row is Table I's
DR-MPC w/ OOD, as in the paper, where both tables show the same numbers for it.

Runs go to local worker processes, or, with ``ray_address``, to a Ray cluster as one remote
task per run. Ray workers never touch the grid folder: each task gets the run folder's files
it needs (``checkpoint.pt`` and the rest to resume, ``final.pt`` to evaluate), works in a
private temporary folder and returns its outputs (config.json, metrics.jsonl, policy
snapshots, final.pt, eval.json, timing.json, error.txt; ``checkpoint.pt`` only when training
did not finish), which this process writes atomically into the grid folder. So the grid
folder need not be on storage shared by the cluster, and nodes need only the ``drmpc``
package installed. The price: a run whose Ray task is interrupted (driver stopped, node
lost) loses the checkpoints of that session, and the next call restarts it from the last
checkpoint that reached the grid folder (from scratch for a run started on Ray).

Every run of a grid is evaluated on the same episodes (the same evaluation seeds, in an
environment with the grid's common reward scales), so that model differences are not hidden
by episode noise and Table II's ablated rewards do not change the disturbance yardstick.

Modules: :mod:`~drmpc.experiments.grid.spec` (run specs and the tables' grids),
:mod:`~drmpc.experiments.grid.jobs` (planning and running one run),
:mod:`~drmpc.experiments.grid.locks`, :mod:`~drmpc.experiments.grid.backends` (local processes
and Ray), :mod:`~drmpc.experiments.grid.status` and :mod:`~drmpc.experiments.grid.runner`
(:func:`run_grid`).
"""

from drmpc.experiments.grid.backends import available_cores
from drmpc.experiments.grid.jobs import find_reusable
from drmpc.experiments.grid.runner import run_grid
from drmpc.experiments.grid.spec import (
    ABLATIONS,
    CHECKPOINT_FILE,
    ERROR_FILE,
    EVAL_FILE,
    GRID_FILE,
    IGNORED_FIELDS,
    LOCK_FILE,
    MIXTURE_ROWS,
    MIXTURE_WEIGHTS,
    PACE_MIN_FRACTION,
    REUSED_FILE,
    TABLE1_BASELINES,
    TABLE1_MODELS,
    TABLE2_ROWS,
    TABLE_SETTINGS,
    TIMING_FILE,
    GridResult,
    RunResult,
    RunSpec,
    mixture_grid,
    spec_config,
    table1_grid,
    table2_grid,
    table_grid,
)
from drmpc.experiments.grid.status import RunStatus, grid_status

__all__ = [
    "ABLATIONS",
    "CHECKPOINT_FILE",
    "ERROR_FILE",
    "EVAL_FILE",
    "GRID_FILE",
    "GridResult",
    "IGNORED_FIELDS",
    "LOCK_FILE",
    "MIXTURE_ROWS",
    "MIXTURE_WEIGHTS",
    "PACE_MIN_FRACTION",
    "REUSED_FILE",
    "RunResult",
    "RunSpec",
    "RunStatus",
    "TABLE1_BASELINES",
    "TABLE_SETTINGS",
    "TABLE1_MODELS",
    "TABLE2_ROWS",
    "TIMING_FILE",
    "available_cores",
    "find_reusable",
    "grid_status",
    "mixture_grid",
    "run_grid",
    "spec_config",
    "table1_grid",
    "table2_grid",
    "table_grid",
]
