import json
import re
import shutil
import sys

import pytest

from drmpc.cli import main, print_grid_status
from drmpc.core.config import RewardConfig
from drmpc.core.config_io import to_dict
from drmpc.core.files import read_metrics
from drmpc.experiments.grid import (
    ABLATIONS,
    PACE_MIN_FRACTION,
    RunSpec,
    find_reusable,
    grid_status,
    run_grid,
    spec_config,
    table1_grid,
    table2_grid,
    table_grid,
)
from drmpc.experiments.tables import collect_rows, format_markdown, write_tables
from drmpc.policy.store import load_checkpoint, save_checkpoint
from drmpc.rl.provenance import machine_info
from drmpc.rl.trainer import ExperimentConfig, Trainer
from support.grid import FAST, STEPS, with_fast


def test_table1_grid_has_four_models_per_seed_and_no_overrides():
    specs = table1_grid(2, 1000)
    assert len(specs) == 8
    assert {s.model for s in specs} == {"dr-mpc", "dr-mpc-ood", "drl", "residual-drl"}
    assert all(s.name == s.model and s.overrides == () and s.steps == 1000 for s in specs)
    assert sorted(s.seed for s in specs) == [0, 0, 0, 0, 1, 1, 1, 1]
    assert len({s.run_id for s in specs}) == 8
    assert specs[0].run_id == "drl-seed0"
    assert [s.seed for s in table1_grid([3, 7], 10)][::4] == [3, 7]


def test_table2_grid_zeroes_exactly_the_ablated_reward_scales():
    specs = table2_grid(1, 500)
    assert [s.name for s in specs] == [
        "base", "no-r_pa", "no-r_dev", "no-r_goal", "no-r_cor-col", "no-r_act",
        "no-r_hum-col", "no-r_dist",
    ]  # fmt: skip
    assert all(s.model == "dr-mpc-ood" and s.steps == 500 for s in specs)
    default = to_dict(RewardConfig())
    zeroed = {
        "base": set(),
        "no-r_pa": {"path_advancement"},
        "no-r_dev": {"deviation_xy", "deviation_theta"},
        "no-r_goal": {"goal"},
        "no-r_cor-col": {"corridor_collision"},
        "no-r_act": {"actuation"},
        "no-r_hum-col": {"human_collision"},
        "no-r_dist": {"disturbance_speed", "disturbance_heading"},
    }
    assert set(zeroed) - {"base"} == set(ABLATIONS)
    for spec in specs:
        cfg = spec_config(spec)
        assert isinstance(cfg, ExperimentConfig)
        assert cfg.train.model == "dr-mpc-ood" and cfg.train.steps == 500
        got = to_dict(cfg.env.reward)
        for key, value in default.items():
            want = 0.0 if key in zeroed[spec.name] else value
            assert got[key] == want, (spec.name, key)
    with pytest.raises(ValueError, match="at least one seed"):
        table2_grid(0, 10)


def test_cells_are_mean_and_confidence_interval_across_seeds(tmp_path):
    runs = []
    for seed, sr in ((0, 0.5), (1, 0.7)):
        run = tmp_path / "runs" / f"m-seed{seed}"
        run.mkdir(parents=True)
        (run / "final.pt").write_bytes(b"")
        ev = {"episodes": 10, "sr": sr, "edr": 0.0, "shrr": 1 - sr, "scrr": 0.0, "atr": 0.0,
              "nnt": 1.2, "disturbance": 1.0, "deviation": 0.1}  # fmt: skip
        (run / "eval.json").write_text(json.dumps(ev))
        runs.append({"run_id": run.name, "name": "m", "steps": 10, "path": f"runs/{run.name}"})
    runs.append({"run_id": "m-seed2", "name": "m", "steps": 10, "path": "runs/m-seed2"})
    (tmp_path / "grid.json").write_text(json.dumps({"name": "t", "runs": runs}))
    (row,) = collect_rows(tmp_path)
    assert (row.runs, row.expected) == (2, 3)
    md = format_markdown([row])
    # n = 2: t(0.975, 1) * sd / sqrt(2) = 12.706 * 0.1
    assert "| m | 0.60 [0.00, 1.00] | 0.00 ± 0.00 | 0.40 [0.00, 1.00] |" in md
    assert "1.20 ± 0.00 | - | 2/3 |" in md  # no return in an old eval.json: "-"


@pytest.fixture(scope="module")
def table1(tmp_path_factory):
    root = tmp_path_factory.mktemp("table1")
    # One spawned worker: the same path as `drmpc experiment --workers 1`.
    result = run_grid(
        table1_grid(1, STEPS),
        root,
        workers=1,
        name="table1",
        eval_episodes=2,
        baselines=("mpc", "orca", "heuristic"),
        base_overrides=FAST,
        verbose=False,
    )
    return root, result


