"""``GaussianHMM``: the LfD paper's HMM over joint [sensor input S, action A] observations.

    p(o_1:T, q_1:T) = pi_q1 N(o_1 | mu_q1, Sigma_q1) prod_{t=2}^{T} a_{q_t-1 q_t} N(o_t | mu_qt, Sigma_qt)

fitted by Baum-Welch over demonstrations of different lengths (Huang & Bajcsy 2020, eq. 3-14).  It is a
composition of three parts over the one message-passing engine (``contacthmm.engine``), the
same pattern as :class:`contacthmm.models.switching.SwitchingModel`:

* :class:`~contacthmm.parts.initial.CategoricalInitial` -- pi, M-step eq. 11,
* :class:`~contacthmm.parts.transitions_stationary.StationaryTransitions` -- A, M-step eq. 14,
* :class:`~contacthmm.parts.emission_gaussian.GaussianEmission` -- mu, Sigma, M-step eq. 12-13.

At run time the action is predicted by GMRa (eq. 17-18), see :meth:`GaussianHMM.policy`.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator

from contacthmm.data.csv_format import MAX_ABS_VALUE
from contacthmm.engine import dispatch, em_stats, messages
from contacthmm.errors import DataError, ModelError, NotFittedError
from contacthmm.fitting.driver import (check_em_params, em_iteration, fit_em, objective, record_fit, resolve_fixed,
                                       starting_parts)
from contacthmm.lfd.model_file import READ_VERSIONS, VERSION
from contacthmm.lfd.normalization import MinMaxScaler
from contacthmm.limits import BYTES_PER_STEP_MODE, MAX_MODES, check_count, check_memory
from contacthmm.model_files import HMM_FORMAT, load_model, register_format, save_model
from contacthmm.names import INIT_COVARIANCES
from contacthmm.parts.base import Batch
from contacthmm.random_state import check_random_state
from contacthmm.parts.covariance import covariance_model
from contacthmm.parts.emission_gaussian import REG_COVAR, GaussianEmission, check_covariances
from contacthmm.parts.initial import CategoricalInitial
from contacthmm.parts.transitions_stationary import StationaryTransitions

#: Dirichlet pseudo-count of pi and A.  0 = the paper's plain maximum-likelihood eq. 11 and 14:
#: a transition never seen in the demonstrations gets probability exactly 0 (the engine works
#: with log 0 = -inf).  Give a small positive value to keep every switch possible.
ML_PSEUDO_COUNT = 0.0

#: Rows of a given startprob / transmat must sum to 1 within this (then they are renormalised).
PROBABILITY_ATOL = 1e-6

#: Degrees of freedom added to D of the Wishart draws of ``init_covariance="random"``: the
#: smallest integer offset for which the Wishart mean exists and draws are well conditioned.
RANDOM_COVARIANCE_EXTRA_DOF = 2


# -- sequences --------------------------------------------------------------------------
def _check_shape(a: np.ndarray, m: int, what: str, want: int | None) -> None:
    """The shape rules of one sequence (T_m, D): 2-D, at least one step, ``want`` columns."""
    if a.ndim != 2:
        hint = " (use x.reshape(-1, 1) for a single dimension)" if a.ndim == 1 else ""
        raise DataError(f"{what} {m} must be a 2-D (T, D) array, got shape {a.shape}{hint}")
    if a.shape[0] < 1:
        raise DataError(f"{what} {m} is empty: every {what} needs at least one time step")
    if want is not None and a.shape[1] != want:
        raise DataError(f"{what} {m} has {a.shape[1]} dimensions, expected {want}")


def _check_values(a: np.ndarray, m: int, what: str) -> None:
    """The value rules of one sequence: finite, |x| <= MAX_ABS_VALUE; the error names the first bad entry."""
    bad = ~np.isfinite(a)
    if np.any(bad):
        t, d = np.argwhere(bad)[0]
        raise DataError(f"{what} {m} has a NaN or inf value at step {t}, dimension {d}")
    big = np.abs(a) > MAX_ABS_VALUE
    if np.any(big):
        t, d = np.argwhere(big)[0]
        raise DataError(f"{what} {m}, step {t}, dimension {d}, is {float(a[t, d])!r}, outside the range a model can "
                        f"compute with (|x| <= {MAX_ABS_VALUE:g}); rescale the data (for example to other units)")


def _check_all_values(obs: np.ndarray, lengths: np.ndarray, what: str) -> None:
    """The value rules on all sequences at once: two reductions over the concatenation (NaN
    propagates through max and min and fails both comparisons); only when they fail, the first
    sequence with a bad row is searched, so the error is the one the per-sequence rule gives."""
    if obs.size == 0 or (obs.max() <= MAX_ABS_VALUE and obs.min() >= -MAX_ABS_VALUE):
        return
    with np.errstate(invalid="ignore"):
        bad_row = ~np.all(np.abs(obs) <= MAX_ABS_VALUE, axis=1)
    ends = np.cumsum(lengths)
    m = int(np.searchsorted(ends, int(np.argmax(bad_row)), side="right"))
    _check_values(obs[ends[m] - lengths[m]:ends[m]], m, what)


#: Sequences of at least this many bytes on average are looked at for lying back to back in
#: one buffer (:func:`_contiguous_span`): reading an array's address costs about as much as
#: copying 10 kB, so for shorter sequences the concatenated copy is the cheaper (and small).
SPAN_MIN_BYTES_PER_SEQUENCE = 16 * 1024


def _contiguous_span(arrs: list[np.ndarray]) -> np.ndarray | None:
    """One (T_total, D) view of sequences that already lie back to back in one C-contiguous
    float64 buffer (``list(X)`` of a 3-D array, ``np.split`` of a 2-D one), else None: then they
    need no concatenated copy."""
    base = arrs[0].base
    if sum(a.size for a in arrs) * 8 < SPAN_MIN_BYTES_PER_SEQUENCE * len(arrs):
        return None
    if not isinstance(base, np.ndarray) or base.dtype != np.float64 or not base.flags.c_contiguous:
        return None
    itemsize = base.itemsize
    start = base.__array_interface__["data"][0]
    ptr = arrs[0].__array_interface__["data"][0]
    first = ptr
    for a in arrs:
        if a.base is not base or a.dtype != np.float64 or not a.flags.c_contiguous:
            return None
        if a.__array_interface__["data"][0] != ptr:
            return None
        ptr += a.size * itemsize
    flat = base.reshape(-1)
    lo = (first - start) // itemsize
    hi = (ptr - start) // itemsize
    if (first - start) % itemsize or lo < 0 or hi > flat.size:
        return None
    return flat[lo:hi].reshape(-1, arrs[0].shape[1])


def validated_observations(seqs, n_dims: int | None = None, what: str = "sequence", check_values: bool = True):
    """All sequences as one validated (T_total, D) float array, without copying what need not be.

    Parameters
    ----------
    seqs : list of arrays (T_m, D), one array (T, D) (one sequence) or one array (S, T, D)
    check_values : bool
        False: only the shapes are checked here; the caller checks the values (finite, within
        :data:`~contacthmm.data.csv_format.MAX_ABS_VALUE`) itself, as the pass that lays them out
        for the engine does (``GaussianHMM.em_step``), and names a bad one with
        :func:`_check_all_values`.

    Returns
    -------
    obs : array (T_total, D), float64, C-contiguous
        The sequences back to back: the caller's own memory when it already is such an array
        (a 2-D or C-contiguous 3-D float64 array, a one-element list, or sequences that are
        consecutive views of one buffer), else one concatenated copy.
    lengths : int array (S,)
    owned : bool
        True when ``obs`` is a new array (it may then be changed in place), False when it is
        the caller's memory (never to be written).

    Raises
    ------
    DataError
        For an empty list, a non-numeric, non-2-D, empty or non-finite sequence, a value beyond
        :data:`contacthmm.data.csv_format.MAX_ABS_VALUE` (its square overflows in the
        statistics), or a dimension different from the others' (or from ``n_dims``).  The
        error names the first offending sequence, step and dimension.  The values are checked
        with O(1) numpy calls on the concatenation, whatever the number of sequences.
    """
    obs, lengths, owned, _ = _observations(seqs, n_dims, what, check_values)
    return obs, lengths, owned


def _observations(seqs, n_dims: int | None, what: str, check_values: bool, concatenate: bool = True):
    """:func:`validated_observations`' work, and the caller's own sequences.

    Returns ``(obs, lengths, owned, pieces)``: ``pieces`` is the list of the caller's own
    sequence arrays (each C-contiguous float64, not copied) when ``obs`` is their concatenation
    -- so that a pass that can read them where they are needs no concatenated copy -- and None
    otherwise.  With ``concatenate=False`` and pieces, ``obs`` is None (not made); the values
    are then checked sequence by sequence when ``check_values``.
    """
    if isinstance(seqs, np.ndarray) and seqs.ndim == 3:
        try:
            A = np.asarray(seqs, dtype=float)
        except (TypeError, ValueError):
            raise DataError(f"{what} 0 is not a numeric array") from None
        if A.shape[0] == 0:
            raise DataError(f"no {what}s given")
        _check_shape(A[0], 0, what, n_dims)
        obs = np.ascontiguousarray(A).reshape(-1, A.shape[2])
        lengths = np.full(A.shape[0], A.shape[1], dtype=np.int64)
        if check_values:
            _check_all_values(obs, lengths, what)
        return obs, lengths, not np.may_share_memory(obs, seqs), None
    if isinstance(seqs, np.ndarray) and seqs.ndim == 2:
        seqs = [seqs]
    try:
        items = list(seqs)
    except TypeError:
        raise DataError(f"expected a list of (T, D) arrays, got {type(seqs).__name__}") from None
    if not items:
        raise DataError(f"no {what}s given")
    arrs = []
    want = n_dims
    for m, s in enumerate(items):
        try:
            try:
                a = np.asarray(s, dtype=float)
            except (TypeError, ValueError):
                raise DataError(f"{what} {m} is not a numeric array") from None
            _check_shape(a, m, what, want)
        except DataError:
            for j, earlier in enumerate(arrs):  # an earlier bad value is reported first, as it is met first
                _check_values(earlier, j, what)
            raise
        want = a.shape[1]
        arrs.append(a)
    lengths = np.fromiter((a.shape[0] for a in arrs), dtype=np.int64, count=len(arrs))
    pieces = None
    if len(arrs) == 1:
        obs = np.ascontiguousarray(arrs[0])
        owned = not np.may_share_memory(obs, items[0])
    else:
        obs = _contiguous_span(arrs)
        owned = obs is None
        if owned:
            if all(a is s and a.flags.c_contiguous for a, s in zip(arrs, items)):
                pieces = arrs
            obs = np.concatenate(arrs) if concatenate or pieces is None else None
    if check_values and obs is None:
        for m, a in enumerate(pieces):
            _check_values(a, m, what)
    elif check_values:
        _check_all_values(obs, lengths, what)
    return obs, lengths, owned, pieces


def as_sequences(seqs, n_dims: int | None = None, what: str = "sequence") -> list[np.ndarray]:
    """Validated list of float arrays (T_m, D) from a list of 2-D arrays (or one 2-D or 3-D array).

    The rules and errors of :func:`validated_observations`; the arrays are views of its ``obs``.
    """
    obs, lengths, _ = validated_observations(seqs, n_dims, what)
    return np.split(obs, np.cumsum(lengths)[:-1])


def _random_covariances(Z: np.ndarray, K: int, rng: np.random.Generator, reg: float) -> np.ndarray:
    """K Wishart draws with mean the data covariance (+ reg I): the paper's random initialisation."""
    D = Z.shape[1]
    C = np.atleast_2d(np.cov(Z, rowvar=False, bias=True)) + reg * np.eye(D) if Z.shape[0] > 1 else np.eye(D)
    if not np.all(np.linalg.eigvalsh(C) > 0):
        C = C + np.eye(D)
    L = np.linalg.cholesky(C)
    dof = D + RANDOM_COVARIANCE_EXTRA_DOF
    out = np.empty((K, D, D))
    for k in range(K):
        G = rng.standard_normal((D, dof))
        S = L @ (G @ G.T / dof) @ L.T
        out[k] = 0.5 * (S + S.T) + reg * np.eye(D)
    return out


