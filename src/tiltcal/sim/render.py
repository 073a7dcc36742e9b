"""Synthetic images of calibration targets through the tilted-sensor model.

:func:`render_target` renders any :class:`tiltcal.images.targets.Target` (checkerboard, ChArUco, circle
grids) or checkerboard :class:`~tiltcal.images.targets.Board`: the lens blur on a grid finer than the
pixels. A checkerboard's fine pixels are the board's exact mean over their footprints (its edges are straight
in its plane: the compiled :mod:`tiltcal.sim._render` cuts each footprint along them), which keeps the rendered
truth within about 0.002 px; every other target's are point-sampled, their edge pixels with stratified rays
(``EDGE_SUPERSAMPLE``; 3 x 3 rays per pixel, blurred on the pixel grid, moved detected points by 0.01-0.08 px).

Each ray is found by the exact back-projection (:func:`tiltcal.model.camera.pixels_to_normalized`) at the
pixels' corners, interpolated inside a pixel, intersected with the board plane and shaded by what it
hits; the lens blur (Gaussian, ``blur_px``) acts before the pixels integrate the image (see
:func:`render_target`); then sensor noise (Gaussian, ``noise_gray`` grey levels) and 8-bit
quantisation. The checkerboard has ``cols x rows`` inner corners (OpenCV's convention: ``9x6`` has
10 x 7 squares), square ``square_mm``, a white margin of one square, on a grey background.

Corner ``(i, j)`` (``i`` along a row, ``0 <= i < cols``) is the world point ``(i s, j s, z)``:
the board lies in the world plane ``Z = z``, so a 2.5-D capture moves it along its normal by ``z``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcal.base.compiled import kernel
from tiltcal.base.progress import Progress
from tiltcal.images.targets import Board, Target
from tiltcal.model.camera import Intrinsics, Pose, look_at_pose, pixels_to_normalized, project

_render = kernel("tiltcal.sim._render")

__all__ = [
    "Board",
    "render_target",
    "target_pixels",
    "Shot",
    "capture",
    "LaserImage",
    "render_laser_line",
    "capture_names",
    "shot_name",
]


def _rays_to_board(
    intr: Intrinsics, pose: Pose, uv: np.ndarray | None, z_mm: float, n: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Board-plane ``(x, y)`` hit by the rays of pixel positions ``uv`` (NaN behind the camera or parallel).

    Or of the rays of normalised coordinates ``n`` when given.
    """
    n = pixels_to_normalized(intr, uv) if n is None else n
    s_mat = pose.matrix
    centre = -s_mat.T @ np.asarray(pose.tvec_mm)
    d = [n[:, 0] * s_mat[0, k] + n[:, 1] * s_mat[1, k] + s_mat[2, k] for k in range(3)]  # S^T (n, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z_mm - centre[2]) / d[2]
        t[~(t > 0)] = np.nan
    return centre[0] + t * d[0], centre[1] + t * d[1]


