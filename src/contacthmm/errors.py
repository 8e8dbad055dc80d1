"""Exceptions raised by contacthmm.

Every error says what was wrong, where, and what to do; the command line turns these into one
line on stderr and exit status 2.
"""


class ContactHMMError(Exception):
    """Base class of every error contacthmm raises on purpose."""


class DataError(ContactHMMError, ValueError):
    """Input data (a CSV file, arrays, a trajectory) breaks the data contract."""


class ModelError(ContactHMMError, ValueError):
    """A model is used in a way it cannot support (unfitted, unknown mass setting, bad shape)."""


class ModelFileError(ContactHMMError, ValueError):
    """A saved model file is missing, malformed, or of an unsupported version."""


class OutputError(DataError):
    """An output cannot be written where the user asked (missing or read-only folder, full disk, ...).

    A :class:`DataError` (the path is a bad argument) so that code catching ``DataError``
    around :func:`~contacthmm.data.write_csv` and friends keeps working.

    Attributes
    ----------
    path : str
        The path the user gave (never an internal temporary file).
    reason : str
        Why, e.g. the operating system's text for the error number ("No space left on device").
    """

    def __init__(self, path, reason: str):
        self.path, self.reason = str(path), str(reason)
        super().__init__(f"cannot write {self.path}: {self.reason}")

    def __reduce__(self):  # picklable across worker processes
        return type(self), (self.path, self.reason)


class MissingFolderError(OutputError, FileNotFoundError):
    """The folder an output should go into does not exist (also a ``FileNotFoundError``)."""


class ContactHMMWarning(UserWarning):
    """Base class of every warning contacthmm issues on purpose."""


class ParameterResetWarning(ContactHMMWarning):
    """``fit`` re-initialises parameter values the user had set (use ``warm_start`` or ``fixed``)."""


class TooFewSamplesWarning(ContactHMMWarning):
    """The data hold fewer numbers than the model has free parameters: the fit is degenerate."""


class SampleRateWarning(ContactHMMWarning):
    """Data used with a model are sampled at another rate than the model's training data."""


def __getattr__(name: str):
    # NotFittedError subclasses scikit-learn's, whose import costs about a second; built on first
    # use so that the command line (which imports this module to report errors) starts fast.
    if name == "NotFittedError":
        from sklearn.exceptions import NotFittedError as _SklearnNotFittedError

        class NotFittedError(ModelError, _SklearnNotFittedError):
            """A model is used before ``fit`` (also a ``sklearn.exceptions.NotFittedError``)."""

        NotFittedError.__module__, NotFittedError.__qualname__ = __name__, "NotFittedError"
        globals()["NotFittedError"] = NotFittedError
        return NotFittedError
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
