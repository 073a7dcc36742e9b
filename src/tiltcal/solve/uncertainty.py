"""How far a pixel may move: the projection uncertainty over the image, as mrcal defines it.

The question a user asks of a calibration is where a point of the world lands in the image. The camera
frame itself is not observed: every view's pose is estimated with the intrinsics, and a shift of the
centre is largely undone by a turn of every pose. So the uncertainty is of a point fixed in the targets'
frames, after the rotation of the camera frame that the data cannot pin down (mrcal's uncertainty and its
projection diff): the pixel ``q`` is back-projected to the point ``X`` (a direction, or the point at
``distance_mm`` along the ray); ``X`` is carried into every view's target frame, ``P_v = S_v^T (X - T_v)``,
and back with the perturbed poses; the mean of those, ``X'``, is turned by the rotation ``R`` that best
aligns the perturbed camera with the estimate over the map's grid (least squares in pixels) and projected
with the perturbed intrinsics. To first order the pixel's 2 x 2 covariance is that of a linear function of
the intrinsics and every pose, over their joint covariance
(:meth:`~tiltcal.model.covariance.CameraCovariance.propagate`). For a direction the poses drop out
(their mean turn is a rotation, and is aligned away): the intrinsics alone, after the best rotation. At a
finite range the poses' translations remain (parallax). :func:`aligned_errors` is the same, exact, between
two calibrations (an estimate and the truth, in ``benchmarks/bench_coverage.py``).

``definition`` says which number a map holds:

* ``"frame-aligned"``: the above (``projection_uncertainty`` in the calibration file);
* ``"camera-frame"``: the ray held fixed in the lens frame, the intrinsics alone, no rotation (the poses
  marginalised): how the lens alone may move a ray. It carries the unobserved turn of the frame, and is
  10-100 times the aligned number on ordinary captures; it is what a rig or a hand-eye calibration, which
  pins the camera frame by other means, needs (``projection_uncertainty_camera_frame``).

The covariances are of the intrinsics ``names`` (any of ``LENS_PARAMETER_NAMES``, in that order: a lens
model's ``parameter_names``).
"""

from __future__ import annotations

import numpy as np

from tiltcal.model.camera import Intrinsics, pixels_to_normalized, project_lens, project_lens_jacobian
from tiltcal.model.covariance import CameraCovariance
from tiltcal.model.parameters import INTRINSIC_NAMES
from tiltcal.model.rotations import left_jacobian, rodrigues, skew_stack
from tiltcal.solve.robust import median

__all__ = [
    "DEFINITIONS",
    "projection_uncertainty",
    "projection_at",
    "projection_covariance",
    "mapped_points",
    "aligned_errors",
    "grid_pixels",
]

DEFINITIONS = {
    "frame-aligned": "projection of a point fixed in the targets' frames after the rotation of the camera frame "
    "that best aligns it over the image (mrcal's uncertainty and projection diff)",
    "camera-frame": "projection of a ray fixed in the lens frame, the intrinsics alone, no rotation (poses "
    "marginalised): includes the camera frame's unobserved turn",
}
ALIGN_ITERATIONS = 8  # Gauss-Newton steps of the aligning rotation (aligned_errors): quadratic, from the identity


def _checked(covariance, names) -> np.ndarray:
    cov = np.asarray(covariance, float)
    if cov.shape != (len(names), len(names)):
        raise ValueError(f"a {cov.shape} covariance for the {len(names)} intrinsics {', '.join(names)}")
    return cov


def _points(intrinsics: Intrinsics, pixels: np.ndarray, distance_mm: float | None) -> np.ndarray:
    """The lens-frame point (P, 3) each pixel sees: its ray ``(n, 1)``, or the point at ``distance_mm`` on it."""
    n = pixels_to_normalized(intrinsics, np.asarray(pixels, float).reshape(-1, 2))
    x = np.column_stack([n, np.ones(len(n))])
    return x if distance_mm is None else float(distance_mm) * x / np.linalg.norm(x, axis=1, keepdims=True)


def _poses(poses) -> tuple[np.ndarray, np.ndarray]:
    vec = np.array([[*p.rvec, *p.tvec_mm] for p in poses], float).reshape(-1, 6)
    return vec[:, :3], vec[:, 3:]


