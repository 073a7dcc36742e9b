"""Checkerboard corner detection (OpenCV) into the points CSV of ``tiltcal calibrate``.

Two OpenCV detectors find the board: ``"sb"`` (the sector-based ``findChessboardCornersSB`` with its
accuracy flag) and ``"classic"`` (``findChessboardCorners`` then ``cornerSubPix``, 5x5 window,
some 30 times faster); ``"auto"`` (``tiltcal detect``'s default) runs the sector-based one and, in an
image where it finds nothing, the classic one (it finds the board in OpenCV's ``left05.jpg``, which
the sector-based one misses); :attr:`ImageResult.detector` says which. Then (``refine="saddle"``, the
default) every corner is fitted by :mod:`tiltcal.images.corners`: on rendered images 0.11-0.43 times the
sector-based detector's RMS error, whichever detector found it (``benchmarks/bench_images.py``). The fit needs
only a start within a pixel, so before it the sector-based detector first searches with OpenCV's default flags (a
third of the time), and with its accuracy and exhaustive flags only where that finds nothing or a corner's fit
fails from its start: the corners are those of the precise search to 1e-3 px on OpenCV's samples and the dash
camera's images, in 0.84-0.96 of the time (an image without a board pays for both searches).

Corners are ordered row by row so that the first is the one nearest the image's top-left: OpenCV
may return a board rotated by 180 degrees from one image to the next (a square board, ``cols ==
rows``, by any multiple of 90: its rows are then turned to run along ``+u``), and the images of one
2.5-D view must agree. Corner ``(i, j)`` is the world point ``(i s, j s, z)`` (``z`` from the manifest):
:func:`detection_points` assembles the points of every image where the board was found.

Other targets (:class:`tiltcal.images.targets.Target`: ChArUco boards, circle grids) are found by
:func:`tiltcal.images.targets.detect_target`: each image's points come with their ids
(:attr:`ImageResult.ids`), a partial ChArUco view with the ids of the corners found, and point ``k``
is the world point ``(points_mm()[k], z)``. Large images are searched whole (no shrinking).

Each image gets one status: ``"found"``, ``"not found"`` (a readable image without the board),
``"missing"`` (no such file), ``"unreadable"`` (a file that is not an image OpenCV reads) or
``"too large"`` (more than :data:`MAX_PIXELS` pixels); :attr:`ImageResult.message` says it in one
line and :func:`summarise_failures` gives the error when the board was found nowhere.

Size and memory. Images are read as 8-bit grey whatever their depth and channels. An image with a
side under :data:`MIN_SIDE_PX` pixels cannot hold a board a detector finds: it is "not found"
without running one (OpenCV's classic detector fails on it). The sector-based detector needs about
200 bytes per pixel (2.4 GB for 12 megapixels), so above :data:`MAX_SEARCH_PIXELS` (4 megapixels)
both detectors search the image shrunk by the smallest integer factor that fits (area averaging)
and the corners are refined at full resolution (``cornerSubPix``, half-window 0.35 times the corner
spacing). On rendered 2560x1920 and 3840x2880 images (8 poses) that was as accurate as the
sector-based detector on the whole image or more (0.018-0.11 against 0.034-0.11 px RMS) and 4 to 5
times faster. Images above :data:`MAX_PIXELS` (250 megapixels, e.g. 20000 x 12500) are refused as
"too large": PNG and JPEG from the file's header, before anything is decoded, other formats after
decoding them as grey. Measured at the limit, a PNG peaks at 1.1 GB and a progressive JPEG (its
decoder holds 7 bytes per pixel) at 1.7 GB: under 2 GB for any PNG or JPEG. The other formats are
decoded before their size is known, so only OpenCV's own limit (2^30 pixels) bounds their decoding.

libpng and libjpeg print their warnings (``libpng warning: iCCP: ...``, ``Premature end of JPEG
file``) straight to the process's standard error, past OpenCV's logging: :func:`read_image` mutes
both, so a bad image is reported once, by tiltcal.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import file_identities, same_file_in
from tiltcal.base.errors import InputError
from tiltcal.base.files import read_manifest_rows
from tiltcal.base.progress import Progress
from tiltcal.images.corners import half_window, refine_corners
from tiltcal.images.image_files import header_size, read_image
from tiltcal.images.targets import Target, detect_target
from tiltcal.model.points import PointSet

__all__ = [
    "DETECTORS",
    "DETECTOR_CHOICES",
    "REFINERS",
    "STATUSES",
    "MIN_SIDE_PX",
    "MAX_SEARCH_PIXELS",
    "MAX_PIXELS",
    "detect_corners",
    "find_corners",
    "ImageResult",
    "detect_images",
    "read_detect_manifest",
    "summarise_failures",
    "detection_points",
    "detect_outputs",
    "header_size",
    "read_image",
]

DETECTORS = ("sb", "classic")  # OpenCV's detectors
DETECTOR_CHOICES = ("auto", *DETECTORS)  # auto: the sector-based one, then the classic one where it fails
REFINERS = ("saddle", "none")  # the corners fitted by tiltcal.images.corners, or OpenCV's as they are
STATUSES = ("found", "not found", "missing", "unreadable", "too large", "other size")
MIN_SIDE_PX = 16
MAX_SEARCH_PIXELS = 4_000_000
MAX_PIXELS = 250_000_000
REFINE_WINDOW = 0.35  # half-window of the full-resolution refinement, in corner spacings


def _canonical_order(corners: np.ndarray, board: tuple[int, int] | None = None) -> np.ndarray:
    """The detection in canonical order: the first corner nearest the top-left, rows along +u.

    A board whose counts differ can only come rotated by 180 degrees: it is reversed when its first
    corner is further from the top-left (larger ``u + v``) than its last. A square board
    (``cols == rows``) may come in any of 4 rotations: the one kept has its row direction (first to
    last column, averaged over the rows) plus its column direction (first to last row) most along
    ``(+u, +v)``; its first corner is then the one nearest the top-left.
    """
    if board is None or board[0] != board[1]:
        if np.sum(corners[0]) > np.sum(corners[-1]):
            return corners[::-1].copy()
        return corners
    n = board[0]
    grid = corners.reshape(n, n, 2)  # grid[j, i]: corner i of row j
    best, best_score = grid, -np.inf
    for k in range(4):  # rotations of the lattice (never a mirror: the board's handedness is kept)
        g = np.rot90(grid, k)
        score = np.mean(g[:, -1, 0] - g[:, 0, 0]) + np.mean(g[-1, :, 1] - g[0, :, 1])
        if score > best_score + 1e-9:
            best, best_score = g, score
    return np.ascontiguousarray(best).reshape(-1, 2).copy()


def _search_factor(shape: tuple[int, ...]) -> int:
    """The smallest integer factor that shrinks an image of ``shape`` to :data:`MAX_SEARCH_PIXELS` or fewer."""
    return max(1, math.ceil(math.sqrt(shape[0] * shape[1] / MAX_SEARCH_PIXELS)))


def _find(gray: np.ndarray, board: tuple[int, int], method: str, quick: bool = False) -> np.ndarray | None:
    """One OpenCV detector on the whole of ``gray``: corners ``(N, 2)`` in canonical order, or None.

    ``quick``: the sector-based detector with OpenCV's default flags, not its accuracy and exhaustive ones (their 2x
    upsampling and wider search: 0.35 against 0.12 s a VGA image, 0.72 against 0.21 s at 1280 x 720).
    """
    import cv2  # deferred: start-up time

    if method == "sb":
        flags = 0 if quick else cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        ok, c = cv2.findChessboardCornersSB(gray, board, flags=flags)
    else:
        ok, c = cv2.findChessboardCorners(
            gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if ok:
            crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
            c = cv2.cornerSubPix(gray, c, (5, 5), (-1, -1), crit)
    if not ok or c is None:
        return None
    return _canonical_order(c.reshape(-1, 2).astype(float), board)


def _refine(gray: np.ndarray, corners: np.ndarray, board: tuple[int, int]) -> np.ndarray:
    """Corners found in a shrunk image, refined in ``gray`` at full resolution (``cornerSubPix``).

    The half-window is :data:`REFINE_WINDOW` times the smallest spacing of neighbouring corners
    (2 to 64 px, and inside the image), so it never reaches the next corner.
    """
    import cv2  # deferred: start-up time

    grid = corners.reshape(board[1], board[0], 2)
    spacing = min(
        np.linalg.norm(np.diff(grid, axis=1), axis=2).min(), np.linalg.norm(np.diff(grid, axis=0), axis=2).min()
    )
    half = int(np.clip(round(REFINE_WINDOW * spacing), 2, min(64, (min(gray.shape[:2]) - 5) // 2)))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    start = np.ascontiguousarray(corners, dtype=np.float32).reshape(-1, 1, 2)
    return cv2.cornerSubPix(gray, start, (half, half), (-1, -1), crit).reshape(-1, 2).astype(float)


def detect_corners(
    gray: np.ndarray, board: tuple[int, int], method: str = "sb", refine: str = "saddle"
) -> np.ndarray | None:
    """Inner corners ``(cols * rows, 2)`` in pixels (OpenCV's convention), or None if not found.

    Parameters
    ----------
    gray : ndarray
        An 8-bit grey image, any size: one with a side under :data:`MIN_SIDE_PX` has no board a
        detector finds (None); one above :data:`MAX_SEARCH_PIXELS` is searched shrunk by an
        integer factor, its corners refined at full resolution (see the module docstring).
    board : tuple of int
        ``(cols, rows)`` inner corners.
    method : str
        One of :data:`DETECTOR_CHOICES`: ``"sb"``, ``"classic"`` or ``"auto"`` (the sector-based
        detector, then the classic one where it finds nothing).
    refine : str
        One of :data:`REFINERS`: ``"saddle"`` (default) fits the blurred-saddle model of
        :mod:`tiltcal.images.corners` to every corner the detector found (a corner whose fit fails keeps the
        detector's position); ``"none"`` keeps OpenCV's corners as they are.

    Returns
    -------
    ndarray or None
        The corners in canonical order (the first nearest the top-left).
    """
    return find_corners(gray, board, method, refine)[0]


def find_corners(
    gray: np.ndarray, board: tuple[int, int], method: str = "sb", refine: str = "saddle"
) -> tuple[np.ndarray | None, str | None]:
    """:func:`detect_corners` and the detector that found them: ``(corners, "sb" | "classic")``, or ``(None, None)``."""
    import cv2  # deferred: start-up time

    if method not in DETECTOR_CHOICES:
        raise ValueError(f"unknown detector {method!r}; choose from {DETECTOR_CHOICES}")
    if refine not in REFINERS:
        raise ValueError(f"unknown corner refinement {refine!r}; choose from {REFINERS}")
    f = _search_factor(gray.shape)
    small = gray if f == 1 else cv2.resize(gray, (gray.shape[1] // f, gray.shape[0] // f), interpolation=cv2.INTER_AREA)
    if min(small.shape[:2]) < MIN_SIDE_PX:
        return None, None
    # with the saddle fit, the sector-based detector's quick search first: where the fit takes every corner from it,
    # the same corners (to 1e-3 px) in a third of the time; where it finds nothing or a corner's fit fails (its start
    # too far off), the precise search, as without the fit (on OpenCV's samples a quick start left 4 of 702 corners
    # 1.2-1.5 px off, outliers to the calibration)
    quick = refine == "saddle" and method in ("sb", "auto")
    for used in DETECTORS if method == "auto" else (method,):
        for attempt in ("quick", "precise") if quick and used == "sb" else ("precise",):
            corners = _find(small, board, used, quick=attempt == "quick")
            if corners is None:
                continue
            corners = corners if f == 1 else _refine(gray, (corners + 0.5) * f - 0.5, board)
            if refine == "none":
                return corners, used
            fit = refine_corners(gray, corners, half_window(corners.reshape(board[1], board[0], 2)))
            if fit.ok.all() or attempt == "precise":
                return fit.xy, used
    return None, None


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
        board), ``"missing"`` (no such file), ``"unreadable"`` (not an image OpenCV reads),
        ``"too large"`` (more than :data:`MAX_PIXELS` pixels), ``"other size"`` (the board found, in an
        image of another size than most: another camera's, or a crop; left out).
    corners : ndarray or None
        ``(cols * rows, 2)`` pixels in canonical order when found, else None.
    board : tuple of int
        The ``(cols, rows)`` inner corners looked for.
    detector : str or None
        The detector that found the board (``"sb"`` or ``"classic"``), None when not found.
    image_size : tuple of int or None
        ``(width, height)`` of the decoded image, None when it was not decoded.
    ids : ndarray or None
        The point ids (:meth:`tiltcal.images.targets.Target.points_mm`) of ``corners``, row for row, for
        a ChArUco board or circle grid; None for a checkerboard (all its corners, in order).
    target : Target or None
        The target looked for, when given as a :class:`~tiltcal.images.targets.Target`.
    """

    image: str
    view: str
    z_mm: float
    status: str
    corners: np.ndarray | None
    board: tuple[int, int]
    detector: str | None = None
    image_size: tuple[int, int] | None = None
    ids: np.ndarray | None = None
    target: Target | None = None
    expected_size: tuple[int, int] | None = None  # the size of most images, for an "other size" one

    @property
    def board_name(self) -> str:
        """``"9x6"`` for a checkerboard, else the target's spec (``"charuco:11x8:15:11:DICT_5X5_100"``)."""
        if self.target is not None and self.target.kind != "checkerboard":
            return self.target.spec
        return f"{self.board[0]}x{self.board[1]}"

    @property
    def message(self) -> str:
        """One line for the user: ``"<image>: no such file"``, ``"<image>: not a readable image"``, ..."""
        board = self.board_name
        return {
            "found": f"{self.image}: the {board} board was found",
            "not found": f"{self.image}: the {board} board was not found",
            "missing": f"{self.image}: no such file",
            "unreadable": f"{self.image}: not a readable image",
            "too large": f"{self.image}: too large (more than {MAX_PIXELS // 1_000_000} megapixels)",
            "other size": f"{self.image}: {_size(self.image_size)} px, not the {_size(self.expected_size)} px of "
            "most images (another camera, or a crop?): left out",
        }[self.status]


def _size(size) -> str:
    return "?" if size is None else f"{size[0]} x {size[1]}"


def _one_size(results: list[ImageResult], strict: bool) -> list[ImageResult]:
    """The results with every found image of another size than most marked ``"other size"`` (ties: the first
    found's size wins), or, with ``strict``, an :class:`~tiltcal.base.errors.InputError` naming the first."""
    sizes = Counter(r.image_size for r in results if r.status == "found")
    if len(sizes) < 2:
        return results
    first = next(r.image_size for r in results if r.status == "found")
    common = max(sizes, key=lambda size: (sizes[size], size == first))
    odd = [i for i, r in enumerate(results) if r.status == "found" and r.image_size != common]
    if strict:
        r = results[odd[0]]
        raise InputError(
            f"{r.image}: {_size(r.image_size)} px, but {sizes[common]} images are {_size(common)} px: the images of "
            "one detect run are of one camera, one size (without --strict the others are left out)"
        )
    out = list(results)
    for i in odd:
        out[i] = replace(out[i], status="other size", corners=None, ids=None, expected_size=common)
    return out


def summarise_failures(results: Sequence[ImageResult]) -> str | None:
    """The one-line error when the board was found in no image, or None when it was found somewhere.

    Parameters
    ----------
    results : sequence of ImageResult
        The results of :func:`detect_images`.

    Returns
    -------
    str or None
        ``"none of the N images could be read (M missing, K too large)"`` when no image could be
        read, ``"the 9x6 board was found in none of the N images"`` (with how many could not be
        read, if any) when some could, None when the board was found at least once.
    """
    if not results:
        return "no images to detect the board in"
    if any(r.status == "found" for r in results):
        return None
    n = len(results)
    images = f"{n} image" if n == 1 else f"{n} images"
    unread = sum(r.status not in ("found", "not found") for r in results)
    if unread == n:
        counts = [f"{k} {s}" for s in ("missing", "too large") if (k := sum(r.status == s for r in results))]
        what = "the image could not be read" if n == 1 else f"none of the {images} could be read"
        return what + (f" ({', '.join(counts)})" if counts else "")
    board = results[0].board_name
    if n == 1:
        return f"the {board} board was not found in the image"
    return f"the {board} board was found in none of the {images}" + (f" ({unread} could not be read)" if unread else "")


def detection_points(
    results: Sequence[ImageResult], board: tuple[int, int] | Target, square_mm: float | None = None
) -> PointSet:
    """The points of every image where the board was found, as
    :func:`tiltcal.formats.points_csv.read_points_csv` gives them.

    Parameters
    ----------
    results : sequence of ImageResult
        The results of :func:`detect_images`; images without the board are left out.
    board : tuple of int or Target
        ``(cols, rows)`` inner corners of a checkerboard, as detected, or the
        :class:`~tiltcal.images.targets.Target`.
    square_mm : float, optional
        The side of a square (with a ``(cols, rows)`` board).

    Returns
    -------
    PointSet
        Views labelled in the order of their first appearance among the found images; world
        points ``(i s, j s, z_mm)`` row by row (a checkerboard), or those of each image's point ids
        (:meth:`~tiltcal.images.targets.Target.points_mm` at ``z_mm``; a partial view has the ones found);
        pixels the detected points.

    Raises
    ------
    InputError
        When the board was found in no image (the message of :func:`summarise_failures`).
    ValueError
        When an image's corners do not match ``board``.
    """
    found = [r for r in results if r.status == "found"]
    if not found:
        raise InputError(summarise_failures(results))
    target = board if isinstance(board, Target) else Target("checkerboard", board[0], board[1], float(square_mm))
    xy_all = target.points_mm()
    xys = [xy_all if r.ids is None else xy_all[np.asarray(r.ids, dtype=np.int64)] for r in found]
    if any(r.corners.shape != xy.shape for r, xy in zip(found, xys)):
        name = target.spec if target.kind != "checkerboard" else f"{target.cols}x{target.rows}"
        raise ValueError(f"corners do not match the {name} board")
    ids = list(dict.fromkeys(r.view for r in found))
    index = {v: i for i, v in enumerate(ids)}
    pw = np.vstack([np.column_stack([xy, np.full(len(xy), r.z_mm)]) for r, xy in zip(found, xys)])
    pix = np.vstack([r.corners for r in found])
    view = np.concatenate([np.full(len(xy), index[r.view]) for r, xy in zip(found, xys)])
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


def detect_outputs(
    output: str | os.PathLike, images: Sequence[str | os.PathLike], manifest: str | os.PathLike | None = None
) -> tuple[Path, Path]:
    """The points CSV and its sidecar ``OUTPUT.detect.json``, checked before anything is detected or written.

    Parameters
    ----------
    output : str or os.PathLike
        The points CSV to write.
    images : sequence of str or os.PathLike
        The images given on the command line.
    manifest : str or os.PathLike, optional
        The manifest; it and the images it lists are inputs too.

    Returns
    -------
    tuple of Path
        ``(csv, sidecar)``.

    Raises
    ------
    InputError
        When either is a folder, when their folder does not exist, or when either is one of the
        inputs (an image or the manifest), which writing would destroy.
    """
    out = Path(output)
    sidecar = out.with_name(out.name + ".detect.json")
    folder = out.parent
    if not folder.is_dir():
        raise InputError(f"{out}: the output folder {folder} does not exist")
    if out.is_dir():
        raise InputError(f"{out}: is a folder; --output names the points CSV to write, e.g. {out / 'points.csv'}")
    if sidecar.is_dir():
        raise InputError(f"{sidecar}: is a folder, where the sidecar of {out} would be written")
    inputs = [*images] + ([manifest, *(p for p, _, _ in read_detect_manifest(manifest))] if manifest else [])
    keys = {k: i for i in inputs for k in file_identities(i)}
    for p in (out, sidecar):
        if same_file_in(p, keys) is not None:
            raise InputError(f"{p}: is one of the inputs (an image or the manifest); write the points elsewhere")
    return out, sidecar


def _find_points(img: np.ndarray, board: tuple[int, int] | Target, method: str, refine: str) -> tuple:
    """``(corners or None, detector or None, ids or None)``: a checkerboard's corners (ids None), or a target's points.

    A ChArUco board or circle grid is found by :func:`tiltcal.images.targets.detect_target` (``method``
    does not apply; the detector is the target's kind). An image with a side under
    :data:`MIN_SIDE_PX` holds none.
    """
    if not isinstance(board, Target) or board.kind == "checkerboard":
        corners, used = find_corners(img, board.board if isinstance(board, Target) else board, method, refine)
        return corners, used, None

    if min(img.shape[:2]) < MIN_SIDE_PX:
        return None, None, None
    res = detect_target(img, board, refine=refine)
    return (None, None, None) if res is None else (res[1], board.kind, res[0])


def _detect_one(path: str, board: tuple[int, int] | Target, method: str, refine: str) -> tuple:
    """``(status, corners or None, detector or None, (width, height) or None, ids or None)`` of one image."""
    if not Path(path).exists():
        return "missing", None, None, None, None
    size = header_size(path)
    if size and size[0] * size[1] > MAX_PIXELS:
        return "too large", None, None, None, None
    img = read_image(path)
    if img is None:
        return "unreadable", None, None, None, None
    if img.size > MAX_PIXELS:
        return "too large", None, None, None, None
    corners, used, ids = _find_points(img, board, method, refine)
    status = "found" if corners is not None else "not found"
    return status, corners, used, (int(img.shape[1]), int(img.shape[0])), ids


def detect_images(
    images: Sequence[str | os.PathLike],
    board: tuple[int, int] | Target,
    method: str = "sb",
    manifest: str | os.PathLike | None = None,
    progress: bool | None = None,
    refine: str = "saddle",
    strict: bool = False,
) -> list[ImageResult]:
    """Detect the board in every image. Without a manifest each image is its own view at ``z = 0``.

    Images listed in the manifest come first (in its order), then the other ``images``. A missing
    or unreadable image is a result with that status, never an exception. The images where the
    board is found are of one camera, one size: those of another size than most (:func:`_one_size`) are
    ``"other size"`` and left out or, with ``strict``, an :class:`~tiltcal.base.errors.InputError` names the
    first (an image without the board gives no points: its size does not matter).

    ``board`` is a checkerboard's ``(cols, rows)`` or a :class:`~tiltcal.images.targets.Target` (each
    result then has its ``target`` and, for a ChArUco board or circle grid, the ``ids`` found).
    """
    target, board = (board, board.board) if isinstance(board, Target) else (None, board)
    first: dict[Path, str] = {}
    for i in images:  # one image twice would be two views of one pose: sigmas too small by sqrt(2)
        key = Path(os.path.realpath(i))
        if key in first:
            raise InputError(f"{i}: given twice (as {first[key]} too): each image is one view")
        first[key] = str(i)
    if manifest:
        plan = read_detect_manifest(manifest)
        listed = {p for p, _, _ in plan}
        extra = [Path(i).resolve() for i in images if Path(i).resolve() not in listed]
        plan += [(p, p.stem, 0.0) for p in extra]
    else:
        # each image is its own view, labelled by its stem; by its path where two stems collide
        stems = [Path(i).stem for i in images]
        count = Counter(stems)
        plan = [(Path(i), stem if count[stem] == 1 else str(i), 0.0) for i, stem in zip(images, stems)]
    bar = Progress(len(plan), "detect", enabled=progress)
    out: list[ImageResult] = []
    try:
        for path, view, z in plan:
            status, corners, used, size, ids = _detect_one(str(path), target or board, method, refine)
            out.append(ImageResult(str(path), view, z, status, corners, board, used, size, ids, target))
            bar.advance()
    finally:
        bar.stop()  # a message after it (an error, a signal) starts on its own line
    return _one_size(out, strict)
    return out
