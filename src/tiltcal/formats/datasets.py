"""Real calibration data shipped with tiltcal, and its reader.

``zhang_msr``: Zhang's 1998 points (Z. Zhang, "A Flexible New Technique for Camera Calibration",
MSR-TR-98-71), five planar views of a model plane in inches. The pixel size is unknown: use
``pixel_size_mm = (1, 1)``, lengths then come out in pixels. The files are package data under
``tiltcal/data/zhang_msr``; ``tiltcal/data/README.md`` says where they come from and under which licence.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from tiltcal.base.errors import InputError
from tiltcal.model.points import PointSet

__all__ = ["zhang_msr_dir", "load_zhang_msr", "ZHANG_OPENCV_NO_SKEW"]

_DATA_DIR = Path(__file__).resolve().parents[1] / "data"  # tiltcal/data: the package data

# OpenCV calibrateCamera (k1, k2, no tangential, no skew) on Zhang's points: tiltcal/data/README.md
ZHANG_OPENCV_NO_SKEW = {
    "fx": 832.21,
    "fy": 832.24,
    "cx": 304.07,
    "cy": 206.37,
    "k1": -0.2285,
    "k2": 0.1910,
    "rms": 0.337,
}


def zhang_msr_dir() -> Path:
    """The folder of Zhang's data shipped with tiltcal.

    Returns
    -------
    pathlib.Path
        ``tiltcal/data/zhang_msr``: ``points/Model.txt``, ``points/data1.txt`` .. ``data5.txt``,
        ``reference/*.txt`` (Zhang's own results) and the licence file.
    """
    return _DATA_DIR / "zhang_msr"


def load_zhang_msr(root: str | os.PathLike | None = None) -> PointSet:
    """Zhang's five views as a :class:`~tiltcal.model.points.PointSet`.

    Parameters
    ----------
    root : path, optional
        A folder laid out as ``zhang_msr`` (with a ``points`` subfolder). Default: the copy shipped
        with tiltcal (:func:`zhang_msr_dir`).

    Returns
    -------
    PointSet
        256 points per view, views ``data1`` .. ``data5``; world points in inches with ``Z = 0``,
        pixels ``(u, v)``.

    Raises
    ------
    InputError
        When the files are missing or malformed.
    """
    d = Path(root if root is not None else zhang_msr_dir()) / "points"
    try:
        model = np.loadtxt(d / "Model.txt").reshape(-1, 2)
        views = [np.loadtxt(d / f"data{i}.txt").reshape(-1, 2) for i in range(1, 6)]
    except (OSError, ValueError) as exc:
        raise InputError(f"{d}: cannot read Zhang's points: {exc}") from None
    pw = np.column_stack([model, np.zeros(len(model))])
    return PointSet(
        tuple(f"data{i}" for i in range(1, 6)),
        np.repeat(np.arange(5), len(model)),
        np.vstack([pw] * 5),
        np.vstack(views),
    )
