"""Laser triangulation: the light sheet of a profile sensor, and profiles in mm (docs/model.md section 10).

Every pixel of a laser line is a ray of the camera (the exact inverse of the lens model,
:func:`~tiltcal.model.camera.pixels_to_normalized`). In a calibration view the line lies on the board
surface, the world plane ``Z = z_mm`` of that view; on an object it lies on the sheet.

The sheet is the plane ``{X : normal . X = distance_mm}`` in the camera frame (OpenCV's, that of the
calibration's ``rvec``/``tvec``). It is estimated as ``q = normal / distance_mm`` (``q . X = 1``), three
free numbers with no constraint, as the sheet never passes through the camera centre.

Two estimators (:func:`fit_sheet`):

* ``two-step``: each laser pixel's ray meets its view's board plane at ``X``; the sheet is the plane of
  least orthogonal distance to the points (SVD). Its covariance is propagated to first order from the
  laser pixels' noise and the camera's joint covariance (intrinsics and poses,
  :class:`~tiltcal.model.covariance.CameraCovariance`).
* ``joint`` (the default): the intrinsics, every pose and the sheet are refined together. Each laser
  pixel contributes its distance, in pixels, to the image of the line where its board meets the sheet
  (the Sampson distance ``e / |de/dp|`` of ``e``, the board point's distance to the sheet), and the board
  corners contribute through the calibration's covariance, an exact Gaussian prior in blocks (the
  corner cost to second order; :meth:`~tiltcal.model.covariance.CameraCovariance.whitening`). The
  laser pixels then also sharpen the poses and the camera.

The laser pixels' noise (px, across the line) is estimated from the residuals (:mod:`tiltcal.laser.line_residuals`:
the detector's error, its correlation along the lines, outliers). A calibration's model spread (the tilt
evidence's explanations) is not the corners' information: the joint prior leaves it out and its
covariance adds it back through the prior's mean.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.base.errors import CalibrationError
from tiltcal.laser.line_residuals import (
    OUTLIER_SIGMA,
    detrended,
    line_correlation,
    offset_variance,
    outliers,
    robust_sigma,
)
from tiltcal.model.camera import Intrinsics, Pose, pixels_to_normalized, project_lens_jacobian
from tiltcal.model.covariance import CameraCovariance
from tiltcal.model.parameters import POSE_SIZE
from tiltcal.model.rotations import left_jacobian, rodrigues
from tiltcal.solve.normal_equations import NormalEquations
from tiltcal.solve.refine import levenberg_marquardt
from tiltcal.solve.views import view_order

__all__ = [
    "METHODS",
    "MIN_BOARD_SHEET_ANGLE_DEG",
    "MIN_RAY_SHEET_ANGLE_DEG",
    "NOISE_FLOOR_PX",
    "VIEW_OUTLIER_SIGMA",
    "MIN_VIEW_PIXELS",
    "MAX_NORMAL_SIGMA_DEG",
    "JOINT_MAX_NOISE_PX",
    "REFUSE_P",
    "LaserPoints",
    "Sheet",
    "SheetFit",
    "Profile",
    "SheetError",
    "fit_sheet",
    "triangulate_on_boards",
    "fit_plane",
    "measure_profile",
    "cramer_rao",
    "sheet_warnings",
]

METHODS = ("joint", "two-step")
MIN_BOARD_SHEET_ANGLE_DEG = 10.0  # a board closer to the sheet's plane than this does not locate it
MIN_RAY_SHEET_ANGLE_DEG = 1.0  # a ray closer to the sheet's plane than this meets it nowhere useful
MIN_VIEWS = 2
# no line is located better than this (px): below it, the joint's information would be a million times the
# corners' and its covariance rounding (noise-free simulations)
NOISE_FLOOR_PX = 1e-3
VIEW_OUTLIER_SIGMA = 10.0  # a view whose line lies this many noise sigmas off the others' sheet is refused
MIN_VIEW_PIXELS = 20  # a view's line: fewer pixels cannot show its noise, trend and outliers
MAX_NORMAL_SIGMA_DEG = 5.0  # a sheet whose normal is less certain than this is not determined
JOINT_MAX_NOISE_PX = 0.3  # beyond, the corners' cost is too far from quadratic for the joint fit's sigmas
REFUSE_P = 1e-6  # a joint fit whose camera or pose moves are this unlikely under the model is refused


class SheetError(CalibrationError):
    """The data do not determine the sheet (a one-line reason naming the row or view)."""


@dataclass(frozen=True)
class Sheet:
    """The plane ``normal . X = distance_mm`` (camera frame), ``normal`` unit, ``distance_mm > 0``."""

    normal: tuple[float, float, float]
    distance_mm: float

    @classmethod
    def from_q(cls, q: np.ndarray) -> Sheet:
        """The sheet ``q . X = 1``."""
        q = np.asarray(q, float)
        n = np.linalg.norm(q)
        return cls(tuple(float(x) for x in q / n), float(1.0 / n))

    @property
    def q(self) -> np.ndarray:
        """``normal / distance_mm`` (3,), mm^-1."""
        return np.asarray(self.normal) / self.distance_mm


@dataclass(frozen=True)
class LaserPoints:
    """Laser-line pixels of calibration views: ``pixels`` (N, 2) px, ``view`` (N,) index into ``view_ids``
    (the calibration's views), ``z_mm`` (N,) the board surface's world Z, ``rows`` (N,) 0-based data rows."""

    pixels: np.ndarray
    view: np.ndarray
    z_mm: np.ndarray
    view_ids: tuple[str, ...]
    rows: np.ndarray


# --- geometry -------------------------------------------------------------------------------------


def rays(intr: Intrinsics, pixels: np.ndarray, names: tuple[str, ...] = ()):
    """Each pixel's ray ``m = (x, y, 1)`` (N, 3); with ``names`` also ``dm/dintrinsics`` (N, 2, C) and
    ``dm/dpixel`` (N, 2, 2).

    The derivatives hold the pixel fixed: ``project(m(theta), theta) = p``, so ``dm = J_m^-1 (dp - J_theta dtheta)``.
    """
    m = np.column_stack([pixels_to_normalized(intr, np.asarray(pixels, float)), np.ones(len(pixels))])
    if not names:
        return m, None, None
    _, d_intr, d_pts = project_lens_jacobian(intr, m, True, names)
    j_inv = np.linalg.inv(d_pts[:, :, :2])
    return m, -j_inv @ d_intr, j_inv


def _board_planes(poses: np.ndarray, view: np.ndarray, z_mm: np.ndarray):
    """Each row's board plane ``n_b . X = d_b`` in the camera frame: ``n_b = R e3`` (N, 3), ``d_b`` (N,)."""
    n_b = rodrigues(poses[:, :3])[view, :, 2]
    return n_b, np.sum(n_b * poses[view, 3:], axis=1) + z_mm


def triangulate_on_boards(intr: Intrinsics, poses, laser: LaserPoints) -> np.ndarray:
    """Where each laser pixel's ray meets its view's board plane, (N, 3) mm, camera frame (NaN: no hit in front)."""
    p = np.array([pose.vector() for pose in poses])
    m, _, _ = rays(intr, laser.pixels)
    n_b, d_b = _board_planes(p, laser.view, laser.z_mm)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = d_b / np.sum(n_b * m, axis=1)
    s[~(s > 0)] = np.nan
    return m * s[:, None]


def fit_plane(points: np.ndarray) -> Sheet:
    """The plane of least orthogonal distance to ``points`` (N, 3): through the centroid, normal the smallest
    singular vector, oriented so that ``distance_mm > 0``."""
    centroid = points.mean(axis=0)
    n = np.linalg.svd(points - centroid, full_matrices=False)[2][-1]
    d = float(n @ centroid)
    return Sheet(tuple(float(x) for x in np.sign(d) * n), abs(d))


def _sheet_rows(intr: Intrinsics, names, poses: np.ndarray, q: np.ndarray, laser: LaserPoints):
    """Each laser pixel's board point's distance to the sheet and its derivatives (module docstring).

    Returns ``e`` (N,) mm, ``g`` (N, 2) ``de/dpixel`` (mm/px) and ``de/d[intrinsics | q | pose of its view]``
    (N, C + 3 + 6), the rotation as the Rodrigues vector.
    """
    m, dm_dt, dm_dp = rays(intr, laser.pixels, names)
    n_b, d_b = _board_planes(poses, laser.view, laser.z_mm)
    t = poses[laser.view, 3:]
    nm = np.sum(n_b * m, axis=1)
    s = d_b / nm
    x = m * s[:, None]
    qn = np.linalg.norm(q)
    e = (x @ q - 1.0) / qn
    de_dx = q / qn
    # X = s m, s = d_b / (n_b . m): dX/dm = s (I - m n_b^T / (n_b . m)) on the (x, y) columns of m
    de_dm = s[:, None] * (de_dx[:2] - (m @ de_dx)[:, None] * n_b[:, :2] / nm[:, None])
    g = np.einsum("ni,nij->nj", de_dm, dm_dp)
    d_intr = np.einsum("ni,nij->nj", de_dm, dm_dt)
    d_q = x / qn - e[:, None] * q / qn**2
    # ds/dn_b = (t - s m) / (n_b . m), ds/dt = n_b / (n_b . m); dn_b = -[n_b]x J_l dv (R <- exp([w]x) R)
    de_ds = m @ de_dx
    ds_dn = (t - s[:, None] * m) / nm[:, None]
    d_w = np.cross(n_b, ds_dn) * de_ds[:, None]  # de/dw = de/ds (n_b x ds/dn_b)
    d_rot = np.einsum("ni,nij->nj", d_w, left_jacobian(poses[:, :3])[laser.view])
    d_t = de_ds[:, None] * n_b / nm[:, None]
    return e, g, np.hstack([d_intr, d_q, d_rot, d_t])


# --- the fit ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SheetFit:
    """A fitted sheet and the camera it belongs with.

    ``intrinsics`` and ``poses`` are the camera's (refined by ``joint``, the calibration's for ``two-step``);
    ``names`` the intrinsics estimated; ``covariance`` (C + 3, C + 3) that of ``[intrinsics names | q]``
    (what :func:`measure_profile` needs); ``noise_px`` the laser pixels' noise across the line;
    ``residual_px`` (N,) each pixel's distance to its view's line image, ``residual_mm`` (N,) its board
    point's distance to the sheet (both for the pixels of ``laser``, those fitted: ``outlier_rows`` are the
    rows screened out, :func:`~tiltcal.laser.line_residuals.outliers`); ``line_correlation`` the factor by which
    the lines' correlated errors widen the laser pixels' share of the covariance
    (:func:`~tiltcal.laser.line_residuals.line_correlation`).
    """

    method: str
    sheet: Sheet
    intrinsics: Intrinsics
    poses: tuple[Pose, ...]
    names: tuple[str, ...]
    covariance: np.ndarray
    noise_px: float
    residual_px: np.ndarray
    residual_mm: np.ndarray
    board_sheet_angle_deg: np.ndarray  # (V,) per calibration view (NaN: no laser pixels)
    iterations: int = 0
    line_correlation: float = 1.0  # the variance factor of errors correlated along the lines (line_correlation)
    laser: LaserPoints | None = None  # the laser pixels fitted (the outliers left out)
    outlier_rows: tuple[int, ...] = ()  # 0-based data rows of the laser pixels left out as outliers
    fallback: str = ""  # why the joint fit asked for returned the two-step one ("": it did not)
    offset_px: float = 0.0  # the sigma of an offset common to each line's pixels (offset_variance), px

    @property
    def q_covariance(self) -> np.ndarray:
        return self.covariance[-3:, -3:]

    @property
    def normal_sigma_deg(self) -> float:
        """One-sigma of the normal's direction: ``sqrt`` of its covariance's trace, deg (the RMS angle)."""
        n, d = np.asarray(self.sheet.normal), self.sheet.distance_mm
        jn = d * (np.eye(3) - np.outer(n, n))  # dn/dq = (I - n n^T) / |q|
        return float(np.degrees(np.sqrt(np.trace(jn @ self.q_covariance @ jn.T))))

    @property
    def distance_sigma_mm(self) -> float:
        n, d = np.asarray(self.sheet.normal), self.sheet.distance_mm
        jd = -n * d**2  # d(1/|q|)/dq
        return float(np.sqrt(jd @ self.q_covariance @ jd))

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residual_mm**2)))

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(np.mean(self.residual_px**2)))


