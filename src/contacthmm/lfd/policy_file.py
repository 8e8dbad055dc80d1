"""A tactile policy learnt from named demonstrations: a Gaussian HMM plus its column names.

``contacthmm lfd fit`` fits a :class:`~contacthmm.lfd.hmm.GaussianHMM` on the joint
[inputs, outputs] of a demonstration file (``docs/demonstration-format.md``) and saves it with
the names of its input and output columns, so that ``lfd predict`` / ``info`` / ``segment`` /
``plot`` find the right columns again by name.  File layout (JSON, ``version`` 1)::

    {"format": "contacthmm-lfd-policy", "version": 1,
     "inputs": [I names], "outputs": [O names],
     "hmm": {the Gaussian-HMM model file, dimensions ordered inputs then outputs},
     "training": {"demonstrations": M, "samples": T_total}}
"""

from __future__ import annotations

import numpy as np

from contacthmm.data.demo_format import Demonstration, DemonstrationSet
from contacthmm.data.trajectory import NAME_RE
from contacthmm.errors import DataError, ModelError, ModelFileError
from contacthmm.model_files import HMM_FORMAT, POLICY_FORMAT, load_model, register_format, save_model

VERSION = 1
#: Every version :meth:`LfDPolicy.from_dict` reads.
READ_VERSIONS = (1,)