def test_tiny_table1_grid_end_to_end(table1):
    root, result = table1
    assert result.failed == ()
    assert [r.status for r in result.runs] == ["trained"] * 4
    assert [r.status for r in result.baselines] == ["evaluated"] * 3
    for r in result.runs:
        ev = json.loads((r.path / "eval.json").read_text())
        assert ev["episodes"] == 2 and ev["evaluation"]["scenario"] == "paper"
        assert set(ev["per_scenario"]) == {"paper"}
        timing = json.loads((r.path / "timing.json").read_text())
        assert timing["train_seconds"] > 0 and timing["step"] == STEPS
        # The machine of each start and of the evaluation (the results pages' compute).
        assert timing["starts"][0]["machine"]["cpu"] == machine_info()["cpu"]
        assert timing["eval_machine"]["cpu"] == machine_info()["cpu"]
        assert (r.path / "final.pt").is_file()
    orca = json.loads((root / "baselines/orca/eval.json").read_text())
    assert orca["evaluation"]["machine"]["cpu"] == machine_info()["cpu"]
    grid = json.loads((root / "grid.json").read_text())
    assert grid["name"] == "table1" and len(grid["runs"]) == 4
    assert {r["status"] for r in grid["runs"]} == {"trained"}

    files = write_tables(root)
    assert files.markdown == root / "table1.md" and files.curves == root / "table1_curves.png"
    assert files.curves.stat().st_size > 0
    md = files.markdown.read_text()
    for label in ("ORCA", "DRL", "Residual DRL", "DR-MPC", "DR-MPC w/ OOD"):
        assert f"| {label} |" in md
    assert "| Model | SR ↑ | EDR ↓ | SHRR ↓ | SCRR ↓ | ATR ↓ | NNT ↓ | Return ↑ | Runs |" in md
    returns = md.split("**Training return**")[1]
    for label in ("DRL", "Residual DRL", "DR-MPC", "DR-MPC w/ OOD"):
        assert f"| {label} |" in returns
    assert "| ORCA |" not in returns  # baselines do not train
    # Only the OOD pipeline has a CVMM check to score.
    cvmm = md.split("**CVMM check**")[1]
    assert "| DR-MPC w/ OOD |" in cvmm and "| DR-MPC |" not in cvmm
    rows = {r["name"]: r for r in json.loads(files.json.read_text())["rows"]}
    assert rows["orca"]["training_return"] is None
    assert rows["dr-mpc"]["cvmm_check"] is None
    check = rows["dr-mpc-ood"]["cvmm_check"]["runs"]["dr-mpc-ood-seed0"]
    assert check["cvmm_triggers_first"] >= check["cvmm_trigger_drmpc_raise_first"] >= 0
    tr = rows["dr-mpc"]["training_return"]["runs"]["dr-mpc-seed0"]
    assert tr["steps"] == STEPS and tr["episodes"] >= tr["failed"] >= 0
    assert "±" not in md.split("\n\n")[1]  # one seed: values alone
    assert files.train_seconds > 0
    lines = files.csv.read_text().splitlines()
    assert lines[0].startswith("name,label,runs,expected,sr,sr_ci95,edr")
    assert [line.split(",")[0] for line in lines[1:]] == [
        "mpc", "orca", "heuristic", "drl", "residual-drl", "dr-mpc", "dr-mpc-ood",
    ]  # fmt: skip


def test_rerun_skips_completed_runs(table1):
    root, _ = table1
    from drmpc.experiments.tables import write_tables

    write_tables(root, "table1")
    kept = ("final.pt", "eval.json", "grid.json", "table1.md", "table1.csv", "table1.json")
    before = {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.name in kept}
    # 4 runs x (final.pt, eval.json) and 3 baselines x eval.json; grid.json and 3 tables.
    assert len(before) == 11 + 4
    again = run_grid(
        table1_grid(1, STEPS), root, workers=0, name="table1", eval_episodes=2,
        baselines=("orca", "heuristic"), base_overrides=FAST, verbose=False,
    )  # fmt: skip
    assert {r.status for r in (*again.runs, *again.baselines)} == {"skipped"}
    write_tables(root, "table1")
    # Nothing changed: not even the grid record or the tables are rewritten.
    assert {p: p.stat().st_mtime_ns for p in before} == before


