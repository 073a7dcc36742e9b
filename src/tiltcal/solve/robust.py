"""Outliers: a random-sampling closed form and a robust refinement.

**Closed form.** The (g)RAC linear system (paper Eq. 7) is solved on random samples of 8 points
(7 unknowns), all samples at once. Each sample's solution is scored on every point by its
distance from the radial line that the solution predicts: a point satisfies ``a y_l = b x_l`` when
it lies on the line through the centre of distortion ``alpha x + beta y = 0`` with
``alpha = h[:4] . (X, Y, Z, 1)`` and ``beta = h[4:] . (X, Y, Z, 1)``. That distance is the part of
the reprojection error that radial distortion cannot produce, so it needs neither ``lambda`` nor the
distortion, and it is in pixels. The sample with the lowest truncated score (MSAC) decides the
inliers the closed form is then solved on.

**Refinement** (:func:`robust_refine`). Least squares on the consensus first, so that no point the
closed form rejected is fitted before a fit says it agrees; Cauchy-reweighted rounds
(``w = 1 / (1 + (|r| / c)^2)``, ``c = 2.385 s``, ``s`` a robust (median) estimate of the residual
scale) only when that fit shows gross outliers the consensus missed (beyond ``2 k_sigma``); then
every point whose residual exceeds ``k_sigma`` (default 5) times that scale (2-D norm, per-axis sigma) is
rejected and a plain
least-squares pass on the rest gives the result and its covariance. Five, not three or four: real
residuals have heavier tails than a Gaussian (model error), and at 4 sigma 1.4 % of Zhang's points
and 4.6 % of OpenCV's sample corners would go.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tiltcal.base.errors import CalibrationError, shorten
from tiltcal.model.parameters import DEFAULT_MODEL, LENS_PARAMETER_NAMES, MIN_VIEW_POINTS, LensModel
from tiltcal.solve.grac import design_features, normalise_world, shift_matrices
from tiltcal.solve.refine import GaussianPrior, Refinement, refine, reprojection_residuals
from tiltcal.solve.views import target_neighbours

__all__ = [
    "radial_line_distances",
    "ransac_view",
    "refit_inliers",
    "median",
    "robust_scale",
    "view_scales",
    "robust_refine",
]

NEIGHBOURS = 8  # a point's nearest target points: on a board its grid neighbours and the next of its own corner type
COHERENT_SIGMAS = 20.0  # beyond this, a point is an outlier even if its neighbours moved with it
COHERENT_NEIGHBOURS = 2  # a pattern, not a pair: two adjacent outliers shifted alike are still outliers
PULL_SIGMAS = 2.0  # a consensus point beyond 2 k_sigma robust sigmas of the first fit: it pulled the fit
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
    Deterministic: the samples come from a low-discrepancy sequence (``seed`` shifts it). When the
    least-squares solution on every point misses none by half the threshold, no sample is drawn.
    """
    pn, sensor, a = _design(points_w, pixels, cod_px, pixel_size_mm)
    scale = float(np.mean(pixel_size_mm))
    _, vecs = np.linalg.eigh(a.T @ a)
    if np.all(radial_line_distances(vecs[None, :, 0], pn, sensor)[0] / scale < 0.5 * threshold_px):
        return np.ones(len(a), bool)  # every point agrees with the least-squares solution: no sampling
    n = len(a)
    sub = a[_spread_indices(n, n_samples * 8, seed).reshape(n_samples, 8)]  # a repeated point: a poor sample
    _, vecs = np.linalg.eigh(np.swapaxes(sub, 1, 2) @ sub)
    probe = np.linspace(0, n - 1, min(n, n_score)).astype(int)  # distinct: the step is at least 1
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
    t = threshold_px if threshold_px is not None else max(5.0 * 1.4826 * float(median(d[inliers])), 0.3)
    return d < t