def _data_covariances(Z: np.ndarray, K: int, reg: float) -> np.ndarray:
    """The covariance of all the samples (+ reg I) for each of K states: hmmlearn's initialisation
    (the identity for a single sample)."""
    D = Z.shape[1]
    C = np.atleast_2d(np.cov(Z, rowvar=False, bias=True)) + reg * np.eye(D) if Z.shape[0] > 1 else np.eye(D)
    if not np.all(np.linalg.eigvalsh(C) > 0):   # constant dimensions and reg_covar = 0
        C = C + np.eye(D)
    return np.broadcast_to(C, (K, D, D)).copy()


def stationary_distribution(transmat: np.ndarray) -> np.ndarray:
    """A distribution p with p A = p (least squares; unique for an irreducible chain), (K,)."""
    A = np.asarray(transmat, float)
    K = A.shape[0]
    M = np.vstack([A.T - np.eye(K), np.ones((1, K))])
    b = np.zeros(K + 1)
    b[-1] = 1.0
    p = np.linalg.lstsq(M, b, rcond=None)[0]
    p = np.clip(p, 0.0, None)
    return p / p.sum() if p.sum() > 0 else np.full(K, 1.0 / K)


#: The parameters a GaussianHMM learns, by the names ``fixed``, ``n_parameters`` and the
#: warnings use (the attributes are these names plus ``_``): hmmlearn's, the finest parts EM
#: can hold.
PARAMETERS = ("startprob", "transmat", "means", "covariances")

#: The part names every model's ``fixed`` understands (a SwitchingModel's), for the parameters
#: each part holds.
PART_ALIASES = {"initial": ("startprob",), "transitions": ("transmat",), "emission": ("means", "covariances")}


def observations_and_lengths(X, lengths=None, n_dims: int | None = None, what: str = "sequence"):
    """The validated observations of either calling form, and which form it was.

    * ours: ``X`` a list of (T_m, D) arrays (or one 3-D array (S, T, D)), ``lengths=None``;
    * hmmlearn's: ``X`` one (n_samples, D) array, ``lengths`` the sequence lengths summing to
      n_samples (``None``: one sequence).

    Neither form is split into a list and concatenated back (see :func:`validated_observations`).

    Returns
    -------
    obs : array (T_total, D), float64, C-contiguous
    lengths : int array (S,)
    array_form : bool
        True for hmmlearn's form (the results are then concatenated into one array).
    owned : bool
        Whether ``obs`` is a new array (True) or the caller's memory (False, never written).

    Raises
    ------
    DataError
        For lengths that are not positive integers summing to the number of rows, and every
        error of :func:`validated_observations`.
    """
    if lengths is None and not (isinstance(X, np.ndarray) and X.ndim == 2):
        obs, L, owned = validated_observations(X, n_dims, what)
        return obs, L, False, owned
    try:
        A = np.asarray(X, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"X must be a numeric (n_samples, n_features) array when lengths is given, "
                        f"got {type(X).__name__}") from None
    if A.ndim != 2:
        hint = " (use x.reshape(-1, 1) for a single dimension)" if A.ndim == 1 else ""
        raise DataError(f"X must be a 2-D (n_samples, n_features) array when lengths is given, got shape "
                        f"{A.shape}{hint}")
    L = np.atleast_1d(np.asarray([A.shape[0]] if lengths is None else lengths))
    if L.ndim != 1 or L.size == 0 or not np.issubdtype(L.dtype, np.integer) or np.any(L < 1):
        raise DataError(f"lengths must be a non-empty sequence of positive integers, got {lengths!r}")
    if int(L.sum()) != A.shape[0]:
        raise DataError(f"lengths sum to {int(L.sum())}, but X has {A.shape[0]} rows: they must match")
    if n_dims is not None and A.shape[1] != n_dims:
        raise DataError(f"{what} 0 has {A.shape[1]} dimensions, expected {n_dims}")
    obs = np.ascontiguousarray(A)
    L = L.astype(np.int64)
    _check_all_values(obs, L, what)
    return obs, L, True, not np.may_share_memory(obs, X)


