"""Training speed of finished or running runs, read from their own ``metrics.jsonl``.

Usage::

    .venv/bin/python benchmarks/bench_runs.py RUN_DIR [RUN_DIR ...] [--spans 0:5000 5000:15000]
        [--side-by-side]

Every metrics record (one per ``train.log_every`` = 250 data steps by default) holds the
mean milliseconds per data step of its window spent in the environment (``time/env_ms``:
simulator, MPC, policy, OOD check) and in the learner (``time/update_ms``: both updates).
This prints, per run and span, the median and the mean over windows of their sum, the torch
thread count the run was configured with, and its recorded training wall time. With
``--side-by-side`` (runs that trained at the same time on one machine) it also prints their
combined throughput in data steps per second (the sum of each run's 1000 / median), the
figure to compare with one run on every core.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from drmpc.core.files import read_metrics


def _span(text: str) -> tuple[int, int]:
    lo, sep, hi = text.partition(":")
    try:
        out = (int(lo), int(hi))
    except ValueError:
        out = (-1, -1)
    if not sep or out[0] < 0 or out[1] <= out[0]:
        raise argparse.ArgumentTypeError(f"span {text!r} is not LO:HI with 0 <= LO < HI")
    return out


def window_ms(run: Path) -> list[tuple[int, float]]:
    """``(step, ms per data step)`` of every logged window of ``run``."""
    path = run / "metrics.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{run}: no metrics.jsonl")
    try:
        rows = read_metrics(path)
    except ValueError as err:
        raise ValueError(f"{path}: not JSON lines ({err})") from err
    out = []
    for n, row in enumerate(rows, 1):
        try:
            out.append((int(row["step"]), float(row["time/env_ms"]) + float(row["time/update_ms"])))
        except (ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{path}, record {n}: not a metrics row with timings ({err})") from err
    return out


def configured_threads(run: Path) -> str:
    """The run's ``train.threads`` (``0`` = every core the process had)."""
    try:
        threads = json.loads((run / "config.json").read_text())["train"]["threads"]
    except (OSError, ValueError, KeyError, TypeError):
        return "?"
    return "all" if threads == 0 else str(threads)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument(
        "--spans", nargs="+", type=_span, default=[(0, 5000), (5000, 15000), (15000, 37500)]
    )
    parser.add_argument("--side-by-side", action="store_true")
    args = parser.parse_args(argv)
    try:
        windows = {run: window_ms(run) for run in args.runs}
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    combined: dict[tuple[int, int], float] = {}
    for run, rows in windows.items():
        timing = run / "timing.json"
        seconds = json.loads(timing.read_text()).get("train_seconds") if timing.is_file() else None
        last = rows[-1][0] if rows else 0
        wall = f"{seconds:,.0f} s" if seconds is not None else "?"
        print(f"{run}  threads {configured_threads(run)}  step {last}  training {wall}")
        for lo, hi in args.spans:
            ms = [v for step, v in rows if lo < step <= hi]
            if not ms:
                print(f"  steps {lo:>6}-{hi:<6}  no windows")
                continue
            med = statistics.median(ms)
            combined[(lo, hi)] = combined.get((lo, hi), 0.0) + 1e3 / med
            print(
                f"  steps {lo:>6}-{hi:<6}  median {med:6.1f} ms/step, mean "
                f"{statistics.fmean(ms):6.1f}, over {len(ms)} windows"
            )
    if args.side_by_side:
        for (lo, hi), rate in combined.items():
            print(f"side by side, steps {lo}-{hi}: {rate:.2f} data steps/s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
