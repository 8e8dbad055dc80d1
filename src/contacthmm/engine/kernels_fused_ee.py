"""The fused EM kernel of STARHMM-EE: entry-exit terms, emission densities, scaled
forward-backward and every M-step's weights in one pass per sequence (private; used by
``contacthmm.engine.em_stats.row_ee_em_statistics`` and ``ee_em_statistics``).

The kernel is a template (:data:`EE_TEMPLATE`, built by :mod:`contacthmm.engine.generated`)
into which an emission's two rows are spliced, the same two as the dense fused kernel's
(:mod:`contacthmm.engine.kernels_fused`): ``log_density(y, t, X, p_1, ..., p_n, k, r)`` and
``statistics(y, t, X, p_1, ..., p_n, gamma, G, scratch)``, called once per step and mode and
once per step.  A row that also declares its lane log-density row and the *block form* of its
statistics row (``"lane_log_density"``, ``"block_statistics"``, :data:`BLOCK_ROW_ENTRIES`;
defined in :mod:`contacthmm.parts.rows_gaussian`) gets :data:`EE_BLOCK_TEMPLATE`: the sequence
is copied once into a block of [x; y] columns and each row runs over all its steps (the lane row
from column 0, m = n), loops over the steps innermost so that they vectorise.  The
linear-Gaussian residual (log b_t(k) = const_k - 1/2 ||L_k^-1 (y_t - A_k x_t)||^2, its Gram
statistics G_k += gamma_t(k) z_t z_t^T of z_t = [x_t, y_t]) is the block template's instance
(:func:`gaussian_row`, :func:`ee_em_statistics`), and so is the Student-t residual; an emission
with only its per-step rows runs :data:`EE_TEMPLATE` (both through :func:`row_ee_em_statistics`).

Transitions are entry-exit, A_t = diag(1 - e_t) + e_t init_t^T, with the terms evaluated here
at the design column phi_t+1 of each transition (``PhiT`` (F+1, n_transitions)):

    z_i = theta_term_i . phi,  e_i = sigmoid(-z_i),  1 - e_i = sigmoid(z_i)
    init_j = softmax_j(theta_init_j . phi)

(with a = exp(-|z|): e = a / (1 + a) for z >= 0, 1 / (1 + a) otherwise, and 1 - e the other
one, so both keep full relative precision; the probabilities are all the scaled recursion needs,
no logarithm is taken).  Per sequence:

1. the K densities of every step by the emission's row, shifted by their per-step maximum, and
   the entry-exit terms of every transition, exponentials computed in vectorised loops over
   the steps by :func:`contacthmm.engine.vector_math.exp_fma` (an argument below ``EXP_MIN``
   gives 0, as the exact exponential nearly does: a step left with no usable mode then fails,
   see below);
2. the scaled forward recursion, O(K) per step:
   alpha_t+1(j) = [alpha_t(j) (1 - e_t(j)) + init_t(j) sum_i alpha_t(i) e_t(i)] b~_t+1(j) / c_t+1;
3. the scaled backward recursion, then, in a pass over the steps, the transition weights in
   the layout of ``EntryExitTransitions.fit_weights`` (K rows, one column per transition):

       stay_T[i, t] = p(rho_t = i, eps_t = 0 | data) = alpha_t(i) (1 - e_t(i)) b~_t+1(i) beta_t+1(i) / c_t+1
       term_T[i, t] = p(rho_t = i, eps_t = 1 | data) = alpha_t(i) e_t(i) E_t / c_t+1
       init_T[j, t] = p(eps_t = 1, rho_t+1 = j | data) = L_t init_t(j) b~_t+1(j) beta_t+1(j) / c_t+1

   with E_t = sum_j init_t(j) b~_t+1(j) beta_t+1(j) and L_t = sum_i alpha_t(i) e_t(i);
4. gamma_t, used at once: the first-step posteriors (also written to the last S columns of
   ``init_T``, the initiation targets of the first mode), n_k += gamma_t(k), the emission's
   statistics by its statistics row, and (when asked: a row that declares ``"needs_gamma"``)
   the per-step posteriors themselves.

Scratch is allocated once per call of the kernel (a range of chunks, one per thread), each
sequence packed mode-major ([k * n + u] for its n steps), so that the loops over steps are
innermost and vectorise; only the forward and backward chains are step-by-step.

A sequence whose scaled recursion under- or overflows is flagged in ``failed`` and adds nothing
to the statistics (its columns of the weights may hold partial values): the caller
recomputes it in log space and overwrites them.  As in ``kernels_fused``, sums are kept per
chunk of ``SEQUENCES_PER_CHUNK`` sequences and added in chunk order, so the result is the same
for any number of threads.  The threads take the chunks one at a time (``engine.claim``) and
run the one ``nogil`` kernel on them (``engine.threads.run_shares``; no ``prange`` twin, which
would compile it a second time).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from contacthmm.engine import generated
from contacthmm.engine.claim import claim, new_counter
from contacthmm.engine.kernels_fused import SEQUENCES_PER_CHUNK, reduce_chunks
from contacthmm.engine.threads import n_threads, run_shares
# (the generated kernel imports these from here, with this module's helpers)
from contacthmm.engine.vector_math import EXP_MIN, exp_fma, log_fma, row_max  # noqa: F401
from contacthmm.parts.rows_entry_exit import entry_exit_probabilities
from contacthmm.parts.rows_gaussian import (
    GRAM_FASTMATH, residual_gaussian_lane_row, residual_gaussian_row, residual_gram_block_statistics,
    residual_gram_statistics,
)

#: Smallest normal double: a step normaliser c_t below it is treated as an underflow (the
#: sequence goes to the log-space path), which keeps log_fma's argument normal.
TINY = float(np.finfo(np.float64).tiny)
#: Largest double: a normaliser or backward message above it has overflowed.
HUGE = float(np.finfo(np.float64).max)

#: The weight sums may be reassociated (so that LLVM vectorises them), as the Gaussian rows'
#: Gram sums are; nothing else here is.
_GRAM_FASTMATH = GRAM_FASTMATH


@njit(cache=True)
def _load_sequence(y, X, t0, n, Zb):
    """Zb[i, u] = z_t0+u[i] with z = [x, y], u < n: the sequence's data, one contiguous row per column."""
    R = X.shape[1]
    Dy = y.shape[1]
    for i in range(R):
        Zi = Zb[i]
        Xi = X[t0:t0 + n, i]
        for u in range(n):
            Zi[u] = Xi[u]
    for i in range(Dy):
        Zi = Zb[R + i]
        yi = y[t0:t0 + n, i]
        for u in range(n):
            Zi[u] = yi[u]


