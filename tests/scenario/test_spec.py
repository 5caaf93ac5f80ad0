from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np
import pytest
import yaml

from drmpc.core.geometry import wrap_scalar
from drmpc.scenario.spec import (
    BUILTIN_SCENARIOS,
    HumansSpec,
    ScenarioError,
    ScenarioSpec,
    builtin_log,
    load_scenario,
)

REPO = pathlib.Path(__file__).resolve().parents[2]
EXAMPLES = sorted((REPO / "examples" / "scenarios").glob("*.yaml"))


def heading_close(a: float, b: float, tol: float = 0.03) -> bool:
    return abs(wrap_scalar(a - b)) < tol


# --- built-ins ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_builtin_loads(name: str) -> None:
    spec = load_scenario(name)
    assert spec.name == name
    assert spec.source == "builtin"
    assert spec.corridor_width == pytest.approx(3.2)
    assert spec.humans == HumansSpec(count=6, model="orca")
    arena = spec.arena_for_crowd()
    assert arena.kind == "circle"
    assert arena.center == (0.0, 0.0)
    assert arena.radius == pytest.approx(5.0)
    paths = spec.paths()
    assert len(paths) == (4 if name == "paper" else 1)
    for p in paths:
        assert np.all(np.diff(p.arclength) <= 0.2 + 1e-9)


@pytest.mark.parametrize(
    ("name", "start", "heading", "end", "length"),
    [
        ("circle-cw", (0.0, -4.0), math.pi, (0.0, -4.0), 2 * math.pi * 4),
        ("line-up", (0.0, -4.0), math.pi / 2, (0.0, 4.0), 8.0),
        ("circle-ccw", (0.0, 4.0), math.pi, (0.0, 4.0), 2 * math.pi * 4),
        ("line-down", (0.0, 4.0), -math.pi / 2, (0.0, -4.0), 8.0),
    ],
)
def test_builtin_geometry(
    name: str, start: tuple[float, float], heading: float, end: tuple[float, float], length: float
) -> None:
    (path,) = load_scenario(name).paths()
    x, y, th = path.start_pose
    assert (x, y) == pytest.approx(start, abs=1e-9)
    assert heading_close(th, heading)
    assert path.end_point == pytest.approx(end, abs=1e-9)
    assert path.length == pytest.approx(length, rel=1e-3)


def test_circles_turn_the_right_way() -> None:
    (cw,) = load_scenario("circle-cw").paths()
    (ccw,) = load_scenario("circle-ccw").paths()
    # Signed area of the closed polygon: negative for clockwise.
    for path, sign in ((cw, -1.0), (ccw, 1.0)):
        x, y = path.nodes[:, 0], path.nodes[:, 1]
        area = 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])
        assert np.sign(area) == sign
        assert abs(area) == pytest.approx(math.pi * 16, rel=1e-2)
        assert np.allclose(np.linalg.norm(path.nodes, axis=1), 4.0, atol=1e-2)


def test_paper_legs_chain_end_to_start() -> None:
    spec = load_scenario("paper")
    paths = spec.paths()
    order = [load_scenario(n).legs[0] for n in ("circle-cw", "line-up", "circle-ccw", "line-down")]
    assert list(spec.legs) == order
    for a, b in zip(paths, paths[1:] + paths[:1], strict=True):
        assert a.end_point == pytest.approx(b.start_pose[:2], abs=1e-9)


# --- files ----------------------------------------------------------------------------------


def write(tmp_path: pathlib.Path, text: str, name: str = "scen.yaml") -> pathlib.Path:
    f = tmp_path / name
    f.write_text(text)
    return f


FULL = """
name: custom
path: [[0, 0], [4, 0], [6, 2.5], [10, 2]]
closed: true
corridor_width: 2.5
humans:
  count: 3
  model: replay
  static: [[5.0, 1.0], [2, -0.5]]
  replay: logs/peds.txt
  replay_offset: [1.0, -2.0, 0.5]
arena: [-3, -4, 12, 6]
"""


def full_file(tmp_path: pathlib.Path) -> pathlib.Path:
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "peds.txt").write_text("0\t1\t0.0\t0.0\n")
    return write(tmp_path, FULL)


