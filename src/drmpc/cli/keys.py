"""``drmpc keys``: a ZeroMQ CURVE key pair for an encrypted actor-learner link.

Each end makes its own pair on its own machine and sends only the public file to the other::

    drmpc keys ~/.drmpc --name learner   # on the learning computer
    drmpc keys ~/.drmpc --name robot     # on the robot
"""

from __future__ import annotations

import argparse
from typing import Any

from drmpc.cli.common import eprint

# Where each end's files go, and the option that takes each of them.
_USES = {
    "learner": ("drmpc learner --curve-secret-key", "the robot: --curve-learner-key"),
    "robot": ("the robot: --curve-secret-key", "drmpc learner --curve-robot-key"),
}


def cmd_keys(args: argparse.Namespace) -> int:
    """``drmpc keys``: write ``NAME.key`` and ``NAME.key_secret`` (mode 0600) into DIR."""
    from drmpc.runtime.link_keys import generate_keys

    public, secret = generate_keys(args.dir, args.name)
    own, other = _USES[args.name]
    eprint(f"keep {secret} on this machine ({own}); copy {public} to the other end ({other})")
    print(public)
    print(secret)
    return 0


def add_parser(sub: Any) -> None:
    """Add ``keys`` to ``drmpc``'s subparsers."""
    kp = sub.add_parser(
        "keys",
        help="make a CURVE key pair for an encrypted, authenticated learner-robot link",
        description="Write a ZeroMQ CURVE key pair into DIR: NAME.key (the public "
        "certificate, for the other end) and NAME.key_secret (mode 0600, stays on this "
        "machine). Existing files are never replaced. Prints the two paths.",
    )
    kp.add_argument("dir", metavar="DIR", help="folder for the two files (created)")
    kp.add_argument(
        "--name", required=True, choices=sorted(_USES), help="which end of the link the pair is for"
    )
    kp.set_defaults(func=cmd_keys)
