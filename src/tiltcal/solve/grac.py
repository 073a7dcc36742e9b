"""Closed forms: the generalized radial alignment constraint (gRAC) and Tsai's RAC.

Both solve the same homogeneous linear system (paper Eq. 7; docs/model.md section 3), one row per
point, with sensor coordinates ``(x, y)`` in mm and world points ``(X, Y, Z)``::

    [x X, x Y, x Z, x, y X, y Y, y Z, y] . h = 0,
    h = kappa (r11 s2 - r12 s1, r11 ty - r12 tx, -r22 s1, -r22 tx)

where ``s1, s2`` are the first two rows of the world-to-lens rotation. It follows from
``a y_l = b x_l`` with ``a = r11 x``, ``b = r12 x + r22 y`` (``r21 = 0`` for ``Ry(sigma) Rx(rho)``).
The paper's inhomogeneous ``q`` is ``h[:7] / -h[7]``; the homogeneous form does not divide
by ``tx``, so a world origin that projects near the sensor's y axis is harmless.

The decomposition follows Eq. 17-30 with ``k = kappa r22 = +-|h[4:7]|``:
``s1 = -h[4:7]/k``, ``tx = -h[7]/k``, ``L = r12/r22 = -(h[:3]/k) . s1``,
``P = r11/r22 = |h[:3]/k + L s1|``, ``s2 = (h[:3]/k + L s1)/P``, ``ty = (h[3]/k + L tx)/P``.
Tsai's RAC is the same system decomposed with ``R = I``.

Every function here is vectorised over a leading batch axis ``B`` (candidate centres of
distortion), so the centre search evaluates all candidates at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcal.model.camera import Intrinsics, Pose
from tiltcal.model.rotations import matrix_to_rodrigues

__all__ = [
    "WorldFrame",
    "normalise_world",
    "design_features",
    "normal_matrices",
    "null_vectors",
    "tilt_from_ratios",
    "tilt_matrices",
    "shift_matrices",
    "ClosedFormBatch",
    "closed_form_batch",
    "ClosedForm",
    "closed_form",
]


@dataclass(frozen=True)
class WorldFrame:
    """Similarity used to condition the world points: ``P' = (P - origin_mm) / scale_mm``."""

    origin_mm: np.ndarray
    scale_mm: float

    def apply(self, points_w: np.ndarray) -> np.ndarray:
        return (np.asarray(points_w, float) - self.origin_mm) / self.scale_mm

    def pose_to_world(self, s: np.ndarray, t_norm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose of the normalised world ``(S, T')`` to the original world: ``T = s T' - S m`` (stacks too)."""
        return s, self.scale_mm * t_norm - s @ self.origin_mm


def normalise_world(points_w: np.ndarray) -> WorldFrame:
    """Centroid and RMS radius of the world points."""
    pw = np.asarray(points_w, float)
    m = pw.mean(axis=0)
    s = float(np.sqrt(((pw - m) ** 2).sum(axis=1).mean()))
    return WorldFrame(m, s if s > 0 else 1.0)


def design_features(sensor_mm: np.ndarray, pw_norm: np.ndarray) -> np.ndarray:
    """Features ``F = [x W, y W, W]`` with ``W = (X, Y, Z, 1)``: ``A(c) = F @ M(c)``.

    ``sensor_mm`` are sensor coordinates about the origin of the pixel frame scaled by the
    pitch (``u sx, v sy``); a candidate centre ``c`` (mm) shifts them, see :func:`normal_matrices`.
    """
    w = np.column_stack([pw_norm, np.ones(len(pw_norm))])
    x, y = sensor_mm[..., 0:1], sensor_mm[..., 1:2]
    return np.concatenate([x * w, y * w, np.broadcast_to(w, x.shape[:-1] + (4,))], axis=-1)


def shift_matrices(c_mm: np.ndarray) -> np.ndarray:
    """``M(c)`` (B, 12, 8) for centres ``c_mm`` (B, 2): the design rows of centre ``c`` are ``F @ M(c)``."""
    c = np.atleast_2d(c_mm)
    m = np.zeros((c.shape[0], 12, 8))
    eye = np.eye(4)
    m[:, 0:4, 0:4] = eye
    m[:, 4:8, 4:8] = eye
    m[:, 8:12, 0:4] = -c[:, 0, None, None] * eye
    m[:, 8:12, 4:8] = -c[:, 1, None, None] * eye
    return m


def normal_matrices(gram: np.ndarray, c_mm: np.ndarray) -> np.ndarray:
    """``A(c)^T A(c)`` for every centre ``c`` (B, 2) from the feature Gram matrix ``F^T F``.

    ``gram`` is (12, 12), or (B, 12, 12) for one Gram matrix per candidate.
    """
    m = shift_matrices(c_mm)
    return np.swapaxes(m, 1, 2) @ gram @ m


def null_vectors(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest eigenvalue and its unit eigenvector of each (B, 8, 8) normal matrix."""
    w, v = np.linalg.eigh(normal)
    return w[:, 0], v[:, :, 0]


def tilt_from_ratios(ell: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(|rho|, sign(L) |sigma|)`` from ``L = tan(rho) sin(sigma)``, ``P = cos(sigma)/cos(rho)``.

    docs/model.md section 3 step 3 (the paper's Eq. 29 without its missing square root).
    """
    a = ell**2 + p**2 + 1.0
    disc = np.sqrt(np.maximum(a**2 - 4.0 * p**2, 0.0))
    cos2_rho = np.clip((a - disc) / (2.0 * p**2), 0.0, 1.0)
    rho = np.arccos(np.sqrt(cos2_rho))
    sigma = np.arcsin(np.sqrt(np.clip(1.0 - p**2 * cos2_rho, 0.0, 1.0)))
    return rho, np.where(ell < 0, -sigma, sigma)


def tilt_matrices(rho: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """``R = Ry(sigma) Rx(rho)`` for arrays of angles (rad): shape ``rho.shape + (3, 3)``."""
    cr, sr, cs, ss = np.cos(rho), np.sin(rho), np.cos(sigma), np.sin(sigma)
    z = np.zeros_like(rho)
    return np.stack(
        [np.stack([cs, ss * sr, ss * cr], -1), np.stack([z, cr, -sr], -1), np.stack([-ss, cs * sr, cs * cr], -1)],
        -2,
    )


@dataclass(frozen=True)
class ClosedFormBatch:
    """Closed-form solutions for ``B`` candidate centres and ``H`` hypotheses each.

    Arrays are (B, H, ...). ``valid`` marks hypotheses with ``lambda > 0`` and the points in
    front of the lens; ``radial_residual_mm`` is the Eq. 36 fit error (RMS, mm).
    """

    rho: np.ndarray
    sigma: np.ndarray
    rotation: np.ndarray  # S, (B, H, 3, 3)
    t_norm: np.ndarray  # T for the normalised world, (B, H, 3)
    focal_length_mm: np.ndarray
    k: np.ndarray  # (B, H, 2) k1, k2 from the Eq. 36 fit
    valid: np.ndarray
    radial_residual_mm: np.ndarray

    def best(self) -> np.ndarray:
        """Index (B,) of the valid hypothesis that fits the radial model best (Eq. 36)."""
        score = np.where(self.valid, self.radial_residual_mm, np.inf)
        return np.argmin(score, axis=1)


def closed_form_batch(
    h: np.ndarray, sensor_mm: np.ndarray, pw_norm: np.ndarray, tilted: bool = True
) -> ClosedFormBatch:
    """Decompose null vectors ``h`` (B, 8) into poses and tilts, then solve ``(lambda, tz)``.

    ``sensor_mm`` (B, N, 2) are the sensor coordinates about each candidate centre.
    With ``tilted`` the four gRAC hypotheses are formed (docs/model.md section 3 step 4);
    without, Tsai's RAC (``R = I``), two hypotheses (the sign of ``tx``).
    """
    bsz = h.shape[0]
    signs = np.array([1.0, -1.0])
    k = np.linalg.norm(h[:, 4:7], axis=1)[:, None] * signs  # (B, 2)
    s1 = -h[:, None, 4:7] / k[..., None]
    tx = -h[:, None, 7] / k
    g = h[:, None, 0:3] / k[..., None]
    if tilted:
        ell = -np.einsum("bsi,bsi->bs", g, s1)
        v = g + ell[..., None] * s1
        p = np.linalg.norm(v, axis=-1)
        s2 = v / p[..., None]
        ty = (h[:, None, 3] / k + ell * tx) / p
        rho_abs, sigma_rel = tilt_from_ratios(ell[:, 0], p[:, 0])
        # hypotheses: (sign of k) x (rho, sigma) or (-rho, -sigma)
        rep = lambda a: np.repeat(a, 2, axis=1)  # noqa: E731
        s1, s2, tx, ty = rep(s1), rep(s2), rep(tx), rep(ty)
        tilt_sign = np.tile([1.0, -1.0], 2)
        rho = rho_abs[:, None] * tilt_sign
        sigma = sigma_rel[:, None] * tilt_sign
    else:
        # Tsai: s2 orthogonalised against s1; one scale |h[:3]| for both rows
        v = g - np.einsum("bsi,bsi->bs", g, s1)[..., None] * s1
        p = np.linalg.norm(v, axis=-1)
        s2 = v / p[..., None]
        ty = h[:, None, 3] / k / p
        rho = np.zeros((bsz, 2))
        sigma = np.zeros((bsz, 2))
    s3 = np.cross(s1, s2)
    rot = np.stack([s1, s2, s3], axis=-2)  # (B, H, 3, 3)
    r = tilt_matrices(rho, sigma)  # (B, H, 3, 3)

    # lens coordinates without tz, and (a, b, c) of the backward projection
    x_l = s1 @ pw_norm.T + tx[..., None]  # (B, H, N)
    y_l = s2 @ pw_norm.T + ty[..., None]
    w = s3 @ pw_norm.T
    abc = sensor_mm[:, None] @ r[:, :, :2, :]  # (B, H, N, 3)
    a, b, c = abc[..., 0], abc[..., 1], abc[..., 2]
    # a (w + tz) = x_l (c + lambda), b (w + tz) = y_l (c + lambda): unknowns (lambda, tz)
    s_ll = (x_l**2 + y_l**2).sum(-1)
    s_la = -(x_l * a + y_l * b).sum(-1)
    s_aa = (a**2 + b**2).sum(-1)
    rhs_l = (x_l * (a * w - x_l * c) + y_l * (b * w - y_l * c)).sum(-1)
    rhs_t = -(a * (a * w - x_l * c) + b * (b * w - y_l * c)).sum(-1)
    det = s_ll * s_aa - s_la**2
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (s_aa * rhs_l - s_la * rhs_t) / det
        tz = (s_ll * rhs_t - s_la * rhs_l) / det
    z_l = w + tz[..., None]
    valid = (lam > 0) & (np.mean(z_l > 0, axis=-1) > 0.5) & np.isfinite(lam)

    # Eq. 36: fit P_f = Q_f (1 + k1 r^2 + k2 r^4) linearly
    with np.errstate(divide="ignore", invalid="ignore"):
        pfx = lam[..., None] * a / (c + lam[..., None])
        pfy = lam[..., None] * b / (c + lam[..., None])
        qx = lam[..., None] * x_l / z_l
        qy = lam[..., None] * y_l / z_l
    r2 = qx**2 + qy**2
    d1x, d1y, d2x, d2y = qx * r2, qy * r2, qx * r2**2, qy * r2**2
    ex, ey = pfx - qx, pfy - qy
    m11 = (d1x**2 + d1y**2).sum(-1)
    m12 = (d1x * d2x + d1y * d2y).sum(-1)
    m22 = (d2x**2 + d2y**2).sum(-1)
    b1 = (d1x * ex + d1y * ey).sum(-1)
    b2 = (d2x * ex + d2y * ey).sum(-1)
    kdet = m11 * m22 - m12**2
    with np.errstate(divide="ignore", invalid="ignore"):
        k1 = (m22 * b1 - m12 * b2) / kdet
        k2 = (m11 * b2 - m12 * b1) / kdet
        res = ex - k1[..., None] * d1x - k2[..., None] * d2x
        res_y = ey - k1[..., None] * d1y - k2[..., None] * d2y
        rms = np.sqrt(np.mean(res**2 + res_y**2, axis=-1))
    valid &= np.isfinite(rms)
    t_norm = np.stack([tx, ty, tz], axis=-1)
    return ClosedFormBatch(rho, sigma, rot, t_norm, lam, np.stack([k1, k2], -1), valid, np.where(valid, rms, np.inf))


@dataclass(frozen=True)
class ClosedForm:
    """One view's closed-form solution, in the original world frame."""

    intrinsics: Intrinsics
    pose: Pose
    radial_residual_mm: float


def closed_form(
    points_w: np.ndarray, pixels: np.ndarray, cod_px, pixel_size_mm, tilted: bool = True
) -> list[ClosedForm]:
    """gRAC (``tilted``) or RAC closed form of one view for a known centre of distortion.

    Returns the valid hypotheses, best first by the Eq. 36 radial fit. The distortion is the
    linear Eq. 36 estimate; the refinement of ``(lambda, tz, k1, k2)`` is in :mod:`tiltcal.solve.refine`.

    Raises
    ------
    ValueError
        Fewer than 8 points, coplanar points (gRAC/RAC need depth: docs/model.md section 6), or no
        hypothesis with a positive focal length.
    """
    pw = np.asarray(points_w, float)
    if len(pw) < 8:
        raise ValueError(f"the closed form needs at least 8 points in a view, got {len(pw)}")
    frame = normalise_world(pw)
    pn = frame.apply(pw)
    if np.linalg.svd(pn - pn.mean(0), compute_uv=False)[-1] < 1e-6 * np.sqrt(len(pn)):
        raise ValueError("the points of a view are coplanar: the (g)RAC closed form needs depth (a 2.5-D view)")
    sensor = (np.asarray(pixels, float) - np.asarray(cod_px)) * np.asarray(pixel_size_mm)
    feats = design_features(sensor, pn)
    a = feats @ shift_matrices(np.zeros(2))[0]
    _, h = null_vectors((a.T @ a)[None])
    batch = closed_form_batch(h, sensor[None], pn, tilted=tilted)
    order = np.argsort(np.where(batch.valid[0], batch.radial_residual_mm[0], np.inf))[: int(batch.valid[0].sum())]
    rot, tvecs = frame.pose_to_world(batch.rotation[0, order], batch.t_norm[0, order])  # every valid hypothesis
    rvecs = matrix_to_rodrigues(rot)
    out = []
    for i, rvec, t in zip(order, rvecs, tvecs):
        intr = Intrinsics(
            float(batch.focal_length_mm[0, i]),
            (float(cod_px[0]), float(cod_px[1])),
            float(batch.k[0, i, 0]),
            float(batch.k[0, i, 1]),
            float(batch.rho[0, i]),
            float(batch.sigma[0, i]),
            (float(pixel_size_mm[0]), float(pixel_size_mm[1])),
        )
        out.append(
            ClosedForm(
                intr,
                Pose.from_arrays(rvec, t),
                float(batch.radial_residual_mm[0, i]),
            )
        )
    if not out:
        raise ValueError("the closed form found no solution with a positive focal length")
    return out
