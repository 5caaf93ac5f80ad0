"""Recorded pedestrian trajectories in the ``frame ped_id x y`` log format.

One row per (frame, pedestrian), tab- or whitespace-separated, no header; frames are integer
step indices (0.4 s apart in the shipped ETH/UCY logs) and positions are metres. Blank lines
and lines starting with ``#`` are skipped so that users can annotate their own logs.

The ETH (``eth``, ``hotel``) and UCY (``zara1``) logs ship with the package in
``drmpc/data/pedestrians/`` (see the README there for sources and caveats).

A log named in a scenario file may be any file, so it is read as data with bounded cost:
its size, its values and its frame span are capped, and no error message quotes the file's
content (only its name, the line and the column).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from drmpc.core.names import BUILTIN_LOGS

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_COLUMNS = "frame ped_id x y"
MAX_LOG_BYTES = 64 << 20
"""Largest log file read (64 MiB; the shipped logs are under 1 MiB)."""
MAX_COORDINATE = 10_000.0
"""Largest |x| or |y|, metres."""
MAX_INDEX = 10**9
"""Largest |frame| or |ped_id|."""
MAX_FRAME_SPAN = 1_000_000
"""Most frames from a log's first to its last (about 4.6 days at 0.4 s); the replay keeps a
table of every frame."""


class PedestrianLogError(ValueError):
    """A pedestrian log that cannot be read; the message names the file and line."""


@dataclass(frozen=True, eq=False)
class PedestrianLog:
    """A parsed log, rows sorted by frame then pedestrian id.

    The arrays are read-only: a log may be shared (built-in logs are cached).

    Attributes:
        frames: ``(N,)`` integer frame index of each row.
        ped_ids: ``(N,)`` pedestrian id of each row.
        xy: ``(N, 2)`` positions in metres.
        source: where the log came from (a file path or ``builtin:<name>``), for messages.

    """

    frames: IntArray
    ped_ids: IntArray
    xy: FloatArray
    source: str

    @property
    def num_rows(self) -> int:
        """Number of rows."""
        return int(self.frames.shape[0])

    @property
    def pedestrian_ids(self) -> IntArray:
        """Sorted unique pedestrian ids."""
        return np.unique(self.ped_ids)

    @property
    def first_frame(self) -> int:
        """Smallest frame index in the log."""
        return int(self.frames[0])

    @property
    def last_frame(self) -> int:
        """Largest frame index in the log."""
        return int(self.frames[-1])

    def track(self, ped_id: int) -> tuple[IntArray, FloatArray]:
        """One pedestrian's ``(frames, xy)``, in frame order.

        Raises:
            KeyError: ``ped_id`` is not in the log.

        """
        mask = self.ped_ids == ped_id
        if not mask.any():
            raise KeyError(f"pedestrian {ped_id} is not in {self.source}")
        return self.frames[mask], self.xy[mask]


def _parse_number(token: str, what: str, where: str, limit: float = MAX_COORDINATE) -> float:
    try:
        value = float(token)
    except ValueError:
        raise PedestrianLogError(f"{where}: {what} is not a number") from None
    if not math.isfinite(value):
        raise PedestrianLogError(f"{where}: {what} is not finite")
    if abs(value) > limit:
        raise PedestrianLogError(f"{where}: {what} must lie in [-{limit:g}, {limit:g}]")
    return value


def _parse_integer(token: str, what: str, where: str) -> int:
    value = _parse_number(token, what, where, MAX_INDEX)
    # Some logs write integer columns as floats ("780.0"); accept those, reject 1.5.
    if value != math.floor(value):
        raise PedestrianLogError(f"{where}: {what} is not an integer")
    return int(value)


def parse_pedestrian_log(text: str, source: str) -> PedestrianLog:
    """Parse the text of a log.

    Args:
        text: file contents.
        source: name used in error messages (a path, or ``builtin:<name>``).

    Raises:
        PedestrianLogError: a malformed row (wrong column count, non-numeric, non-integer
            frame or id, non-finite value), a duplicate (frame, ped_id) pair, or no rows.

    """
    frames: list[int] = []
    ped_ids: list[int] = []
    xs: list[float] = []
    ys: list[float] = []
    lines: list[int] = []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        where = f"{source}:{number}"
        tokens = stripped.split()
        if len(tokens) != 4:
            raise PedestrianLogError(f"{where}: expected 4 columns ({_COLUMNS}), got {len(tokens)}")
        frames.append(_parse_integer(tokens[0], "frame", where))
        ped_ids.append(_parse_integer(tokens[1], "ped_id", where))
        xs.append(_parse_number(tokens[2], "x", where))
        ys.append(_parse_number(tokens[3], "y", where))
        lines.append(number)
    if not frames:
        raise PedestrianLogError(f"{source}: no data rows (expected lines of {_COLUMNS})")

    frame_arr = np.asarray(frames, dtype=np.int64)
    ped_arr = np.asarray(ped_ids, dtype=np.int64)
    span = int(frame_arr.max() - frame_arr.min())
    if span > MAX_FRAME_SPAN:
        raise PedestrianLogError(
            f"{source}: frames span {span:,}, more than {MAX_FRAME_SPAN:,} (the replay keeps "
            "a table of every frame)"
        )
    xy = np.column_stack([np.asarray(xs), np.asarray(ys)]).astype(np.float64)
    order = np.lexsort((ped_arr, frame_arr))
    frame_arr, ped_arr, xy = frame_arr[order], ped_arr[order], xy[order]
    same = (np.diff(frame_arr) == 0) & (np.diff(ped_arr) == 0)
    if same.any():
        i = int(np.argmax(same))
        first, second = sorted((lines[order[i]], lines[order[i + 1]]))
        raise PedestrianLogError(
            f"{source}:{second}: duplicate row for frame {frame_arr[i]} ped_id {ped_arr[i]} "
            f"(first at line {first})"
        )
    for arr in (frame_arr, ped_arr, xy):
        arr.flags.writeable = False
    return PedestrianLog(frames=frame_arr, ped_ids=ped_arr, xy=xy, source=source)


def load_pedestrian_log(path: str | Path) -> PedestrianLog:
    """Read a ``frame ped_id x y`` log file.

    Raises:
        FileNotFoundError: the file does not exist (the message names it).
        PedestrianLogError: the file is malformed or empty (the message names file and line).

    """
    p = Path(path)
    try:
        if p.is_file() and p.stat().st_size > MAX_LOG_BYTES:
            raise PedestrianLogError(f"{p}: larger than {MAX_LOG_BYTES >> 20} MiB")
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"pedestrian log not found: {p}") from None
    except IsADirectoryError:
        raise PedestrianLogError(f"{p}: is a directory, not a pedestrian log") from None
    except UnicodeDecodeError:
        raise PedestrianLogError(f"{p}: not a UTF-8 text file") from None
    except OSError as exc:
        raise PedestrianLogError(f"{p}: cannot be read ({exc.strerror})") from None
    return parse_pedestrian_log(text, str(p))


@functools.cache
def builtin_log(name: str) -> PedestrianLog:
    """One of the logs shipped with the package (cached; the arrays are read-only).

    Args:
        name: one of :data:`BUILTIN_LOGS`.

    Raises:
        ValueError: unknown name.

    """
    if name not in BUILTIN_LOGS:
        raise ValueError(
            f"unknown built-in pedestrian log {name!r}; available: {', '.join(BUILTIN_LOGS)}"
        )
    resource = resources.files("drmpc").joinpath("data", "pedestrians", f"{name}.txt")
    return parse_pedestrian_log(resource.read_text(encoding="utf-8"), f"builtin:{name}")
