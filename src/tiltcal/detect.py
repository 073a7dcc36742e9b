"""Checkerboard corner detection (OpenCV) into the points CSV of ``tiltcal calibrate``.

Two detectors: ``"sb"`` (the sector-based ``findChessboardCornersSB`` with its accuracy flag,
the default) and ``"classic"`` (``findChessboardCorners`` then ``cornerSubPix``, 5x5 window). On
rendered images with known corners the sector-based one measured 1.3 to 1.9 times more accurate
(0.029-0.031 against 0.040-0.054 px RMS; ``benchmarks/bench_detect.py``), the classic one about 50
times faster; accuracy decides the default.

Corners are ordered row by row so that the first is the one nearest the image's top-left: OpenCV
may return a board rotated by 180 degrees from one image to the next, and the images of one 2.5-D
view must agree. Corner ``(i, j)`` is the world point ``(i s, j s, z)`` (``z`` from the manifest).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .io import InputError, read_manifest_rows

__all__ = ["DETECTORS", "parse_board", "detect_corners", "ImageResult", "detect_images", "read_detect_manifest"]

DETECTORS = ("sb", "classic")


def parse_board(spec: str) -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)``: inner corners along a row and along a column."""
    try:
        a, b = (int(t) for t in spec.lower().split("x"))
    except ValueError:
        raise InputError(f"board {spec!r}: expected COLSxROWS inner corners, e.g. 9x6") from None
    if a < 2 or b < 2:
        raise InputError(f"board {spec!r}: needs at least 2x2 inner corners")
    return a, b


def _canonical_order(corners: np.ndarray, board: tuple[int, int]) -> np.ndarray:
    """Reverse a 180-degree-rotated detection so that the first corner is nearest the top-left."""
    if np.sum(corners[0]) > np.sum(corners[-1]):
        return corners[::-1].copy()
    return corners


def detect_corners(gray: np.ndarray, board: tuple[int, int], method: str = "sb") -> np.ndarray | None:
    """Inner corners ``(cols * rows, 2)`` in pixels (OpenCV's convention), or None if not found."""
    import cv2

    if method == "sb":
        ok, c = cv2.findChessboardCornersSB(gray, board, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    elif method == "classic":
        ok, c = cv2.findChessboardCorners(
            gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if ok:
            crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
            c = cv2.cornerSubPix(gray, c, (5, 5), (-1, -1), crit)
    else:
        raise ValueError(f"unknown detector {method!r}; choose from {DETECTORS}")
    if not ok or c is None:
        return None
    return _canonical_order(c.reshape(-1, 2).astype(float), board)


@dataclass(frozen=True)
class ImageResult:
    image: str
    view: str
    z_mm: float
    status: str  # "found", "not found", "unreadable"
    corners: np.ndarray | None


def read_detect_manifest(path) -> list[tuple[Path, str, float]]:
    """Manifest ``image,view,z_mm`` (paths relative to the manifest) -> ``[(image, view, z)]``."""
    p = Path(path)
    rows = read_manifest_rows(p, ("image", "view", "z_mm"))
    out = []
    for i, row in enumerate(rows, start=1):
        try:
            z = float(row["z_mm"])
        except ValueError:
            raise InputError(f"{p}: manifest row {i}: z_mm {row['z_mm']!r} is not a number") from None
        if not np.isfinite(z) or not row["image"] or not row["view"]:
            raise InputError(f"{p}: manifest row {i}: needs an image, a view and a finite z_mm")
        out.append(((p.parent / row["image"]).resolve(), row["view"], z))
    return out


def quiet_cv2():
    """OpenCV with its own log lines off (a bad image is reported once, by tiltcal)."""
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    return cv2


def _detect_one(path: str, board: tuple[int, int], method: str) -> np.ndarray | None | str:
    cv2 = quiet_cv2()
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return "unreadable"
    return detect_corners(img, board, method)


def detect_images(images, board, method="sb", manifest=None, progress=None) -> list[ImageResult]:
    """Detect the board in every image. Without a manifest each image is its own view at ``z = 0``."""
    from .parallel import Progress

    if manifest:
        plan = read_detect_manifest(manifest)
        listed = {p for p, _, _ in plan}
        extra = [Path(i).resolve() for i in images if Path(i).resolve() not in listed]
        plan += [(p, p.stem, 0.0) for p in extra]
    else:
        plan = [(Path(i), Path(i).stem, 0.0) for i in images]
    bar = Progress(len(plan), "detect", enabled=progress)
    out = []
    for path, view, z in plan:
        res = _detect_one(str(path), board, method)
        if isinstance(res, str):
            out.append(ImageResult(str(path), view, z, res, None))
        else:
            out.append(ImageResult(str(path), view, z, "found" if res is not None else "not found", res))
        bar.advance()
    return out
