"""The errors tiltcal raises for a result it will not give: a calibration's, a cluster's."""

from __future__ import annotations

__all__ = ["CalibrationError", "ClusterError", "WorkerLost"]


class CalibrationError(ValueError):
    """The data cannot be calibrated, or the result failed the acceptance gate (:mod:`tiltcal.solve.acceptance`).

    The message is one line: the reason, naming the view (by its label) or the data row.
    """


class ClusterError(RuntimeError):
    """The cluster could not be started or reached, or failed mid-run (:mod:`tiltcal.base.parallel`)."""


class WorkerLost(ClusterError):
    """A task's worker process died while running it, on every attempt the scheduler allowed."""


def one_line(message: str) -> str:
    """The message with control characters escaped: a reason is always one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(message))


def shorten(text, limit: int = 40) -> str:
    """``str(text)`` cut to ``limit`` characters and an ellipsis: a user's label or value fit for a message."""
    s = str(text)
    return s if len(s) <= limit else s[:limit] + "…"


class InputError(ValueError):
    """Bad input, with a one-line reason fit for the user (user text in it is escaped)."""
    def __init__(self, message: str):
        super().__init__(one_line(message))

