import json
import re
import runpy
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "bench_runs.py"


def _main():
    return runpy.run_path(str(SCRIPT))["main"]


def _run(folder: Path, threads: int, windows: list[tuple[int, float, float]]) -> Path:
    folder.mkdir()
    rows = [{"step": s, "time/env_ms": e, "time/update_ms": u} for s, e, u in windows]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (folder / "config.json").write_text(json.dumps({"train": {"threads": threads}}))
    (folder / "timing.json").write_text(json.dumps({"train_seconds": 1234.0, "step": 750}))
    return folder


def test_medians_per_span_and_side_by_side_throughput(tmp_path, capsys):
    a = _run(tmp_path / "a", 1, [(250, 10, 190), (500, 10, 290), (750, 10, 390)])
    b = _run(tmp_path / "b", 0, [(250, 5, 95), (500, 5, 95), (750, 5, 395)])
    code = _main()([str(a), str(b), "--spans", "0:500", "500:750", "--side-by-side"])
    assert code == 0
    out = capsys.readouterr().out
    medians = [float(m) for m in re.findall(r"median +([0-9.]+) ms/step", out)]
    # a: windows 200, 300 | 400; b: 100, 100 | 400.
    assert medians == [250.0, 400.0, 100.0, 400.0]
    assert "threads 1" in out and "threads all" in out and "training 1,234 s" in out
    rates = [float(m) for m in re.findall(r"([0-9.]+) data steps/s in all", out)]
    assert rates == [14.0, 5.0]  # 1000/250 + 1000/100; 1000/400 twice


def test_a_row_without_timings_is_named(tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metrics.jsonl").write_text('{"step": 250, "time/env_ms": 1.0}\n')
    assert _main()([str(bad)]) == 2
    err = capsys.readouterr().err
    assert "metrics.jsonl, record 1" in err and "time/update_ms" in err
