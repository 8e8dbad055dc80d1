"""hmmlearn's ``GaussianHMM`` names over ours, for running hmmlearn's own tests on our model.

The adapter only renames, it computes nothing itself:

* arguments: ``n_components`` -> ``n_states``, ``n_iter`` -> ``max_iter``, ``min_covar`` ->
  ``reg_covar`` (hmmlearn's default 1e-3, in the data's units: ``normalize=False``, as hmmlearn
  has no normalisation), hmmlearn's initial covariances (the covariance of all the data for
  every state) -> ``init_covariance="data"``, ``covariance_type`` as it is (hmmlearn's default ``"diag"``),
  ``random_state`` as it is (an int or a ``numpy.random.RandomState``, which we accept);
* ``params`` (letters s, t, m, c of the parameters EM updates) -> ``fixed`` (the others);
  ``init_params`` without all four letters -> ``warm_start=True`` (start from the values set,
  initialise the rest);
* attributes: ``covars_`` -> ``covariances_`` (full, (K, D, D), as hmmlearn's ``covars_``);
  hmmlearn's private compact ``_covars_`` -> the compact form of ``covariances_``
  (``contacthmm.parts.covariance``); hmmlearn's private ``_init(X, lengths)`` -> ``fit`` with
  ``max_iter=0`` (initialise only), ``_check()`` -> the hyper-parameter check;
* warnings -> log records: hmmlearn reports an overwritten parameter and a degenerate fit in its
  log (logger ``hmmlearn.base``), we warn; where our warning has such a counterpart it is also
  written to that log, hmmlearn's wording first, our message after.

Priors (``startprob_prior``, ``means_prior``, ...) have no counterpart: they are kept on the
adapter, and fitting a model with a prior set is refused (a model with priors that is only
sampled from, as in hmmlearn's ``test_fit_with_priors``, behaves as hmmlearn's).
"""

import logging
import warnings

from contacthmm.errors import ParameterResetWarning, TooFewSamplesWarning
from contacthmm.lfd import GaussianHMM
from contacthmm.parts.covariance import covariance_model

LETTERS = {"s": "startprob", "t": "transmat", "m": "means", "c": "covariances"}

#: hmmlearn's priors and their defaults (``hmmlearn.hmm.GaussianHMM``): unsupported here.
PRIORS = {"startprob_prior": 1.0, "transmat_prior": 1.0, "means_prior": 0, "means_weight": 0,
          "covars_prior": 1e-2, "covars_weight": 1}

#: Our warnings that hmmlearn logs, with hmmlearn's words for them (its tests look for these).
LOGGED = {
    ParameterResetWarning: "the values set will be overwritten during initialization",
    TooFewSamplesWarning: "fitting this model with so little data will result in a degenerate solution",
}

_LOG = logging.getLogger("hmmlearn.base")


class HmmlearnNames:
    def __init__(self, n_components=1, covariance_type="diag", min_covar=1e-3, *, random_state=None, n_iter=10,
                 verbose=False, params="stmc", init_params="stmc", implementation="log", algorithm="viterbi",
                 **priors):
        unknown = set(priors) - set(PRIORS)
        if unknown:
            raise TypeError(f"unexpected arguments {sorted(unknown)}")
        self.__dict__["model"] = GaussianHMM(n_components, covariance_type=covariance_type, reg_covar=min_covar,
                                             max_iter=n_iter, random_state=random_state, normalize=False,
                                             init_covariance="data", verbose=verbose)
        self.__dict__["priors"] = {**PRIORS, **priors}
        self.params = params
        self.init_params = init_params

    # renamed hyper-parameters and attributes
    def __setattr__(self, name, value):
        m = self.__dict__["model"]
        if name in PRIORS:
            self.__dict__["priors"][name] = value
        elif name == "n_iter":
            m.set_params(max_iter=value)
        elif name == "params":
            m.set_params(fixed=tuple(v for k, v in LETTERS.items() if k not in value))
        elif name == "init_params":
            m.set_params(warm_start=set(value) != set(LETTERS))
        elif name in ("covars_", "_covars_"):
            m.covariances_ = value
        elif name == "n_features":   # hmmlearn's tests set it before sampling; ours knows D from means_
            self.__dict__["n_features"] = value
        else:
            setattr(m, name, value)

    def __getattr__(self, name):
        m = self.__dict__["model"]
        if name in PRIORS:
            return self.__dict__["priors"][name]
        if name == "n_components":
            return m.n_states
        if name == "n_iter":
            return m.max_iter
        if name == "covars_":
            return m.covariances_
        if name == "_covars_":
            return covariance_model(m.covariance_type).to_compact(m.covariances_)
        return getattr(m, name)

    def _logged(self, fn, *args):
        """``fn(*args)`` with our warnings that hmmlearn logs also written to hmmlearn's log."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = fn(*args)
        for w in caught:
            for category, words in LOGGED.items():
                if issubclass(w.category, category):
                    _LOG.warning("%s (contacthmm: %s)", words, w.message)
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return out

    def fit(self, X, lengths=None):
        if self.__dict__["priors"] != PRIORS:
            raise NotImplementedError("contacthmm's GaussianHMM has no priors on its parameters")
        self._logged(self.__dict__["model"].fit, X, lengths)
        return self

    def _init(self, X, lengths=None):
        m = self.__dict__["model"]
        keep = m.max_iter
        m.set_params(max_iter=0)
        try:
            self.fit(X, lengths)
        finally:
            m.set_params(max_iter=keep)

    def _check(self):
        self.__dict__["model"]._check_params()

    def decode(self, X, lengths=None, algorithm="viterbi"):
        return self.__dict__["model"].decode(X, lengths)