def test_custom_file_all_fields(tmp_path: pathlib.Path) -> None:
    f = full_file(tmp_path)
    spec = load_scenario(str(f))
    assert spec.name == "custom"
    assert spec.source == str(f.resolve())
    assert len(spec.legs) == 1
    assert spec.legs[0].points == ((0.0, 0.0), (4.0, 0.0), (6.0, 2.5), (10.0, 2.0))
    assert spec.legs[0].closed is True
    assert spec.corridor_width == 2.5
    assert spec.corridor_half_width == 1.25
    assert spec.humans.count == 3
    assert spec.humans.model == "replay"
    assert spec.humans.static == ((5.0, 1.0), (2.0, -0.5))
    assert spec.humans.static_array().shape == (2, 2)
    assert spec.humans.replay == (tmp_path / "logs" / "peds.txt").resolve()
    assert spec.humans.replay_offset == (1.0, -2.0, 0.5)
    assert spec.arena == (-3.0, -4.0, 12.0, 6.0)
    arena = spec.arena_for_crowd()
    assert arena.kind == "box"
    assert arena.bounds == (-3.0, -4.0, 12.0, 6.0)
    (path,) = spec.paths()
    assert path.closed
    assert path.end_point == pytest.approx((0.0, 0.0))


def test_custom_file_round_trips(tmp_path: pathlib.Path) -> None:
    spec = load_scenario(str(full_file(tmp_path)))
    other = tmp_path / "elsewhere"
    other.mkdir()
    copy = write(other, yaml.safe_dump(spec.to_dict()), "copy.yaml")
    again = load_scenario(str(copy))
    assert again == dataclasses.replace(spec, source=str(copy.resolve()))


def test_multi_leg_has_no_file_form() -> None:
    with pytest.raises(ValueError, match="legs"):
        load_scenario("paper").to_dict()


def test_defaults_and_arena_from_path(tmp_path: pathlib.Path) -> None:
    spec = load_scenario(str(write(tmp_path, "path: [[0, 0], [10, 2]]\n", "hall.yaml")))
    assert spec.name == "hall"
    assert spec.legs[0].closed is False
    assert spec.corridor_width == 3.2
    assert spec.humans == HumansSpec()
    assert spec.arena is None
    arena = spec.arena_for_crowd()
    assert arena.kind == "box"
    grow = 1.6 + 1.0
    assert arena.bounds == pytest.approx((-grow, -grow, 10 + grow, 2 + grow))


def test_empty_humans_block_is_the_default(tmp_path: pathlib.Path) -> None:
    spec = load_scenario(str(write(tmp_path, "path: [[0, 0], [1, 0]]\nhumans:\n")))
    assert spec.humans == HumansSpec()


def test_replay_resolves_relative_to_scenario_folder(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sub = tmp_path / "scen"
    sub.mkdir()
    (sub / "log.txt").write_text("0\t1\t0.0\t0.0\n")
    f = write(sub, "path: [[0, 0], [1, 0]]\nhumans: {model: replay, replay: log.txt}\n")
    # The working directory must not matter.
    monkeypatch.chdir(tmp_path)
    spec = load_scenario("scen/" + f.name)
    assert spec.humans.replay == (sub / "log.txt").resolve()
    assert spec.humans.replay_offset is None


@pytest.mark.parametrize("log", ["eth", "hotel", "zara1"])
def test_replay_builtin_log(tmp_path: pathlib.Path, log: str) -> None:
    f = write(tmp_path, f"path: [[0, 0], [1, 0]]\nhumans: {{model: replay, replay: {log}}}\n")
    spec = load_scenario(str(f))
    assert spec.humans.replay == builtin_log(log)
    assert spec.humans.replay is not None and spec.humans.replay.is_file()


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.name)
def test_example_files_load(example: pathlib.Path) -> None:
    spec = load_scenario(str(example))
    assert isinstance(spec, ScenarioSpec)
    assert spec.paths()[0].length > 0


def test_examples_present() -> None:
    names = {p.name for p in EXAMPLES}
    assert {"hallway-s.yaml", "static-on-path.yaml", "eth-replay.yaml"} <= names


def test_eth_example_puts_the_crowd_over_the_path() -> None:
    spec = load_scenario(str(REPO / "examples" / "scenarios" / "eth-replay.yaml"))
    assert spec.humans.replay is not None and spec.humans.replay_offset is not None
    data = np.loadtxt(spec.humans.replay)
    x0, y0, th = spec.humans.replay_offset
    c, s = math.cos(th), math.sin(th)
    xy = data[:, 2:4] @ np.array([[c, s], [-s, c]]) + (x0, y0)
    (path,) = spec.paths()
    near = [path.localise(p).distance < spec.corridor_half_width for p in xy[::5]]
    # A good share of all recorded positions fall inside the corridor.
    assert np.mean(near) > 0.25