def _keep_zeros(new_log: np.ndarray, old_log: np.ndarray) -> np.ndarray:
    """``new_log`` with the entries that were log 0 in ``old_log`` back at log 0, rows renormalised.

    With ``pseudo_count = 0`` eq. 11 and 14 keep zeros by themselves; a positive pseudo-count
    would fill them, and a zero the user set (a left-right chain) is structure, not an estimate.
    """
    zero = ~np.isfinite(old_log)
    if not np.any(zero):
        return new_log
    out = np.where(zero, -np.inf, new_log)
    return out - np.logaddexp.reduce(out, axis=-1, keepdims=True)


class GaussianHMM(BaseEstimator):
    """HMM with Gaussian states (full, diagonal, spherical or tied covariances), fitted by Baum-Welch
    (Huang & Bajcsy 2020, Section III, with full covariances).

    A scikit-learn estimator (``get_params``, ``set_params``, ``clone``, ``GridSearchCV``) that
    also takes hmmlearn's calling convention: every method accepts either a list of (T_m, D)
    sequences (our form; per-sequence results come back as lists) or one (n_samples, D) array
    with ``lengths`` (hmmlearn's form; per-sample results come back as one array).

    Parameters
    ----------
    n_states : int
        Number of hidden states N (K); hmmlearn's ``n_components``.
    covariance_type : {"full", "diag", "spherical", "tied"}
        hmmlearn's covariance types: one full matrix per state (the paper's), one diagonal
        matrix per state, one variance per state (sigma_k^2 I), or one full matrix shared by
        all states (:mod:`contacthmm.parts.covariance`).  The structure holds in the units the
        model works in; with ``normalize=True`` and ``"spherical"`` every dimension is divided
        by the same range (the largest), so that a spherical covariance is spherical in the
        data's units too.  ``covariances_`` is (K, D, D) for every type.
    reg_covar : float
        Variance added to every covariance diagonal after eq. 13 (default
        :data:`~contacthmm.parts.emission_gaussian.REG_COVAR`, in normalised units when
        ``normalize=True``); hmmlearn's ``min_covar``.
    n_init : int
        Baum-Welch restarts from different k-means initialisations; the best objective is kept.
    max_iter : int
        Maximum EM iterations per restart; 0 initialises the parameters only (hmmlearn's ``n_iter``).
    tol : float
        Convergence when the log-likelihood changes by at most ``tol * max(|log L|, 1)``.
    random_state : int, numpy Generator, numpy RandomState or None
        Seeds k-means, the random covariances and the restarts.
    normalize : bool
        Min-max normalise every dimension to [0, 1] on the demonstrations (Section IV-B) while
        fitting; the scaler is kept in ``scaler_``.  The learned ``means_`` and
        ``covariances_`` are reported in the data's units either way.
    init_covariance : {"kmeans", "random", "data"}
        Initial Sigma_k: covariances of the k-means clusters (+ ``reg_covar``; the default, more
        robust), random Wishart draws with mean the data covariance (the paper's "initialized
        randomly"), or the covariance of all the samples for every state (+ ``reg_covar``;
        hmmlearn's initialisation).  Each is constrained to ``covariance_type``.  Means start at
        the k-means centres, pi uniform (the paper), A at a_ii = (K + 1) / (2K), a_ij = 1 / (2K)
        (the transition part's default).
    pseudo_count : float
        Dirichlet pseudo-count of pi and A (default :data:`ML_PSEUDO_COUNT` = 0, plain ML).
    fixed : sequence of {"startprob", "transmat", "means", "covariances"}
        Parameters EM holds at their starting values (hmmlearn: the letters left out of
        ``params``).  A fixed parameter starts from the value the model holds (set by the user,
        by :meth:`from_params` or by an earlier fit); one without a value is initialised as
        usual and then held.  The part names every model's ``fixed`` takes are accepted too
        (:data:`PART_ALIASES`): ``"initial"`` (startprob), ``"transitions"`` (transmat),
        ``"emission"`` (means and covariances).
    warm_start : bool
        False (default): ``fit`` initialises every parameter that is not ``fixed`` from the
        data, and warns (:class:`~contacthmm.errors.ParameterResetWarning`) when that
        overwrites values the user set.  True: ``fit`` starts EM from the values the model holds
        and initialises only the parameters without one (hmmlearn: ``init_params`` without their
        letters).
    verbose : bool
        Print the log-likelihood after every EM iteration.
    progress : bool
        Show a progress bar (tqdm) over the EM iterations of every restart.

    The restarts, their seeds (one child seed per restart from ``random_state``), convergence,
    the warnings, ``fixed`` and ``warm_start`` follow the one EM driver of the package
    (:mod:`contacthmm.fitting.driver`), as for :class:`~contacthmm.models.switching.SwitchingModel`.

    Attributes
    ----------
    startprob_ : array (K,)
    transmat_ : array (K, K)
        ``transmat_[i, j] = a_ij = p(q_t+1 = j | q_t = i)``.
    means_ : array (K, D)
        In the data's units.
    covariances_ : array (K, D, D)
        In the data's units, for every ``covariance_type``.  An assignment also takes hmmlearn's
        compact shape of the type (``covars_``): (K, D) diag, (K,) spherical, (D, D) tied.
    means_normalized_, covariances_normalized_ : arrays (K, D), (K, D, D)
        The same in the normalised units the model works in (equal to the above when
        ``normalize=False``): ``means_ = scaler_.inverse_transform(means_normalized_)``.
    scaler_ : MinMaxScaler
        The normalisation (the identity when ``normalize=False``).
    n_features_in_ : int
        D, the number of dimensions seen in ``fit``.
    state_weights_ : array (K,)
        Fraction of the training samples in each state (the stationary distribution for a model
        built with :meth:`from_params`): the priors of plain GMR.
    history_ : list of float
        Training log-likelihood (original units, + log prior when ``pseudo_count > 0``) per EM
        iteration of the kept restart.
    log_likelihood_ : float
    converged_ : bool
    n_iter_ : int
    restart_objectives_ : list of float
        Final objective of every restart.
    fit_reports_ : list of :class:`~contacthmm.fitting.driver.FitReport`
        What every restart did (objective per iteration, convergence, times).

    The four parameters can be assigned before ``fit`` (``model.transmat_ = A``, in the data's
    units) and are then used by ``fixed`` and ``warm_start``; on a fitted model an assignment
    changes the model at once.

    Notes
    -----
    All reported log-likelihoods are densities of the data in the units they are given: the
    model's density in normalised units plus T log|dz/dx| of the min-max map.  So ``score``,
    ``aic`` and ``bic`` equal hmmlearn's for the same parameters and data.
    """

    #: The ``format`` of its files (registered below with :func:`contacthmm.model_files.register_format`).
    file_format = HMM_FORMAT

    def __init__(self, n_states: int = 2, *, covariance_type: str = "full", reg_covar: float = REG_COVAR,
                 n_init: int = 1, max_iter: int = 100, tol: float = 1e-4, random_state=None, normalize: bool = True,
                 init_covariance: str = "kmeans", pseudo_count: float = ML_PSEUDO_COUNT, fixed=(),
                 warm_start: bool = False, verbose: bool = False, progress: bool = False):
        self.n_states = n_states
        self.covariance_type = covariance_type
        self.reg_covar = reg_covar
        self.n_init = n_init
        self.max_iter = max_iter
        self.tol = tol
        self.random_state = random_state
        self.normalize = normalize
        self.init_covariance = init_covariance
        self.pseudo_count = pseudo_count
        self.fixed = fixed
        self.warm_start = warm_start
        self.verbose = verbose
        self.progress = progress

    # -- scikit-learn -------------------------------------------------------------------
    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "_parts")

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.requires_fit = True
        tags.target_tags.required = False
        tags.input_tags.allow_nan = False
        return tags

    def _more_tags(self) -> dict:  # scikit-learn < 1.6
        return {"requires_y": False, "allow_nan": False, "X_types": ["2darray"]}

    # -- hyper-parameters ---------------------------------------------------------------
    def _check_params(self) -> None:
        check_count(self.n_states, "n_states", MAX_MODES, error=ModelError)
        check_em_params(self)   # n_init, max_iter, tol, random_state, verbose, progress, warm_start
        covariance_model(self.covariance_type)
        if not (self.reg_covar >= 0):
            raise ModelError(f"reg_covar must be >= 0, got {self.reg_covar!r}")
        if not (self.pseudo_count >= 0):
            raise ModelError(f"pseudo_count must be >= 0, got {self.pseudo_count!r}")
        if self.init_covariance not in INIT_COVARIANCES:
            raise ModelError(f"init_covariance must be one of {', '.join(INIT_COVARIANCES)}, "
                             f"got {self.init_covariance!r}")
        self._fixed_set()

    def _fixed_set(self) -> frozenset:
        """The parameters ``fixed`` holds (part names expanded, :data:`PART_ALIASES`)."""
        return resolve_fixed(self.fixed, PARAMETERS, PART_ALIASES, "parameter")

    def _new_parts(self, D: int):
        K = int(self.n_states)
        return (CategoricalInitial(K, self.pseudo_count), StationaryTransitions(K, self.pseudo_count),
                GaussianEmission(K, D, self.reg_covar, self.covariance_type))

    # -- engine -------------------------------------------------------------------------
    @staticmethod
    def _e_step(parts, batch: Batch, statistics_only: bool = False, layout: em_stats.LaneLayout | None = None):
        """The posterior, or for EM (``statistics_only``) the fused kernel's sufficient statistics
        (``engine.dispatch.e_step``; with ``layout``, the batch's lane layout, several sequences at
        once in the SIMD lanes; a layout that serves the model holds the data, and ``batch.obs``
        is then not read)."""
        return dispatch.e_step(parts, batch, "statistics" if statistics_only else "posterior", layout=layout)

    def _m_step(self, parts, batch: Batch, post) -> None:
        """Eq. 11-14 for the parameters not ``fixed``; zero probabilities stay zero."""
        free = frozenset(PARAMETERS) - self._fixed_set()
        for _, step in _GaussianEM(self, batch, self.scaler_).m_steps(free):
            step(parts, post)

    def _objective(self, parts, post, batch: Batch, scaler: MinMaxScaler | None = None) -> float:
        return objective(_GaussianEM(self, batch, self.scaler_ if scaler is None else scaler), parts, post)

    def _batch(self, seqs, dims=None) -> Batch:
        """Batch of normalised observations; ``seqs`` hold all D dims, or only ``dims`` (in that order).

        The observations are validated on their concatenation, and with ``normalize=False`` the
        batch holds the caller's own (read-only-used) memory when it is one array already.
        """
        self._check_fitted()
        return self._batch_of(*validated_observations(seqs, self.n_dims_ if dims is None else None), dims)

    def _batch_of(self, obs: np.ndarray, lengths: np.ndarray, owned: bool, dims=None) -> Batch:
        self._check_fitted()
        D = self.n_dims_
        if dims is not None:
            if obs.shape[1] == D:
                obs, owned = obs[:, dims], True
            elif obs.shape[1] != len(dims):
                raise DataError(f"the sequences have {obs.shape[1]} columns: expected all {D} dimensions "
                                f"or only the {len(dims)} dimensions {list(map(int, dims))}")
        return Batch(lengths=lengths, obs=self.scaler_.transform_without_copy(obs, dims, overwrite=owned))

    def _prepared(self, X, lengths):
        """(batch, array_form) of either calling form, checked against the fitted dimension."""
        self._check_fitted()
        obs, L, array_form, owned = observations_and_lengths(X, lengths, self.n_dims_)
        return self._batch_of(obs, L, owned), array_form

    # -- parameters set by the user -----------------------------------------------------
    def _checked_value(self, name: str, value) -> np.ndarray:
        """A parameter value checked for K = ``n_states`` (and the known D), in the data's units."""
        try:
            v = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ModelError(f"{name}_ must be a numeric array") from None
        K = int(self.n_states)
        D = self.n_dims_ if hasattr(self, "_parts") else None
        pending = getattr(self, "_pending", {})
        if D is None and "means" in pending and name != "means":
            D = pending["means"].shape[1]
        elif D is None and "covariances" in pending and name != "covariances":
            D = pending["covariances"].shape[1]
        if name == "covariances":   # the full shape, or hmmlearn's compact shape of the type
            v = covariance_model(self.covariance_type).to_full(v, K, D, f"{name}_")
        want = {"startprob": (K,), "transmat": (K, K), "means": (K, D), "covariances": (K, D, D)}[name]
        if v.ndim != len(want) or any(w is not None and s != w for s, w in zip(v.shape, want)) or 0 in v.shape:
            shape = "(" + ", ".join("D" if w is None else str(w) for w in want) + ("," if len(want) == 1 else "") + ")"
            raise ModelError(f"{name}_ must have shape {shape} for n_states={K}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ModelError(f"{name}_ contains NaN or inf")
        if name in ("startprob", "transmat"):
            P = np.atleast_2d(v)
            if np.any(P < 0) or np.any(np.abs(P.sum(axis=1) - 1.0) > PROBABILITY_ATOL):
                raise ModelError(f"{name}_ rows must be non-negative and sum to 1")
            v = v / v.sum(axis=-1, keepdims=True)
        if name == "covariances":
            check_covariances(v, f"{name}_")
            v = 0.5 * (v + np.swapaxes(v, 1, 2))
        return v

    def _set_parameter(self, name: str, value) -> None:
        v = self._checked_value(name, value)
        if hasattr(self, "_parts"):
            initial, transitions, emission = self._parts
            sc = self.scaler_
            with np.errstate(divide="ignore"):
                if name == "startprob":
                    initial.log_pi_ = np.log(v)
                elif name == "transmat":
                    transitions.log_T_ = np.log(v)
            if name == "means":
                emission.means_ = sc.transform(v)
            elif name == "covariances":
                emission.covariances_ = v / np.outer(sc.scale_, sc.scale_)
        else:
            self._pending = {**getattr(self, "_pending", {}), name: v}
        self._user_set = getattr(self, "_user_set", frozenset()) | {name}

    def _get_parameter(self, name: str) -> np.ndarray:
        if hasattr(self, "_parts"):
            initial, transitions, emission = self._parts
            sc = self.scaler_
            if name == "startprob":
                return np.exp(initial.log_pi_)
            if name == "transmat":
                return np.exp(transitions.log_T_)
            if name == "means":
                return sc.inverse_transform(emission.means_)
            return sc.inverse_transform_covariance(emission.covariances_)
        pending = getattr(self, "_pending", {})
        if name in pending:
            return pending[name].copy()
        self._check_fitted()

    def _current_values(self) -> dict:
        """Every parameter the model holds a value for, in the data's units."""
        return {n: self._get_parameter(n) for n in PARAMETERS
                if hasattr(self, "_parts") or n in getattr(self, "_pending", {})}

    # -- fitting ------------------------------------------------------------------------
    def fit(self, X, lengths=None) -> "GaussianHMM":
        """Baum-Welch over demonstrations of any lengths, on the EM driver
        (:mod:`contacthmm.fitting.driver`: restarts, convergence, warnings, ``fixed``,
        ``warm_start`` as every model of the package).

        Parameters
        ----------
        X : list of arrays (T_m, D), or array (n_samples, D)
            Joint [S, A] observations of every demonstration (original units): a list of
            sequences, or hmmlearn's concatenation of them.
        lengths : int sequence, optional
            With an (n_samples, D) array: the lengths of its sequences (default: one sequence).

        Returns
        -------
        self

        Warns
        -----
        ParameterResetWarning
            When initialisation overwrites parameter values the user set (see ``warm_start``).
        TooFewSamplesWarning
            When the data hold fewer numbers (n_samples * D) than the free parameters
            (:meth:`n_parameters`): the fit is degenerate.
        ConvergenceWarning
            When EM stops at ``max_iter`` before converging, or its objective decreases.
        """
        self._check_params()
        # one (n_samples, D) array, the caller's own memory when it is one already: no copy is
        # made unless the sequences must be concatenated or normalised
        if lengths is None and not (isinstance(X, np.ndarray) and X.ndim == 2):
            Xc, seq_lengths, owned, pieces = _observations(X, None, "demonstration", True)
        else:
            Xc, seq_lengths, _, owned = observations_and_lengths(X, lengths, what="demonstration")
            pieces = None
        K = int(self.n_states)
        if Xc.shape[0] < K:
            raise DataError(f"{Xc.shape[0]} samples cannot initialise {K} states: use fewer states or more data")
        D = Xc.shape[1]
        # the (T, K) arrays of a fit, and a few K x D x D covariance stacks
        check_memory(BYTES_PER_STEP_MODE * Xc.shape[0] * K + 4 * 8 * K * D * D,
                     f"a Gaussian HMM with {K} states on {Xc.shape[0]} samples", "use fewer states or less data",
                     error=ModelError)
        fixed = self._fixed_set()
        start = self._starting_values(fixed, D)
        scaler = MinMaxScaler().fit(Xc) if self.normalize else MinMaxScaler.identity(D)
        if self.normalize and self.covariance_type == "spherical":
            # one range for every dimension: sigma^2 I in normalised units is sigma'^2 I in the data's
            scaler = MinMaxScaler(scaler.data_min_, np.full(D, scaler.scale_.max()))
        start_z = self._normalised_start(start, scaler)
        # the caller's own memory (one array, or its sequence arrays), from which the lane layout
        # can be copied instead of from the batch's copy when the batch holds one
        raw = pieces if pieces is not None else (None if owned else Xc)
        copied = pieces is not None or (not owned and not scaler.is_identity)
        batch = Batch(lengths=seq_lengths, obs=scaler.transform_without_copy(Xc, overwrite=owned))
        del Xc  # normalised in place when owned: only the batch refers to it now
        problem = _GaussianEM(self, batch, scaler, fixed, start_z=start_z, raw=raw, copied=copied)
        del raw, batch   # the problem holds them, and drops the batch's copy if the lane layout holds the data
        # restarts differ only in their initialisation: with every parameter given there is one
        result = fit_em(problem, self, fixed, n_runs=1 if len(start_z) == len(PARAMETERS) else None)
        return self._record_fit(problem, result, scaler, D, int(np.sum(problem.batch.lengths)))

    def _starting_values(self, fixed: frozenset, D: int, stacklevel: int = 4) -> dict:
        """The parameters EM starts from the values the model holds (the driver's
        :func:`~contacthmm.fitting.driver.starting_parts`: all with ``warm_start``, the ``fixed``
        ones otherwise), in the data's units, checked against K and the data's ``D`` dimensions;
        the in-memory and the streamed fit's one rule."""
        K = int(self.n_states)
        held = self._current_values()
        kept = starting_parts(PARAMETERS, set(held), fixed, self.warm_start, set(getattr(self, "_user_set", ())),
                              "you set", label=lambda n: n + "_", stacklevel=stacklevel)
        start = {}
        for name in PARAMETERS:
            if name not in kept:
                continue
            v = held[name]
            want = {"startprob": (K,), "transmat": (K, K), "means": (K, D), "covariances": (K, D, D)}[name]
            if v.shape != want:
                raise ModelError(f"{name}_ has shape {v.shape}, but n_states={K} and the data have {D} dimensions "
                                 f"need {want}: set {name}_ again, or drop it from fixed / set warm_start=False")
            start[name] = v
        return start

    @staticmethod
    def _normalised_start(start: dict, scaler: MinMaxScaler) -> dict:
        """:meth:`_starting_values` in EM's units: log probabilities, normalised means and covariances."""
        start_z = {}
        with np.errstate(divide="ignore"):
            if "startprob" in start:
                start_z["startprob"] = np.log(start["startprob"])
            if "transmat" in start:
                start_z["transmat"] = np.log(start["transmat"])
        if "means" in start:
            start_z["means"] = scaler.transform(start["means"])
        if "covariances" in start:
            start_z["covariances"] = start["covariances"] / np.outer(scaler.scale_, scaler.scale_)
        return start_z

    def _record_fit(self, problem, result, scaler: MinMaxScaler, D: int, n_samples: int) -> "GaussianHMM":
        """The fitted attributes from the driver's result (in memory or streamed): the parts,
        the scaler, the reports, and the training log-likelihood and state weights from one more
        E-step at the fitted parameters."""
        parts = result.parts
        self.restart_objectives_ = [r.history[-1] for r in result.reports]
        self._parts = parts
        self.scaler_ = scaler
        self.n_dims_ = D
        record_fit(self, result)
        self.fit_seconds_ = result.report.seconds
        stats = problem.e_step(parts)  # no (T, K) arrays on the fused path
        self.log_likelihood_ = objective(problem, parts, stats)
        weight = stats.weight if hasattr(stats, "weight") else stats.gamma.sum(axis=0)
        self.state_weights_ = weight / float(n_samples)
        self._pending = {}
        self._user_set = frozenset()
        return self

    def _initialized(self, batch: Batch, start_z: dict, rng: np.random.Generator):
        """The parts of one restart, initialised: k-means (``init_covariance``), and the given
        values ``start_z`` (normalised units, log probabilities) where there are some."""
        from contacthmm.fitting.initialization import kmeans_labels

        K = int(self.n_states)
        parts = self._new_parts(batch.obs.shape[1])
        initial, transitions, emission = parts
        if not ("means" in start_z and "covariances" in start_z):
            # the paper: pi uniform (the part's default), mu_k = k-means centres; A keeps the part's
            # default (diagonal-heavy, no zeros: a zero in A can never be re-learnt by Baum-Welch)
            labels = kmeans_labels(batch, K, rng)
            emission.initialize(batch, labels)
            del labels  # one int64 per sample: not to be held through EM
            if self.init_covariance == "random":
                emission.covariances_ = covariance_model(self.covariance_type).project(
                    _random_covariances(batch.obs, K, rng, self.reg_covar))
            elif self.init_covariance == "data":
                emission.covariances_ = covariance_model(self.covariance_type).project(
                    _data_covariances(batch.obs, K, self.reg_covar))
        if "startprob" in start_z:
            initial.log_pi_ = start_z["startprob"].copy()
        if "transmat" in start_z:
            transitions.log_T_ = start_z["transmat"].copy()
        if "means" in start_z:
            emission.means_ = start_z["means"].copy()
        if "covariances" in start_z:
            emission.covariances_ = start_z["covariances"].copy()
        return parts

    def em_step(self, seqs) -> float:
        """One Baum-Welch iteration (E-step, then eq. 11-14) on ``seqs`` from the current parameters
        (the EM driver's :func:`~contacthmm.fitting.driver.em_iteration`).

        The scaler is kept as it is; ``fixed`` parameters and zero probabilities stay.  Returns
        the log-likelihood of ``seqs`` before the update.
        """
        self._check_fitted()
        fixed = self._fixed_set()
        if not _GaussianEM.fused(fixed):
            batch, layout = self._batch(seqs), None
        else:
            batch, layout = self._laid_out(seqs)
        problem = _GaussianEM(self, batch, self.scaler_, fixed, layout=layout)
        return em_iteration(problem, self._parts, frozenset(PARAMETERS) - fixed)

    def _laid_out(self, seqs):
        """(batch, lane layout) of ``seqs`` for one fused E-step, the validation and the
        normalisation done in the pass that copies the data into the layout.

        When the layout serves the model it is the only copy the E-step reads: the batch then
        holds no observations (the sequences are neither concatenated nor normalised unless
        they must be to be checked).  Otherwise (a few or very uneven sequences, or more modes
        than the lane kernel is compiled for) it is the usual validated, normalised batch and no
        layout.  Bad values raise the errors of :func:`validated_observations`, before anything
        is computed.
        """
        obs, lengths, owned, pieces = _observations(seqs, self.n_dims_, "sequence", False, concatenate=False)
        K = int(self.n_states)
        layout = None
        if em_stats.LaneLayout.would_serve(lengths, K):
            if obs is None and len(lengths) * SPAN_MIN_BYTES_PER_SEQUENCE > 8 * int(lengths.sum()) * self.n_dims_:
                obs = np.concatenate(pieces)   # short sequences: cheaper to copy than to find one by one
            sc = self.scaler_
            layout = em_stats.LaneLayout.build_gaussian(pieces if obs is None else obs, lengths, sc.data_min_,
                                                        sc.scale_, MAX_ABS_VALUE)
            if layout is not None and layout.serves(K):
                return Batch(lengths=lengths), layout
        if obs is None:
            obs, owned = np.concatenate(pieces), True
        _check_all_values(obs, lengths, "sequence")   # names a bad value (one the layout pass met, if it did)
        if layout is None and em_stats.LaneLayout.would_serve(lengths, K):
            raise DataError("a sequence has a NaN, an infinite value or one beyond the range a model can "
                            f"compute with (|x| <= {MAX_ABS_VALUE:g})")
        return self._batch_of(obs, lengths, owned), None

    @classmethod
    def from_params(cls, startprob, transmat, means, covariances, *, scaler: MinMaxScaler | None = None,
                    reg_covar: float = REG_COVAR, covariance_type: str = "full") -> "GaussianHMM":
        """A model with known parameters (no fitting).

        Parameters
        ----------
        startprob : array (K,)
        transmat : array (K, K)
            Row-stochastic, ``transmat[i, j] = p(q_t+1 = j | q_t = i)``.
        means : array (K, D)
        covariances : array (K, D, D), or the compact shape of ``covariance_type``
            Symmetric positive definite; (K, D) diag, (K,) spherical, (D, D) tied also.
        scaler : MinMaxScaler, optional
            If given, the parameters are in its normalised units; otherwise in the data's units.
        reg_covar : float
            Used if the model is refitted with :meth:`em_step`.
        covariance_type : {"full", "diag", "spherical", "tied"}
            The covariances' structure, kept if the model is refitted.

        A later ``fit`` with ``warm_start=False`` re-initialises them (and warns).
        """
        pi = np.asarray(startprob, float)
        A = np.asarray(transmat, float)
        mu = np.asarray(means, float)
        cov = np.asarray(covariances, float)
        if pi.ndim != 1 or pi.size < 1:
            raise ModelError(f"startprob must be a (K,) vector, got shape {pi.shape}")
        K = pi.size
        if A.shape != (K, K):
            raise ModelError(f"transmat must be ({K}, {K}), got {A.shape}")
        if mu.ndim != 2 or mu.shape[0] != K:
            raise ModelError(f"means must be ({K}, D), got {mu.shape}")
        D = mu.shape[1]
        cov = covariance_model(covariance_type).to_full(cov, K, D, "covariances")
        for name, arr in (("startprob", pi), ("transmat", A), ("means", mu), ("covariances", cov)):
            if not np.all(np.isfinite(arr)):
                raise ModelError(f"{name} contains NaN or inf")
        for name, P in (("startprob", pi[None]), ("transmat", A)):
            if np.any(P < 0) or np.any(np.abs(P.sum(axis=1) - 1.0) > PROBABILITY_ATOL):
                raise ModelError(f"{name} rows must be non-negative and sum to 1")
        check_covariances(cov, "from_params")
        if scaler is not None and (not isinstance(scaler, MinMaxScaler) or scaler.n_dims != D):
            raise ModelError(f"scaler must be a fitted MinMaxScaler of {D} dimensions")
        model = cls(K, covariance_type=covariance_type, reg_covar=reg_covar, normalize=scaler is not None)
        model._check_params()
        initial, transitions, emission = model._new_parts(D)
        with np.errstate(divide="ignore"):
            initial.log_pi_ = np.log(pi / pi.sum())
            transitions.log_T_ = np.log(A / A.sum(axis=1, keepdims=True))
        emission.means_ = mu.copy()
        emission.covariances_ = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        model._parts = (initial, transitions, emission)
        model.scaler_ = scaler if scaler is not None else MinMaxScaler.identity(D)
        model.n_dims_ = D
        model.state_weights_ = stationary_distribution(np.exp(transitions.log_T_))
        model.history_ = []
        model.converged_ = False
        model.n_iter_ = 0
        model._user_set = frozenset(PARAMETERS)
        return model

    # -- learned parameters -------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "_parts"):
            raise NotFittedError("this GaussianHMM is not fitted yet: call fit(X), from_params(...) or load(path)")

    @property
    def parts_(self):
        """(initial, transitions, emission) parts (in normalised units)."""
        self._check_fitted()
        return self._parts

    @property
    def n_features_in_(self) -> int:
        """D, the number of dimensions the model was fitted on."""
        self._check_fitted()
        return int(self.n_dims_)

    startprob_ = property(lambda self: self._get_parameter("startprob"),
                          lambda self, v: self._set_parameter("startprob", v), doc="pi, (K,).")
    transmat_ = property(lambda self: self._get_parameter("transmat"),
                         lambda self, v: self._set_parameter("transmat", v), doc="A, (K, K).")
    means_ = property(lambda self: self._get_parameter("means"),
                      lambda self, v: self._set_parameter("means", v), doc="mu in the data's units, (K, D).")
    covariances_ = property(lambda self: self._get_parameter("covariances"),
                            lambda self, v: self._set_parameter("covariances", v),
                            doc="Sigma in the data's units, (K, D, D).")

    @property
    def means_normalized_(self) -> np.ndarray:
        """mu in the normalised units the model works in, (K, D)."""
        return self.parts_[2].means_.copy()

    @property
    def covariances_normalized_(self) -> np.ndarray:
        """Sigma in the normalised units the model works in, (K, D, D)."""
        return self.parts_[2].covariances_.copy()

    def original_units(self) -> tuple[np.ndarray, np.ndarray]:
        """(means (K, D), covariances (K, D, D)) in the data's units: ``(means_, covariances_)``."""
        return self.means_, self.covariances_

    # -- model selection ----------------------------------------------------------------
    def _count_parameters(self, K: int, D: int, fixed=frozenset()) -> int:
        counts = {"startprob": K - 1, "transmat": K * (K - 1), "means": K * D,
                  "covariances": covariance_model(self.covariance_type).n_parameters(K, D)}
        return int(sum(c for n, c in counts.items() if n not in fixed))

    def n_parameters(self) -> int:
        """Number of free scalar parameters: (K - 1) + K (K - 1) + K D + the covariances' count
        (K D (D + 1) / 2 full, K D diag, K spherical, D (D + 1) / 2 tied).

        The terms of ``fixed`` parameters are left out.  Zero probabilities are counted as
        free, as hmmlearn counts them, so :meth:`aic` and :meth:`bic` equal hmmlearn's.
        """
        self._check_fitted()
        return self._count_parameters(int(self.n_states), int(self.n_dims_), self._fixed_set())

    def aic(self, X, lengths=None) -> float:
        """Akaike information criterion -2 log L + 2 p (lower is better), p = :meth:`n_parameters`."""
        return -2.0 * self.score(X, lengths) + 2.0 * self.n_parameters()

    def bic(self, X, lengths=None) -> float:
        """Bayesian information criterion -2 log L + p log n (lower is better), n samples in ``X``."""
        batch, _ = self._prepared(X, lengths)
        n = int(np.sum(batch.lengths))
        return -2.0 * self.score(X, lengths) + self.n_parameters() * np.log(n)

    # -- inference ----------------------------------------------------------------------
    def log_likelihood(self, X, lengths=None) -> np.ndarray:
        """log p(o_1:T_m) of every sequence (original units), (M,), in either calling form."""
        batch, _ = self._prepared(X, lengths)
        initial, transitions, emission = self.parts_
        ll = messages.log_likelihood(initial.log_initial(batch), transitions.log_transitions(batch),
                                     emission.log_likelihoods(batch), batch.lengths)
        return ll + batch.lengths * self.scaler_.log_det_jacobian()

    def score(self, X, lengths=None) -> float:
        """Total log-likelihood sum_m log p(O_m | Lambda) of the sequences (original units).

        ``X`` is a list of (T_m, D) sequences, or one (n_samples, D) array with ``lengths``.
        This is the score ``GridSearchCV`` maximises (held-out log-likelihood).
        """
        return float(np.sum(self.log_likelihood(X, lengths)))

    def score_samples(self, X, lengths=None):
        """Log-likelihood and smoothed state marginals gamma_i(t) (eq. 9).

        Returns
        -------
        log_prob : float
            Total log-likelihood (original units).
        posteriors : array (n_samples, K), or list of arrays (T_m, K)
            One array for an (n_samples, D) array ``X`` (hmmlearn's form), one per sequence for
            a list of sequences.
        """
        batch, array_form = self._prepared(X, lengths)
        post = self._e_step(self.parts_, batch)
        log_prob = float(post.total_log_likelihood + np.sum(batch.lengths) * self.scaler_.log_det_jacobian())
        gamma = post.gamma if array_form else messages.split(post.gamma, post.lengths)
        return log_prob, gamma

    def predict_proba(self, X, lengths=None):
        """Smoothed state marginals gamma_i(t) (eq. 9).

        Returns one (n_samples, K) array for an (n_samples, D) array ``X`` (hmmlearn's form),
        one (T_m, K) array per sequence for a list of sequences.
        """
        return self.score_samples(X, lengths)[1]

    def _viterbi(self, X, lengths):
        batch, array_form = self._prepared(X, lengths)
        initial, transitions, emission = self.parts_
        path, log_prob = messages.viterbi(initial.log_initial(batch), transitions.log_transitions(batch),
                                          emission.log_likelihoods(batch), batch.lengths)
        log_prob = float(np.sum(log_prob) + np.sum(batch.lengths) * self.scaler_.log_det_jacobian())
        return path, log_prob, batch.lengths, array_form

    def decode(self, X, lengths=None):
        """Viterbi state paths.

        Returns
        -------
        For an (n_samples, D) array ``X`` (hmmlearn's form): ``(log_prob, states)`` with the
        joint log probability log p(O, Q*) of the best paths (original units) and the (n_samples,)
        states.  For a list of sequences: the list of (T_m,) int paths.
        """
        path, log_prob, lengths_, array_form = self._viterbi(X, lengths)
        return (log_prob, path) if array_form else messages.split(path, lengths_)

    def predict(self, X, lengths=None):
        """Viterbi states: one (n_samples,) array for an (n_samples, D) array ``X`` (hmmlearn's
        form), one (T_m,) array per sequence for a list of sequences."""
        path, _, lengths_, array_form = self._viterbi(X, lengths)
        return path if array_form else messages.split(path, lengths_)

    def filter_proba(self, seqs, dims=None) -> list[np.ndarray]:
        """Forward variable p(q_t | o_1:t) on the dimensions ``dims`` only, one (T_m, K) array each.

        With ``dims`` = the input dimensions S these are the GMRa weights h_i(S_t) of eq. 17-18.

        Parameters
        ----------
        seqs : list of arrays (T_m, D) or (T_m, len(dims))
            Full observations, or only the ``dims`` columns in the order of ``dims``.
        dims : int sequence, optional
            Dimensions to filter on (default: all).
        """
        self._check_fitted()
        if dims is not None:
            dims = _check_dims(dims, self.n_dims_)
        batch = self._batch(seqs, dims)
        initial, transitions, emission = self.parts_
        em = emission if dims is None else emission.marginal(dims)
        lf, _ = messages.forward(initial.log_initial(batch), transitions.log_transitions(batch),
                                 em.log_likelihoods(batch), batch.lengths)
        return messages.split(np.exp(lf), batch.lengths)

    def sample(self, n_steps: int, random_state=None) -> tuple[np.ndarray, np.ndarray]:
        """Draw one sequence of ``n_steps`` observations.

        Works on a fitted model, and on an unfitted one whose four parameters were all set.

        Returns
        -------
        obs : array (n_steps, D)
            In original units.
        states : int array (n_steps,)
        """
        if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
            raise ModelError(f"n_steps must be a positive integer, got {n_steps!r}")
        rng = check_random_state(random_state)
        pi, A = self.startprob_, self.transmat_
        cum = np.cumsum(A, axis=1)
        u = rng.random(int(n_steps))
        states = np.empty(int(n_steps), dtype=np.int64)
        states[0] = min(int(np.searchsorted(np.cumsum(pi), u[0], side="right")), len(pi) - 1)
        for t in range(1, int(n_steps)):
            row = cum[states[t - 1]]
            states[t] = min(int(np.searchsorted(row, u[t] * row[-1], side="right")), len(pi) - 1)
        if not hasattr(self, "_parts"):  # all four parameters set by the user, in the data's units
            emission = GaussianEmission(len(pi), self.means_.shape[1], self.reg_covar, self.covariance_type)
            emission.means_, emission.covariances_ = self.means_, self.covariances_
            return emission.sample(states, rng), states
        Z = self.parts_[2].sample(states, rng)
        return self.scaler_.inverse_transform(Z), states

    # -- regression ---------------------------------------------------------------------
    def policy(self, input_dims, output_dims=None):
        """The GMRa control-loop policy (eq. 17-18) from sensor dims to action dims.

        Parameters
        ----------
        input_dims : int sequence
            Dimensions S the policy observes.
        output_dims : int sequence, optional
            Dimensions A it predicts (default: all the others).

        Returns
        -------
        GMRaPolicy
            ``reset()``, ``step(S_t) -> A_t``, ``predict(S) -> A``, in original units.
        """
        from contacthmm.lfd.policy import GMRaPolicy

        self._check_fitted()
        return GMRaPolicy(self.startprob_, self.transmat_, self.means_normalized_, self.covariances_normalized_,
                          input_dims, output_dims, self.scaler_)

    def gmr(self, input_dims, output_dims=None, priors=None):
        """Plain GMR (no temporal filter) with weights ``priors`` (default ``state_weights_``)."""
        from contacthmm.lfd.policy import GMRRegressor

        self._check_fitted()
        p = self.state_weights_ if priors is None else priors
        return GMRRegressor(p, self.means_normalized_, self.covariances_normalized_, input_dims, output_dims,
                            self.scaler_)

    # -- files --------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The model as a JSON-ready dict (the layout of :mod:`contacthmm.lfd.model_file`)."""
        from contacthmm.lfd.model_file import to_dict

        self._check_fitted()
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "model file") -> "GaussianHMM":
        """The model a decoded model-file dict describes; every field is validated first.

        Raises
        ------
        ModelFileError
            Naming ``source``, the field path and the rule broken.
        """
        from contacthmm.lfd.model_file import validate

        f = validate(d, source)
        model = cls(f.n_states, **f.hyperparameters)
        model._parts = f.parts
        model.scaler_ = f.scaler
        model.n_dims_ = f.n_dims
        model.state_weights_ = f.state_weights
        model.history_, model.converged_, model.n_iter_ = f.history, f.converged, f.n_iter
        if f.log_likelihood is not None:
            model.log_likelihood_ = f.log_likelihood
        return model

    def save(self, path) -> None:
        """Write the model as versioned JSON, all-or-nothing (:func:`contacthmm.save_model`; the
        layout is in :mod:`contacthmm.lfd.model_file`)."""
        save_model(self, path)

    @classmethod
    def load(cls, path) -> "GaussianHMM":
        """Read and validate a model written by :meth:`save` (:func:`contacthmm.load_model` with
        this format expected; a ModelFileError on any problem)."""
        return load_model(path, expect=cls.file_format)

    # -- description --------------------------------------------------------------------
    def describe(self) -> str:
        """The fitted model in words (state means and sd in the normalised units the model works in)."""
        self._check_fitted()
        kind = "" if self.covariance_type == "full" else f", {self.covariance_type} covariances"
        lines = [f"Gaussian HMM, {self.n_states} states, {self.n_dims_} dimensions{kind} "
                 f"({'min-max normalised' if self.normalize else 'original units'})"]
        if self.history_:
            lines.append(f"training log-likelihood: {self.history_[-1]:.3f} ({self.n_iter_} EM iterations, "
                         f"converged: {self.converged_})")
        lines += self.parts_[0].describe()
        lines += self.parts_[1].describe()
        lines += self.parts_[2].describe()
        return "\n".join(lines)

    def segment(self, seqs, ids=None, true_modes=None):
        """Viterbi states, smoothed and filtered posteriors and phases of every demonstration.

        Parameters
        ----------
        seqs : list of arrays (T_m, D)
            Full [S, A] observations (original units).
        ids : list of str, optional
            Sequence ids (default "0", "1", ...).
        true_modes : list of str arrays (T_m,), optional
            Known labels, to get the agreement after the best matching.

        Returns
        -------
        Segmentation
            See :mod:`contacthmm.inference.segmentation`; states numbered as :meth:`describe`.
        """
        from contacthmm.inference.segmentation import segment_sequences

        return segment_sequences(self, seqs, ids, true_modes)


