"""The tables' cells: intervals clipped to each metric's range, and the metric legends."""

import pytest

from drmpc.experiments.table_format import (
    CVMM_LEGEND,
    LEGEND,
    RETURN_LEGEND,
    format_cell,
    metric_bounds,
)
from drmpc.experiments.tables import TableRow, format_cvmm, format_markdown, format_returns


def test_an_interval_inside_the_range_is_mean_plus_minus_half_width():
    assert format_cell(0.84, 0.13, ".2f", (0.0, 1.0)) == "0.84 ± 0.13"
    assert format_cell(0.0, 0.0, ".2f", (0.0, 1.0)) == "0.00 ± 0.00"
    assert format_cell(0.3, 0.3, ".2f", (0.0, 1.0)) == "0.30 ± 0.30"  # touches 0: no clip


@pytest.mark.parametrize(
    ("mean", "ci", "spec", "want"),
    [
        (0.05, 0.14, ".0%", "5% [0%, 19%]"),  # a failed share of Table I
        (0.02, 0.04, ".2f", "0.02 [0.00, 0.06]"),
        (0.90, 0.13, ".2f", "0.90 [0.77, 1.00]"),
        (0.60, 1.27, ".2f", "0.60 [0.00, 1.00]"),
    ],
)
def test_a_rate_interval_is_clipped_to_zero_and_one(mean, ci, spec, want):
    assert format_cell(mean, ci, spec, (0.0, 1.0)) == want


def test_unbounded_metrics_and_missing_values_are_unchanged():
    assert format_cell(-1695.0, 1211.0, ",.0f", None) == "-1,695 ± 1,211"
    assert format_cell(-5.0, 20.0, ".1f") == "-5.0 ± 20.0"
    assert format_cell(0.5, None, ".2f", (0.0, 1.0)) == "0.50"
    assert format_cell(None, None) == "-"


def test_metric_ranges():
    for key in ("sr", "edr", "shrr", "scrr", "atr"):
        assert metric_bounds(key) == (0.0, 1.0)
    assert metric_bounds("nnt") == (0.0, None)
    assert metric_bounds("failed_share_first_10000") == (0.0, 1.0)
    assert metric_bounds("trigger_raise_last") == (0.0, 1.0)
    assert metric_bounds("heuristic_raise_raise_first") == (0.0, 1.0)
    assert metric_bounds("return") is None
    assert metric_bounds("reward_first_5000") is None


def _row(name="dr-mpc", label="DR-MPC"):
    summary = {"sr": 0.05, "edr": 0.9, "shrr": 0.05, "scrr": 0.0, "atr": 0.0, "nnt": 1.1,
               "return": -12.5,
               "ci95": {"sr": 0.14, "edr": 0.2, "shrr": 0.01, "scrr": 0.0, "atr": 0.0,
                        "nnt": 0.1, "return": 40.0}}  # fmt: skip
    return TableRow(name, label, 3, 3, summary, (), 0.0)


def test_main_table_clips_rate_cells_and_not_the_return():
    md = format_markdown([_row()])
    assert "| DR-MPC | 0.05 [0.00, 0.19] | 0.90 [0.70, 1.00] | 0.05 ± 0.01 |" in md
    assert "| 1.10 ± 0.10 | -12.5 ± 40.0 | 3 |" in md


def test_legends_define_every_column_abbreviation():
    for abbr in ("SR", "EDR", "SHRR", "SCRR", "ATR", "NNT", "Return", "Runs"):
        assert f"{abbr}:" in LEGEND
    assert "reward:" in RETURN_LEGEND and "failed:" in RETURN_LEGEND
    assert "of CVMM triggers:" in CVMM_LEGEND and "of heuristic raises:" in CVMM_LEGEND


def test_training_tables_carry_their_legend_and_clip_shares():
    row = _row()
    returns = {
        "dr-mpc": {
            "runs": {"a": {}, "b": {}, "c": {}},
            "mean": {"reward_first_5000": -1695.0, "failed_share_first_10000": 0.05},
            "ci95": {"reward_first_5000": 1211.0, "failed_share_first_10000": 0.14},
            "unreadable": {},
        }
    }
    md = format_returns([row], returns)
    assert "| -1,695 ± 1,211 |" in md and "| 5% [0%, 19%] |" in md
    assert RETURN_LEGEND in md
    checks = {
        "dr-mpc": {
            "runs": {"a": {}, "b": {}, "c": {}},
            "mean": {"trigger_raise_first": 0.125},
            "ci95": {"trigger_raise_first": 1.59},
        }
    }
    md = format_cvmm([row], checks)
    assert "| 12% [0%, 100%] |" in md and CVMM_LEGEND in md


def test_screen_table_clips_rates_and_has_a_legend(tmp_path):
    import json

    from drmpc.experiments.screen import LEGEND as SCREEN_LEGEND
    from drmpc.experiments.screen import write_screen

    for seed, (sr, scrr) in enumerate(((0.9, 0.0), (0.7, 0.2), (0.95, 0.0))):
        run = tmp_path / f"paper-seed{seed}"
        run.mkdir()
        pair = {"diff": 1.0}
        ev = {"sr": sr, "shrr": 1 - sr - scrr, "scrr": scrr, "return": -10.0,
              "paired": {"mpc": {"return": pair, "progress_rate": pair}}}  # fmt: skip
        (run / "screen_eval.json").write_text(json.dumps(ev))
        rec = {"step": 2000, "rollout/departs_from_mpc": 0.05 * seed, "policy/alpha_mean": 0.1,
               "critic/overestimation": 1.0}  # fmt: skip
        (run / "metrics.jsonl").write_text(json.dumps(rec) + "\n")
    meta = {"model": "dr-mpc", "steps": 3000, "episodes": 60}
    md = write_screen(tmp_path, ["paper"], [0, 1, 2], ["mpc"], meta)
    row = next(line for line in md.splitlines() if line.startswith("| paper |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[4] == "0.07 [0.00, 0.35]"  # SCRR 0.067 ± 0.287, clipped at 0
    assert cells[-3] == "0.05 [0.00, 0.17]"  # departs, a share
    assert cells[2] == "0.85 [0.52, 1.00]"  # SR 0.85 ± 0.33, clipped at 1
    assert cells[-2] == "0.10 ± 0.00"  # alpha: inside [0, 1], so mean ± half-width
    assert SCREEN_LEGEND in md and "SR, SHRR, SCRR:" in SCREEN_LEGEND
