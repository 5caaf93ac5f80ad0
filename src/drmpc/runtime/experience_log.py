"""Experience logs in MCAP, the robotics log format (readable by Foxglove and ROS 2 tools).

Every run of the controller can record, per tick, what it was given (pose, velocity,
tracked people), what it decided (the :class:`~drmpc.runtime.controller.Command`), and the
state the policy saw; consecutive states with the executed action and the reward make the
transitions for training offline. Messages are JSON on three topics:

* ``/drmpc/inputs``: ``{"t", "pose", "velocity", "people"}``
* ``/drmpc/decision``: the command's fields (``v``, ``w``, ``mode``, ``ood``, ...)
* ``/drmpc/state``: the observation dict (lists of numbers; see docs/interfaces.md)
* ``/drmpc/transition``: ``{"obs", "action", "reward", "next_obs", "terminated",
  "truncated", "cell", "reward_terms"}``, one stored experience tuple (s, a, r, s'), what
  ``drmpc train --from-log`` learns from. Whoever runs the loop supplies the reward: the
  simulator's (``drmpc simulate --log``), or the robot's own reward computation.

Log time is the tick time in nanoseconds. The file is written incrementally and flushed
whenever a chunk is complete, so a crash loses at most the messages of the open chunk: a log
whose writer died before :meth:`ExperienceLogWriter.close` (no summary, no footer) is read
record by record up to its last complete chunk (:func:`log_status` says whether a log was
closed).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

TOPICS = ("/drmpc/inputs", "/drmpc/decision", "/drmpc/state", "/drmpc/transition")
TRANSITION_KEYS = ("obs", "action", "reward", "next_obs", "terminated")
"""Fields every ``/drmpc/transition`` message must carry."""
_SCHEMA = json.dumps({"type": "object"}).encode()


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None  # JSON has no inf/nan
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


class ExperienceLogWriter:
    """Writes one MCAP experience log.

    Args:
        path: the ``.mcap`` file to create.
        metadata: free-form run information stored in the file (policy, path, config).
        chunk_size: bytes of messages per chunk, the most a crash of the writer can lose
            (the mcap library's default, 1 MiB).
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, str] | None = None,
        chunk_size: int = 1024 * 1024,
    ):
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be at least 1 byte, got {chunk_size}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = self.path.open("wb")
        self._writer = Writer(self._file, chunk_size=chunk_size)
        self._writer.start(profile="", library="drmpc")
        schema = self._writer.register_schema(
            name="drmpc-json", encoding="jsonschema", data=_SCHEMA
        )
        self._channels = {
            topic: self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema
            )
            for topic in TOPICS
        }
        if metadata:
            self._writer.add_metadata("drmpc", {str(k): str(v) for k, v in metadata.items()})
        self._file.flush()
        self._flushed_at = self._file.tell()
        self._seq = 0

    def _write(self, topic: str, t: float, payload: Mapping[str, Any]) -> None:
        ns = int(round(t * 1e9))
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=ns,
            publish_time=ns,
            sequence=self._seq,
            data=json.dumps(_plain(payload)).encode(),
        )
        self._seq += 1
        # The writer emits a chunk once it is full; flushing it then means a crash loses
        # only the open chunk, not what Python's file buffer held besides.
        if self._file.tell() != self._flushed_at:
            self._file.flush()
            self._flushed_at = self._file.tell()

    def log_tick(
        self,
        t: float,
        pose: Sequence[float] | None,
        velocity: Sequence[float] | None,
        people: Any,
        command: Any,
        state: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        """Record one control tick: its inputs, the decision and (optionally) the state."""
        self._write(
            "/drmpc/inputs",
            t,
            {
                "t": t,
                "pose": None if pose is None else list(pose),
                "velocity": None if velocity is None else list(velocity),
                "people": np.asarray(people if people is not None else [], dtype=float)
                .reshape(-1, 3)
                .tolist(),
            },
        )
        decision = (
            dataclasses.asdict(command)
            if dataclasses.is_dataclass(command) and not isinstance(command, type)
            else command
        )
        self._write("/drmpc/decision", t, decision)
        if state is not None:
            self._write("/drmpc/state", t, dict(state))

    def log_transition(
        self,
        t: float,
        obs: Mapping[str, np.ndarray],
        action: Sequence[float] | np.ndarray,
        reward: float,
        next_obs: Mapping[str, np.ndarray],
        terminated: bool,
        truncated: bool = False,
        cell: int = -1,
        reward_terms: Mapping[str, float] | None = None,
    ) -> None:
        """Record one experience tuple (s, a, r, s') for offline training.

        Args:
            t: time of s' (the end of the step), seconds.
            obs: s, the observation the action was chosen in.
            action: the executed (v, w), after any safety override.
            reward: r, the summed reward of the step.
            next_obs: s'.
            terminated: s' is terminal (no bootstrapping from it).
            truncated: the episode was cut without a terminal state (bootstrapping
                continues; stored for completeness).
            cell: the DR-MPC action cell that produced the action (-1 if none).
            reward_terms: the reward's named terms, if known.
        """
        self._write(
            "/drmpc/transition",
            t,
            {
                "obs": dict(obs),
                "action": np.asarray(action, dtype=float).reshape(2),
                "reward": float(reward),
                "next_obs": dict(next_obs),
                "terminated": bool(terminated),
                "truncated": bool(truncated),
                "cell": int(cell),
                "reward_terms": dict(reward_terms or {}),
            },
        )

    def close(self) -> None:
        """Finish the file (writes the summary section)."""
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> ExperienceLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclasses.dataclass(frozen=True)
class LogStatus:
    """What reading a log found.

    Attributes:
        complete: the writer closed the file (it has its summary and footer).
        messages: messages readable (for an unclosed log, those in complete chunks).
    """

    complete: bool
    messages: int


def _open_checked(path: str | Path) -> Path:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"experience log {p} does not exist")
    return p


