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