@njit(cache=True, fastmath=_GRAM_FASTMATH)
def _add_weights(gam, n, K, w):
    """w[k] += sum_u gam[k*n + u] (the sum reassociated, so that it vectorises)."""
    for k in range(K):
        gk = gam[k * n:(k + 1) * n]
        acc = 0.0
        for u in range(n):
            acc += gk[u]
        w[k] += acc


@njit(cache=True)
def _forward(log_pi, s, n, B, e, st, ini, alpha, cs, icw):
    """Scaled forward recursion of sequence s: alpha[k*n + u] = p(rho_u = k | x_1:u), the
    normalisers cs[u] = c_u and icw[u] = 1 / c_u.  False when a step's sum under- or
    overflows.

    The recursion is linear, so step u is computed from the *unnormalised* a_u-1 and multiplied
    by 1 / c_u-1 afterwards: the division then runs beside the step's products instead of
    before them (it is the longest latency of the chain)."""
    K = log_pi.shape[1]
    m = n - 1
    tot = 0.0
    for k in range(K):
        v = np.exp(log_pi[s, k]) * B[k * n]
        alpha[k * n] = v
        tot += v
    for u in range(1, n):
        if not (TINY <= tot <= HUGE):
            return False
        cs[u - 1] = tot
        inv = 1.0 / tot
        icw[u - 1] = inv
        leave = 0.0
        for k in range(K):
            leave += alpha[k * n + u - 1] * e[k * m + u - 1]
        tot = 0.0
        for k in range(K):
            v = (alpha[k * n + u - 1] * st[k * m + u - 1] + ini[k * m + u - 1] * leave) * B[k * n + u] * inv
            alpha[k * n + u] = v
            tot += v
    if not (TINY <= tot <= HUGE):
        return False
    cs[n - 1] = tot
    icw[n - 1] = 1.0 / tot
    for k in range(K):
        for u in range(n):
            alpha[k * n + u] *= icw[u]
    return True