def _closed(f: BinaryIO) -> bool:
    """The file ends with an MCAP footer and magic (its writer finished it)."""
    try:
        make_reader(f).get_summary()
        return True
    except Exception:  # the mcap reader raises its own error types on a missing footer
        return False
    finally:
        f.seek(0)


def _stream_records(f: BinaryIO, p: Path) -> Iterator[Any]:
    """The records of an unclosed log, in file order, up to its last complete one."""
    records = StreamReader(f, validate_crcs=True).records
    try:
        first = next(records)
    except Exception as exc:  # bad magic, or nothing after it
        raise ValueError(
            f"experience log {p} is not a readable MCAP file ({type(exc).__name__})"
        ) from exc
    yield first
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception:  # a record cut short by the crash (or a CRC that fails on it)
            return
        yield record


def _unclosed_messages(f: BinaryIO, p: Path) -> list[tuple[str, int, bytes]]:
    channels: dict[int, str] = {}
    out: list[tuple[str, int, bytes]] = []
    for record in _stream_records(f, p):
        if isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, Message) and record.channel_id in channels:
            out.append((channels[record.channel_id], record.log_time, record.data))
    out.sort(key=lambda m: m[1])  # stable: ties keep their file order, as the seeking reader
    return out


def log_status(path: str | Path) -> LogStatus:
    """Whether a log was closed by its writer, and how many messages can be read from it.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable MCAP file.
    """
    with _open_checked(path).open("rb") as f:
        complete = _closed(f)
    return LogStatus(complete=complete, messages=sum(1 for _ in read_experience_log(path)))


def read_experience_log(path: str | Path) -> Iterator[tuple[str, float, dict[str, Any]]]:
    """Yield ``(topic, t, message)`` in log-time order.

    A log whose writer did not close it is read up to its last complete chunk.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable MCAP file, or a message that is not JSON.
    """
    p = _open_checked(path)
    with p.open("rb") as f:
        try:
            if _closed(f):
                reader = make_reader(f)
                raw: Iterator[tuple[str, int, bytes]] = (
                    (channel.topic, message.log_time, message.data)
                    for _schema, channel, message in reader.iter_messages(log_time_order=True)
                )
            else:
                raw = iter(_unclosed_messages(f, p))
            for topic, log_time, data in raw:
                yield topic, log_time / 1e9, json.loads(data)
        except (json.JSONDecodeError, ValueError) as exc:
            if str(exc).startswith(f"experience log {p}"):
                raise
            raise ValueError(f"experience log {p} is not a readable MCAP file ({exc})") from exc
        except Exception as exc:  # the mcap reader raises its own error types
            raise ValueError(
                f"experience log {p} is not a readable MCAP file ({type(exc).__name__})"
            ) from exc


def _observation(msg: Mapping[str, Any]) -> dict[str, np.ndarray]:
    # null reads as NaN and numbers beyond float32 as infinities, which the training checks
    # refuse by name (drmpc.rl.validate); no overflow warnings on the way.
    with np.errstate(over="ignore", invalid="ignore"):
        return {
            k: np.asarray(v, dtype=np.int64 if k == "human_lengths" else np.float32)
            for k, v in msg.items()
        }