class _GaussianEM:
    """A GaussianHMM's configuration of the EM driver (:class:`~contacthmm.fitting.driver.EMProblem`)
    for one batch: k-means initialisation, the fused E-step (or the posterior), eq. 11-14 for the
    free parameters, the pseudo-counts' log prior, and T log|dz/dx| of the min-max map as the
    objective's constant (so the log-likelihood is the data's density in their own units).

    ``raw`` and ``copied`` (from ``fit``): the caller's own memory, from which :meth:`prepare`
    copies the lane layout instead of from the batch's copy (which it then drops);
    ``layout``: a lane layout made already (``em_step``).
    """

    part_names = PARAMETERS
    objective_name = "log-likelihood"
    non_finite = ("Baum-Welch reached a non-finite log-likelihood; check the demonstrations for outliers or "
                  "increase reg_covar")
    too_few_hint = "use fewer states, fix parameters (fixed=...) or give more data"

    def __init__(self, model: GaussianHMM, batch: Batch, scaler: MinMaxScaler, fixed: frozenset = frozenset(), *,
                 start_z: dict | None = None, raw=None, copied: bool = False, layout=None):
        self.model, self.batch, self.scaler = model, batch, scaler
        self.start_z = {} if start_z is None else start_z
        self.raw, self.copied, self.layout = raw, copied, layout
        self.is_fused = self.fused(fixed)
        self.log_likelihood_offset = float(np.sum(batch.lengths)) * scaler.log_det_jacobian()
        self.n_samples = int(np.sum(batch.lengths))
        self.n_dims = None if batch.obs is None else int(batch.obs.shape[1])

    @staticmethod
    def fused(fixed: frozenset) -> bool:
        """Whether EM can run on the fused kernel's statistics: all but the covariance step about
        fixed means, which needs the per-step posteriors."""
        return not ("means" in fixed and "covariances" not in fixed)

    def initialize(self, rng: np.random.Generator):
        return self.model._initialized(self.init_batch(rng), self.start_z, rng)

    def init_batch(self, rng: np.random.Generator) -> Batch:
        """The batch the initialisation reads: above INIT_MAX_STEPS samples a seeded subsample of
        whole sequences, by the rule a streamed fit uses too (``contacthmm.stream.fit_gaussian``)."""
        from contacthmm.fitting.initialization import batch_subset, init_sequences

        return batch_subset(self.batch, init_sequences(self.batch.lengths, rng))

    def prepare(self, starts) -> None:
        raw, self.raw = self.raw, None
        if not self.is_fused:
            return
        lengths, K, sc = self.batch.lengths, int(self.model.n_states), self.scaler
        if self.copied and em_stats.LaneLayout.would_serve(lengths, K):
            # the layout will hold the data for EM: drop the batch's copy (its only reference) and
            # copy the caller's memory, normalised on the way (the same bits); one copy, not two
            self.batch = Batch(lengths=lengths)
            self.layout = em_stats.LaneLayout.build_gaussian(raw, lengths, sc.data_min_, sc.scale_)
            if self.layout is None:   # the values were valid when checked: the caller changed them meanwhile
                raise DataError("the demonstrations changed while fit was reading them (a NaN or inf appeared)")
            if not self.layout.serves(K):   # only if the layout's own rule disagrees (forced): the batch's copy again
                obs = np.concatenate(raw) if isinstance(raw, list) else raw
                self.batch = Batch(lengths=lengths, obs=sc.transform_without_copy(obs, overwrite=isinstance(raw, list)))
        else:
            self.layout = em_stats.LaneLayout.build_gaussian(self.batch.obs, lengths)

    def e_step(self, parts):
        return self.model._e_step(parts, self.batch, statistics_only=self.is_fused, layout=self.layout)

    def m_steps(self, free: frozenset):
        """Eq. 12-13 (one joint step when both are free), eq. 11, eq. 14; zero probabilities stay."""
        batch = self.batch
        steps = []
        if "means" in free and "covariances" in free:
            steps.append(("emission", lambda parts, post: parts[2].m_step(batch, post)))      # eq. 12-13
        elif "covariances" in free:                                                          # eq. 13 about fixed means
            steps.append(("emission",
                          lambda parts, post: parts[2].fit_covariances_about_means(batch.obs, post.gamma)))
        elif "means" in free:                                                                # eq. 12; covariances stay
            def means_only(parts, post):
                kept = parts[2].covariances_.copy()
                parts[2].m_step(batch, post)
                parts[2].covariances_ = kept
            steps.append(("emission", means_only))
        def keeping_zeros(i, attr):
            # the part's M-step, then its zero probabilities kept zero (as hmmlearn does)
            def step(parts, post):
                old = getattr(parts[i], attr)
                parts[i].m_step(batch, post)
                setattr(parts[i], attr, _keep_zeros(getattr(parts[i], attr), old))
            return step

        if "startprob" in free:
            steps.append(("initial", keeping_zeros(0, "log_pi_")))                          # eq. 11
        if "transmat" in free:
            steps.append(("transitions", keeping_zeros(1, "log_T_")))                       # eq. 14
        return steps

    def log_prior(self, parts) -> float:
        return float(sum(p.log_prior() for p in parts))

    def n_free_parameters(self, parts, free: frozenset) -> int:
        D = parts[2].means_.shape[1]
        return self.model._count_parameters(int(self.model.n_states), D, frozenset(PARAMETERS) - free)

    def data_numbers(self):
        return self.n_samples * self.n_dims, f"{self.n_samples} samples x {self.n_dims} dimensions"


def _check_dims(dims, n_dims: int) -> np.ndarray:
    from contacthmm.lfd.gmr import dimension_indices

    return dimension_indices(dims, n_dims, "dims")


register_format(GaussianHMM, version=VERSION, read_versions=READ_VERSIONS,
                holds="a Gaussian HMM (contacthmm.lfd.GaussianHMM), with no column names")
