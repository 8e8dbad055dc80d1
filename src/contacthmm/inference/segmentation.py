"""Segmentation: which contact mode a fitted model sees at every step of every trajectory.

For each sequence s (a trajectory of a :class:`~contacthmm.models.switching.SwitchingModel`, a
demonstration of a :class:`~contacthmm.lfd.hmm.GaussianHMM`) and step t it holds

* the Viterbi mode  rho*_t = argmax over rho_1:N of p(rho_1:N | data)  (one joint path),
* the smoothed posterior  p(rho_t = k | all data of the sequence)  of every mode k,
* the filtered (online) posterior  p(rho_t = k | data up to step t),

and, from the Viterbi path, the contact *phases*: maximal runs of one mode with their first and
last step.  For trajectories with times (seconds), step t starts at the time of row t and ends
at that of row t+1: the tables then also give each step's start time and each phase's start and
end time.  Modes are numbered 0 ... K-1 exactly as ``describe()`` / ``contacthmm info`` number
them.  For a switching model "step t" is the step from row t to row t+1 of the trajectory (N
modes for N + 1 rows; the last row has no mode).

When the true modes are known (the simulators write ``meta:mode``), :attr:`Segmentation.agreement`
is the fraction of steps whose Viterbi mode matches the true label after the best one-to-one
matching of modes to labels (Hungarian algorithm, ``scipy.optimize.linear_sum_assignment`` on
the confusion counts); modes or labels left over count as wrong.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contacthmm.atomic import atomic_open
from contacthmm.engine import messages
from contacthmm.errors import DataError

#: Name of the meta column holding the true mode label of every row (written by the simulators).
TRUE_MODE_COLUMN = "mode"


@dataclass(frozen=True)
class Phase:
    """One run of a single mode in a Viterbi path: steps ``start`` ... ``end`` (inclusive)."""

    mode: int
    start: int
    end: int

    @property
    def n_steps(self) -> int:
        return self.end - self.start + 1


def phases_of(path: np.ndarray) -> list[Phase]:
    """The runs of equal modes in ``path`` (N,), in order."""
    path = np.asarray(path, dtype=np.int64)
    if path.size == 0:
        return []
    cuts = np.flatnonzero(np.diff(path) != 0) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts - 1, [path.size - 1]])
    return [Phase(int(path[s]), int(s), int(e)) for s, e in zip(starts, ends)]


def match_modes(predicted: np.ndarray, true: np.ndarray, n_modes: int):
    """Best one-to-one matching of modes 0..K-1 to the true labels.

    Parameters
    ----------
    predicted : int array (n,)
    true : str array (n,)
    n_modes : int

    Returns
    -------
    mapping : dict int -> str
        Mode -> matched label (modes left over are absent).
    agreement : float
        Fraction of the n steps whose mode's matched label is the true label.
    """
    predicted = np.asarray(predicted, dtype=np.int64)
    labels, true_idx = np.unique(np.asarray(true, dtype=str), return_inverse=True)
    confusion = np.zeros((n_modes, len(labels)))
    np.add.at(confusion, (predicted, true_idx), 1.0)
    return match_confusion(confusion, labels, len(predicted))


def match_confusion(confusion: np.ndarray, labels, n_steps: int):
    """:func:`match_modes` from the confusion counts, which a streamed segmentation sums chunk by
    chunk.

    Parameters
    ----------
    confusion : array (K, L)
        Steps in mode k whose true label is ``labels[l]``.
    labels : str array (L,)
        The true labels, sorted (as :func:`numpy.unique` sorts them).
    n_steps : int
        All steps counted (the sum of ``confusion``).

    Returns
    -------
    mapping, agreement
        As :func:`match_modes`: the Hungarian matching maximising sum_k confusion[k, match(k)],
        and that sum over ``n_steps``.
    """
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(confusion, maximize=True)
    mapping = {int(r): str(labels[c]) for r, c in zip(rows, cols)}
    agreement = float(confusion[rows, cols].sum() / max(n_steps, 1))
    return mapping, agreement


def agreement_line(mapping: dict, agreement: float, n_steps: int) -> str:
    """The last line of :meth:`Segmentation.summary_lines`: the agreement and the matching."""
    pairs = ", ".join(f"mode {k} = {v}" for k, v in sorted(mapping.items()))
    return f"agreement with the true modes: {agreement:.4f} over {n_steps} steps ({pairs})"


def sequence_line(sid: str, phases: list, agreement: float | None) -> str:
    """A sequence's line of :meth:`Segmentation.summary_lines`: its phases as ``mode[start-end]``,
    then its agreement (when not None)."""
    runs = " ".join(f"{p.mode}[{p.start}-{p.end}]" for p in phases)
    extra = "" if agreement is None else f"  (agreement {agreement:.3f})"
    return f"{sid}: {runs}{extra}"


def step_columns(n_modes: int, *, times: bool, true_modes: bool) -> list[str]:
    """The per-step table's columns: ``trajectory,step[,time],mode,posterior:<k>...,filtered:<k>...``
    and ``true_mode`` with true modes."""
    K = int(n_modes)
    cols = (["trajectory", "step"] + ["time"] * bool(times) + ["mode"]
            + [f"posterior:{k}" for k in range(K)] + [f"filtered:{k}" for k in range(K)])
    return cols + (["true_mode"] if true_modes else [])


def phase_columns(*, id_column: str = "trajectory", times: bool, labels: bool) -> list[str]:
    """The phase table's columns: ``<id_column>,phase,mode,start,end,steps``, then
    ``start_time,end_time`` (``times``) and ``matched_label`` (``labels``)."""
    return ([id_column, "phase", "mode", "start", "end", "steps"] + ["start_time", "end_time"] * bool(times)
            + ["matched_label"] * bool(labels))


class Segmentation:
    """Modes of a fitted model on a set of sequences (see the module docstring).

    Attributes
    ----------
    ids : list of str
        Sequence ids, in input order.
    n_modes : int
    viterbi : list of int arrays (N_s,)
    posterior : list of arrays (N_s, K)
        Smoothed marginals; each row sums to 1.
    filtered : list of arrays (N_s, K)
        Filtered marginals; each row sums to 1.
    true_modes : list of str arrays (N_s,) or None
    mapping : dict int -> str or None
        Mode -> true label after the best matching (None without true modes).
    agreement : float or None
        Fraction of all steps whose mode matches the true label after the matching.
    log_likelihood : array (S,)
        log-likelihood of every sequence under the model.
    times : list of (arrays (N_s + 1,) or None) or None
        The row times (seconds) of every sequence, None for a sequence without times; None when
        no sequence has any.
    """

    def __init__(self, ids, n_modes: int, viterbi, posterior, filtered, log_likelihood, true_modes=None,
                 times=None):
        self.ids = [str(i) for i in ids]
        self.n_modes = int(n_modes)
        self.viterbi = [np.asarray(v, dtype=np.int64) for v in viterbi]
        self.posterior = [np.asarray(p, float) for p in posterior]
        self.filtered = [np.asarray(f, float) for f in filtered]
        self.log_likelihood = np.asarray(log_likelihood, float)
        self.true_modes = None if true_modes is None else [np.asarray(m, dtype=str) for m in true_modes]
        self.times = None
        if times is not None and any(t is not None for t in times):
            self.times = [None if t is None else np.asarray(t, float) for t in times]
            for i, (v, t) in enumerate(zip(self.viterbi, self.times)):
                if t is not None and t.shape != (len(v) + 1,):
                    raise DataError(f"sequence {self.ids[i]!r}: {t.shape[0]} times for {len(v)} steps (need one "
                                    "per row, steps + 1)")
        self.mapping = self.agreement = None
        if self.true_modes is not None:
            for i, (v, m) in enumerate(zip(self.viterbi, self.true_modes)):
                if len(m) != len(v):
                    raise DataError(f"sequence {self.ids[i]!r}: {len(m)} true modes for {len(v)} steps")
            self.mapping, self.agreement = match_modes(np.concatenate(self.viterbi),
                                                       np.concatenate(self.true_modes), self.n_modes)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def n_steps(self) -> int:
        """Total number of segmented steps."""
        return int(sum(len(v) for v in self.viterbi))

    def phases(self, i: int) -> list[Phase]:
        """Contact phases (mode runs) of sequence ``i``."""
        return phases_of(self.viterbi[i])

    def sequence_agreement(self, i: int) -> float | None:
        """Agreement of sequence ``i`` with its true modes under the overall matching."""
        if self.true_modes is None:
            return None
        named = np.array([self.mapping.get(int(k), "") for k in self.viterbi[i]], dtype=object)
        return float(np.mean(named == self.true_modes[i].astype(object)))

    def mode_shares(self) -> np.ndarray:
        """Fraction of all steps in each Viterbi mode, (K,)."""
        counts = np.bincount(np.concatenate(self.viterbi), minlength=self.n_modes)
        return counts / max(counts.sum(), 1)

    # -- text -----------------------------------------------------------------------------
    def summary_lines(self) -> list[str]:
        """One line per sequence: its phases as ``mode[start-end]``; then the agreement."""
        out = [sequence_line(sid, self.phases(i), None if self.true_modes is None else self.sequence_agreement(i))
               for i, sid in enumerate(self.ids)]
        if self.agreement is not None:
            out.append(agreement_line(self.mapping, self.agreement, self.n_steps))
        return out

    # -- files ----------------------------------------------------------------------------
    def columns(self) -> list[str]:
        """The per-step table's columns (:func:`step_columns` of this segmentation)."""
        return step_columns(self.n_modes, times=self.times is not None, true_modes=self.true_modes is not None)

    def csv_rows(self, *, times: bool | None = None, true_modes: bool | None = None) -> str:
        """The rows of the per-step table (:meth:`to_csv`), every row ending in a newline.

        ``times`` / ``true_modes`` force the ``time`` / ``true_mode`` column in or out (default:
        whether this segmentation has them; :func:`step_columns`): a streamed segmentation writes every
        chunk with the columns of the whole data set (a ``time`` column blank for a chunk
        without times)."""
        times = self.times is not None if times is None else times
        true_modes = self.true_modes is not None if true_modes is None else true_modes
        if true_modes and self.true_modes is None:
            raise DataError("a true_mode column needs the true modes of every sequence")
        K = self.n_modes
        # column-wise formatting (map over whole columns) is several times faster than row by row
        ids = [q for i, sid in enumerate(self.ids) for q in [csv_field(sid)] * len(self.viterbi[i])]
        steps = [str(t) for v in self.viterbi for t in range(len(v))]
        fields = [ids, steps]
        if times:
            seq_times = self.times if self.times is not None else [None] * len(self.viterbi)
            fields.append([x for v, t in zip(self.viterbi, seq_times)
                           for x in ([""] * len(v) if t is None else map(float.__repr__, t[:len(v)].tolist()))])
        fields.append(list(map(str, np.concatenate(self.viterbi).tolist())) if self.viterbi else [])
        for arrs in (self.posterior, self.filtered):
            stacked = np.concatenate(arrs) if arrs else np.zeros((0, K))
            fields += [list(map(float.__repr__, stacked[:, k].tolist())) for k in range(K)]
        if true_modes:
            fields.append(list(map(csv_field, np.concatenate(self.true_modes).tolist())))
        body = "\n".join(map(",".join, zip(*fields)))
        return body + "\n" if body else ""

    def to_csv(self, path, *, id_column: str = "trajectory") -> None:
        """Write one row per sequence and step (columns :meth:`columns`), all-or-nothing.

        ``time`` (when some sequence has times) is the time (s) at which the step starts, the
        time of row t; blank for a sequence without times."""
        cols = self.columns()
        cols[0] = id_column
        with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
            fh.write(",".join(cols) + "\n" + self.csv_rows())

    def phase_rows(self, i: int, *, times: bool | None = None) -> list[tuple[int, str]]:
        """The phase rows of sequence ``i`` without ``matched_label``: (mode, row text) pairs
        (``times`` forces the time columns in or out, as in :func:`phase_columns`; blank times
        for a sequence without)."""
        times = self.times is not None if times is None else times
        sid, t = csv_field(self.ids[i]), None if self.times is None else self.times[i]
        out = []
        for j, p in enumerate(self.phases(i)):
            row = [sid, str(j), str(p.mode), str(p.start), str(p.end), str(p.n_steps)]
            if times:
                row += ["", ""] if t is None else [repr(float(t[p.start])), repr(float(t[p.end + 1]))]
            out.append((p.mode, ",".join(row)))
        return out

    def phases_to_csv(self, path, *, id_column: str = "trajectory") -> None:
        """Write the phases: ``<id_column>,phase,mode,start,end,steps`` (+ ``start_time,end_time``
        with times: the phase begins at the time of row ``start`` and ends at that of row
        ``end + 1``, when its last step is complete; + ``matched_label``, the true label matched
        to the mode, with true modes), all-or-nothing."""
        lines = [",".join(phase_columns(id_column=id_column, times=self.times is not None,
                                        labels=self.mapping is not None))]
        for i in range(len(self.ids)):
            for mode, row in self.phase_rows(i):
                lines.append(row if self.mapping is None else row + "," + csv_field(self.mapping.get(mode, "")))
        lines.append("")
        with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
            fh.write("\n".join(lines))

    def __repr__(self) -> str:
        extra = "" if self.agreement is None else f", agreement={self.agreement:.3f}"
        return f"Segmentation({len(self)} sequences, {self.n_steps} steps, {self.n_modes} modes{extra})"


