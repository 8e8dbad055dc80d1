"""The STARHMMs' transition M-steps streamed: Newton's method with every pass summed over chunks.

In memory the M-step runs :func:`contacthmm.parts._logistic_kernels.newton_solve`: a loop of
passes over the samples (value, gradient, Hessian), each reduced by
:func:`~contacthmm.parts._logistic_kernels._newton_advance`, which moves every group on
(accept, backtrack, stop) and says what the next pass computes.  Here the same loop runs with
each pass made chunk by chunk: a chunk's pass is the same compiled kernel on the chunk's
design and weights, and the chunks' sums are added in the global order before the same
``_newton_advance`` reads them.  So the steps, the line search and the stopping rule are the
in-memory ones, on sums equal to rounding.  A chunk's design and data come from the fit's
chunk cache when it has one (:mod:`contacthmm.stream.cache`), else from the source.

The weights a pass reads (the E-step's p(rho_t = i, eps_t | data) and the initiation targets)
are per step: they are **recomputed per chunk** for every pass, from the parameters of the
iteration's E-step (a copy kept by the E-step), not held for the whole data set.  A pass thus
costs one chunk E-step per chunk; the termination logistics and the initiation softmax run
their Newton loops side by side, so one pass over the chunks serves both.  With the package's
one Newton step per EM iteration (``NEWTON_STEPS_PER_EM_ITERATION``) an M-step is a pass for
the gradient and Hessian and one for the trial point (more only when the line search
backtracks).  STARHMM-STD's transition softmax is the same on the pairwise marginals of each
chunk's posterior; its initial-mode softmax reads one design row per sequence, which the fit
keeps (S rows) and solves in memory, exactly as the in-memory M-step.
"""

from __future__ import annotations

import numpy as np

from contacthmm.parts import _logistic_kernels as kern
from contacthmm.parts import logistic as lg

__all__ = ["design_pass", "ee_transition_m_step", "std_transition_m_step"]