@njit(cache=True)
def _backward(K, n, B, e, st, ini, beta, icw, ent):
    """Scaled backward recursion of the sequence (beta[k*n + u]) with icw[u] = 1 / c_u; keeps
    ent[u] = E_u / c_u+1 for :func:`_transition_weights`.  False when a message overflows.

    One loop over the modes per step: E_u-1 = sum_k init_u-1(k) b~_u(k) beta_u(k) is summed
    while beta_u is formed."""
    m = n - 1
    nxt = 0.0
    for k in range(K):
        beta[k * n + n - 1] = 1.0
        nxt += ini[k * m + m - 1] * B[k * n + n - 1]
    for u in range(n - 2, -1, -1):
        inv = icw[u + 1]
        enter = nxt * inv
        ent[u] = enter
        nxt = 0.0
        total = 0.0
        for k in range(K):
            v = st[k * m + u] * B[k * n + u + 1] * beta[k * n + u + 1] * inv + e[k * m + u] * enter
            beta[k * n + u] = v
            total += v
            # (at u = 0 this reads a neighbouring entry and the sum is not used)
            nxt += ini[k * m + u - 1] * B[k * n + u] * v
        if not total <= HUGE:                   # overflow (or NaN)
            return False
    return True


@njit(cache=True)
def _transition_weights(K, n, tr0, B, e, st, ini, alpha, beta, icw, ent, lv, stay_T, term_T, init_T):
    """The M-step's weights of the sequence's transitions, columns tr0 .. tr0+n-2 (see the module
    docstring); loops over steps innermost, contiguous stores."""
    m = n - 1
    for u in range(m):
        lv[u] = 0.0
    for k in range(K):
        ak = alpha[k * n:k * n + m]
        ek = e[k * m:(k + 1) * m]
        for u in range(m):
            lv[u] += ak[u] * ek[u]
    ic1 = icw[1:n]
    for k in range(K):
        srow = stay_T[k, tr0:tr0 + m]
        trow = term_T[k, tr0:tr0 + m]
        irow = init_T[k, tr0:tr0 + m]
        ak = alpha[k * n:k * n + m]
        B1 = B[k * n + 1:(k + 1) * n]          # step u + 1
        b1 = beta[k * n + 1:(k + 1) * n]
        ek = e[k * m:(k + 1) * m]
        sk = st[k * m:(k + 1) * m]
        ik = ini[k * m:(k + 1) * m]
        for u in range(m):
            bb = B1[u] * b1[u] * ic1[u]
            srow[u] = ak[u] * sk[u] * bb
            trow[u] = ak[u] * ek[u] * ent[u]
            irow[u] = lv[u] * ik[u] * bb



