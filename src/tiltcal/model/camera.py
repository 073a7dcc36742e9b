"""The tilted-sensor camera model (docs/model.md section 2): projection, back-projection, Jacobians.

Every coefficient of OpenCV's tilted model is a field of :class:`Intrinsics` (units in brackets)::

    lambda [mm], u0 [px], v0 [px], k1..k6 [mm^-2, mm^-4, mm^-6], p1 p2 [mm^-1],
    s1 [mm^-1], s2 [mm^-3], s3 [mm^-1], s4 [mm^-3], rho [rad], sigma [rad]

in the canonical order ``LENS_PARAMETER_NAMES``; a lens model (:mod:`tiltcal.model.parameters`) is the subset
a fit estimates, the others held at their value (0 unless set). The pixel pitches ``sx, sy`` [mm/px]
are inputs, never estimated (docs/model.md section 6). A pose is a Rodrigues vector ``rvec`` [rad]
and a translation ``tvec`` [mm]: ``P_l = S @ P_w + T``.

Forward model: lens point -> ideal frontal point ``Q_f = lambda (x_l, y_l) / z_l`` -> distorted
frontal point ``P_f = Q_f (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6) + t(Q_f)``
with the tangential and thin-prism terms ``t`` (docs/model.md section 2) -> the ray through
``(P_f, lambda)`` meets the tilted sensor at ``(x, y)`` -> pixel ``(x / sx + u0, y / sy + v0)``.
The model is OpenCV's ``CALIB_TILTED_MODEL`` with its 14 coefficients; see :func:`to_opencv`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.model.parameters import INTRINSIC_NAMES, LENS_PARAMETER_NAMES
from tiltcal.model.rotations import (
    matrix_to_rodrigues,
    rodrigues,
    rodrigues_jacobian,
    rot_z,
    tilt_matrix,
    tilt_matrix_derivatives,
)

__all__ = [
    "INTRINSIC_NAMES",
    "LENS_PARAMETER_NAMES",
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
    "distort_frontal",
    "undistort_frontal",
    "undistort_radius",
    "pixels_to_normalized",
    "to_opencv",
    "from_opencv",
    "look_at_pose",
]

# the field of Intrinsics holding a named parameter, where its name differs (u0, v0 are cod_px)
_FIELD = {"lambda": "focal_length_mm"}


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
    k3 : float
        Radial, mm^-6 (default 0).
    k4, k5, k6 : float
        The rational model's denominator, mm^-2, mm^-4, mm^-6 (default 0).
    p1, p2 : float
        Tangential (decentering) distortion, mm^-1 (default 0).
    s1, s2, s3, s4 : float
        Thin-prism distortion, mm^-1, mm^-3, mm^-1, mm^-3 (default 0).
    """

    focal_length_mm: float
    cod_px: tuple[float, float]
    k1: float
    k2: float
    rho: float
    sigma: float
    pixel_size_mm: tuple[float, float]
    k3: float = 0.0
    k4: float = 0.0
    k5: float = 0.0
    k6: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    s1: float = 0.0
    s2: float = 0.0
    s3: float = 0.0
    s4: float = 0.0

    def value(self, name: str) -> float:
        """The parameter ``name`` of ``LENS_PARAMETER_NAMES``."""
        if name == "u0" or name == "v0":
            return float(self.cod_px[name == "v0"])
        return float(getattr(self, _FIELD.get(name, name)))

    def vector(self, names: tuple[str, ...] = INTRINSIC_NAMES) -> np.ndarray:
        """The parameters ``names``: default the paper's seven (``INTRINSIC_NAMES``), ``LENS_PARAMETER_NAMES`` all."""
        return np.array([self.value(n) for n in names], float)

    @classmethod
    def from_vector(
        cls, p: np.ndarray, pixel_size_mm: tuple[float, float], names: tuple[str, ...] = INTRINSIC_NAMES,
        base: Intrinsics | None = None,
    ) -> Intrinsics:
        """Inverse of :meth:`vector`: the parameters ``names`` from ``p``, the others from ``base`` (or 0)."""
        p = np.asarray(p, float)
        if p.shape != (len(names),):
            raise ValueError(f"{p.shape} values for the {len(names)} parameters {', '.join(names)}")
        given = dict(zip(names, (float(x) for x in p)))
        if base is None:
            base = cls(0.0, (0.0, 0.0), 0.0, 0.0, 0.0, 0.0, pixel_size_mm)
        cod = (given.pop("u0", base.cod_px[0]), given.pop("v0", base.cod_px[1]))
        changes = {_FIELD.get(n, n): v for n, v in given.items()}
        return replace(base, cod_px=cod, pixel_size_mm=(float(pixel_size_mm[0]), float(pixel_size_mm[1])), **changes)

    @property
    def tilt(self) -> np.ndarray:
        return tilt_matrix(self.rho, self.sigma)

    @property
    def rational(self) -> bool:
        return bool(self.k4 or self.k5 or self.k6)

    @property
    def tangential(self) -> bool:
        return bool(self.p1 or self.p2)

    @property
    def prism(self) -> bool:
        return bool(self.s1 or self.s2 or self.s3 or self.s4)

    @property
    def radial_only(self) -> bool:
        """Only ``k1, k2`` distort (the exact radial inverse applies)."""
        return not (self.k3 or self.rational or self.tangential or self.prism)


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


