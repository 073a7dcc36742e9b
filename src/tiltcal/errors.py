"""The error a calibration raises when the data cannot give a result that is right."""

from __future__ import annotations

__all__ = ["CalibrationError"]


class CalibrationError(ValueError):
    """The data cannot be calibrated, or the result failed the acceptance gate (:mod:`tiltcal.acceptance`).

    The message is one line: the reason, naming the view (by its label) or the data row.
    """
