"""Does OOD detection fire near people standing on the path, and does the heuristic help?

The paper's qualitative test of OOD detection (Section VI-C): "deploying our trained models in
an environment with two additional static humans placed directly on the path. When the robot
approaches a static human, OOD detection is triggered, and the heuristic policy guides the
robot around the human." This runs a DR-MPC w/ OOD checkpoint's deterministic policy on the
path it was trained on (``line-up``, with the paper's crowd) and on the same path with two
people standing on it (``examples/scenarios/line-up-static.yaml``), and reports:

- the share of steps the detector calls in-distribution (ID), on the plain path, and on the
  path with the standing people, split by the robot's distance to the nearer of them;
- the share of steps at which the CVMM check overrode the policy, with the same split;
- the episodes' outcomes, with the OOD + CVMM pipeline on (as trained) and off (the actor
  alone), on the path with the standing people.

    .venv/bin/python examples/static_humans_ood.py results/table1/runs/dr-mpc-ood-seed*/final.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.eval.runner import run_episodes, summarise
from drmpc.policy.checkpoint import CheckpointError, load_policy
from drmpc.safety.shield import SafetyShield

STATIC = Path(__file__).resolve().parent / "scenarios" / "line-up-static.yaml"
NEAR = 1.5
"""Metres from a standing person's centre within which the robot counts as near them."""


class _Recorder:
    """Wraps a policy and keeps, per step, its OOD decision and the distance to the statics."""

    def __init__(self, policy: Any, statics: np.ndarray) -> None:
        self.policy = policy
        self.statics = statics
        self.rows: list[tuple[bool, bool, float]] = []

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: Any, env: PathCrowdEnv) -> np.ndarray:
        action = self.policy.act(obs, env)
        d = self.policy.last_decision
        gap = np.hypot(*(self.statics - env.pose[:2]).T).min() if len(self.statics) else np.inf
        self.rows.append((bool(d["in_distribution"]), bool(d["overridden"]), float(gap)))
        return np.asarray(action)


def _run(ckpt: str, scenario: str, episodes: int, seed: int, ood: bool) -> dict[str, Any]:
    env = PathCrowdEnv(scenario)
    policy = load_policy(ckpt, env)
    if policy.shield.detector is None:
        raise CheckpointError(f"{ckpt} is not a dr-mpc-ood checkpoint (no OOD detector)")
    humans = env.spec_scenario.humans
    statics = humans.static_array() if humans is not None else np.zeros((0, 2))
    if not ood:
        policy.shield = SafetyShield(None, None)  # the actor alone: no OOD test, no override
        records = run_episodes(env, policy, episodes, seed)
        return {"summary": summarise(records)}
    rec = _Recorder(policy, statics)
    records = run_episodes(env, rec, episodes, seed)
    rows = np.array(rec.rows, dtype=np.float64).reshape(-1, 3)
    ident, over, gap = rows[:, 0] > 0, rows[:, 1] > 0, rows[:, 2]
    near = gap <= NEAR
    out: dict[str, Any] = {"summary": summarise(records), "steps": len(rows)}
    for part, mask in (("all", np.ones_like(near)), ("near", near), ("far", ~near)):
        out[part] = {
            "steps": int(mask.sum()),
            "id": float(ident[mask].mean()) if mask.any() else float("nan"),
            "overridden": float(over[mask].mean()) if mask.any() else float("nan"),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the ID and override shares and the outcomes, per checkpoint."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="dr-mpc-ood policy checkpoints")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per scenario")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.exit(2, f"{parser.prog}: error: --episodes must be at least 1\n")
    print(
        f"{args.episodes} episodes per row (evaluation seed {args.seed}); near: within "
        f"{NEAR} m of a standing person's centre"
    )
    header = (
        "| checkpoint | scenario | pipeline | ID, all | ID near / far | overridden near / far "
        "| steps near / all | SR | SHRR | SCRR |"
    )
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for ckpt in args.checkpoints:
        try:
            runs = [
                ("line-up", "on", _run(ckpt, "line-up", args.episodes, args.seed, True)),
                ("line-up-static", "on", _run(ckpt, str(STATIC), args.episodes, args.seed, True)),
                ("line-up-static", "off", _run(ckpt, str(STATIC), args.episodes, args.seed, False)),
            ]
        except (CheckpointError, OSError, ValueError) as exc:
            parser.exit(2, f"{parser.prog}: error: {exc}\n")
        for scenario, pipeline, r in runs:
            s = r["summary"]
            if pipeline == "on":
                split = (
                    f"{r['near']['id']:.2f} / {r['far']['id']:.2f}"
                    if scenario == "line-up-static"
                    else "-"
                )
                overr = (
                    f"{r['near']['overridden']:.2f} / {r['far']['overridden']:.2f}"
                    if scenario == "line-up-static"
                    else f"{r['all']['overridden']:.2f} (all)"
                )
                ident = f"{r['all']['id']:.2f}"
                steps = f"{r['near']['steps']:,} / {r['steps']:,}"
            else:
                split = overr = ident = steps = "-"
            print(
                f"| {ckpt} | {scenario} | {pipeline} | {ident} | {split} | {overr} | {steps} "
                f"| {s['sr']:.2f} | {s['shrr']:.2f} | {s['scrr']:.2f} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
