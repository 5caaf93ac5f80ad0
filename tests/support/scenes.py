"""Scenes for tests that train: small enough that a few hundred steps run in seconds."""

from pathlib import Path

TINY_SCENE = str(Path(__file__).with_name("tiny.yaml"))
"""A 4 m straight path with two ORCA walkers (``tiny.yaml``): short legs, cheap steps."""