def distort_frontal(intr: Intrinsics, frontal_mm: np.ndarray, jacobian: bool = False):
    """The distorted frontal point ``P_f`` (..., 2) of the ideal one ``Q_f`` (..., 2), mm (docs/model.md section 2).

    ``P_f = Q (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6) + t(Q)`` with
    ``t = (2 p1 x y + p2 (r^2 + 2 x^2) + s1 r^2 + s2 r^4, p1 (r^2 + 2 y^2) + 2 p2 x y + s3 r^2 + s4 r^4)``,
    OpenCV's distortion in mm. With ``jacobian`` also ``dP_f / dQ`` (..., 2, 2).
    """
    q = np.asarray(frontal_mm, float)
    qx, qy = q[..., 0], q[..., 1]
    _, pfx, pfy, j, _ = _distortion(intr, qx, qy, jacobian)
    pf = np.stack([pfx, pfy], axis=-1)
    return (pf, np.stack([np.stack(j[:2], -1), np.stack(j[2:], -1)], -2)) if jacobian else pf


def _distortion(intr: Intrinsics, qx, qy, jacobian: bool, rational=None, tangential=None, prism=None):
    """``(r^2, P_f x, P_f y, dP_f/dQ as (j00, j01, j10, j11) or None, (radial factor, 1/denominator))``.

    A term whose coefficients are all 0 is skipped unless ``rational``, ``tangential`` or ``prism`` asks for it.
    """
    rational = intr.rational if rational is None else rational
    tangential = intr.tangential if tangential is None else tangential
    prism = intr.prism if prism is None else prism
    k1, k2, k3 = intr.k1, intr.k2, intr.k3
    r2 = qx * qx + qy * qy
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    inv_b = 1.0
    if rational:
        inv_b = 1.0 / (1.0 + r2 * (intr.k4 + r2 * (intr.k5 + r2 * intr.k6)))
        rad = rad * inv_b
    pfx, pfy = qx * rad, qy * rad
    if tangential:
        xy2 = 2.0 * qx * qy
        pfx = pfx + intr.p1 * xy2 + intr.p2 * (r2 + 2.0 * qx * qx)
        pfy = pfy + intr.p1 * (r2 + 2.0 * qy * qy) + intr.p2 * xy2
    if prism:
        pfx = pfx + r2 * (intr.s1 + intr.s2 * r2)
        pfy = pfy + r2 * (intr.s3 + intr.s4 * r2)
    if not jacobian:
        return r2, pfx, pfy, None, (rad, inv_b)
    # d rad / d r^2 = (a' - rad b') / b
    d_rad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    if rational:
        d_rad = (d_rad - rad * (intr.k4 + r2 * (2.0 * intr.k5 + 3.0 * intr.k6 * r2))) * inv_b
    g = 2.0 * d_rad
    j00, j01, j11 = rad + g * qx * qx, g * qx * qy, rad + g * qy * qy
    j10 = j01
    if tangential:
        p1, p2 = intr.p1, intr.p2
        cross = 2.0 * (p1 * qx + p2 * qy)
        j00 = j00 + 2.0 * p1 * qy + 6.0 * p2 * qx
        j01 = j01 + cross
        j10 = j10 + cross
        j11 = j11 + 6.0 * p1 * qy + 2.0 * p2 * qx
    if prism:
        sp, tp = 2.0 * (intr.s1 + 2.0 * intr.s2 * r2), 2.0 * (intr.s3 + 2.0 * intr.s4 * r2)
        j00, j01 = j00 + sp * qx, j01 + sp * qy
        j10, j11 = j10 + tp * qx, j11 + tp * qy
    return r2, pfx, pfy, (j00, j01, j10, j11), (rad, inv_b)


