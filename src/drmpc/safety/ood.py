"""KNN out-of-distribution state detection (paper Section V, "OOD State Detection").

A state is in distribution (ID) when its L2-normalised latent embedding (the actor's 64-d
fused feature) has a K-th nearest neighbour among the replay buffer's embeddings closer than a
threshold: the mean distance between the embeddings of (s, s') pairs, scaled. This is the KNN
detector of Sun et al. (2022), with a flat (exact) faiss index over the buffer.

Embeddings arrive as numpy arrays; this module never imports torch, so the detector can be
used (and tested) without the learner. The caller re-embeds the buffer with the current actor
and calls :meth:`KNNOODDetector.fit` every ``refit_every`` data steps.

Squared-distance caveat: faiss's ``IndexFlatL2`` returns *squared* L2 distances, while the
threshold is a mean (non-squared) Euclidean distance. Comparing the two mixes units; for unit
vectors, ``d^2 < t`` means ``d < sqrt(t)``, a looser test than ``d < t`` whenever ``t < 1``.
The reference code compares faiss's squared K-th distance against its (halved) Euclidean
threshold. Here both sides are Euclidean by default; the reference's comparison is available
as ``OODConfig.compare_squared_distance`` for calibration against it.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import ClassVar, Literal

import faiss
import numpy as np
from numpy.typing import ArrayLike, NDArray

from drmpc.core.bounds import Bound, check_bounds, non_negative, positive
from drmpc.core.threads import MAX_THREADS

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Below this many queries faiss scans sequentially, one query per thread: a single query gains
# nothing from more threads and pays OpenMP start-up and spin-wait (measured ~2x slower with 2
# threads on 2 cores). faiss's own switch to BLAS is at 20 queries
# (faiss.cvar.distance_compute_blas_threshold).
_SMALL_QUERY = 20


@dataclass(frozen=True)
class OODConfig:
    """Parameters of the KNN OOD detector.

    Attributes:
        k: the neighbour whose distance is compared (paper: K = 100, chosen so that over 95%
            of states are ID by the end of training; ref code: 75 for the continuous task).
        refit_every: rebuild the index (re-embed the buffer) every this many data steps
            (ref: 200; the paper does not say).
        scale_start: threshold scale at the start of training (paper: 1/3).
        scale_end: threshold scale at the end of training (paper: 1); the scale moves
            linearly from ``scale_start`` to ``scale_end`` with training progress.
        threshold_mode: ``"paper"``: mean (s, s') distance times the scheduled scale;
            ``"reference"``: mean (s, s') distance divided by ``reference_divisor``, fixed
            (ref code).
        reference_divisor: divisor of the ``"reference"`` mode (ref: 2).
        compare_squared_distance: compare faiss's squared K-th distance against the
            Euclidean threshold, as the reference code does (see the module docstring).
            Off: like is compared with like.
        query_threads: faiss OpenMP threads for fewer than 20 queries (1: a single query
            cannot use more, and spare threads would only contend with the learner).
        batch_threads: faiss OpenMP threads for larger batches (0: the process's current
            OpenMP count, which is every core unless a grid worker or the user limited it).

    """

    k: int = 100
    refit_every: int = 200
    scale_start: float = 1.0 / 3.0
    scale_end: float = 1.0
    threshold_mode: Literal["paper", "reference"] = "paper"
    reference_divisor: float = 2.0
    compare_squared_distance: bool = False
    query_threads: int = 1
    batch_threads: int = 0

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "k": positive(100_000, integer=True),
        "refit_every": positive(1_000_000_000, integer=True),
        "scale_start": positive(1e3),
        "scale_end": positive(1e3),
        "reference_divisor": positive(1e3),
        "query_threads": positive(MAX_THREADS, integer=True),
        "batch_threads": non_negative(MAX_THREADS, integer=True),
    }

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.threshold_mode not in ("paper", "reference"):
            raise ValueError(f"unknown threshold_mode {self.threshold_mode!r}")

    @classmethod
    def reference(cls) -> OODConfig:
        """Return the reference implementation's settings (alternative to the paper's)."""
        return cls(k=75, threshold_mode="reference", compare_squared_distance=True)


def l2_normalise(x: ArrayLike) -> NDArray[np.float32]:
    """Row-wise L2 normalisation to float32, C-contiguous (what faiss needs).

    A zero row stays zero instead of becoming NaN.
    """
    a = np.asarray(x, dtype=np.float32)
    if a.ndim == 1:
        a = a[None]
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    return np.ascontiguousarray(a / np.maximum(norm, np.float32(1e-12)), dtype=np.float32)


class KNNOODDetector:
    """K-th-nearest-neighbour OOD detector over L2-normalised embeddings.

    Every state is OOD until the first :meth:`fit`, and whenever fewer than ``k`` states are
    stored (no K-th neighbour exists).

    Args:
        config: detector parameters (defaults: :class:`OODConfig`).
        dim: embedding size (ref: 64, the fused feature).

    """

    def __init__(self, config: OODConfig | None = None, dim: int = 64) -> None:
        self.config = config if config is not None else OODConfig()
        self.dim = dim
        self._index: faiss.IndexFlatL2 | None = None
        self._pair_distance = 0.0

    @property
    def fitted(self) -> bool:
        """Whether an index exists."""
        return self._index is not None

    @property
    def size(self) -> int:
        """Number of stored embeddings."""
        return 0 if self._index is None else int(self._index.ntotal)

    @property
    def pair_distance(self) -> float:
        """Mean Euclidean distance between normalised (s, s') embeddings at the last fit."""
        return self._pair_distance

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the index's stored vectors (float32, ``size * dim * 4``)."""
        return 0 if self._index is None else int(self._index.ntotal) * int(self._index.code_size)

    def should_refit(self, data_step: int) -> bool:
        """Whether ``data_step`` is a refit step (every ``refit_every`` data steps)."""
        return data_step % self.config.refit_every == 0

    def fit(self, embeddings: ArrayLike, next_embeddings: ArrayLike) -> None:
        """Rebuild the index and the threshold from the replay buffer's embeddings.

        Args:
            embeddings: ``(n, dim)`` embeddings of the buffer's states s.
            next_embeddings: ``(n, dim)`` embeddings of the matching next states s'.

        Raises:
            ValueError: on mismatched shapes, a wrong ``dim`` or an empty buffer.

        """
        s = l2_normalise(embeddings)
        s_next = l2_normalise(next_embeddings)
        if s.shape != s_next.shape:
            raise ValueError(f"shape mismatch: {s.shape} vs {s_next.shape}")
        if s.shape[1] != self.dim:
            raise ValueError(f"expected dim {self.dim}, got {s.shape[1]}")
        if s.shape[0] == 0:
            raise ValueError("cannot fit on an empty buffer")
        index = faiss.IndexFlatL2(self.dim)
        index.add(s)
        # float64 accumulation: the mean of tens of thousands of float32 norms.
        diff = s.astype(np.float64) - s_next.astype(np.float64)
        self._pair_distance = float(np.linalg.norm(diff, axis=1).mean())
        self._index = index

    def state_dict(self) -> dict[str, object]:
        """The fitted state as plain arrays (for resumable training checkpoints)."""
        if self._index is None:
            return {}
        vectors = faiss.rev_swig_ptr(self._index.get_xb(), self._index.ntotal * self.dim)
        return {
            "vectors": np.array(vectors, dtype=np.float32).reshape(-1, self.dim),
            "pair_distance": self._pair_distance,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore a :meth:`state_dict` (an empty dict means not fitted)."""
        if not state:
            self._index, self._pair_distance = None, 0.0
            return
        index = faiss.IndexFlatL2(self.dim)
        index.add(np.ascontiguousarray(state["vectors"], dtype=np.float32))
        self._index = index
        self._pair_distance = float(state["pair_distance"])  # type: ignore[arg-type]

    def threshold(self, progress: float) -> float:
        """Return the Euclidean distance threshold at a training progress.

        Args:
            progress: fraction of training done, clipped to [0, 1] (e.g. data step / total).

        Returns:
            ``pair_distance * scale(progress)`` (paper) or ``pair_distance / divisor``
            (reference); 0 before the first fit.

        """
        c = self.config
        if c.threshold_mode == "reference":
            return self._pair_distance / c.reference_divisor
        p = min(max(float(progress), 0.0), 1.0)
        return self._pair_distance * (c.scale_start + (c.scale_end - c.scale_start) * p)

    def kth_distance(self, queries: ArrayLike, squared: bool = False) -> FloatArray:
        """Distance from each query to its K-th nearest stored embedding.

        Args:
            queries: ``(q, dim)`` or ``(dim,)`` embeddings (normalised here).
            squared: return the squared L2 distance (faiss's native unit) instead.

        Returns:
            ``(q,)`` float64; ``inf`` when fewer than ``k`` embeddings are stored.

        """
        q = l2_normalise(queries)
        n = q.shape[0]
        if self._index is None or self._index.ntotal < self.config.k:
            return np.full(n, np.inf)
        if n == 0:
            return np.zeros(0)
        c = self.config
        threads = c.query_threads if n < _SMALL_QUERY else c.batch_threads
        with omp_threads(threads if threads > 0 else faiss.omp_get_max_threads()):
            d2, _ = self._index.search(q, c.k)
        # The expanded-norm form faiss uses for batches can round slightly below zero.
        kth2 = np.maximum(d2[:, -1].astype(np.float64), 0.0)
        return kth2 if squared else np.sqrt(kth2)

    def is_in_distribution(self, queries: ArrayLike, progress: float) -> BoolArray:
        """Whether each query state is ID (K-th neighbour distance within the threshold).

        Args:
            queries: ``(q, dim)`` or ``(dim,)`` embeddings.
            progress: training progress in [0, 1] for the threshold schedule.

        Returns:
            ``(q,)`` bool; all False before the first fit or with fewer than ``k`` states.

        """
        t = self.threshold(progress)
        if self.config.compare_squared_distance:
            return np.asarray(self.kth_distance(queries, squared=True) <= t)
        return np.asarray(self.kth_distance(queries) <= t)


@contextmanager
def omp_threads(threads: int) -> Iterator[None]:
    """Run a block with ``threads`` OpenMP threads, then restore the previous count.

    faiss and torch share one OpenMP runtime when torch is imported first (the trainer's
    order), and ``omp_set_num_threads`` sets the calling thread's count for every later
    parallel region: left set, a single-threaded K-NN query would silently make every later
    torch operation of the learner single-threaded too.

    Args:
        threads: OpenMP threads for the block (at least 1).

    """
    previous = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(threads)
    try:
        yield
    finally:
        faiss.omp_set_num_threads(previous)
