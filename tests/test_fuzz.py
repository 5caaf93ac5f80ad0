"""Fuzz suite: every input a user or a peer can hand the package fails cleanly or works.

Property for each kind of input (scenario files, pedestrian logs, config options, checkpoints,
MCAP experience logs, learner messages): the reader either returns a valid object or raises
the package's own error type (a ``ValueError`` subclass) with a one-line message; it never
raises anything else, never hangs, and never returns non-finite numbers.

The default run uses a small budget (:data:`BUDGET` examples per property, derandomised so
that it is repeatable); ``pytest -m slow tests/test_fuzz.py`` runs every property again with
the long budget (or set ``DRMPC_FUZZ_EXAMPLES``).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drmpc.core.config_io import apply_overrides
from drmpc.core.files import CheckpointError
from drmpc.policy.checkpoint import load_policy_checkpoint
from drmpc.rl.config import ExperimentConfig, validate
from drmpc.runtime.experience_log import ExperienceLogWriter, load_transitions
from drmpc.runtime.wire import (
    PROTOCOL,
    StreamError,
    Transition,
    decode_robot_message,
    decode_weights,
    encode_transition,
)
from drmpc.scenario.spec import ScenarioError, load_scenario
from drmpc.sim.humans.pedestrians import PedestrianLogError, parse_pedestrian_log

DEFAULT_BUDGET = 40
LONG_BUDGET = 1500
BUDGET = int(os.environ.get("DRMPC_FUZZ_EXAMPLES", DEFAULT_BUDGET))
"""Examples per property: 40 in the default run, :data:`LONG_BUDGET` in the long one."""


def _budgets(test):
    """The property at :data:`BUDGET` examples, repeatable unless a long run asks for more."""
    return settings(
        max_examples=BUDGET,
        deadline=None,
        derandomize=BUDGET == DEFAULT_BUDGET,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
        database=None,
    )(test)


@pytest.mark.slow
def test_the_long_budget():
    """Every property again at :data:`LONG_BUDGET` random examples (``pytest -m slow``)."""
    env = {**os.environ, "DRMPC_FUZZ_EXAMPLES": str(LONG_BUDGET)}
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__]
    assert subprocess.run(cmd, env=env, check=False).returncode == 0


def _one_line(exc: BaseException) -> None:
    text = str(exc)
    assert text and "\n" not in text, repr(text)


numbers = st.one_of(
    st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.5, 1e308, -1e308, 1e-308, 2**63, 2**70]),
)
scalars = st.one_of(numbers, st.booleans(), st.none(), st.text(max_size=12))
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=20,
)
points = st.lists(st.lists(numbers, min_size=2, max_size=2), min_size=0, max_size=6)
scenario_docs = st.fixed_dictionaries(
    {"path": points | values},
    optional={
        "name": values,
        "closed": values,
        "corridor_width": numbers | values,
        "arena": st.lists(numbers, min_size=4, max_size=4) | values,
        "humans": st.fixed_dictionaries(
            {},
            optional={
                "count": numbers | values,
                "model": st.sampled_from(["orca", "social_force", "replay", "static", "x"]),
                "static": points | values,
                "replay": st.sampled_from(["eth", "hotel", "nope", "/etc/hostname", ""]),
                "replay_offset": st.lists(numbers, min_size=0, max_size=4),
            },
        )
        | values,
        "extra": values,
    },
)


def _check_scenario_text(tmp_path: Path, text: str) -> None:
    f = tmp_path / "fuzz.yaml"
    f.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        spec = load_scenario(str(f))
    except ScenarioError as exc:
        _one_line(exc)
        return
    for leg in spec.legs:
        assert all(math.isfinite(c) for p in leg.points for c in p)
    assert math.isfinite(spec.corridor_width) and spec.corridor_width > 0


@_budgets
@given(doc=scenario_docs)
def test_scenario_documents(tmp_path, doc):
    try:
        text = yaml.safe_dump(doc, allow_unicode=True)
    except (yaml.YAMLError, OverflowError, ValueError):
        return
    _check_scenario_text(tmp_path, text)


@_budgets
@given(text=st.text(alphabet=st.sampled_from(list("[]{}:,-&*!|>'\"#\n 0123456789.eE+path"))))
def test_scenario_raw_text(tmp_path, text):
    _check_scenario_text(tmp_path, text)


log_token = st.one_of(
    numbers.map(str), st.text(alphabet="0123456789.-+eEinfa", max_size=8), st.just("#")
)
log_rows = st.lists(st.lists(log_token, min_size=0, max_size=6), max_size=12)


@_budgets
@given(rows=log_rows)
def test_pedestrian_logs(rows):
    text = "\n".join("\t".join(r) for r in rows)
    try:
        log = parse_pedestrian_log(text, "fuzz.txt")
    except PedestrianLogError as exc:
        _one_line(exc)
        return
    assert np.all(np.isfinite(log.xy)) and log.num_rows > 0


@cache
def _option_paths() -> tuple[tuple[str, object], ...]:
    import dataclasses

    out: list[tuple[str, object]] = []

    def walk(obj, prefix):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{prefix}{f.name}.")
            else:
                out.append((f"{prefix}{f.name}", value))

    walk(ExperimentConfig(), "")
    return tuple(out)


_SKIP = object()


def _as_option(default: object, value: object) -> object:
    """What the command line hands over for a field: a value of the field's own type
    (argparse converts), so an int field gets ints, a float field floats (null only where
    the default is null), a str field strings; anything else is :data:`_SKIP`."""
    if isinstance(default, bool):
        return bool(value)
    if isinstance(value, bool) or isinstance(default, tuple):
        return _SKIP
    if isinstance(default, int):
        return value if isinstance(value, int) else _SKIP
    if isinstance(default, float) or default is None:
        if isinstance(value, int) and abs(value) < 1e300:
            return float(value)
        ok = isinstance(value, float) or (value is None and default is None)
        return value if ok else _SKIP
    if isinstance(default, str):
        return value if isinstance(value, str) else _SKIP
    return _SKIP


@_budgets
@given(
    choice=st.integers(min_value=0, max_value=10_000),
    value=st.one_of(numbers, st.booleans(), st.none(), st.text(max_size=6)),
)
def test_config_options(choice, value):
    paths = _option_paths()
    name, default = paths[choice % len(paths)]
    value = _as_option(default, value)
    if value is _SKIP:
        return
    try:
        cfg = apply_overrides(ExperimentConfig(), {name: value})
        validate(cfg)
    except ValueError as exc:
        _one_line(exc)


@cache
def _policy_bytes() -> bytes:
    import tempfile

    from drmpc.policy.config import NetworkConfig
    from drmpc.rl.agents import AgentConfig
    from drmpc.rl.trainer import TrainConfig, Trainer

    with tempfile.TemporaryDirectory() as d:
        train = TrainConfig(
            model="dr-mpc", steps=6, batch_size=4, warmup_steps=4, checkpoint_every=100,
            log_every=3, window=4, tensorboard=False, threads=1,
            scenario="examples/scenarios/empty/line-up.yaml",
        )  # fmt: skip
        cfg = ExperimentConfig(train=train, agent=AgentConfig(network=NetworkConfig.tiny()))
        final = Trainer(cfg, Path(d) / "run", progress=False).run()
        return Path(final).read_bytes()


@pytest.mark.filterwarnings("error")  # a damaged file is one line: no torch warning
@_budgets
@given(
    flips=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), min_size=1, max_size=20),
    cut=st.none() | st.floats(0, 1),
)
def test_checkpoints(tmp_path, flips, cut):
    raw = _damaged(_policy_bytes(), flips, cut)
    f = tmp_path / "fuzz.pt"
    f.write_bytes(raw)
    try:
        policy = load_policy_checkpoint(str(f))
    except CheckpointError as exc:
        _one_line(exc)
        return
    # Loaded: only possible if the flips missed the content (zip padding) and it is intact.
    for p in policy.agent.actor.parameters():
        assert torch.all(torch.isfinite(p))


@cache
def _log_bytes() -> bytes:
    import tempfile

    obs = {
        "path": np.zeros((26, 4), np.float32),
        "human_lengths": np.zeros(6, np.int64),
    }
    with tempfile.TemporaryDirectory() as d:
        buf = Path(d) / "log.mcap"
        with ExperienceLogWriter(buf, chunk_size=512) as log:
            for i in range(12):
                log.log_transition(0.25 * (i + 1), obs, [0.5, 0.0], -0.2, obs, i == 11)
        return buf.read_bytes()


def _damaged(data: bytes, flips: list[tuple[float, int]], cut: float | None) -> bytes:
    """``data`` with the bytes at the given fractions of its length XOR-ed, then cut."""
    raw = bytearray(data)
    for where, mask in flips:
        raw[int(where * (len(raw) - 1))] ^= mask
    return bytes(raw if cut is None else raw[: int(cut * len(raw))])


@_budgets
@given(
    flips=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), max_size=10),
    cut=st.none() | st.floats(0, 1),
)
def test_experience_logs(tmp_path, flips, cut):
    raw = _damaged(_log_bytes(), flips, cut)
    f = tmp_path / "fuzz.mcap"
    f.write_bytes(raw)
    try:
        transitions = load_transitions(f)
    except ValueError as exc:
        _one_line(exc)
        return
    for tr in transitions:
        assert math.isfinite(tr.reward) and np.all(np.isfinite(tr.action))


frames = st.lists(st.binary(max_size=64), min_size=0, max_size=6)
json_heads = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


@_budgets
@given(
    raw=frames, head=json_heads, kind=st.sampled_from(["transition", "sync", "bye", "weights", 3])
)
def test_learner_and_robot_messages(raw, head, kind):
    structured = dict(head) if isinstance(head, dict) else {"x": head}
    structured.update(protocol=PROTOCOL, type=kind)
    try:
        text = json.dumps(structured).encode()
    except (TypeError, ValueError):
        text = b"{}"
    for message in (raw, [text, *raw]):
        for decode in (decode_robot_message, decode_weights):
            try:
                decode(message)
            except StreamError as exc:
                _one_line(exc)


@cache
def _transition_frames() -> tuple[bytes, ...]:
    from drmpc.core.config import ObservationConfig
    from drmpc.obs.builder import observation_shapes

    obs = {
        k: np.zeros(shape, dtype)
        for k, (shape, dtype) in observation_shapes(ObservationConfig()).items()
    }
    tr = Transition(obs, np.zeros(2), -0.5, obs, False, np.array([0.5, 0.0]), cell=1)
    return tuple(encode_transition(tr, 7))


@_budgets
@given(
    key=st.sampled_from(
        ["seq", "arrays", "reward", "terminated", "cell", "outcome", "info", "type"]
    ),
    value=json_heads,
    entry=st.integers(0, 20),
    field=st.sampled_from(["name", "dtype", "shape"]),
    flips=st.lists(st.tuples(st.integers(0, 30), st.floats(0, 1), st.integers(1, 255)), max_size=6),
    drop=st.none() | st.integers(0, 20),
)
def test_transition_messages(key, value, entry, field, flips, drop):
    from drmpc.core.config import ObservationConfig
    from drmpc.obs.builder import observation_shapes

    frames = [bytearray(f) for f in _transition_frames()]
    head = json.loads(bytes(frames[0]))
    if key == "arrays" and head["arrays"]:
        head["arrays"][entry % len(head["arrays"])][field] = value
    else:
        head[key] = value
    try:
        frames[0] = bytearray(json.dumps(head).encode())
    except (TypeError, ValueError):
        return
    for i, where, mask in flips:
        f = frames[1 + i % (len(frames) - 1)]
        if f:
            f[int(where * (len(f) - 1))] ^= mask
    message = [bytes(f) for f in frames]
    if drop is not None:
        del message[1 + drop % (len(message) - 1)]
    expected = observation_shapes(ObservationConfig())
    try:
        kind, _n, tr = decode_robot_message(message, expected)
    except StreamError as exc:
        _one_line(exc)
        return
    assert kind == "transition" and tr is not None and math.isfinite(tr.reward)
