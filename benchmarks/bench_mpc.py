"""Benchmark of the path-tracking MPC: solve time on one core and closed-loop tracking.

Run:  .venv/bin/python benchmarks/bench_mpc.py [--min-solves 5000] [--cpu 0]

Closed loop as in the env: a_MPC is applied with the exact unicycle arc at dt = 0.25 s, the
robot is localised with the previous arclength as hint, and a run succeeds on entering the goal
region (0.3 m, heading error < 0.5 rad); passing the last node first is an end deviation.
Prints Markdown tables. Targets: median solve <= 0.5 ms, p99 <= 2 ms.
"""

from __future__ import annotations

import os

# Single-threaded numerics so the timing is one core's (numpy's BLAS is the only pool here;
# osqp is single-threaded).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from drmpc.control.mpc import MPCTracker  # noqa: E402
from drmpc.control.mpc_config import MPCConfig  # noqa: E402
from drmpc.core.config import RobotConfig  # noqa: E402
from drmpc.core.geometry import unicycle_arc, wrap_scalar  # noqa: E402
from drmpc.scenario.path import ReferencePath  # noqa: E402

DT = 0.25


def _arc(center, radius, a0, a1, n=60):
    t = np.linspace(a0, a1, n + 1)
    return np.column_stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)])


def _circle(radius, start_angle, ccw, n=200):
    sign = 1.0 if ccw else -1.0
    t = start_angle + sign * np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.column_stack([radius * np.cos(t), radius * np.sin(t)])


def scenarios() -> list[tuple[str, ReferencePath, tuple[float, float, float] | None, list]]:
    """(name, path, start pose or None for the path start, straight arclength intervals)."""
    up = ReferencePath([[0.0, -4.0], [0.0, 4.0]])
    down = ReferencePath([[0.0, 4.0], [0.0, -4.0]])
    s_pts = np.vstack(
        [
            [[0.0, 0.0]],
            _arc((2.0, 2.0), 2.0, -np.pi / 2, 0.0),
            _arc((6.0, 2.0), 2.0, np.pi, np.pi / 2)[1:],
            [[8.0, 4.0]],
        ]
    )
    s_curve = ReferencePath(s_pts)
    hairpin = ReferencePath(
        np.vstack([[[-2.0, -1.0]], _arc((3.0, 0.0), 1.0, -np.pi / 2, np.pi / 2), [[-2.0, 1.0]]])
    )
    loop = ReferencePath([[0.0, 0.0], [5.0, 0.0], [5.0, 3.0], [0.0, 3.0]], closed=True)
    corners = [[0.0, 0.0], [4.0, 0.0], [0.5, 1.5], [4.5, 3.0]]
    return [
        ("paper circle cw r=4", ReferencePath(_circle(4.0, -np.pi / 2, False)), None, []),
        ("paper straight up", up, None, [(0.0, up.length)]),
        ("paper circle ccw r=4", ReferencePath(_circle(4.0, np.pi / 2, True)), None, []),
        ("paper straight down", down, None, [(0.0, down.length)]),
        ("S-curve (2 arcs r=2)", s_curve, None, [(0.0, 2.0), (2.0 + 2 * np.pi, s_curve.length)]),
        ("hairpin r=1", hairpin, None, [(0.0, 5.0), (5.0 + np.pi, hairpin.length)]),
        ("closed loop 5x3 rectangle", loop, None, [(0.0, loop.length)]),
        ("behind: facing away at start", up, (0.0, -4.0, -np.pi / 2), [(0.0, up.length)]),
        ("behind: 1 m past start, facing back", up, (0.0, -3.0, -np.pi / 2), [(0.0, up.length)]),
        ("sharp corners (~160 deg)", ReferencePath(np.array(corners)), None, []),
    ]


@dataclass
class LoopStats:
    outcome: str
    steps: int
    nnt: float
    mean_dev: float
    max_dev: float
    straight_dev: float
    solve_times: list[float]
    wall_times: list[float]
    iterations: list[int]
    fallbacks: int


def closed_loop(
    path: ReferencePath,
    start: tuple[float, float, float] | None,
    straights: list,
    config: MPCConfig,
    public_api: bool = False,
) -> LoopStats:
    """One closed-loop run to the goal; times every solve."""
    mpc = MPCTracker(config, RobotConfig())
    if public_api:
        mpc._raw = None  # the documented OSQP.update/solve path, for comparison
    pose = np.array(start if start is not None else path.start_pose, dtype=np.float64)
    s = path.localise(pose[:2], hint_s=0.0).s
    devs, arcs, st, wt, its = [], [], [], [], []
    fallbacks = 0
    outcome = "timeout"
    steps = 0
    for k in range(int(4 * path.length / DT) + 100):
        t0 = time.perf_counter()
        res = mpc.solve(pose, path, s)
        wt.append(time.perf_counter() - t0)
        st.append(res.solve_time)
        its.append(res.iterations)
        fallbacks += res.fallback
        x, y, th = unicycle_arc(pose[0], pose[1], pose[2], res.actions[0, 0], res.actions[0, 1], DT)
        pose = np.array([float(x), float(y), float(th)])
        loc = path.localise(pose[:2], hint_s=s)
        s = loc.s
        devs.append(loc.distance)
        arcs.append(s)
        steps = k + 1
        d = float(np.hypot(*(pose[:2] - path.end_point)))
        he = abs(wrap_scalar(float(pose[2]) - path.end_heading))
        if d < 0.3 and he < 0.5 and s > path.length - 0.6:
            outcome = "success"
            break
        if loc.beyond_end > 0.0 and s > path.length - 0.6:
            outcome = "end deviation"
            break
    dev = np.asarray(devs)
    arc = np.asarray(arcs)
    mask = np.zeros(arc.shape, dtype=bool)
    for a, b in straights:
        mask |= (arc >= a) & (arc <= b)
    return LoopStats(
        outcome=outcome,
        steps=steps,
        nnt=steps * DT / path.length,
        mean_dev=float(dev.mean()),
        max_dev=float(dev.max()),
        straight_dev=float(dev[mask].mean()) if mask.any() else float("nan"),
        solve_times=st,
        wall_times=wt,
        iterations=its,
        fallbacks=fallbacks,
    )


