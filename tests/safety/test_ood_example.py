"""``examples/ood_id_fraction.py`` on the session's tiny runs (``tests/conftest.py``)."""

import re
import runpy
from pathlib import Path

import pytest

from drmpc.rl.trainer import ExperimentConfig

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "ood_id_fraction.py"
HOLDOUT = 20


def _main():
    return runpy.run_path(str(EXAMPLE))["main"]


def indexed_states(cfg: ExperimentConfig) -> int:
    """How many states the OOD index of a finished run's ``final.pt`` holds.

    The trainer refits before the data step of every multiple of ``ood.refit_every``, on the
    states stored until then; a run that never refitted after step 0 has its index fitted on
    the whole buffer for the file.
    """
    t = cfg.train
    last_refit = (t.steps - 1) // cfg.ood.refit_every * cfg.ood.refit_every
    return min(last_refit if last_refit > 0 else t.steps, t.buffer_capacity)


def test_the_tiny_run_refits_its_index_during_training(tiny_ood_run):
    cfg = tiny_ood_run.cfg
    assert 0 < cfg.ood.refit_every < cfg.train.steps
    assert 0 < HOLDOUT <= indexed_states(cfg) - cfg.ood.k


def test_id_fraction_example_reports_both_comparisons(tiny_ood_run, capsys):
    # Below a threshold of 1, d^2 <= d: the reference code's comparison can only count more
    # states as in-distribution than the like-for-like one.
    assert _main()([str(tiny_ood_run.final), "--holdout", str(HOLDOUT)]) == 0
    out = capsys.readouterr().out
    fractions = [float(f) for f in re.findall(r"ID fraction ([0-9.]+)", out)]
    thresholds = {float(x) for x in re.findall(r"threshold ([0-9.]+)", out)}
    assert len(fractions) == 2 and len(thresholds) == 1 and thresholds.pop() < 1.0
    assert 0.0 <= fractions[0] <= fractions[1] <= 1.0
    n = indexed_states(tiny_ood_run.cfg)
    assert f"{n} indexed states, newest {HOLDOUT} queried" in out
    assert out.count(f"K = {tiny_ood_run.cfg.ood.k},") == 2


def test_id_fraction_example_keeps_k_neighbours_besides_the_holdout(tiny_ood_run, capsys):
    most = indexed_states(tiny_ood_run.cfg) - tiny_ood_run.cfg.ood.k
    with pytest.raises(SystemExit) as exc:
        _main()([str(tiny_ood_run.final), "--holdout", str(most + 1)])
    assert exc.value.code == 2
    assert f"--holdout must be in 1..{most}" in capsys.readouterr().err


def test_id_fraction_example_rejects_a_checkpoint_without_an_index(tiny_plain_run, capsys):
    with pytest.raises(SystemExit) as exc:
        _main()([str(tiny_plain_run.final)])
    assert exc.value.code == 2
    assert "has no fitted OOD index" in capsys.readouterr().err
