"""Stopping a training loop cleanly on SIGINT or SIGTERM."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class TrainingInterruptedError(Exception):
    """Training stopped on SIGINT or SIGTERM after saving a resumable checkpoint.

    Attributes:
        step: the data step the checkpoint holds.
        folder: the run folder (resume with ``drmpc train --resume folder``).
    """

    def __init__(self, step: int, folder: Path):
        super().__init__(
            f"interrupted at step {step:,}; checkpoint saved in {folder / 'checkpoint.pt'}; "
            f"continue with: drmpc train --resume {folder}"
        )
        self.step = step
        self.folder = folder


@contextmanager
def stop_requests() -> Iterator[list[int]]:
    """Turn SIGINT and SIGTERM into a request the loop honours at the end of its step.

    Yields a list that receives the signal numbers. Outside the main thread (signals cannot be
    handled there) the list simply stays empty. The previous handlers come back afterwards.
    """
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return

    def handler(signum: int, _frame: object) -> None:
        got.append(signum)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield got
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)
