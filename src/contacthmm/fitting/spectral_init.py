"""Spectral clustering of the state changes: the initial mode assignments (Kroemer & Peters 2017, III-D).

Every sample y_t = s_t+1 - s_t (the emission targets, or the plain observations of a Gaussian
HMM) is scaled by the per-dimension standard deviation sd_d of the data; the affinity of two
samples is the squared-exponential kernel with those length scales,

    W(y, y') = exp(-1/2 sum_d ((y_d - y'_d) / sd_d)^2),

clustered as scikit-learn's ``SpectralClustering(affinity="precomputed")`` does (k-means on
the leading eigenvectors of the normalised affinity, :func:`spectral_embedding`), after adding
the constant tau d_mean / n to every affinity (regularised spectral clustering, see
``SPECTRAL_REGULARIZATION``; d_mean is the mean row sum of W).  The clusters are the initial
modes.

Two ways to the same eigenvectors: the SE affinity of low-dimensional changes has few
significant eigenvalues, so W is first factored as L^T L by pivoted Cholesky
(:func:`affinity_factor`, r columns of W to a residual trace of ``SPECTRAL_LOW_RANK_TOLERANCE``
n) and the embedding is read off an (r + 1) x (r + 1) eigenproblem
(:func:`low_rank_embedding`); when the rank would exceed
``SPECTRAL_LOW_RANK_MAX_RANK_FACTOR`` sqrt(n), or the K-th eigenvalue is not separated from the
next (``SPECTRAL_LOW_RANK_MIN_EIGENGAP``), W is formed (:func:`affinity`) and its
eigenvectors computed by Lanczos iterations (:func:`spectral_embedding`).  Both give the labels
of the full matrix: the embeddings agree to ~1e-13, and both paths draw the same numbers from
``rng``.

Large data: the affinity matrix is n x n, so at most ``max_samples`` samples (a random subset
drawn from ``rng``) are clustered; every other sample gets the cluster whose mean (in the scaled
space) is nearest.

Degenerate data (fewer distinct changes than modes, e.g. all identical): each sequence's steps
are split in order into ``n_modes`` consecutive blocks (a left-to-right start such as approach,
load, slide), without warnings.
"""

from __future__ import annotations

import warnings

import numpy as np

from contacthmm.errors import ModelError
from contacthmm.parts.base import Batch

#: Most samples whose pairwise affinity is computed (memory and time grow as n^2 and ~n^2).
SPECTRAL_MAX_SAMPLES = 3000

#: Regularisation tau of the affinity, as a multiple of its mean degree: W + (tau d_mean / n)
#: 1 1^T ("regularised spectral clustering", Amini et al. 2013, Ann. Stat.; Qin & Rohe 2013,
#: who suggest tau = the mean degree, i.e. 1 here).  Without it, a few outlying state changes
#: (a stick-slip jump) whose SE affinity underflows form tiny near-disconnected components,
#: which the Laplacian's leading eigenvectors pick as clusters, merging two real modes: on
#: simulated pushes the adjusted Rand index against the true modes rose from 0.48 to 0.97.
SPECTRAL_REGULARIZATION = 1.0

#: Accuracy of the low-rank affinity: the pivoted Cholesky factorisation W ~= L^T L stops once
#: the trace of the residual R = W - L^T L is at most this times n (the trace of W).  R is
#: positive semi-definite, so its trace also bounds its spectral norm and every |R_ij|.  Below
#: ~1e-14 the running residual diagonal (1 - sum_k L_ki^2, rounded) stops being meaningful; at
#: 1e-13 the embedding of the paper's 15 pushes spans the exact eigenvectors to ~1e-13
#: (relative), so k-means gives the labels of the full matrix (a test pins them).
SPECTRAL_LOW_RANK_TOLERANCE = 1e-13