def fit_sheet(
    intr: Intrinsics, poses, camera: CameraCovariance, laser: LaserPoints, method: str = "joint",
    corner_noise_px: float = 0.0,
) -> SheetFit:
    """Fit the sheet to the laser pixels of calibration views (module docstring).

    The joint fit takes the corners' cost as quadratic about the calibration (its covariance): on the
    laser benchmark (docs/benchmarks.md) its sigmas hold within 10 % up to 0.1 px of noise, are 13-28 %
    small from 0.2 to 0.5 px and about 2x at 1 px, while the two-step's hold. So ``"joint"`` returns the
    two-step fit (its ``fallback`` says why) when the laser pixels' noise or ``corner_noise_px`` (the
    calibration's, per coordinate) is over ``JOINT_MAX_NOISE_PX``.

    Parameters
    ----------
    intr, poses : the calibration's camera and its views' poses (``camera``'s order).
    camera : the calibration's joint covariance (``names`` the intrinsics it estimated).
    laser : the laser pixels, ``view`` indexing ``poses``.
    method : ``"joint"`` or ``"two-step"``.

    Raises
    ------
    SheetError
        Fewer than two views with laser pixels at ``MIN_BOARD_SHEET_ANGLE_DEG`` or more to the sheet, points
        on one line, a ray that misses its board, or rays within ``MIN_RAY_SHEET_ANGLE_DEG`` of the sheet.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}")
    if camera.n_views != len(poses):
        raise ValueError(f"the covariance has {camera.n_views} poses for {len(poses)} views")
    x = triangulate_on_boards(intr, poses, laser)
    miss = np.flatnonzero(~np.isfinite(x[:, 0]))
    if len(miss):
        i = miss[0]
        raise SheetError(
            f"row {laser.rows[i] + 1} (view {laser.view_ids[laser.view[i]]}): its ray does not meet the view's "
            "board plane in front of the camera"
        )
    sheet = _first_sheet(x, laser, poses)
    p0 = np.array([pose.vector() for pose in poses])
    e, g, _ = _sheet_rows(intr, camera.names, p0, sheet.q, laser)
    res_px = e / np.linalg.norm(g, axis=1)
    bad = outliers(res_px, laser.view, laser.pixels, NOISE_FLOOR_PX)
    keep = ~bad
    outlier_rows = tuple(int(r) for r in laser.rows[bad])
    laser = LaserPoints(laser.pixels[keep], laser.view[keep], laser.z_mm[keep], laser.view_ids, laser.rows[keep])
    _check_views(x[keep], np.linalg.norm(g[keep], axis=1), res_px[keep], laser)
    if outlier_rows:
        sheet = _first_sheet(x[keep], laser, poses)
    _check_rays(intr, sheet, laser)
    angles = _board_angles(poses, sheet, laser)
    fit = _two_step(intr, p0, camera, laser, sheet, angles)
    coarse = max(fit.noise_px, corner_noise_px)
    if method == "joint" and coarse > JOINT_MAX_NOISE_PX:
        what = "laser pixels" if fit.noise_px >= corner_noise_px else "corners"
        fit = replace(fit, fallback=(
            f"the two-step fit, not the joint one: the {what} are located to {coarse:.2g} px, over the joint "
            f"fit's {JOINT_MAX_NOISE_PX:g} px"
        ))
    elif method == "joint":
        fit = _joint(intr, p0, camera, laser, fit)
        _check_rays(fit.intrinsics, fit.sheet, laser)
    fit = replace(fit, laser=laser, outlier_rows=outlier_rows)
    if not np.all(np.isfinite(fit.covariance)):
        raise SheetError(
            "the sheet's covariance cannot be computed (the laser pixels' and the corners' weights differ too "
            "much): use the two-step method"
        )
    if fit.normal_sigma_deg > MAX_NORMAL_SIGMA_DEG:
        raise SheetError(
            f"the sheet is not determined: its normal's sigma is {fit.normal_sigma_deg:.3g} deg (over "
            f"{MAX_NORMAL_SIGMA_DEG:g}): the camera's calibration is too uncertain, or the boards too alike"
        )
    return fit


def _check_views(x: np.ndarray, g_norm: np.ndarray, residual_px: np.ndarray, laser: LaserPoints) -> None:
    """Refuse a view whose line lies off the sheet of the others (another pose's line, a wrong ``z_mm``).

    Each view with laser pixels against the plane of the other views' points (from their moments: one
    fit per view, linear in the points): its RMS distance (px, ``e / |de/dp|``) must be within
    ``VIEW_OUTLIER_SIGMA`` times the laser noise (the robust sigma of the detrended residuals) of it.
    """
    views = np.unique(laser.view)
    if len(views) < 3:  # with two lines, which one is wrong cannot be told
        return
    n_v = len(laser.view_ids)
    n = np.bincount(laser.view, minlength=n_v).astype(float)
    s1 = np.stack([np.bincount(laser.view, x[:, i], n_v) for i in range(3)], axis=1)
    s2 = np.zeros((n_v, 3, 3))
    np.add.at(s2, laser.view, x[:, :, None] * x[:, None, :])
    n_o, s1_o, s2_o = n.sum() - n, s1.sum(axis=0) - s1, s2.sum(axis=0) - s2
    c = s1_o / n_o[:, None]
    normal = np.linalg.eigh(s2_o / n_o[:, None, None] - c[:, :, None] * c[:, None, :])[1][:, :, 0]
    off = (np.sum((x - c[laser.view]) * normal[laser.view], axis=1)) / g_norm  # px
    rms = np.sqrt(np.bincount(laser.view, off**2, n_v) / np.maximum(n, 1))
    noise = robust_sigma(detrended(residual_px, laser.view, laser.pixels)[0])
    worst = views[np.argmax(rms[views])]
    if rms[worst] > VIEW_OUTLIER_SIGMA * max(noise, NOISE_FLOOR_PX):
        raise SheetError(
            f"view {laser.view_ids[worst]}: its laser pixels lie {rms[worst]:.3g} px (RMS) off the sheet of the "
            f"other views, whose noise is {noise:.3g} px: another pose's line, a wrong z_mm, or a reflection?"
        )


def _first_sheet(x: np.ndarray, laser: LaserPoints, poses) -> Sheet:
    views, counts = np.unique(laser.view, return_counts=True)
    if np.any(counts < MIN_VIEW_PIXELS):
        k = views[np.argmin(counts)]
        raise SheetError(
            f"view {laser.view_ids[k]}: {counts.min()} laser pixel(s), fewer than {MIN_VIEW_PIXELS}: a line's noise, "
            "trend and outliers cannot be told apart (leave the view out, or detect its line)"
        )
    if len(views) < MIN_VIEWS:
        raise SheetError(
            f"laser pixels in {len(views)} view(s): the sheet needs lines in {MIN_VIEWS} board poses or more"
        )
    sv = np.linalg.svd(x - x.mean(axis=0), compute_uv=False)
    if sv[1] < 1e-6 * sv[0]:
        raise SheetError("the laser points lie on one line: the sheet can turn about it (move the board between views)")
    sheet = fit_plane(x)
    good = _board_angles(poses, sheet, laser) >= MIN_BOARD_SHEET_ANGLE_DEG
    if np.count_nonzero(good) < MIN_VIEWS:
        raise SheetError(
            f"{np.count_nonzero(good)} board pose(s) at {MIN_BOARD_SHEET_ANGLE_DEG:g} deg or more to the sheet: "
            f"boards nearly parallel to the sheet leave it undetermined (need {MIN_VIEWS})"
        )
    return sheet


def _board_angles(poses, sheet: Sheet, laser: LaserPoints) -> np.ndarray:
    """The angle between each view's board and the sheet, deg (V,); NaN for a view without laser pixels."""
    n_b = np.array([pose.matrix[:, 2] for pose in poses])
    ang = np.degrees(np.arccos(np.clip(np.abs(n_b @ np.asarray(sheet.normal)), 0.0, 1.0)))
    ang[np.setdiff1d(np.arange(len(poses)), laser.view)] = np.nan
    return ang


