"""The errors tiltcal raises for a result it will not give: a calibration's, a cluster's."""

from __future__ import annotations

__all__ = ["CalibrationError", "ClusterError", "WorkerLost"]


class CalibrationError(ValueError):
    """The data cannot be calibrated, or the result failed the acceptance gate (:mod:`tiltcal.acceptance`).

    The message is one line: the reason, naming the view (by its label) or the data row.
    """


class ClusterError(RuntimeError):
    """The cluster could not be started or reached, or failed mid-run (:mod:`tiltcal.parallel`)."""


class WorkerLost(ClusterError):
    """A task's worker process died while running it, on every attempt the scheduler allowed."""
