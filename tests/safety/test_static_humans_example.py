"""``examples/static_humans_ood.py`` on the session's tiny runs (``tests/conftest.py``)."""

import runpy
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "static_humans_ood.py"


@pytest.fixture(scope="module")
def example():
    return runpy.run_path(str(EXAMPLE))


def test_standing_people_are_near_only_on_their_scenario(example, tiny_ood_run):
    checkpoint = str(tiny_ood_run.final)
    plain = example["_run"](checkpoint, "line-up", 2, 0, True)
    static = example["_run"](checkpoint, str(example["STATIC"]), 2, 0, True)
    assert plain["near"]["steps"] == 0 and plain["far"]["steps"] == plain["steps"] > 0
    assert static["near"]["steps"] > 0
    assert static["near"]["steps"] + static["far"]["steps"] == static["steps"]
    for r in (plain, static):
        assert r["summary"]["episodes"] == 2
        for part in ("all", "far"):
            assert 0.0 <= r[part]["id"] <= 1.0 and 0.0 <= r[part]["overridden"] <= 1.0
    # Without the pipeline the same episodes run on the actor alone.
    off = example["_run"](checkpoint, str(example["STATIC"]), 2, 0, False)
    assert set(off) == {"summary"} and off["summary"]["episodes"] == 2


def test_a_checkpoint_without_ood_detection_is_a_one_line_error(example, tiny_plain_run, capsys):
    with pytest.raises(SystemExit) as exc:
        example["main"]([str(tiny_plain_run.final), "--episodes", "1"])
    assert exc.value.code == 2
    assert "is not a dr-mpc-ood checkpoint (no OOD detector)" in capsys.readouterr().err