def _shade(target, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Grey in [0, 1]: black 0.08, white 0.92, background (off the board, or no hit) 0.45."""
    r = target.reflectance(x, y)
    return np.where(np.isfinite(r), 0.08 + 0.84 * np.nan_to_num(r), 0.45)


def _corner_rays(intr: Intrinsics, image_size: tuple[int, int]) -> np.ndarray:
    """Normalised coordinates ``(H + 1, W + 1, 2)`` of the pixels' corners (pixel ``(u, v)`` spans ``u +- 0.5``)."""
    w, h = image_size
    vv, uu = np.mgrid[0 : h + 1, 0 : w + 1]
    uv = np.column_stack([uu.ravel() - 0.5, vv.ravel() - 0.5]).astype(float)
    return pixels_to_normalized(intr, uv).reshape(h + 1, w + 1, 2)


def _board_homogeneous(intr: Intrinsics, pose: Pose, corners: np.ndarray, z_mm: float) -> np.ndarray:
    """``(H + 1, W + 1, 3)``: for each pixel corner's ray ``n``, ``(X, Y, W)`` with its board point ``(X / W, Y / W)``.

    The ray ``d = S^T (n, 1)`` from the centre ``c = -S^T T`` meets the plane ``z = z_mm`` at ``c + t d``,
    ``t = (z_mm - c_z) / d_z``: ``x = (c_x d_z + (z_mm - c_z) d_x) / d_z``, linear in ``(n, 1)`` above and
    below. A bilinear interpolation of the rays is therefore the same interpolation of these three
    numbers: :func:`_sample` interpolates them and divides, exactly as if it had interpolated the rays.
    """
    s_mat = pose.matrix
    c = -s_mat.T @ np.asarray(pose.tvec_mm, float)
    d = corners @ s_mat[:2] + s_mat[2]  # (H+1, W+1, 3): S^T (n, 1)
    dz = z_mm - c[2]
    return np.stack([c[0] * d[..., 2] + dz * d[..., 0], c[1] * d[..., 2] + dz * d[..., 1], d[..., 2]], axis=-1)


def _sample(
    intr, pose, target, pixels: np.ndarray, n: int, z_mm: float, corners, jitter=None, chunk: int = 1_500_000
):
    """Grey of an ``n x n`` grid of point samples in each pixel ``(u, v)`` of ``pixels``: ``(P, n, n)``.

    Sample ``(i, j)`` (row, column) of a pixel is at ``(u, v) + ((j + 0.5) / n - 0.5, (i + 0.5) / n - 0.5)``,
    or with ``jitter`` (a ``np.random.Generator``) anywhere in its cell ``(j + U, i + U) / n - 0.5``
    (stratified sampling): a regular grid quantises the area an edge parallel to it covers, to the same
    fraction in every pixel along it (0.012-0.027 px of corner error at 8 x 8, against about 0.001
    jittered). Its ray is interpolated bilinearly between the exact rays of the pixel's ``corners``
    (:func:`_corner_rays`; integer ``pixels``), so the rays meet the board exactly; the
    back-projection, a tilt and a distortion, is so smooth that this is within 1e-4 px of
    back-projecting every sample (6e-5 px measured, the paper camera). The interpolation is done on
    the rays' homogeneous board points (:func:`_board_homogeneous`), which is the same and cheaper.
    """
    cell_u, cell_v = np.meshgrid(np.arange(n), np.arange(n))
    cell_u, cell_v = cell_u.ravel(), cell_v.ravel()
    hom = _board_homogeneous(intr, pose, corners, z_mm)
    out = np.empty((len(pixels), n * n))
    step = max(1, chunk // (n * n))
    for a in range(0, len(pixels), step):
        p = pixels[a : a + step]
        shape = (len(p), n * n)
        ju, jv = (jitter.random(shape), jitter.random(shape)) if jitter is not None else (0.5, 0.5)
        fu, fv = (cell_u + ju) / n, (cell_v + jv) / n  # the samples' place in their pixel, 0..1 from its corner
        iu, iv = p[:, 0].astype(np.int64), p[:, 1].astype(np.int64)
        c00, c01, c10, c11 = hom[iv, iu], hom[iv, iu + 1], hom[iv + 1, iu], hom[iv + 1, iu + 1]  # (p, 3) each
        x, y, w = (_bilinear(c00[:, k], c01[:, k], c10[:, k], c11[:, k], fu, fv) for k in range(3))
        with np.errstate(divide="ignore", invalid="ignore"):
            behind = ~(w * (z_mm - _centre_z(pose)) > 0)  # t = (z_mm - c_z) / d_z must be positive
            x, y = x / w, y / w
        x[behind] = np.nan
        y[behind] = np.nan
        out[a : a + step] = _shade(target, x, y)
    return out.reshape(len(pixels), n, n)


def _checker_coverage(target: Target, intr: Intrinsics, pose: Pose, corners, f: int, z_mm: float) -> np.ndarray:
    """A checkerboard's grey ``(H W, f, f)`` of each pixel's ``f x f`` fine pixels, each the board's exact mean over
    its footprint (the compiled :mod:`tiltcal.sim._render`): the quadrilateral of the board points of its corner
    rays, interpolated as :func:`_sample` interpolates its samples', cut along the board's edges."""
    hom = np.ascontiguousarray(_board_homogeneous(intr, pose, corners, z_mm))
    h, w = hom.shape[0] - 1, hom.shape[1] - 1
    x0, y0, x1, y1 = target.extent_mm
    board = (float(target.pitch_mm), float(x0), float(y0), float(x1), float(y1), int(target.cols), int(target.rows))
    out = np.empty((h * w, f, f))
    _render.checker_coverage(hom, h, w, f, z_mm - _centre_z(pose), board, out)
    return out


def _bilinear(c00, c01, c10, c11, fu, fv) -> np.ndarray:
    """``top + (bottom - top) fv`` with ``top = c00 + (c01 - c00) fu`` (and ``bottom`` of ``c1.``): ``(P, S)``.

    The corners' values ``(P,)`` at the samples' places ``fu``, ``fv`` ``(P, S)`` (or ``(S,)``), in place in
    two buffers: the same numbers as the expression, without its temporaries (the renderer's hot path).
    """
    top = np.multiply(fu, (c01 - c00)[:, None])
    top += c00[:, None]
    out = np.multiply(fu, (c11 - c10)[:, None])
    out += c10[:, None]
    out -= top
    out *= fv
    out += top
    return out


def _centre_z(pose: Pose) -> float:
    """The camera centre's board-frame ``z`` (``-S^T T``)."""
    return float(-(pose.matrix.T @ np.asarray(pose.tvec_mm, float))[2])


DEPTHS_MM = (0.0, 15.0, 30.0, 45.0)  # a 2.5-D capture's board offsets along its normal


# The edge pixels' rays per side in render_target (stratified), for targets other than checkerboards. The saddle
# fit's error against the truth on noise-free 640x480 checkerboards (0.8 px blur, the fine grid 4x) when they were
# sampled so too: 16: 0.0025 px RMS, 24: 0.0016 px (0.0015 at an 8x fine grid); a regular 16 x 16 grid instead:
# 0.0012 px in general but 0.02-0.08 px on corners whose edges run along the pixel rows. About 1.3 s (16) and 2.3 s
# (24) per image on the loaded 2-core machine; a checkerboard's exact coverage takes 0.25 s.
EDGE_SUPERSAMPLE = 24
EDGE_JITTER_SEED = 20261213  # the stratified samples' positions at the edges


def render_target(
    intr: Intrinsics,
    pose: Pose,
    target,
    image_size: tuple[int, int],
    z_mm: float = 0.0,
    supersample: int = 4,
    blur_px: float = 0.6,
    noise_gray: float = 1.5,
    rng: np.random.Generator | None = None,
    edge_supersample: int | None = EDGE_SUPERSAMPLE,
) -> np.ndarray:
    """A ``uint8`` image (H x W) of any :class:`tiltcal.images.targets.Target` (or :class:`Board`) seen by the camera.

    The image is rendered on a grid ``supersample`` times finer than the pixels. A checkerboard's fine pixel is
    the board's exact mean over its footprint: the quadrilateral of the board points of its corner rays
    (interpolated between the exact rays of the pixel's corners, within 1e-4 px), cut along the squares' and the
    board's edges, its pieces' areas weighted by their grey (the area is the board's, not the image's: the
    difference across a fine pixel is of the order of its size over the focal length, 1e-4 of its area; at grazing
    incidence it is not: a board seen 89.9 deg off its normal rendered 136 grey where image-area rays give 142). Any
    other target's fine pixel is one ray; in the pixels where those rays differ or differ from a neighbour's,
    and their eight neighbours, each fine pixel is the mean of stratified random rays, ``edge_supersample`` per
    pixel side (None: not; the same positions for the same arguments; a checkerboard needs none). The lens blur
    (Gaussian, ``blur_px``) acts on the fine image, as the optics blur the image before the sensor integrates it;
    then each pixel is the mean of its fine pixels, the noise is added and the grey quantised to 8 bits.
    Blurring the pixel grid instead (each pixel's area first) gives an edge profile that depends on where the
    edge crosses its pixel: 0.011-0.013 px of corner error that no detector can remove, against 0.0023 px this
    way (noise-free checkerboards, 0.8 px blur, 4x fine grid, 8 poses; 0.0022 at 8x: the saddle model's own; the
    corner fit of :mod:`tiltcal.images.corners`; 0.0034 px with the stratified rays). Grey: black 0.08,
    white 0.92, 0.45 off the board.
    """
    import cv2  # deferred: start-up time

    if isinstance(target, Board):
        target = Target("checkerboard", target.cols, target.rows, target.square_mm)
    w, h = image_size
    f = int(supersample)
    corners = _corner_rays(intr, image_size)
    if getattr(target, "kind", None) == "checkerboard":  # straight edges: each fine pixel's exact coverage
        fine = _checker_coverage(target, intr, pose, corners, f, z_mm)
    else:
        fine = _point_sampled(intr, pose, target, image_size, f, z_mm, corners, edge_supersample)
    img = fine.reshape(h, w, f, f).transpose(0, 2, 1, 3).reshape(h * f, w * f)
    if blur_px > 0:  # the optics blur the image on the sensor, then each pixel integrates its area
        img = cv2.GaussianBlur(img, (0, 0), blur_px * f)
    img = img.reshape(h, f, w, f).mean(axis=(1, 3))
    rng = rng or np.random.default_rng(0)
    img = img * 255.0 + rng.normal(0.0, noise_gray, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _point_sampled(intr, pose, target, image_size, f: int, z_mm: float, corners, edge_supersample) -> np.ndarray:
    """Any target's grey ``(H W, f, f)`` of each pixel's fine pixels: one ray each, and in the edge pixels (their
    rays differ, or their neighbours' do) and their eight neighbours the mean of ``edge_supersample`` stratified
    rays a pixel side (:func:`render_target`)."""
    import cv2  # deferred: start-up time

    w, h = image_size
    vv, uu = np.mgrid[0:h, 0:w]
    pixels = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    fine = _sample(intr, pose, target, pixels, f, z_mm, corners)  # (P, f, f): one ray per fine pixel
    if edge_supersample and int(edge_supersample) > f:
        # an edge pixel: its rays differ, or its neighbours' do (an edge between two rows of rays)
        mean = fine.mean(axis=(1, 2)).reshape(h, w)
        box = np.ones((3, 3), np.uint8)
        edge = (fine.min(axis=(1, 2)) != fine.max(axis=(1, 2))).reshape(h, w)
        edge |= cv2.dilate(mean, box) != cv2.erode(mean, box)
        near = cv2.dilate(edge.astype(np.uint8), box).ravel() > 0
        m = -(-int(edge_supersample) // f)  # each fine pixel of an edge pixel: the mean of m x m jittered rays
        jitter = np.random.default_rng(EDGE_JITTER_SEED)  # the same image for the same arguments
        rays = _sample(intr, pose, target, pixels[near], f * m, z_mm, corners, jitter)
        fine[near] = rays.reshape(-1, f, m, f, m).mean(axis=(2, 4))
    return fine


def target_pixels(intr: Intrinsics, pose: Pose, target, z_mm: float = 0.0) -> np.ndarray:
    """The true image points ``(M, 2)`` of a target's point ids (:meth:`tiltcal.images.targets.Target.points_mm`)."""
    xy = target.points_mm()
    return project(intr, pose, np.column_stack([xy, np.full(len(xy), float(z_mm))]))


@dataclass(frozen=True)
class Shot:
    """One rendered image of a capture: its view label, board depth and the true pose."""

    name: str
    view: str
    z_mm: float
    pose: Pose
    image: np.ndarray


def shot_name(kind: str, view: int, z_mm: float) -> str:
    """The file name of a :func:`capture` image: ``view03.png``, or ``view03_z+015.0.png`` for a 2.5-D capture."""
    return f"view{view:02d}_z{z_mm:+06.1f}.png" if kind == "2.5d" else f"view{view:02d}.png"


def capture_names(kind: str, n_views: int, depths_mm=DEPTHS_MM) -> list[str]:
    """The file names :func:`capture` gives its images, in its order (known before anything is rendered)."""
    return [shot_name(kind, v, z) for v in range(n_views) for z in (depths_mm if kind == "2.5d" else (0.0,))]


def capture(
    intr: Intrinsics,
    board: Board,
    image_size: tuple[int, int] = (640, 480),
    kind: str = "planar",
    n_views: int = 8,
    depths_mm=DEPTHS_MM,
    distance_mm: float | None = None,
    max_angle_deg: float = 35.0,
    seed: int = 0,
    progress: bool | None = None,
    **render_kw,
) -> list[Shot]:
    """Images of a calibration capture with known truth.

    ``kind="planar"``: the board in ``n_views`` poses (each image its own view, ``z = 0``), tilted
    up to ``max_angle_deg`` towards the camera. ``kind="2.5d"``: ``n_views`` camera placements, the
    board moved along its normal to each of ``depths_mm`` (one image per placement and depth).

    ``board`` is a :class:`Board` or a :class:`tiltcal.images.targets.Target` (:func:`render_target`). The
    camera looks at the middle of the board's points from ``distance_mm``: by default 220 mm for a
    9x6 board of 10 mm squares (points spanning 80 x 50 mm), and for any other board or target as far
    as makes its points look as large. ``progress``: a bar on stderr (:class:`~tiltcal.base.progress.Progress`).
    """
    rng = np.random.default_rng(seed)
    if isinstance(board, Board):
        board = Target("checkerboard", board.cols, board.rows, board.square_mm)
    xy = board.points_mm()
    centre = np.array([*(xy.min(axis=0) + xy.max(axis=0)) / 2, 0.0])
    if distance_mm is None:  # the points look as large as a 9x6 board's of 10 mm squares from 220 mm
        span = board.span_mm
        distance_mm = 220.0 * max(span[0] / 80.0, span[1] / 50.0)
    shots = []
    depths = depths_mm if kind == "2.5d" else (0.0,)
    bar = Progress(n_views * len(depths), "render", enabled=progress)
    try:
        for v in range(n_views):
            ang = np.radians(rng.uniform(10.0, max_angle_deg))
            az = rng.uniform(0, 2 * np.pi)
            direction = np.array([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), -np.cos(ang)])
            pose = look_at_pose(centre + distance_mm * direction, centre, rng.uniform(-0.3, 0.3))
            for z in depths:
                img = render_target(intr, pose, board, image_size, z_mm=z, rng=rng, **render_kw)
                shots.append(Shot(shot_name(kind, v, z), f"view{v:02d}", float(z), pose, img))
                bar.advance()
    finally:
        bar.stop()  # a message after it (an error, a signal) starts on its own line
    return shots


@dataclass(frozen=True)
class LaserImage:
    """A rendered laser-line image and its truth.

    Attributes
    ----------
    image : numpy.ndarray
        ``(H, W)`` uint8, grey levels.
    truth_uv : numpy.ndarray
        ``(M, 2)`` pixels ``(u, v)``: points of the true line centre (the projection of the line where
        the sheet's centre plane meets the board plane), about one pixel apart, inside the image
        (``0 <= u <= W - 1``, ``0 <= v <= H - 1``), in order along the line.
    """

    image: np.ndarray
    truth_uv: np.ndarray


def _fine_rays(corners: np.ndarray, rows: slice, f: int) -> np.ndarray:
    """Normalised rays ``(h f, W f, 2)`` of the ``f x f`` regular samples of the pixels of ``rows``.

    Sample ``(i, j)`` of pixel ``(u, v)`` is at ``(u, v) + ((j + 0.5) / f - 0.5, (i + 0.5) / f - 0.5)``; its ray is
    interpolated bilinearly between the exact rays of the pixel's ``corners`` (:func:`_corner_rays`), as
    :func:`_sample` does, separably: along the rows of corners, then along the columns.
    """
    c = corners[rows.start : rows.stop + 1]
    a = ((np.arange(f) + 0.5) / f)[None, None, :, None]  # the samples' place in their pixel, 0..1 from its corner
    c = (c[:, :-1, None] * (1 - a) + c[:, 1:, None] * a).reshape(len(c), -1, 2)  # (h + 1, W f, 2)
    c = c[:-1, None] * (1 - a[0, :, :, None]) + c[1:, None] * a[0, :, :, None]  # (h, f, W f, 2)
    return c.reshape(-1, c.shape[2], 2)


def _laser_truth(intr: Intrinsics, pose: Pose, normal: np.ndarray, distance_mm: float, image_size, z_mm: float):
    """Points ``(M, 2)`` about a pixel apart of the projected line where the sheet's plane meets the board plane."""
    w, h = image_size
    s_mat, t = pose.matrix, np.asarray(pose.tvec_mm, float)
    m, c = s_mat.T @ normal, distance_mm - normal @ t  # the sheet in the world: m . X_w = c
    direction = np.array([m[1], -m[0], 0.0])  # along the line, in the plane Z = z_mm
    if np.linalg.norm(direction) < 1e-12:  # the sheet is parallel to the board
        return np.empty((0, 2))
    direction /= np.linalg.norm(direction)
    foot = np.array([*(c - m[2] * z_mm) * m[:2] / (m[:2] @ m[:2]), z_mm])  # the line's point nearest the world Z axis
    # the line's visible stretch lies within the board points of the image's border rays
    border = np.concatenate([np.column_stack([np.linspace(0, w - 1, w), np.full(w, v)]) for v in (0, h - 1)]
                            + [np.column_stack([np.full(h, u), np.linspace(0, h - 1, h)]) for u in (0, w - 1)])
    bx, by = _rays_to_board(intr, pose, border, z_mm)
    along = (np.column_stack([bx, by]) - foot[:2]) @ direction[:2]
    along = along[np.isfinite(along)]
    if along.size == 0:
        return np.empty((0, 2))
    far = 1e3 * np.linalg.norm(t)  # rays near the horizon hit the plane far away: a bound
    s = np.linspace(max(along.min(), -far), min(along.max(), far), 20001)
    points = foot + s[:, None] * direction
    uv = project(intr, pose, points)
    # a point's pixel must back-project to its ray (not a point behind the camera or beyond a distortion's fold)
    lens = pose.to_lens(points)
    with np.errstate(invalid="ignore", divide="ignore"):
        ray = lens[:, :2] / lens[:, 2:3]
        back = pixels_to_normalized(intr, np.nan_to_num(uv, nan=-1e9))
        seen = (lens[:, 2] > 0) & (np.abs(back - ray).max(axis=1) < 1e-9 * (1 + np.abs(ray).max(axis=1)))
    seen &= (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    if seen.sum() < 2:
        return uv[seen]
    s, uv = s[seen], uv[seen]
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(uv, axis=0).T))])  # pixels along the line
    uv = project(intr, pose, foot + np.interp(np.arange(0.0, arc[-1], 1.0), arc, s)[:, None] * direction)
    return uv[(uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)]  # a stretch outside


