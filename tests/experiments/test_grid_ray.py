"""The grid on Ray: one local Ray instance (one CPU) for the module, tiny runs as in test_grid."""

import json
import time

import pytest

from drmpc.cli import main
from drmpc.core.files import read_metrics
from drmpc.experiments.grid import RunSpec, run_grid, spec_config, table1_grid
from drmpc.rl.trainer import Trainer
from support.grid import FAST, STEPS, with_fast

# Skipped cleanly (not a collection error) where the ray extra is not installed; nothing
# above imports Ray.
ray = pytest.importorskip("ray", reason="the ray extra is not installed")

SPECS = table1_grid(1, STEPS, ["drl", "dr-mpc-ood"])
BROKEN = RunSpec("broken", "dr-mpc", 0, STEPS, (("train.scenario", "no-such-scenario"),))
GRID = {"name": "table1", "eval_episodes": 2, "base_overrides": FAST, "verbose": False}


class KilledError(Exception):
    pass


def _eval(path):
    ev = json.loads((path / "eval.json").read_text())
    del ev["evaluation"]["seconds"]  # wall time, the one field allowed to differ
    return ev


def _learning(path):
    """The metrics records without their wall-clock fields."""
    return [
        {k: v for k, v in m.items() if not k.startswith("time/")}
        for m in read_metrics(path / "metrics.jsonl")
    ]


@pytest.mark.parametrize(
    "address", ["no-such-host.invalid:6379", "ray://no-such-host.invalid:10001", "auto"]
)
def test_bad_address_is_a_one_line_error_naming_it(tmp_path, capsys, address):
    # First in the module: the fixture's instance must not be connected yet, and "auto"
    # must find no cluster (none runs on a test machine).
    assert not ray.is_initialized()
    out = tmp_path / "g"
    argv = ["experiment", "table1", "--models", "drl", "--seed-list", "0", "--out", str(out),
            "--ray", address]  # fmt: skip
    t0 = time.perf_counter()
    assert main(argv) == 2
    assert time.perf_counter() - t0 < 10  # not Ray's minutes of retries
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert err.startswith(f"drmpc: error: --ray {address}: cannot connect to Ray: ")
    assert not out.exists()
    assert not ray.is_initialized()


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The same runs in this process, to compare with."""
    root = tmp_path_factory.mktemp("local")
    result = run_grid(SPECS, root, workers=0, **GRID)
    assert result.failed == ()
    return root


@pytest.fixture(scope="module")
def on_ray(cluster, tmp_path_factory):
    root = tmp_path_factory.mktemp("ray")
    seen = []
    result = run_grid(
        [BROKEN, *SPECS], root, ray_address="auto", baselines=("orca",), on_result=seen.append,
        **GRID,
    )  # fmt: skip
    return root, result, seen


def test_ray_grid_records_every_run_and_a_failure_does_not_stop_it(on_ray):
    root, result, seen = on_ray
    assert [(r.run_id, r.status) for r in result.runs] == [
        ("broken-seed0", "failed"), ("drl-seed0", "trained"), ("dr-mpc-ood-seed0", "trained"),
    ]  # fmt: skip
    assert [r.status for r in result.baselines] == ["evaluated"]
    assert {r.run_id for r in seen} == {"broken-seed0", "drl-seed0", "dr-mpc-ood-seed0", "orca"}
    assert all(r.path.parent.parent == root for r in result.runs)
    assert "no-such-scenario" in result.runs[0].error
    err = (root / "runs/broken-seed0/error.txt").read_text().splitlines()[0]
    assert err.startswith("ScenarioError: unknown scenario 'no-such-scenario'")
    for r in result.runs[1:]:
        names = {p.name for p in r.path.iterdir()}
        assert {"config.json", "metrics.jsonl", "final.pt", "eval.json", "timing.json"} <= names
        assert "checkpoint.pt" not in names and "error.txt" not in names  # finished
        assert not any(n.endswith(".tmp") for n in names)
        assert json.loads((r.path / "timing.json").read_text())["step"] == STEPS
    assert (root / "baselines/orca/eval.json").is_file()
    grid = json.loads((root / "grid.json").read_text())
    assert [r["status"] for r in grid["runs"]] == ["failed", "trained", "trained"]
    assert grid["backend"] == "ray auto"


def test_ray_runs_reproduce_the_local_runs(on_ray, local):
    root, _, _ = on_ray
    for spec in SPECS:
        mine, theirs = root / "runs" / spec.run_id, local / "runs" / spec.run_id
        # Training is seeded and, on CPU with fixed threads, deterministic: the same
        # learning curve and the same evaluation outcomes in a Ray worker as here.
        assert _learning(mine) == _learning(theirs), spec.run_id
        assert _eval(mine) == _eval(theirs), spec.run_id


def test_ray_rerun_skips_completed_runs_and_retries_the_failure(on_ray):
    root, _, _ = on_ray
    before = {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.name == "final.pt"}
    before |= {p: p.stat().st_mtime_ns for p in root.rglob("eval.json")}
    assert len(before) == 5
    again = run_grid([BROKEN, *SPECS], root, ray_address="auto", baselines=("orca",), **GRID)
    assert [r.status for r in again.runs] == ["failed", "skipped", "skipped"]
    assert [r.status for r in again.baselines] == ["skipped"]
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert ray.is_initialized()  # the caller's connection is left open


def test_ray_resumes_an_interrupted_run_from_its_checkpoint(cluster, tmp_path):
    spec = RunSpec("base", "dr-mpc", 0, STEPS)
    run = tmp_path / "runs" / spec.run_id

    def kill(step, metrics):
        if step == STEPS:  # after the checkpoint at 20, before final.pt
            raise KilledError

    with pytest.raises(KilledError):
        Trainer(spec_config(spec, FAST), run, progress=False).run(on_step=kill)
    snapshot_mtime = (run / "policy_step000020.pt").stat().st_mtime_ns
    (run / "error.txt").write_text("a stale error of an earlier call\n")

    result = run_grid([spec], tmp_path, ray_address="auto", **GRID)
    assert [r.status for r in result.runs] == ["resumed"]
    # The worker got the checkpoint: the run went on from step 20 instead of restarting.
    assert [m["step"] for m in read_metrics(run / "metrics.jsonl")] == [10, 20, 30, 40]
    assert (run / "policy_step000020.pt").stat().st_mtime_ns == snapshot_mtime
    assert (run / "final.pt").is_file() and (run / "eval.json").is_file()
    assert not (run / "error.txt").exists()


def test_cli_on_ray_tabulates_part_of_a_grid(on_ray, monkeypatch, capsys):
    import drmpc.experiments.grid as grid

    root, _, _ = on_ray
    real = grid.run_grid
    monkeypatch.setattr(grid, "run_grid", lambda *a, **k: real(*a, **with_fast(k)))
    argv = ["experiment", "table1", "--models", "dr-mpc-ood,drl", "--seed-list", "0", "--steps",
            str(STEPS), "--episodes", "2", "--out", str(root), "--ray", "auto"]  # fmt: skip
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert "0 to do" in err
    assert "| DRL |" in out and "| DR-MPC w/ OOD |" in out
    # Rows without a complete run are named under the table, not shown as dashes.
    assert "| DR-MPC |" not in out and "| broken |" not in out
    assert "Not shown, no complete run yet: broken" in out
