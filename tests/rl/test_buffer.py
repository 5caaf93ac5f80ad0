import io
import time

import numpy as np
import pytest
import torch

from drmpc.core.config import ObservationConfig
from drmpc.obs.builder import observation_shapes
from drmpc.rl.buffer import DEFAULT_CAPACITY, ReplayBuffer, batch_to_torch, synthetic_observations

OBS = ObservationConfig()


def one_state(rng, value=None):
    obs = {k: v[0] for k, v in synthetic_observations(OBS, 1, rng).items()}
    if value is not None:
        obs["path"][:] = value
    return obs


def fill(buf, n, rng):
    for i in range(n):
        buf.add(
            one_state(rng, float(i)),
            np.array([i, -i], dtype=np.float32),
            float(i),
            one_state(rng, float(i) + 0.5),
            terminated=(i % 2 == 0),
            executed_action=np.array([i + 0.5, 0.0], dtype=np.float32),
            cell=i % 6,
        )


def test_default_capacity_is_the_paper_run():
    assert DEFAULT_CAPACITY == 37_500
    assert ReplayBuffer(OBS).capacity == 37_500


def test_add_and_layout():
    buf = ReplayBuffer(OBS, capacity=10)
    fill(buf, 3, np.random.default_rng(0))
    assert len(buf) == 3 and buf.position == 3
    assert buf.obs["path"][2, 0, 0] == 2.0 and buf.next_obs["path"][2, 0, 0] == 2.5
    assert buf.terminated[:3].tolist() == [1.0, 0.0, 1.0]
    assert buf.cell[:3].tolist() == [0, 1, 2]
    for key, (shape, dtype) in observation_shapes(OBS).items():
        assert buf.obs[key].shape == (10, *shape) and buf.obs[key].dtype == dtype


def test_executed_action_defaults_to_action():
    buf = ReplayBuffer(OBS, capacity=2)
    rng = np.random.default_rng(0)
    buf.add(one_state(rng), np.array([0.3, 0.1]), 1.0, one_state(rng), False)
    assert buf.executed_action[0].tolist() == pytest.approx([0.3, 0.1])


def test_ring_wraparound_overwrites_the_oldest():
    buf = ReplayBuffer(OBS, capacity=3)
    fill(buf, 5, np.random.default_rng(0))
    assert len(buf) == 3 and buf.position == 2
    assert sorted(buf.reward.tolist()) == [2.0, 3.0, 4.0]
    assert buf.obs["path"][0, 0, 0] == 3.0 and buf.obs["path"][1, 0, 0] == 4.0
    batch = buf.sample(200, np.random.default_rng(1))
    assert set(batch.reward.tolist()) == {2.0, 3.0, 4.0}


def test_insert_is_constant_time_and_never_reallocates():
    buf = ReplayBuffer(OBS, capacity=20_000)
    rng = np.random.default_rng(0)
    s, a = one_state(rng), np.zeros(2, np.float32)
    pointers = {k: v.__array_interface__["data"][0] for k, v in buf.obs.items()}

    def timed(n):
        t0 = time.perf_counter()
        for _ in range(n):
            buf.add(s, a, 0.0, s, False)
        return (time.perf_counter() - t0) / n

    early = timed(500)
    for _ in range(18_000):
        buf.add(s, a, 0.0, s, False)
    late = timed(500)
    assert {k: v.__array_interface__["data"][0] for k, v in buf.obs.items()} == pointers
    assert late < 5 * early + 1e-5


def test_sample_shapes_and_dtypes():
    buf = ReplayBuffer(OBS, capacity=50)
    fill(buf, 20, np.random.default_rng(0))
    batch = buf.sample(7, np.random.default_rng(0))
    for key, (shape, dtype) in observation_shapes(OBS).items():
        assert batch.obs[key].shape == (7, *shape) and batch.obs[key].dtype == dtype
        assert batch.next_obs[key].shape == (7, *shape)
    assert batch.action.shape == (7, 2) and batch.executed_action.shape == (7, 2)
    assert batch.reward.shape == (7,) and batch.terminated.shape == (7,)
    assert batch.cell.dtype == np.int64
    # transitions stay aligned across fields
    np.testing.assert_allclose(batch.obs["path"][:, 0, 0], batch.reward)
    np.testing.assert_allclose(batch.executed_action[:, 0], batch.reward + 0.5)
    tb = batch_to_torch(batch)
    assert tb.obs["humans"].dtype == torch.float32
    assert tb.obs["human_lengths"].dtype == torch.int64
    assert tb.reward.dtype == torch.float32 and tb.cell.dtype == torch.int64


