"""GaussianHMM's input forms and their validation.

The values are checked on the concatenation of all sequences at once; these tests pin that the
error still names the first offending sequence, step and dimension exactly as the rule "check
every sequence in order, NaN/inf before out-of-range" does, that the list, 3-D and hmmlearn
(X, lengths) forms give bit-identical fits, and that no form writes to or keeps the caller's
arrays.
"""

import warnings

import numpy as np
import pytest

from contacthmm.data.csv_format import MAX_ABS_VALUE
from contacthmm.errors import DataError
from contacthmm.fitting.initialization import kmeans_labels
from contacthmm.lfd import GaussianHMM
from contacthmm.lfd.hmm import SPAN_MIN_BYTES_PER_SEQUENCE, _contiguous_span, validated_observations
from contacthmm.parts.base import Batch

pytestmark = pytest.mark.filterwarnings("ignore:EM stopped at max_iter:contacthmm.fitting.em.ConvergenceWarning")


def _data(n_seq=4, T=30, D=3, seed=0):
    rng = np.random.default_rng(seed)
    mu = np.array([[0.0, 0.0, 0.0], [3.0, -2.0, 1.0]])[:, :D]
    z = np.repeat(rng.integers(2, size=(n_seq, T // 10 + 1)), 10, axis=1)[:, :T]
    return mu[z] + 0.3 * rng.standard_normal((n_seq, T, D))


def _expected_message(what, m, t, d, value):
    """The error the per-sequence rule gives for one bad value at sequence m, step t, dimension d."""
    if not np.isfinite(value):
        return f"{what} {m} has a NaN or inf value at step {t}, dimension {d}"
    return (f"{what} {m}, step {t}, dimension {d}, is {value!r}, outside the range a model can compute with "
            f"(|x| <= {MAX_ABS_VALUE:g}); rescale the data (for example to other units)")


def _forms(X):
    """The same sequences as a list of copies, list(X) views, a 3-D array and (X, lengths)."""
    n_seq, T, D = X.shape
    return {"list": ([q.copy() for q in X], None), "views": (list(X), None), "3-D": (X, None),
            "X, lengths": (X.reshape(-1, D), [T] * n_seq)}


POSITIONS = [(0, 0, 0), (0, 29, 2), (3, 0, 1), (3, 29, 2), (2, 17, 1)]  # first/last sequence, last step
VALUES = [np.nan, np.inf, -np.inf, 1e101, -1e101]


@pytest.mark.parametrize("m,t,d", POSITIONS)
@pytest.mark.parametrize("value", VALUES)
@pytest.mark.parametrize("form", ["list", "views", "3-D", "X, lengths"])
def test_fast_validation_names_the_first_bad_sequence_step_and_dimension(m, t, d, value, form):
    X = _data()
    X[m, t, d] = value
    seqs, lengths = _forms(X)[form]
    with pytest.raises(DataError) as err:
        GaussianHMM(2, random_state=0, max_iter=2).fit(seqs, lengths)
    assert str(err.value) == _expected_message("demonstration", m, t, d, float(value))
    model = GaussianHMM(2, random_state=0, max_iter=2).fit(_data())
    with pytest.raises(DataError) as err:
        model.score(seqs, lengths)
    assert str(err.value) == _expected_message("sequence", m, t, d, float(value))


@pytest.mark.parametrize("form", ["list", "views", "3-D", "X, lengths"])
def test_the_earliest_sequence_wins_and_nan_wins_inside_a_sequence(form):
    X = _data()
    X[3, 0, 0] = np.nan      # a later sequence: not reported
    X[1, 20, 2] = np.inf     # the first bad sequence; inside it NaN/inf comes before range
    X[1, 5, 1] = 1e200
    seqs, lengths = _forms(X)[form]
    with pytest.raises(DataError) as err:
        GaussianHMM(2, max_iter=1).fit(seqs, lengths)
    assert str(err.value) == _expected_message("demonstration", 1, 20, 2, np.inf)
    X[1, 20, 2] = 0.0        # only the out-of-range value left in sequence 1
    seqs, lengths = _forms(X)[form]
    with pytest.raises(DataError) as err:
        GaussianHMM(2, max_iter=1).fit(seqs, lengths)
    assert str(err.value) == _expected_message("demonstration", 1, 5, 1, 1e200)


def test_a_bad_value_before_a_bad_shape_is_reported_first():
    good, nan = np.zeros((4, 2)), np.zeros((4, 2))
    nan[2, 1] = np.nan
    with pytest.raises(DataError, match="sequence 1 has a NaN or inf value at step 2, dimension 1"):
        validated_observations([good, nan, np.zeros(3)])
    with pytest.raises(DataError, match=r"sequence 2 must be a 2-D \(T, D\) array"):
        validated_observations([good, good, np.zeros(3), nan])
    with pytest.raises(DataError, match="sequence 1 has 3 dimensions, expected 2"):
        validated_observations([good, np.zeros((4, 3)), nan])


def test_3d_array_shape_errors():
    with pytest.raises(DataError, match="no sequences given"):
        validated_observations(np.zeros((0, 5, 2)))
    with pytest.raises(DataError, match="sequence 0 is empty"):
        validated_observations(np.zeros((3, 0, 2)))
    with pytest.raises(DataError, match="sequence 0 has 2 dimensions, expected 3"):
        validated_observations(np.zeros((3, 4, 2)), n_dims=3)


def _fitted_arrays(model):
    return [model.startprob_, model.transmat_, model.means_, model.covariances_, np.array(model.history_),
            model.state_weights_, np.array([model.log_likelihood_])]


@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("T", [30, 1000])  # 1000 x 3 steps: long enough for list(X) to be used as one view
def test_every_input_form_gives_a_bit_identical_fit(normalize, T):
    X = _data(n_seq=4, T=T)
    fits = {}
    for form, (seqs, lengths) in _forms(X).items():
        m = GaussianHMM(2, normalize=normalize, random_state=3, max_iter=4, tol=0.0).fit(seqs, lengths)
        fits[form] = (m, seqs, lengths)
    ref, ref_seqs, _ = fits["list"]
    for form, (m, seqs, lengths) in fits.items():
        for a, b in zip(_fitted_arrays(m), _fitted_arrays(ref)):
            np.testing.assert_array_equal(a, b, err_msg=form)
        assert m.score(seqs, lengths) == ref.score(ref_seqs)
        gamma = ref.predict_proba(seqs, lengths)
        np.testing.assert_array_equal(gamma if lengths is not None else np.concatenate(gamma),
                                      np.concatenate(ref.predict_proba(ref_seqs)), err_msg=form)


def _all_arrays(obj, seen=None):
    """Every ndarray reachable from a fitted model's attributes (parts, scaler, ...)."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return []
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return [obj]
    if isinstance(obj, (list, tuple)):
        return [a for o in obj for a in _all_arrays(o, seen)]
    if isinstance(obj, dict):
        return [a for o in obj.values() for a in _all_arrays(o, seen)]
    if hasattr(obj, "__dict__") and type(obj).__module__.startswith("contacthmm"):
        return _all_arrays(vars(obj), seen)
    return []


@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("form", ["list", "views", "3-D", "X, lengths"])
def test_the_callers_arrays_are_neither_changed_nor_kept(normalize, form):
    X = _data(n_seq=3, T=1000)
    seqs, lengths = _forms(X)[form]
    inputs = seqs if isinstance(seqs, list) else [seqs]
    before = [a.copy() for a in inputs]
    X.flags.writeable = False  # a write anywhere would raise
    for a in inputs:
        a.flags.writeable = False
    m = GaussianHMM(2, normalize=normalize, random_state=0, max_iter=3).fit(seqs, lengths)
    m.em_step(seqs if lengths is None else np.split(seqs, np.cumsum(lengths)[:-1]))
    m.score(seqs, lengths)
    m.predict(seqs, lengths)
    m.filter_proba(list(X), dims=[0, 2])
    for a, b in zip(inputs, before):
        np.testing.assert_array_equal(a, b)
    held = _all_arrays(m)
    assert held, "the model holds its parameters in arrays"
    assert not any(np.shares_memory(h, X) for h in held)
    for a in inputs:
        assert not any(np.shares_memory(h, a) for h in held)


def test_normalize_false_uses_the_callers_memory_without_a_copy():
    X = _data(n_seq=3, T=1000)
    for seqs in (X, list(X), np.split(X.reshape(-1, 3), 3)):
        obs, lengths, owned = validated_observations(seqs)
        assert not owned and np.shares_memory(obs, X)
        np.testing.assert_array_equal(lengths, [1000] * 3)
    model = GaussianHMM(2, normalize=False, random_state=0, max_iter=2).fit(X)
    assert np.shares_memory(model._batch(list(X)).obs, X)      # no transform, no copy
    assert not np.shares_memory(GaussianHMM(2, random_state=0, max_iter=2).fit(X)._batch(X).obs, X)


def test_only_sequences_back_to_back_in_one_buffer_are_taken_as_one_view():
    X = _data(n_seq=4, T=1000)
    seqs = list(X)
    assert X[0].nbytes >= SPAN_MIN_BYTES_PER_SEQUENCE
    span = _contiguous_span(seqs)
    assert span is not None and np.shares_memory(span, X) and span.shape == (4000, 3)
    np.testing.assert_array_equal(span, X.reshape(-1, 3))
    assert _contiguous_span(seqs[1:3]) is not None                 # a run from the middle
    np.testing.assert_array_equal(_contiguous_span(seqs[1:3]), X[1:3].reshape(-1, 3))
    for not_back_to_back in ([seqs[1], seqs[0]], [seqs[0], seqs[0]], [seqs[0], seqs[2]],
                             [seqs[0], seqs[1].copy()], [X[0, ::2], X[1]]):
        assert _contiguous_span(not_back_to_back) is None
        obs, _, owned = validated_observations(not_back_to_back)
        assert owned
        np.testing.assert_array_equal(obs, np.concatenate(not_back_to_back))
    short = list(_data(n_seq=4, T=20))                             # short: concatenating is cheaper
    assert _contiguous_span(short) is None


def _clusters(n, seed=0):
    rng = np.random.default_rng(seed)
    truth = rng.integers(3, size=n)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    return centres[truth] + rng.standard_normal((n, 2)), truth


def _same_partition(a, b):
    pairs = set(zip(a.tolist(), b.tolist()))
    return len(pairs) == len(set(a.tolist())) == len(set(b.tolist()))


def test_kmeans_on_a_subset_labels_every_sample_by_the_nearest_centre():
    Y, truth = _clusters(3000)
    batch = Batch(lengths=np.array([3000]), obs=Y)
    sub = kmeans_labels(batch, 3, np.random.default_rng(1), max_samples=200)
    assert sub.shape == (3000,) and sub.dtype == np.int64
    assert _same_partition(sub, truth)
    full = kmeans_labels(batch, 3, np.random.default_rng(1))
    assert _same_partition(full, truth)
    np.testing.assert_array_equal(sub, kmeans_labels(batch, 3, np.random.default_rng(1), max_samples=200))
    # every label is its sample's nearest centre: the centres are the means of their labels here
    Z = (Y - Y.mean(0)) / Y.std(0)
    centres = np.stack([Z[sub == k].mean(0) for k in range(3)])
    d2 = ((Z[:, None, :] - centres[None]) ** 2).sum(-1)
    assert np.mean(np.argmin(d2, axis=1) == sub) == 1.0


def test_kmeans_at_or_below_the_limit_is_the_fit_on_all_samples():
    from sklearn.cluster import KMeans

    Y, _ = _clusters(500, seed=2)
    batch = Batch(lengths=np.array([500]), obs=Y)
    got = kmeans_labels(batch, 3, np.random.default_rng(5), max_samples=500)
    seed = int(np.random.default_rng(5).integers(2**31 - 1))
    Z = (Y - Y.mean(0)) / Y.std(0)
    np.testing.assert_array_equal(got, KMeans(n_clusters=3, n_init=4, random_state=seed).fit_predict(Z))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        kmeans_labels(batch, 3, np.random.default_rng(5), max_samples=100)


@pytest.mark.parametrize("m,t,d", POSITIONS)
@pytest.mark.parametrize("value", [np.nan, -np.inf, 1e101])
@pytest.mark.parametrize("form", ["list", "views", "3-D"])
@pytest.mark.parametrize("n_seq", [4, 1])          # the data in the lane layout's pass / the batch's
def test_em_step_names_the_first_bad_value_and_changes_nothing(m, t, d, value, form, n_seq):
    model = GaussianHMM(2, random_state=0, max_iter=2).fit(_data())
    before = {n: getattr(model, n).copy() for n in ("startprob_", "transmat_", "means_", "covariances_")}
    X = _data(n_seq=n_seq)
    m = min(m, n_seq - 1)
    X[m, t, d] = value
    seqs, _ = _forms(X)[form]
    with pytest.raises(DataError) as err:
        model.em_step(seqs)
    assert str(err.value) == _expected_message("sequence", m, t, d, float(value))
    for name, v in before.items():
        np.testing.assert_array_equal(getattr(model, name), v)


@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("form", ["list", "views", "3-D"])
def test_em_step_from_the_lane_layout_equals_em_step_from_the_batch(normalize, form):
    """em_step copies (and normalises) the data straight into the lane layout; the same step from
    the validated, normalised batch (the layout built from its arrays) gives the same bits."""
    from contacthmm.engine import em_stats

    X = _data(n_seq=11, T=37, seed=3)
    seqs, _ = _forms(X)[form]
    a = GaussianHMM(3, normalize=normalize, random_state=0, max_iter=3).fit(seqs)
    b = GaussianHMM.from_dict(a.to_dict())
    ll_a = a.em_step(seqs)
    batch = b._batch(seqs)
    emission = b.parts_[2]
    layout = em_stats.LaneLayout.build(*emission.density_arrays(batch)[:2], batch.lengths)
    post = b._e_step(b.parts_, batch, statistics_only=False)            # the log-space posterior
    stats = em_stats.em_statistics(b.parts_[0].log_initial(batch), b.parts_[1].log_transitions(batch),
                                   *emission.density_arrays(batch), batch.lengths, layout=layout)
    assert b._objective(b.parts_, stats, batch) == ll_a
    assert ll_a == pytest.approx(b._objective(b.parts_, post, batch), rel=1e-12)
    b._m_step(b.parts_, batch, stats)
    for name in ("startprob_", "transmat_", "means_", "covariances_"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("normalize", [False, True])
def test_a_fit_is_the_same_bits_whatever_the_form_and_the_copy_it_drops(normalize):
    """fit copies the lane layout from the caller's own arrays (dropping its concatenated or
    normalised copy first) or from its batch: the fitted models are identical."""
    X = _data(n_seq=13, T=40, seed=5)
    def fit(*args):
        return GaussianHMM(3, normalize=normalize, n_init=2, random_state=0, max_iter=6, tol=0.0).fit(*args)

    fits = {form: fit(*args) for form, args in _forms(X).items()}
    fits["Fortran-order copies (no raw source)"] = fit([np.asfortranarray(q) for q in X])
    ref = fits.pop("3-D")
    for form, m in fits.items():
        for name in ("startprob_", "transmat_", "means_", "covariances_", "state_weights_"):
            np.testing.assert_array_equal(getattr(m, name), getattr(ref, name), err_msg=f"{form}: {name}")
        assert m.history_ == ref.history_ and m.log_likelihood_ == ref.log_likelihood_, form


@pytest.mark.parametrize("T", [40, 1000])          # concatenated / read where they are
def test_em_step_on_separate_arrays_equals_em_step_on_the_3d_array(T):
    X = _data(n_seq=9, T=T, seed=6)
    a = GaussianHMM(2, random_state=0, max_iter=2).fit(X)
    b = GaussianHMM.from_dict(a.to_dict())
    assert a.em_step([q.copy() for q in X]) == b.em_step(X)
    for name in ("startprob_", "transmat_", "means_", "covariances_"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_em_step_with_more_states_than_the_lane_kernel_is_compiled_for():
    from contacthmm.engine import kernels_lanes

    K = kernels_lanes.MAX_STATES + 1
    rng = np.random.default_rng(8)
    X = rng.normal(size=(12, 30, 2))
    A = np.full((K, K), 0.1 / (K - 1)) + np.eye(K) * (0.9 - 0.1 / (K - 1))
    model = GaussianHMM.from_params(np.full(K, 1 / K), A, rng.normal(size=(K, 2)), np.tile(np.eye(2), (K, 1, 1)))
    before = model.score(X)                                  # the log-space recursion
    assert model.em_step(list(X)) == pytest.approx(before, rel=1e-12)
    assert model.score(X) > before                           # EM improved the fit
