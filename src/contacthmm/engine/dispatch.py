"""Which kernel computes a model's E-step: chosen by the rows its parts declare, never by their class.

A part declares its compiled row with ``row_parameters(...)``, a dict whose ``"row"`` names the
row and holds its parameters (:mod:`contacthmm.parts.rows_gaussian`,
:mod:`contacthmm.parts.rows_entry_exit`).  The rows the fused EM kernels compile in:

=================================  ==========================================================
part and row                       what the part then provides besides its ``row_parameters``
=================================  ==========================================================
emission ``"residual-gaussian"``   ``density_arrays(batch)`` -> (y, X, A, Linv, const), and an
                                   ``m_step`` that takes the Gram statistics
                                   (:class:`~contacthmm.engine.em_stats.EMStatistics`); its
                                   row also declares its lane rows (below)
transitions ``"log-constant"``     ``log_transitions(batch)``: dense, one matrix per sequence
                                   (stationary, or one per mass setting)
transitions ``"entry-exit"``       ``design_T(batch, "next")``, the design columns (F+1,
                                   n_transitions), and an ``m_step`` that takes
                                   :class:`~contacthmm.engine.em_stats.EEStatistics`
=================================  ==========================================================

An emission whose row declares a row function (``"log_density"``: the per-step log-density as
plain numba-compatible Python) gets its (T, K) log-likelihoods from a kernel generated from it
(:mod:`contacthmm.engine.generated`) on the general path below.  One that also declares its
statistics row (``"statistics"``, with ``"statistics_size"``; :data:`FUSED_ROW_ENTRIES`) runs
EM with ``"log-constant"`` transitions on the fused kernel generated from both rows
(:func:`contacthmm.engine.em_stats.row_em_statistics`), its ``m_step`` taking the
:class:`~contacthmm.engine.em_stats.EMStatistics` whose ``gram`` holds its own statistics, and
EM and scoring with ``"entry-exit"`` transitions on the STARHMM-EE kernel generated from them
(:func:`contacthmm.engine.em_stats.row_ee_em_statistics`), its ``m_step`` taking the
:class:`~contacthmm.engine.em_stats.EEStatistics`.

The lane kernel (:mod:`contacthmm.engine.kernels_lanes`, ``LANES`` sequences side by side in the
SIMD lanes) serves an emission whose row declares its *lane rows*, ``"lane_log_density"`` and
``"lane_statistics"`` (:data:`~contacthmm.engine.em_stats.LANE_ROW_ENTRIES`, with
``"parameters"`` and ``"n_modes"``), with ``"log-constant"`` transitions: :func:`lane_layout`
then lays the batch's targets and regressors out once per fit, and the E-step runs the lane
kernel generated from the lane rows where the layout pays (else the one-sequence fused kernel).
The residual Gaussian (its lane rows in :mod:`contacthmm.parts.rows_gaussian`) and the Student-t
residual (:mod:`contacthmm.parts.emission_student_t`) declare them; a row that does also declares
the fused kernel's rows (:data:`FUSED_ROW_ENTRIES`) unless it is the residual Gaussian's, since
a failed lane is recomputed from the posteriors by its one-step statistics row.  The STARHMM-EE
kernel runs a row's lane log-density row and the block form of its statistics row where it
declares both (``"block_statistics"``, :data:`contacthmm.engine.kernels_fused_ee.BLOCK_ROW_ENTRIES`),
else its per-step rows.

Every other combination -- a part without ``row_parameters``, a row the kernels do not know
(``"softmax"`` transitions, a matrix per step), or a subclass that overrides a part's maths but
not its row (:func:`part_row`) -- runs the general log-space path: the emission's
``log_likelihoods(batch)`` (T, K) array, the transitions' ``log_transitions(batch)`` and
:func:`contacthmm.engine.messages.smooth`, with each part's own M-step on the
:class:`~contacthmm.engine.messages.Posterior`.
"""

from __future__ import annotations

import weakref

import numpy as np

from contacthmm.engine import em_stats, messages

#: The emission row of the fused EM kernels.
RESIDUAL_GAUSSIAN = "residual-gaussian"
#: Transition rows: dense with one matrix per sequence, and the entry-exit form.
LOG_CONSTANT, ENTRY_EXIT = "log-constant", "entry-exit"

#: What the fused kernels compute from, per kind of part: the methods whose maths a row stands for.
EMISSION_MATHS = ("log_likelihoods", "m_step")
TRANSITION_MATHS = ("log_transitions", "m_step")