def median(values: np.ndarray, axis: int = 0):
    """The median along ``axis``, by partition (``numpy.median`` imports ``numpy.ma`` on first use: 10-25 ms)."""
    v = np.asarray(values, float)
    n = v.shape[axis]
    part = np.partition(v, [(n - 1) // 2, n // 2], axis=axis)
    return 0.5 * (np.take(part, (n - 1) // 2, axis=axis) + np.take(part, n // 2, axis=axis))


def robust_scale(residuals_px: np.ndarray) -> float:
    """Per-axis sigma of 2-D residuals from the median of their norms (robust to outliers)."""
    return float(median(np.hypot(residuals_px[:, 0], residuals_px[:, 1]))) / _MEDIAN_2D


def view_scales(residuals_px: np.ndarray, view: np.ndarray, n_views: int) -> np.ndarray:
    """:func:`robust_scale` of each view's residuals, (V,) px (0 for a view with none).

    Views may differ in noise (a blurred image, a farther board): each is judged by its own.
    """
    norms = np.hypot(residuals_px[:, 0], residuals_px[:, 1])
    top = float(norms.max(initial=0.0))
    key = view + norms / (2.0 * top) if top > 0 else view.astype(float)  # by view, then by norm: one sort
    ordered = norms[np.argsort(key, kind="stable")]
    counts = np.bincount(view, minlength=n_views)
    start = np.cumsum(counts) - counts
    lo = start + np.maximum(counts - 1, 0) // 2  # the two middle elements (one when the count is odd)
    hi = start + counts // 2
    med = 0.5 * (ordered[np.minimum(lo, len(ordered) - 1)] + ordered[np.minimum(hi, len(ordered) - 1)])
    return np.where(counts > 0, med, 0.0) / _MEDIAN_2D


def robust_refine(
    points_w,
    pixels,
    view,
    intrinsics,
    poses,
    free_intrinsics,
    k_sigma: float = 5.0,
    max_rounds: int = 5,
    init_inliers: np.ndarray | None = None,
    view_ids=None,
    model: LensModel | str = DEFAULT_MODEL,
    prior: GaussianPrior | None = None,
) -> tuple[Refinement, np.ndarray]:
    """Least squares on the consensus, robust reweighting if it hid outliers, then ``k_sigma`` rejection.

    1. A least-squares pass on the closed form's consensus (``init_inliers``; every point when None),
       from the closed form (``intrinsics``, ``poses``). A point the consensus rejected is never fitted
       before a fit on the consensus says it agrees.
    2. If some consensus points lie beyond ``PULL_SIGMAS * k_sigma`` robust sigmas of that fit (10 by
       default: no Gaussian point ever does, however many there are), they pulled it: Cauchy-reweighted
       rounds on the consensus (``w = 1 / (1 + (|r| / c)^2)``, ``c = 2.385 s``), again from the closed
       form. Points between ``k_sigma`` and that are left to step 3: they cannot pull the fit far.
    3. Then, until the set stops changing (``max_rounds``): the inliers are every point within ``k_sigma``
       robust sigmas of its own view (:func:`view_scales`, of the points the last fit used) and a
       least-squares pass fits them, from the last fit.

    Every pass fits ``model`` (with ``prior``; :func:`tiltcal.solve.refine.refine`), ``free_intrinsics`` of it
    (None: all). A pass that does not converge or gives non-finite values is never continued from: the next pass
    starts again from the closed form. Returns the final refinement (fitted on the inliers; its
    residuals are for every point, in the input order) and the inlier mask. Raises
    :class:`~tiltcal.base.errors.CalibrationError` when a view keeps fewer than ``MIN_VIEW_POINTS`` inliers.
    """
    pw, pix, view = np.asarray(points_w, float), np.asarray(pixels, float), np.asarray(view)
    n_views = int(view.max()) + 1
    view_ids = tuple(str(v) for v in range(n_views)) if view_ids is None else tuple(view_ids)
    closed = (intrinsics, poses)
    inl = np.ones(len(pw), bool) if init_inliers is None else np.array(init_inliers, bool)

    def fit(mask, start, **kw) -> Refinement:
        ref = refine(pw[mask], pix[mask], view[mask], *start, free_intrinsics, model=model, prior=prior, **kw)
        if start is not closed and not _usable(ref):
            ref = refine(pw[mask], pix[mask], view[mask], *closed, free_intrinsics, model=model, prior=prior, **kw)
        return ref

    def within(r, used, k=k_sigma) -> np.ndarray:  # k robust sigmas of the point's own view (of the points used)
        return _norm(r) <= k * np.maximum(view_scales(r[used], view[used], n_views), 1e-12)[view]

    def agrees(r, used) -> np.ndarray:  # within k sigmas, or moved with 2 neighbours (and within COHERENT_SIGMAS)
        scale = np.maximum(view_scales(r[used], view[used], n_views), 1e-12)[view]
        keep = _norm(r) <= k_sigma * scale
        doubt = np.flatnonzero(~keep & (_norm(r) <= COHERENT_SIGMAS * scale))
        if len(doubt):
            near = target_neighbours(pw, view, doubt, NEIGHBOURS)
            apart = np.hypot(*(r[doubt, None, :] - r[near]).transpose(2, 0, 1))  # (D, NEIGHBOURS)
            together = np.sum(apart <= k_sigma * scale[doubt, None] * np.sqrt(2.0), axis=1)
            keep[doubt] = together >= COHERENT_NEIGHBOURS
        return keep

    ref = fit(inl, closed)
    r = reprojection_residuals(pw, pix, view, ref.intrinsics, ref.poses, model)
    if not _usable(ref) or not np.all(within(r, inl, PULL_SIGMAS * k_sigma)[inl]):
        start, w = closed, np.ones(int(inl.sum()))
        for _ in range(3):  # intermediate rounds need only 0.1 sigma (ftol): the passes below polish
            ref = fit(inl, start, max_iterations=15, weights=w, ftol=1e-2)
            start = (ref.intrinsics, ref.poses) if _usable(ref) else closed
            rn = _norm(ref.residuals_px)
            w = 1.0 / (1.0 + (rn / (2.385 * max(robust_scale(ref.residuals_px), 1e-12))) ** 2)
        ref = fit(inl, start)
        r = reprojection_residuals(pw, pix, view, ref.intrinsics, ref.poses, model)
    for _ in range(max_rounds):
        new = agrees(r, inl)
        if np.array_equal(new, inl):
            break
        _check_counts(new, view, n_views, view_ids)
        inl = new
        ref = fit(inl, (ref.intrinsics, ref.poses) if _usable(ref) else closed)
        r = reprojection_residuals(pw, pix, view, ref.intrinsics, ref.poses, model)
    return replace(ref, residuals_px=r), inl


def _norm(r: np.ndarray) -> np.ndarray:
    return np.hypot(r[:, 0], r[:, 1])


def _usable(ref: Refinement) -> bool:
    """A pass to continue from: converged, finite."""
    finite = np.all(np.isfinite(ref.intrinsics.vector(LENS_PARAMETER_NAMES)))
    return bool(ref.converged and np.isfinite(ref.rms_px) and finite)


def _check_counts(inliers: np.ndarray, view: np.ndarray, n_views: int, view_ids) -> None:
    counts = np.bincount(view[inliers], minlength=n_views)
    for v in np.flatnonzero(counts < MIN_VIEW_POINTS):
        total = int(np.sum(view == v))
        raise CalibrationError(
            f"view {shorten(view_ids[v])}: only {counts[v]} of its {total} points fit the calibration "
            f"(at least {MIN_VIEW_POINTS} needed): most of the view is outliers"
        )
