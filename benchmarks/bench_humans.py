"""Median wall time of one human step (plan + advance) for ORCA and social force crowds.

Run: ``.venv/bin/python benchmarks/bench_humans.py [--steps N]``. The robot is visible (so the
ORCA counterfactual simulator runs too) and walks across the arena. Larger crowds spawn on a
larger circle so that the paper's spacing rules can be met (50 humans do not fit on the
paper's radius-5 circle with 0.8 m spacing).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drmpc.core.config import CrowdConfig
from drmpc.scenario.arena import Arena
from drmpc.sim.humans import make_human_model

SIZES = (6, 20, 50)
# Spawn radius per crowd size: the paper's 5 m for its 6 humans, then growing with the
# perimeter the spacing needs.
SPAWN_RADIUS = {6: 5.0, 20: 6.0, 50: 12.0}


def bench(model: str, count: int, steps: int, dt: float = 0.25) -> tuple[float, float]:
    """Return (median, p90) microseconds of plan + advance over ``steps`` steps."""
    crowd = CrowdConfig(count=count, model=model, spawn_radius=SPAWN_RADIUS[count])
    humans = make_human_model(crowd, Arena("circle"), None, None, dt=dt)
    robot = np.array([0.0, -4.0])
    robot_v = np.array([0.0, 0.5])
    humans.reset(np.random.default_rng(0), robot, 0.3)
    times = np.empty(steps)
    clock = time.perf_counter
    for k in range(steps):
        t0 = clock()
        plan = humans.plan(robot, robot_v, dt)
        humans.advance(plan.velocities, dt)
        times[k] = clock() - t0
        robot = robot + robot_v * dt
        if robot[1] > 4.0:
            robot = np.array([0.0, -4.0])
    return float(np.median(times) * 1e6), float(np.percentile(times, 90) * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per case")
    args = parser.parse_args()
    print(f"plan + advance, {args.steps} steps, dt 0.25 s, robot visible")
    print(f"{'model':<14}{'humans':>7}{'median us':>11}{'p90 us':>9}")
    for model in ("orca", "social_force"):
        for count in SIZES:
            median, p90 = bench(model, count, args.steps)
            print(f"{model:<14}{count:>7}{median:>11.1f}{p90:>9.1f}")


if __name__ == "__main__":
    main()