#: The kernel's source (:data:`EE_TEMPLATE`, :data:`EE_BLOCK_TEMPLATE`), its three row-dependent
#: stages left as markers: the scratch of the rows, the densities, the statistics.
_EE_SOURCE = """
@njit(cache={cache}, nogil=True)
def ee_em_statistics_chunks(next_chunk, log_pi, PhiT, theta_term, theta_init, y, X, {params}offsets,
                            log_lik, stay_T, term_T, init_T, first, failed, gram, weight, gamma_out, statistics):
    \"\"\"The sequences of the chunks taken from the counter ``next_chunk`` (``engine.claim``) until
    none is left (``SEQUENCES_PER_CHUNK`` consecutive sequences each): their per-sequence
    outputs, the statistics rows' sums of the sequences of chunk c added to gram[c] (K, Q, Q,
    lower triangles) and weight[c] (K,), and gamma_out[t] (T, K) the per-step posteriors unless
    it has no rows.  Releases the GIL, so that threads can share the chunks.

    ``statistics`` False: the forward pass alone, which writes ``log_lik`` and ``failed`` only
    (scoring shares the kernel EM compiled; the weight arrays may then have no columns).

    The loop over the sequences and the per-sequence pass are one function: every separately
    compiled function is optimised and turned into machine code again inside each caller, so
    each level of a call chain adds compile time to the first run (not run time).\"\"\"
    n_seq, K = log_pi.shape
    Dy = y.shape[1]
    R = X.shape[1]
    n_tr = stay_T.shape[1]
    n_chunks = gram.shape[0]
    keep = gamma_out.shape[0] > 0
    longest = 1
    for s in range(n_seq):
        longest = max(longest, offsets[s + 1] - offsets[s])
    nk = longest * K
    # scratch, reused by every sequence of the range (each packed as [mode * length + step])
    alpha = np.empty(nk)
    beta = np.empty(nk)
    B = np.empty(nk)
    e = np.empty(nk)
    st = np.empty(nk)
    ini = np.empty(nk)
    zt = np.empty(nk)
    zi = np.empty(nk)
    ex = np.empty(nk)
    sc = np.empty(2 * nk)
    mxs = np.empty(longest)
    cs = np.empty(longest)
    lcs = np.empty(longest)
@SCRATCH@
    while True:
        c = claim(next_chunk)
        if c >= n_chunks:
            break
        for s in range(c * SEQUENCES_PER_CHUNK, min(n_seq, (c + 1) * SEQUENCES_PER_CHUNK)):
            t0 = offsets[s]
            n = offsets[s + 1] - t0
            m = n - 1
            tr0 = t0 - s
            failed[s] = False
            # densities (layout [k*n + u]) by the emission's row, then shifted by their per-step
            # maximum; the entry-exit terms (layout [k*m + u])
@DENSITIES@
            row_max(B, K, n, mxs)
            total = 0.0
            for u in range(n):
                total += mxs[u]
            if not np.isfinite(total):                    # NaN or infinite densities: the log-space path
                failed[s] = True
                continue
            # a density that far below the step's best (EXP_MIN) is 0 (as np.exp gives), so that a
            # step with no usable mode fails instead of being mis-scaled
            for k in range(K):
                Bk = B[k * n:(k + 1) * n]
                for u in range(n):
                    v = Bk[u] - mxs[u]
                    Bk[u] = exp_fma(v) if v > EXP_MIN else 0.0
            # a non-finite design column fails the sequence: the caller's fallback checks the
            # columns of every failed sequence (so the whole phi^T is not scanned every iteration)
            if m > 0 and entry_exit_probabilities(PhiT, theta_term, theta_init, tr0, m, zt, zi, ex, sc, e, st, ini) > 0:
                failed[s] = True
                continue
            if not _forward(log_pi, s, n, B, e, st, ini, alpha, cs, lcs):
                failed[s] = True
                continue
            if not statistics:
                ll = 0.0
                for u in range(n):
                    ll += log_fma(cs[u])
                log_lik[s] = ll + total
                continue
            if not _backward(K, n, B, e, st, ini, beta, lcs, ex):
                failed[s] = True
                continue
            _transition_weights(K, n, tr0, B, e, st, ini, alpha, beta, lcs, ex, zt, stay_T, term_T, init_T)
            # the sequence succeeded: log-likelihood, gamma (into alpha), first-step posteriors,
            # the emission's statistics
            for u in range(n):
                lcs[u] = log_fma(cs[u])                # (1 / c_u is no longer needed)
            ll = 0.0
            for u in range(n):
                ll += lcs[u]
            log_lik[s] = ll + total
            for u in range(n):
                sc[u] = 0.0
            for k in range(K):
                ak = alpha[k * n:(k + 1) * n]
                bk = beta[k * n:(k + 1) * n]
                for u in range(n):
                    ak[u] *= bk[u]
                    sc[u] += ak[u]
            for k in range(K):
                ak = alpha[k * n:(k + 1) * n]
                for u in range(n):
                    ak[u] /= sc[u]                        # gamma_u(k)
            for k in range(K):
                first[s, k] = alpha[k * n]
                init_T[k, n_tr + s] = alpha[k * n]
            if keep:
                for k in range(K):
                    ak = alpha[k * n:(k + 1) * n]
                    for u in range(n):
                        gamma_out[t0 + u, k] = ak[u]
            _add_weights(alpha, n, K, weight[c])
@STATISTICS@
"""

_IMPORTS = ("from contacthmm.engine.kernels_fused_ee import (\n"
            "    EXP_MIN, SEQUENCES_PER_CHUNK, _add_weights, _backward, _forward, _load_sequence,\n"
            "    _transition_weights, claim, entry_exit_probabilities, exp_fma, log_fma, row_max,\n"
            ")\n")

