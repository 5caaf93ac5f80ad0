import subprocess
import sys

import numpy as np
import pytest

from drmpc.safety.ood import KNNOODDetector, OODConfig, l2_normalise

D = 64


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def cluster(rng, n, centre, spread=0.02, dims=3):
    """Latents around ``centre`` varying in only a few directions, like a visited region."""
    noise = np.zeros((n, D))
    noise[:, :dims] = rng.normal(0.0, spread, (n, dims))
    return (centre + noise).astype(np.float32)


@pytest.fixture
def fitted():
    rng = np.random.default_rng(0)
    centre = np.zeros(D)
    centre[10] = 1.0
    s = cluster(rng, 2000, centre)
    step = unit(rng.normal(size=(2000, D))) * 0.05  # (s, s') pairs 0.05 apart
    det = KNNOODDetector(OODConfig(k=20))
    det.fit(s, s + step.astype(np.float32))
    return det, centre, rng


def brute_kth(stored, queries, k):
    s, q = unit(stored.astype(np.float64)), unit(queries.astype(np.float64))
    d = np.linalg.norm(q[:, None, :] - s[None, :, :], axis=-1)
    return np.sort(d, axis=1)[:, k - 1]


def test_cluster_is_in_distribution_and_a_far_point_is_not(fitted):
    det, centre, rng = fitted
    near = cluster(rng, 5, centre)
    far = np.zeros((1, D), np.float32)
    far[0, 40] = 1.0
    assert det.is_in_distribution(near, progress=1.0).all()
    assert not det.is_in_distribution(far, progress=1.0).any()
    assert det.kth_distance(far)[0] == pytest.approx(np.sqrt(2.0), abs=1e-3)


def test_kth_distance_matches_brute_force():
    rng = np.random.default_rng(1)
    stored = rng.normal(size=(500, D)).astype(np.float32) * 3.0
    det = KNNOODDetector(OODConfig(k=7))
    det.fit(stored, stored)
    for n_queries in (1, 5, 64):  # 64 takes faiss's BLAS path, 1 and 5 the sequential one
        queries = rng.normal(size=(n_queries, D)).astype(np.float32)
        got = det.kth_distance(queries)
        assert got.shape == (n_queries,)
        assert np.allclose(got, brute_kth(stored, queries, 7), atol=1e-4)


def test_single_vector_query():
    rng = np.random.default_rng(2)
    stored = rng.normal(size=(50, D)).astype(np.float32)
    det = KNNOODDetector(OODConfig(k=3))
    det.fit(stored, stored)
    q = rng.normal(size=D).astype(np.float32)
    assert det.kth_distance(q).shape == (1,)
    assert det.kth_distance(q)[0] == pytest.approx(brute_kth(stored, q[None], 3)[0], abs=1e-4)


def test_threshold_is_the_mean_euclidean_pair_distance_on_a_schedule():
    rng = np.random.default_rng(3)
    s = rng.normal(size=(300, D)).astype(np.float32)
    s_next = rng.normal(size=(300, D)).astype(np.float32)
    det = KNNOODDetector(OODConfig(k=5))
    det.fit(s, s_next)
    mean_pair = np.linalg.norm(unit(s.astype(np.float64)) - unit(s_next), axis=1).mean()
    assert det.pair_distance == pytest.approx(mean_pair, rel=1e-6)
    assert det.threshold(0.0) == pytest.approx(mean_pair / 3.0)
    assert det.threshold(1.0) == pytest.approx(mean_pair)
    assert det.threshold(0.5) == pytest.approx(mean_pair * 2.0 / 3.0)
    assert det.threshold(-1.0) == det.threshold(0.0)
    assert det.threshold(2.0) == det.threshold(1.0)


def test_reference_threshold_mode():
    rng = np.random.default_rng(4)
    s = rng.normal(size=(100, D)).astype(np.float32)
    det = KNNOODDetector(OODConfig(k=5, threshold_mode="reference"))
    det.fit(s, s[::-1].copy())
    assert det.threshold(0.0) == det.threshold(1.0) == pytest.approx(det.pair_distance / 2.0)
    ref = OODConfig.reference()
    assert (ref.k, ref.threshold_mode, ref.compare_squared_distance) == (75, "reference", True)
    assert OODConfig().k == 100 and OODConfig().refit_every == 200


def test_everything_is_ood_before_the_first_fit():
    det = KNNOODDetector()
    q = np.ones((3, D), np.float32)
    assert not det.fitted and det.size == 0 and det.memory_bytes == 0
    assert np.all(np.isinf(det.kth_distance(q)))
    assert not det.is_in_distribution(q, 1.0).any()
    assert det.threshold(1.0) == 0.0


def test_fewer_than_k_states_is_ood():
    rng = np.random.default_rng(5)
    stored = rng.normal(size=(9, D)).astype(np.float32)
    det = KNNOODDetector(OODConfig(k=10))
    det.fit(stored, stored + 0.5)
    # Even a stored state itself has no 10th neighbour.
    assert np.all(np.isinf(det.kth_distance(stored)))
    assert not det.is_in_distribution(stored, 1.0).any()
    det.fit(np.vstack([stored, stored[:1]]), np.vstack([stored, stored[:1]]) + 0.5)
    assert np.all(np.isfinite(det.kth_distance(stored)))