def load_states(path: str | Path) -> list[dict[str, np.ndarray]]:
    """The logged observation dicts in order (float32 arrays; ``human_lengths`` int64)."""
    return [
        _observation(msg) for topic, _t, msg in read_experience_log(path) if topic == "/drmpc/state"
    ]


@dataclasses.dataclass(frozen=True)
class LoggedTransition:
    """One ``/drmpc/transition`` message, as arrays.

    Attributes:
        t: log time, seconds.
        obs: s.
        action: the executed (v, w), float32.
        reward: r.
        next_obs: s'.
        terminated: s' is terminal.
        truncated: the episode was cut at s'.
        cell: DR-MPC cell of the action, -1 if none.
        reward_terms: the named reward terms, possibly empty.
    """

    t: float
    obs: dict[str, np.ndarray]
    action: np.ndarray
    reward: float
    next_obs: dict[str, np.ndarray]
    terminated: bool
    truncated: bool
    cell: int
    reward_terms: dict[str, float]


def load_transitions(path: str | Path) -> list[LoggedTransition]:
    """The logged experience tuples in order.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable MCAP file, or a transition message that lacks a field
            or holds a malformed value (the message's index and the field are named).
    """
    out: list[LoggedTransition] = []
    for topic, t, msg in read_experience_log(path):
        if topic != "/drmpc/transition":
            continue
        where = f"experience log {path}, transition {len(out)}"
        missing = [k for k in TRANSITION_KEYS if k not in msg]
        if missing:
            raise ValueError(f"{where} has no field {missing[0]!r}")
        for key in ("obs", "next_obs"):
            if not isinstance(msg[key], Mapping):
                raise ValueError(f"{where}: field {key} must be an object of arrays")
        try:
            action = np.asarray(msg["action"], dtype=np.float32).reshape(2)
            obs, next_obs = _observation(msg["obs"]), _observation(msg["next_obs"])
        except (TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise ValueError(f"{where} is malformed ({exc})") from exc
        reward = _field_number(msg["reward"], f"{where}: field reward")
        if not (np.all(np.isfinite(action)) and np.isfinite(reward)):
            raise ValueError(f"{where} has a non-finite action or reward")
        terms = msg.get("reward_terms") or {}
        if not isinstance(terms, Mapping):
            raise ValueError(
                f"{where}: field reward_terms must be an object of numbers, "
                f"got {type(terms).__name__}"
            )
        cell = msg.get("cell", -1)
        if isinstance(cell, bool) or not isinstance(cell, int):
            raise ValueError(f"{where}: field cell must be an integer, got {cell!r}")
        out.append(
            LoggedTransition(
                t=t,
                obs=obs,
                action=action,
                reward=reward,
                next_obs=next_obs,
                terminated=_field_bool(msg["terminated"], f"{where}: field terminated"),
                truncated=_field_bool(msg.get("truncated", False), f"{where}: field truncated"),
                cell=cell,
                reward_terms={
                    str(k): _field_number(v, f"{where}: field reward_terms.{k}")
                    for k, v in terms.items()
                },
            )
        )
    return out


def _field_bool(value: Any, where: str) -> bool:
    """A JSON boolean (``"false"`` or ``0`` are not: they would read as true or be guesses)."""
    if not isinstance(value, bool):
        raise ValueError(f"{where} must be true or false, got {value!r:.40}")
    return value


def _field_number(value: Any, where: str) -> float:
    """A JSON number (``null``, strings and booleans are not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where} must be a number, got {value!r:.40}")
    try:
        return float(value)
    except OverflowError:
        raise ValueError(f"{where} is too large: {str(value)[:40]}") from None


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``drmpc`` metadata record of a log (empty when it has none)."""
    p = _open_checked(path)
    with p.open("rb") as f:
        try:
            if _closed(f):
                records: Iterator[Any] = iter(make_reader(f).iter_metadata())
            else:
                records = _stream_records(f, p)
            for record in records:
                if isinstance(record, Metadata) and record.name == "drmpc":
                    return dict(record.metadata)
        except ValueError as exc:
            if str(exc).startswith(f"experience log {p}"):
                raise
            raise ValueError(f"experience log {p} is not a readable MCAP file ({exc})") from exc
        except Exception as exc:  # the mcap reader raises its own error types
            raise ValueError(
                f"experience log {p} is not a readable MCAP file ({type(exc).__name__})"
            ) from exc
    return {}