class _Solve:
    """One ``newton_solve`` whose passes are fed from outside (:meth:`add_chunk`, :meth:`advance`)."""

    def __init__(self, kind: int, X0: np.ndarray, n: int, F1: int, K: int, l2: float, max_iter: int,
                 absmax: np.ndarray):
        G, D = X0.shape
        self.kind, self.G, self.F1, self.K = kind, G, F1, K
        NH = F1 * (F1 + 1) // 2
        logistic = kind == kern.LOGISTIC
        self.sums = (np.zeros((1 if logistic else 0, G)), np.zeros((1 if logistic else 0, G, F1)),
                     np.zeros((1 if logistic else 0, G, NH)), np.zeros((0 if logistic else 1, G)),
                     np.zeros((0 if logistic else 1, G, K, F1)),
                     np.zeros((0 if logistic else 1, G, max(K * (K - 1) // 2, 1), NH)))
        self.X = np.array(X0, dtype=np.float64, order="C")
        self.Xe = self.X.copy()
        self.f, self.f_start = np.zeros(G), np.zeros(G)
        self.g, self.H, self.d = np.zeros((G, D)), np.zeros((G, D, D)), np.zeros((G, D))
        self.lam2, self.t = np.zeros(G), np.ones(G)
        self.shrinks, self.steps = np.zeros(G, np.int64), np.zeros(G, np.int64)
        self.state = np.full(G, kern._REFRESH, np.int64)
        self.flags = np.zeros((kern._N_FLAGS, G), np.bool_)
        self.mask = np.zeros(G, np.bool_)
        self.rules = (float(l2), int(max_iter), float(lg.NEWTON_TOL) * max(int(n), 1), float(lg.NEWTON_STEP_TOL),
                      float(lg.ARMIJO_SLOPE), float(lg.BACKTRACK_FACTOR), int(lg.MAX_BACKTRACKS),
                      float(lg.ROUNDING_DECREASE), float(lg.CHOLESKY_JITTER), np.ascontiguousarray(absmax), int(K))
        self.passes = 0
        self.level = self._advance(False)

    def _state(self):
        return (self.X, self.Xe, self.f, self.f_start, self.g, self.H, self.d, self.lam2, self.t, self.shrinks,
                self.steps, self.state, self.flags, self.mask)

    def _advance(self, update: bool) -> int:
        first = update and self.passes == 1
        if update:   # the pass's sums reduced by the objective's own compiled function, as newton_solve does
            logistic = self.kind == kern.LOGISTIC
            reduce = kern._logistic_reduce if logistic else kern._softmax_reduce
            reduced = reduce(self.Xe, self.rules[0], *(self.sums[:3] if logistic else self.sums[3:]))
        else:
            reduced = (np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0, 0)))
        return int(kern._newton_advance(self.kind, update, first, *self._state(), *reduced, *self.rules))

    def start_pass(self) -> None:
        for s in self.sums:
            s[...] = 0.0

    def spec(self):
        """What a chunk's pass needs of this solve (picklable: it travels to the workers)."""
        return (self.kind, self.Xe.copy(), self.mask.copy(), self.level,
                tuple((s.shape[0] > 0, s.shape[1:]) for s in self.sums))

    def add(self, part: tuple) -> None:
        """A chunk's sums of this pass (:func:`chunk_pass_sums`), added to the pass's in the chunk order."""
        for total, p in zip(self.sums, part):
            if p is not None:
                total[0] += p

    def finish_pass(self) -> None:
        self.passes += 1
        self.level = self._advance(True)


def chunk_pass_sums(spec, PhiT, P, Q, Yt) -> tuple:
    """One chunk's sums of a Newton pass: the in-memory pass kernel on the chunk's design and
    weights, its slots added (the slots are the kernel's own blocks of samples)."""
    kind, Xe, mask, level, shapes = spec
    nc = max(1, -(-PhiT.shape[1] // kern.CHUNK))
    # the objective not minimised gets empty arrays of its dimensions, as in newton_solve
    arrays = tuple(np.zeros((nc if used else 0, *shape)) for used, shape in shapes)
    kern._chunk_sums(kind, Xe, mask, PhiT, P, Q, Yt, level, *arrays, kern.PARALLEL_MIN_SAMPLES)
    return tuple(a.sum(axis=0) if used else None for a, (used, _) in zip(arrays, shapes))


def _feed(name: str, transitions, batch, stats, K: int):
    """(PhiT, P, Q, Yt) of a chunk for the regression ``name``."""
    if name.startswith("ee-") and getattr(stats, "stay_T", None) is None:
        stats = _ee_weights(stats, batch)
    if name == "ee-term":
        return transitions.design_T(batch, "next"), stats.stay_T, stats.term_T, np.empty((K, 1, 0))
    unused = np.empty((1 if name == "ee-init" else K, 0))
    if name == "ee-init":
        return transitions.design_T(batch, "all"), unused, unused, np.ascontiguousarray(stats.init_T[None])
    return (transitions.design_T(batch, "next"), unused, unused,
            np.ascontiguousarray(np.asarray(stats.counts, dtype=float).transpose(1, 2, 0)))


def _ee_weights(post, batch):
    """The fused kernel's entry-exit weights from a posterior (an emission without a fused row,
    the Student-t), as ``EntryExitTransitions.m_step`` forms them in memory."""
    from types import SimpleNamespace

    # gamma_t(i) - q_term[t, i] = p(rho_t = i, eps_t = 0): the last rounding error clipped, as in memory
    stay = np.maximum(post.gamma[batch.prev_rows] - post.q_term, 0.0)
    return SimpleNamespace(stay_T=np.ascontiguousarray(stay.T), term_T=np.ascontiguousarray(post.q_term.T),
                           init_T=np.ascontiguousarray(np.vstack([post.q_init, post.first_gamma]).T))


def chunk_newton_pass(chunk, e_parts, design, specs) -> list:
    """A chunk's contribution to a Newton pass of every solve in ``specs`` ((feed name, spec)
    pairs): the chunk's E-step weights recomputed from ``e_parts``, then each solve's sums."""
    from contacthmm.stream.cache import chunk_batch
    from contacthmm.stream.statistics import switching_chunk_statistics

    batch = chunk_batch(chunk, design)
    stats = switching_chunk_statistics(e_parts, batch)
    K = e_parts[2].n_modes
    return [chunk_pass_sums(spec, *_feed(name, e_parts[1], batch, stats, K)) for name, spec in specs]


def chunk_design(chunk, transitions, design) -> tuple:
    """A chunk's part of :func:`design_pass`."""
    from contacthmm.stream.cache import chunk_batch

    batch = chunk_batch(chunk, design)
    return (transitions.design_absmax(batch, "next"), transitions.design_absmax(batch, "all"),
            int(np.sum(batch.lengths)) - len(batch.lengths), len(batch.lengths), batch.features[batch.first_rows])


def design_pass(transitions, design, chunks):
    """One pass over the design of the chunks of ``chunks`` (a chunk map; no E-step: the design
    depends only on the data and the part's fixed standardisation): max |phi_j| of every column for the transitions' rows
    ("next") and all rows ("all"), the numbers of transitions and sequences, and the raw
    transition features of every sequence's first row (S, F) in the global order."""
    nxt = alls = None
    n_tr = n_seq = 0
    first = []
    for a, b, n_t, n_s, f in chunks(chunk_design, transitions, design):
        nxt = a if nxt is None else np.maximum(nxt, a)
        alls = b if alls is None else np.maximum(alls, b)
        n_tr, n_seq = n_tr + n_t, n_seq + n_s
        first.append(f)
    return {"next": nxt, "all": alls, "n_transitions": n_tr, "n_sequences": n_seq, "first": np.concatenate(first)}


def _newton_passes(solves, names, e_parts, design, chunks) -> int:
    """Run the solves' Newton loops side by side, one pass over the chunks serving every solve
    that waits for one (``names``: each solve's feed, :func:`_feed`)."""
    passes = 0
    while any(s.level >= 0 for s in solves):
        active = [(s, name) for s, name in zip(solves, names) if s.level >= 0]
        for s, _ in active:
            s.start_pass()
        specs = [(name, s.spec()) for s, name in active]
        for parts in chunks(chunk_newton_pass, e_parts, design, specs):
            for (s, _), part in zip(active, parts):
                s.add(part)
        for s, _ in active:
            s.finish_pass()
        passes += 1
    return passes


def ee_transition_m_step(transitions, e_parts, design, chunks, info: dict, *,
                         max_iter: int = lg.NEWTON_STEPS_PER_EM_ITERATION) -> int:
    """STARHMM-EE's transition M-step (``EntryExitTransitions.fit_weights``) over a source, in place.

    Parameters
    ----------
    transitions : EntryExitTransitions
        Updated in place (``theta_term_``, ``theta_init_``).
    e_parts : (initial, transitions, emission)
        The parts of the iteration's E-step, from which every pass recomputes the weights.
    design : Design
    chunks : SerialMap or DaskMap
        The chunk map of the fit (:mod:`contacthmm.stream.executor`).
    info : dict
        :func:`design_pass` of the source.
    max_iter : int
        Newton steps of each regression (the in-memory M-step's).

    Returns
    -------
    int
        Passes made over the chunks.
    """
    K, F1 = transitions.theta_term_.shape
    l2, n_tr = float(transitions.l2), info["n_transitions"]
    term = _Solve(kern.LOGISTIC, transitions.theta_term_.reshape(K, F1), n_tr, F1, 1, l2, max_iter, info["next"])
    init = _Solve(kern.SOFTMAX, transitions.theta_init_.reshape(1, K * F1), n_tr + info["n_sequences"], F1, K, l2,
                  max_iter, info["all"])
    passes = _newton_passes((term, init), ("ee-term", "ee-init"), e_parts, design, chunks)
    transitions.theta_term_ = term.X.reshape(transitions.theta_term_.shape)
    transitions.theta_init_ = init.X.reshape(transitions.theta_init_.shape)
    return passes


def std_transition_m_step(transitions, e_parts, design, chunks, info: dict, *,
                          max_iter: int = lg.NEWTON_STEPS_PER_EM_ITERATION) -> int:
    """STARHMM-STD's transition M-step (``SoftmaxTransitions``: one soft-target softmax per source
    mode on the pairwise marginals xi_t(i, j)) over a source, in place; arguments as
    :func:`ee_transition_m_step`."""
    K, _, F1 = transitions.theta_.shape
    solve = _Solve(kern.SOFTMAX, transitions.theta_.reshape(K, K * F1), info["n_transitions"], F1, K,
                   float(transitions.l2), max_iter, info["next"])
    passes = _newton_passes((solve,), ("std",), e_parts, design, chunks)
    transitions.theta_ = solve.X.reshape(transitions.theta_.shape)
    return passes
