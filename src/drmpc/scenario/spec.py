"""Scenarios: which paths the robot follows and which crowd shares them.

A scenario is either one of the built-ins (the paper's four training paths, alone or cycled
as ``paper``; or one of the stress set, :data:`STRESS_SCENARIOS`, YAML files shipped in
``drmpc/data/scenarios``) or a YAML file following the contract of docs/contracts.md (the
full schema and every error: docs/scenarios.md)::

    name: hallway-s                     # optional (default: the file's stem)
    path: [[0, 0], [4, 0], [6, 2], [10, 2]]   # required: >= 2 points, metres
    closed: false                       # optional: loop back to the start
    corridor_width: 3.2                 # optional (paper: 3.2)
    humans:                             # optional (default: the paper's crowd)
      count: 6
      model: orca                       # orca | social_force | replay
      static: [[5.0, 1.0]]              # optional standing humans
      replay: eth                       # a log file, or a built-in log: eth | hotel | zara1
      replay_offset: [x, y, theta]      # optional
    arena: [xmin, ymin, xmax, ymax]     # optional

Loading is strict: an unknown or duplicated key, a malformed number or a missing file is a
:class:`ScenarioError` with a one-line message naming the file, the field and the value,
because a typo must never silently change an experiment.
"""

from __future__ import annotations

import difflib
import importlib.resources
import math
import os
import pathlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NoReturn

import numpy as np
from numpy.typing import NDArray

from drmpc.core.config import MAX_PEOPLE
from drmpc.core.names import BUILTIN_LOGS, HUMAN_MODELS
from drmpc.scenario.arena import Arena
from drmpc.scenario.path import ReferencePath
from drmpc.scenario.safe_yaml import MAX_YAML_BYTES, YAMLProblemError, parse_yaml

Point = tuple[float, float]

#: Built-in scenario names, in the paper's cycle order, then the cycle itself.
BUILTIN_SCENARIOS: tuple[str, ...] = ("circle-cw", "line-up", "circle-ccw", "line-down", "paper")

#: The stress set (issue 38): people standing on the path, crowds that do not give way as
#: ORCA's do, recorded pedestrians crossing the path, a dense crowd and a narrow corridor.
#: Each is a scenario file shipped with the package (``drmpc/data/scenarios/<name>.yaml``),
#: loaded by name like a built-in.
STRESS_SCENARIOS: tuple[str, ...] = (
    "stress-stand-one",
    "stress-stand-two",
    "stress-stand-sides",
    "stress-social-force",
    "stress-eth-cross",
    "stress-hotel-cross",
    "stress-zara1-cross",
    "stress-dense-orca",
    "stress-narrow",
)
#: The stress scenarios with people standing on the path.
STANDING_SCENARIOS: tuple[str, ...] = STRESS_SCENARIOS[:3]

TOP_LEVEL_KEYS: tuple[str, ...] = ("name", "path", "closed", "corridor_width", "humans", "arena")
HUMANS_KEYS: tuple[str, ...] = ("count", "model", "static", "replay", "replay_offset")

#: Corridor width of the paper's simulator (ref: half-width 1.6 m).
PAPER_CORRIDOR_WIDTH = 3.2
#: Radius of the paper's circular paths (ref: 4 m about the origin).
PAPER_PATH_RADIUS = 4.0
#: Radius of the circle the paper's crowd spawns on (ref: 5 m about the origin).
PAPER_ARENA_RADIUS = 5.0
#: Roaming humans of the paper's crowd (paper: 6 ORCA humans).
PAPER_HUMAN_COUNT = 6
MAX_COORDINATE = 10_000.0
"""Largest |x| or |y| of a scenario point, metres (paths and arenas are tens of metres)."""
MAX_PATH_POINTS = 10_000
"""Most points a scenario's path may list."""
MAX_PATH_LENGTH = 20_000.0
"""Longest path, metres (its nodes every 0.2 m: 100,000 nodes)."""
MAX_NUMBER = 1e6
"""Largest magnitude of any other number in a scenario file (widths, offsets)."""
# 126 chords of a 4 m circle are 0.1994 m long, just under the reference node spacing of
# 0.2 m: with the default spacing the densified nodes are the circle samples themselves, so
# the path state's 20 nodes ahead look as far ahead (~4 m) as in the reference code.
_CIRCLE_SEGMENTS = 126
# Margin around the path's bounding box beyond the corridor for files without an arena.
_ARENA_MARGIN = 1.0


class ScenarioError(ValueError):
    """A scenario name or file that cannot be used; the message is one line."""


