"""Exceptions with one-sentence messages that the CLI prints without a traceback.

``DataError`` (exit code 1): the input data is missing, malformed or inconsistent.
``UsageError`` (exit code 2): the command line or configuration is wrong.
``ModelFileError`` (exit code 1): a model file is damaged or of another format version.
"""


class SparsenavError(Exception):
    """Base class: ``str(err)`` is a complete sentence for the user."""

    exit_code = 1


class DataError(SparsenavError):
    exit_code = 1


class UsageError(SparsenavError):
    exit_code = 2


class ModelFileError(SparsenavError):
    exit_code = 1


class InsufficientLengthError(DataError):
    """The trajectory is shorter than every requested evaluation segment length."""
