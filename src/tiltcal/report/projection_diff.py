"""The difference of two cameras where it matters, in pixels: mrcal's projection diff, for any lens model.

Two calibrations of one camera (or two lens models fitted to the same data) are compared by what they
do, not by their parameters, which different models do not share: every pixel ``q`` of camera ``a`` is
back-projected with ``a`` to its ray (:func:`tiltcal.model.camera.pixels_to_normalized`), the ray is rotated
by ``R`` and projected with ``b``; the difference is ``|b(R a^-1(q)) - q|``, px.

``R`` is the identity, or (``fit_rotation``, the default) the rotation that minimises the sum of the
squared differences: two calibrations of one camera place its lens frame differently (each fits the
extrinsics with the intrinsics, and a small rotation of the frame trades against the centre and the
tilt), so only what no rotation explains is a difference of the cameras. The rotation starts from
Kabsch's solution on the unit rays of both cameras and is refined by Gauss-Newton in pixels.

Where ``a`` has no data the difference means little (mrcal: "the diff is only meaningful where the
calibration data covers"): :func:`covered_pixels` is the grid clipped to the convex hull of the pixels
a calibration observed, :func:`grid_pixels` the whole image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcal.base.errors import InputError
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.opencv_file import implied_model, read_camera_file
from tiltcal.model.camera import Intrinsics, pixels_to_normalized, project_lens_jacobian
from tiltcal.model.rotations import matrix_to_rodrigues, nearest_rotation, rodrigues

__all__ = ["ProjectionDiff", "projection_diff", "grid_pixels", "covered_pixels"]

MAX_ITERATIONS = 100
STEP_TOL_RAD = 1e-13  # Gauss-Newton stops when the rotation's update is below this


@dataclass(frozen=True, eq=False)
class ProjectionDiff:
    """The projection difference of two cameras over a set of pixels.

    Attributes
    ----------
    rotation : (3, 3) array
        From ``a``'s lens frame to ``b``'s: ``b`` projects ``rotation @ ray``; the identity when no
        rotation was fitted.
    difference_px : (N,) array
        ``|b(R a^-1(q)) - q|`` of every pixel ``q``, px; NaN where it is not defined (``used``).
    used : (N,) bool array
        The pixels ``a`` back-projects (its distortion invertible there) and whose rotated ray lies in
        front of ``b``; only these enter the fit and the statistics.
    rms_px, max_px, median_px : float
        Over the used pixels, px (NaN if none is used).
    rotation_deg : float
        The angle of ``rotation``, degrees.
    iterations : int
        Gauss-Newton iterations of the rotation (0 without ``fit_rotation``).
    """

    rotation: np.ndarray
    difference_px: np.ndarray
    used: np.ndarray
    rms_px: float
    max_px: float
    median_px: float
    rotation_deg: float
    iterations: int = 0

    @property
    def n_used(self) -> int:
        return int(np.count_nonzero(self.used))

    def to_dict(self) -> dict:
        """The statistics as plain numbers (no per-pixel arrays), for a JSON document."""
        return {
            "rms_px": float(self.rms_px),
            "max_px": float(self.max_px),
            "median_px": float(self.median_px),
            "rotation_deg": float(self.rotation_deg),
            "rotation": np.asarray(self.rotation, float).tolist(),
            "n_pixels": int(len(self.used)),
            "n_used": self.n_used,
        }


def _unit_rays(normalized: np.ndarray) -> np.ndarray:
    """Unit rays ``(n, 1) / |(n, 1)|`` (N, 3) of normalised coordinates (N, 2)."""
    rays = np.concatenate([normalized, np.ones((len(normalized), 1))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _residuals(b: Intrinsics, rays: np.ndarray, pixels: np.ndarray, rotation: np.ndarray, jacobian: bool = False):
    """``b(R ray) - q`` (N, 2), NaN where the rotated ray is not in front of ``b``; with ``jacobian``
    also its derivative (N, 2, 3) with respect to ``w`` in ``R <- exp([w]x) R``."""
    p = rays @ rotation.T
    pix, _, d_pts = project_lens_jacobian(b, p, jacobian=jacobian, names=())
    res = np.where((p[:, 2:3] > 0) & np.isfinite(pix), pix - pixels, np.nan)
    if not jacobian:
        return res, None
    # d(exp([w]x) p) / dw at 0 is -[p]x, and a row d of d pixel / d p times -[p]x is p x d
    return res, np.cross(p[:, None, :], d_pts)


def _kabsch(a_rays: np.ndarray, b_rays: np.ndarray) -> np.ndarray:
    """The rotation ``R`` minimising ``sum |R a_i - b_i|^2`` over the finite pairs; identity if under 3."""
    ok = np.isfinite(a_rays).all(axis=1) & np.isfinite(b_rays).all(axis=1)
    if np.count_nonzero(ok) < 3:
        return np.eye(3)
    return nearest_rotation(b_rays[ok].T @ a_rays[ok])


def _fit_rotation(b: Intrinsics, rays: np.ndarray, pixels: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, int]:
    """Gauss-Newton on ``sum |b(R ray) - q|^2`` from ``start``; each step halved until the sum falls."""
    rotation = start
    res, jac = _residuals(b, rays, pixels, rotation, jacobian=True)
    cost = float(np.sum(res * res))
    for it in range(1, MAX_ITERATIONS + 1):
        j = jac.reshape(-1, 3)
        r = res.reshape(-1)
        h, g = j.T @ j, j.T @ r
        step = -np.linalg.lstsq(h, g, rcond=1e-12)[0]  # a single pixel leaves the roll about its ray free
        for _ in range(40):
            trial = rodrigues(step) @ rotation
            t_res, t_jac = _residuals(b, rays, pixels, trial, jacobian=True)
            t_cost = float(np.sum(t_res * t_res))  # NaN (a ray turned behind b) is never lower
            if t_cost <= cost:
                break
            step = 0.5 * step
        else:
            return rotation, it
        rotation, res, jac, cost = trial, t_res, t_jac, t_cost
        if np.linalg.norm(step) <= STEP_TOL_RAD:
            return rotation, it
    return rotation, MAX_ITERATIONS


def projection_diff(a: Intrinsics, b: Intrinsics, pixels: np.ndarray, fit_rotation: bool = True) -> ProjectionDiff:
    """The difference between where ``b`` and ``a`` see the rays of ``a``'s pixels.

    Parameters
    ----------
    a, b : Intrinsics
        The two cameras (any lens models, any pixel pitches: the difference is in pixels).
    pixels : (N, 2) array
        Pixels of ``a`` (column, row), e.g. :func:`grid_pixels` or :func:`covered_pixels`.
    fit_rotation : bool
        Fit the rotation of the lens frame between the two cameras (default) or use the identity.

    Returns
    -------
    ProjectionDiff
        The rotation, each pixel's difference and their RMS, maximum and median, px. Pixels ``a``
        cannot back-project (beyond where its distortion is invertible) and pixels whose rotated ray
        falls behind ``b`` get NaN and are dropped from the fit and the statistics (``used``).
    """
    q = np.asarray(pixels, float).reshape(-1, 2)
    rays = _unit_rays(pixels_to_normalized(a, q))
    rotation = np.eye(3)
    iterations = 0
    if fit_rotation and len(q):
        # from Kabsch's rotation or the identity, whichever fits better (at the noise of rounding, the identity)
        starts = [np.eye(3), _kabsch(rays, _unit_rays(pixels_to_normalized(b, q)))]
        res = [_residuals(b, rays, q, r)[0] for r in starts]
        fits = [np.isfinite(r).all(axis=1) for r in res]
        costs = [np.sum(r[f] ** 2) / max(np.count_nonzero(f), 1) if f.any() else np.inf for r, f in zip(res, fits)]
        best = 1 if costs[1] < costs[0] else 0
        start, fit = starts[best], fits[best]
        if fit.any():
            rotation, iterations = _fit_rotation(b, rays[fit], q[fit], start)
    res, _ = _residuals(b, rays, q, rotation)
    diff = np.hypot(res[:, 0], res[:, 1])
    used = np.isfinite(diff)
    d = diff[used]
    stats = (float(np.sqrt(np.mean(d * d))), float(d.max()), float(np.median(d))) if d.size else (np.nan,) * 3
    angle = float(np.degrees(np.linalg.norm(matrix_to_rodrigues(rotation))))
    return ProjectionDiff(rotation, diff, used, *stats, rotation_deg=angle, iterations=iterations)


def grid_pixels(image_size, step_px: float = 16.0) -> np.ndarray:
    """A regular grid over the whole image, from pixel centre 0 to ``W - 1`` and ``H - 1`` inclusive.

    Parameters
    ----------
    image_size : (W, H)
        Image size, px.
    step_px : float
        The largest spacing of the grid, px (the edges are always on it; the spacing is
        ``(W - 1) / ceil((W - 1) / step_px)`` across, likewise down).

    Returns
    -------
    (M, 2) array
        The grid's pixels (column, row), row by row.
    """
    w, h = (int(s) for s in image_size)
    if not (w >= 1 and h >= 1 and step_px > 0):
        raise ValueError(f"image size {w} x {h} and step {step_px} px must be positive")
    u = np.linspace(0.0, w - 1, max(2, int(np.ceil((w - 1) / step_px)) + 1))
    v = np.linspace(0.0, h - 1, max(2, int(np.ceil((h - 1) / step_px)) + 1))
    uu, vv = np.meshgrid(u, v)
    return np.column_stack([uu.ravel(), vv.ravel()])


def covered_pixels(pixels: np.ndarray, image_size, step_px: float = 16.0) -> np.ndarray:
    """The points of :func:`grid_pixels` inside the convex hull of observed ``pixels`` (N, 2): the region
    a calibration's data cover (on its boundary included).

    Returns
    -------
    (M, 2) array
        The covered grid pixels, row by row; empty when the observed pixels span no area (fewer than
        3, or all on a line).
    """
    import cv2  # deferred: start-up time

    grid = grid_pixels(image_size, step_px)
    obs = np.asarray(pixels, float).reshape(-1, 2)
    obs = obs[np.isfinite(obs).all(axis=1)]
    if len(obs) < 3:
        return grid[:0]
    hull = cv2.convexHull(obs.astype(np.float32), clockwise=False).reshape(-1, 2).astype(float)
    if len(hull) < 3:
        return grid[:0]
    edge = np.roll(hull, -1, axis=0) - hull  # (H, 2)
    rel = grid[:, None, :] - hull[None, :, :]  # (M, H, 2)
    cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
    # the hull's orientation in image coordinates (v down) decides the sign of "inside"
    area = np.sum(hull[:, 0] * np.roll(hull[:, 1], -1) - np.roll(hull[:, 0], -1) * hull[:, 1])
    if area == 0:
        return grid[:0]
    tol = 1e-9 * np.linalg.norm(edge, axis=1)[None, :] * max(image_size)
    inside = np.all(np.sign(area) * cross >= -tol, axis=1)
    return grid[inside]


# --- two calibration files ------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FileComparison:
    """:func:`compare_files`: two cameras' projection difference with and without the fitted rotation.

    Attributes
    ----------
    files, formats, models : (str, str)
        Each camera's file, ``"tiltcal"`` or ``"opencv"``, and lens model name (an OpenCV file's: the
        one its non-zero coefficients imply, :func:`tiltcal.formats.opencv_file.implied_model`).
    image_size : (W, H)
        px.
    pixels : str
        ``"grid"`` (every ``step_px`` over the image) or ``"points"`` (the pixels given).
    step_px : float or None
        The grid's spacing, px (None for given pixels).
    fitted, unrotated : ProjectionDiff
        With the best-fitting rotation, and with none.
    """

    files: tuple[str, str]
    formats: tuple[str, str]
    models: tuple[str, str]
    image_size: tuple[int, int]
    pixels: str
    step_px: float | None
    fitted: ProjectionDiff
    unrotated: ProjectionDiff

    def lines(self) -> list[str]:
        """The comparison for the terminal: what was compared, then one line per statistic set."""
        (a, b), (fa, fb), (ma, mb) = self.files, self.formats, self.models
        w, h = self.image_size
        n = len(self.fitted.used)
        over = f"a {self.step_px:g} px grid over {w} x {h}" if self.pixels == "grid" else f"given, {w} x {h} image"
        out = [f"{a} ({fa}, {ma}) against {b} ({fb}, {mb}): {n} pixels ({over})"]
        left = n - self.fitted.n_used
        if left:
            out.append(f"  {left} of them left out: {a} does not back-project them (or {b} sees them behind it)")
        rows = ((f"best rotation {self.fitted.rotation_deg:.4g} deg:", self.fitted), ("no rotation:", self.unrotated))
        for label, d in rows:
            out.append(f"  {label:<28} rms {d.rms_px:.4g} px, median {d.median_px:.4g} px, max {d.max_px:.4g} px")
        return out

    def to_dict(self) -> dict:
        """A JSON document: the two cameras, the pixels and the two sets of statistics (px, degrees)."""
        return {
            "a": {"file": self.files[0], "format": self.formats[0], "model": self.models[0]},
            "b": {"file": self.files[1], "format": self.formats[1], "model": self.models[1]},
            "image_size": [int(s) for s in self.image_size],
            "pixels": self.pixels,
            "step_px": self.step_px,
            "fitted_rotation": self.fitted.to_dict(),
            "no_rotation": self.unrotated.to_dict(),
        }


def compare_files(a_path, b_path, pixels=None, image_size=None, step_px: float = 16.0, pixel_size_mm=None):
    """The projection difference of two calibration files, each a tiltcal JSON or an OpenCV file.

    Parameters
    ----------
    a_path, b_path : str or os.PathLike
        The two files (told apart by content: :func:`tiltcal.formats.opencv_file.read_camera_file`).
    pixels : (N, 2) array or None
        ``a``'s pixels to compare at; None: :func:`grid_pixels` over the image every ``step_px``.
    image_size : (W, H) or None
        px; needed only when neither file gives it, and refused when it differs from a file's.
    step_px : float
        The grid's spacing, px.
    pixel_size_mm : (sx, sy) or None
        The pitch of the OpenCV files. An OpenCV camera projects to the same pixels whatever the pitch
        (its model is in pixels: the pitch only sets the unit of ``lambda``), so the difference does
        not depend on it; without it an OpenCV file takes the pitch it records (tiltcal's export),
        else the other file's if that is tiltcal's, else ``(1, 1)``.

    Returns
    -------
    FileComparison

    Raises
    ------
    InputError
        A file that cannot be read, image sizes that disagree or are unknown, or no pixel ``a`` back-projects.
    """
    paths = (str(a_path), str(b_path))
    sources = [read_camera_file(p) for p in paths]
    tiltcal_pitch = [s.intrinsics.pixel_size_mm for s in sources if isinstance(s, CalibrationFile)]
    cams, formats, models, sizes = [], [], [], []
    for src in sources:
        if isinstance(src, CalibrationFile):
            cams.append(src.intrinsics)
            formats.append("tiltcal")
            models.append(getattr(getattr(src, "model", None), "name", implied_model(src.intrinsics)[0]))
            sizes.append(tuple(src.image_size))
        else:
            pitch = pixel_size_mm or src.pixel_size_mm or (tiltcal_pitch[0] if tiltcal_pitch else (1.0, 1.0))
            cams.append(src.to_intrinsics(pitch))
            formats.append("opencv")
            models.append(implied_model(cams[-1])[0])
            sizes.append(src.image_size)
    size = _common_size(paths, sizes, image_size, InputError)
    q = grid_pixels(size, step_px) if pixels is None else np.asarray(pixels, float).reshape(-1, 2)
    fitted = projection_diff(cams[0], cams[1], q, fit_rotation=True)
    if len(q) and fitted.n_used == 0:
        raise InputError(f"{paths[0]}: no pixel to compare: the camera back-projects none of them")
    return FileComparison(
        paths, tuple(formats), tuple(models), size, "grid" if pixels is None else "points",
        float(step_px) if pixels is None else None, fitted, projection_diff(cams[0], cams[1], q, fit_rotation=False),
    )


def _common_size(paths, sizes, given, error) -> tuple[int, int]:
    """The image size both files (and the one given) agree on."""
    known = [(p, tuple(int(v) for v in s)) for p, s in zip(paths, sizes) if s is not None]
    if given is not None:
        size = (int(given[0]), int(given[1]))
        known = [("the image size given", size)] + known
    if not known:
        raise error(f"{paths[0]}, {paths[1]}: neither file gives the image size; give one")
    first = known[0]
    for other in known[1:]:
        if other[1] != first[1]:
            (pa, (wa, ha)), (pb, (wb, hb)) = first, other
            raise error(f"{pb}: the image is {wb} x {hb} px, {pa} {'is' if given is not None else 'has'} {wa} x {ha}")
    return first[1]