#: The per-step rows (the dense fused template's two rows, :mod:`contacthmm.engine.kernels_fused`):
#: the row called once per step and mode, the statistics row once per step.
_STEP_STAGES = {
    "@SCRATCH@": """    r = np.empty(Dy)
    lb = np.empty(K)
    scratch = np.empty(R + Dy + K)""",
    "@DENSITIES@": """            for k in range(K):
                Bk = B[k * n:(k + 1) * n]
                for u in range(n):
                    Bk[u] = {row}(y, t0 + u, X, {params}k, r)""",
    "@STATISTICS@": """            g = gram[c]
            for u in range(n):
                for k in range(K):
                    lb[k] = alpha[k * n + u]
                {stats}(y, t0 + u, X, {params}lb, g, scratch)""",
}

#: The lane log-density row and the block statistics row (:mod:`contacthmm.parts.rows_gaussian`,
#: "block form"): the sequence copied into a block of [x; y] columns once, each row called once
#: per sequence (and mode).
_BLOCK_STAGES = {
    "@SCRATCH@": """    Zb = np.empty((R + Dy, longest))
    res = np.empty((Dy, longest))
    wv = np.empty(longest)
    tmp = np.empty(longest)""",
    "@DENSITIES@": """            _load_sequence(y, X, t0, n, Zb)
            for k in range(K):
                {row}(Zb, R, 0, n, {params}k, res, wv, B[k * n:(k + 1) * n])""",
    # (gamma, in alpha, is not read again: the row may overwrite it)
    "@STATISTICS@": """            {stats}(Zb, R, n, {params}alpha, gram[c], res, wv, tmp)""",
}


def _template(stages: dict) -> generated.Template:
    source = _EE_SOURCE
    for marker, code in stages.items():
        source = source.replace(marker, code)
    return generated.Template("ee_em_statistics_chunks", source, imports=_IMPORTS)


#: STARHMM-EE's fused kernel around an emission's per-step rows ``log_density(y, t, X, p..., k,
#: r)`` and ``statistics(y, t, X, p..., gamma, G, scratch)``.
EE_TEMPLATE = _template(_STEP_STAGES)
#: The same kernel around the lane log-density row (over a sequence's block) and the block
#: statistics row.
EE_BLOCK_TEMPLATE = _template(_BLOCK_STAGES)

#: The entries of a row that select :data:`EE_BLOCK_TEMPLATE`.
BLOCK_ROW_ENTRIES = ("lane_log_density", "block_statistics")


_KERNELS: dict = {}


def row_kernel(row: dict):
    """The compiled kernel of an emission's row: of its block rows where it declares both
    (:data:`BLOCK_ROW_ENTRIES`), else of its per-step rows.  Built (or loaded from the disk
    cache) when first asked for (:func:`contacthmm.engine.generated.kernel`), then looked up
    here (an E-step of 15 short pushes takes ~150 us: the generator's locked lookup would be 1 %
    of it)."""
    if all(name in row for name in BLOCK_ROW_ENTRIES):
        key = (row["lane_log_density"], row["block_statistics"], len(row["parameters"]), True)
    else:
        key = (row["log_density"], row["statistics"], len(row["parameters"]), False)
    kernel = _KERNELS.get(key)
    if kernel is None:
        kernel = _KERNELS[key] = generated.kernel(key[:2], key[2], EE_BLOCK_TEMPLATE if key[3] else EE_TEMPLATE)
    return kernel


def gaussian_row(Aem, Linv, const) -> dict:
    """The rows of the linear-Gaussian emission (:mod:`contacthmm.parts.rows_gaussian`), per step
    and in block form: the Gram statistics of z = [x, y], Q = R + Dy."""
    return {"row": "residual-gaussian", "log_density": residual_gaussian_row, "statistics": residual_gram_statistics,
            "lane_log_density": residual_gaussian_lane_row, "block_statistics": residual_gram_block_statistics,
            "statistics_size": Aem.shape[1] + Aem.shape[2], "n_modes": Aem.shape[0], "parameters": (Aem, Linv, const)}


def new_outputs(n_seq: int, n_tr: int, K: int):
    """Uninitialised per-sequence outputs of the kernels, (log_lik (S,), stay_T (K, n_tr), term_T
    (K, n_tr), init_T (K, n_tr + S), first (S, K), failed (S,)): every entry is written by the
    kernel or, for a failed sequence, by the caller's log-space fallback."""
    return (np.empty(n_seq), np.empty((K, n_tr)), np.empty((K, n_tr)), np.empty((K, n_tr + n_seq)),
            np.empty((n_seq, K)), np.empty(n_seq, dtype=np.bool_))