#: Largest rank of the low-rank path, as a multiple of sqrt(n) (n clustered samples).  The
#: factor and its embedding cost ~n r^2, the exact path (forming W, ~21 Lanczos products) ~n^2,
#: so they break even at r ~ c sqrt(n); measured A/B on the simulated pushes, c ~ 7-8 (600 and
#: 3,000 samples, ranks 107 and 146: the low-rank path 3.5x and 7x faster).  At 6 sqrt(n) (147
#: at 600 samples, 329 at 3,000) the pushes' ranks (2.6-4.7 sqrt(n)) stay below the limit, and
#: data whose factor would exceed it (many dimensions, little structure at the SE length scale)
#: lose at most ~(6/7.5)^2 ~ 2/3 of an exact computation before the exact path takes over.
SPECTRAL_LOW_RANK_MAX_RANK_FACTOR = 6.0

#: Smallest gap lambda_K - lambda_K+1 between the K-th and (K+1)-th eigenvalues of the
#: factor's normalised affinity (the largest is 1) for which the low-rank embedding is used.
#: The factor perturbs M by ~1e-13, which turns the K leading eigenvectors by about that over
#: the gap (Davis & Kahan): below 1e-6 (or with fewer than K + 1 factor rows) the exact path
#: computes them instead.  The replication's 424 spectral starts have gaps >= 3e-5.
SPECTRAL_LOW_RANK_MIN_EIGENGAP = 1e-6


def _scaled_changes(batch: Batch) -> np.ndarray:
    y = batch.targets if batch.targets is not None else batch.obs
    if y is None:
        raise ModelError("spectral initialisation needs the state changes (emission targets) of the data")
    y = np.asarray(y, float)
    if y.ndim == 1:
        y = y[:, None]
    sd = y.std(axis=0)
    keep = sd > 0  # a constant dimension carries no information about the mode
    return (y[:, keep] - y[:, keep].mean(axis=0)) / sd[keep]