def test_seeded_sampling_is_reproducible():
    buf = ReplayBuffer(OBS, capacity=100)
    fill(buf, 100, np.random.default_rng(0))
    a = buf.sample(32, np.random.default_rng(5)).reward
    b = buf.sample(32, np.random.default_rng(5)).reward
    c = buf.sample(32, np.random.default_rng(6)).reward
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def fill_episodes(buf, episode_lengths, rng):
    """Chains where each s' is the next s, a fresh start after each episode end."""
    for length in episode_lengths:
        s = one_state(rng)
        for t in range(length):
            s2 = one_state(rng)
            buf.add(s, np.zeros(2, dtype=np.float32), float(t), s2, t == length - 1)
            s = s2


def test_checkpoint_keeps_next_states_only_where_they_are_not_the_next_transitions_state():
    buf = ReplayBuffer(OBS, capacity=10)
    # 13 transitions in a 10-slot ring: it wraps, and three episodes end in it.
    fill_episodes(buf, [4, 5, 4], np.random.default_rng(0))
    # Equal as floats but not as bits: must not be taken from the next row's s.
    nxt = (buf.position - 3) % 10
    buf.obs["path"][(nxt + 1) % 10, 0, 0] = 0.0
    buf.next_obs["path"][nxt, 0, 0] = -0.0
    state = buf.state_dict()
    stored = (~state["next_obs_shared"]).nonzero()[0].tolist()
    # Rows 3 and 8 end episodes, 2 is the newest (its s' is no one's s), and nxt differs in
    # one sign bit; every other s' is read back from the next row.
    assert stored == sorted({2, 3, 8, nxt})
    assert state["next_obs/path"].shape == (len(stored), *buf.next_obs["path"].shape[1:])
    other = ReplayBuffer(OBS, capacity=10)
    other.load_state_dict(state)
    for key in buf.obs:
        assert buf.next_obs[key].tobytes() == other.next_obs[key].tobytes(), key
        assert buf.obs[key].tobytes() == other.obs[key].tobytes(), key


def test_checkpoint_of_an_empty_buffer_and_of_the_old_layout_load():
    empty = ReplayBuffer(OBS, capacity=4)
    restored = ReplayBuffer(OBS, capacity=4)
    restored.load_state_dict(empty.state_dict())
    assert len(restored) == 0
    buf = ReplayBuffer(OBS, capacity=6)
    fill_episodes(buf, [3, 2], np.random.default_rng(1))
    # The layout before de-duplication: every row of next_obs, no mask.
    old = {k: v for k, v in buf.state_dict().items() if not k.startswith("next_obs")}
    old.update({f"next_obs/{k}": v[: len(buf)].copy() for k, v in buf.next_obs.items()})
    other = ReplayBuffer(OBS, capacity=6)
    other.load_state_dict(old)
    for key in buf.next_obs:
        np.testing.assert_array_equal(other.next_obs[key][:5], buf.next_obs[key][:5])
    bad = dict(buf.state_dict(), next_obs_shared=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="next_obs_shared"):
        ReplayBuffer(OBS, capacity=6).load_state_dict(bad)


def test_empty_buffer_refuses_to_sample():
    with pytest.raises(ValueError):
        ReplayBuffer(OBS, capacity=4).sample(1, np.random.default_rng(0))


def test_variable_human_counts_share_the_layout():
    buf = ReplayBuffer(OBS, capacity=4)
    rng = np.random.default_rng(0)
    for n in (0, 3, 6):
        s = one_state(rng)
        s["human_lengths"][:] = 0
        s["human_lengths"][:n] = OBS.history
        buf.add(s, np.zeros(2), 0.0, s, False)
    assert (buf.obs["human_lengths"][:3] > 0).sum(axis=1).tolist() == [0, 3, 6]


def test_state_dict_round_trip_plain_arrays():
    buf = ReplayBuffer(OBS, capacity=8)
    fill(buf, 11, np.random.default_rng(0))
    state = buf.state_dict()
    assert all(isinstance(v, np.ndarray) and v.dtype != object for v in state.values())
    stream = io.BytesIO()
    np.savez(stream, **state)
    stream.seek(0)
    loaded = dict(np.load(stream, allow_pickle=False))
    other = ReplayBuffer(OBS, capacity=8)
    other.load_state_dict(loaded)
    assert len(other) == len(buf) and other.position == buf.position
    x, y = buf.sample(16, np.random.default_rng(3)), other.sample(16, np.random.default_rng(3))
    for key in x.obs:
        np.testing.assert_array_equal(x.obs[key], y.obs[key])
        np.testing.assert_array_equal(x.next_obs[key], y.next_obs[key])
    np.testing.assert_array_equal(x.executed_action, y.executed_action)
    np.testing.assert_array_equal(x.terminated, y.terminated)
    with pytest.raises(ValueError):
        ReplayBuffer(OBS, capacity=9).load_state_dict(loaded)
