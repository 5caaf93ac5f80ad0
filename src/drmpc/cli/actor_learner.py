"""``drmpc learner`` and ``drmpc actor``: actor-learner training over ZeroMQ.

Start the learner on the training computer, then the robot side (here the simulator)::

    drmpc learner --model dr-mpc-ood --bind tcp://*:5555 --out runs/remote --pause-every
    drmpc actor --learner tcp://learner-host:5555 --steps 37500

With keys from ``drmpc keys`` (``--curve-*`` on both sides) the link is encrypted and only
the robot whose public key the learner was given gets through.

Problems raise ``ValueError``/``RuntimeError`` with the problem named; ``drmpc``'s main
prints them as one line.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from drmpc.cli.common import add_experiment_options
from drmpc.core.files import dumps_json
from drmpc.core.names import REMOTE_MODELS


def cmd_learner(args: argparse.Namespace) -> int:
    """``drmpc learner``: receive transitions, update, publish weights."""
    from drmpc.core.config_io import apply_overrides, overrides_from_args
    from drmpc.rl.config import ExperimentConfig, TrainConfig
    from drmpc.rl.remote import LearnerConfig, LearnerService, saved_learner_config

    if args.steps < 1:
        raise ValueError(f"--steps must be at least 1, got {args.steps}")
    out = args.resume or args.out
    if out is None:
        raise ValueError("give the run folder with --out (or --resume DIR)")
    if (Path(out) / "final.pt").exists():
        raise ValueError(f"{out} already holds a finished run; use another --out")
    bind = args.bind or "tcp://*:5555"
    curve = _key_paths(args, curve_secret_key="secret", curve_robot_key="robot")
    if args.resume:
        if args.out is not None:
            raise ValueError("--resume continues in its own folder; drop --out")
        # Given key options replace the saved ones (keys moved, or encryption turned on).
        saved = saved_learner_config(out, **curve) if curve else None
        service = LearnerService(
            ExperimentConfig(), out, saved, progress=not args.quiet, resume=True
        )
        if args.bind is not None and args.bind != service.config.bind:
            raise ValueError(
                f"{out} was bound to {service.config.bind}; resume it there (drop --bind)"
            )
        bind = service.config.bind
        print(
            f"learner: resumed {out} at transition {service.transitions}",
            file=sys.stderr,
            flush=True,
        )
        if service.machine_changes:
            print(
                f"learner: its checkpoint was written on another machine or software "
                f"({'; '.join(service.machine_changes)})",
                file=sys.stderr,
                flush=True,
            )
    else:
        cfg = ExperimentConfig(
            train=TrainConfig(model=args.model, steps=args.steps, seed=args.seed)
        )
        cfg = apply_overrides(cfg, overrides_from_args(args))
        lc = LearnerConfig(
            bind=bind, pause_every=args.pause_every, publish_every=args.publish_every, **curve
        )
        service = LearnerService(cfg, out, lc, progress=not args.quiet)
    link = (
        f"CURVE, robot key {service.config.curve_robot_key} only"
        if service.config.curve_robot_key
        else "unencrypted"
    )
    print(
        f"learner {service.cfg.train.model}: transitions on {bind} ({link}), pause every "
        f"{service.config.pause_every or 'never'}; writing {out}",
        file=sys.stderr,
        flush=True,
    )
    t0 = time.perf_counter()
    final = service.serve()
    print(
        f"wrote {final}: {service.transitions} transitions, {service.updates} updates, "
        f"{service.version + 1} publications in {time.perf_counter() - t0:.0f} s",
        file=sys.stderr,
    )
    print(str(final))
    return 0


def cmd_actor(args: argparse.Namespace) -> int:
    """``drmpc actor``: act in the simulator and stream transitions to a learner."""
    from dataclasses import asdict

    from drmpc.rl.sim_actor import SimActor
    from drmpc.runtime.streaming import StreamConfig

    actor = SimActor(
        args.learner,
        scenario=args.scenario,
        seed=args.seed,
        stream=StreamConfig(
            weights_timeout_s=args.timeout,
            **_key_paths(args, curve_secret_key="secret", curve_learner_key="learner"),
        ),
    )
    t0 = time.perf_counter()
    summary = actor.run(args.steps)
    out: dict[str, Any] = {**asdict(summary), "seconds": round(time.perf_counter() - t0, 3)}
    print(dumps_json(out))
    return 0


def _key_paths(args: argparse.Namespace, **fields: str) -> dict[str, Any]:
    """The ``--curve-*`` options given, as config fields (absolute paths; "" stays off).

    Absolute, because ``learner.json`` keeps them for a resume from another folder.
    """
    out: dict[str, Any] = {}
    for field, option in fields.items():
        value = getattr(args, f"curve_{option}_key")
        if value is not None:
            out[field] = str(Path(value).absolute()) if value else ""
    return out


def _add_key_options(parser: argparse.ArgumentParser, own: str, other: str) -> None:
    parser.add_argument(
        "--curve-secret-key",
        default=None,
        metavar="FILE",
        help=f"this end's secret certificate ({own}.key_secret from 'drmpc keys'); with "
        f"--curve-{other}-key the link is encrypted with ZeroMQ CURVE (default: unencrypted)",
    )
    parser.add_argument(
        f"--curve-{other}-key",
        default=None,
        metavar="FILE",
        help=f"the {other}'s public certificate ({other}.key): the only {other} this end talks to",
    )


def add_parsers(sub: Any, with_config_options: bool = True, show_all: bool = False) -> None:
    """Add ``learner`` and ``actor`` to ``drmpc``'s subparsers.

    Args:
        sub: the object ``ArgumentParser.add_subparsers`` returned.
        with_config_options: give ``learner`` an option for every experiment-config field
            (imports torch; ``drmpc`` passes ``True`` only when running ``learner``).
        show_all: list those options in ``--help`` (``drmpc learner --help-all``).
    """
    ln = sub.add_parser(
        "learner",
        help="learn from transitions streamed by a robot (drmpc actor) and publish weights",
        description="The learner of actor-learner training (paper Section VII): bind, "
        "receive transitions, run two updates per transition, publish weights and write "
        "metrics and checkpoints to --out. Every config field is also an option: "
        "--help-all lists them.",
    )
    ln.add_argument("--model", choices=REMOTE_MODELS, default="dr-mpc")
    ln.add_argument(
        "--bind",
        default=None,
        help="endpoint for transitions; weights go out on the next port (default tcp://*:5555)",
    )
    ln.add_argument("--out", default=None, help="run folder")
    ln.add_argument(
        "--resume",
        default=None,
        metavar="DIR",
        help="continue the learner run in DIR from its last checkpoint (the robot reconnects)",
    )
    ln.add_argument(
        "--steps", type=int, default=37_500, help="transitions to learn from (paper: 37,500)"
    )
    ln.add_argument("--seed", type=int, default=0, help="seed of the networks and sampling")
    ln.add_argument(
        "--pause-every",
        type=int,
        nargs="?",
        const=500,
        default=0,
        metavar="N",
        help="pause the robot every N transitions until their updates are done and the new "
        "weights are out (alone: the paper's 500; default 0, never)",
    )
    ln.add_argument(
        "--publish-every", type=int, default=100, help="updates between weight publications"
    )
    _add_key_options(ln, "learner", "robot")
    ln.add_argument("--quiet", action="store_true", help="no progress bar")
    if with_config_options:
        add_experiment_options(ln, show_all)
    ln.set_defaults(func=cmd_learner)

    ac = sub.add_parser(
        "actor",
        help="the robot side in the simulator: act, stream transitions to a learner",
        description="Run the simulator as the robot of actor-learner training: act with the "
        "learner's newest weights (exploring, with the OOD + CVMM pipeline for dr-mpc-ood) "
        "and stream every stored transition. Prints a JSON summary.",
    )
    ac.add_argument("--learner", required=True, help="the learner's endpoint, tcp://HOST:5555")
    ac.add_argument("--steps", type=int, required=True, help="transitions to collect")
    ac.add_argument(
        "--scenario", default=None, help="scenario to run (default: the learner's, paper)"
    )
    ac.add_argument("--seed", type=int, default=0, help="seed of the simulator and sampling")
    ac.add_argument(
        "--timeout",
        type=float,
        default=60.0,
        help="seconds to wait for the learner's weights before giving up (default 60)",
    )
    _add_key_options(ac, "robot", "learner")
    ac.set_defaults(func=cmd_actor)
