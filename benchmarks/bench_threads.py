"""Training pace on a shared CPU: the package's thread default against torch's, beside a busy loop.

Usage::

    .venv/bin/python benchmarks/bench_threads.py [--updates 40] [--repeats 3]

Each measurement is a fresh process (OpenMP reads its settings once) that times ``--updates``
DR-MPC DSAC updates at batch 200 on synthetic paper-sized states, and reports the median
update time. Four settings, each run alone and beside one CPU-bound busy loop (a second
process spinning on one core, as an editor, browser or another run would):

- ``auto``: the package's default (``train.threads 0``: one intra-op thread, passive
  OpenMP wait policy);
- ``1``: one thread set by hand (``OMP_NUM_THREADS=1``), the reference the target is
  measured against;
- ``all-cores``: torch's own default (one thread per core, OpenMP spin-waiting), what
  ``drmpc train`` did before;
- ``all-cores-passive``: one thread per core with a passive wait policy.

The printed ratios are medians over ``--repeats`` rounds, with the settings interleaved in
each round so that a machine that slows down mid-benchmark affects all of them alike. The
target: beside the busy loop, the default's pace is at least 0.7 times the one-thread pace.
Results go to stdout as one JSON object (``--json``) or a table.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time

CHILD = r"""
import json, os, statistics, sys, time
threads = sys.argv[1]
import drmpc  # applies the package's OpenMP defaults unless the environment set them
import numpy as np, torch
from drmpc.rl.agents import AgentConfig, Agent
from drmpc.rl.buffer import ReplayBuffer, synthetic_observations
from drmpc.core.config import ObservationConfig, RobotConfig
from drmpc.policy.threads import configure_torch_threads
if threads == "auto":
    configure_torch_threads(0)
elif threads != "torch-default":
    torch.set_num_threads(int(threads))
torch.manual_seed(0)
obs = ObservationConfig()
agent = Agent("dr-mpc", AgentConfig(), obs, RobotConfig(), torch.device("cpu"), 0)
rng = np.random.default_rng(0)
buf = ReplayBuffer(obs, 2000)
s, s2 = synthetic_observations(obs, 2000, rng), synthetic_observations(obs, 2000, rng)
for i in range(2000):
    o = {k: v[i] for k, v in s.items()}; o2 = {k: v[i] for k, v in s2.items()}
    buf.add(o, np.zeros(2), 0.0, o2, False, executed_action=np.zeros(2), cell=0)
times = []
n = int(sys.argv[2])
for k in range(n + 3):
    batch = buf.sample(200, rng)
    t0 = time.perf_counter(); agent.update(batch); dt = time.perf_counter() - t0
    if k >= 3:
        times.append(dt)
ms = 1000 * statistics.median(times)
print(json.dumps({"median_ms": ms, "threads": torch.get_num_threads()}))
"""

SETTINGS = {
    "auto": ("auto", {}),
    "1": ("1", {"OMP_NUM_THREADS": "1"}),
    "all-cores": ("torch-default", {"OMP_WAIT_POLICY": "ACTIVE"}),
    "all-cores-passive": ("torch-default", {"OMP_WAIT_POLICY": "PASSIVE"}),
}


def _busy(stop: mp.synchronize.Event) -> None:
    while not stop.is_set():
        for _ in range(100_000):
            pass


def measure(setting: str, updates: int) -> float:
    """Median milliseconds per update of one setting, in a fresh process."""
    arg, extra = SETTINGS[setting]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY")}
    env.update(extra)
    out = subprocess.run(
        [sys.executable, "-c", CHILD, arg, str(updates)],
        capture_output=True, text=True, env=env, check=True,
    )  # fmt: skip
    return float(json.loads(out.stdout.strip().splitlines()[-1])["median_ms"])


def main() -> None:
    """Run the benchmark and print the medians and ratios."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--updates", type=int, default=40, help="timed updates per measurement")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved rounds")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--out", default=None, help="also write the JSON object to this file")
    args = ap.parse_args()
    results: dict[str, dict[str, list[float]]] = {
        load: {s: [] for s in SETTINGS} for load in ("alone", "beside busy loop")
    }
    for _ in range(args.repeats):
        for load in results:
            stop = mp.Event()
            busy = mp.Process(target=_busy, args=(stop,), daemon=True) if load != "alone" else None
            if busy is not None:
                busy.start()
                time.sleep(0.5)
            try:
                for s in SETTINGS:
                    results[load][s].append(measure(s, args.updates))
            finally:
                if busy is not None:
                    stop.set()
                    busy.join()
    med = {load: {s: statistics.median(v) for s, v in r.items()} for load, r in results.items()}
    summary = {
        "cores": os.cpu_count(),
        "median_update_ms": med,
        # Pace ratios (higher is faster): the target is auto / 1 >= 0.7 beside the busy loop.
        "pace_vs_one_thread": {load: {s: m["1"] / m[s] for s in m} for load, m in med.items()},
    }
    if args.out:
        import platform

        summary["machine"] = {"processor": platform.processor(), "python": sys.version.split()[0]}
        with open(args.out, "w") as f:
            json.dump(summary, f, indent=2)
            f.write("\n")
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    print(f"median ms per DSAC update (batch 200), {summary['cores']} cores")
    print(f"{'setting':<20}" + "".join(f"{load:>20}" for load in med))
    for s in SETTINGS:
        print(f"{s:<20}" + "".join(f"{med[load][s]:>20.1f}" for load in med))
    print("pace relative to one thread (higher is faster)")
    for s in SETTINGS:
        print(f"{s:<20}" + "".join(
            f"{summary['pace_vs_one_thread'][load][s]:>20.2f}" for load in med
        ))  # fmt: skip


if __name__ == "__main__":
    main()