# --- errors ---------------------------------------------------------------------------------

BAD = [
    ("path: [[0, 0], [1, 0]]\ncoridor_width: 3\n", ["coridor_width", "corridor_width"]),
    ("path: [[0, 0], [1, 0]]\nhumans: {cuont: 3}\n", ["humans.cuont", "count"]),
    ("name: x\n", ["path", "required"]),
    ("path: [[0, 0]]\n", ["path", "at least 2"]),
    ("path: [[0, 0], [1, 0, 2]]\n", ["path[1]", "[1, 0, 2]"]),
    ("path: [[0, 0], [1, 'a']]\n", ["path[1][1]", "'a'"]),
    ("path: [[0, 0], 5]\n", ["path[1]", "5"]),
    ("path: [[0, 0], [true, 1]]\n", ["path[1][0]", "True"]),
    ("path: [[0, 0], [0, 0]]\n", ["path", "zero length"]),
    ("path: [[0, 0], [.nan, 1]]\n", ["path[1][0]", "nan"]),
    ("path: [[0, 0], [1, 0]]\nhumans: {static: [[.inf, 0]]}\n", ["humans.static[0][0]", "inf"]),
    ("path: [[0, 0], [1, 0]]\ncorridor_width: .inf\n", ["corridor_width", "inf"]),
    ("path: [[0, 0], [1, 0]]\ncorridor_width: 0\n", ["corridor_width", "positive", "0"]),
    ("path: [[0, 0], [1, 0]]\ncorridor_width: -1.5\n", ["corridor_width", "-1.5"]),
    ("path: [[0, 0], [1, 0]]\ncorridor_width: wide\n", ["corridor_width", "'wide'"]),
    ("path: [[0, 0], [1, 0]]\nhumans: {count: -1}\n", ["humans.count", "-1"]),
    ("path: [[0, 0], [1, 0]]\nhumans: {count: 2.5}\n", ["humans.count", "2.5"]),
    ("path: [[0, 0], [1, 0]]\nhumans: {model: orcaa}\n", ["humans.model", "'orcaa'", "orca"]),
    ("path: [[0, 0], [1, 0]]\nhumans: {model: replay}\n", ["humans.replay", "required"]),
    (
        "path: [[0, 0], [1, 0]]\nhumans: {model: replay, replay: nope.txt}\n",
        ["humans.replay", "nope.txt", "not found"],
    ),
    (
        "path: [[0, 0], [1, 0]]\nhumans: {model: orca, replay: eth}\n",
        ["humans.replay", "model: replay"],
    ),
    (
        "path: [[0, 0], [1, 0]]\nhumans: {model: replay, replay: eth, replay_offset: [1, 2]}\n",
        ["humans.replay_offset", "[1, 2]"],
    ),
    ("path: [[0, 0], [1, 0]]\narena: [0, 0, 1]\n", ["arena", "[0, 0, 1]"]),
    ("path: [[0, 0], [1, 0]]\narena: [0, 0, -1, 1]\n", ["arena", "xmin < xmax"]),
    ("path: [[0, 0], [1, 0]]\narena: [0, 2, 1, 1]\n", ["arena", "ymin < ymax"]),
    ("path: [[0, 0], [1, 0]]\nclosed: 1\n", ["closed", "1"]),
    ("path: [[0, 0], [1, 0]]\nhumans: [1]\n", ["humans", "[1]"]),
    ("path: [[0, 0], [1, 0]]\nname: 3\n", ["name", "3"]),
    ("path: [[0, 0], [1, 0]]\npath: [[0, 0], [2, 0]]\n", ["path: duplicate key", "line 2"]),
    ("path: [[0, 0], [1, 0]]\nhumans:\n  count: 1\n  count: 2\n", ["count: duplicate", "line 4"]),
    ("path: [[0, 0], [1, 0]\n", ["not valid YAML", "line"]),
    ("- [0, 0]\n- [1, 0]\n", ["mapping"]),
    ("", ["empty"]),
]


@pytest.mark.parametrize(("text", "needles"), BAD, ids=[b[1][0] for b in BAD])
def test_errors_name_the_problem(tmp_path: pathlib.Path, text: str, needles: list[str]) -> None:
    f = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(f))
    msg = str(info.value)
    assert "\n" not in msg
    assert str(f) in msg
    for needle in needles:
        assert needle in msg


