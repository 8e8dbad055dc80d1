"""Spectral-clustering initialisation (seed 000, Section III-D)."""

import itertools
import warnings

import numpy as np
import pytest

from contacthmm.fitting.initialization import initial_labels
from contacthmm.fitting.spectral_init import affinity, in_order_labels, spectral_labels
from contacthmm.parts.base import Batch

CENTRES = np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01]])  # approach / load / slide-like changes


def _blobs(rng, per, sd=5e-4, lengths=None):
    truth = np.repeat(np.arange(3), per)
    y = CENTRES[truth] + sd * rng.standard_normal((3 * per, 2))
    order = rng.permutation(3 * per)
    y, truth = y[order], truth[order]
    lengths = np.array([len(y)] if lengths is None else lengths)
    return Batch(lengths=lengths, targets=y), truth


def _agreement(labels, truth):
    return max(np.mean(np.array(p)[labels] == truth) for p in itertools.permutations(range(3)))


def test_affinity_is_the_squared_exponential_kernel():
    Z = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, -1.0]])
    W = affinity(Z)
    expected = np.exp(-0.5 * ((Z[:, None, :] - Z[None, :, :]) ** 2).sum(-1))
    np.testing.assert_allclose(W, expected, rtol=1e-12)


def test_separable_clusters_are_recovered_up_to_permutation():
    batch, truth = _blobs(np.random.default_rng(0), 60)
    labels = spectral_labels(batch, 3, np.random.default_rng(1))
    assert labels.shape == truth.shape and labels.dtype == np.int64
    assert _agreement(labels, truth) == 1.0


@pytest.mark.parametrize("offset", [0.03, 0.1])
def test_outliers_do_not_steal_a_cluster(offset, monkeypatch):
    """A few far outliers (e.g. stick-slip jumps) must not become a cluster of their own; without
    the affinity's regularisation they do (two real clusters merge)."""
    import contacthmm.fitting.spectral_init as spectral

    batch, truth = _blobs(np.random.default_rng(2), 60)
    y = batch.targets.copy()
    y[:3] += offset  # 3 samples 60-200 noise standard deviations away
    outlying = Batch(lengths=batch.lengths, targets=y)
    labels = spectral_labels(outlying, 3, np.random.default_rng(3))
    assert _agreement(labels[3:], truth[3:]) == 1.0
    monkeypatch.setattr(spectral, "SPECTRAL_REGULARIZATION", 0.0)
    labels = spectral_labels(outlying, 3, np.random.default_rng(3))
    assert _agreement(labels[3:], truth[3:]) < 0.7


def test_subsample_path_assigns_the_rest_to_the_nearest_cluster_mean():
    batch, truth = _blobs(np.random.default_rng(4), 400)
    labels = spectral_labels(batch, 3, np.random.default_rng(5), max_samples=90)
    assert _agreement(labels, truth) == 1.0


def test_same_seed_same_labels_and_the_default_init_is_spectral():
    batch, _ = _blobs(np.random.default_rng(6), 100, sd=3e-3)  # overlapping: the seed matters
    a = spectral_labels(batch, 3, np.random.default_rng(7), max_samples=150)
    b = spectral_labels(batch, 3, np.random.default_rng(7), max_samples=150)
    np.testing.assert_array_equal(a, b)
    c = initial_labels(batch, 3, "spectral", np.random.default_rng(7))
    np.testing.assert_array_equal(c, spectral_labels(batch, 3, np.random.default_rng(7)))
    from contacthmm.models.switching import SwitchingModel
    assert SwitchingModel().init == "spectral"


def test_one_mode_and_degenerate_data_do_not_crash_or_warn():
    rng = np.random.default_rng(8)
    batch, _ = _blobs(rng, 10, lengths=[12, 18])
    np.testing.assert_array_equal(spectral_labels(batch, 1, rng), np.zeros(30, dtype=np.int64))
    same = Batch(lengths=np.array([4, 6]), targets=np.full((10, 2), 0.01))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        labels = spectral_labels(same, 3, rng)
        two = Batch(lengths=np.array([10]), targets=np.repeat([[0.0, 0.0], [0.01, 0.0]], 5, axis=0))
        labels_two = spectral_labels(two, 3, rng)
    # all changes identical: every sequence split in order into 3 consecutive blocks
    np.testing.assert_array_equal(labels, in_order_labels([4, 6], 3))
    np.testing.assert_array_equal(labels, [0, 0, 1, 2, 0, 0, 1, 1, 2, 2])
    assert set(labels_two) == {0, 1, 2}