class LfDPolicy:
    """A fitted GaussianHMM over named columns: ``inputs`` (observed) then ``outputs`` (commanded).

    Parameters
    ----------
    hmm : GaussianHMM (fitted, I + O dimensions)
    input_names, output_names : sequences of str
    training : dict, optional
    """

    #: The ``format`` of its files (registered below with :func:`contacthmm.model_files.register_format`).
    file_format = POLICY_FORMAT

    def __init__(self, hmm, input_names, output_names, training=None):
        self.hmm = hmm
        self.input_names = tuple(str(n) for n in input_names)
        self.output_names = tuple(str(n) for n in output_names)
        self.training = dict(training or {})
        names = self.input_names + self.output_names
        if not self.input_names or not self.output_names:
            raise ModelError("a policy needs at least one input and one output")
        if len(set(names)) != len(names) or not all(NAME_RE.match(n) for n in names):
            raise ModelError(f"input and output names must be distinct names [A-Za-z_][A-Za-z0-9_]*, got {names}")
        if hmm.n_dims_ != len(names):
            raise ModelError(f"the HMM has {hmm.n_dims_} dimensions, the names {len(names)}")

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    # -- fitting ------------------------------------------------------------------------
    @classmethod
    def fit(cls, demos: DemonstrationSet, inputs=None, outputs=None, **hmm_params) -> "LfDPolicy":
        """Fit a GaussianHMM on the named columns of the demonstrations.

        Parameters
        ----------
        demos : DemonstrationSet
        inputs, outputs : sequences of str, optional
            Column names (default: all ``input:`` / all ``output:`` columns).
        **hmm_params
            :class:`~contacthmm.lfd.hmm.GaussianHMM` hyper-parameters (``n_states``, ``n_init``,
            ``random_state``, ...).
        """
        from contacthmm.lfd.hmm import GaussianHMM

        inputs = list(demos.input_names if inputs is None else inputs)
        outputs = list(demos.output_names if outputs is None else outputs)
        if not inputs:
            raise DataError("no input columns: the file has no input:<name> column and --inputs was not given")
        if not outputs:
            raise DataError("no output columns: the file has no output:<name> column and --outputs was not given")
        seqs = [d.columns(inputs + outputs) for d in demos]
        hmm = GaussianHMM(**hmm_params).fit(seqs)
        return cls(hmm, inputs, outputs, {"demonstrations": len(demos), "samples": int(sum(len(d) for d in demos))})

    # -- using it -----------------------------------------------------------------------
    def policy(self):
        """The GMRa control-loop policy (``reset()``, ``step(S_t)``) from the inputs to the outputs."""
        I = self.n_inputs
        return self.hmm.policy(range(I), range(I, I + len(self.output_names)))

    def predict(self, demos: DemonstrationSet) -> DemonstrationSet:
        """Offline GMRa over every sequence: the outputs ``reset()`` + ``step()`` would give.

        Returns
        -------
        DemonstrationSet
            The same ids, inputs and meta; outputs = the predicted actions.
        """
        pol = self.policy()
        out = []
        for d in demos:
            S = d.columns(self.input_names)
            try:
                A = pol.predict(S)
            except DataError as exc:
                raise DataError(f"sequence {d.id!r}: {exc}") from None
            out.append(Demonstration(d.id, S, A, self.input_names, self.output_names, d.meta))
        return DemonstrationSet(out)

    def segment(self, demos: DemonstrationSet, true_mode_column: str | None = "mode"):
        """Viterbi states, posteriors and phases of the demonstrations (all I + O columns needed)."""
        names = list(self.input_names + self.output_names)
        true = None
        if true_mode_column is not None and all(true_mode_column in d.meta for d in demos):
            true = [d.meta[true_mode_column] for d in demos]
        return self.hmm.segment([d.columns(names) for d in demos], ids=[d.id for d in demos], true_modes=true)

    def describe(self, n_transitions: int = 2) -> str:
        """States in the data's units (mean +- sd per column) and each state's most likely next states."""
        hmm = self.hmm
        means, covs = hmm.original_units()
        names = self.input_names + self.output_names
        A, pi = hmm.transmat_, hmm.startprob_
        lines = [f"tactile policy: Gaussian HMM with {hmm.n_states} states; inputs {', '.join(self.input_names)}; "
                 f"outputs {', '.join(self.output_names)}"]
        if self.training:
            lines.append(f"trained on {self.training.get('demonstrations')} demonstrations, "
                         f"{self.training.get('samples')} samples")
        if getattr(hmm, "history_", None):
            lines.append(f"training log-likelihood: {hmm.history_[-1]:.3f} ({hmm.n_iter_} EM iterations, "
                         f"converged: {hmm.converged_})")
        width = max(len(n) for n in names)
        for k in range(hmm.n_states):
            order = np.argsort(-A[k], kind="stable")[:n_transitions]
            nxt = ", ".join(f"{j} ({A[k, j]:.3f})" for j in order)
            lines.append(f"state {k}: initial probability {pi[k]:.3f}, weight {hmm.state_weights_[k]:.3f}; "
                         f"most likely next: {nxt}")
            for d, n in enumerate(names):
                role = "in " if d < self.n_inputs else "out"
                lines.append(f"  {role} {n:<{width}s}  {means[k, d]: .5g} +- {np.sqrt(covs[k, d, d]):.3g}")
        return "\n".join(lines)

    # -- files --------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The policy as a JSON-ready dict (the layout in this module's docstring)."""
        return {"format": POLICY_FORMAT, "version": VERSION, "inputs": list(self.input_names),
                "outputs": list(self.output_names), "hmm": self.hmm.to_dict(), "training": self.training}

    @classmethod
    def from_dict(cls, d: dict, source: str = "policy file") -> "LfDPolicy":
        """The policy a decoded policy-file dict describes; every field is validated.

        Raises
        ------
        ModelFileError
            Another format or version, bad column names, or an invalid HMM (naming the field).
        """
        from contacthmm.lfd.hmm import GaussianHMM

        if not isinstance(d, dict) or d.get("format") != POLICY_FORMAT:
            got = d.get("format") if isinstance(d, dict) else None
            hint = (" (a bare Gaussian-HMM file has no column names: fit it with 'contacthmm lfd fit')"
                    if got == HMM_FORMAT else "")
            raise ModelFileError(f"{source}: format is {got!r}, expected {POLICY_FORMAT!r}{hint}")
        version = d.get("version")
        if isinstance(version, bool) or version not in READ_VERSIONS:
            raise ModelFileError(f"{source}: version {version!r} is not supported "
                                 f"(this contacthmm reads version {', '.join(map(str, READ_VERSIONS))})")
        unknown = sorted(set(d) - {"format", "version", "inputs", "outputs", "hmm", "training"})
        if unknown:
            raise ModelFileError(f"{source}: unknown field(s) {unknown}")
        for key in ("inputs", "outputs"):
            if not isinstance(d.get(key), list) or not all(isinstance(n, str) for n in d[key]):
                raise ModelFileError(f"{source}: field {key}: must be a list of column names")
        training = d.get("training") or {}
        if not isinstance(training, dict):
            raise ModelFileError(f"{source}: field training: must be a JSON object")
        hmm = GaussianHMM.from_dict(d.get("hmm"), f"{source}, field hmm")
        try:
            return cls(hmm, d["inputs"], d["outputs"], training)
        except ModelError as exc:
            raise ModelFileError(f"{source}: {exc}") from None

    def save(self, path) -> None:
        """Write the policy as versioned JSON, all-or-nothing (:func:`contacthmm.save_model`)."""
        save_model(self, path)

    @classmethod
    def load(cls, path) -> "LfDPolicy":
        """Read and validate a policy file (:func:`contacthmm.load_model` with this format expected).

        Raises
        ------
        ModelFileError
            Missing file, not JSON, another format or version, or an invalid HMM.
        """
        return load_model(path, expect=cls.file_format)


register_format(LfDPolicy, version=VERSION, read_versions=READ_VERSIONS,
                holds="a tactile policy: a Gaussian HMM with the names of its input and output columns "
                      "(contacthmm lfd fit, predict, info)")
