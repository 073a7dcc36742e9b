"""The tilted-sensor camera model (docs/model.md section 2): projection, back-projection, Jacobians.

Parameter order of the intrinsic vector (``INTRINSIC_NAMES``), units in brackets::

    lambda [mm], u0 [px], v0 [px], k1 [mm^-2], k2 [mm^-4], rho [rad], sigma [rad]

The pixel pitches ``sx, sy`` [mm/px] are inputs, never estimated (docs/model.md section 6).
A pose is a Rodrigues vector ``rvec`` [rad] and a translation ``tvec`` [mm]: ``P_l = S @ P_w + T``.

Forward model: lens point -> ideal frontal point ``Q_f = lambda (x_l, y_l) / z_l`` ->
radially distorted frontal point ``P_f = Q_f (1 + k1 r^2 + k2 r^4)`` -> the ray through
``(P_f, lambda)`` meets the tilted sensor at ``(x, y)`` -> pixel ``(x / sx + u0, y / sy + v0)``.
The model equals OpenCV's ``CALIB_TILTED_MODEL``; see :func:`to_opencv`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import rodrigues, rodrigues_jacobian, tilt_matrix, tilt_matrix_derivatives

__all__ = [
    "INTRINSIC_NAMES",
    "Intrinsics",
    "Pose",
    "project",
    "project_lens",
    "project_lens_jacobian",
    "project_jacobian",
    "to_lens_views",
    "pixels_to_sensor",
    "sensor_to_frontal",
    "frontal_to_sensor",
    "undistort_radius",
    "pixels_to_normalized",
    "to_opencv",
    "from_opencv",
]

INTRINSIC_NAMES = ("lambda", "u0", "v0", "k1", "k2", "rho", "sigma")


@dataclass(frozen=True)
class Intrinsics:
    """Intrinsic parameters of a tilted-sensor camera.

    Attributes
    ----------
    focal_length_mm : float
        ``lambda``, the distance from the centre of projection to the frontal plane along the
        optic axis, and from it to the sensor's centre of distortion.
    cod_px : tuple of float
        Centre of radial distortion ``(u0, v0)``, pixels (column, row; OpenCV origin).
    k1, k2 : float
        Radial distortion in the frontal plane, mm^-2 and mm^-4.
    rho, sigma : float
        Sensor tilt, radians: ``R = Ry(sigma) @ Rx(rho)``.
    pixel_size_mm : tuple of float
        Pixel pitches ``(sx, sy)``, mm per pixel (known, not estimated).
    """

    focal_length_mm: float
    cod_px: tuple[float, float]
    k1: float
    k2: float
    rho: float
    sigma: float
    pixel_size_mm: tuple[float, float]

    def vector(self) -> np.ndarray:
        """The 7 estimated parameters in ``INTRINSIC_NAMES`` order."""
        return np.array([self.focal_length_mm, self.cod_px[0], self.cod_px[1], self.k1, self.k2, self.rho, self.sigma])

    @classmethod
    def from_vector(cls, p: np.ndarray, pixel_size_mm: tuple[float, float]) -> Intrinsics:
        """Inverse of :meth:`vector`."""
        p = np.asarray(p, dtype=float)
        return cls(
            float(p[0]),
            (float(p[1]), float(p[2])),
            float(p[3]),
            float(p[4]),
            float(p[5]),
            float(p[6]),
            (float(pixel_size_mm[0]), float(pixel_size_mm[1])),
        )

    @property
    def tilt(self) -> np.ndarray:
        return tilt_matrix(self.rho, self.sigma)


@dataclass(frozen=True)
class Pose:
    """World-to-lens pose: ``P_l = rodrigues(rvec) @ P_w + tvec_mm``."""

    rvec: tuple[float, float, float]
    tvec_mm: tuple[float, float, float]

    @classmethod
    def from_arrays(cls, rvec: np.ndarray, tvec: np.ndarray) -> Pose:
        r, t = np.asarray(rvec, float).reshape(3), np.asarray(tvec, float).reshape(3)
        return cls((float(r[0]), float(r[1]), float(r[2])), (float(t[0]), float(t[1]), float(t[2])))

    @property
    def matrix(self) -> np.ndarray:
        return rodrigues(np.asarray(self.rvec))

    def vector(self) -> np.ndarray:
        return np.concatenate([self.rvec, self.tvec_mm]).astype(float)

    def to_lens(self, points_w: np.ndarray) -> np.ndarray:
        return np.asarray(points_w, float) @ self.matrix.T + np.asarray(self.tvec_mm)


def to_lens_views(points_w: np.ndarray, view: np.ndarray, poses) -> np.ndarray:
    """Lens-frame points ``S_v P + T_v`` (N, 3) of points ``(N, 3)`` seen from the pose of their view ``view`` (N,)."""
    vec = np.array([[*p.rvec, *p.tvec_mm] for p in poses], float).reshape(-1, 6)
    return np.einsum("nij,nj->ni", rodrigues(vec[:, :3])[view], np.asarray(points_w, float)) + vec[view, 3:]


# --- sensor <-> frontal plane ------------------------------------------------------------


def pixels_to_sensor(pixels: np.ndarray, cod_px, pixel_size_mm) -> np.ndarray:
    """Pixels ``(N, 2)`` to metric sensor coordinates ``x = (u - u0) sx`` (docs/model.md section 2)."""
    pix = np.asarray(pixels, float)
    return (pix - np.asarray(cod_px, float)) * np.asarray(pixel_size_mm, float)


def sensor_to_frontal(sensor_mm: np.ndarray, r: np.ndarray, focal_length_mm: float) -> np.ndarray:
    """Sensor ``(x, y)`` to the frontal plane: ``P_f = lambda (a, b) / (c + lambda)`` (paper Eq. 4)."""
    abc = np.asarray(sensor_mm, float) @ r[:2, :]  # rows (a, b, c) = x r1j + y r2j
    return focal_length_mm * abc[:, :2] / (abc[:, 2:3] + focal_length_mm)


def frontal_to_sensor(frontal_mm: np.ndarray, r: np.ndarray, focal_length_mm) -> np.ndarray:
    """Frontal-plane point to the tilted sensor: inverse of :func:`sensor_to_frontal` (docs/model.md section 2).

    ``m = R (P_f, lambda)``, ``x = lambda (r33 m1 / m3 - r13)``, ``y = lambda (r33 m2 / m3 - r23)``.
    Broadcasts: ``frontal_mm`` (..., 2), ``r`` (..., 3, 3), ``focal_length_mm`` scalar or (...).
    """
    f = np.asarray(frontal_mm, float)
    lam = np.asarray(focal_length_mm, float)[..., None]
    m = np.einsum("...ij,...j->...i", r, np.concatenate([f, np.broadcast_to(lam, f.shape[:-1] + (1,))], axis=-1))
    return lam * (r[..., 2, 2, None] * m[..., :2] / m[..., 2:3] - r[..., :2, 2])


# --- forward projection --------------------------------------------------------------------


def project_lens(intr: Intrinsics, points_lens: np.ndarray) -> np.ndarray:
    """Pixels ``(N, 2)`` of lens-frame points ``(N, 3)`` in mm."""
    return project_lens_jacobian(intr, points_lens, jacobian=False)[0]


def project(intr: Intrinsics, pose: Pose, points_w: np.ndarray) -> np.ndarray:
    """Pixels ``(N, 2)`` of world points ``(N, 3)`` seen from ``pose``."""
    return project_lens(intr, pose.to_lens(points_w))


def project_lens_jacobian(intr: Intrinsics, points_lens: np.ndarray, jacobian: bool = True, out=None):
    """Project lens-frame points and, optionally, the analytic Jacobians.

    ``points_lens`` is (N, 3), or any (..., 3): the results then have the same leading shape.

    Returns
    -------
    pixels : (N, 2) array
    d_intrinsics : (N, 2, 7) array or None
        Derivatives with respect to ``INTRINSIC_NAMES``.
    d_points : (N, 2, 3) array or None
        Derivatives with respect to the lens-frame point.

    With ``jacobian="parameter-major"`` the Jacobians come as (7, 2, N) and (3, 2, N) arrays, written
    into ``out = (d_intrinsics, d_points)`` when given (any arrays of those shapes, views included).
    """
    p = np.asarray(points_lens, float)
    lam = intr.focal_length_mm
    sx, sy = intr.pixel_size_mm
    k1, k2 = intr.k1, intr.k2
    r = intr.tilt
    # Component-wise arithmetic on (N,) arrays: much faster than stacks of tiny matrices.
    iz = 1.0 / p[..., 2]
    nx, ny = p[..., 0] * iz, p[..., 1] * iz  # normalised coordinates x_l / z_l
    qx, qy = lam * nx, lam * ny  # ideal frontal point Q_f
    r2 = qx * qx + qy * qy
    dist = 1.0 + r2 * (k1 + k2 * r2)
    pfx, pfy = qx * dist, qy * dist  # distorted frontal point P_f
    # the ray through (P_f, lambda) meets the sensor: m = R (P_f, lambda), x = lambda (r33 m1/m3 - r13)
    m0 = r[0, 0] * pfx + r[0, 1] * pfy + r[0, 2] * lam
    m1 = r[1, 0] * pfx + r[1, 1] * pfy + r[1, 2] * lam
    m2 = r[2, 0] * pfx + r[2, 1] * pfy + r[2, 2] * lam
    im2 = 1.0 / m2
    rx, ry = m0 * im2, m1 * im2
    x = lam * (r[2, 2] * rx - r[0, 2])
    y = lam * (r[2, 2] * ry - r[1, 2])
    pixels = np.stack([x / sx + intr.cod_px[0], y / sy + intr.cod_px[1]], axis=-1)
    if not jacobian:
        return pixels, None, None

    c = lam * r[2, 2] * im2
    # D = d(x, y) / d P_f
    dx0, dx1 = c * (r[0, 0] - rx * r[2, 0]), c * (r[0, 1] - rx * r[2, 1])
    dy0, dy1 = c * (r[1, 0] - ry * r[2, 0]), c * (r[1, 1] - ry * r[2, 1])
    # E = D (dist I + g Q Q^T) = d(x, y) / d Q
    g = 2.0 * (k1 + 2.0 * k2 * r2)
    dq_x = g * (dx0 * qx + dx1 * qy)
    dq_y = g * (dy0 * qx + dy1 * qy)
    ex0, ex1 = dist * dx0 + dq_x * qx, dist * dx1 + dq_x * qy
    ey0, ey1 = dist * dy0 + dq_y * qx, dist * dy1 + dq_y * qy

    shape = p.shape[:-1]
    # parameter-major storage (contiguous writes); returned as (N, 2, k) views
    d_int, d_pts = out if out is not None else (np.empty((7, 2) + shape), np.empty((3, 2) + shape))
    # lambda: through Q (= lambda n), through m's third component, and the leading factor
    d_int[0, 0] = (ex0 * nx + ex1 * ny + c * (r[0, 2] - rx * r[2, 2]) + x / lam) / sx
    d_int[0, 1] = (ey0 * nx + ey1 * ny + c * (r[1, 2] - ry * r[2, 2]) + y / lam) / sy
    d_int[1, 0] = 1.0
    d_int[1, 1] = 0.0
    d_int[2, 0] = 0.0
    d_int[2, 1] = 1.0
    a1x, a1y = qx * r2, qy * r2
    d_int[3, 0] = (dx0 * a1x + dx1 * a1y) / sx
    d_int[3, 1] = (dy0 * a1x + dy1 * a1y) / sy
    d_int[4, 0] = (dx0 * a1x + dx1 * a1y) * r2 / sx
    d_int[4, 1] = (dy0 * a1x + dy1 * a1y) * r2 / sy
    for k, dr in enumerate(tilt_matrix_derivatives(intr.rho, intr.sigma)):
        e0 = dr[0, 0] * pfx + dr[0, 1] * pfy + dr[0, 2] * lam
        e1 = dr[1, 0] * pfx + dr[1, 1] * pfy + dr[1, 2] * lam
        e2 = dr[2, 0] * pfx + dr[2, 1] * pfy + dr[2, 2] * lam
        d_int[5 + k, 0] = (c * (e0 - rx * e2) + lam * (dr[2, 2] * rx - dr[0, 2])) / sx
        d_int[5 + k, 1] = (c * (e1 - ry * e2) + lam * (dr[2, 2] * ry - dr[1, 2])) / sy

    # d(x, y) / d P_l = E dQ/dP_l with dQ/dP_l = (lambda / z) [[1, 0, -nx], [0, 1, -ny]]
    li = lam * iz
    d_pts[0, 0] = ex0 * li / sx
    d_pts[1, 0] = ex1 * li / sx
    d_pts[2, 0] = -(ex0 * nx + ex1 * ny) * li / sx
    d_pts[0, 1] = ey0 * li / sy
    d_pts[1, 1] = ey1 * li / sy
    d_pts[2, 1] = -(ey0 * nx + ey1 * ny) * li / sy
    if jacobian == "parameter-major":
        return pixels, d_int, d_pts
    return pixels, np.moveaxis(d_int, (0, 1), (-1, -2)), np.moveaxis(d_pts, (0, 1), (-1, -2))


def project_jacobian(intr: Intrinsics, pose: Pose, points_w: np.ndarray):
    """Pixels and Jacobians with respect to the intrinsics ``(N, 2, 7)`` and the pose ``(N, 2, 6)``.

    The pose columns are ``(rvec_1..3, tvec_1..3)``.
    """
    pw = np.asarray(points_w, float)
    pix, d_int, d_pts = project_lens_jacobian(intr, pose.to_lens(pw))
    d_pose = np.empty((pw.shape[0], 2, 6))
    drot = rodrigues_jacobian(np.asarray(pose.rvec))  # (3, 3, 3)
    dpl_dr = np.einsum("kij,nj->nik", drot, pw)  # (N, 3, 3): d P_l / d rvec_k
    d_pose[:, :, :3] = d_pts @ dpl_dr
    d_pose[:, :, 3:] = d_pts
    return pix, d_int, d_pose


# --- backward projection -------------------------------------------------------------------


def undistort_radius(r_distorted: np.ndarray, k1: float, k2: float, tol: float = 1e-15) -> np.ndarray:
    """Exact inverse of ``r_d = r (1 + k1 r^2 + k2 r^4)`` on its monotonic branch.

    Solves the quintic to machine precision with safeguarded Newton iterations inside a
    bracket ``[0, r_max]``, where ``r_max`` is the first turning point of the model (or a
    bracket grown until it holds the root). Radii that the model cannot reach give NaN.
    """
    rd = np.abs(np.asarray(r_distorted, float))
    f = lambda r: r * (1.0 + r * r * (k1 + k2 * r * r))  # noqa: E731
    # first positive root of the derivative 1 + 3 k1 s + 5 k2 s^2 (s = r^2)
    roots = np.roots([5.0 * k2, 3.0 * k1, 1.0]) if (k1 or k2) else np.array([])
    s = [x.real for x in np.atleast_1d(roots) if abs(x.imag) < 1e-12 * max(1.0, abs(x)) and x.real > 0]
    r_max = np.sqrt(min(s)) if s else np.inf
    if np.isfinite(r_max):
        hi = np.full_like(rd, r_max)
    else:
        hi = np.maximum(rd, 1e-300)
        for _ in range(200):
            low = f(hi) < rd
            if not low.any():
                break
            hi = np.where(low, 2.0 * hi, hi)
    lo = np.zeros_like(rd)
    reachable = f(hi) >= rd
    r = np.clip(rd, lo, hi)
    for _ in range(100):
        val = f(r) - rd
        lo = np.where(val < 0, r, lo)
        hi = np.where(val > 0, r, hi)
        der = 1.0 + r * r * (3.0 * k1 + 5.0 * k2 * r * r)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = r - val / der
        bisect = ~((step >= lo) & (step <= hi)) | (der <= 0)  # inclusive: a converged step may land on a bound
        new = np.where(bisect, 0.5 * (lo + hi), step)
        done = np.abs(new - r) <= tol * np.maximum(new, 1e-300)
        r = new
        if done.all():
            break
    return np.where(reachable, r, np.nan)


def pixels_to_normalized(intr: Intrinsics, pixels: np.ndarray) -> np.ndarray:
    """Back-project pixels to undistorted normalised coordinates ``(x_l / z_l, y_l / z_l)``.

    The ray of pixel ``i`` in the lens frame is ``(n_i, 1)``. Pixel -> sensor (mm) -> frontal
    plane (paper Eq. 4) -> exact radial inverse (:func:`undistort_radius`).
    """
    sensor = pixels_to_sensor(pixels, intr.cod_px, intr.pixel_size_mm)
    pf = sensor_to_frontal(sensor, intr.tilt, intr.focal_length_mm)
    rd = np.hypot(pf[:, 0], pf[:, 1])
    ru = undistort_radius(rd, intr.k1, intr.k2)
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.where(rd > 0, ru / rd, 1.0)
    return pf * factor[:, None] / intr.focal_length_mm


# --- OpenCV ------------------------------------------------------------------------------------


def to_opencv(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """The same camera as OpenCV's tilted model: ``(camera_matrix 3x3, dist_coeffs 14)``.

    ``fx = lambda/sx``, ``fy = lambda/sy``, ``(cx, cy) = (u0, v0)``, ``k1_cv = k1 lambda^2``,
    ``k2_cv = k2 lambda^4``, ``tauX = -rho``, ``tauY = -sigma`` (docs/model.md section 2); OpenCV's
    coefficient order is ``k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tauX tauY``.
    """
    lam = intr.focal_length_mm
    sx, sy = intr.pixel_size_mm
    k = np.array([[lam / sx, 0.0, intr.cod_px[0]], [0.0, lam / sy, intr.cod_px[1]], [0.0, 0.0, 1.0]])
    d = np.zeros(14)
    d[0] = intr.k1 * lam**2
    d[1] = intr.k2 * lam**4
    d[12] = -intr.rho
    d[13] = -intr.sigma
    return k, d


def from_opencv(camera_matrix: np.ndarray, dist_coeffs: np.ndarray, pixel_size_mm) -> Intrinsics:
    """Inverse of :func:`to_opencv`. ``lambda = fy * sy`` (``sy`` fixes the metric scale).

    Raises ``ValueError`` when the OpenCV camera is outside this model: skew, ``fx sx != fy sy``,
    or a non-zero coefficient other than ``k1, k2, tauX, tauY``.
    """
    k = np.asarray(camera_matrix, float)
    d = np.zeros(14)
    dc = np.asarray(dist_coeffs, float).ravel()
    d[: dc.size] = dc
    sx, sy = (float(v) for v in pixel_size_mm)
    lam = k[1, 1] * sy
    if abs(k[0, 1]) > 1e-12 * k[0, 0]:
        raise ValueError("camera matrix has skew, which the tilted-sensor model does not have")
    if abs(k[0, 0] * sx - lam) > 1e-9 * lam:
        raise ValueError(f"fx * sx = {k[0, 0] * sx:g} differs from fy * sy = {lam:g}: pixel size mismatch")
    others = np.delete(d, [0, 1, 12, 13])
    if np.any(others != 0):
        raise ValueError("only k1, k2, tauX, tauY may be non-zero for this model")
    return Intrinsics(lam, (float(k[0, 2]), float(k[1, 2])), d[0] / lam**2, d[1] / lam**4, -d[12], -d[13], (sx, sy))