def _check_rays(intr: Intrinsics, sheet: Sheet, laser: LaserPoints) -> None:
    m, _, _ = rays(intr, laser.pixels)
    ang = _ray_sheet_angles(m, sheet)
    i = int(np.argmin(ang))
    if ang[i] < MIN_RAY_SHEET_ANGLE_DEG:
        raise SheetError(
            f"row {laser.rows[i] + 1} (view {laser.view_ids[laser.view[i]]}): its ray is {ang[i]:.2g} deg from the "
            f"sheet's plane (under {MIN_RAY_SHEET_ANGLE_DEG:g}): the camera sees the sheet edge-on"
        )


def _ray_sheet_angles(m: np.ndarray, sheet: Sheet) -> np.ndarray:
    """Angle between each ray (N, 3) and the sheet's plane, deg."""
    cos = np.abs(m @ np.asarray(sheet.normal)) / np.linalg.norm(m, axis=1)
    return np.degrees(np.arcsin(np.clip(cos, 0.0, 1.0)))


def _noise_px(residual_px: np.ndarray, n_parameters: int) -> float:
    """The residuals' noise over their degrees of freedom, at least ``NOISE_FLOOR_PX``."""
    rms = np.sqrt(np.sum(residual_px**2) / max(len(residual_px) - n_parameters, 1))
    return float(max(rms, NOISE_FLOOR_PX))


