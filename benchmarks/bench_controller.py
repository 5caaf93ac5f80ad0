"""Tick latency of the real-robot controller (``drmpc.runtime.Controller``).

Run:  .venv/bin/python benchmarks/bench_controller.py [--ticks 300] [--people 6 30]
      [--checkpoint PATH] [--ood-size 37500] [--compile]

For each policy (``mpc``, ``heuristic``, a DR-MPC w/ OOD checkpoint) and crowd size, the
controller drives a simulated unicycle along a 100 m line (exact arcs at the controller's
period) while people walk on circles of 1-5 m around it, so every tick has people in the state
and runs the policy. The wall time of each ``tick`` call is measured after 20 warm-up ticks.
Single-threaded: torch, faiss and BLAS use one thread.

The OOD checkpoint is trained here for 30 steps unless ``--checkpoint`` names one. A tiny
run's detector holds no states (every query would be answered without a search), so its
index is replaced by ``--ood-size`` random unit vectors with a zero threshold: every state is
then OOD, and each tick pays both the K-NN query over a full-size buffer (the paper's 37,500
states) and the CVMM safety filter, the worst case. Target: p99 <= 5 ms per tick. ``--compile`` adds
the checkpoint with ``ControllerConfig(compile=True)`` (torch.compile of the actor); the
"build s" column is the controller's construction time, compile included.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import collections  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from drmpc.core.geometry import unicycle_arc_scalar  # noqa: E402
from drmpc.runtime import Controller, ControllerConfig  # noqa: E402

WARMUP = 20
TARGET_P99_MS = 5.0


def train_tiny_ood(out: str) -> str:
    """Train a 30-step DR-MPC w/ OOD checkpoint into ``out``; returns ``final.pt``."""
    from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer

    train = TrainConfig(
        model="dr-mpc-ood",
        steps=30,
        batch_size=8,
        warmup_steps=10,
        log_every=10,
        checkpoint_every=30,
        window=10,
        tensorboard=False,
        threads=1,
    )
    return str(Trainer(ExperimentConfig(train=train), out, progress=False).run())


def run(
    policy: str, n_people: int, ticks: int, ood_size: int, seed: int, compile_actor: bool = False
) -> dict[str, object]:
    """Time ``ticks`` controller ticks; returns the latency figures and the mode counts."""
    t0 = time.perf_counter()
    config = ControllerConfig(compile=compile_actor)
    ctrl = Controller(policy, [[0.0, 0.0], [100.0, 0.0]], config=config)
    build_s = time.perf_counter() - t0
    det = ctrl.ood_detector
    if det is not None and ood_size > det.size:
        vecs = np.random.default_rng(seed).standard_normal((ood_size, det.dim))
        det.fit(vecs, vecs)  # identical pairs: threshold 0, every state OOD (worst case)
    rng = np.random.default_rng(seed)
    radius = rng.uniform(1.0, 5.0, n_people)
    phase = rng.uniform(0.0, 2.0 * np.pi, n_people)
    speed = rng.uniform(0.3, 1.2, n_people) * rng.choice([-1.0, 1.0], n_people)
    dt = ctrl.period
    x, y, th = 0.0, 0.0, 0.0
    v = w = 0.0
    samples = np.empty(ticks)
    modes: collections.Counter[str] = collections.Counter()
    for k in range(ticks + WARMUP):
        t = k * dt
        ang = phase + speed / radius * t
        people = np.column_stack(
            [np.arange(n_people), x + radius * np.cos(ang), y + radius * np.sin(ang)]
        )
        t0 = time.perf_counter()
        cmd = ctrl.tick(t, (x, y, th), (v, w), people)
        elapsed = time.perf_counter() - t0
        if k >= WARMUP:
            samples[k - WARMUP] = elapsed
            modes[cmd.mode] += 1
        v, w = cmd.v, cmd.w
        x, y, th = unicycle_arc_scalar(x, y, th, v, w, dt)
    ms = samples * 1e3
    return {
        "median": float(np.median(ms)),
        "p90": float(np.percentile(ms, 90)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
        "modes": dict(modes),
        "build_s": build_s,
    }


def main() -> None:
    """Parse the options, run every case and print a Markdown table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=300, help="timed ticks per case")
    ap.add_argument("--people", type=int, nargs="+", default=[6, 30], help="crowd sizes")
    ap.add_argument("--checkpoint", help="a dr-mpc-ood policy checkpoint (default: train one)")
    ap.add_argument(
        "--ood-size", type=int, default=37_500, help="pad a smaller OOD index to this many states"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--compile",
        action="store_true",
        help="also time the checkpoint with ControllerConfig(compile=True)",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        ckpt = args.checkpoint
        if ckpt is None:
            t0 = time.perf_counter()
            ckpt = train_tiny_ood(tmp)
            print(f"trained a 30-step dr-mpc-ood checkpoint in {time.perf_counter() - t0:.1f} s")
        print(
            f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"load average {os.getloadavg()[0]:.2f} (1 min) at start; torch threads 1"
        )
        print(f"{args.ticks} timed ticks per case after {WARMUP} warm-up ticks\n")
        print("| policy | people | median ms | p90 ms | p99 ms | max ms | build s | modes |")
        print("|---|---|---|---|---|---|---|---|")
        worst = {False: 0.0, True: 0.0}
        cases = [("mpc", "mpc", False), ("heuristic", "heuristic", False)]
        cases.append(("dr-mpc-ood", ckpt, False))
        if args.compile:
            cases.append(("dr-mpc-ood compiled", ckpt, True))
        for label, spec, compiled in cases:
            for n in args.people:
                r = run(spec, n, args.ticks, args.ood_size, args.seed, compiled)
                worst[compiled] = max(worst[compiled], float(r["p99"]))  # type: ignore[arg-type]
                modes = ", ".join(f"{k} {v}" for k, v in sorted(r["modes"].items()))  # type: ignore[attr-defined]
                print(
                    f"| {label} | {n} | {r['median']:.2f} | {r['p90']:.2f} | {r['p99']:.2f} "
                    f"| {r['max']:.2f} | {r['build_s']:.1f} | {modes} |"
                )
        print(f"\nload average {os.getloadavg()[0]:.2f} (1 min) at the end")
        for compiled in (False, True) if args.compile else (False,):
            verdict = "meets" if worst[compiled] <= TARGET_P99_MS else "misses"
            what = "compiled actor" if compiled else "eager actor"
            print(
                f"{what}: worst p99 {worst[compiled]:.2f} ms {verdict} the target of "
                f"{TARGET_P99_MS} ms"
            )


if __name__ == "__main__":
    main()
