"""Environment step time: 6, 20 and 50 ORCA humans, with and without the MPC solve.

The policy is excluded (the robot executes a_MPC, or a fixed command without the MPC).
Run: .venv/bin/python benchmarks/bench_env.py [--steps N]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from drmpc.core.config import CrowdConfig, ObservationConfig
from drmpc.env.config import EnvConfig
from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.scenario.spec import HumansSpec, load_scenario


def measure(count: int, with_mpc: bool, steps: int) -> tuple[float, float]:
    spec = load_scenario("paper")
    spec = dataclasses.replace(spec, humans=HumansSpec(count=count))
    # Bigger crowds need a bigger spawn circle to respect the spawn spacing.
    radius = {6: 5.0, 20: 6.0, 50: 12.0}[count]
    cfg = EnvConfig(
        crowd=CrowdConfig(count=count, spawn_radius=radius),
        obs=ObservationConfig(max_humans=count),
        mpc_in_observation=with_mpc,
    )
    env = PathCrowdEnv(spec, cfg)
    obs, _ = env.reset(seed=0)
    times = []
    fixed = np.array([0.8, 0.1])
    for _ in range(steps):
        a = obs["mpc_actions"][0] if with_mpc else fixed
        t = time.perf_counter()
        obs, _, term, trunc, _ = env.step(a)
        times.append(time.perf_counter() - t)
        if term or trunc:
            obs, _ = env.reset(options={"soft": True})
    ts = np.array(times) * 1e3
    return float(np.median(ts)), float(np.percentile(ts, 99))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=3000)
    args = p.parse_args()
    print("| humans | MPC solve | median ms | p99 ms |")
    print("|---|---|---|---|")
    for count in (6, 20, 50):
        for with_mpc in (False, True):
            med, p99 = measure(count, with_mpc, args.steps)
            print(f"| {count} | {'yes' if with_mpc else 'no'} | {med:.3f} | {p99:.3f} |")


if __name__ == "__main__":
    main()