def test_cli_rejects_ray_when_missing_and_a_folder_of_another_config(
    table1, tmp_path, monkeypatch, capsys
):
    root, _ = table1
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
        argv = ["experiment", "table1", "--out", str(tmp_path / "r"), "--ray", "x:6379"]
        assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--ray x:6379: Ray is an optional extra that is not installed" in err
    assert "drmpc[ray]" in err
    assert not (tmp_path / "r").exists()
    # The fixture's runs were trained with FAST; the CLI's defaults differ, so neither
    # skipping nor resuming them may mix them into this grid.
    assert main(["experiment", "table1", "--seeds", "1", "--steps", str(STEPS),
                 "--episodes", "2", "--out", str(root)]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "different config (train.batch_size: 8 there, 200 here)" in err


def test_cli_prints_the_markdown_table_of_a_complete_grid(table1, monkeypatch, capsys):
    import drmpc.experiments.grid as grid

    root, _ = table1
    real = grid.run_grid
    # The fixture's runs are complete under FAST; with it the CLI must only tabulate them.
    monkeypatch.setattr(grid, "run_grid", lambda *a, **k: real(*a, **with_fast(k)))
    argv = ["experiment", "table1", "--seeds", "1", "--steps", str(STEPS), "--episodes", "2",
            "--out", str(root)]  # fmt: skip
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert out == (root / "table1.md").read_text()
    assert out.startswith("**Table I") and "| DR-MPC w/ OOD |" in out
    assert "0 to do" in err and "wrote" in err


class KilledError(Exception):
    pass


def test_interrupted_run_resumes_and_a_failing_run_does_not_stop_the_grid(tmp_path):
    good = RunSpec("base", "dr-mpc", 0, STEPS)
    broken = RunSpec("broken", "dr-mpc", 0, STEPS, (("train.scenario", "no-such-scenario"),))
    run = tmp_path / "runs" / good.run_id

    def kill(step, metrics):
        if step == STEPS:  # after the checkpoint at 20, before final.pt
            raise KilledError

    with pytest.raises(KilledError):
        Trainer(spec_config(good, FAST), run, progress=False).run(on_step=kill)
    assert (run / "checkpoint.pt").is_file() and not (run / "final.pt").exists()
    snapshot_mtime = (run / "policy_step000020.pt").stat().st_mtime_ns
    # As if the interrupted session had run on another CPU.
    state = load_checkpoint(run / "checkpoint.pt", kind="training-state")
    save_checkpoint(run / "checkpoint.pt", {**state, "machine": {**state["machine"], "cpu": "X"}})

    seen = []
    result = run_grid(
        [broken, good], tmp_path, workers=0, eval_episodes=1, base_overrides=FAST,
        verbose=False, on_result=seen.append,
    )  # fmt: skip
    by_id = {r.run_id: r for r in result.runs}
    assert by_id["base-seed0"].status == "resumed"
    assert by_id["broken-seed0"].status == "failed"
    assert "no-such-scenario" in by_id["broken-seed0"].error
    assert [r.run_id for r in result.failed] == ["broken-seed0"]
    assert {r.run_id for r in seen} == {"base-seed0", "broken-seed0"}
    err = (tmp_path / "runs/broken-seed0/error.txt").read_text().splitlines()[0]
    assert err.startswith("ScenarioError: unknown scenario 'no-such-scenario'")
    # Resumed, not restarted: the snapshot of step 20 is the interrupted session's.
    assert (run / "policy_step000020.pt").stat().st_mtime_ns == snapshot_mtime
    assert [m["step"] for m in read_metrics(run / "metrics.jsonl")] == [10, 20, 30, 40]
    assert (run / "eval.json").is_file()
    (start,) = json.loads((run / "timing.json").read_text())["starts"]
    assert (start["from_step"], start["to_step"]) == (20, STEPS) and start["seconds"] > 0
    here = machine_info()
    assert start["machine"]["cpu"] == here["cpu"] and start["machine"]["torch"] == here["torch"]
    assert start["machine_changes"] == [f"cpu: X -> {here['cpu']}"]
    grid = json.loads((tmp_path / "grid.json").read_text())
    assert [r["status"] for r in grid["runs"]] == ["failed", "resumed"]

    files = write_tables(tmp_path, "ablation")
    assert "| broken |" not in files.text  # no complete run: named under the table instead
    assert "Not shown, no complete run yet: broken." in files.text
    assert "| Base |" in files.text and "fewer seeds" not in files.text
    assert [line.split(",")[0] for line in files.csv.read_text().splitlines()] == ["name", "base"]
    assert files.curves is not None and files.curves.is_file()  # names differ from models

    again = run_grid(
        [broken, good], tmp_path, workers=0, eval_episodes=1, base_overrides=FAST, verbose=False
    )
    assert [r.status for r in again.runs] == ["failed", "skipped"]


def test_a_start_without_its_checkpoint_restarts_and_its_time_is_kept_as_discarded(
    tmp_path, capsys
):
    spec = RunSpec("base", "dr-mpc", 0, STEPS)
    run = tmp_path / "runs" / spec.run_id

    def kill(step, metrics):
        if step == 30:  # after the checkpoint at 20
            raise KilledError

    with pytest.raises(KilledError):
        Trainer(spec_config(spec, FAST), run, progress=False).run(on_step=kill)
    # What a checkout that keeps only committed files leaves: the git-ignored state is gone.
    (run / "checkpoint.pt").unlink()
    (run / "timing.json").write_text(
        '{"train_seconds": 1800.0, "step": 30, "sessions": 1, "discarded_seconds": 600.0}'
    )
    (before,) = grid_status([spec], tmp_path, eval_episodes=1, base_overrides=FAST)
    assert (before.state, before.train_seconds, before.discarded_seconds) == (
        "started",
        1800.0,
        600.0,
    )
    result = run_grid([spec], tmp_path, workers=0, eval_episodes=1, base_overrides=FAST,
                      verbose=False)  # fmt: skip
    assert [r.status for r in result.runs] == ["trained"]
    timing = json.loads((run / "timing.json").read_text())
    assert timing["discarded_seconds"] == 2400.0
    print_grid_status("ablation", [spec], (), tmp_path, 1)
    header = capsys.readouterr().out.splitlines()[0]
    assert "of training so far (and 40.0 min on starts redone from scratch)" in header
    assert 0 < timing["train_seconds"] < 1800.0 and timing["sessions"] == 1
    # The restart's log starts over instead of continuing the lost one's.
    assert [m["step"] for m in read_metrics(run / "metrics.jsonl")] == [10, 20, 30, 40]

    files = write_tables(tmp_path, "ablation")
    assert "another 40.0 min went to starts redone from scratch" in files.text
    assert json.loads(files.json.read_text())["discarded_seconds"] == 2400.0
    assert files.train_seconds == timing["train_seconds"]


def test_table_grid_runs_only_the_chosen_rows_in_the_paper_order():
    specs, baselines = table_grid("table1", [0, 2], 10, ["dr-mpc-ood", "orca", "dr-mpc"])
    assert [s.run_id for s in specs] == [
        "dr-mpc-seed0", "dr-mpc-ood-seed0", "dr-mpc-seed2", "dr-mpc-ood-seed2",
    ]  # fmt: skip
    assert baselines == ("orca",)
    assert table_grid("table1", 1, 10) == (table1_grid(1, 10), ("mpc", "orca", "heuristic"))
    assert table_grid("table1", 1, 10, ["heuristic"]) == ([], ("heuristic",))
    specs, baselines = table_grid("table2", [1], 10, ["no-r_dist", "base"])
    assert [(s.run_id, s.overrides) for s in specs] == [
        ("base-seed1", ()),
        ("no-r_dist-seed1",
         (("env.reward.disturbance_speed", 0.0), ("env.reward.disturbance_heading", 0.0))),
    ]  # fmt: skip
    assert baselines == ()
    valid = "mpc, orca, heuristic, drl, residual-drl, dr-mpc, dr-mpc-ood"
    with pytest.raises(ValueError, match=f"unknown row 'base' for table1; valid: {valid}$"):
        table_grid("table1", 1, 10, ["dr-mpc", "base"])
    with pytest.raises(ValueError, match="valid: base, no-r_pa, no-r_dev, no-r_goal"):
        table2_grid(1, 10, ["dr-mpc"])
    with pytest.raises(ValueError, match="must not be negative"):
        table_grid("table1", [-1], 10, ["orca"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--models", "dr-mpc,dr-mpcc"], "unknown row 'dr-mpcc' for table1; valid: mpc, orca, "),
        (["--models", ","], "--models needs a comma-separated list"),
        (["--seed-list", "0,x"], "--seed-list takes integers like 0,2"),
        (["--ray-cpus", "0"], "--ray-cpus must be at least 1"),
        (
            ["--reuse", "no-such-grid"],
            "reuse folder no-such-grid holds no grid (grid.json missing)",
        ),
        (["--reuse", "no-such-grid", "--status"], "reuse folder no-such-grid holds no grid"),
        (
            ["--train.episode_ends", "sometimes"],
            "train.episode_ends must be one of terminal, continue, got 'sometimes'",
        ),
    ],
)
def test_cli_rejects_bad_partial_grids_in_one_line(tmp_path, capsys, argv, message):
    assert main(["experiment", "table1", "--out", str(tmp_path / "g"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err
    assert not (tmp_path / "g").exists()


def test_cli_rejects_an_out_that_is_a_file(tmp_path, capsys):
    target = tmp_path / "table1"
    target.write_text("not a grid")
    for extra in ([], ["--status"]):
        argv = ["experiment", "table1", "--models", "orca", "--out", str(target), *extra]
        assert main(argv) == 2
        assert capsys.readouterr().err.strip() == (
            f"drmpc: error: --out {target}: exists and is not a folder"
        )
    assert target.read_text() == "not a grid"


def test_parts_of_a_grid_add_up_and_the_table_says_how_many_seeds_each_row_has(
    table1, tmp_path, monkeypatch, capsys
):
    import drmpc.experiments.grid as grid

    src, _ = table1
    root = tmp_path / "table1"
    shutil.copytree(src, root)  # the fixture's complete seed 0, as if from an earlier session
    real = grid.run_grid
    monkeypatch.setattr(grid, "run_grid", lambda *a, **k: real(*a, **with_fast(k)))
    argv = ["experiment", "table1", "--models", "dr-mpc", "--seed-list", "1", "--steps",
            str(STEPS), "--episodes", "2", "--workers", "0", "--out", str(root)]  # fmt: skip
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert "1 run, 0 baselines" in err and "1 to do (fresh)" in err
    listed = json.loads((root / "grid.json").read_text())
    assert [r["run_id"] for r in listed["runs"]] == [
        "drl-seed0", "residual-drl-seed0", "dr-mpc-seed0", "dr-mpc-ood-seed0", "dr-mpc-seed1",
    ]  # fmt: skip
    assert [b["name"] for b in listed["baselines"]] == ["mpc", "orca", "heuristic"]
    assert listed["seeds"] == [0, 1]
    rows = {r.name: (r.runs, r.expected) for r in collect_rows(root)}
    assert rows == {"mpc": (1, 1), "orca": (1, 1), "heuristic": (1, 1), "drl": (1, 2),
                    "residual-drl": (1, 2), "dr-mpc": (2, 2), "dr-mpc-ood": (1, 2)}  # fmt: skip
    assert "| DR-MPC | " in out and " | 2 |" in out and "| DRL |" in out and " | 1/2 |" in out
    assert "fewer seeds than the grid's (done/planned): DRL (1/2), Residual DRL (1/2), " in out
    assert "over 5 complete runs" in out


def test_a_grid_json_of_another_evaluation_is_replaced_and_said_so(tmp_path, capsys):
    old = {"name": "table1", "runs": [{"run_id": "drl-seed0", "name": "drl", "seed": 0}],
           "baselines": [], "evaluation": {"scenario": "paper", "episodes": 5, "seed": 0},
           "base_overrides": {}}  # fmt: skip
    (tmp_path / "grid.json").write_text(json.dumps(old))
    run_grid([], tmp_path, workers=0, name="table1", eval_episodes=2)
    assert "listed a grid of another name, evaluation or base overrides" in capsys.readouterr().err
    assert json.loads((tmp_path / "grid.json").read_text())["runs"] == []


def test_status_of_a_complete_grid_reads_each_runs_evaluation(table1):
    root, _ = table1
    rows = grid_status(
        table1_grid(1, STEPS), root, eval_episodes=2, baselines=("orca",), base_overrides=FAST
    )
    assert [r.run_id for r in rows] == [
        "orca", "drl-seed0", "residual-drl-seed0", "dr-mpc-seed0", "dr-mpc-ood-seed0",
    ]  # fmt: skip
    assert {r.state for r in rows} == {"complete"}
    for r in rows[1:]:
        ev = json.loads((root / "runs" / r.run_id / "eval.json").read_text())
        assert r.sr == ev["sr"] and r.step == STEPS and r.remaining_seconds == 0.0
        assert r.train_seconds > 0
    # Another evaluation (more episodes) is not this grid's: every run must be evaluated again.
    other = grid_status(table1_grid(1, STEPS), root, eval_episodes=3, base_overrides=FAST)
    assert {r.state for r in other} == {"to evaluate"}


def test_status_estimates_a_run_in_warm_up_at_the_settled_runs_pace(tmp_path):
    # Steps before the first update are cheap: a run that has timed only those must not
    # promise its whole budget at their pace while other runs know better.
    steps = 1000
    early = RunSpec("base", "dr-mpc", 0, steps)
    settled = RunSpec("base", "dr-mpc", 1, steps)
    runs = tmp_path / "runs"
    for spec, timing in (
        (early, '{"train_seconds": 0.5, "step": 50}'),
        (settled, '{"train_seconds": 60.0, "step": 300}'),
    ):
        (runs / spec.run_id).mkdir(parents=True)
        (runs / spec.run_id / "timing.json").write_text(timing)
    rows = {r.run_id: r for r in grid_status([early, settled], tmp_path, base_overrides=FAST)}
    assert 50 < PACE_MIN_FRACTION * steps <= 300
    assert rows["base-seed0"].remaining_seconds == pytest.approx(steps * 0.2)
    assert rows["base-seed1"].remaining_seconds == pytest.approx(steps * 0.2)
    # Alone, the early run's own pace is all there is.
    alone = {r.run_id: r for r in grid_status([early], tmp_path, base_overrides=FAST)}
    assert alone["base-seed0"].remaining_seconds == pytest.approx(steps * 0.01)


def test_status_reports_each_state_and_estimates_the_time_left(tmp_path, capsys):
    good = RunSpec("base", "dr-mpc", 0, STEPS)
    started = RunSpec("base", "dr-mpc", 1, STEPS)
    fresh = RunSpec("base", "dr-mpc", 2, STEPS)
    clash = RunSpec("base", "dr-mpc", 3, STEPS)
    broken = RunSpec("broken", "dr-mpc", 0, STEPS)
    runs = tmp_path / "runs"

    def kill(step, metrics):
        if step == 30:  # after the checkpoint at 20
            raise KilledError

    with pytest.raises(KilledError):
        Trainer(spec_config(good, FAST), runs / good.run_id, progress=False).run(on_step=kill)
    (runs / good.run_id / "timing.json").write_text('{"train_seconds": 6.0, "step": 30}')
    (runs / started.run_id).mkdir()
    (runs / started.run_id / "timing.json").write_text('{"train_seconds": 1.0, "step": 10}')
    # A folder holding seed 0's run under seed 3's name: resuming it would mix it in.
    shutil.copytree(runs / good.run_id, runs / clash.run_id)
    (runs / broken.run_id).mkdir()
    (runs / broken.run_id / "error.txt").write_text("ScenarioError: no such path\ntraceback\n")
    before = sorted((p, p.stat().st_mtime_ns) for p in tmp_path.rglob("*"))

    rows = grid_status(
        [good, started, fresh, clash, broken], tmp_path, baselines=("orca",), base_overrides=FAST
    )
    by_id = {r.run_id: r for r in rows}
    assert by_id["orca"].state == "not started"
    g = by_id["base-seed0"]
    assert (g.state, g.step, g.logged_step) == ("resumable", 20, 30)
    assert g.remaining_seconds == pytest.approx((STEPS - 20) * 6.0 / 30)
    s = by_id["base-seed1"]
    assert (s.state, s.step, s.logged_step) == ("started", 0, 10)
    assert s.remaining_seconds == pytest.approx(STEPS * 0.1)
    # No pace of its own: the median of the others' (0.1 and 0.2 s/step; the upper one).
    f = by_id["base-seed2"]
    assert (f.state, f.train_seconds) == ("not started", 0.0)
    assert f.remaining_seconds == pytest.approx(STEPS * 0.2)
    c = by_id["base-seed3"]
    assert c.state == "conflict" and "train.seed: 0 there, 3 here" in c.detail
    b = by_id["broken-seed0"]
    assert (b.state, b.detail) == ("failed", "ScenarioError: no such path")
    assert sorted((p, p.stat().st_mtime_ns) for p in tmp_path.rglob("*")) == before

    # The CLI with its default config: the killed FAST run is a conflict there, the rest
    # reads the same; nothing is trained or written.
    argv = ["experiment", "table2", "--models", "base", "--seed-list", "1,2", "--steps",
            str(STEPS), "--out", str(tmp_path), "--status"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"table2 in {tmp_path}: 0 of 2 complete; 1 s of training so far")
    # Only seed 1 has a pace in this grid (0.1 s/step), so seed 2 is estimated at it.
    assert "about 8 s of training left" in out
    assert re.search(r"base-seed1 +started +0/40 +10 +1 s +4 s", out)
    assert re.search(r"base-seed2 +not started +0/40 +4 s", out)
    assert sorted((p, p.stat().st_mtime_ns) for p in tmp_path.rglob("*")) == before


def test_table2_base_row_is_copied_from_table1_and_its_time_is_not_counted_twice(
    table1, tmp_path, capsys
):
    t1, _ = table1
    source = t1 / "runs" / "dr-mpc-ood-seed0"
    out = tmp_path / "table2"
    specs = table2_grid(1, STEPS, ["base", "no-r_goal"])
    kw = {"eval_episodes": 2, "base_overrides": FAST}
    # Status first: base is Table I's DR-MPC w/ OOD run; the ablation has no twin anywhere.
    status = {r.run_id: r for r in grid_status(specs, out, reuse=[t1], **kw)}
    assert status["base-seed0"].state == "to reuse"
    assert status["base-seed0"].detail == f"from {source}"
    assert status["no-r_goal-seed0"].state == "not started"
    assert not out.exists()

    result = run_grid(specs, out, workers=0, name="table2", reuse=[t1], verbose=False, **kw)
    assert [r.status for r in result.runs] == ["reused", "trained"]
    copy = out / "runs" / "base-seed0"
    for f in ("final.pt", "eval.json", "config.json", "metrics.jsonl", "timing.json"):
        assert (copy / f).read_bytes() == (source / f).read_bytes(), f
    assert not (copy / "checkpoint.pt").exists()
    note = json.loads((copy / "reused.json").read_text())
    assert note == {"source": str(source), "grid": "table1", "run_id": "dr-mpc-ood-seed0"}
    # A copy is never searched as an original, and a complete copy is simply skipped.
    meta = {"scenario": "paper", "episodes": 2, "seed": 0}
    assert find_reusable(specs[0], [out], FAST, meta) is None
    again = run_grid(specs, out, workers=0, name="table2", reuse=[t1], verbose=False, **kw)
    assert [r.status for r in again.runs] == ["skipped", "skipped"]

    files = write_tables(out)
    trained = json.loads((out / "runs/no-r_goal-seed0/timing.json").read_text())["train_seconds"]
    assert files.train_seconds == pytest.approx(trained)
    md = files.markdown.read_text()
    assert "summed over 1 complete runs, not counting 1 copied from other grids" in md
    assert f"base-seed0 from {source}" in md
    assert json.loads(files.json.read_text())["reused"] == {"runs/base-seed0": str(source)}

    rows = {r.run_id: r for r in grid_status(specs, out, **kw)}
    assert rows["base-seed0"].state == "complete"
    assert rows["base-seed0"].detail == f"reused from {source}"


def test_cli_status_shows_what_reuse_would_copy_and_what_was_copied(
    table1, tmp_path, monkeypatch, capsys
):
    import drmpc.experiments.grid as grid

    t1, _ = table1
    real = grid.grid_status
    monkeypatch.setattr(grid, "grid_status", lambda *a, **k: real(*a, **with_fast(k)))
    out = tmp_path / "t2"
    argv = ["experiment", "table2", "--models", "base", "--seeds", "1", "--steps", str(STEPS),
            "--episodes", "2", "--out", str(out), "--status", "--reuse", str(t1)]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"table2 in {out}: 0 of 1 complete; 0 s of training so far")
    assert re.search(r"base-seed0 +to reuse +40/40\n", text)
    assert f"    from {t1 / 'runs' / 'dr-mpc-ood-seed0'}" in text
    specs = table2_grid(1, STEPS, ["base"])
    run_grid(specs, out, workers=0, name="table2", eval_episodes=2, base_overrides=FAST,
             reuse=[t1], verbose=False)  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert text.startswith(
        f"table2 in {out}: 1 of 1 complete (1 reused from other grids, their training not "
        "counted); 0 s of training so far"
    )
    assert "    reused from " in text
    # A --reuse folder that holds no grid is a one-line error.
    bad = argv[:-1] + [str(tmp_path / "nothing")]
    assert main(bad[: bad.index("--status")] + bad[bad.index("--status") + 1 :]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "holds no grid (grid.json missing)" in err


def test_reuse_needs_the_same_config_evaluation_and_reward_yardstick(table1, tmp_path):
    t1, _ = table1
    spec = RunSpec("base", "dr-mpc-ood", 0, STEPS)
    meta = {"scenario": "paper", "episodes": 2, "seed": 0}
    assert find_reusable(spec, [t1], FAST, meta) == t1 / "runs" / "dr-mpc-ood-seed0"
    # Thread count and device do not change results; the batch size does.
    assert find_reusable(spec, [t1], {**FAST, "train.threads": 2}, meta) is not None
    assert find_reusable(spec, [t1], {**FAST, "train.batch_size": 16}, meta) is None
    assert find_reusable(spec, [t1], FAST, {**meta, "episodes": 3}) is None
    # Another grid-wide reward changes the disturbance yardstick of the evaluation.
    other = {**FAST, "env.reward.goal": 0.0}
    goal0 = RunSpec("base", "dr-mpc-ood", 0, STEPS, (("env.reward.goal", 0.0),))
    assert find_reusable(goal0, [t1], other, meta) is None
    assert find_reusable(spec, [tmp_path], FAST, meta) is None  # no grid there
    with pytest.raises(ValueError, match="holds no grid"):
        run_grid([spec], tmp_path / "g", reuse=[tmp_path], verbose=False)
    with pytest.raises(ValueError, match="this grid's own folder"):
        run_grid([spec], t1, reuse=[t1], verbose=False)


def _files(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def test_runs_are_claimed_as_they_start_so_two_processes_share_a_grid(tmp_path):
    import contextlib

    from drmpc.experiments.grid.locks import _lock_run

    a, b, c = (RunSpec("base", "dr-mpc", seed, STEPS) for seed in (0, 1, 2))
    kw = {"workers": 0, "eval_episodes": 1, "base_overrides": FAST, "verbose": False}
    seen: list[tuple[str, str]] = []
    finished: dict[str, dict[str, bytes]] = {}
    with contextlib.ExitStack() as other:

        def on_result(r):
            seen.append((r.run_id, r.status))
            if r.run_id != a.run_id:
                return
            # While this process trained seed 0, a second one (standing in: a lock on another
            # open file, and a nested grid call) started seed 2 and finished seed 1.
            assert _lock_run(tmp_path / "runs" / c.run_id, other) is None
            (nested,) = run_grid([b], tmp_path, **kw).runs
            assert nested.status == "trained"
            finished[b.run_id] = _files(tmp_path / "runs" / b.run_id)

        result = run_grid([a, b, c], tmp_path, on_result=on_result, **kw)
    assert [r.status for r in result.runs] == ["trained", "skipped", "busy"]
    assert seen == [(a.run_id, "trained"), (b.run_id, "skipped"), (c.run_id, "busy")]
    # Seed 1 was trained and evaluated once, by the "other process", and left as it was.
    assert _files(tmp_path / "runs" / b.run_id) == finished[b.run_id]
    assert not (tmp_path / "runs" / c.run_id / "config.json").exists()


def test_grid_json_waits_for_another_process_writing_it(tmp_path):
    import threading

    from drmpc.experiments.grid import LOCK_FILE
    from drmpc.experiments.grid.locks import _waiting_lock
    from drmpc.experiments.grid.runner import _write_grid_json

    spec = RunSpec("base", "dr-mpc", 0, STEPS)
    meta = {"scenario": "paper", "episodes": 1, "seed": 0}
    write = threading.Thread(
        target=_write_grid_json, args=(tmp_path, "g", [spec], [], meta, FAST, "test", {})
    )
    with _waiting_lock(tmp_path / LOCK_FILE):  # another process, between its read and write
        write.start()
        write.join(timeout=0.5)
        assert write.is_alive() and not (tmp_path / "grid.json").exists()
    write.join(timeout=30)
    assert not write.is_alive()
    grid = json.loads((tmp_path / "grid.json").read_text())
    assert [r["status"] for r in grid["runs"]] == ["pending"]


def test_a_run_another_process_filled_with_another_config_fails_and_the_grid_goes_on(tmp_path):
    a, b = (RunSpec("base", "dr-mpc", seed, STEPS) for seed in (0, 1))
    other = to_dict(spec_config(b, {**FAST, "train.batch_size": 16}))

    def on_result(r):
        if r.run_id == a.run_id:  # meanwhile, another grid (of other overrides) started seed 1
            folder = tmp_path / "runs" / b.run_id
            folder.mkdir(parents=True)
            (folder / "config.json").write_text(json.dumps(other))
            (folder / "checkpoint.pt").write_bytes(b"")

    result = run_grid(
        [a, b], tmp_path, workers=0, eval_episodes=1, base_overrides=FAST, verbose=False,
        on_result=on_result,
    )  # fmt: skip
    ra, rb = result.runs
    assert (ra.status, rb.status) == ("trained", "failed")
    assert "different config (train.batch_size: 16 there, 8 here)" in str(rb.error)
    assert (tmp_path / "runs" / b.run_id / "checkpoint.pt").read_bytes() == b""


def test_a_run_another_process_is_working_on_is_left_alone_and_shown_running(tmp_path, capsys):
    import contextlib
    import os

    from drmpc.experiments.grid.locks import _lock_run

    spec = RunSpec("base", "dr-mpc", 0, STEPS)
    path = tmp_path / "runs" / spec.run_id
    with contextlib.ExitStack() as other:
        # flock locks belong to open files: this one stands for a second grid process.
        assert _lock_run(path, other) is None
        (path / "timing.json").write_text('{"train_seconds": 2.0, "step": 10}')
        (status,) = grid_status([spec], tmp_path, base_overrides=FAST)
        assert (status.state, status.step, status.logged_step) == ("running", 0, 10)
        # A checkpoint makes the run resumable, but not for this process while it is locked.
        (path / "checkpoint.pt").write_bytes(b"")
        (path / "config.json").write_text(json.dumps(to_dict(spec_config(spec, FAST))))
        result = run_grid([spec], tmp_path, workers=0, base_overrides=FAST, verbose=True)
        err = capsys.readouterr().err
        assert "0 complete, 0 to do, 1 running in another process" in err
        (r,) = result.runs
        assert (r.status, r.error) == ("busy", f"running in another process (pid {os.getpid()})")
        assert result.failed == ()
        assert sorted(p.name for p in path.iterdir()) == [
            ".lock", "checkpoint.pt", "config.json", "timing.json"
        ]  # fmt: skip
        grid = json.loads((tmp_path / "grid.json").read_text())
        assert grid["runs"][0]["status"] == "pending"
    # Released (the process ended): the run is free again.
    (status,) = grid_status([spec], tmp_path, base_overrides=FAST)
    assert status.state == "resumable"


def test_cli_config_options_reach_every_run_of_the_grid(tmp_path, capsys):
    out = tmp_path / "g"
    argv = ["experiment", "table1", "--out", str(out), "--models", "dr-mpc", "--seeds", "1"]
    argv += ["--steps", "30", "--episodes", "1", "--train.episode_ends", "continue"]
    argv += ["--train.batch_size", "8", "--train.warmup_steps", "10"]
    assert main(argv) == 0
    saved = json.loads((out / "runs/dr-mpc-seed0/config.json").read_text())
    assert saved["train"]["episode_ends"] == "continue"
    assert saved["train"]["batch_size"] == 8
    # The same grid asked for with the paper's setting is another grid: it is refused.
    assert main(argv[:-6] + ["--train.batch_size", "8", "--train.warmup_steps", "10"]) == 2
    assert "train.episode_ends: 'continue' there, 'terminal' here" in capsys.readouterr().err
