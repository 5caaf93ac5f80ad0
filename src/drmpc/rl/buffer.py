"""Replay buffer of (s, a, a_executed, cell, r, terminated, s') transitions.

Preallocated numpy arrays, one per observation key for s and one for s', written in place:
inserting a transition is O(1) and never reallocates.  The buffer stores fixed human slots
(``ObservationConfig.max_humans``) with their valid lengths, so states with different numbers
of humans share one layout (docs/interfaces.md).  Sampling returns numpy arrays;
:func:`batch_to_torch` converts a batch for the learner.  The paper's run never evicts (replay
size = data steps = 37,500); past capacity the oldest transition is overwritten.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import torch
from numpy.typing import NDArray

from drmpc.core.config import ObservationConfig
from drmpc.obs.builder import observation_shapes

ACTION_DIM = 2

#: The paper's replay size: every one of the 37,500 data steps is kept (ref).
DEFAULT_CAPACITY = 37_500


def synthetic_observations(
    config: ObservationConfig, batch: int, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Random but well-formed observations (for tests and benchmarks).

    Humans are left aligned with random valid lengths (0 = empty slot) and zeros beyond;
    MPC actions lie in [0, 1] x [-1, 1].
    """
    shapes = observation_shapes(config)
    out: dict[str, np.ndarray] = {}
    for key, (shape, dtype) in shapes.items():
        if key == "human_lengths":
            out[key] = rng.integers(0, config.history + 1, size=(batch, *shape)).astype(dtype)
        else:
            out[key] = rng.normal(0.0, 1.5, size=(batch, *shape)).astype(dtype)
    lengths = out["human_lengths"]
    valid = np.arange(config.history) < lengths[..., None]
    out["humans"] *= valid[..., None]
    mpc = out["mpc_actions"]
    mpc[..., 0] = rng.uniform(0.0, 1.0, size=mpc.shape[:-1])
    mpc[..., 1] = rng.uniform(-1.0, 1.0, size=mpc.shape[:-1])
    return out


class ReplayBatch(NamedTuple):
    """A sampled batch (numpy), leading dimension B.

    Attributes:
        obs: s, one array per observation key.
        next_obs: s'.
        action: ``(B, 2)`` the learner's action (what the critic scores): the blended DR-MPC
            action, the naive-DRL action, or the residual correction.
        executed_action: ``(B, 2)`` the action the robot executed (differs from ``action``
            after a safety override or for residual DRL).
        cell: ``(B,)`` the chosen DR-MPC cell, -1 when not applicable.
        reward: ``(B,)``.
        terminated: ``(B,)`` 1.0 for terminal transitions (no bootstrap); time-limit
            truncations are stored as 0.0 and do bootstrap.
    """

    obs: dict[str, np.ndarray]
    next_obs: dict[str, np.ndarray]
    action: NDArray[np.float32]
    executed_action: NDArray[np.float32]
    cell: NDArray[np.int64]
    reward: NDArray[np.float32]
    terminated: NDArray[np.float32]


class TorchBatch(NamedTuple):
    """:class:`ReplayBatch` as tensors (same fields)."""

    obs: dict[str, torch.Tensor]
    next_obs: dict[str, torch.Tensor]
    action: torch.Tensor
    executed_action: torch.Tensor
    cell: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor


def _obs_to_torch(
    obs: Mapping[str, np.ndarray], device: torch.device | str
) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v, device=device) for k, v in obs.items()}


def batch_to_torch(batch: ReplayBatch, device: torch.device | str = "cpu") -> TorchBatch:
    """Convert a sampled batch to tensors (float32, int64 for lengths and cells)."""
    return TorchBatch(
        obs=_obs_to_torch(batch.obs, device),
        next_obs=_obs_to_torch(batch.next_obs, device),
        action=torch.as_tensor(batch.action, device=device),
        executed_action=torch.as_tensor(batch.executed_action, device=device),
        cell=torch.as_tensor(batch.cell, device=device),
        reward=torch.as_tensor(batch.reward, device=device),
        terminated=torch.as_tensor(batch.terminated, device=device),
    )


def _scalar(value: np.ndarray) -> int:
    # Checkpoint writers may turn 0-d arrays into shape (1,) (np.ascontiguousarray does).
    return int(np.asarray(value).reshape(-1)[0])


def buffer_bytes(config: ObservationConfig, capacity: int) -> int:
    """Bytes a full :class:`ReplayBuffer` of ``capacity`` transitions holds."""
    per_obs = sum(
        int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        for shape, dtype in observation_shapes(config).values()
    )
    # obs and next_obs; action, executed action, reward, terminated (float32); cell (int64).
    return capacity * (2 * per_obs + (2 * ACTION_DIM + 2) * 4 + 8)


