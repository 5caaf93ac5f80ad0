"""``drmpc experiment stress``: policies on the stress scenarios, one resumable table."""

import csv
import json

import pytest

from drmpc.cli import main
from drmpc.experiments.grid import MIXTURE_WEIGHTS, spec_config, table_grid
from drmpc.experiments.stress import (
    DEFAULT_CHECKPOINTS,
    TABLE_SCENARIOS,
    default_policies,
    parse_policies,
    run_stress,
    stress_status,
)
from drmpc.experiments.stress_table import cell, collect, wilson, write_stress_tables
from drmpc.rl.provenance import machine_info
from drmpc.scenario.spec import STRESS_SCENARIOS


def test_policies_rows_and_keys(tmp_path):
    # A checkpoint's row and key come from its path in a grid (table1/runs/<run>/final.pt);
    # its contents are not read, so an empty file in that layout stands in for one.
    ckpt = tmp_path / "table1" / "runs" / "dr-mpc-ood-seed0" / "final.pt"
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"")
    ps = parse_policies(["mpc", "heuristic-nearest", str(ckpt), f"{ckpt}:heuristic.rule=nearest"])
    assert [p.row for p in ps] == [
        "mpc",
        "heuristic-nearest",
        "dr-mpc-ood (table1)",
        "dr-mpc-ood (table1, heuristic.rule=nearest)",
    ]
    assert ps[1].overrides == (("heuristic.rule", "nearest"),) and ps[1].policy == "heuristic"
    assert ps[2].seed == 0 and ps[2].is_checkpoint and not ps[0].is_checkpoint
    assert len({p.key for p in ps}) == 4
    assert default_policies()[:4] == ["mpc", "heuristic", "heuristic-nearest", "orca"]
    assert set(default_policies()[4:]) <= set(DEFAULT_CHECKPOINTS)
    assert TABLE_SCENARIOS[1:] == STRESS_SCENARIOS and TABLE_SCENARIOS[0] == "paper"
    bad_items = [
        ("nope", "neither a built-in"),
        ("mpc,mpc", "twice"),
        ("mpc:heuristic.rule=closest", "heuristic.rule must be one of"),
    ]
    for bad, needle in bad_items:
        with pytest.raises(ValueError, match=needle):
            parse_policies(bad.split(","))


def test_wilson_interval_by_hand():
    low, high = wilson(45, 50)
    assert (round(low, 3), round(high, 3)) == (0.786, 0.957)
    assert wilson(50, 50)[1] == 1.0 and wilson(0, 50)[0] == 0.0


def test_a_tiny_benchmark_is_written_and_resumed(tmp_path, capsys):
    ps = parse_policies(["mpc", "heuristic"])
    scen = ["stress-stand-one", "stress-eth-cross"]
    assert run_stress(tmp_path, ps, scen, episodes=2) == 4
    assert run_stress(tmp_path, ps, scen, episodes=2) == 0  # everything kept
    st = stress_status(tmp_path, ps, scen, episodes=3)
    assert not st.done and len(st.missing) == 4  # other episodes: redone
    md, text = write_stress_tables(tmp_path, ps, scen, episodes=2)
    assert md.name == "stress.md" and "SHRR stopped" in text and "stand-one" in text
    rows = collect(tmp_path, ps, scen, episodes=2)
    mpc = rows[0].cell("stress-stand-one", "sr")
    assert mpc.mean == 0.0 and mpc.text == "0.00 [0.00, 0.66]"
    heur = rows[1].cell("stress-stand-one", "sr")
    assert heur.mean == 1.0
    with open(tmp_path / "stress.csv") as f:
        lines = list(csv.DictReader(f))
    assert len(lines) == 4 and {ln["row"] for ln in lines} == {"mpc", "heuristic"}
    data = json.loads((tmp_path / "stress.json").read_text())
    assert data["episodes"] == 2 and len(data["rows"]) == 2
    # Each evaluation's time and machine (the results pages' compute).
    (kept,) = data["rows"][0]["summaries"]["stress-eth-cross"]
    assert kept["seconds"] > 0 and kept["machine"]["cpu"] == machine_info()["cpu"]
    cells = data["rows"][0]["cells"]["stress-eth-cross"]
    assert cells["shrr"]["mean"] == pytest.approx(
        cells["shrr_stopped"]["mean"] + cells["shrr_moving"]["mean"]
    )
    # The command line: --status reads, and a second call evaluates nothing.
    args = ["experiment", "stress", "--policies", "mpc,heuristic", "--scenarios",
            ",".join(scen), "--episodes", "2", "--out", str(tmp_path)]  # fmt: skip
    assert main([*args, "--status"]) == 0
    assert "4 of 4 evaluations complete" in capsys.readouterr().out
    assert main(args) == 0
    out = capsys.readouterr()
    assert "(0 evaluations" in out.err and "**Stress benchmark" in out.out


def test_seeds_of_one_row_give_a_t_interval():
    c = cell([{"sr": v, "episode_outcomes": []} for v in (0.5, 0.6, 0.7)], "sr")
    assert c.mean == pytest.approx(0.6) and c.text == "0.60 ± 0.25"
    assert (c.low, c.high) == pytest.approx((0.6 - 0.2484, 0.6 + 0.2484), abs=1e-3)
    # An interval leaving [0, 1] is shown clipped.
    c = cell([{"sr": v, "episode_outcomes": []} for v in (0.2, 0.4, 0.6)], "sr")
    assert c.text == "0.40 [0.00, 0.90]" and c.low == 0.0


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--policies", "nope"], "neither a built-in"),
        (["--scenarios", "stress-nowhere"], "unknown scenario 'stress-nowhere'"),
        (["--episodes", "0"], "--episodes must be in [1, 1,000,000], got 0"),
    ],
)
def test_bad_input_is_one_line(args, needle, tmp_path, capsys):
    assert main(["experiment", "stress", "--out", str(tmp_path), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_stress_options_belong_to_stress_only(capsys):
    assert main(["experiment", "table1", "--status", "--policies", "mpc"]) == 2
    assert "--policies is an option of 'drmpc experiment stress' only" in capsys.readouterr().err


def test_the_mixture_grid_trains_dr_mpc_ood_on_the_mixture(tmp_path, capsys):
    specs, baselines = table_grid("mixture", 3, 37_500)
    assert [s.run_id for s in specs] == [f"dr-mpc-ood-seed{k}" for k in range(3)]
    assert baselines == () and all(s.steps == 37_500 for s in specs)
    mix = spec_config(specs[0]).env.crowd.mixture
    assert mix.active and mix.weights == MIXTURE_WEIGHTS
    assert main(["experiment", "mixture", "--status", "--out", str(tmp_path / "m")]) == 0
    out = capsys.readouterr().out
    assert "0 of 3 complete" in out and "dr-mpc-ood-seed2" in out