def part_row(part, maths, *args) -> dict | None:
    """The part's compiled-row parameters (``part.row_parameters(*args)``), or None for a part
    that has no compiled row.

    A row stands for the maths of the class that defines ``row_parameters``: a subclass that
    overrides one of the methods ``maths`` (a name or a tuple of names: its log-probabilities,
    its M-step) below that class, but not the row, gets None too, so that its own maths run
    (the general path) instead of the row it inherited.
    """
    mro = type(part).__mro__

    def owner(name):
        return next((i for i, cls in enumerate(mro) if name in vars(cls)), None)

    row_owner = owner("row_parameters")
    if row_owner is None:
        return None
    for name in (maths,) if isinstance(maths, str) else maths:
        maths_owner = owner(name)
        if maths_owner is not None and maths_owner < row_owner:
            return None
    return part.row_parameters(*args)


_ROWS = weakref.WeakKeyDictionary()


def row_kind(part, maths, *args) -> tuple[str | None, frozenset]:
    """(the row's name, the names of the entries it declares) of a part, or (None, frozenset())
    without a row (:func:`part_row`): e.g. ``"log_density"`` in the entries when the row
    declares a row function, ``"statistics"`` when it also declares its statistics row.

    A row's name and entries are a property of the part's class: they are asked once per class
    and maths and remembered, so that an E-step does not compute the row's parameters (a
    Cholesky factorisation per mode for a Gaussian) only to learn its name.
    """
    known = _ROWS.setdefault(type(part), {})
    key = maths if isinstance(maths, str) else tuple(maths)
    if key not in known:
        row = part_row(part, maths, *args)
        known[key] = (None, frozenset()) if row is None else (row.get("row"), frozenset(row))
    return known[key]


#: The entries of an emission row that the generated fused EM kernel compiles in.
FUSED_ROW_ENTRIES = frozenset({"log_density", "statistics", "statistics_size", "parameters", "n_modes"})


def _emission_fused(emission) -> str | None:
    """``"gaussian"`` for the residual-Gaussian row (its hand-written block kernels and the fused,
    entry-exit and lane templates' Gaussian instances), ``"rows"`` for an emission whose row
    declares what the generated fused kernel needs (:data:`FUSED_ROW_ENTRIES`), else None."""
    name, entries = row_kind(emission, EMISSION_MATHS)
    if name == RESIDUAL_GAUSSIAN:
        return "gaussian"
    return "rows" if FUSED_ROW_ENTRIES <= entries else None


def _masses(batch) -> np.ndarray:
    # a transition row of mass-indexed parts is asked at the batch's masses (zeros when the
    # batch has none: parts that do not use the mass ignore them)
    return np.zeros(batch.n_sequences) if batch.mass is None else np.asarray(batch.mass, dtype=float)


def fused_kind(parts, batch) -> str | None:
    """``"dense"`` or ``"entry-exit"`` when a fused EM kernel serves the parts (module docstring),
    else None (the general path)."""
    _, transitions, emission = parts
    emission_kind = _emission_fused(emission)
    if emission_kind is None:
        return None
    row = row_kind(transitions, TRANSITION_MATHS, _masses(batch))[0]
    if row == ENTRY_EXIT:
        return "entry-exit"
    return "dense" if row == LOG_CONSTANT else None


def _emission_lanes(emission) -> bool:
    """Whether the emission's row declares its lane rows (module docstring)."""
    return em_stats.LANE_ROW_ENTRIES | {"parameters", "n_modes"} <= row_kind(emission, EMISSION_MATHS)[1]


def uses_lanes(parts, batch) -> bool:
    """Whether the parts' EM can run on the lane kernel: the dense fused kernel serves them
    (:func:`fused_kind` ``"dense"``) and their emission declares its lane rows (module docstring)."""
    return fused_kind(parts, batch) == "dense" and _emission_lanes(parts[2])


def lane_layout(parts, batch) -> em_stats.LaneLayout | None:
    """The lane layout of the batch's targets and regressors, made once per fit, for parts that
    can use it (:func:`uses_lanes`); None for the others (they do not use it)."""
    if not uses_lanes(parts, batch):
        return None
    return em_stats.LaneLayout.build(batch.targets, batch.regressors, batch.lengths)


def _emission_data(emission, batch, layout):
    """(y, X, A, Linv, const) of the residual-Gaussian row; y = X = None when the layout holds
    the data (then the batch's arrays are not read)."""
    if layout is not None and layout.serves(emission.n_modes):
        p = emission.row_parameters()
        return None, None, p["A"], p["Linv"], p["const"]
    return emission.density_arrays(batch)       # (one factorisation of the covariances per E-step)