def in_order_labels(lengths, n_modes: int) -> np.ndarray:
    """Split every sequence in order into ``n_modes`` consecutive blocks; (T_total,) labels.

    Step u of a sequence of T steps gets label floor(n_modes u / T).
    """
    out = []
    for T in np.asarray(lengths, dtype=np.int64):
        out.append((n_modes * np.arange(T)) // T)
    return np.concatenate(out).astype(np.int64)


def _has_distinct_rows(Z: np.ndarray, k: int) -> bool:
    """Whether Z (n, D) has at least k distinct rows: k passes over Z instead of sorting its rows
    (``len(np.unique(Z, axis=0)) >= k``)."""
    differs = np.ones(len(Z), dtype=bool)  # rows unlike every distinct row found so far
    for _ in range(int(k)):
        i = int(np.argmax(differs))
        if not differs[i]:
            return False
        differs &= np.any(Z != Z[i], axis=1)
    return True


def affinity(Z: np.ndarray) -> np.ndarray:
    """Squared-exponential affinity exp(-|z - z'|^2 / 2) of scaled samples Z (n, D), (n, n).

    The exponent -|z_i - z_j|^2 / 2 = z_i . z_j - |z_i|^2 / 2 - |z_j|^2 / 2 is one matrix
    product of the augmented rows [z_i, -|z_i|^2 / 2, 1] and [z_j, 1, -|z_j|^2 / 2]; then two
    passes in place (clip, exp): one n x n array (72 MB at 3,000 samples) and three passes over
    it instead of seven.
    """
    Z = np.asarray(Z, dtype=float)
    n = Z.shape[0]
    h = -0.5 * np.einsum("ij,ij->i", Z, Z)
    one = np.ones(n)
    W = np.column_stack([Z, h, one]) @ np.column_stack([Z, one, h]).T
    np.minimum(W, 0.0, out=W)  # rounding can make |z - z|^2 slightly negative
    return np.exp(W, out=W)


def affinity_factor(Z: np.ndarray, tolerance: float = SPECTRAL_LOW_RANK_TOLERANCE,
                    max_rank: int | None = None) -> np.ndarray | None:
    """A low-rank factor L (r, n) of the affinity, W ~= L^T L, by pivoted Cholesky; or None.

    Greedy diagonal pivoting (the partial Cholesky decomposition of Harbrecht, Peters &
    Schneider 2012, Appl. Numer. Math.): step k takes the sample p with the largest residual
    variance R_pp = 1 - sum_j<k L_jp^2, computes column p of W (n exponentials) and

        L_k = (W_:p - L_<k^T L_<k,p) / sqrt(R_pp),

    until trace(R) = sum_i R_ii <= ``tolerance`` n.  Only r columns of W are computed: the SE
    affinity of low-dimensional changes has few significant eigenvalues (rank ~130 for the 1,500
    two-dimensional changes of the paper's 15 pushes), so this costs ~n r^2 / 2 operations
    instead of the n^2 of forming W.

    Parameters
    ----------
    Z : array (n, D)
        Scaled samples (``_scaled_changes``).
    tolerance : float
        Residual trace allowed per sample (:data:`SPECTRAL_LOW_RANK_TOLERANCE`).
    max_rank : int, optional
        Give up (return None) when the factor would need more rows than this; default
        ``SPECTRAL_LOW_RANK_MAX_RANK_FACTOR`` sqrt(n).

    Returns
    -------
    L : array (r, n) or None
    """
    from scipy.linalg.blas import dgemv

    Z = np.asarray(Z, dtype=float)
    n = Z.shape[0]
    if max_rank is None:
        max_rank = int(SPECTRAL_LOW_RANK_MAX_RANK_FACTOR * np.sqrt(n))
    max_rank = min(int(max_rank), n)
    # column p of W as in ``affinity``: the exponent z_i . z_p - |z_i|^2 / 2 - |z_p|^2 / 2 is the
    # product of the rows [z_i, -|z_i|^2 / 2, 1] with [z_p, 1, -|z_p|^2 / 2]
    h = -0.5 * np.einsum("ij,ij->i", Z, Z)
    one = np.ones(n)
    rows = np.column_stack([Z, h, one])
    pivots = np.column_stack([Z, one, h])
    L = np.empty((max_rank, n))  # pages are touched only as rows are filled
    residual = np.ones(n)  # diag(W - L^T L): W_ii = 1
    budget = float(tolerance) * n
    e = np.empty(n)
    for k in range(max_rank + 1):
        if residual.sum() <= budget:
            return L[:k]
        if k == max_rank:
            return None
        p = int(np.argmax(residual))
        np.dot(rows, pivots[p], out=e)
        np.minimum(e, 0.0, out=e)  # rounding can make |z - z|^2 slightly negative
        row = np.exp(e, out=L[k])
        if k:  # row -= L_<k^T L_<k,p in place (L[:k].T is Fortran-ordered: no copy)
            dgemv(-1.0, L[:k].T, L[:k, p], beta=1.0, y=row, overwrite_y=True)
        row *= 1.0 / np.sqrt(residual[p])
        np.multiply(row, row, out=e)
        residual -= e
        residual[p] = 0.0  # exactly: the pivot is now interpolated
    return None  # not reached: the loop returns at k == max_rank


def low_rank_embedding(L: np.ndarray, n_modes: int, regularization: float = 0.0) -> np.ndarray | None:
    """The spectral embedding (n, K) of the affinity W = L^T L (``spectral_embedding``'s, exactly).

    With degrees d = L^T (L 1) + n shift, s = d^-1/2 and the (r + 1, n) matrix
    B = [L; sqrt(shift) 1^T] diag(s), the normalised regularised affinity is M = B^T B, so its
    K leading eigenvectors are u_k = B^T v_k / sqrt(lambda_k) for the K leading eigenpairs
    (lambda_k, v_k) of the small Gram matrix G = B B^T ((r + 1) x (r + 1)): about n r^2
    operations in one BLAS product, and no n x n array.  The embedding is u_k / sqrt(d), as in
    :func:`spectral_embedding`.

    Returns None when the K leading eigenvectors are not well determined by the factor: fewer
    than K rows (B fewer than K + 1), or lambda_K - lambda_K+1 < ``SPECTRAL_LOW_RANK_MIN_EIGENGAP``.
    """
    from scipy.linalg import eigh

    L = np.asarray(L, dtype=float)
    n = L.shape[1]
    d = L.T @ L.sum(axis=1)
    shift = float(regularization) * d.sum() / n**2
    d += n * shift
    s = 1.0 / np.sqrt(d)
    B = np.empty((L.shape[0] + 1, n))
    np.multiply(L, s, out=B[:-1])
    np.multiply(np.sqrt(shift), s, out=B[-1])
    r1 = B.shape[0]
    if r1 < n_modes + 1:
        return None
    vals, vecs = eigh(B @ B.T, subset_by_index=[r1 - n_modes - 1, r1 - 1])  # ascending
    if vals[1] - vals[0] < SPECTRAL_LOW_RANK_MIN_EIGENGAP:
        return None
    U = B.T @ vecs[:, 1:]  # in eigsh's ascending order
    U /= np.sqrt(vals[1:])
    return U * s[:, None]


def spectral_labels(batch: Batch, n_modes: int, rng: np.random.Generator,
                    max_samples: int = SPECTRAL_MAX_SAMPLES) -> np.ndarray:
    """Initial mode of every step by spectral clustering of the state changes.

    Parameters
    ----------
    batch : Batch
        Uses ``batch.targets`` (T_total, Dy) (or ``batch.obs`` when there are no targets).
    n_modes : int
        Number of clusters K.
    rng : numpy Generator
        Draws the subsample and the clustering's seed: the same generator state gives the same
        labels.
    max_samples : int
        Largest number of samples clustered directly; the rest go to the nearest cluster mean.

    Returns
    -------
    labels : int array (T_total,)
        Values in 0..K-1.
    """
    n_modes = int(n_modes)
    if n_modes < 1:
        raise ModelError(f"n_modes must be a positive integer, got {n_modes}")
    if int(max_samples) < n_modes:
        raise ModelError(f"max_samples ({max_samples}) must be at least the number of modes ({n_modes})")
    Z = _scaled_changes(batch)
    n = Z.shape[0]
    if n_modes == 1:
        return np.zeros(n, dtype=np.int64)
    if n < n_modes:
        raise ModelError(f"{n} samples cannot initialise {n_modes} modes: use fewer modes or more data")
    if Z.shape[1] == 0 or not _has_distinct_rows(Z, n_modes):
        return in_order_labels(batch.lengths, n_modes)

    sub = np.sort(rng.choice(n, size=int(max_samples), replace=False)) if n > max_samples else np.arange(n)
    Zs = Z[sub]
    if len(sub) < n and not _has_distinct_rows(Zs, n_modes):
        return in_order_labels(batch.lengths, n_modes)
    from contacthmm.engine.threads import single_thread_blas

    with single_thread_blas(None):  # see there: threads only slow these products down
        sub_labels = _cluster(Zs, n_modes, rng)
    if len(sub) == n:
        return sub_labels
    present = np.unique(sub_labels)
    means = np.stack([Zs[sub_labels == k].mean(axis=0) for k in present])
    d2 = np.sum(Z * Z, axis=1)[:, None] - 2.0 * Z @ means.T + np.sum(means * means, axis=1)[None, :]
    labels = present[np.argmin(d2, axis=1)].astype(np.int64)
    labels[sub] = sub_labels  # the clustered samples keep their own cluster
    return labels


def spectral_embedding(W: np.ndarray, n_modes: int, rng: np.random.Generator,
                       regularization: float = 0.0) -> np.ndarray:
    """The spectral embedding of the regularised affinity W + shift 1 1^T, (n, K).

    shift = ``regularization`` d_mean / n, d_mean the mean row sum of W (see
    ``SPECTRAL_REGULARIZATION``).

    The K leading eigenvectors V of the normalised affinity M = D^-1/2 (W + shift 1 1^T) D^-1/2
    (D the degrees, d_i = sum_j W_ij + n shift), divided row-wise by sqrt(D): the embedding
    scikit-learn's ``SpectralClustering`` clusters.  Computed with Lanczos iterations (ARPACK)
    on matrix-vector products M x = s * (W (s * x)) + shift s (s . x), s = D^-1/2, so M is never
    formed and every product reads only W's lower triangle (BLAS ``dsymv``): no factorisation of
    the n x n Laplacian (which costs more than the rest of the fit for a few thousand samples),
    and half the memory traffic of a full product, which bounds its speed.  Small matrices
    (n <= max(3 K, 50)) use a dense eigendecomposition of M.  ``W`` (symmetric; the products
    read its lower triangle) may be overwritten.
    """
    from scipy.linalg.blas import dsymv
    from scipy.sparse.linalg import ArpackNoConvergence, LinearOperator, eigsh

    W = np.ascontiguousarray(W, dtype=float)  # so that W.T is a Fortran-ordered view for dsymv
    n = W.shape[0]
    d = W.sum(axis=1)
    shift = float(regularization) * d.sum() / n**2
    d += n * shift
    s = 1.0 / np.sqrt(d)

    def dense():
        M = np.add(W, shift, out=W)  # in place: W is not needed afterwards
        M *= s[:, None]
        M *= s[None, :]
        return np.linalg.eigh(M)[1][:, -n_modes:]

    if n <= _dense_max_samples(n_modes):
        return dense() * s[:, None]
    upper = W.T  # W's lower triangle as the upper triangle of a Fortran-ordered view (no copy)

    def matvec(x):
        sx = s * np.ravel(x)
        y = dsymv(1.0, upper, sx, lower=0)
        y += shift * sx.sum()
        y *= s
        return y

    try:
        V = eigsh(LinearOperator((n, n), matvec=matvec, dtype=float), k=n_modes, which="LA",
                  v0=rng.uniform(-1.0, 1.0, n))[1]
    except ArpackNoConvergence:
        V = dense()
    return V * s[:, None]


def _dense_max_samples(n_modes: int) -> int:
    """Up to this many samples the embedding is a dense eigendecomposition of M."""
    return max(3 * int(n_modes), 50)


def _cluster(Z: np.ndarray, n_modes: int, rng: np.random.Generator) -> np.ndarray:
    from sklearn.cluster import KMeans

    n = Z.shape[0]
    factor = None if n <= _dense_max_samples(n_modes) else affinity_factor(Z)
    E = None if factor is None else low_rank_embedding(factor, n_modes, regularization=SPECTRAL_REGULARIZATION)
    if E is None:
        E = spectral_embedding(affinity(Z), n_modes, rng, regularization=SPECTRAL_REGULARIZATION)
    else:
        # the exact path's Lanczos start vector, drawn all the same: the k-means seed below, and so
        # the labels, must not depend on which path computed the embedding
        rng.uniform(-1.0, 1.0, n)
    km = KMeans(n_clusters=n_modes, n_init=4, random_state=int(rng.integers(2**31 - 1)))
    with warnings.catch_warnings():
        # near-duplicate embedding rows can leave k-means with fewer distinct centres; the
        # labels are still a valid start for EM (the caller checks the data are not degenerate)
        warnings.filterwarnings("ignore", category=UserWarning)
        from sklearn.exceptions import ConvergenceWarning
        warnings.filterwarnings("ignore", category=ConvergenceWarning)
        return km.fit_predict(E).astype(np.int64)
