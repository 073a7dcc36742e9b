"""Calibration targets: checkerboards, ChArUco boards and circle grids (``--board SPEC``).

The spec of ``tiltcal simulate --images --board`` and ``tiltcal detect --board``:

``9x6``
    A checkerboard of 9 x 6 inner corners (OpenCV's convention), square from ``--square-mm``.
``checkerboard:9x6:10``
    The same with its square, 10 mm.
``charuco:11x8:15:11:DICT_5X5_100``
    A ChArUco board of 11 x 8 squares (across x, down y), 15 mm squares, 11 mm markers from the
    ``cv2.aruco`` dictionary ``DICT_5X5_100`` (any ``DICT_*`` name of ``cv2.aruco``). The layout is
    ``cv2.aruco.CharucoBoard``'s: the top-left square black, markers 0, 1, ... in the white squares
    row by row; its (11 - 1) x (8 - 1) inner corners are the points, ids row by row.
``circles:4x11:20[:DIAM]``
    A symmetric grid of dark circles: OpenCV's ``patternSize`` (4 circles per row, 11 rows),
    centres 20 mm apart along both axes; circle ``(j, i)`` at ``(j s, i s)``.
``acircles:4x11:20[:DIAM]``
    An asymmetric grid, with ``findCirclesGrid``'s conventions (OpenCV's calibration sample and
    ``gen_pattern.py``): circle ``(j, i)`` at ``((2 j + i mod 2) s, i s)`` -- rows ``s`` apart, the
    circles of a row ``2 s`` apart, every other row shifted by ``s``.

``DIAM``, the circles' diameter in mm, defaults to 0.4 times the spacing (``gen_pattern.py``'s
radius of spacing / 5); it must be under the spacing. Point ids are OpenCV's order for each kind
(:meth:`Target.points_mm`); the board plane's ``x`` runs along a row, ``y`` down the columns.
When the spec carries the size ``--square-mm`` is optional; both given and different is an error.

Every target is printed dark on white with a white margin (one square or one spacing wide) and is
described analytically by :meth:`Target.reflectance` (0 black, 1 white) with exact edges, which the
renderer samples (:func:`tiltcal.sim.render.render_target`).

Detection (:func:`detect_target`) covers ChArUco boards and circle grids; checkerboards stay with
:mod:`tiltcal.images.detect`'s ``sb`` / ``classic`` detectors.

* ChArUco: ``cv2.aruco.CharucoDetector``; the corners OpenCV interpolates and refines, with their
  ids. A partial view is usable: the ids of the corners found, at least :attr:`Target.min_points`.
* Circle grids: ``cv2.findCirclesGrid`` (a blob detector that accepts small, large and elongated
  blobs), then each centre as the grey-weighted centroid of the darkness in a window around the
  circle (the centroid of the imaged ellipse's area: blur keeps it), then the perspective bias
  corrected. The centre of the image of a circle is not the image of its centre: with a homography
  ``H`` (board -> image) fitted to the measured centres, the image of circle ``C`` is the conic
  ``H^-T C H^-1``; its centre minus ``H(centre)`` is the bias, subtracted from the measurement; ``H``
  is fitted again to the corrected centres and the correction repeated (3 rounds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from tiltcal.base.errors import InputError
from tiltcal.images.corners import refine_corners

__all__ = ["KINDS", "Target", "parse_target", "detect_target", "circle_bias", "DEFAULT_DIAMETER"]

KINDS = ("checkerboard", "charuco", "circles", "acircles")
DEFAULT_DIAMETER = 0.4  # circle diameter, in spacings, when the spec gives none (OpenCV's gen_pattern.py)
BIAS_ROUNDS = 3
WINDOW_PX, RING_PX = 5.0, 3.0  # a circle's centroid window: this far beyond its edge, then the white ring


def _fmt(x: float) -> str:
    return repr(float(x)).removesuffix(".0") if float(x).is_integer() else repr(float(x))


@dataclass(frozen=True)
class Target:
    """A calibration target (see the module docstring for the kinds and their conventions).

    Attributes
    ----------
    kind : str
        ``"checkerboard"``, ``"charuco"``, ``"circles"`` or ``"acircles"``.
    cols, rows : int
        Checkerboard: inner corners; ChArUco: squares; circle grids: OpenCV's ``patternSize``
        (circles per row, rows).
    pitch_mm : float
        The square's side, or the circles' spacing ``s``.
    marker_mm : float or None
        ChArUco: the marker's side.
    dictionary : str or None
        ChArUco: the ``cv2.aruco`` dictionary's name, e.g. ``"DICT_5X5_100"``.
    diameter_mm : float or None
        Circle grids: the circles' diameter.
    """

    kind: str
    cols: int
    rows: int
    pitch_mm: float
    marker_mm: float | None = None
    dictionary: str | None = None
    diameter_mm: float | None = None

    @property
    def spec(self) -> str:
        """The canonical spec: ``parse_target(t.spec) == t``."""
        head = f"{self.kind}:{self.cols}x{self.rows}:{_fmt(self.pitch_mm)}"
        if self.kind == "charuco":
            return f"{head}:{_fmt(self.marker_mm)}:{self.dictionary}"
        if self.kind in ("circles", "acircles"):
            return f"{head}:{_fmt(self.diameter_mm)}"
        return head

    @property
    def board(self) -> tuple[int, int]:
        """``(cols, rows)`` as given in the spec."""
        return self.cols, self.rows

    @property
    def min_points(self) -> int:
        """The fewest points of a usable view: all of them, but 6 for a ChArUco board (partial views)."""
        return min(6, self.n_points) if self.kind == "charuco" else self.n_points

    @property
    def n_points(self) -> int:
        if self.kind == "charuco":
            return (self.cols - 1) * (self.rows - 1)
        return self.cols * self.rows

    def points_mm(self) -> np.ndarray:
        """Board-plane coordinates ``(M, 2)`` of point ids ``0 .. M-1`` (OpenCV's id order for the kind)."""
        s = float(self.pitch_mm)
        if self.kind == "checkerboard":

            return board_corners_xy((self.cols, self.rows), s)
        if self.kind == "charuco":
            j, i = np.mgrid[1 : self.rows, 1 : self.cols]
            return np.column_stack([i.ravel(), j.ravel()]) * s
        i, j = np.mgrid[0 : self.rows, 0 : self.cols]  # i: row, j: position in the row
        x = 2 * j + i % 2 if self.kind == "acircles" else j
        return np.column_stack([x.ravel(), i.ravel()]).astype(float) * s

    @property
    def extent_mm(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the printed board, its white margin included."""
        s = float(self.pitch_mm)
        if self.kind == "checkerboard":
            return -2 * s, -2 * s, (self.cols + 1) * s, (self.rows + 1) * s
        if self.kind == "charuco":
            return -s, -s, (self.cols + 1) * s, (self.rows + 1) * s
        xy = self.points_mm()
        return xy[:, 0].min() - s, xy[:, 1].min() - s, xy[:, 0].max() + s, xy[:, 1].max() + s

    @property
    def span_mm(self) -> tuple[float, float]:
        """The extent of the points along x and y."""
        xy = self.points_mm()
        return float(np.ptp(xy[:, 0])), float(np.ptp(xy[:, 1]))

    @cached_property
    def _marker_bits(self) -> np.ndarray:
        """ChArUco: ``(n_markers, k + 2, k + 2)`` cells of each marker with its black border, 1 white."""
        import cv2  # deferred: start-up time

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        n = self.cols * self.rows // 2
        k = d.markerSize
        out = np.zeros((n, k + 2, k + 2), np.uint8)
        for m in range(n):
            out[m, 1:-1, 1:-1] = cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[m : m + 1], k)
        return out

    def charuco_board(self):
        """The ``cv2.aruco.CharucoBoard`` of a ChArUco target."""
        import cv2  # deferred: start-up time

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), float(self.pitch_mm), float(self.marker_mm), d)

    def reflectance(self, x_mm, y_mm) -> np.ndarray:
        """The board's reflectance at board-plane points: 0 black, 1 white (exact edges), NaN off the board."""
        x = np.asarray(x_mm, float)
        y = np.asarray(y_mm, float)
        x0, y0, x1, y1 = self.extent_mm
        s = float(self.pitch_mm)
        with np.errstate(invalid="ignore"):
            on = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
            out = np.ones(np.broadcast(x, y).shape)
            if self.kind == "checkerboard":  # the renderer's hot path: integer parity, no float modulo
                a, b = np.floor(x / s), np.floor(y / s)
                with np.errstate(invalid="ignore"):  # NaN (no hit) casts to garbage, masked by ``on`` below
                    even = ((a.astype(np.int64) + b.astype(np.int64)) & 1) == 0
                black = even & (a >= -1) & (a < self.cols) & (b >= -1) & (b < self.rows)
                out = np.where(black, 0.0, out)
            elif self.kind == "charuco":
                a, b = np.floor(x / s), np.floor(y / s)
                inside = on & (a >= 0) & (a < self.cols) & (b >= 0) & (b < self.rows)
                black = inside & ((a + b) % 2 == 0)
                out[black] = 0.0
                white = inside & ~black
                ai, bi = a[white].astype(np.int64), b[white].astype(np.int64)
                idx = (bi * self.cols + ai) // 2  # markers fill the white squares row by row
                bits = self._marker_bits
                k = bits.shape[1]
                off = (s - float(self.marker_mm)) / 2
                cx = (x[white] - ai * s - off) / float(self.marker_mm) * k
                cy = (y[white] - bi * s - off) / float(self.marker_mm) * k
                in_marker = (cx >= 0) & (cx < k) & (cy >= 0) & (cy < k)
                val = np.ones(len(idx))
                ci = np.clip(np.floor(cx), 0, k - 1).astype(np.int64)
                cj = np.clip(np.floor(cy), 0, k - 1).astype(np.int64)
                val[in_marker] = bits[idx[in_marker], cj[in_marker], ci[in_marker]]
                out[white] = val
            else:
                r2 = (float(self.diameter_mm) / 2) ** 2
                i = np.clip(np.round(y / s), 0, self.rows - 1)
                shift = i % 2 if self.kind == "acircles" else 0.0
                step = 2.0 if self.kind == "acircles" else 1.0
                j = np.clip(np.round((x / s - shift) / step), 0, self.cols - 1)
                cx, cy = (j * step + shift) * s, i * s
                out[(x - cx) ** 2 + (y - cy) ** 2 < r2] = 0.0
        return np.where(on, out, np.nan)


MIN_SIZE_MM = 1e-3  # a micrometre: below, a board's points and its rendering lose their meaning


def _number(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"board {spec!r}: {what} {text!r} is not a number") from None
    if not (math.isfinite(v) and MIN_SIZE_MM <= v <= 1e6):
        raise InputError(f"board {spec!r}: {what} must be {MIN_SIZE_MM:g} to 1e6 mm")
    return v


def _counts(text: str, spec: str, low: int, what: str) -> tuple[int, int]:
    try:
        a, b = (int(t) for t in text.lower().split("x"))
    except ValueError:
        raise InputError(f"board {spec!r}: expected COLSxROWS {what}, e.g. 9x6") from None
    if not (low <= a <= 1000 and low <= b <= 1000):
        raise InputError(f"board {spec!r}: needs {low} to 1000 {what} along each side")
    return a, b


USAGE = (
    "9x6, checkerboard:9x6:SQUARE, charuco:11x8:SQUARE:MARKER:DICT_5X5_100, circles:4x11:SPACING[:DIAM] "
    "or acircles:4x11:SPACING[:DIAM] (mm)"
)


def parse_target(spec: str, square_mm: float | None = None) -> Target:
    """A ``--board`` spec (see the module docstring) -> :class:`Target`; ``square_mm`` is ``--square-mm``.

    Raises
    ------
    InputError
        One line: a malformed spec, a size missing from both, or two sizes that differ.
    """
    text = str(spec).strip()
    parts = text.split(":")
    kind = parts[0].lower()
    if len(parts) == 1:  # the old spelling: checkerboard inner corners
        if kind in KINDS:
            raise InputError(f"board {spec!r}: give its size, e.g. {kind}:... ({USAGE})")
        kind, parts = "checkerboard", ["checkerboard", text]
    if kind not in KINDS:
        raise InputError(f"board {spec!r}: unknown kind {parts[0]!r}; expected {USAGE}")
    n_fields = {"checkerboard": (2, 3), "charuco": (5, 5), "circles": (3, 4), "acircles": (3, 4)}[kind]
    if not (n_fields[0] <= len(parts) <= n_fields[1]) and not (kind == "checkerboard" and len(parts) == 2):
        raise InputError(f"board {spec!r}: wrong number of ':' fields; expected {USAGE}")
    low = {"checkerboard": 3, "charuco": 3, "circles": 3, "acircles": 2}[kind]
    what = {"checkerboard": "inner corners", "charuco": "squares"}.get(kind, "circles")
    cols, rows = _counts(parts[1], spec, low, what)
    pitch = (
        _number(parts[2], "the square" if kind in ("checkerboard", "charuco") else "the spacing", spec)
        if len(parts) > 2
        else None
    )
    if pitch is None:
        if square_mm is None:
            raise InputError(f"board {spec!r}: no square size: give --square-mm or checkerboard:{cols}x{rows}:SQUARE")
        pitch = _number(repr(float(square_mm)), "the square (--square-mm)", spec)
    elif square_mm is not None and not math.isclose(float(square_mm), pitch, rel_tol=1e-9):
        size = "squares" if kind in ("checkerboard", "charuco") else "spacing"
        raise InputError(f"board {spec!r} has {_fmt(pitch)} mm {size} but --square-mm is {_fmt(square_mm)}: give one")
    if kind == "checkerboard":
        return Target(kind, cols, rows, pitch)
    if kind == "charuco":
        import cv2  # deferred: start-up time

        marker = _number(parts[3], "the marker", spec)
        if marker >= pitch * (1 - 1e-6):  # OpenCV compares in float32
            raise InputError(f"board {spec!r}: the marker ({_fmt(marker)} mm) must be smaller than the square "
                             "(by a millionth of it at least)")
        name = parts[4].strip().upper()
        if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
            raise InputError(f"board {spec!r}: unknown dictionary {parts[4]!r}, e.g. DICT_5X5_100 (cv2.aruco)")
        size = len(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList)
        if cols * rows // 2 > size:
            raise InputError(f"board {spec!r}: needs {cols * rows // 2} markers, {name} has {size}")
        return Target(kind, cols, rows, pitch, marker_mm=marker, dictionary=name)
    diam = _number(parts[3], "the diameter", spec) if len(parts) > 3 else round(DEFAULT_DIAMETER * pitch, 9)
    if diam >= pitch:
        raise InputError(f"board {spec!r}: the diameter ({_fmt(diam)} mm) must be under the spacing")
    return Target(kind, cols, rows, pitch, diameter_mm=diam)


# --- detection -----------------------------------------------------------------------------------


def detect_target(gray: np.ndarray, target: Target, bias_correction: bool = True, refine: str = "saddle"):
    """The points of a ChArUco board or circle grid in an 8-bit grey image.

    A ChArUco board's corners are fitted by :mod:`tiltcal.images.corners` (``refine="saddle"``, a window
    that stays off the markers: :func:`charuco_half_window_px`) or left as OpenCV refined them
    (``"none"``); a circle grid's centres are the circles' (``bias_correction``: the perspective
    bias of the ellipse centres removed).

    Returns
    -------
    tuple of ndarray or None
        ``(ids (K,), pixels (K, 2))``, ids indexing :meth:`Target.points_mm`, or None when fewer
        than :attr:`Target.min_points` were found.
    """
    if target.kind == "charuco":
        return _detect_charuco(gray, target, refine)
    if target.kind in ("circles", "acircles"):
        return _detect_circles(gray, target, bias_correction)
    raise ValueError(f"detect_target: {target.kind} targets are detected by tiltcal.images.detect.detect_corners")


def charuco_half_window_px(target: Target, px_per_mm: np.ndarray) -> np.ndarray:
    """Radius of a corner refiner's window around a ChArUco corner that stays off the markers.

    A marker is inset by the margin ``m = (pitch - marker) / 2`` into its white square, so its point
    nearest the corner is ``m sqrt(2)`` away: the radius is ``1.3 m`` (and at most 0.6 squares), in
    pixels at each corner's local scale ``px_per_mm`` (the smaller axis).
    """
    margin = (float(target.pitch_mm) - float(target.marker_mm)) / 2
    return min(1.3 * margin, 0.6 * float(target.pitch_mm)) * np.asarray(px_per_mm, float)


def _local_scale(ids: np.ndarray, pix: np.ndarray, target: Target) -> np.ndarray:
    """Pixels per mm at each point, from a homography fitted to the points (the smaller axis)."""
    import cv2  # deferred: start-up time

    xy = target.points_mm()[ids]
    h, _ = cv2.findHomography(xy, pix, 0)
    if h is None:
        return np.ones(len(ids))
    p = np.column_stack([xy, np.ones(len(xy))]) @ h.T
    w = p[:, 2]
    # Jacobian of the homography at each point
    j = (h[None, :2, :2] * w[:, None, None] - p[:, :2, None] * h[None, 2:3, :2]) / (w**2)[:, None, None]
    return np.linalg.svd(j, compute_uv=False)[:, 1]


def _detect_charuco(gray: np.ndarray, target: Target, refine: str):
    import cv2  # deferred: start-up time

    det = cv2.aruco.CharucoDetector(target.charuco_board())
    corners, ids, _, _ = det.detectBoard(gray)
    if ids is None or corners is None or len(ids) < target.min_points:
        return None
    ids = ids.ravel().astype(np.int64)
    pix = corners.reshape(-1, 2).astype(float)
    order = np.argsort(ids)
    ids, pix = ids[order], pix[order]
    if refine == "saddle":

        half = np.maximum(np.floor(charuco_half_window_px(target, _local_scale(ids, pix, target))), 2)
        pix = refine_corners(gray, pix, half.astype(int)).xy
    return ids, pix


def _blob_detector(gray: np.ndarray):
    import cv2  # deferred: start-up time

    p = cv2.SimpleBlobDetector_Params()
    p.minArea = 12.0
    p.maxArea = float(gray.shape[0] * gray.shape[1]) / 4
    p.minDistBetweenBlobs = 3.0
    p.filterByCircularity = True
    p.minCircularity = 0.5  # circles seen obliquely are ellipses
    p.filterByInertia = True
    p.minInertiaRatio = 0.05
    p.filterByConvexity = True
    p.minConvexity = 0.85
    p.minThreshold, p.maxThreshold, p.thresholdStep = 30.0, 230.0, 10.0
    return cv2.SimpleBlobDetector_create(p)


def _canonical_grid(pix: np.ndarray, target: Target) -> np.ndarray:
    """A symmetric grid in the one of its orientations that keeps the board's handedness, first point top-left.

    ``findCirclesGrid`` may return a symmetric grid rotated by 180 degrees (any of four turns for a
    square one) or mirrored; the board is seen from its front, so a mirrored order is undone, and of
    the rotations the one whose first point is nearest the image's top-left is kept.
    """
    cols, rows = target.cols, target.rows
    g = pix.reshape(rows, cols, 2)
    cands = [g, g[::-1, ::-1]]
    if cols == rows:
        cands += [np.transpose(g, (1, 0, 2))[:, ::-1], np.transpose(g, (1, 0, 2))[::-1, :]]
    good = []
    for c in cands:
        c = np.ascontiguousarray(c)
        ex, ey = c[0, -1] - c[0, 0], c[-1, 0] - c[0, 0]
        if ex[0] * ey[1] - ex[1] * ey[0] < 0:  # mirrored: x right, y down must turn clockwise in the image
            c = c[:, ::-1]
        good.append(c.reshape(-1, 2))
    return min(good, key=lambda c: c[0].sum())


def circle_bias(h: np.ndarray, centres_mm: np.ndarray, radius_mm: float) -> np.ndarray:
    """The perspective bias ``(K, 2)`` px: the centre of each circle's image minus the image of its centre.

    ``h`` maps the board to the image; circle ``k`` has centre ``centres_mm[k]`` and ``radius_mm``.
    """
    hi = np.linalg.inv(h)
    centres = np.asarray(centres_mm, float)
    p = np.column_stack([centres, np.ones(len(centres))]) @ h.T
    img = p[:, :2] / p[:, 2:]
    cx, cy = centres[:, 0], centres[:, 1]
    c = np.zeros((len(centres), 3, 3))  # each circle's conic, (x - cx)^2 + (y - cy)^2 = r^2
    c[:, 0, 0] = c[:, 1, 1] = 1.0
    c[:, 0, 2] = c[:, 2, 0] = -cx
    c[:, 1, 2] = c[:, 2, 1] = -cy
    c[:, 2, 2] = cx * cx + cy * cy - radius_mm**2
    q = hi.T @ c @ hi  # its image, H^-T C H^-1
    return -np.linalg.solve(q[:, :2, :2], q[:, :2, 2:])[..., 0] - img


def _centroids(gray: np.ndarray, pix: np.ndarray, target: Target, rounds: int = 2) -> np.ndarray:
    """Grey-weighted centroids of the circles' darkness, in windows mapped from the board.

    A pixel belongs to circle ``k``'s window when it maps (through the homography fitted to the
    current centres) within ``r + WINDOW_PX`` pixels of the circle's centre on the board (at most
    ``r + 0.45 g``, ``g`` the gap to the nearest circle); the white level is the median of the ring
    ``RING_PX`` wide outside it (to at most ``r + 0.5 g``). The windows are centred again on the new
    centres, ``rounds`` times.
    """
    import cv2  # deferred: start-up time

    xy = target.points_mm()
    s = float(target.pitch_mm)
    r = float(target.diameter_mm) / 2
    nearest = s * (math.sqrt(2) if target.kind == "acircles" else 1.0)
    gap = nearest - 2 * r
    far_in, far_out = r + 0.45 * gap, r + 0.5 * gap  # the largest window, and ring for the white level
    g = gray.astype(float)
    hgt, wid = g.shape
    cur = pix.copy()
    for _ in range(rounds):
        h, _ = cv2.findHomography(xy, cur, 0)
        if h is None:
            return cur
        hi = np.linalg.inv(h)
        new = cur.copy()
        mm_per_px = 1.0 / _local_scale(np.arange(len(xy)), cur, target)
        for k in range(len(xy)):
            # WINDOW_PX beyond the circle's edge (its blur), then a RING_PX ring: no more (noise)
            r_in = min(far_in, r + WINDOW_PX * mm_per_px[k])
            r_out = min(far_out, r_in + RING_PX * mm_per_px[k]) if r_in < far_in else far_out
            # the window's bounding box from its outline on the board
            t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            ring = np.column_stack([xy[k, 0] + r_out * np.cos(t), xy[k, 1] + r_out * np.sin(t), np.ones_like(t)]) @ h.T
            ring = ring[:, :2] / ring[:, 2:]
            u0, v0 = np.floor(ring.min(axis=0)).astype(int)
            u1, v1 = np.ceil(ring.max(axis=0)).astype(int)
            if u0 < 0 or v0 < 0 or u1 >= wid or v1 >= hgt:
                continue  # keep the blob centre of a circle at the image's edge
            vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
            q = np.column_stack([uu.ravel(), vv.ravel(), np.ones(uu.size)]) @ hi.T
            d = np.hypot(q[:, 0] / q[:, 2] - xy[k, 0], q[:, 1] / q[:, 2] - xy[k, 1])
            patch = g[v0 : v1 + 1, u0 : u1 + 1].ravel()
            inner, outer = d < r_in, (d >= r_in) & (d < r_out)
            if outer.sum() < 8 or inner.sum() < 8:
                continue
            w = np.median(patch[outer]) - patch[inner]
            total = w.sum()
            if total <= 0:
                continue
            new[k] = [np.dot(w, uu.ravel()[inner]) / total, np.dot(w, vv.ravel()[inner]) / total]
        cur = new
    return cur


def _detect_circles(gray: np.ndarray, target: Target, bias_correction: bool = True):
    import cv2  # deferred: start-up time

    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if target.kind == "acircles" else cv2.CALIB_CB_SYMMETRIC_GRID
    try:
        ok, centres = cv2.findCirclesGrid(
            gray, (target.cols, target.rows), flags=flags, blobDetector=_blob_detector(gray)
        )
    except cv2.error:
        return None
    if not ok or centres is None:
        return None
    pix = centres.reshape(-1, 2).astype(float)
    if target.kind == "circles":
        pix = _canonical_grid(pix, target)
    pix = _centroids(gray, pix, target)
    if bias_correction:
        pix = _unbias(pix, target)
    return np.arange(target.n_points), pix


def _unbias(measured: np.ndarray, target: Target, rounds: int = BIAS_ROUNDS) -> np.ndarray:
    """Measured ellipse centres minus the perspective bias, :data:`BIAS_ROUNDS` rounds."""
    import cv2  # deferred: start-up time

    xy = target.points_mm()
    r = float(target.diameter_mm) / 2
    cur = measured
    for _ in range(rounds):
        h, _ = cv2.findHomography(xy, cur, 0)
        if h is None:
            return cur
        cur = measured - circle_bias(h, xy, r)
    return cur


@dataclass(frozen=True)
class Board:
    cols: int  # inner corners along a row
    rows: int
    square_mm: float

    def corners(self, z_mm: float = 0.0) -> np.ndarray:
        return board_corners(self, z_mm)


def board_corners_xy(board: tuple[int, int], square_mm: float) -> np.ndarray:
    """Board coordinates ``(i s, j s)`` of the inner corners, row by row (OpenCV's order)."""
    j, i = np.mgrid[0 : board[1], 0 : board[0]]
    return np.column_stack([i.ravel(), j.ravel()]) * float(square_mm)


def board_corners(board: Board, z_mm: float = 0.0) -> np.ndarray:
    """World points of the inner corners, row by row: ``(i s, j s, z)``, ``(cols * rows, 3)``."""
    xy = board_corners_xy((board.cols, board.rows), board.square_mm)
    return np.column_stack([xy, np.full(len(xy), float(z_mm))])

