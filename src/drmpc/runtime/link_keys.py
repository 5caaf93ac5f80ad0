"""ZeroMQ CURVE keys for the actor-learner link: make them, read them, put them on sockets.

The link is unencrypted unless both ends are given keys (ours; the paper does not describe its
transport). With keys, both channels (:mod:`drmpc.runtime.streaming`) run ZeroMQ's CURVE
security mechanism: the learner's ``PULL`` and ``PUB`` sockets are CURVE servers, the robot's
``PUSH`` and ``SUB`` sockets CURVE clients that know the learner's public key, and a ZAP
handler on the learner (:func:`allow_only`) admits exactly one client key, the robot's.

Keys are files in ZeroMQ's certificate format (what ``zmq.auth.create_certificates`` writes
and ``zmq_cert`` tools read): ``NAME.key`` holds the public key, ``NAME.key_secret`` both
keys. :func:`generate_keys` writes a pair, the secret file readable by its owner only.
Every reading error is a one-line ``ValueError`` that names the file and never quotes it.
"""

from __future__ import annotations

import hmac
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator
from zmq.utils import z85

MAX_CERTIFICATE_BYTES = 64 * 1024
"""A certificate is a few hundred bytes; anything far larger is not one (and is not read)."""

_KEY = re.compile(rb"[" + re.escape(z85.Z85CHARS) + rb"]{40}")


@dataclass(frozen=True)
class CurveKeys:
    """One end's keys: its own pair and the other end's public key (all Z85 text)."""

    public: bytes
    secret: bytes
    peer: bytes


def generate_keys(directory: str | Path, name: str) -> tuple[Path, Path]:
    """Write a new key pair as ``DIR/NAME.key`` (public) and ``DIR/NAME.key_secret``.

    The secret file has mode 0600. Existing files are never replaced: a new pair would
    lock out the machines that hold the old public key.

    Returns:
        The (public, secret) certificate paths.

    Raises:
        ValueError: ``name`` is not a plain file name, or a file of the pair exists.
    """
    if not re.fullmatch(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*", name):
        raise ValueError(f"key name {name!r} must be a plain file name (letters, digits, _.-)")
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    public, secret = folder / f"{name}.key", folder / f"{name}.key_secret"
    for path in (public, secret):
        if path.exists():
            raise ValueError(f"{path} exists; remove it first to make a new key pair")
    # pyzmq writes with the process umask (usually world-readable): written inside a private
    # folder (mkdtemp: 0700) and restricted before it is moved into place, the secret is
    # never readable by others, not even for a moment.
    staging = tempfile.mkdtemp(prefix=".drmpc-keys-", dir=folder)
    try:
        made_public, made_secret = zmq.auth.create_certificates(staging, name)
        os.chmod(made_secret, 0o600)
        os.chmod(made_public, 0o644)
        os.replace(made_secret, secret)
        os.replace(made_public, public)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return public, secret


def _read_certificate(path: str | Path) -> tuple[bytes, bytes | None]:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"key file {p} does not exist")
    if p.stat().st_size > MAX_CERTIFICATE_BYTES:
        raise ValueError(f"{p} is not a ZeroMQ CURVE certificate (over 64 KiB)")
    try:
        public, secret = zmq.auth.load_certificate(p)
    except (OSError, ValueError):
        raise ValueError(
            f"{p} is not a ZeroMQ CURVE certificate (no public-key line; make one with "
            "'drmpc keys')"
        ) from None
    for what, key in (("public", public), ("secret", secret)):
        if key is not None and not _KEY.fullmatch(key):
            raise ValueError(f"{p}: its {what} key is not 40 Z85 characters")
    return public, secret


def load_public_key(path: str | Path) -> bytes:
    """The public key of a public certificate (``NAME.key``), as Z85 text.

    Raises:
        ValueError: a missing file, not a certificate, or a secret certificate (the secret
            key belongs on its own machine only).
    """
    public, secret = _read_certificate(path)
    if secret is not None:
        raise ValueError(
            f"{path} holds a secret key: give the public certificate (.key); the secret one "
            "stays on its own machine"
        )
    return public


def load_key_pair(path: str | Path) -> tuple[bytes, bytes]:
    """The (public, secret) keys of a secret certificate (``NAME.key_secret``), as Z85 text.

    Raises:
        ValueError: a missing file, not a certificate, a public certificate, or a secret key
            that does not belong to the public key beside it (an edited or damaged file).
    """
    public, secret = _read_certificate(path)
    if secret is None:
        raise ValueError(
            f"{path} holds no secret key: give the secret certificate (.key_secret), not "
            "the public one"
        )
    if not hmac.compare_digest(zmq.curve_public(secret), public):
        raise ValueError(f"{path}: its secret key does not belong to its public key")
    return public, secret


def curve_keys(secret_file: str, peer_file: str, fields: tuple[str, str]) -> CurveKeys | None:
    """Read one end's keys; ``None`` when both paths are empty (the link unencrypted).

    Args:
        secret_file: this end's secret certificate.
        peer_file: the other end's public certificate.
        fields: the config fields the two paths came from, for the messages.

    Raises:
        ValueError: only one path given, an unreadable file (named), or this end's own key
            given as the other end's.
    """
    if not secret_file and not peer_file:
        return None
    if not (secret_file and peer_file):
        raise ValueError(
            f"{fields[0]} and {fields[1]} go together: give both (an encrypted link) or neither"
        )
    public, secret = load_key_pair(secret_file)
    peer = load_public_key(peer_file)
    if hmac.compare_digest(peer, public):
        raise ValueError(
            f"{peer_file} is this end's own public key ({secret_file}); give the other "
            "end's (each end has its own pair)"
        )
    return CurveKeys(public=public, secret=secret, peer=peer)


def make_server(sock: zmq.Socket[Any], keys: CurveKeys) -> None:
    """Make ``sock`` a CURVE server with this end's keys (before it binds)."""
    sock.curve_secretkey = keys.secret
    sock.curve_publickey = keys.public
    sock.curve_server = True


def make_client(sock: zmq.Socket[Any], keys: CurveKeys) -> None:
    """Make ``sock`` a CURVE client of the server whose public key is ``keys.peer``."""
    sock.curve_secretkey = keys.secret
    sock.curve_publickey = keys.public
    sock.curve_serverkey = keys.peer


class _OneKey:
    """A ZAP credentials provider that admits exactly one CURVE client key."""

    def __init__(self, key: bytes):
        self.key = key

    def callback(self, domain: str, key: bytes) -> bool:
        return hmac.compare_digest(key, self.key)


def allow_only(context: zmq.Context[Any], client_key: bytes) -> ThreadAuthenticator:
    """Start a ZAP handler on ``context`` that admits only the CURVE client ``client_key``.

    Start it before the CURVE server sockets of ``context`` bind: without a ZAP handler,
    libzmq lets every client key in. Stop it (``.stop()``) before terminating the context.
    """
    auth = ThreadAuthenticator(context)
    # Configured before it starts: the first handshake already meets the allow list.
    auth.configure_curve_callback(domain="*", credentials_provider=_OneKey(client_key))
    auth.start()
    return auth
