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
import sys
from collections import Counter
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .io import InputError, PointSet, read_manifest_rows

__all__ = [
    "DETECTORS",
    "STATUSES",
    "MIN_SIDE_PX",
    "MAX_SEARCH_PIXELS",
    "MAX_PIXELS",
    "parse_board",
    "detect_corners",
    "ImageResult",
    "detect_images",
    "read_detect_manifest",
    "summarise_failures",
    "detection_points",
    "detect_outputs",
    "file_key",
    "header_size",
    "read_image",
]

DETECTORS = ("sb", "classic")
STATUSES = ("found", "not found", "missing", "unreadable", "too large")
MIN_SIDE_PX = 16
MAX_SEARCH_PIXELS = 4_000_000
MAX_PIXELS = 250_000_000
REFINE_WINDOW = 0.35  # half-window of the full-resolution refinement, in corner spacings


def parse_board(spec: str) -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)``: inner corners along a row and along a column, 3 to 1000 each.

    OpenCV's detectors refuse fewer than 3 (an error, not "not found") and crash on boards of
    2^31 corners; 1000 is far beyond any printed board.
    """
    try:
        a, b = (int(t) for t in spec.lower().split("x"))
    except ValueError:
        raise InputError(f"board {spec!r}: expected COLSxROWS inner corners, e.g. 9x6") from None
    if not (3 <= a <= 1000 and 3 <= b <= 1000):
        raise InputError(f"board {spec!r}: needs 3 to 1000 inner corners along each side")
    return a, b


def _canonical_order(corners: np.ndarray) -> np.ndarray:
    """Reverse a 180-degree-rotated detection so that the first corner is nearest the top-left."""
    if np.sum(corners[0]) > np.sum(corners[-1]):
        return corners[::-1].copy()
    return corners


def _search_factor(shape: tuple[int, ...]) -> int:
    """The smallest integer factor that shrinks an image of ``shape`` to :data:`MAX_SEARCH_PIXELS` or fewer."""
    return max(1, math.ceil(math.sqrt(shape[0] * shape[1] / MAX_SEARCH_PIXELS)))


def _find(gray: np.ndarray, board: tuple[int, int], method: str) -> np.ndarray | None:
    """One OpenCV detector on the whole of ``gray``: corners ``(N, 2)`` in canonical order, or None."""
    import cv2

    if method == "sb":
        ok, c = cv2.findChessboardCornersSB(gray, board, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    else:
        ok, c = cv2.findChessboardCorners(
            gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if ok:
            crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
            c = cv2.cornerSubPix(gray, c, (5, 5), (-1, -1), crit)
    if not ok or c is None:
        return None
    return _canonical_order(c.reshape(-1, 2).astype(float))


def _refine(gray: np.ndarray, corners: np.ndarray, board: tuple[int, int]) -> np.ndarray:
    """Corners found in a shrunk image, refined in ``gray`` at full resolution (``cornerSubPix``).

    The half-window is :data:`REFINE_WINDOW` times the smallest spacing of neighbouring corners
    (2 to 64 px, and inside the image), so it never reaches the next corner.
    """
    import cv2

    grid = corners.reshape(board[1], board[0], 2)
    spacing = min(
        np.linalg.norm(np.diff(grid, axis=1), axis=2).min(), np.linalg.norm(np.diff(grid, axis=0), axis=2).min()
    )
    half = int(np.clip(round(REFINE_WINDOW * spacing), 2, min(64, (min(gray.shape[:2]) - 5) // 2)))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    start = np.ascontiguousarray(corners, dtype=np.float32).reshape(-1, 1, 2)
    return cv2.cornerSubPix(gray, start, (half, half), (-1, -1), crit).reshape(-1, 2).astype(float)


def detect_corners(gray: np.ndarray, board: tuple[int, int], method: str = "sb") -> np.ndarray | None:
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
        One of :data:`DETECTORS`.

    Returns
    -------
    ndarray or None
        The corners in canonical order (the first nearest the top-left).
    """
    import cv2

    if method not in DETECTORS:
        raise ValueError(f"unknown detector {method!r}; choose from {DETECTORS}")
    f = _search_factor(gray.shape)
    small = gray if f == 1 else cv2.resize(gray, (gray.shape[1] // f, gray.shape[0] // f), interpolation=cv2.INTER_AREA)
    if min(small.shape[:2]) < MIN_SIDE_PX:
        return None
    corners = _find(small, board, method)
    if corners is None or f == 1:
        return corners
    return _refine(gray, (corners + 0.5) * f - 0.5, board)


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
        ``"too large"`` (more than :data:`MAX_PIXELS` pixels).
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
            "too large": f"{self.image}: too large (more than {MAX_PIXELS // 1_000_000} megapixels)",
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
        return f"none of the {images} could be read" + (f" ({', '.join(counts)})" if counts else "")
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


def file_key(path: str | os.PathLike) -> tuple[int, int] | str:
    """What makes two paths one file: ``(device, inode)`` of an existing file, else the resolved path.

    Equal keys mean that writing one path would replace the other: symbolic and hard links and other
    spellings of an existing file have its key.
    """
    try:
        st = os.stat(path)
    except OSError:
        return str(Path(path).resolve())
    return st.st_dev, st.st_ino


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
    keys = {file_key(i) for i in inputs}
    for p in (out, sidecar):
        if file_key(p) in keys:
            raise InputError(f"{p}: is one of the inputs (an image or the manifest); write the points elsewhere")
    return out, sidecar


def _png_size(head: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG's IHDR chunk (the 24 bytes after the signature), or None."""
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_size(fh) -> tuple[int, int] | None:
    """``(width, height)`` from a JPEG's frame header (SOFn), skipping the segments before it, or None."""
    if fh.read(2) != b"\xff\xd8":
        return None
    for _ in range(1000):  # a real file has a few dozen segments before its frame header
        if fh.read(1) != b"\xff":
            return None
        kind = fh.read(1)
        for _ in range(16):  # fill bytes may precede a marker
            if kind != b"\xff":
                break
            kind = fh.read(1)
        if not kind or kind[0] in (0xDA, 0xFF):  # the end, the start of scan, or too many fill bytes
            return None
        if kind[0] == 0x01 or 0xD0 <= kind[0] <= 0xD7:  # markers without a segment
            continue
        length = int.from_bytes(fh.read(2), "big")
        if kind[0] in _JPEG_SOF:
            body = fh.read(5)
            h, w = int.from_bytes(body[1:3], "big"), int.from_bytes(body[3:5], "big")
            return (w, h) if len(body) == 5 and w and h else None
        if length < 2:
            return None
        fh.seek(length - 2, os.SEEK_CUR)
    return None


def header_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """An image's ``(width, height)`` from its file header, without decoding it: PNG and JPEG, else None.

    JPEG's stored size: an EXIF orientation may swap the two when OpenCV decodes it.
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
            if head[:2] != b"\xff\xd8":
                return _png_size(head)
            fh.seek(0)
            return _jpeg_size(fh)
    except OSError:
        return None


def quiet_cv2():
    """OpenCV with its own log lines off (a bad image is reported once, by tiltcal)."""
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    return cv2


@contextmanager
def muted_stderr() -> Iterator[None]:
    """File descriptor 2 on the null device for the block (``sys.stderr`` is flushed first).

    For the image codecs only: libpng and libjpeg print their warnings straight to it. It is the
    process's descriptor, so whatever another thread writes to it meanwhile is lost as well;
    tiltcal reads and writes images from one thread. Without a descriptor 2 nothing is muted.
    """
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def read_image(path: str | os.PathLike, unchanged: bool = False) -> np.ndarray | None:
    """``cv2.imread`` without a word on stderr: 8-bit grey, or with ``unchanged`` as stored; None if unreadable."""
    cv2 = quiet_cv2()
    with muted_stderr():
        return cv2.imread(str(path), cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_GRAYSCALE)


def _detect_one(path: str, board: tuple[int, int], method: str) -> np.ndarray | None | str:
    """The corners, None (board not found) or the status ``"missing"`` / ``"unreadable"`` / ``"too large"``."""
    if not Path(path).exists():
        return "missing"
    size = header_size(path)
    if size and size[0] * size[1] > MAX_PIXELS:
        return "too large"
    img = read_image(path)
    if img is None:
        return "unreadable"
    if img.size > MAX_PIXELS:
        return "too large"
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
    out = []
    for path, view, z in plan:
        res = _detect_one(str(path), board, method)
        if isinstance(res, str):
            out.append(ImageResult(str(path), view, z, res, None, board))
        else:
            out.append(ImageResult(str(path), view, z, "found" if res is not None else "not found", res, board))
        bar.advance()
    return out