def grid_pixels(image_size, grid=(17, 13)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(u (cols,), v (rows,), pixels (rows * cols, 2))``: the map's grid, corner pixels included."""
    w, h = image_size
    u, v = np.linspace(0, w - 1, grid[0]), np.linspace(0, h - 1, grid[1])
    uu, vv = np.meshgrid(u, v)
    return u, v, np.column_stack([uu.ravel(), vv.ravel()])


def mapped_points(a: Intrinsics, poses_a, poses_b, pixels, distance_mm: float | None = None) -> np.ndarray:
    """The points (P, 3) that camera ``a`` sees at ``pixels`` (P, 2), carried through the targets' frames to ``b``.

    ``poses_a`` and ``poses_b`` are two calibrations' poses of the same views: each point goes into every
    view's target frame by ``a``'s pose and out by ``b``'s, and the mean over the views is returned (a
    direction for ``distance_mm`` None), in ``b``'s lens frame.
    """
    x = _points(a, pixels, distance_mm)
    ra, ta = _poses(poses_a)
    rb, tb = _poses(poses_b)
    shift = 0.0 if distance_mm is None else 1.0  # a direction does not translate
    in_targets = np.einsum("vji,pvj->pvi", rodrigues(ra), x[:, None, :] - shift * ta[None])  # S_a^T (X - T_a)
    return (np.einsum("vij,pvj->pvi", rodrigues(rb), in_targets) + shift * tb[None]).mean(axis=1)


def aligned_errors(
    a: Intrinsics, poses_a, b: Intrinsics, poses_b, pixels, distance_mm: float | None = None, fit=None
) -> np.ndarray:
    """``b``'s pixel minus ``a``'s (P, 2) of the points ``a`` sees at ``pixels``, after the aligning rotation.

    The points go through the targets' frames (:func:`mapped_points`), are turned by the rotation that
    minimises the squared differences over the pixels ``fit`` (a mask, default all) and projected with ``b``
    (Gauss-Newton from the identity). ``aligned_errors(estimate, its poses, truth, true poses, q)`` is the
    estimate's actual error in the sense of ``"frame-aligned"``; NaN where a point cannot be projected.
    """
    q = np.asarray(pixels, float).reshape(-1, 2)
    x = mapped_points(a, poses_a, poses_b, q, distance_mm)
    fit = np.ones(len(q), bool) if fit is None else np.asarray(fit, bool)
    rotation = np.eye(3)
    for _ in range(ALIGN_ITERATIONS):
        p = x @ rotation.T
        pix, _, d_point = project_lens_jacobian(b, p, names=())
        res = pix - q
        use = fit & np.all(np.isfinite(res), axis=1)
        if not use.any():
            break
        j = np.cross(p[:, None, :], d_point)[use].reshape(-1, 3)  # d pixel / dw of exp([w]x) p: p x each row
        step = -np.linalg.lstsq(j.T @ j, j.T @ res[use].reshape(-1), rcond=1e-12)[0]
        rotation = rodrigues(step) @ rotation
    return project_lens(b, x @ rotation.T) - q


def projection_covariance(
    intrinsics: Intrinsics,
    poses,
    pixels,
    covariance: CameraCovariance,
    distance_mm: float | None = None,
    fit=None,
) -> np.ndarray:
    """The ``"frame-aligned"`` covariance (P, 2, 2), px^2, of the pixels (P, 2) (module docstring).

    ``covariance`` is the joint covariance of the intrinsics (its ``names``) and the ``poses``. The aligning
    rotation is fitted over the pixels ``fit`` (a mask, default all).
    """
    names = covariance.names
    x = _points(intrinsics, pixels, distance_mm)
    fit = np.ones(len(x), bool) if fit is None else np.asarray(fit, bool)
    rvec, tvec = _poses(poses)
    n_views = len(rvec)
    _, d_int, d_point = project_lens_jacobian(intrinsics, x, names=tuple(names))
    # a turn w of the camera frame: dq = d_point (w x X), rows X x d_point; the least-squares w of the fit set
    turn = np.cross(x[:, None, :], d_point)  # (P, 2, 3)
    ok = fit & np.all(np.isfinite(turn), axis=(1, 2)) & np.all(np.isfinite(d_int), axis=(1, 2))
    k = turn[ok].reshape(-1, 3)
    solve = np.linalg.pinv(k.T @ k) @ k.T  # (3, 2F): w of the fit set's dq

    def align(d: np.ndarray) -> np.ndarray:  # d (P, 2, ...) less the turn that best explains its fit rows
        w = np.tensordot(solve, d[ok].reshape(len(k), *d.shape[2:]), 1)
        return d - np.einsum("pki,i...->pk...", turn, w)

    a = align(np.where(np.isfinite(d_int), d_int, 0.0))
    if distance_mm is None:  # a direction: the poses' mean turn is a rotation, aligned away (module docstring)
        b = np.zeros(a.shape[:2] + (n_views, 6))
    else:  # X' = mean_v (X + w_v x (X - T_v) + dT_v), w_v = J_l(rvec_v) drvec_v
        jl = left_jacobian(rvec)
        arm = skew_stack(x[:, None, :] - tvec[None])  # (P, V, 3, 3)
        move = np.broadcast_to(d_point[:, :, None, :], (len(x), 2, n_views, 3))
        b = np.concatenate([-np.einsum("pki,pvij,vjl->pkvl", d_point, arm, jl), move], axis=-1) / n_views
        b = align(np.where(np.isfinite(b), b, 0.0))
    cov = covariance.propagate(a, b.transpose(0, 2, 1, 3))
    cov[~np.all(np.isfinite(d_int), axis=(1, 2))] = np.nan
    return cov


def _major_sigma(cov: np.ndarray) -> np.ndarray:
    """One-sigma of the major axis of each 2 x 2 covariance (..., 2, 2); NaN where it is not finite."""
    out = np.full(cov.shape[:-2], np.nan)
    ok = np.all(np.isfinite(cov), axis=(-2, -1))
    out[ok] = np.sqrt(np.maximum(np.linalg.eigvalsh(cov[ok])[..., -1], 0.0))
    return out


def projection_uncertainty(
    intrinsics,
    covariance: np.ndarray,
    image_size,
    grid=(17, 13),
    names: tuple[str, ...] = INTRINSIC_NAMES,
    poses=None,
    camera_covariance: CameraCovariance | None = None,
    distance_mm: float | None = None,
) -> dict:
    """The map ``{definition, distance_mm, u, v, sigma_px (rows x cols), max_px, median_px, at_centre_px}``.

    With ``poses`` and ``camera_covariance`` (their joint covariance with the intrinsics), the
    ``"frame-aligned"`` definition; without them the ``"camera-frame"`` one from ``covariance`` alone (module
    docstring). ``covariance`` is (C, C) of the intrinsics ``names``; ``distance_mm`` None
    projects directions (points at infinity).
    """
    names = tuple(names)
    covariance = _checked(covariance, names)
    u, v, pix = grid_pixels(image_size, grid)
    w, h = image_size
    every = np.vstack([pix, [((w - 1) / 2, (h - 1) / 2)]])
    if poses is None or camera_covariance is None:
        definition = "camera-frame"
        sig = projection_at(intrinsics, covariance, every, names=names)
    else:
        definition = "frame-aligned"
        fit = np.arange(len(every)) < len(pix)  # the rotation is the grid's
        cov = projection_covariance(intrinsics, poses, every, camera_covariance, distance_mm, fit)
        sig = _major_sigma(cov)
    grid_sig, centre = sig[:-1], sig[-1]
    finite = grid_sig[np.isfinite(grid_sig)]
    return {
        "definition": definition,
        "definition_text": DEFINITIONS[definition],
        "distance_mm": None if distance_mm is None or definition == "camera-frame" else float(distance_mm),
        "u": u.tolist(),
        "v": v.tolist(),
        "sigma_px": [[float(x) if np.isfinite(x) else None for x in row] for row in grid_sig.reshape(len(v), len(u))],
        "max_px": float(np.max(finite)) if finite.size else float("nan"),
        "median_px": float(median(finite)) if finite.size else float("nan"),
        "at_centre_px": float(centre),
    }


def projection_at(intrinsics, covariance, pixels, names: tuple[str, ...] = INTRINSIC_NAMES) -> np.ndarray:
    """``"camera-frame"`` one-sigma (major axis, px) at the given pixels (``covariance`` of ``names``)."""
    names = tuple(names)
    covariance = _checked(covariance, names)
    n = pixels_to_normalized(intrinsics, np.asarray(pixels, float))
    sig = np.full(len(n), np.nan)
    ok = np.all(np.isfinite(n), axis=1)
    _, d_int, _ = project_lens_jacobian(intrinsics, np.column_stack([n[ok], np.ones(ok.sum())]), names=names)
    sig[ok] = _major_sigma(np.einsum("nik,kl,njl->nij", d_int, covariance, d_int))
    return sig