def test_gaussian_hmm_observations_are_used_without_targets():
    rng = np.random.default_rng(9)
    batch, truth = _blobs(rng, 40)
    obs_batch = Batch(lengths=batch.lengths, obs=batch.targets)
    np.testing.assert_array_equal(spectral_labels(obs_batch, 3, np.random.default_rng(0)),
                                  spectral_labels(batch, 3, np.random.default_rng(0)))


def test_bad_arguments_are_model_errors():
    from contacthmm.errors import ModelError

    batch, _ = _blobs(np.random.default_rng(10), 2)
    with pytest.raises(ModelError):
        spectral_labels(batch, 10, np.random.default_rng(0))
    with pytest.raises(ModelError):
        spectral_labels(Batch(lengths=np.array([3])), 2, np.random.default_rng(0))


def test_embedding_clusters_like_scikit_learn_spectral_clustering():
    """The Lanczos embedding gives scikit-learn's SpectralClustering labels on the same affinity."""
    from sklearn.cluster import SpectralClustering

    from contacthmm.fitting import spectral_init as spectral

    batch, truth = _blobs(np.random.default_rng(13), 80, sd=2e-3)
    Z = spectral._scaled_changes(batch)
    ours = spectral._cluster(Z, 3, np.random.default_rng(0))
    W = affinity(Z)
    W += spectral.SPECTRAL_REGULARIZATION * W.sum() / W.shape[0] ** 2
    theirs = SpectralClustering(3, affinity="precomputed", random_state=0).fit_predict(W)
    assert _agreement(ours, theirs) > 0.99


