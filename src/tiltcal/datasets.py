"""Readers for the real calibration data the project tests on (``shared/data``, see its README).

``zhang_msr``: Zhang's 1998 points, five planar views of a model plane in inches, pixel size unknown
(use ``pixel_size_mm = (1, 1)``: lengths then come out in pixels).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .io import InputError, PointSet

__all__ = ["shared_data_dir", "load_zhang_msr", "ZHANG_OPENCV_NO_SKEW"]

# OpenCV calibrateCamera (k1, k2, no tangential, no skew) on Zhang's points: shared/data/README.md
ZHANG_OPENCV_NO_SKEW = {
    "fx": 832.21,
    "fy": 832.24,
    "cx": 304.07,
    "cy": 206.37,
    "k1": -0.2285,
    "k2": 0.1910,
    "rms": 0.337,
}


def shared_data_dir() -> Path | None:
    """``$TILTCAL_DATA``, else ``shared/data`` beside the repository (as laid out for CI), else None."""
    env = os.environ.get("TILTCAL_DATA")
    candidates = [Path(env)] if env else []
    here = Path(__file__).resolve()
    candidates += [p / "shared" / "data" for p in here.parents]
    candidates.append(Path.cwd().parent / "shared" / "data")
    return next((c for c in candidates if (c / "zhang_msr").is_dir()), None)


def load_zhang_msr(root: str | os.PathLike) -> PointSet:
    """The five views of ``zhang_msr/points`` as a :class:`PointSet` (world in inches, Z = 0)."""
    d = Path(root) / "points"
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