def _two_step(intr, p0, camera: CameraCovariance, laser: LaserPoints, sheet: Sheet, angles, noise_px=None) -> SheetFit:
    """The SVD plane of the board points; its covariance propagated from the pixels' noise (``noise_px``,
    default estimated from the residuals, and their correlation along the lines) and the camera's."""
    names = camera.names
    e, g, jac = _sheet_rows(intr, names, p0, sheet.q, laser)
    c = len(names)
    res_px = e / np.linalg.norm(g, axis=1)
    if noise_px is None:  # the detector's error: what each line's trend (its pose's and the camera's) leaves
        noise = _noise_px(detrended(res_px, laser.view, laser.pixels)[0], 3 * len(np.unique(laser.view)))
        corr = line_correlation(res_px, laser.view, laser.pixels) if noise > NOISE_FLOOR_PX else 1.0
    else:
        noise, corr = noise_px, 1.0
    g_norm = np.linalg.norm(g, axis=1)
    n_v = camera.n_views
    counts = np.bincount(laser.view, minlength=n_v)
    seen = np.flatnonzero(counts)
    # each line's mean residual: its share of the camera's and the pose's error, and of the noise
    a_k = (_per_view(jac[:, :c] / g_norm[:, None], laser.view, n_v) / np.maximum(counts, 1)[:, None])[seen]
    a_p = _per_view(jac[:, c + 3 :] / g_norm[:, None], laser.view, n_v) / np.maximum(counts, 1)[:, None]
    d_pose = np.zeros((n_v, len(seen), POSE_SIZE))
    d_pose[seen, np.arange(len(seen))] = a_p[seen]
    expected = np.diag(camera.propagate(a_k, d_pose)) + corr * noise**2 / counts[seen]
    means = (np.bincount(laser.view, res_px, n_v) / np.maximum(counts, 1))[seen]
    offset = offset_variance(means, expected, 3) if noise_px is None else 0.0
    j_q = jac[:, c : c + 3]
    gram_inv = np.linalg.inv(j_q.T @ j_q)
    # dq = -G J_q^T (J_theta dtheta + J_pose dpose + g dp): the SVD fit is least squares in e (mm)
    m_k = j_q.T @ jac[:, :c]
    m_v = _per_view(j_q[:, :, None] * jac[:, None, c + 3 :], laser.view, camera.n_views)  # (V, 3, 6)
    pixel_part = (j_q * (corr * noise**2 * g_norm**2)[:, None]).T @ j_q
    w = _per_view(j_q * g_norm[:, None], laser.view, n_v)  # (V, 3): a line's offset of 1 px, in J_q^T e
    pixel_part = pixel_part + offset * w.T @ w
    cov_q = gram_inv @ (pixel_part + camera.propagate(m_k, m_v)) @ gram_inv
    cross = -gram_inv @ camera.cross_with_intrinsics(m_k, m_v)  # Cov(q, intrinsics)
    cov = np.block([[camera.intrinsic, cross.T], [cross, cov_q]])
    poses = tuple(Pose.from_arrays(p[:3], p[3:]) for p in p0)
    return SheetFit("two-step", sheet, intr, poses, names, cov, noise, res_px, e, angles, 0, corr,
                    offset_px=float(np.sqrt(offset)))