def project_lens_jacobian(
    intr: Intrinsics, points_lens: np.ndarray, jacobian: bool = True, names: tuple[str, ...] = INTRINSIC_NAMES,
):
    """Project lens-frame points and, optionally, the analytic Jacobians.

    ``points_lens`` is (N, 3), or any (..., 3): the results then have the same leading shape.

    Returns
    -------
    pixels : (N, 2) array
    d_intrinsics : (N, 2, C) array or None
        Derivatives with respect to the parameters ``names`` (default the paper's seven,
        ``INTRINSIC_NAMES``; any of ``LENS_PARAMETER_NAMES``, e.g. a model's ``parameter_names``).
    d_points : (N, 2, 3) array or None
        Derivatives with respect to the lens-frame point.

    The refinement's compiled kernel (``tiltcal/solve/_reprojection.c``) computes the same numbers; this
    is its reference.
    """
    p = np.asarray(points_lens, float)
    lam = intr.focal_length_mm
    sx, sy = intr.pixel_size_mm
    r = intr.tilt
    # Component-wise arithmetic on (N,) arrays: much faster than stacks of tiny matrices.
    iz = 1.0 / p[..., 2]
    nx, ny = p[..., 0] * iz, p[..., 1] * iz  # normalised coordinates x_l / z_l
    qx, qy = lam * nx, lam * ny  # ideal frontal point Q_f
    wanted = set(names) if jacobian else set()
    r2, pfx, pfy, jq, (rad, inv_b) = _distortion(
        intr, qx, qy, bool(jacobian),
        rational=intr.rational or bool(wanted & {"k4", "k5", "k6"}),
        tangential=intr.tangential or bool(wanted & {"p1", "p2"}),
        prism=intr.prism or bool(wanted & {"s1", "s2", "s3", "s4"}),
    )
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
    # E = D dP_f/dQ = d(x, y) / d Q
    j00, j01, j10, j11 = jq
    ex0, ex1 = dx0 * j00 + dx1 * j10, dx0 * j01 + dx1 * j11
    ey0, ey1 = dy0 * j00 + dy1 * j10, dy0 * j01 + dy1 * j11

    def through_pf(ax, ay):  # a parameter's pixel derivative from its dP_f = (ax, ay)
        return (dx0 * ax + dx1 * ay) / sx, (dy0 * ax + dy1 * ay) / sy

    shape = p.shape[:-1]
    # parameter-major storage (contiguous writes); returned as (N, 2, k) views
    d_int, d_pts = np.empty((len(names), 2) + shape), np.empty((3, 2) + shape)
    tilt_derivatives = None
    for i, name in enumerate(names):
        col = d_int[i]
        if name == "lambda":  # through Q (= lambda n), through m's third component, and the leading factor
            col[0] = (ex0 * nx + ex1 * ny + c * (r[0, 2] - rx * r[2, 2]) + x / lam) / sx
            col[1] = (ey0 * nx + ey1 * ny + c * (r[1, 2] - ry * r[2, 2]) + y / lam) / sy
        elif name == "u0" or name == "v0":
            col[0] = float(name == "u0")
            col[1] = float(name == "v0")
        elif name in ("k1", "k2", "k3"):  # dP_f = Q r^(2n) / b
            power = r2 ** (int(name[1])) * inv_b
            col[0], col[1] = through_pf(qx * power, qy * power)
        elif name in ("k4", "k5", "k6"):  # dP_f = -Q rad r^(2n) / b
            power = -rad * r2 ** (int(name[1]) - 3) * inv_b
            col[0], col[1] = through_pf(qx * power, qy * power)
        elif name == "p1":
            col[0], col[1] = through_pf(2.0 * qx * qy, r2 + 2.0 * qy * qy)
        elif name == "p2":
            col[0], col[1] = through_pf(r2 + 2.0 * qx * qx, 2.0 * qx * qy)
        elif name in ("s1", "s2", "s3", "s4"):
            term = r2 if name in ("s1", "s3") else r2 * r2
            zero = np.zeros_like(term)
            col[0], col[1] = through_pf(term, zero) if name in ("s1", "s2") else through_pf(zero, term)
        elif name in ("rho", "sigma"):
            if tilt_derivatives is None:
                tilt_derivatives = tilt_matrix_derivatives(intr.rho, intr.sigma)
            dr = tilt_derivatives[name == "sigma"]
            e0 = dr[0, 0] * pfx + dr[0, 1] * pfy + dr[0, 2] * lam
            e1 = dr[1, 0] * pfx + dr[1, 1] * pfy + dr[1, 2] * lam
            e2 = dr[2, 0] * pfx + dr[2, 1] * pfy + dr[2, 2] * lam
            col[0] = (c * (e0 - rx * e2) + lam * (dr[2, 2] * rx - dr[0, 2])) / sx
            col[1] = (c * (e1 - ry * e2) + lam * (dr[2, 2] * ry - dr[1, 2])) / sy
        else:
            raise ValueError(f"unknown intrinsic {name!r}; the intrinsics are {', '.join(LENS_PARAMETER_NAMES)}")

    # d(x, y) / d P_l = E dQ/dP_l with dQ/dP_l = (lambda / z) [[1, 0, -nx], [0, 1, -ny]]
    li = lam * iz
    d_pts[0, 0] = ex0 * li / sx
    d_pts[1, 0] = ex1 * li / sx
    d_pts[2, 0] = -(ex0 * nx + ex1 * ny) * li / sx
    d_pts[0, 1] = ey0 * li / sy
    d_pts[1, 1] = ey1 * li / sy
    d_pts[2, 1] = -(ey0 * nx + ey1 * ny) * li / sy
    return pixels, np.moveaxis(d_int, (0, 1), (-1, -2)), np.moveaxis(d_pts, (0, 1), (-1, -2))


