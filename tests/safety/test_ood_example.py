import re
import runpy
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "ood_id_fraction.py"
CHECKPOINT = ROOT / "results" / "table1" / "runs" / "dr-mpc-ood-seed0" / "final.pt"


def _main():
    return runpy.run_path(str(EXAMPLE))["main"]


def test_id_fraction_example_reports_both_comparisons(capsys):
    # Below a threshold of 1, d^2 <= d: the reference code's comparison can only count more
    # states as in-distribution than the like-for-like one.
    assert _main()([str(CHECKPOINT), "--holdout", "200"]) == 0
    out = capsys.readouterr().out
    fractions = [float(f) for f in re.findall(r"ID fraction ([0-9.]+)", out)]
    threshold = float(re.search(r"threshold ([0-9.]+)", out).group(1))
    assert len(fractions) == 2 and threshold < 1.0
    assert 0.0 <= fractions[0] <= fractions[1] <= 1.0
    assert "37400 indexed states, newest 200 queried" in out


def test_id_fraction_example_rejects_a_checkpoint_without_an_index(capsys):
    plain = ROOT / "results" / "table1" / "runs" / "dr-mpc-seed0" / "final.pt"
    with pytest.raises(SystemExit) as exc:
        _main()([str(plain)])
    assert exc.value.code == 2
    assert "has no fitted OOD index" in capsys.readouterr().err