def render_laser_line(
    intr: Intrinsics,
    pose: Pose,
    sheet_normal,
    sheet_distance_mm: float,
    image_size: tuple[int, int],
    *,
    z_mm: float = 0.0,
    sheet_sigma_mm: float = 0.35,
    peak_grey: float = 150.0,
    background_grey: float = 12.0,
    speckle: float = 0.2,
    speckle_grain_px: float = 1.0,
    noise_gray: float = 1.5,
    blur_px: float = 0.6,
    rng: np.random.Generator | None = None,
    supersample: int = 4,
    extent_mm: tuple[float, float, float, float] | None = None,
) -> LaserImage:
    """An image of the line a laser sheet draws on the board, and the line's true centre.

    Parameters
    ----------
    intr, pose : Intrinsics, Pose
        The camera and the board's pose: a world point ``X_w`` is ``X_c = R X_w + t`` in the camera.
    sheet_normal : array_like
        ``(3,)`` the sheet's normal in the camera frame (normalised here).
    sheet_distance_mm : float
        The sheet's centre plane is ``{X_c : normal . X_c = sheet_distance_mm}``, mm.
    image_size : tuple of int
        ``(W, H)`` pixels.
    z_mm : float
        The board is the world plane ``Z = z_mm``.
    sheet_sigma_mm : float
        The sheet's Gaussian half-thickness (one sigma), mm: a board point at distance ``e`` from the
        centre plane receives ``exp(-e^2 / (2 sheet_sigma_mm^2))`` of the peak. The default draws a line
        about 4.5 px wide (FWHM, with the blur) from 200 mm with an 8 mm lens and 10 um pixels.
    peak_grey : float
        The grey of the line's centre above the background (before speckle and blur). Above
        ``255 - background_grey`` the sensor clips the line to a flat top at 255 (saturation).
    background_grey : float
        The dim ambient light on the whole image, grey.
    speckle : float
        Relative std of the laser light's speckle (multiplicative; 0: none): gamma-distributed intensity
        smoothed by a Gaussian of ``speckle_grain_px`` (px), mean 1.
    noise_gray : float
        Std of the additive Gaussian sensor noise, grey.
    blur_px : float
        The lens blur (Gaussian, px), acting before the pixels integrate, as in :func:`render_target`.
    rng : numpy.random.Generator, optional
        The speckle's and the noise's source (default seeded 0).
    supersample : int
        Each pixel is the mean of ``supersample x supersample`` rays (before the blur, on the fine grid).
    extent_mm : tuple of float, optional
        ``(x0, y0, x1, y1)``: the board's extent in its plane (world mm); the light falls on the board only,
        and ``truth_uv`` keeps the line's points on it. Default: the whole plane.

    Returns
    -------
    LaserImage
        The ``uint8`` image (H x W) and the line centre's true pixels ``truth_uv`` (M, 2).

    Notes
    -----
    The rays are those of :func:`render_target` (the exact back-projection at the pixels' corners,
    interpolated), so a board image and a laser image of the same pose agree. The line centre in the
    image is the projection of the 3-D line: the board's light is symmetric about it, and the image's
    about its projection up to the perspective's change of scale across the line (well below 0.01 px here).
    """
    import cv2  # deferred: start-up time
    from scipy.ndimage import gaussian_filter, gaussian_filter1d  # deferred: start-up time

    w, h = image_size
    f = int(supersample)
    normal = np.asarray(sheet_normal, float).reshape(3)
    normal = normal / np.linalg.norm(normal)
    # e = normal . X_c - d is affine in the board point (x, y): e = a x + b y + c
    a, b = normal @ pose.matrix[:, 0], normal @ pose.matrix[:, 1]
    c = normal @ (pose.matrix[:, 2] * z_mm + np.asarray(pose.tvec_mm, float)) - sheet_distance_mm
    corners = _corner_rays(intr, image_size)
    fine = np.empty((h * f, w * f))
    band = max(1, 250_000 // (w * f * f))  # pixel rows per chunk
    for v0 in range(0, h, band):
        rows = slice(v0, min(h, v0 + band))
        rays = _fine_rays(corners, rows, f)
        x, y = _rays_to_board(intr, pose, None, z_mm, rays.reshape(-1, 2))
        e = a * x + b * y + c
        light = np.nan_to_num(np.exp(-0.5 * (e / sheet_sigma_mm) ** 2)) * _on_board(x, y, extent_mm)
        fine[v0 * f : rows.stop * f] = light.reshape(-1, w * f)
    if blur_px > 0:
        fine = cv2.GaussianBlur(fine, (0, 0), blur_px * f)
    laser = fine.reshape(h, f, w, f).mean(axis=(1, 3))
    rng = rng or np.random.default_rng(0)
    if speckle > 0:  # gamma grains smoothed: the shape k gives the relative std `speckle` after smoothing
        r = int(4.0 * speckle_grain_px + 0.5) + 1
        kernel = gaussian_filter1d(np.eye(1, 2 * r + 1, r).ravel(), speckle_grain_px)  # the filter's 1-D kernel
        k = (kernel @ kernel) ** 2 / speckle**2
        laser = laser * gaussian_filter(rng.gamma(k, 1.0 / k, laser.shape), speckle_grain_px, mode="wrap")
    img = background_grey + peak_grey * laser + rng.normal(0.0, noise_gray, laser.shape)
    image = np.clip(np.round(img), 0, 255).astype(np.uint8)
    truth = _laser_truth(intr, pose, normal, float(sheet_distance_mm), image_size, float(z_mm))
    if extent_mm is not None and len(truth):
        truth = truth[_on_board(*_rays_to_board(intr, pose, truth, z_mm), extent_mm)]
    return LaserImage(image, truth)


def _on_board(x: np.ndarray, y: np.ndarray, extent_mm) -> np.ndarray:
    """Whether board points ``(x, y)`` lie within ``extent_mm = (x0, y0, x1, y1)`` (everywhere when None)."""
    if extent_mm is None:
        return np.ones(np.shape(x), bool)
    x0, y0, x1, y1 = extent_mm
    with np.errstate(invalid="ignore"):
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