def _ms(x: np.ndarray, q: float) -> str:
    return f"{1e3 * float(np.percentile(x, q)):.3f}"


def timing_row(label: str, wall: list[float], its: list[int], fallbacks: int) -> str:
    w = np.asarray(wall)
    return (
        f"| {label} | {w.size} | {_ms(w, 50)} | {_ms(w, 90)} | {_ms(w, 99)} | "
        f"{1e3 * w.max():.3f} | {np.mean(its):.2f} | {fallbacks} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--min-solves", type=int, default=5000, help="timed solves at least")
    parser.add_argument("--cpu", type=int, default=None, help="pin to this CPU (default: one)")
    args = parser.parse_args()

    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        cpu = args.cpu if args.cpu is not None else cpus[-1]
        os.sched_setaffinity(0, {cpu})
        pinned = f"pinned to CPU {cpu}"
    else:
        pinned = "not pinned"
    cfg = MPCConfig()
    print(f"# MPC benchmark ({platform.processor() or platform.machine()}, {pinned})\n")
    print(
        f"horizon {cfg.horizon} x {cfg.dt} s, max {cfg.max_iterations} SQP iterations, "
        f"tolerance {cfg.tolerance}, OSQP eps {cfg.osqp_eps_abs}\n"
    )

    scen = scenarios()
    # Warm-up (imports, first allocations), not timed.
    closed_loop(scen[1][1], None, [], cfg)

    first = [closed_loop(p, st, sg, cfg) for _, p, st, sg in scen]
    print("## Closed-loop tracking\n")
    print(
        "| path | length m | outcome | steps | NNT s/m | mean dev m | max dev m "
        "| mean dev on straights m | fallbacks |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for (name, path, _, _), r in zip(scen, first, strict=True):
        sd = "-" if np.isnan(r.straight_dev) else f"{r.straight_dev:.4f}"
        print(
            f"| {name} | {path.length:.2f} | {r.outcome} | {r.steps} | {r.nnt:.3f} | "
            f"{r.mean_dev:.4f} | {r.max_dev:.3f} | {sd} | {r.fallbacks} |"
        )

    # Timing: repeat the closed loops until enough solves are collected.
    wall: list[float] = []
    its: list[int] = []
    fb = 0
    per_path: dict[str, list[float]] = {name: [] for name, *_ in scen}
    while len(wall) < args.min_solves:
        for name, p, st, sg in scen:
            r = closed_loop(p, st, sg, cfg)
            wall += r.wall_times
            its += r.iterations
            fb += r.fallbacks
            per_path[name] += r.wall_times
    pub_wall: list[float] = []
    pub_its: list[int] = []
    pub_fb = 0
    while len(pub_wall) < args.min_solves // 4:
        for _, p, st, sg in scen:
            r = closed_loop(p, st, sg, cfg, public_api=True)
            pub_wall += r.wall_times
            pub_its += r.iterations
            pub_fb += r.fallbacks
    rti_wall: list[float] = []
    rti_its: list[int] = []
    rti_fb = 0
    rti = MPCConfig(max_iterations=1)
    while len(rti_wall) < args.min_solves // 4:
        for _, p, st, sg in scen:
            r = closed_loop(p, st, sg, rti)
            rti_wall += r.wall_times
            rti_its += r.iterations
            rti_fb += r.fallbacks

    print("\n## Solve time (wall time of MPCTracker.solve, ms)\n")
    print("| configuration | solves | median | p90 | p99 | max | mean SQP iterations | fallbacks |")
    print("|---|---|---|---|---|---|---|---|")
    print(timing_row("default (all paths)", wall, its, fb))
    print(timing_row("public OSQP update/solve API", pub_wall, pub_its, pub_fb))
    print(timing_row("max_iterations=1 (pure RTI)", rti_wall, rti_its, rti_fb))
    print("\n### Default configuration per path (ms)\n")
    print("| path | solves | median | p99 |")
    print("|---|---|---|---|")
    for name, times in per_path.items():
        t = np.asarray(times)
        print(f"| {name} | {t.size} | {_ms(t, 50)} | {_ms(t, 99)} |")
    med, p99 = 1e3 * np.median(wall), 1e3 * np.percentile(wall, 99)
    verdict = "met" if med <= 0.5 and p99 <= 2.0 else "MISSED"
    print(f"\nTarget median <= 0.5 ms and p99 <= 2 ms: {verdict} ({med:.3f} / {p99:.3f} ms).")


if __name__ == "__main__":
    main()