class ReplayBuffer:
    """Ring buffer of transitions with O(1) insertion.

    Args:
        config: the observation layout (array shapes).
        capacity: number of transitions kept (paper/ref: 37,500, i.e. never evicting).
    """

    def __init__(self, config: ObservationConfig | None = None, capacity: int = DEFAULT_CAPACITY):
        if capacity <= 0:
            raise ValueError("capacity must be positive")
        self.config = config or ObservationConfig()
        self.capacity = capacity
        self._shapes = observation_shapes(self.config)
        self.obs = {k: np.zeros((capacity, *s), dtype=d) for k, (s, d) in self._shapes.items()}
        self.next_obs = {k: np.zeros((capacity, *s), dtype=d) for k, (s, d) in self._shapes.items()}
        self.action = np.zeros((capacity, ACTION_DIM), dtype=np.float32)
        self.executed_action = np.zeros((capacity, ACTION_DIM), dtype=np.float32)
        self.cell = np.full((capacity,), -1, dtype=np.int64)
        self.reward = np.zeros((capacity,), dtype=np.float32)
        self.terminated = np.zeros((capacity,), dtype=np.float32)
        self._pos = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    @property
    def position(self) -> int:
        """Index the next transition is written to."""
        return self._pos

    def add(
        self,
        obs: Mapping[str, np.ndarray],
        action: np.ndarray,
        reward: float,
        next_obs: Mapping[str, np.ndarray],
        terminated: bool,
        executed_action: np.ndarray | None = None,
        cell: int = -1,
    ) -> int:
        """Insert one transition, overwriting the oldest when full.

        Args:
            obs: s, one unbatched array per key.
            action: the learner's action (see :class:`ReplayBatch`).
            reward: r.
            next_obs: s'.
            terminated: true terminal transition (no bootstrap); pass ``False`` for
                truncations.
            executed_action: the executed action; defaults to ``action``.
            cell: the chosen DR-MPC cell, -1 when not applicable.

        Returns:
            The index written.
        """
        i = self._pos
        for key in self._shapes:
            self.obs[key][i] = obs[key]
            self.next_obs[key][i] = next_obs[key]
        self.action[i] = action
        self.executed_action[i] = action if executed_action is None else executed_action
        self.cell[i] = cell
        self.reward[i] = reward
        self.terminated[i] = float(terminated)
        self._pos = (i + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)
        return i

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplayBatch:
        """Draw ``batch_size`` transitions uniformly with replacement.

        Args:
            batch_size: B.
            rng: the source of randomness (seeded by the caller).
        """
        if self._size == 0:
            raise ValueError("cannot sample from an empty buffer")
        idx = rng.integers(0, self._size, size=batch_size)
        return self.gather(idx)

    def gather(self, idx: np.ndarray) -> ReplayBatch:
        """The transitions at indices ``idx`` (e.g. for re-embedding the whole buffer)."""
        return ReplayBatch(
            obs={k: v[idx] for k, v in self.obs.items()},
            next_obs={k: v[idx] for k, v in self.next_obs.items()},
            action=self.action[idx],
            executed_action=self.executed_action[idx],
            cell=self.cell[idx],
            reward=self.reward[idx],
            terminated=self.terminated[idx],
        )

    def state_dict(self) -> dict[str, np.ndarray]:
        """Plain numpy arrays (filled part only) for checkpointing; ``np.savez`` friendly.

        s' of a transition is, except at episode ends and soft resets, the s of the one
        stored after it, so ``next_obs`` is kept only for the rows where it differs
        (``next_obs_shared`` marks the others).  The test is bitwise, so the round trip is
        exact whatever the rows hold.  It about halves the buffer's share of a checkpoint: at
        step 5,000 of a paper run, 67 of 5,000 s' are kept (9.4 MB of arrays become 4.9 MB).
        """
        n = self._size
        state: dict[str, np.ndarray] = {
            "capacity": np.asarray(self.capacity, dtype=np.int64),
            "position": np.asarray(self._pos, dtype=np.int64),
            "size": np.asarray(n, dtype=np.int64),
        }
        shared = self._next_obs_shared(n)
        state["next_obs_shared"] = shared
        for key in self._shapes:
            state[f"obs/{key}"] = self.obs[key][:n].copy()
            state[f"next_obs/{key}"] = self.next_obs[key][:n][~shared]
        state["action"] = self.action[:n].copy()
        state["executed_action"] = self.executed_action[:n].copy()
        state["cell"] = self.cell[:n].copy()
        state["reward"] = self.reward[:n].copy()
        state["terminated"] = self.terminated[:n].copy()
        return state

    def _next_obs_shared(self, n: int) -> np.ndarray:
        """Rows ``i < n`` whose s' equals, bit for bit, the s of row ``(i + 1) % n``."""
        shared = np.ones(n, dtype=bool)
        if n == 0:
            return shared
        for key in self._shapes:
            nxt = self.next_obs[key][:n].reshape(n, -1).view(np.uint8)
            succ = np.roll(self.obs[key][:n], -1, axis=0).reshape(n, -1).view(np.uint8)
            shared &= (nxt == succ).all(axis=1)
        return shared

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore from :meth:`state_dict`; the layout and capacity must match."""
        capacity = _scalar(state["capacity"])
        if capacity != self.capacity:
            raise ValueError(f"checkpoint capacity {capacity} != buffer capacity {self.capacity}")
        n = _scalar(state["size"])
        # Checkpoints written before the de-duplication hold every row of next_obs.
        shared = np.asarray(state.get("next_obs_shared", np.zeros(n, dtype=bool)), dtype=bool)
        if shared.shape != (n,):
            raise ValueError(f"next_obs_shared: shape {shared.shape} != {(n,)}")
        own = int(n - shared.sum())
        for key, (shape, dtype) in self._shapes.items():
            obs = np.asarray(state[f"obs/{key}"])
            if obs.shape != (n, *shape):
                raise ValueError(f"obs/{key}: shape {obs.shape} != {(n, *shape)}")
            nxt = np.asarray(state[f"next_obs/{key}"])
            if nxt.shape != (own, *shape):
                raise ValueError(f"next_obs/{key}: shape {nxt.shape} != {(own, *shape)}")
            self.obs[key][:n] = obs.astype(dtype, copy=False)
            self.next_obs[key][:n][shared] = np.roll(self.obs[key][:n], -1, axis=0)[shared]
            self.next_obs[key][:n][~shared] = nxt.astype(dtype, copy=False)
        self.action[:n] = state["action"]
        self.executed_action[:n] = state["executed_action"]
        self.cell[:n] = state["cell"]
        self.reward[:n] = state["reward"]
        self.terminated[:n] = state["terminated"]
        self._size = n
        self._pos = _scalar(state["position"])
