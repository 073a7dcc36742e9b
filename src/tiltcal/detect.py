"""Checkerboard corner detection (OpenCV) into the points CSV of ``tiltcal calibrate``.

Two detectors: ``"sb"`` (the sector-based ``findChessboardCornersSB`` with its accuracy flag,
the default) and ``"classic"`` (``findChessboardCorners`` then ``cornerSubPix``, 5x5 window). On
rendered images with known corners the sector-based one measured 1.3 to 1.9 times more accurate
(0.029-0.031 against 0.040-0.054 px RMS; ``benchmarks/bench_detect.py``), the classic one about 50
times faster; accuracy decides the default.

Corners are ordered row by row so that the first is the one nearest the image's top-left: OpenCV
may return a board rotated by 180 degrees from one image to the next, and the images of one 2.5-D
view must agree. Corner ``(i, j)`` is the world point ``(i s, j s, z)`` (``z`` from the manifest):
:func:`detection_points` assembles the points of every image where the board was found.

Each image gets one status: ``"found"``, ``"not found"`` (a readable image without the board),
``"missing"`` (no such file) or ``"unreadable"`` (a file that is not an image OpenCV reads);
:attr:`ImageResult.message` says it in one line and :func:`summarise_failures` gives the error
when the board was found nowhere.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .io import InputError, PointSet, read_manifest_rows

__all__ = [
    "DETECTORS",
    "STATUSES",
    "parse_board",
    "detect_corners",
    "ImageResult",
    "detect_images",
    "read_detect_manifest",
    "summarise_failures",
    "detection_points",
]

DETECTORS = ("sb", "classic")
STATUSES = ("found", "not found", "missing", "unreadable")


def parse_board(spec: str) -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)``: inner corners along a row and along a column."""
    try:
        a, b = (int(t) for t in spec.lower().split("x"))
    except ValueError:
        raise InputError(f"board {spec!r}: expected COLSxROWS inner corners, e.g. 9x6") from None
    if a < 2 or b < 2:
        raise InputError(f"board {spec!r}: needs at least 2x2 inner corners")
    return a, b


def _canonical_order(corners: np.ndarray) -> np.ndarray:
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
    return _canonical_order(c.reshape(-1, 2).astype(float))


@dataclass(frozen=True)
class ImageResult:
    """The detection in one image.

    Attributes
    ----------
    image : str
        The image's path.
    view : str
        Its view label (the manifest's, else the file's stem).
    z_mm : float
        The board's depth in that image.
    status : str
        One of :data:`STATUSES`: ``"found"``, ``"not found"`` (a readable image without the
        board), ``"missing"`` (no such file), ``"unreadable"`` (not an image OpenCV reads).
    corners : ndarray or None
        ``(cols * rows, 2)`` pixels in canonical order when found, else None.
    board : tuple of int
        The ``(cols, rows)`` inner corners looked for.
    """

    image: str
    view: str
    z_mm: float
    status: str
    corners: np.ndarray | None
    board: tuple[int, int]

    @property
    def message(self) -> str:
        """One line for the user: ``"<image>: no such file"``, ``"<image>: not a readable image"``, ..."""
        board = f"{self.board[0]}x{self.board[1]}"
        return {
            "found": f"{self.image}: the {board} board was found",
            "not found": f"{self.image}: the {board} board was not found",
            "missing": f"{self.image}: no such file",
            "unreadable": f"{self.image}: not a readable image",
        }[self.status]


def summarise_failures(results: Sequence[ImageResult]) -> str | None:
    """The one-line error when the board was found in no image, or None when it was found somewhere.

    Parameters
    ----------
    results : sequence of ImageResult
        The results of :func:`detect_images`.

    Returns
    -------
    str or None
        ``"none of the N images could be read (M missing)"`` when no image could be read,
        ``"the 9x6 board was found in none of the N images"`` (with how many could not be read,
        if any) when some could, None when the board was found at least once.
    """
    if not results:
        return "no images to detect the board in"
    if any(r.status == "found" for r in results):
        return None
    n = len(results)
    images = f"{n} image" if n == 1 else f"{n} images"
    missing = sum(r.status == "missing" for r in results)
    unread = missing + sum(r.status == "unreadable" for r in results)
    if unread == n:
        return f"none of the {images} could be read" + (f" ({missing} missing)" if missing else "")
    board = f"{results[0].board[0]}x{results[0].board[1]}"
    return f"the {board} board was found in none of the {images}" + (f" ({unread} could not be read)" if unread else "")


def detection_points(results: Sequence[ImageResult], board: tuple[int, int], square_mm: float) -> PointSet:
    """The points of every image where the board was found, as :func:`tiltcal.io.read_points_csv` gives them.

    Parameters
    ----------
    results : sequence of ImageResult
        The results of :func:`detect_images`; images without the board are left out.
    board : tuple of int
        ``(cols, rows)`` inner corners, as detected.
    square_mm : float
        The side of a square.

    Returns
    -------
    PointSet
        Views labelled in the order of their first appearance among the found images; world
        points ``(i s, j s, z_mm)`` row by row; pixels the detected corners.

    Raises
    ------
    InputError
        When the board was found in no image (the message of :func:`summarise_failures`).
    ValueError
        When an image's corners do not match ``board``.
    """
    from .render import board_corners_xy

    found = [r for r in results if r.status == "found"]
    if not found:
        raise InputError(summarise_failures(results))
    xy = board_corners_xy(board, square_mm)
    if any(r.corners.shape != xy.shape for r in found):
        raise ValueError(f"corners do not match the {board[0]}x{board[1]} board")
    ids = list(dict.fromkeys(r.view for r in found))
    index = {v: i for i, v in enumerate(ids)}
    pw = np.vstack([np.column_stack([xy, np.full(len(xy), r.z_mm)]) for r in found])
    pix = np.vstack([r.corners for r in found])
    view = np.repeat([index[r.view] for r in found], len(xy))
    return PointSet(tuple(ids), view, pw, pix)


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
    """The corners, None (board not found) or the status ``"missing"`` / ``"unreadable"``."""
    if not Path(path).exists():
        return "missing"
    cv2 = quiet_cv2()
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return "unreadable"
    return detect_corners(img, board, method)


def detect_images(
    images: Sequence[str | os.PathLike],
    board: tuple[int, int],
    method: str = "sb",
    manifest: str | os.PathLike | None = None,
    progress: bool | None = None,
) -> list[ImageResult]:
    """Detect the board in every image. Without a manifest each image is its own view at ``z = 0``.

    Images listed in the manifest come first (in its order), then the other ``images``. A missing
    or unreadable image is a result with that status, never an exception.
    """
    from .parallel import Progress

    if manifest:
        plan = read_detect_manifest(manifest)
        listed = {p for p, _, _ in plan}
        extra = [Path(i).resolve() for i in images if Path(i).resolve() not in listed]
        plan += [(p, p.stem, 0.0) for p in extra]
    else:
        # each image is its own view, labelled by its stem; by its path where two stems collide
        stems = [Path(i).stem for i in images]
        plan = [(Path(i), stem if stems.count(stem) == 1 else str(i), 0.0) for i, stem in zip(images, stems)]
    bar = Progress(len(plan), "detect", enabled=progress)
    out = []
    for path, view, z in plan:
        res = _detect_one(str(path), board, method)
        if isinstance(res, str):
            out.append(ImageResult(str(path), view, z, res, None, board))
        else:
            out.append(ImageResult(str(path), view, z, "found" if res is not None else "not found", res, board))
        bar.advance()
    return out
