"""The same numbers as hmmlearn itself: a fitted model of ours, copied into hmmlearn's
``GaussianHMM`` of the same covariance type, gives hmmlearn's scores, criteria, posteriors and
paths (hmmlearn's own tests run on our model in ``test_hmmlearn_own_tests.py``)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from contacthmm.lfd import GaussianHMM
from contacthmm.parts.covariance import COVARIANCE_TYPES, covariance_model


def _hmmlearn_twin(ours):
    from hmmlearn import hmm

    twin = hmm.GaussianHMM(ours.n_states, ours.covariance_type, init_params="")
    twin.n_features = ours.n_features_in_
    twin.startprob_, twin.transmat_ = ours.startprob_, ours.transmat_
    twin.means_ = ours.means_
    twin.covars_ = covariance_model(ours.covariance_type).to_compact(ours.covariances_)
    return twin


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
@pytest.mark.parametrize("normalize", [True, False])
def test_score_aic_bic_posteriors_and_paths_equal_hmmlearns(covariance_type, normalize):
    rng = np.random.default_rng(3)
    true = GaussianHMM.from_params([0.5, 0.3, 0.2], [[0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.2, 0.2, 0.6]],
                                   [[100.0, 0.0], [200.0, 5.0], [150.0, -5.0]],
                                   np.array([np.eye(2) * v for v in (4.0, 9.0, 1.0)]))
    seqs = [true.sample(int(n), random_state=rng)[0] for n in (60, 45, 80)]
    X, lengths = np.concatenate(seqs), [len(s) for s in seqs]
    ours = GaussianHMM(3, covariance_type=covariance_type, normalize=normalize, random_state=0, max_iter=30).fit(
        X, lengths)
    twin = _hmmlearn_twin(ours)
    n_cov = {"full": 9, "diag": 6, "spherical": 3, "tied": 3}[covariance_type]
    assert_allclose(twin.covars_, ours.covariances_, rtol=1e-14)   # hmmlearn reads the same matrices
    assert ours.n_parameters() == sum(twin._get_n_fit_scalars_per_param().values()) == 2 + 6 + 6 + n_cov
    assert ours.score(X, lengths) == pytest.approx(twin.score(X, lengths), rel=1e-12)
    assert ours.bic(X, lengths) == pytest.approx(twin.bic(X, lengths), rel=1e-12)
    assert ours.aic(X, lengths) == pytest.approx(twin.aic(X, lengths), rel=1e-12)
    assert_allclose(ours.predict_proba(X, lengths), twin.predict_proba(X, lengths), atol=1e-9)
    log_prob, states = ours.decode(X, lengths)
    twin_log_prob, twin_states = twin.decode(X, lengths)
    assert log_prob == pytest.approx(twin_log_prob, rel=1e-12)
    np.testing.assert_array_equal(states, twin_states)
    np.testing.assert_array_equal(ours.predict(X, lengths), twin.predict(X, lengths))
    # and the means are in the data's units, whatever the normalisation
    assert_allclose(np.sort(ours.means_[:, 0]), [100.0, 150.0, 200.0], atol=2.0)


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_one_em_step_equals_hmmlearns(covariance_type):
    """From the same parameters, one Baum-Welch iteration of ours and of hmmlearn's (without its
    priors: zero weights, and a zero prior covariance) give the same parameters."""
    from hmmlearn import hmm

    rng = np.random.default_rng(4)
    X = np.concatenate([rng.normal(0, 1, (80, 2)), rng.normal(3, 0.7, (60, 2)), rng.normal(-2, 1.5, (70, 2))])
    lengths = [70, 70, 70]
    ours = GaussianHMM(3, covariance_type=covariance_type, normalize=False, reg_covar=0.0, random_state=0,
                       max_iter=3).fit(X, lengths)
    twin = hmm.GaussianHMM(3, covariance_type, init_params="", n_iter=1, tol=-np.inf, min_covar=0.0,
                           startprob_prior=1.0, transmat_prior=1.0, means_weight=0.0, covars_prior=0.0,
                           covars_weight={"full": 0, "tied": 0}.get(covariance_type, 1))
    twin.n_features = 2
    twin.startprob_, twin.transmat_, twin.means_ = ours.startprob_, ours.transmat_, ours.means_
    twin.covars_ = covariance_model(covariance_type).to_compact(ours.covariances_)
    ours.em_step([X[:70], X[70:140], X[140:]])
    twin.fit(X, lengths)
    assert_allclose(ours.startprob_, twin.startprob_, atol=1e-10)
    assert_allclose(ours.transmat_, twin.transmat_, atol=1e-10)
    assert_allclose(ours.means_, twin.means_, rtol=1e-9, atol=1e-10)
    theirs = np.asarray(twin._covars_)
    if covariance_type == "spherical":   # hmmlearn's M-step keeps a spherical variance once per dimension
        assert_allclose(theirs, theirs[:, :1] * np.ones(2), rtol=1e-14)
        theirs = theirs[:, 0]
    assert_allclose(covariance_model(covariance_type).to_compact(ours.covariances_), theirs, rtol=1e-8, atol=1e-10)