def project_jacobian(intr: Intrinsics, pose: Pose, points_w: np.ndarray, names: tuple[str, ...] = INTRINSIC_NAMES):
    """Pixels and Jacobians with respect to the intrinsics ``names`` ``(N, 2, C)`` and the pose ``(N, 2, 6)``.

    The pose columns are ``(rvec_1..3, tvec_1..3)``.
    """
    pw = np.asarray(points_w, float)
    pix, d_int, d_pts = project_lens_jacobian(intr, pose.to_lens(pw), names=names)
    d_pose = np.empty((pw.shape[0], 2, 6))
    drot = rodrigues_jacobian(np.asarray(pose.rvec))  # (3, 3, 3)
    dpl_dr = np.einsum("kij,nj->nik", drot, pw)  # (N, 3, 3): d P_l / d rvec_k
    d_pose[:, :, :3] = d_pts @ dpl_dr
    d_pose[:, :, 3:] = d_pts
    return pix, d_int, d_pose


# --- backward projection -------------------------------------------------------------------


def _positive_quadratic_roots(a: float, b: float, c: float) -> list[float]:
    """The real positive roots of ``a s^2 + b s + c`` (``c != 0``), by the stable form
    ``q = -(b + sign(b) sqrt(D)) / 2``, roots ``q / a`` and ``c / q``: a leading coefficient as small as a
    denormal gives an infinite root, not an error."""
    disc = b * b - 4.0 * a * c
    if disc < 0 or not (a or b):
        return []
    q = -0.5 * (b + np.copysign(np.sqrt(disc), b))
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        roots = [q / a if a else np.inf, c / q if q else np.inf]
    return [float(r) for r in roots if np.isfinite(r) and r > 0]


def undistort_radius(r_distorted: np.ndarray, k1: float, k2: float, tol: float = 1e-15) -> np.ndarray:
    """Exact inverse of ``r_d = r (1 + k1 r^2 + k2 r^4)`` on its monotonic branch.

    Solves the quintic to machine precision with safeguarded Newton iterations inside a
    bracket ``[0, r_max]``, where ``r_max`` is the first turning point of the model (or a
    bracket grown until it holds the root). Radii that the model cannot reach give NaN.
    """
    rd = np.abs(np.asarray(r_distorted, float))
    f = lambda r: r * (1.0 + r * r * (k1 + k2 * r * r))  # noqa: E731
    # first positive root of the derivative 1 + 3 k1 s + 5 k2 s^2 (s = r^2)
    s = _positive_quadratic_roots(5.0 * k2, 3.0 * k1, 1.0)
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


