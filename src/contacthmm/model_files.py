"""One ``save_model`` / ``load_model`` pair for every model file contacthmm writes.

The file's ``format`` field says what it holds:

=================================  ===============================================  ==========================
``format``                         model                                            schema
=================================  ===============================================  ==========================
``contacthmm-switching-model``     :class:`~contacthmm.models.switching.SwitchingModel`  :mod:`contacthmm.models.model_file`
``contacthmm-gaussian-hmm``        :class:`~contacthmm.lfd.hmm.GaussianHMM`          :mod:`contacthmm.lfd.model_file`
``contacthmm-lfd-policy``          :class:`~contacthmm.lfd.policy_file.LfDPolicy`     :mod:`contacthmm.lfd.policy_file`
=================================  ===============================================  ==========================

Both are versioned JSON (no pickle), written all-or-nothing and validated field by field on
loading (:mod:`contacthmm.file_schema`): every problem is a
:class:`~contacthmm.errors.ModelFileError` naming the file, the field and the rule.  This module
sits above ``models/`` and ``lfd/``; neither format module imports the other or this one's
callers.
"""

from __future__ import annotations

from contacthmm.errors import ModelFileError

SWITCHING_FORMAT = "contacthmm-switching-model"
HMM_FORMAT = "contacthmm-gaussian-hmm"
POLICY_FORMAT = "contacthmm-lfd-policy"

_WHAT = {SWITCHING_FORMAT: "a switching model (fit, estimate-mass, predict, info)",
         HMM_FORMAT: "a Gaussian HMM of the LfD tasks (contacthmm.lfd.GaussianHMM)",
         POLICY_FORMAT: "a tactile policy with its column names (contacthmm lfd fit, predict, info)"}


def model_to_dict(model) -> dict:
    """The JSON-ready dict of a fitted SwitchingModel, GaussianHMM or LfDPolicy (dispatch on the type)."""
    from contacthmm.models.switching import SwitchingModel

    if isinstance(model, SwitchingModel):
        return model.to_dict()
    from contacthmm.lfd.hmm import GaussianHMM

    from contacthmm.lfd.policy_file import LfDPolicy

    if isinstance(model, (GaussianHMM, LfDPolicy)):
        return model.to_dict()
    raise ModelFileError(f"cannot save a {type(model).__name__}: save_model writes SwitchingModel, "
                         "GaussianHMM and LfDPolicy models")


def model_from_dict(d: dict, source: str = "model file", *, expect: str | None = None):
    """The model a decoded model-file dict describes, validated (dispatch on its ``format``)."""
    fmt = d.get("format") if isinstance(d, dict) else None
    if expect is not None and fmt != expect:
        found = f"holds {_WHAT[fmt]}" if fmt in _WHAT else f"has format {fmt!r}"
        raise ModelFileError(f"{source}: expected {_WHAT[expect]} (format {expect!r}), but the file {found}")
    if fmt == SWITCHING_FORMAT:
        from contacthmm.models.switching import SwitchingModel

        return SwitchingModel.from_dict(d, source)
    if fmt == HMM_FORMAT:
        from contacthmm.lfd.hmm import GaussianHMM

        return GaussianHMM.from_dict(d, source)
    if fmt == POLICY_FORMAT:
        from contacthmm.lfd.policy_file import LfDPolicy

        return LfDPolicy.from_dict(d, source)
    raise ModelFileError(f"{source}: field format: {fmt!r} is not a contacthmm model file format "
                         f"({', '.join(map(repr, _WHAT))})")


def save_model(model, path) -> None:
    """Write a fitted SwitchingModel or GaussianHMM to ``path`` as versioned JSON, all-or-nothing.

    Raises
    ------
    ModelFileError
        The model holds a non-finite number (nothing is written).
    OutputError
        The file cannot be written (the old file, if any, is left as it was).
    """
    from contacthmm.file_schema import write_json

    write_json(model_to_dict(model), path)


def load_model(path, *, expect: str | None = None):
    """Read and validate a model file written by :func:`save_model`.

    Parameters
    ----------
    path : path-like
    expect : {None, SWITCHING_FORMAT, HMM_FORMAT}
        Refuse a file of the other format (with a message saying what it holds).

    Returns
    -------
    SwitchingModel or GaussianHMM

    Raises
    ------
    ModelFileError
        Missing, not JSON, of another format or version, or any field breaking its schema.
    """
    from contacthmm.file_schema import read_json

    d, source = read_json(path)
    return model_from_dict(d, source, expect=expect)


def save_hmm(model, path) -> None:
    """:func:`save_model` for a GaussianHMM (the LfD package's name for it)."""
    save_model(model, path)


def load_hmm(path):
    """:func:`load_model` of a Gaussian-HMM file (another format is refused)."""
    return load_model(path, expect=HMM_FORMAT)
