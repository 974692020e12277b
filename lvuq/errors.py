"""Exceptions of lvuq.

Every error raised on purpose derives from :class:`LvuqError`; specific
errors also derive from the builtin they mean, so callers may catch either.
The CLI maps :class:`InputError` (bad input) to exit code 2 and prints the
message as one line.
"""

from __future__ import annotations

__all__ = [
    "LvuqError",
    "InputError",
    "MeshError",
    "ProblemFileError",
    "StudyFileError",
    "StoreError",
    "ConvergenceError",
]


class LvuqError(Exception):
    """Base class of all lvuq errors."""


class InputError(LvuqError, ValueError):
    """Bad user input (file, key or value); the CLI exits with code 2."""


class MeshError(InputError):
    """A mesh that cannot be used: unreadable, no tetrahedra, bad cells, unknown group."""


class ProblemFileError(InputError):
    """A problem file (``lvuq solve``) with an unknown key or a bad value."""


class StudyFileError(InputError):
    """A study file (``lvuq run``) with an unknown key or a bad value."""


class StoreError(InputError):
    """A store or study that does not exist or does not match the request."""


class ConvergenceError(LvuqError, RuntimeError):
    """Newton's method did not converge.

    Parameters
    ----------
    message
        What went wrong.
    history
        Whatever the solver recorded (e.g. residual norms per iteration).
    """

    def __init__(self, message: str, history: object = None):
        super().__init__(message)
        self.history = history