def test_missing_file() -> None:
    with pytest.raises(ScenarioError, match=r"no/such/file\.yaml: scenario file not found"):
        load_scenario("no/such/file.yaml")


def test_directory_is_not_a_scenario(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ScenarioError, match="not a file"):
        load_scenario(str(tmp_path))


def test_unknown_name_lists_builtins() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("circle-cww")
    msg = str(info.value)
    assert "'circle-cww'" in msg
    assert "did you mean 'circle-cw'" in msg
    for name in BUILTIN_SCENARIOS:
        assert name in msg


def test_scenario_error_is_a_value_error() -> None:
    assert issubclass(ScenarioError, ValueError)


def _alias_bomb(depth: int) -> str:
    lines = ["x0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for k in range(1, depth):
        refs = ", ".join([f"*a{k - 1}"] * 9)
        lines.append(f"x{k}: &a{k} [{refs}]")
    lines.append(f"path: [{', '.join([f'*a{depth - 1}'] * 9)}]")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        # 9^10 elements once expanded, from about a kilobyte: refused before it is built.
        (_alias_bomb(10), "more than 200,000 elements once its aliases are expanded"),
        ("path: [[0, 0], [1" + "0" * 400 + ", 0]]\n", "path[1][0]: must lie in [-10000, 10000]"),
        ("path: [[0, 0], [1.0e+308, 1.0e+308]]\n", "path[1][0]: must lie in [-10000, 10000]"),
        ("path: [[0, 0], [0, -1.0e+9]]\n", "path[1][1]: must lie in [-10000, 10000]"),
        ("path: [[0, 0], [9000, 0], [-9000, 1], [9000, 2]]\n", "m long; at most 20,000 m"),
        ("path: [[0, 0], [10, 0]]\nhumans: {count: 1000000000}\n", "humans.count: must be"),
        ("path: [[0, 0], [10, 0]]\ncorridor_width: 1.0e+300\n", "corridor_width: must lie in"),
        ("path: [[0, 0], [10, 0]]\narena: [0, 0, 1.0e+9, 5]\n", "arena[2]: must lie in"),
    ],
)
def test_hostile_files_are_refused_quickly_in_one_line(
    tmp_path: pathlib.Path, text: str, needle: str
) -> None:
    import time

    f = tmp_path / "hostile.yaml"
    f.write_text(text)
    t0 = time.perf_counter()
    with pytest.raises(ScenarioError) as err:
        load_scenario(str(f))
    assert time.perf_counter() - t0 < 10.0  # no expansion, no allocation: far below a hang
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_large_files_are_refused_before_parsing(tmp_path: pathlib.Path) -> None:
    f = tmp_path / "long.yaml"
    f.write_text("path: [" + ", ".join(f"[{i * 0.01:.2f}, 0]" for i in range(100_000)) + "]\n")
    with pytest.raises(ScenarioError, match="larger than 1024 KiB"):
        load_scenario(str(f))
    f.write_text("path: [" + ", ".join(f"[{i * 0.01:.2f}, 0]" for i in range(10_001)) + "]\n")
    with pytest.raises(ScenarioError, match="path: may hold at most 10,000 points, got 10,001"):
        load_scenario(str(f))


def test_a_replay_file_that_is_not_a_log_is_named_but_never_quoted(tmp_path: pathlib.Path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("root:x:0:0:root:/root:/bin/bash\n")
    f = tmp_path / "s.yaml"
    f.write_text(f"path: [[0, 0], [10, 0]]\nhumans: {{model: replay, replay: {secret}}}\n")
    spec = load_scenario(str(f))
    from drmpc.env.crowd_env import PathCrowdEnv

    with pytest.raises(ValueError) as err:
        PathCrowdEnv(scenario=spec).reset(seed=0)
    assert str(secret) in str(err.value) and "root" not in str(err.value).replace(str(secret), "")


def test_keys_and_paths_with_control_characters_stay_on_one_line(tmp_path: pathlib.Path) -> None:
    f = tmp_path / "keys.yaml"
    for text in (
        'path: [[0, 0], [1, 0]]\nhumans: {"a\\nb": 1}\n',
        '"a\\nb": 1\npath: [[0, 0], [1, 0]]\n',
        'path: [[0, 0], [1, 0]]\nhumans: {model: replay, replay: "no\\nsuch"}\n',
    ):
        f.write_text(text)
        with pytest.raises(ScenarioError) as err:
            load_scenario(str(f))
        message = str(err.value)
        assert "\n" not in message
        assert "a\\nb" in message or "no\\nsuch" in message  # shown escaped