@dataclass(frozen=True)
class LegSpec:
    """One path of a scenario.

    Attributes:
        points: polyline vertices ``((x, y), ...)`` in metres, at least 2.
        closed: the path loops back to its first vertex.

    """

    points: tuple[Point, ...]
    closed: bool = False

    def path(self, node_spacing: float = 0.2) -> ReferencePath:
        """Build the densified :class:`~drmpc.scenario.path.ReferencePath` of this leg."""
        return ReferencePath(np.asarray(self.points, dtype=np.float64), self.closed, node_spacing)


@dataclass(frozen=True)
class HumansSpec:
    """The crowd of a scenario.

    Attributes:
        count: roaming humans (paper: 6). With ``model == "replay"`` the log decides who is
            present; the count is passed on unchanged for the replay model to interpret.
        model: ``"orca"`` (paper), ``"social_force"`` or ``"replay"``.
        static: positions ``((x, y), ...)`` of extra humans who stand still.
        replay: the resolved pedestrian log (``frame ped_id x y``, 0.4 s steps) for
            ``model == "replay"``, else ``None``.
        replay_offset: ``(x, y, theta)`` placing the recorded scene relative to the path
            (log coordinates rotated by ``theta``, then shifted by ``(x, y)``), or ``None``
            to let the replay model choose.

    """

    count: int = PAPER_HUMAN_COUNT
    model: str = "orca"
    static: tuple[Point, ...] = ()
    replay: pathlib.Path | None = None
    replay_offset: tuple[float, float, float] | None = None

    def static_array(self) -> NDArray[np.float64]:
        """Return the static human positions as a ``(k, 2)`` array (``(0, 2)`` if none)."""
        return np.asarray(self.static, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class ScenarioSpec:
    """A validated scenario: its paths, corridor, crowd and arena.

    Attributes:
        name: scenario name (a built-in name, the file's ``name`` or the file's stem).
        legs: the paths, traversed in order and cycled (built-in ``paper``: 4 legs; a file:
            one leg).
        corridor_width: full width of the virtual corridor in metres (paper: 3.2).
        humans: the crowd.
        arena: ``(xmin, ymin, xmax, ymax)`` where roaming humans pick goals, or ``None``.
        source: the resolved scenario file, or ``"builtin"``.

    """

    name: str
    legs: tuple[LegSpec, ...]
    corridor_width: float = PAPER_CORRIDOR_WIDTH
    humans: HumansSpec = field(default_factory=HumansSpec)
    arena: tuple[float, float, float, float] | None = None
    source: str = "builtin"

    @property
    def corridor_half_width(self) -> float:
        """Half the corridor width (paper: 1.6 m)."""
        return self.corridor_width / 2.0

    @property
    def is_builtin(self) -> bool:
        """Whether this is one of the built-in scenarios."""
        return self.source == "builtin"

    def paths(self, node_spacing: float = 0.2) -> list[ReferencePath]:
        """Build the densified paths of every leg, in traversal order.

        Args:
            node_spacing: maximum distance between path nodes (ref: 0.2 m). Built-in circles
                are sampled at just under 0.2 m, so a coarser spacing keeps their samples.

        """
        return [leg.path(node_spacing) for leg in self.legs]

    def arena_for_crowd(self) -> Arena:
        """Where roaming humans spawn and pick goals.

        Built-ins use the paper's crowd: a radius-5 circle about the origin (ref). A file
        with ``arena`` uses those bounds; a file without one uses the bounding box of its
        path grown by the corridor half-width plus 1 m, so humans walk where the robot does.
        """
        if self.is_builtin:
            return Arena(kind="circle", center=(0.0, 0.0), radius=PAPER_ARENA_RADIUS)
        if self.arena is not None:
            return Arena(kind="box", bounds=self.arena)
        pts = np.concatenate([np.asarray(leg.points, dtype=np.float64) for leg in self.legs])
        grow = self.corridor_half_width + _ARENA_MARGIN
        lo = pts.min(axis=0) - grow
        hi = pts.max(axis=0) + grow
        return Arena(kind="box", bounds=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))

    def to_dict(self) -> dict[str, Any]:
        """Return the scenario as a mapping in the YAML file format (see :func:`load_scenario`).

        Fields at their defaults are written too, so the file records the experiment in full.
        A built-in single path written this way loads as a file scenario, whose arena is the
        path's box rather than the paper's circle.

        Raises:
            ValueError: the scenario has more than one leg (the file format has one path).

        """
        if len(self.legs) != 1:
            raise ValueError(
                f"scenario {self.name!r} has {len(self.legs)} legs; a scenario file holds one"
            )
        leg = self.legs[0]
        humans: dict[str, Any] = {
            "count": self.humans.count,
            "model": self.humans.model,
            "static": [list(p) for p in self.humans.static],
        }
        if self.humans.replay is not None:
            humans["replay"] = str(self.humans.replay)
        if self.humans.replay_offset is not None:
            humans["replay_offset"] = list(self.humans.replay_offset)
        out: dict[str, Any] = {
            "name": self.name,
            "path": [list(p) for p in leg.points],
            "closed": leg.closed,
            "corridor_width": self.corridor_width,
            "humans": humans,
        }
        if self.arena is not None:
            out["arena"] = list(self.arena)
        return out