def _per_view(rows: np.ndarray, view: np.ndarray, n_views: int) -> np.ndarray:
    """Sum of ``rows`` (N, ...) over each view's rows, (V, ...) (0 for a view without rows)."""
    out = np.zeros((n_views,) + rows.shape[1:])
    np.add.at(out, view, rows)
    return out


def _joint_problem(intr, p0, camera: CameraCovariance, laser: LaserPoints):
    """The joint problem's ``(x0, free, unpack, evaluate)``: ``x = [intrinsics | q | poses]`` and
    ``evaluate(x, jacobian, noise_px)`` the whitened residuals (laser rows sorted by view, then the
    prior's) and their :class:`~tiltcal.solve.normal_equations.NormalEquations`."""
    names = camera.names
    c, n_v = len(names), camera.n_views
    prior = camera.whitening()
    idx, lk_inv, lv_inv, b = prior
    order = view_order(laser.view)
    laser = LaserPoints(laser.pixels[order], laser.view[order], laser.z_mm[order], laser.view_ids, laser.rows[order])
    k0 = intr.vector(names)
    free = np.concatenate([camera.free, np.ones(3 + POSE_SIZE * n_v, bool)])

    def unpack(x):
        return Intrinsics.from_vector(x[:c], intr.pixel_size_mm, names, intr), x[c : c + 3], x[c + 3 :].reshape(n_v, 6)

    def evaluate(x, jacobian, noise_px):
        k, q, poses = unpack(x)
        e, g, jac = _sheet_rows(k, names, poses, q, laser)
        scale = 1.0 / (noise_px * np.linalg.norm(g, axis=1))
        r_laser = -e * scale  # data (0) minus the prediction, whitened
        dk = (x[:c] - k0)[idx]
        dp = poses - p0
        r_v = np.einsum("vij,vj->vi", lv_inv, dp - b @ dk)
        r = np.concatenate([r_laser, -(lk_inv @ dk), -r_v.ravel()])
        if not jacobian:
            return r, None
        return r, _normal_equations(jac * scale[:, None], r_laser, laser.view, n_v, c, prior, dk, dp)

    return np.concatenate([k0, np.zeros(3), p0.ravel()]), free, unpack, evaluate