def csv_field(field: str) -> str:
    """``field`` as one CSV field: quoted (quotes doubled) when it holds a comma, a quote or a newline."""
    if any(c in field for c in ',"\r\n'):
        return '"' + field.replace('"', '""') + '"'
    return field


def segment_engine(ids, log_pi, transitions, log_lik, lengths, true_modes=None) -> Segmentation:
    """A :class:`Segmentation` from the engine's inputs (one smoothing pass, one Viterbi pass)."""
    post = messages.smooth(log_pi, transitions, log_lik, lengths)
    path, _ = messages.viterbi(log_pi, transitions, log_lik, lengths)
    return Segmentation(ids, log_lik.shape[1], messages.split(path, lengths), messages.split(post.gamma, lengths),
                        messages.split(post.filtered, lengths), post.log_likelihood, true_modes)


def _true_modes_of(trajs, column: str | None) -> list | None:
    if column is None or not all(column in t.meta for t in trajs):
        return None
    # meta:mode of row t is the mode of the step t -> t+1; the last row has no step
    return [np.asarray(t.meta[column], dtype=str)[: t.n_steps] for t in trajs]


def segment_trajectories(model, trajectories, mass=None, true_mode_column: str | None = TRUE_MODE_COLUMN
                         ) -> Segmentation:
    """Segment trajectories with a fitted :class:`~contacthmm.models.switching.SwitchingModel`.

    Parameters
    ----------
    model : SwitchingModel (fitted)
    trajectories : TrajectorySet or list of Trajectory
    mass : float or array (S,), optional
        Mass override (default: the trajectories' masses).
    true_mode_column : str or None
        Meta column with the true mode of every row (default ``"mode"``); used when every
        trajectory has it.

    Returns
    -------
    Segmentation
    """
    from contacthmm.data.trajectory import trajectory_list

    trajs = trajectory_list(trajectories)
    model.check_sample_rate(trajs, "segmentation", stacklevel=3)
    b = model.batch(trajs, mass)
    initial, transitions, emission = model.parts_
    seg = segment_engine([t.id for t in trajs], initial.log_initial(b), transitions.log_transitions(b),
                         emission.log_likelihoods(b), b.lengths, _true_modes_of(trajs, true_mode_column))
    if any(t.times is not None for t in trajs):
        seg.times = [t.times for t in trajs]
    return seg


def segment_sequences(hmm, sequences, ids=None, true_modes=None) -> Segmentation:
    """Segment demonstrations with a fitted :class:`~contacthmm.lfd.hmm.GaussianHMM`.

    Parameters
    ----------
    hmm : GaussianHMM (fitted)
    sequences : list of arrays (T_m, D)
        Full observations (original units).
    ids : list of str, optional
        Sequence ids (default ``"0"``, ``"1"``, ...).
    true_modes : list of str arrays (T_m,), optional

    Returns
    -------
    Segmentation
    """
    batch = hmm._batch(sequences)
    if ids is None:
        ids = [str(i) for i in range(batch.n_sequences)]
    if len(ids) != batch.n_sequences:
        raise DataError(f"{len(ids)} ids for {batch.n_sequences} sequences")
    initial, transitions, emission = hmm.parts_
    seg = segment_engine(ids, initial.log_initial(batch), transitions.log_transitions(batch),
                         emission.log_likelihoods(batch), batch.lengths, true_modes)
    seg.log_likelihood = seg.log_likelihood + batch.lengths * hmm.scaler_.log_det_jacobian()
    return seg