# ---------------------------------------------------------------------------------------------
# Built-ins


def _circle(start_angle: float, clockwise: bool) -> tuple[Point, ...]:
    """Sample a full circle of the paper's radius about the origin, ending at its start."""
    sign = -1.0 if clockwise else 1.0
    angles = start_angle + sign * 2.0 * np.pi * np.arange(_CIRCLE_SEGMENTS + 1) / _CIRCLE_SEGMENTS
    pts = PAPER_PATH_RADIUS * np.column_stack([np.cos(angles), np.sin(angles)])
    # Round off cos(pi/2)-sized residue so the start and the end are exactly the same point
    # and the legs chain end to start exactly.
    pts[np.abs(pts) < 1e-12] = 0.0
    pts[-1] = pts[0]
    return tuple((float(x), float(y)) for x, y in pts)


def _builtin_legs() -> dict[str, LegSpec]:
    r = PAPER_PATH_RADIUS
    return {
        # Clockwise from the bottom of the circle: heading pi at (0, -4) (ref).
        "circle-cw": LegSpec(_circle(-np.pi / 2.0, clockwise=True)),
        "line-up": LegSpec(((0.0, -r), (0.0, r))),
        # Counter-clockwise from the top: heading pi at (0, 4).
        "circle-ccw": LegSpec(_circle(np.pi / 2.0, clockwise=False)),
        "line-down": LegSpec(((0.0, r), (0.0, -r))),
    }


def builtin_scenario(name: str) -> ScenarioSpec:
    """One of :data:`BUILTIN_SCENARIOS` with the paper's corridor and crowd.

    Raises:
        ScenarioError: ``name`` is not a built-in scenario.

    """
    legs = _builtin_legs()
    if name == "paper":
        # The paper cycles its four paths; each one starts where the previous one ends.
        chosen = tuple(legs[n] for n in BUILTIN_SCENARIOS[:4])
    elif name in legs:
        chosen = (legs[name],)
    else:
        _unknown_name(name)
    return ScenarioSpec(name=name, legs=chosen, source="builtin")


def builtin_log(name: str) -> pathlib.Path:
    """Return the file of a shipped pedestrian log (one of :data:`BUILTIN_LOGS`).

    Raises:
        ScenarioError: ``name`` is not a shipped log.

    """
    if name not in BUILTIN_LOGS:
        raise ScenarioError(
            f"unknown pedestrian log {name!r}; built-in logs: {', '.join(BUILTIN_LOGS)}"
        )
    res = importlib.resources.files("drmpc").joinpath("data", "pedestrians", f"{name}.txt")
    return pathlib.Path(str(res))


def stress_scenario_file(name: str) -> pathlib.Path:
    """Return the shipped file of a stress scenario (one of :data:`STRESS_SCENARIOS`).

    Raises:
        ScenarioError: ``name`` is not a stress scenario.

    """
    if name not in STRESS_SCENARIOS:
        _unknown_name(name)
    res = importlib.resources.files("drmpc").joinpath("data", "scenarios", f"{name}.yaml")
    return pathlib.Path(str(res))