def _joint(intr, p0, camera: CameraCovariance, laser: LaserPoints, start: SheetFit) -> SheetFit:
    """Intrinsics, poses and sheet together: the laser pixels' Sampson distances and the camera prior."""
    x, free, unpack, evaluate = _joint_problem(intr, p0, camera, laser)
    c = len(camera.names)
    x[c : c + 3] = start.sheet.q
    n_fitted = 3 + 2 * len(np.unique(laser.view))  # the sheet, and each view's line on top of its pose
    noise, corr = start.noise_px, start.line_correlation
    iterations = 0
    # the laser noise and its correlation come from the fit's own residuals: refit until they settle
    for _ in range(4):
        scale = noise * np.sqrt(corr)  # the rows' weight: the long-run noise
        x, eq, r, it, _ = levenberg_marquardt(lambda x, j: evaluate(x, j, scale), x, free, max_iterations=50)  # noqa: B023
        iterations += it
        k, q, p = unpack(x)
        e, g, _ = _sheet_rows(k, camera.names, p, q, laser)
        res_px = e / np.linalg.norm(g, axis=1)
        new_noise = _noise_px(res_px, n_fitted)
        new_corr = line_correlation(res_px, laser.view, laser.pixels) if new_noise > NOISE_FLOOR_PX else 1.0
        settled = abs(new_noise * np.sqrt(new_corr) / scale - 1.0) < 0.01
        noise, corr = new_noise, new_corr
        if settled:
            break
    r, eq = evaluate(x, True, noise * np.sqrt(corr))
    _check_prior(r[len(laser.view) :], camera, laser.view_ids)
    poses = tuple(Pose.from_arrays(v[:3], v[3:]) for v in p)
    sheet = Sheet.from_q(q)
    pc = eq.free(free).covariance(1.0)
    cov = pc.intrinsic
    # lines' offsets beyond their noise: each moves the estimate by H^-1 J^T dr, dr = offset / (sigma sqrt f)
    e, g, jac = _sheet_rows(k, camera.names, p, q, laser)
    g_norm = np.linalg.norm(g, axis=1)
    counts = np.bincount(laser.view, minlength=camera.n_views)
    seen = np.flatnonzero(counts)
    means = (np.bincount(laser.view, res_px, camera.n_views) / np.maximum(counts, 1))[seen]
    offset = offset_variance(means, corr * noise**2 / counts[seen], 3)
    if offset > 0:
        s = _per_view(jac / g_norm[:, None], laser.view, camera.n_views)[seen] / (noise * np.sqrt(corr))
        t = s[:, : c + 3] @ cov + np.einsum("vij,vj->vi", pc.cross(seen), s[:, c + 3 :])  # (V, C + 3)
        cov = cov + offset / (noise**2 * corr) * t.T @ t
    # the model spread moves the prior's mean (the poses following): dx = H^-1 [K^-1 dk; 0], K without it
    idx = np.flatnonzero(camera.free)
    gain = cov[:, idx] @ np.linalg.inv(camera.information_covariance[np.ix_(idx, idx)])
    cov = cov + gain @ camera.spread[np.ix_(idx, idx)] @ gain.T
    return SheetFit(
        "joint", sheet, k, poses, camera.names, cov, noise, res_px, e, _board_angles(poses, sheet, laser), iterations,
        corr, offset_px=float(np.sqrt(offset)),
    )


