"""The launcher package's errors: a leaf module, so that every layer can raise and catch them."""

from __future__ import annotations


class RunFailed(RuntimeError):
    """A child process failed: the message says which and quotes its log.

    ``status``: the exit status the command gives, 2 when the world refused its input (it exits
    2 on bad input too), else 1 (an internal failure).
    """

    def __init__(self, message: str, status: int = 1) -> None:
        super().__init__(message)
        self.status = status


class UsageError(ValueError):
    """A bad option, scenario or map: the CLI prints it on one line and exits 2."""