def test_squared_and_euclidean_are_consistent(fitted):
    det, centre, rng = fitted
    queries = np.vstack([cluster(rng, 50, centre, spread=0.05), rng.normal(size=(10, D))])
    queries = queries.astype(np.float32)
    d = det.kth_distance(queries)
    d2 = det.kth_distance(queries, squared=True)
    assert np.allclose(d2, d**2, rtol=1e-6, atol=1e-9)
    t = det.threshold(0.5)
    # Like with like: Euclidean vs Euclidean == squared vs squared.
    assert np.array_equal(det.is_in_distribution(queries, 0.5), d2 <= t**2)
    # The reference's mixed comparison (squared vs Euclidean) is looser for t < 1.
    mixed = KNNOODDetector(OODConfig(k=20, compare_squared_distance=True))
    mixed._index, mixed._pair_distance = det._index, det.pair_distance
    assert t < 1.0
    loose = mixed.is_in_distribution(queries, 0.5)
    assert np.array_equal(loose, d <= np.sqrt(t))
    assert loose.sum() > det.is_in_distribution(queries, 0.5).sum()


def test_embeddings_are_normalised_scale_free(fitted):
    det, centre, rng = fitted
    q = cluster(rng, 10, centre)
    assert np.allclose(det.kth_distance(q), det.kth_distance(q * 37.0), atol=1e-5)
    assert np.allclose(np.linalg.norm(l2_normalise(q * 5.0), axis=1), 1.0, atol=1e-6)
    assert np.all(l2_normalise(np.zeros((1, D))) == 0.0)


def test_memory_refit_and_validation():
    rng = np.random.default_rng(6)
    det = KNNOODDetector(OODConfig(k=5))
    a = rng.normal(size=(100, D)).astype(np.float32)
    det.fit(a, a)
    assert det.size == 100 and det.memory_bytes == 100 * D * 4
    det.fit(np.vstack([a, a]), np.vstack([a, a]))
    assert det.size == 200 and det.memory_bytes == 200 * D * 4
    assert det.should_refit(0) and det.should_refit(400) and not det.should_refit(199)
    with pytest.raises(ValueError):
        det.fit(a, a[:10])
    with pytest.raises(ValueError):
        det.fit(a[:, :32], a[:, :32])
    with pytest.raises(ValueError):
        det.fit(a[:0], a[:0])
    with pytest.raises(ValueError):
        OODConfig(k=0)
    with pytest.raises(ValueError):
        OODConfig(threshold_mode="other")  # type: ignore[arg-type]


def test_module_does_not_import_torch():
    code = "import sys, drmpc.safety.ood, drmpc.safety.heuristic; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_state_dict_round_trip_gives_identical_answers():
    from drmpc.safety.ood import KNNOODDetector

    rng = np.random.default_rng(3)
    x = rng.normal(size=(300, 64)).astype(np.float32)
    d = KNNOODDetector()
    d.fit(x, x + 0.01)
    e = KNNOODDetector()
    e.load_state_dict(d.state_dict())
    q = x[:7] + 0.1
    assert np.array_equal(d.kth_distance(q), e.kth_distance(q))
    assert e.pair_distance == d.pair_distance
    empty = KNNOODDetector()
    empty.load_state_dict({})
    assert not empty.fitted


_THREADS_SCRIPT = """
import numpy as np
import torch  # first, as in the trainer: faiss's OpenMP calls then reach torch's pool

from drmpc.safety.ood import KNNOODDetector, OODConfig

rng = np.random.default_rng(0)
s = rng.normal(size=(500, 64)).astype(np.float32)
det = KNNOODDetector(OODConfig(k=20))
det.fit(s, s + 0.01)
torch.set_num_threads({threads})
# The learner's pool is up before the first query (torch sets its threads lazily).
assert torch.get_num_threads() == {threads}
det.kth_distance(s[:{n}])
print(torch.get_num_threads())
"""


# A single query runs on 1 thread and a batch on the process's count: each must leave a
# learner's count as it found it (2 threads below a single query, 1 below a batch, which
# used to switch a 1-thread grid worker to every core).
@pytest.mark.parametrize(("n_queries", "threads"), [(1, 2), (50, 1)])
def test_queries_leave_the_learners_thread_count_alone(n_queries, threads):
    # A query that left its own OpenMP count set made every later torch operation of a
    # DR-MPC w/ OOD training run single-threaded.
    script = _THREADS_SCRIPT.format(n=n_queries, threads=threads)
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == str(threads)


def test_omp_threads_applies_inside_and_restores_after_an_error():
    import faiss

    from drmpc.safety.ood import omp_threads

    before = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(2)
    try:
        with pytest.raises(RuntimeError), omp_threads(1):
            assert faiss.omp_get_max_threads() == 1
            raise RuntimeError("search failed")
        assert faiss.omp_get_max_threads() == 2
    finally:
        faiss.omp_set_num_threads(before)
