"""Outliers: a random-sampling closed form and a robust refinement.

**Closed form.** The (g)RAC linear system (paper Eq. 7) is solved on random samples of 8 points
(7 unknowns), all samples at once. Each sample's solution is scored on every point by its
distance from the radial line that the solution predicts: a point satisfies ``a y_l = b x_l`` when
it lies on the line through the centre of distortion ``alpha x + beta y = 0`` with
``alpha = h[:4] . (X, Y, Z, 1)`` and ``beta = h[4:] . (X, Y, Z, 1)``. That distance is the part of
the reprojection error that radial distortion cannot produce, so it needs neither ``lambda`` nor the
distortion, and it is in pixels. The sample with the lowest truncated score (MSAC) decides the
inliers the closed form is then solved on.

**Refinement.** Iteratively reweighted least squares with Cauchy weights
``w = 1 / (1 + (|r| / c)^2)``, ``c = 2.385 s``, ``s`` a robust (median) estimate of the residual
scale; then every point whose residual exceeds ``k_sigma`` (default 5) times that scale (2-D
norm, per-axis sigma) is rejected and a plain least-squares pass on the rest gives the result and
its covariance. Five, not three or four: real residuals have heavier tails than a Gaussian (model
error), and at 4 sigma 1.4 % of Zhang's points and 4.6 % of OpenCV's sample corners would go.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .grac import design_features, normalise_world, shift_matrices
from .refine import Refinement, refine, reprojection_residuals

__all__ = ["radial_line_distances", "ransac_view", "refit_inliers", "robust_scale", "robust_refine"]

# a 2-D Gaussian residual exceeds 6 sigma with probability exp(-18) = 1.5e-8: beyond that, an outlier
CLEAN_SIGMA = 6.0
# E[|r|] for a 2-D isotropic Gaussian residual is sigma sqrt(pi/2); the median of |r| is sigma sqrt(2 ln 2)
_MEDIAN_2D = np.sqrt(2.0 * np.log(2.0))


def radial_line_distances(h: np.ndarray, pw_norm: np.ndarray, sensor_mm: np.ndarray) -> np.ndarray:
    """Distances (B, N), mm, of every sensor point from the radial line each ``h`` (B, 8) predicts."""
    w4 = np.column_stack([pw_norm, np.ones(len(pw_norm))])
    alpha = h[:, :4] @ w4.T
    beta = h[:, 4:] @ w4.T
    num = np.abs(alpha * sensor_mm[:, 0] + beta * sensor_mm[:, 1])
    return num / np.maximum(np.hypot(alpha, beta), 1e-300)


def _design(points_w, pixels, cod_px, pixel_size_mm):
    pw = np.asarray(points_w, float)
    pn = normalise_world(pw).apply(pw)
    sensor = (np.asarray(pixels, float) - np.asarray(cod_px)) * np.asarray(pixel_size_mm)
    return pn, sensor, design_features(sensor, pn) @ shift_matrices(np.zeros(2))[0]  # (N, 8)


def _spread_indices(n: int, count: int, seed: int = 0) -> np.ndarray:
    """``count`` pseudo-random indices below ``n`` from the additive golden-ratio sequence.

    Deterministic and cheap (no random generator to import); consecutive draws are far apart, so
    the 8 points of a sample spread over the view.
    """
    k = np.arange(count, dtype=float) + 1.0 + seed * 7919.0
    return np.minimum((np.modf(k * 0.6180339887498949)[0] * n).astype(int), n - 1)


def ransac_view(
    points_w: np.ndarray,
    pixels: np.ndarray,
    cod_px,
    pixel_size_mm,
    threshold_px: float = 5.0,
    n_samples: int = 100,
    n_score: int = 300,
    seed: int = 0,
) -> np.ndarray:
    """Inliers of one 2.5-D view by random sampling of the (g)RAC system at centre ``cod_px``.

    ``n_samples`` samples of 8 points (all inliers in at least one with probability 0.997 at 30 %
    outliers) are scored on ``n_score`` random points (MSAC, truncated at ``threshold_px``); the
    best one is refitted on its inliers and the view's inliers are those within ``threshold_px``.
    Deterministic: the samples come from a low-discrepancy sequence (``seed`` shifts it).
    """
    pn, sensor, a = _design(points_w, pixels, cod_px, pixel_size_mm)
    n = len(a)
    sub = a[_spread_indices(n, n_samples * 8, seed).reshape(n_samples, 8)]  # a repeated point: a poor sample
    _, vecs = np.linalg.eigh(np.swapaxes(sub, 1, 2) @ sub)
    probe = np.unique(np.linspace(0, n - 1, min(n, n_score)).astype(int))
    scale = float(np.mean(pixel_size_mm))
    d = radial_line_distances(vecs[:, :, 0], pn[probe], sensor[probe]) / scale
    best = vecs[int(np.argmin(np.minimum(d, threshold_px).sum(axis=1))), :, 0]
    inl = radial_line_distances(best[None], pn, sensor)[0] / scale < threshold_px
    return refit_inliers(points_w, pixels, cod_px, pixel_size_mm, inl, threshold_px)


def refit_inliers(points_w, pixels, cod_px, pixel_size_mm, inliers, threshold_px: float | None = None) -> np.ndarray:
    """Least-squares (g)RAC solution on ``inliers``, then the points within the threshold of it.

    ``threshold_px`` None: 5 robust sigmas (median absolute distance) of the inliers, at least 0.3 px
    (the refinement's threshold too).
    """
    pn, sensor, a = _design(points_w, pixels, cod_px, pixel_size_mm)
    if inliers.sum() < 8:
        return np.ones(len(a), bool)
    _, vecs = np.linalg.eigh(a[inliers].T @ a[inliers])
    d = radial_line_distances(vecs[None, :, 0], pn, sensor)[0] / float(np.mean(pixel_size_mm))
    t = threshold_px if threshold_px is not None else max(5.0 * 1.4826 * float(np.median(d[inliers])), 0.3)
    return d < t


def robust_scale(residuals_px: np.ndarray) -> float:
    """Per-axis sigma of 2-D residuals from the median of their norms (robust to outliers)."""
    return float(np.median(np.hypot(residuals_px[:, 0], residuals_px[:, 1]))) / _MEDIAN_2D


def robust_refine(
    points_w,
    pixels,
    view,
    intrinsics,
    poses,
    free_intrinsics,
    k_sigma: float = 5.0,
    max_rounds: int = 3,
    init_inliers: np.ndarray | None = None,
) -> tuple[Refinement, np.ndarray]:
    """Cauchy-reweighted refinement, then ``k_sigma`` rejection and a final least-squares pass.

    Clean data take a short cut: when the closed form's consensus (``init_inliers``) rejected no
    more points than Gaussian noise puts beyond ``k_sigma``, a least-squares pass on every point is
    tried first; if no residual exceeds ``CLEAN_SIGMA`` (6) sigmas and no more lie beyond
    ``k_sigma`` than a Gaussian's tail explains (three times ``N exp(-k^2/2)``, plus 3), it is the
    result and nothing is rejected. Otherwise the reweighting runs until the set of points beyond
    ``k_sigma`` robust sigmas stops changing. Returns the final refinement (fitted on the inliers;
    its residuals are for every point, in the input order) and the inlier mask. A view left with
    fewer than 4 inliers keeps all its points.
    """
    pw, pix, view = np.asarray(points_w, float), np.asarray(pixels, float), np.asarray(view)
    n = len(pw)
    intr, pz = intrinsics, poses
    tail_1d = 3.0 * n * math.erfc(k_sigma / math.sqrt(2.0)) + 3  # what Gaussian noise puts beyond k sigma
    if init_inliers is None or np.sum(~np.asarray(init_inliers)) <= tail_1d:
        ref = refine(pw, pix, view, intr, pz, free_intrinsics=free_intrinsics)
        rn = np.hypot(ref.residuals_px[:, 0], ref.residuals_px[:, 1])
        s = robust_scale(ref.residuals_px)
        n_beyond = int(np.sum(rn > k_sigma * s))
        if rn.max() <= CLEAN_SIGMA * s and n_beyond <= 3.0 * n * np.exp(-0.5 * k_sigma**2) + 3:
            return ref, np.ones(n, bool)  # no outlier: what lies beyond k sigma is the Gaussian tail
        intr, pz = ref.intrinsics, ref.poses
    r = reprojection_residuals(pw, pix, view, intr, pz)
    previous = None
    for _ in range(max_rounds):
        s = max(robust_scale(r), 1e-12)
        w = 1.0 / (1.0 + (np.hypot(r[:, 0], r[:, 1]) / (2.385 * s)) ** 2)
        # intermediate rounds need only 0.1 sigma: the final pass polishes
        ref = refine(pw, pix, view, intr, pz, free_intrinsics=free_intrinsics, max_iterations=15, weights=w, ftol=1e-2)
        intr, pz, r = ref.intrinsics, ref.poses, ref.residuals_px
        beyond = np.flatnonzero(np.hypot(r[:, 0], r[:, 1]) > k_sigma * robust_scale(r))
        if previous is not None and np.array_equal(beyond, previous):
            break  # the points beyond k sigma no longer change
        previous = beyond
    rn = np.hypot(r[:, 0], r[:, 1])
    inliers = rn <= k_sigma * max(robust_scale(r), 1e-12)
    for v in range(int(view.max()) + 1):
        if np.sum(inliers & (view == v)) < 4:
            inliers[view == v] = True
    final = refine(pw[inliers], pix[inliers], view[inliers], intr, pz, free_intrinsics=free_intrinsics)
    every = reprojection_residuals(pw, pix, view, final.intrinsics, final.poses)
    return replace(final, residuals_px=every), inliers