def _check_prior(r_prior: np.ndarray, camera: CameraCovariance, view_ids) -> None:
    """Refuse a joint fit that pulls the camera, or a view's pose, beyond chance from where the corners put it.

    ``r_prior`` are the prior's whitened residuals (the free intrinsics', then 6 per view): under the
    model each block's squared norm is at most chi-square (its move has less than the prior's variance),
    so beyond the ``REFUSE_P`` quantile the lines and the corners disagree.
    """
    from scipy.special import chdtri  # deferred: start-up time

    c = int(np.count_nonzero(camera.free))
    blocks = [("the camera's intrinsics", r_prior[:c])] + [
        (f"view {view_ids[v]}'s pose", b) for v, b in enumerate(r_prior[c:].reshape(-1, POSE_SIZE))
    ]
    for what, b in blocks:
        chi2 = float(b @ b)
        if len(b) and chi2 > chdtri(len(b), REFUSE_P):
            raise SheetError(
                f"the laser lines pull {what} {np.sqrt(chi2):.3g} sigma from where the corners put it: the lines and "
                "the corners disagree (a wrong z_mm, laser pixels of another pose, a sheet that is not flat?)"
            )


def cramer_rao(intr, poses, camera: CameraCovariance, laser: LaserPoints, sheet: Sheet, noise_px: float) -> dict:
    """The covariance of ``[intrinsics | q]`` (C + 3, C + 3) of each method at the truth, by name.

    ``intr``, ``poses``, ``sheet`` are the true camera and sheet, ``camera`` the corners' Cramer-Rao
    covariance (:func:`~tiltcal.solve.refine.cramer_rao_bound`, in blocks), ``laser`` the true laser pixels
    and ``noise_px`` their noise. ``"joint"`` is the bound of the joint estimator; ``"two-step"`` the
    first-order covariance of the two-step one (it does not use the laser pixels for the camera).
    """
    p0 = np.array([pose.vector() for pose in poses])
    x, free, _, evaluate = _joint_problem(intr, p0, camera, laser)
    c = len(camera.names)
    x[c : c + 3] = sheet.q
    _, eq = evaluate(x, True, noise_px)
    two = _two_step(intr, p0, camera, laser, sheet, None, noise_px)
    return {"two-step": two.covariance, "joint": eq.free(free).covariance(1.0).intrinsic}


def _normal_equations(jac, r_laser, view, n_v, c, prior, dk, dp) -> NormalEquations:
    """``J^T J`` and ``J^T r`` in blocks: the laser rows (sorted by view) plus the prior's (module docstring).

    ``prior`` is :meth:`~tiltcal.model.covariance.CameraCovariance.whitening`'s, ``dk`` (c,) and ``dp``
    (V, 6) the move of the free intrinsics and of the poses from the calibration's.
    """
    idx, lk_inv, lv_inv, b = prior
    n_g = c + 3
    starts = np.searchsorted(view, np.arange(n_v))
    stops = np.searchsorted(view, np.arange(n_v), side="right")
    blocks = np.zeros((n_v, n_g + POSE_SIZE, n_g + POSE_SIZE))
    grads = np.zeros((n_v, n_g + POSE_SIZE))
    for v in np.flatnonzero(stops > starts):
        jv = jac[starts[v] : stops[v]]
        blocks[v] = jv.T @ jv
        grads[v] = jv.T @ r_laser[starts[v] : stops[v]]
    eq = NormalEquations.from_view_blocks(blocks, grads, n_g)
    # the prior: H_kk = K^-1 + sum B^T C^-1 B, H_kv = -B^T C^-1, H_vv = C^-1; gradient -H d
    c_inv = lv_inv.transpose(0, 2, 1) @ lv_inv
    k_inv = lk_inv.T @ lk_inv
    bt_cinv = b.transpose(0, 2, 1) @ c_inv  # (V, c_free, 6)
    u, w, v, g_c, g_p = eq.u.copy(), eq.w.copy(), eq.v + c_inv, eq.g_c.copy(), eq.g_p.copy()
    u[np.ix_(idx, idx)] += k_inv + np.einsum("vij,vjk->ik", bt_cinv, b)
    w[:, idx, :] -= bt_cinv
    resid_v = dp - b @ dk  # (V, 6)
    g_c[idx] -= k_inv @ dk - np.einsum("vij,vj->i", bt_cinv, resid_v)
    g_p -= np.einsum("vij,vj->vi", c_inv, resid_v)
    return NormalEquations(u, w, v, g_c, g_p)