def undistort_frontal(intr: Intrinsics, frontal_mm: np.ndarray, tol: float = 1e-13) -> np.ndarray:
    """Inverse of :func:`distort_frontal`: the ideal frontal point ``Q_f`` (N, 2) of distorted ones ``P_f``, mm.

    With only ``k1, k2`` the exact radial inverse (:func:`undistort_radius`). Otherwise Newton's method
    on the 2 x 2 system from that radial start, each step halved until the mismatch falls, until the
    step is below ``tol`` of ``lambda``; a point where the model is not invertible (the Jacobian's
    determinant not positive, no convergence in 50 steps, or a solution beyond the radial part's first
    turning point or pole, :func:`_radial_fold_r2`, where the model has folded) gives NaN.
    """
    pf = np.asarray(frontal_mm, float)
    rd = np.hypot(pf[:, 0], pf[:, 1])
    ru = undistort_radius(rd, intr.k1, intr.k2)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = pf * np.where(rd > 0, ru / rd, 1.0)[:, None]
    if intr.radial_only:
        return q
    q = np.where(np.isfinite(q), q, pf)
    scale = tol * intr.focal_length_mm
    done = np.zeros(len(pf), bool)
    for _ in range(50):
        f, j = distort_frontal(intr, q, jacobian=True)
        miss = f - pf
        det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
        with np.errstate(invalid="ignore", divide="ignore"):
            step = np.stack([j[:, 1, 1] * miss[:, 0] - j[:, 0, 1] * miss[:, 1],
                             j[:, 0, 0] * miss[:, 1] - j[:, 1, 0] * miss[:, 0]], axis=1) / det[:, None]
        step = np.where(np.isfinite(step), step, 0.0)
        size = np.hypot(miss[:, 0], miss[:, 1])
        for _ in range(30):  # halve a step that does not lower the mismatch
            trial = distort_frontal(intr, q - step) - pf
            worse = np.hypot(trial[:, 0], trial[:, 1]) > size
            if not worse.any():
                break
            step[worse] *= 0.5
        q = q - step
        done = np.hypot(step[:, 0], step[:, 1]) <= scale
        if done.all():
            break
    _, j = distort_frontal(intr, q, jacobian=True)
    det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
    inner = np.sum(q * q, axis=1) < _radial_fold_r2(intr)  # not a preimage on a branch beyond the fold
    return np.where((done & (det > 0) & inner)[:, None], q, np.nan)


def _radial_fold_r2(intr: Intrinsics) -> float:
    """``r^2`` of the first turning point or pole of the radial map ``r a(r^2) / b(r^2)`` (inf if none).

    ``a = 1 + k1 s + k2 s^2 + k3 s^3``, ``b = 1 + k4 s + k5 s^2 + k6 s^3``: the first positive root of
    ``d(r a / b)/dr = ((a + 2 s a') b - 2 s a b') / b^2`` or of ``b``, as :func:`undistort_radius`'s bracket.
    In ``s / lambda^2``, terms below 1e-16 of the largest are dropped (they move no root nearer than ~20 lambda).
    """
    poly = np.polynomial.polynomial
    a, b = np.array([1.0, intr.k1, intr.k2, intr.k3]), np.array([1.0, intr.k4, intr.k5, intr.k6])
    numerator = poly.polymul(poly.polyadd(a, 2.0 * poly.polymulx(poly.polyder(a))), b)
    turning = poly.polysub(numerator, 2.0 * poly.polymul(poly.polymulx(a), poly.polyder(b)))
    scale = intr.focal_length_mm**2
    roots = []
    for c in (turning, b):
        c = c * scale ** np.arange(len(c))
        roots.append(poly.polyroots(poly.polytrim(c, 1e-16 * np.abs(c).max())) * scale)
    roots = np.concatenate(roots)
    real = roots.real[(np.abs(roots.imag) < 1e-12 * np.maximum(1.0, np.abs(roots))) & (roots.real > 0)]
    return float(real.min()) if real.size else np.inf


def pixels_to_normalized(intr: Intrinsics, pixels: np.ndarray) -> np.ndarray:
    """Back-project pixels to undistorted normalised coordinates ``(x_l / z_l, y_l / z_l)``.

    The ray of pixel ``i`` in the lens frame is ``(n_i, 1)``. Pixel -> sensor (mm) -> frontal
    plane (paper Eq. 4) -> the exact inverse of the distortion (:func:`undistort_frontal`).
    """
    sensor = pixels_to_sensor(pixels, intr.cod_px, intr.pixel_size_mm)
    pf = sensor_to_frontal(sensor, intr.tilt, intr.focal_length_mm)
    return undistort_frontal(intr, pf) / intr.focal_length_mm