@pytest.mark.parametrize("n", [30, 400])
def test_embedding_spans_the_leading_eigenvectors_of_the_normalised_affinity(n):
    """Lanczos on the implicit products (n = 400) and the dense path (n = 30) span the K leading
    eigenvectors of the explicitly formed M = D^-1/2 (W + tau d_mean / n) D^-1/2, scaled by D^-1/2."""
    from contacthmm.fitting import spectral_init as spectral

    batch, _ = _blobs(np.random.default_rng(14), n // 3, sd=3e-3)
    W = affinity(spectral._scaled_changes(batch))
    reg = W + 0.7 * W.sum() / W.shape[0] ** 2
    d = reg.sum(axis=1)
    vals, vecs = np.linalg.eigh(reg / np.sqrt(d)[:, None] / np.sqrt(d)[None, :])
    want = vecs[:, -3:] / np.sqrt(d)[:, None]
    assert vals[-3] - vals[-4] > 1e-3  # a well-defined subspace
    got = spectral.spectral_embedding(W.copy(), 3, np.random.default_rng(0), regularization=0.7)
    # the same column space: projecting each onto the other loses nothing
    proj = want @ np.linalg.lstsq(want, got, rcond=None)[0]
    np.testing.assert_allclose(proj, got, atol=1e-10 * np.abs(got).max())


def _reference_labels(batch, n_modes, rng, max_samples):
    """Spectral clustering written out with a plain dense eigendecomposition, drawing from ``rng``
    what ``spectral_labels`` draws (the subsample, the Lanczos start vector, the k-means seed):
    the SE affinity of the standardised changes plus tau d_mean / n, the K leading eigenvectors of
    D^-1/2 (W + shift) D^-1/2 divided by sqrt(D), k-means, the rest to the nearest cluster mean."""
    from scipy.linalg import eigh
    from scipy.spatial.distance import cdist
    from sklearn.cluster import KMeans

    from contacthmm.fitting.spectral_init import SPECTRAL_REGULARIZATION

    y = np.asarray(batch.targets, float)
    keep = y.std(axis=0) > 0
    Z = (y[:, keep] - y[:, keep].mean(axis=0)) / y[:, keep].std(axis=0)
    n = len(Z)
    sub = np.sort(rng.choice(n, size=max_samples, replace=False)) if n > max_samples else np.arange(n)
    Zs = Z[sub]
    W = np.exp(-0.5 * cdist(Zs, Zs, "sqeuclidean"))
    m = len(Zs)
    W += SPECTRAL_REGULARIZATION * W.sum() / m**2
    d = W.sum(axis=1)
    M = W / np.sqrt(d)[:, None] / np.sqrt(d)[None, :]
    V = eigh(M, subset_by_index=[m - n_modes, m - 1])[1]
    rng.uniform(-1.0, 1.0, m)
    km = KMeans(n_clusters=n_modes, n_init=4, random_state=int(rng.integers(2**31 - 1)))
    sub_labels = km.fit_predict(V / np.sqrt(d)[:, None])
    if m == n:
        return sub_labels
    means = np.stack([Zs[sub_labels == k].mean(axis=0) for k in range(n_modes)])
    labels = np.argmin(cdist(Z, means, "sqeuclidean"), axis=1)
    labels[sub] = sub_labels
    return labels


@pytest.mark.parametrize("max_samples", [3000, 500])
def test_labels_equal_a_dense_eigendecomposition_reference(max_samples):
    """The paper's 15 pushes (1,500 samples): all clustered (the low-rank factor's path), and a
    subsample of 500 clustered with the rest assigned to the nearest cluster mean, give the labels
    of spectral clustering computed with a plain dense eigendecomposition, up to a permutation."""
    from contacthmm.models.design import Design
    from contacthmm.sim import push_dataset

    data = push_dataset(0, masses=(0.1, 1.1, 2.1), positions=(0.05, 0.15, 0.25, 0.35, 0.45), n_steps=100)
    batch = Design.from_trajectories(data, features="box-hand, desired-hand, mass").batch(data)
    ours = spectral_labels(batch, 3, np.random.default_rng(0), max_samples=max_samples)
    reference = _reference_labels(batch, 3, np.random.default_rng(0), max_samples)
    assert len(np.unique(ours)) == 3
    assert _agreement(ours, reference) == 1.0


def test_distinct_row_count_matches_numpy_unique():
    from contacthmm.fitting.spectral_init import _has_distinct_rows

    rng = np.random.default_rng(3)
    for _ in range(200):
        Z = rng.integers(0, 3, size=(rng.integers(1, 12), rng.integers(1, 3))).astype(float)
        n_distinct = len(np.unique(Z, axis=0))
        for k in range(1, 8):
            assert _has_distinct_rows(Z, k) == (n_distinct >= k)


def _push_changes():
    from contacthmm.fitting import spectral_init as spectral
    from contacthmm.models.design import Design
    from contacthmm.sim import push_dataset

    data = push_dataset(0, masses=(0.1, 1.1, 2.1), positions=(0.05, 0.15, 0.25, 0.35, 0.45), n_steps=100)
    batch = Design.from_trajectories(data, features="box-hand, desired-hand, mass").batch(data)
    return batch, spectral._scaled_changes(batch)


def test_affinity_factor_is_within_its_residual_trace_of_the_affinity():
    """W - L^T L is positive semi-definite with trace <= tolerance n, so every entry is within that
    too; a looser tolerance gives a smaller rank; low-dimensional changes give a low rank."""
    from contacthmm.fitting.spectral_init import affinity_factor

    rng = np.random.default_rng(15)
    Z = np.vstack([rng.standard_normal((600, 2)), [[9.0, 0.0], [0.0, -8.0]]])  # two far outliers
    n = len(Z)
    W = affinity(Z)
    ranks = []
    for tol in (1e-6, 1e-13):
        L = affinity_factor(Z, tolerance=tol, max_rank=n)
        R = W - L.T @ L
        slack = 1e-13  # rounding of the explicit product
        assert np.trace(R) <= tol * n + slack
        assert np.linalg.eigvalsh(R).min() >= -slack
        assert np.abs(R).max() <= tol * n + slack
        ranks.append(L.shape[0])
    assert ranks[0] < ranks[1] < n / 3


def test_affinity_factor_gives_up_above_its_rank_limit():
    """Six-dimensional noise has an almost full-rank SE affinity: the factor is abandoned (None)
    at max_rank, and the default limit sends such data to the exact path."""
    from contacthmm.fitting.spectral_init import affinity_factor

    Z = np.random.default_rng(16).standard_normal((400, 6))
    assert affinity_factor(Z, max_rank=50) is None
    assert affinity_factor(Z) is None
    L = affinity_factor(Z, max_rank=400)
    assert L is not None and L.shape[0] > 300


@pytest.mark.parametrize("regularization", [0.0, 0.7])
def test_low_rank_embedding_spans_the_leading_eigenvectors_of_the_normalised_affinity(regularization):
    """On the factor of the 15 pushes' affinity, the low-rank embedding spans the K leading
    eigenvectors of the explicitly formed M = D^-1/2 (W + tau d_mean / n) D^-1/2 of the full W,
    scaled by D^-1/2 (the factor's error is ~1e-13 of W's trace)."""
    from contacthmm.fitting.spectral_init import affinity_factor, low_rank_embedding

    _, Z = _push_changes()
    W = affinity(Z)
    n = len(W)
    reg = W + regularization * W.sum() / n**2
    d = reg.sum(axis=1)
    vals, vecs = np.linalg.eigh(reg / np.sqrt(d)[:, None] / np.sqrt(d)[None, :])
    want = vecs[:, -3:] / np.sqrt(d)[:, None]
    assert vals[-3] - vals[-4] > 1e-2
    L = affinity_factor(Z)
    assert L.shape[0] < n / 8
    got = low_rank_embedding(L, 3, regularization=regularization)
    proj = want @ np.linalg.lstsq(want, got, rcond=None)[0]
    np.testing.assert_allclose(proj, got, atol=1e-10 * np.abs(got).max())
    # unit eigenvectors, scaled row-wise by D^-1/2: the columns of got * sqrt(d) are orthonormal
    U = got * np.sqrt(d)[:, None]
    np.testing.assert_allclose(U.T @ U, np.eye(3), atol=1e-10)


def test_low_rank_and_exact_paths_give_the_same_labels(monkeypatch):
    """The 15 pushes take the low-rank path; forcing the exact (Lanczos) path gives the same
    labels, so both draw the same k-means seed from the generator."""
    from contacthmm.fitting import spectral_init as spectral

    batch, _ = _push_changes()
    used = []
    factor = spectral.affinity_factor
    monkeypatch.setattr(spectral, "affinity_factor", lambda Z: used.append(factor(Z)) or used[-1])
    low_rank = spectral_labels(batch, 3, np.random.default_rng(0))
    assert used[-1] is not None
    monkeypatch.setattr(spectral, "SPECTRAL_LOW_RANK_MAX_RANK_FACTOR", 0.0)
    exact = spectral_labels(batch, 3, np.random.default_rng(0))
    assert used[-1] is None
    np.testing.assert_array_equal(low_rank, exact)


def test_low_rank_embedding_declines_an_undetermined_subspace():
    """Four equal clusters of duplicates at the corners of a square: W has rank 4 and the
    normalised affinity the eigenvalues 1, lambda, lambda, mu.  K = 2 would split the double
    eigenvalue (gap 0): declined (None); K = 3 (gap lambda - mu) is the exact embedding; K = 5
    needs six eigenpairs, more than the rank-4 factor's B (5 rows) has: declined."""
    from contacthmm.fitting.spectral_init import affinity_factor, low_rank_embedding

    Z = np.repeat([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]], 30, axis=0)
    L = affinity_factor(Z)
    assert L.shape[0] == 4
    assert low_rank_embedding(L, 2, 1.0) is None
    E = low_rank_embedding(L, 3, 1.0)
    W = affinity(Z) + Z.shape[0] ** -2 * affinity(Z).sum()
    d = W.sum(axis=1)
    vals, vecs = np.linalg.eigh(W / np.sqrt(d)[:, None] / np.sqrt(d)[None, :])
    want = vecs[:, -3:] / np.sqrt(d)[:, None]
    proj = want @ np.linalg.lstsq(want, E, rcond=None)[0]
    np.testing.assert_allclose(proj, E, atol=1e-10 * np.abs(E).max())
    assert low_rank_embedding(L, 5, 1.0) is None


def test_near_duplicate_changes_take_the_exact_path(monkeypatch):
    """Three distinct changes of which two differ by 1e-9 (scaled): the factor stops at rank 2 < K
    = 3, and the labels are those of the exact path."""
    from contacthmm.fitting import spectral_init as spectral

    y = np.repeat([[0.0, 0.0], [1.0, 1.0]], 60, axis=0)
    y[0] += 1e-9
    batch = Batch(lengths=np.array([120]), targets=y)
    assert spectral.affinity_factor(spectral._scaled_changes(batch)).shape[0] == 2
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        labels = spectral_labels(batch, 3, np.random.default_rng(0))
    monkeypatch.setattr(spectral, "SPECTRAL_LOW_RANK_MAX_RANK_FACTOR", 0.0)
    np.testing.assert_array_equal(labels, spectral_labels(batch, 3, np.random.default_rng(0)))