def sheet_warnings(fit: SheetFit, camera: CameraCovariance, intr: Intrinsics, view_ids) -> list[dict]:
    """What a user should know about a fit: laser pixels left out as outliers (``rows`` 1-based, as the
    messages count), boards nearly parallel to the sheet (used, but weak), and,
    for ``joint``, intrinsics moved beyond 3 sigma of the calibration's (the laser lines and the corners
    disagree: a wrong ``z_mm``, laser pixels of another pose, a sheet that is not flat)."""
    out = []
    if fit.fallback:
        out.append({"code": "joint-skipped", "message": fit.fallback})
    if fit.outlier_rows:
        rows = ", ".join(str(r + 1) for r in fit.outlier_rows[:5]) + (" ..." if len(fit.outlier_rows) > 5 else "")
        out.append({
            "code": "laser-outliers",
            "message": f"{len(fit.outlier_rows)} laser pixel(s) left out, beyond {OUTLIER_SIGMA:g} sigma of their "
            f"line (rows {rows}): reflections, another object in view?",
            "rows": [r + 1 for r in fit.outlier_rows],
        })
    low = [view_ids[i] for i in np.flatnonzero(fit.board_sheet_angle_deg < MIN_BOARD_SHEET_ANGLE_DEG)]
    if low:
        out.append({
            "code": "board-near-sheet",
            "message": f"view(s) {', '.join(low[:5])}{' ...' if len(low) > 5 else ''} are within "
            f"{MIN_BOARD_SHEET_ANGLE_DEG:g} deg of the sheet's plane: their lines locate it poorly",
            "views": low,
        })
    if fit.method == "joint":
        sd = np.sqrt(np.diag(camera.intrinsic))
        moved = np.abs(fit.intrinsics.vector(camera.names) - intr.vector(camera.names))
        z = np.where(sd > 0, moved / np.where(sd > 0, sd, 1.0), 0.0)
        if np.max(z, initial=0.0) > 3.0:
            i = int(np.argmax(z))
            out.append({
                "code": "camera-disagrees",
                "message": f"the joint fit moved {camera.names[i]} by {z[i]:.1f} sigma of the calibration's: the laser "
                "lines and the corners disagree (z_mm, the views' labels, a sheet that is not flat?)",
                "parameters": [camera.names[i]],
            })
    return out


# --- profiles ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Profile:
    """Measured points ``points_mm`` (N, 3), camera frame, and each one's one-sigma ``sigma_mm`` (N,),
    ``sqrt`` of its 3-D covariance's trace (the RMS 3-D error expected)."""

    points_mm: np.ndarray
    sigma_mm: np.ndarray


def measure_profile(
    intr: Intrinsics, names, sheet: Sheet, covariance: np.ndarray, noise_px: float, pixels: np.ndarray
) -> Profile:
    """Intersect each pixel's ray with the sheet: points (N, 3) mm and their sigmas.

    The sigma holds the calibration's uncertainty (``covariance`` of ``[intrinsics names | q]``, as
    :attr:`SheetFit.covariance`) and the pixel's own noise ``noise_px`` (isotropic in the image). A ray
    that meets the sheet behind the camera, or within ``MIN_RAY_SHEET_ANGLE_DEG`` of its plane, gives NaN.
    """
    m, dm_dt, dm_dp = rays(intr, pixels, tuple(names))
    q = sheet.q
    qm = m @ q
    x = m / qm[:, None]
    # X = m / (q . m): dX/dm = (I - X q^T) / (q . m) on the (x, y) columns; dX/dq = -X X^T
    dx_dm = (np.eye(3)[None, :, :2] - x[:, :, None] * q[None, None, :2]) / qm[:, None, None]
    j_theta = np.concatenate([dx_dm @ dm_dt, -x[:, :, None] * x[:, None, :]], axis=2)  # (N, 3, C + 3)
    j_pix = dx_dm @ dm_dp
    var = np.einsum("nij,jk,nik->n", j_theta, covariance, j_theta) + noise_px**2 * np.sum(j_pix**2, axis=(1, 2))
    bad = ~(qm > 0) | (_ray_sheet_angles(m, sheet) < MIN_RAY_SHEET_ANGLE_DEG)
    x[bad] = np.nan
    return Profile(x, np.where(bad, np.nan, np.sqrt(var)))