# --- OpenCV ------------------------------------------------------------------------------------


# OpenCV's coefficient (dimensionless) = ours times lambda to this power: k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4
_OPENCV_ORDER = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")
_LAMBDA_POWER = (2, 4, 1, 1, 6, 2, 4, 6, 1, 3, 1, 3)


def to_opencv(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """The same camera as OpenCV's tilted model: ``(camera_matrix 3x3, dist_coeffs 14)``.

    ``fx = lambda/sx``, ``fy = lambda/sy``, ``(cx, cy) = (u0, v0)``; each distortion coefficient times
    the power of ``lambda`` that makes it dimensionless (``k1 lambda^2``, ``k2 lambda^4``, ``k3 lambda^6``,
    ``k4..k6`` as ``k1..k3``, ``p1 lambda``, ``p2 lambda``, ``s1 lambda``, ``s2 lambda^3``, ``s3 lambda``,
    ``s4 lambda^3``); ``tauX = -rho``, ``tauY = -sigma`` (docs/model.md section 2). OpenCV's coefficient
    order is ``k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tauX tauY``.
    """
    lam = intr.focal_length_mm
    sx, sy = intr.pixel_size_mm
    k = np.array([[lam / sx, 0.0, intr.cod_px[0]], [0.0, lam / sy, intr.cod_px[1]], [0.0, 0.0, 1.0]])
    d = np.zeros(14)
    d[:12] = [intr.value(n) * lam**e for n, e in zip(_OPENCV_ORDER, _LAMBDA_POWER)]
    d[12] = -intr.rho
    d[13] = -intr.sigma
    return k, d


def from_opencv(camera_matrix: np.ndarray, dist_coeffs: np.ndarray, pixel_size_mm) -> Intrinsics:
    """Inverse of :func:`to_opencv`, for any OpenCV camera without skew: 4, 5, 8, 12 or 14 coefficients.

    ``lambda = fy * sy`` (``sy`` fixes the metric scale). OpenCV's two focal lengths may differ (a fit
    that did not fix the aspect ratio): the returned pixel pitch is then ``(lambda / fx, sy)``, the
    pitch ratio the calibration implies, so that the camera is the same. Raises ``ValueError`` for
    skew, a non-positive focal length, non-finite values or another number of coefficients.
    """
    k = np.asarray(camera_matrix, float)
    dc = np.asarray(dist_coeffs, float).ravel()
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or not np.all(np.isfinite(dc)):
        raise ValueError("the camera matrix must be 3 x 3 and every value finite")
    if dc.size not in (0, 4, 5, 8, 12, 14):
        raise ValueError(f"{dc.size} distortion coefficients; OpenCV has 4, 5, 8, 12 or 14")
    if not (k[0, 0] > 0 and k[1, 1] > 0) or np.any(k[2] != (0, 0, 1)) or k[1, 0] != 0:
        raise ValueError("the camera matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    if abs(k[0, 1]) > 1e-12 * k[0, 0]:
        raise ValueError("camera matrix has skew, which the tilted-sensor model does not have")
    d = np.zeros(14)
    d[: dc.size] = dc
    pitch = np.asarray(pixel_size_mm, float)
    if pitch.shape != (2,) or not np.all(np.isfinite(pitch) & (pitch > 0)):
        raise ValueError(f"pixel_size_mm must be two positive numbers, got {pixel_size_mm!r:.60}")
    sy = float(pitch[1])
    lam = k[1, 1] * sy
    values = {n: d[i] / lam**e for i, (n, e) in enumerate(zip(_OPENCV_ORDER, _LAMBDA_POWER))}
    return Intrinsics(
        lam, (float(k[0, 2]), float(k[1, 2])), rho=-d[12], sigma=-d[13], pixel_size_mm=(lam / k[0, 0], sy), **values
    )


def look_at_pose(camera_centre_mm, target_mm, roll_rad: float = 0.0) -> Pose:
    """Pose of a camera at ``camera_centre_mm`` whose optic axis passes through ``target_mm``."""
    c, t = np.asarray(camera_centre_mm, float), np.asarray(target_mm, float)
    z = (t - c) / np.linalg.norm(t - c)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    s = rot_z(roll_rad) @ np.vstack([x, y, z])
    return Pose.from_arrays(matrix_to_rodrigues(s), -s @ c)