def _entry_exit_emission(emission, batch):
    """(row, y, X) of the fused STARHMM-EE kernel: the residual-Gaussian row's rows over its
    ``density_arrays``, or the emission's own rows (:data:`FUSED_ROW_ENTRIES`) over the batch's
    targets and regressors."""
    if _emission_fused(emission) == "gaussian":
        y, X, A, Linv, const = emission.density_arrays(batch)
        return em_stats.gaussian_ee_row(A, Linv, const), y, X
    return emission.row_parameters(), batch.targets, batch.regressors


def emission_log_likelihoods(emission, batch) -> np.ndarray:
    """The (T, K) emission log-likelihoods of the general path: by the kernel generated from the
    part's row function where it declares one (``"log_density"``, :mod:`contacthmm.engine.generated`;
    the row reads the batch's targets and regressors), else by the part's ``log_likelihoods``."""
    name, entries = row_kind(emission, EMISSION_MATHS)
    if "log_density" in entries and name != RESIDUAL_GAUSSIAN:
        from contacthmm.engine import generated

        return generated.emission_log_likelihoods(emission.row_parameters(), batch.targets, batch.regressors)
    return emission.log_likelihoods(batch)


def e_step(parts, batch, want: str = "posterior", layout: em_stats.LaneLayout | None = None):
    """The E-step of a model's parts (initial, transitions, emission) on a batch.

    Parameters
    ----------
    parts : (initial, transitions, emission)
    batch : Batch
    want : {"posterior", "log_likelihood", "statistics"}
        The smoothed posterior (:class:`~contacthmm.engine.messages.Posterior`), the
        per-sequence log-likelihoods (S,) (for entry-exit rows the forward pass of the fused
        STARHMM-EE kernel, :func:`~contacthmm.engine.em_stats.ee_log_likelihood`), or for EM
        the sufficient statistics: the fused kernel's (:class:`~contacthmm.engine.em_stats.EMStatistics` for dense transitions with
        one matrix per sequence, :class:`~contacthmm.engine.em_stats.EEStatistics` for
        entry-exit ones -- whose arrays are reused by the batch's next such E-step, so valid
        until then) where the parts' rows allow it (module docstring), else the posterior.
    layout : LaneLayout, optional
        The batch's lane layout (:func:`lane_layout`) for the dense fused kernel: with it the
        lane kernel runs where the layout serves the model.
    """
    if want not in ("posterior", "log_likelihood", "statistics"):
        raise ValueError(f"want must be 'posterior', 'log_likelihood' or 'statistics', got {want!r}")
    initial, transitions, emission = parts
    log_pi = initial.log_initial(batch)
    kind = fused_kind(parts, batch) if want != "posterior" else None
    if kind == "entry-exit" and want == "log_likelihood":
        # the forward pass of the kernel EM runs: scoring compiles nothing more
        tr = transitions.row_parameters(_masses(batch))
        return em_stats.row_ee_log_likelihood(log_pi, transitions.design_T(batch, "next"), tr["theta_term"],
                                              tr["theta_init"], *_entry_exit_emission(emission, batch),
                                              batch.lengths)
    if kind == "entry-exit":
        tr = transitions.row_parameters(_masses(batch))
        # the entry-exit terms are evaluated inside the fused kernel, whose output arrays are
        # reused from the batch's previous EM iteration
        last = batch.cached("ee_em_statistics", list)
        stats = em_stats.row_ee_em_statistics(log_pi, transitions.design_T(batch, "next"), tr["theta_term"],
                                              tr["theta_init"], *_entry_exit_emission(emission, batch),
                                              batch.lengths, out=last.pop() if last else None)
        last.append(stats)
        return stats
    trans = transitions.log_transitions(batch)
    if kind == "dense" and want == "statistics":
        # (scoring stays on the scaled forward pass: the statistics kernel on a layout made for
        # the batch would compile nothing more, but scored about 1.25x slower)
        if _emission_fused(emission) == "gaussian":
            stats = em_stats.em_statistics(log_pi, trans, *_emission_data(emission, batch, layout), batch.lengths,
                                           layout=layout)
        else:
            stats = em_stats.row_em_statistics(log_pi, trans, emission.row_parameters(), batch.targets,
                                               batch.regressors, batch.lengths, layout=layout)
        if stats is not None:
            return stats
    log_lik = emission_log_likelihoods(emission, batch)
    if want == "log_likelihood":
        return messages.log_likelihood(log_pi, trans, log_lik, batch.lengths)
    return messages.smooth(log_pi, trans, log_lik, batch.lengths)
