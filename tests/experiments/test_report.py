"""``drmpc report``: the results pages, from a small results folder made here."""

import json

import pytest

from drmpc.cli import main
from drmpc.core.config_io import to_dict
from drmpc.eval.curves import OUTCOME_KEYS
from drmpc.experiments.report import known_levels, write_report
from drmpc.experiments.screen import LEGEND as SCREEN_LEGEND
from drmpc.experiments.stress_table import LEGEND as STRESS_LEGEND
from drmpc.experiments.table_format import LEGEND, RETURN_LEGEND
from drmpc.rl.provenance import machine_label
from drmpc.rl.trainer import ExperimentConfig

EVALUATION = {"episodes": 2, "scenario": "paper", "seed": 0}
MACHINE = {"cpu": "CPU A", "logical_cpus": 4, "torch_cpu_capability": "AVX2", "torch_threads": 1}
WINDOW = 100


def _summary(sr):
    return {"episodes": 2, "sr": sr, "edr": 0.0, "shrr": 1 - sr, "scrr": 0.0, "atr": 0.0,
            "nnt": 1.2, "return": -10.0, "disturbance": 1.0, "deviation": 0.1}  # fmt: skip


def _write(path, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def _run(folder, sr, timing):
    """A complete run folder of model dr-mpc: config, log of four windows, eval, timing."""
    cfg = to_dict(ExperimentConfig())
    cfg["train"].update(model="dr-mpc", window=WINDOW, steps=4 * WINDOW)
    _write(folder / "config.json", cfg)
    zero = {f"outcomes/{o}": 0 for o in OUTCOME_KEYS}
    lines = [
        {**zero, "step": i * WINDOW, "rollout/reward_sum": -5.0 * i, "outcomes/success": 1}
        for i in range(1, 5)
    ]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    (folder / "final.pt").write_bytes(b"")
    _write(folder / "eval.json", {**_summary(sr), "evaluation": {**EVALUATION, "seconds": 1.0}})
    _write(folder / "timing.json", timing)


@pytest.fixture
def results(tmp_path):
    """A results folder: a two-seed table1 grid with a baseline, a stress table, a screen."""
    root = tmp_path / "results"
    grid = root / "table1"
    runs = [
        {"name": "dr-mpc", "run_id": f"dr-mpc-seed{s}", "seed": s, "steps": 4 * WINDOW,
         "path": f"runs/dr-mpc-seed{s}"}
        for s in (0, 1)
    ]  # fmt: skip
    baselines = [{"name": "mpc", "path": "baselines/mpc"}]
    _write(
        grid / "grid.json",
        {"name": "table1", "evaluation": EVALUATION, "runs": runs, "baselines": baselines},
    )
    evaluation = {**EVALUATION, "seconds": 30.0, "machine": MACHINE}
    _write(grid / "baselines/mpc/eval.json", {**_summary(0.9), "evaluation": evaluation})
    # Seed 0 recorded its machine for one start of two and for its evaluation; seed 1 nothing.
    start = {"from_step": 0, "to_step": 200, "seconds": 2400.0, "machine": MACHINE}
    timing0 = {"train_seconds": 3600.0, "eval_seconds": 60.0, "sessions": 2, "step": 400,
                    "starts": [start], "eval_machine": MACHINE}  # fmt: skip
    _run(grid / "runs/dr-mpc-seed0", 0.5, timing0)
    _run(grid / "runs/dr-mpc-seed1", 0.7, {"train_seconds": 5400.0, "eval_seconds": 90.0})
    stress = root / "stress"
    stress.mkdir()
    (stress / "stress.md").write_text(f"**Stress benchmark: success rate**\n\n{STRESS_LEGEND}\n")
    summaries = {"paper": [{"sr": 1.0, "seconds": 600.0, "machine": MACHINE}],
                 "stress-narrow": [{"sr": 0.5, "seconds": 300.0}]}  # fmt: skip
    _write(stress / "stress.json", {"rows": [{"name": "mpc", "summaries": summaries}]})
    screen = root / "screens" / "actor-q"
    _write(screen / "screen.json", {"variants": {}})
    (screen / "screen.md").write_text(f"| Variant |\n|---|\n| paper |\n\n{SCREEN_LEGEND}\n")
    return root


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_the_pages_have_the_tables_legends_and_curves(results, tmp_path):
    out = tmp_path / "docs" / "results"
    written = write_report(results, out)
    assert [p.name for p in written] == [
        "table1.md", "table1_curves.png", "stress.md", "screens.md",
    ]  # fmt: skip
    page = (out / "table1.md").read_text()
    assert page.startswith("<!-- Written by `drmpc report` from results/table1/")
    assert "# Table I: performance comparison" in page
    assert "| DR-MPC | 0.60 [0.00, 1.00] |" in page and "| MPC | 0.90 |" in page
    assert LEGEND in page and RETURN_LEGEND in page
    assert "![Table I: performance comparison: training curves](table1_curves.png)" in page
    assert (out / "table1_curves.png").read_bytes().startswith(b"\x89PNG")
    stress = (out / "stress.md").read_text()
    assert "**Stress benchmark: success rate**" in stress and STRESS_LEGEND in stress
    screens = (out / "screens.md").read_text()
    assert "## actor-q" in screens and SCREEN_LEGEND in screens


def test_compute_sums_the_timing_files_with_each_recorded_machine(results, tmp_path):
    out = tmp_path / "pages"
    write_report(results, out)
    compute = (out / "table1.md").read_text().split("## Compute")[1]
    # 3600 s + 5400 s of training, 60 s + 90 s of evaluation, 30 s for the baseline.
    assert "Training: 2.50 h summed over 2 complete runs" in compute
    assert "Evaluation: 2.5 min for the same runs and 30 s for the 1 baseline." in compute
    here = machine_label(MACHINE)
    assert here == "CPU A, 4 logical CPUs, AVX2, 1 torch thread"
    # seed 0: 2400 s on CPU A and 1200 s without a record; seed 1: all 5400 s unrecorded.
    assert f"| {here} | 40.0 min | 90 s |" in compute  # evaluations: seed 0 and mpc
    assert "| not recorded | 110.0 min | 90 s |" in compute
    assert f"| dr-mpc-seed0 | 60.0 min | 60 s | {here}; not recorded | {here} |" in compute
    assert "| dr-mpc-seed1 | 90.0 min | 90 s | not recorded | not recorded |" in compute
    stress = (out / "stress.md").read_text().split("## Compute")[1]
    assert "15.0 min summed over the table's 2 evaluations" in stress
    assert f"| {here} | 10.0 min |" in stress and "| not recorded | 5.0 min |" in stress


def test_a_copied_run_is_named_and_left_out_of_the_sums(results, tmp_path):
    run = results / "table1" / "runs" / "dr-mpc-seed1"
    _write(run / "reused.json", {"source": "results/other/runs/dr-mpc-seed1"})
    write_report(results, tmp_path / "pages")
    compute = (tmp_path / "pages" / "table1.md").read_text().split("## Compute")[1]
    assert "60.0 min summed over 1 complete run " in compute
    assert ", not counting 1 copied from other grids" in compute
    assert "| dr-mpc-seed1 | copied from `results/other/runs/dr-mpc-seed1` |" in compute


def test_a_second_report_gives_the_same_bytes(results, tmp_path):
    write_report(results, tmp_path / "a")
    first = _files(tmp_path / "a")
    write_report(results, tmp_path / "a")  # over its own output
    write_report(results, tmp_path / "b")  # into a fresh folder
    assert _files(tmp_path / "a") == first == _files(tmp_path / "b")


def test_the_figure_draws_levels_from_any_grids_cache(tmp_path):
    for name, levels in (("t1", {"mpc|a": 1.0, "x|b": 2.0}), ("t2", {"mpc|a": 9.0, "y": 3})):
        _write(tmp_path / name / "reference_levels.json", levels)
    (tmp_path / "t3").mkdir()  # no cache
    found = known_levels([tmp_path / "t1", tmp_path / "t2", tmp_path / "t3"])
    assert found == {"mpc|a": 1.0, "x|b": 2.0, "y": 3.0}


def test_the_command_prints_the_files_it_wrote(results, tmp_path, capsys):
    out = tmp_path / "pages"
    assert main(["report", str(results), "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == str(out / "table1.md") and len(printed) == 4


@pytest.mark.parametrize(
    ("damage", "named"),
    [
        ("table1/runs/dr-mpc-seed0/eval.json", "table1/runs/dr-mpc-seed0/eval.json: malformed"),
        ("table1/runs/dr-mpc-seed1/timing.json", "dr-mpc-seed1/timing.json: malformed JSON"),
        ("table1/grid.json", "table1/grid.json: malformed JSON"),
        ("stress/stress.json", "stress/stress.json: malformed JSON"),
        ("table1/runs/dr-mpc-seed0/metrics.jsonl", "dr-mpc-seed0/metrics.jsonl:1: malformed JSON"),
    ],
)
def test_a_malformed_file_is_one_line_naming_it(results, tmp_path, capsys, damage, named):
    (results / damage).write_text('{"sr": 0.5,\n')
    assert main(["report", str(results), "--out", str(tmp_path / "pages")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("drmpc: error: ") and named in err
    assert not (tmp_path / "pages").exists()  # every input is read before any page is written


def test_a_missing_folder_or_an_out_that_is_a_file_is_one_line(results, tmp_path, capsys):
    missing = tmp_path / "nowhere"
    assert main(["report", str(missing), "--out", str(tmp_path / "pages")]) == 2
    err = capsys.readouterr().err
    assert err == f"drmpc: error: {missing}: no such folder\n"
    (tmp_path / "file").write_text("")
    assert main(["report", str(results), "--out", str(tmp_path / "file")]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["report", str(empty), "--out", str(tmp_path / "pages")]) == 2
    assert "nothing to report" in capsys.readouterr().err