def _unknown_name(name: str) -> NoReturn:
    known = (*BUILTIN_SCENARIOS, *STRESS_SCENARIOS)
    close = difflib.get_close_matches(name, known, n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    raise ScenarioError(
        f"unknown scenario {name!r}: not a built-in name and no such file; {hint}"
        f"built-in scenarios: {', '.join(known)} (or give a path to a YAML file)"
    )


# ---------------------------------------------------------------------------------------------
# Loading


def load_scenario(name_or_path: str | os.PathLike[str]) -> ScenarioSpec:
    """Load a built-in scenario by name, or a scenario YAML file.

    A built-in or stress name wins over a file of the same name in the working directory;
    write ``./paper`` to load such a file.

    Args:
        name_or_path: one of :data:`BUILTIN_SCENARIOS` or :data:`STRESS_SCENARIOS`, or the
            path of a YAML file.

    Returns:
        The validated :class:`ScenarioSpec`.

    Raises:
        ScenarioError: unknown name, missing or unreadable file, or invalid content; the
            message is one line naming the file, the field and the offending value.

    """
    text = os.fspath(name_or_path)
    if text in BUILTIN_SCENARIOS:
        return builtin_scenario(text)
    if text in STRESS_SCENARIOS:
        return _load_file(stress_scenario_file(text), text)
    file = pathlib.Path(text).expanduser()
    if file.is_file():
        return _load_file(file, text)
    if file.exists():
        raise ScenarioError(f"{text}: scenario path is not a file")
    looks_like_file = file.suffix.lower() in (".yaml", ".yml") or "/" in text or os.sep in text
    if looks_like_file:
        raise ScenarioError(f"{text}: scenario file not found")
    _unknown_name(text)


def _key(key: Any) -> str:
    """A mapping key as it can be shown in a one-line message (quoted if it needs it)."""
    text = str(key)
    if isinstance(key, str) and text.isprintable() and len(text) <= 40:
        return text
    return _show(key)


def _show(value: Any) -> str:
    """Render a value on one short line for an error message."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class _Checker:
    """Validates the parsed content of one scenario file; every failure names the field."""

    def __init__(self, label: str, folder: pathlib.Path):
        self.label = label
        self.folder = folder

    def fail(self, where: str, problem: str, value: Any = ...) -> NoReturn:
        got = "" if value is ... else f" (got {_show(value)})"
        raise ScenarioError(f"{self.label}: {where}: {problem}{got}")

    def keys(self, data: Mapping[Any, Any], allowed: tuple[str, ...], prefix: str) -> None:
        for key in data:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                self.fail(
                    f"{prefix}{_key(key)}",
                    f"unknown key{hint} (valid keys: {', '.join(allowed)})",
                )

    def finite(self, value: Any, where: str) -> None:
        """Reject ``.nan`` / ``.inf`` anywhere in the document."""
        if isinstance(value, float) and not math.isfinite(value):
            self.fail(where, "number must be finite", value)
        if isinstance(value, Mapping):
            for k, v in value.items():
                self.finite(v, f"{where}.{_key(k)}" if where else _key(k))
        elif isinstance(value, list):
            for i, v in enumerate(value):
                self.finite(v, f"{where}[{i}]")

    def number(self, value: Any, where: str, limit: float = MAX_NUMBER) -> float:
        # bool is an int in Python; `true` where a number belongs is a mistake.
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(where, "must be a number", value)
        # The range first: a 400-digit integer overflows float() and math.isfinite().
        if isinstance(value, int) and abs(value) > limit:
            self.fail(where, f"must lie in [-{limit:g}, {limit:g}]", value)
        if not math.isfinite(value):
            self.fail(where, "number must be finite", value)
        if abs(value) > limit:
            self.fail(where, f"must lie in [-{limit:g}, {limit:g}]", value)
        return float(value)

    def numbers(
        self, value: Any, where: str, n: int, what: str, limit: float = MAX_NUMBER
    ) -> tuple[float, ...]:
        if not isinstance(value, list) or len(value) != n:
            self.fail(where, f"must be {what}", value)
        return tuple(self.number(v, f"{where}[{i}]", limit) for i, v in enumerate(value))

    def points(
        self, value: Any, where: str, min_points: int, max_points: int = MAX_PATH_POINTS
    ) -> tuple[Point, ...]:
        if not isinstance(value, list):
            self.fail(where, "must be a list of [x, y] points", value)
        if len(value) < min_points:
            self.fail(where, f"needs at least {min_points} points, got {len(value)}", value)
        if len(value) > max_points:
            self.fail(where, f"may hold at most {max_points:,} points, got {len(value):,}")
        pts = []
        for i, p in enumerate(value):
            if not isinstance(p, list) or len(p) != 2:
                self.fail(f"{where}[{i}]", "point must be a pair of numbers [x, y]", p)
            x, y = (self.number(c, f"{where}[{i}][{j}]", MAX_COORDINATE) for j, c in enumerate(p))
            pts.append((x, y))
        return tuple(pts)

    def humans(self, raw: Any) -> HumansSpec:
        if raw is None:
            return HumansSpec()
        if not isinstance(raw, Mapping):
            self.fail("humans", "must be a mapping of crowd settings", raw)
        count = raw.get("count", PAPER_HUMAN_COUNT)
        if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_PEOPLE:
            self.fail("humans.count", f"must be an integer in [0, {MAX_PEOPLE}]", count)
        model = raw.get("model", "orca")
        if model not in HUMAN_MODELS:
            close = difflib.get_close_matches(str(model), HUMAN_MODELS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            self.fail(
                "humans.model", f"unknown model{hint} (one of {', '.join(HUMAN_MODELS)})", model
            )
        static = self.points(raw.get("static", []), "humans.static", 0, MAX_PEOPLE)
        replay: pathlib.Path | None = None
        offset: tuple[float, float, float] | None = None
        if model == "replay":
            if raw.get("replay") is None:
                self.fail(
                    "humans.replay", "required with model: replay (a log file or eth, hotel, zara1)"
                )
            replay = self.replay_file(raw["replay"])
        else:
            # A log next to a non-replay model would be silently ignored.
            for key in ("replay", "replay_offset"):
                if key in raw:
                    self.fail(
                        f"humans.{key}",
                        f"only used with model: replay (model is {model!r})",
                        raw[key],
                    )
        if raw.get("replay_offset") is not None:
            x, y, th = self.numbers(
                raw["replay_offset"], "humans.replay_offset", 3, "[x, y, theta]"
            )
            offset = (x, y, th)
        return HumansSpec(
            count=count, model=model, static=static, replay=replay, replay_offset=offset
        )

    def replay_file(self, value: Any) -> pathlib.Path:
        if not isinstance(value, str) or not value:
            self.fail("humans.replay", "must be a file path or a built-in log name", value)
        file = pathlib.Path(value).expanduser()
        if not file.is_absolute():
            file = self.folder / file
        if file.is_file():
            return file.resolve()
        if value in BUILTIN_LOGS:
            return builtin_log(value)
        self.fail(
            "humans.replay",
            f"file not found: {_key(str(file))} (built-in logs: {', '.join(BUILTIN_LOGS)})",
            value,
        )


def _load_file(file: pathlib.Path, label: str) -> ScenarioSpec:
    try:
        if file.stat().st_size > MAX_YAML_BYTES:
            raise ScenarioError(
                f"{label}: the file is larger than {MAX_YAML_BYTES // 1024} KiB (scenario "
                "files describe paths and crowds; a longer path belongs in fewer points)"
            )
        text = file.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError(f"{label}: cannot read scenario file: {err.strerror}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{label}: cannot read scenario file: not UTF-8 text") from None
    try:
        data = parse_yaml(text)
    except YAMLProblemError as err:
        raise ScenarioError(f"{label}: {err}") from None
    check = _Checker(label, file.resolve().parent)
    if data is None:
        check.fail("(top level)", "the file is empty; a scenario needs at least path:")
    if not isinstance(data, Mapping):
        check.fail("(top level)", "a scenario file must be a mapping of keys such as path:", data)
    check.keys(data, TOP_LEVEL_KEYS, "")
    if isinstance(data.get("humans"), Mapping):
        check.keys(data["humans"], HUMANS_KEYS, "humans.")
    check.finite(data, "")

    name = data.get("name", file.stem)
    if not isinstance(name, str) or not name.strip():
        check.fail("name", "must be a non-empty string", name)
    if "path" not in data:
        check.fail("path", "required: a list of at least 2 [x, y] points")
    points = check.points(data["path"], "path", 2)
    closed = data.get("closed", False)
    if not isinstance(closed, bool):
        check.fail("closed", "must be true or false", closed)
    pts = np.asarray(points, dtype=np.float64)
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    if not length > 1e-9:
        check.fail("path", "has zero length (all points coincide)", data["path"])
    if length > MAX_PATH_LENGTH:
        check.fail("path", f"is {length:,.0f} m long; at most {MAX_PATH_LENGTH:,.0f} m")
    width = check.number(data.get("corridor_width", PAPER_CORRIDOR_WIDTH), "corridor_width")
    if width <= 0:
        check.fail("corridor_width", "must be positive", data["corridor_width"])
    humans = check.humans(data.get("humans"))
    arena: tuple[float, float, float, float] | None = None
    if data.get("arena") is not None:
        xmin, ymin, xmax, ymax = check.numbers(
            data["arena"], "arena", 4, "[xmin, ymin, xmax, ymax]", MAX_COORDINATE
        )
        if not (xmin < xmax and ymin < ymax):
            check.fail("arena", "needs xmin < xmax and ymin < ymax", data["arena"])
        arena = (xmin, ymin, xmax, ymax)
    return ScenarioSpec(
        name=name,
        legs=(LegSpec(points, closed),),
        corridor_width=width,
        humans=humans,
        arena=arena,
        source=str(file.resolve()),
    )