#: ``gamma_out`` when the posteriors are not kept: no rows (the kernel writes none).
_NO_GAMMA = np.empty((0, 1))


def row_ee_em_statistics(row: dict, threads: bool, log_pi, PhiT, theta_term, theta_init, y, X, offsets,
                         log_lik, stay_T, term_T, init_T, first, failed, gamma=None, statistics=True):
    """EM statistics of STARHMM-EE for every sequence by the kernel generated from an emission's
    row (:func:`row_kernel`), the chunks of sequences split over ``numba.get_num_threads()``
    threads when ``threads``.

    Parameters
    ----------
    row : dict
        The emission's rows and parameters (``row_parameters()``: ``"log_density"``,
        ``"statistics"``, ``"statistics_size"`` Q, ``"n_modes"`` K, ``"parameters"``; optionally
        the block forms, :data:`BLOCK_ROW_ENTRIES`).
    log_pi : (S, K)          log first-mode probabilities
    PhiT : (F+1, n_tr)       design columns phi_t+1 of every transition, in order
    theta_term, theta_init : (K, F+1)
    y : (T, Dy), X : (T, R)  targets and regressors of every step
    offsets : (S + 1,)
    log_lik (S,), stay_T (K, n_tr), term_T (K, n_tr), init_T (K, n_tr + S), first (S, K), failed (S,)
        Outputs, overwritten (:func:`new_outputs`; reused across EM iterations by the caller,
        so that no page of them is allocated anew): see the module docstring.
    gamma : (T, K) or None
        Also the per-step posteriors of the sequences that succeed, written here.
    statistics : bool
        False: the log-likelihoods alone (the forward pass; nothing else is written).

    Returns
    -------
    G (K, Q, Q) the row's statistics (symmetric), weight (K,) sum_t gamma_t(k) -- sums over the
    sequences that did not fail.
    """
    n_seq, K = log_pi.shape
    Q = int(row["statistics_size"])
    n_chunks = (n_seq + SEQUENCES_PER_CHUNK - 1) // SEQUENCES_PER_CHUNK
    gram, weight = np.zeros((n_chunks, K, Q, Q)), np.zeros((n_chunks, K))
    gamma_out = _NO_GAMMA if gamma is None else gamma
    params = generated.row_arguments(row)
    kernel = row_kernel(row)
    args = (new_counter(), log_pi, PhiT, theta_term, theta_init, y, X, *params, offsets, log_lik, stay_T, term_T,
            init_T, first, failed, gram, weight, gamma_out, bool(statistics))
    if threads:
        run_shares(lambda _: kernel(*args), n_threads(n_chunks))
    else:
        kernel(*args)
    return reduce_chunks(gram, weight)


def ee_em_statistics(log_pi, PhiT, theta_term, theta_init, y, X, Aem, Linv, const, offsets,
                     log_lik, stay_T, term_T, init_T, first, failed, statistics=True):
    """EM statistics of STARHMM-EE for every sequence with the linear-Gaussian emission (the
    template's instance with the block rows of :mod:`contacthmm.parts.rows_gaussian`), the chunks
    of sequences split over ``numba.get_num_threads()`` threads.

    Parameters
    ----------
    Aem : (K, Dy, R), Linv : (K, Dy, Dy) (inverse lower Cholesky factors), const : (K,)
        The emission's parameters; the others as :func:`row_ee_em_statistics`.

    Returns
    -------
    gram (K, P, P), weight (K,) -- sums over the sequences that did not fail.
    """
    return row_ee_em_statistics(gaussian_row(Aem, Linv, const), True, log_pi, PhiT, theta_term, theta_init, y, X,
                                offsets, log_lik, stay_T, term_T, init_T, first, failed, statistics=statistics)


def ee_em_statistics_serial(log_pi, PhiT, theta_term, theta_init, y, X, Aem, Linv, const, offsets,
                            log_lik, stay_T, term_T, init_T, first, failed, statistics=True):
    """``ee_em_statistics`` on the calling thread (small batches); the same numbers."""
    return row_ee_em_statistics(gaussian_row(Aem, Linv, const), False, log_pi, PhiT, theta_term, theta_init, y, X,
                                offsets, log_lik, stay_T, term_T, init_T, first, failed, statistics=statistics)
