"""The residuals of laser pixels along their lines: trends, noise, correlation, outliers (docs/model.md section 10).

Each calibration view's laser pixels lie on one line. Their residuals (px, across the line) are
ordered along it (the principal direction of the view's pixels) and a quadratic in the position along
it is removed per view: what an error of the view's pose or of the camera leaves (an offset, a turn, a
bend), which the camera's covariance already holds. What remains is the line detector's error, whose
spread is the laser noise, whose autocorrelation along the line says how much it averages out, and
whose outliers (reflections, another object in view) are screened.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "MAX_LAG", "OUTLIER_SIGMA", "OFFSET_ALPHA", "detrended", "line_correlation", "robust_sigma", "outliers",
    "offset_variance",
]

MAX_LAG = 50  # points along a line over which its errors' correlation is summed (flat to half, then tapered)
OUTLIER_SIGMA = 5.0  # a detrended residual beyond this many robust sigmas is an outlier
OFFSET_ALPHA = 0.01  # the lines' offsets count when their scatter is beyond chance at this level


def _positions(view: np.ndarray, pixels: np.ndarray, n_v: int) -> np.ndarray:
    """Each pixel's position along its view's line (N,), in units of the line's spread (the principal axis)."""
    count = np.maximum(np.bincount(view, minlength=n_v), 1).astype(float)
    mean = np.column_stack([np.bincount(view, pixels[:, i], n_v) for i in range(2)]) / count[:, None]
    d = pixels - mean[view]
    scatter = np.zeros((n_v, 2, 2))
    np.add.at(scatter, view, d[:, :, None] * d[:, None, :])
    axis = np.linalg.eigh(scatter)[1][:, :, -1]  # (V, 2): each line's direction
    t = np.sum(d * axis[view], axis=1)
    return t / np.sqrt(np.bincount(view, t**2, n_v) / count + 1e-300)[view]


def detrended(residual_px: np.ndarray, view: np.ndarray, pixels: np.ndarray, use: np.ndarray | None = None):
    """The residuals (N,) less each view's quadratic along its line, fitted to the rows ``use`` (default all).

    Returns ``(x, t)``: the detrended residuals and each pixel's position along its line, both (N,).
    """
    n_v = int(view.max()) + 1
    t = _positions(view, pixels, n_v)
    basis = np.column_stack([np.ones_like(t), t, t**2])
    w = np.ones(len(t)) if use is None else np.asarray(use, float)
    gram = np.zeros((n_v, 3, 3))
    np.add.at(gram, view, (w[:, None] * basis)[:, :, None] * basis[:, None, :])
    rhs = np.zeros((n_v, 3))
    np.add.at(rhs, view, basis * (w * residual_px)[:, None])
    coef = np.einsum("vij,vj->vi", np.linalg.pinv(gram, hermitian=True), rhs)
    return residual_px - np.sum(basis * coef[view], axis=1), t


def robust_sigma(x: np.ndarray) -> float:
    """``1.4826 * median |x|``: the sigma of Gaussian residuals of mean 0, not moved by a minority of outliers."""
    return float(1.4826 * np.median(np.abs(x))) if len(x) else 0.0


def outliers(
    residual_px: np.ndarray, view: np.ndarray, pixels: np.ndarray, floor_px: float = 0.0, rounds: int = 3
) -> np.ndarray:
    """(N,) bool: rows whose detrended residual is beyond ``OUTLIER_SIGMA`` robust sigmas (at least ``floor_px``).

    The trends are refitted to the rows kept, ``rounds`` times, so that outliers do not bend them; the floor
    keeps noise-free data (a robust sigma of rounding) from losing its pixels.
    """
    bad = np.zeros(len(residual_px), bool)
    for _ in range(rounds):
        x, _ = detrended(residual_px, view, pixels, ~bad)
        new = np.abs(x) > OUTLIER_SIGMA * max(robust_sigma(x[~bad]), floor_px)
        if np.array_equal(new, bad):
            break
        bad = new
    return bad


def line_correlation(residual_px: np.ndarray, view: np.ndarray, pixels: np.ndarray) -> float:
    """How much errors correlated along the lines inflate the variance of what the lines determine (>= 1).

    The :func:`detrended` residuals in order along each line give the pooled autocorrelation ``rho_k``;
    the factor is the long-run variance ``f = 1 + 2 sum_k w_k rho_k`` over ``k <= MAX_LAG`` (``w_k`` 1 to
    half of it, then falling to 0). Independent errors give 1 within its sampling error
    ``se = 2 sqrt(sum w_k^2 / N)``: ``f`` is returned when beyond ``1 + 3 se``, else 1. A detector's
    smoothing and the laser's speckle make neighbouring centres err together.
    """
    x, t = detrended(residual_px, view, pixels)
    order = np.lexsort((t, view))
    v, x = view[order], x[order]
    total = float(x @ x)
    if total <= 0:
        return 1.0
    k = np.arange(1, MAX_LAG + 1)
    w = np.clip(2.0 * (1.0 - k / (MAX_LAG + 1)), 0.0, 1.0)
    rho = np.array([np.sum((x[:-j] * x[j:])[v[:-j] == v[j:]]) / total if j < len(x) else 0.0 for j in k])
    f = 1.0 + 2.0 * float(w @ rho)
    se = 2.0 * np.sqrt(float(w @ w) / len(x))
    return f if f > 1.0 + 3.0 * se else 1.0


def offset_variance(means_px: np.ndarray, expected_var: np.ndarray, n_fitted: int) -> float:
    """The variance (px^2) of an offset common to each line's pixels, beyond what the model explains.

    ``means_px`` (V,) are the lines' mean residuals, ``expected_var`` (V,) their variance without such an
    offset (the noise's, and the camera's share), ``n_fitted`` the degrees of freedom the fit took from
    them (the sheet's 3). When ``sum m^2 / expected`` is beyond chance (chi-square of ``V - n_fitted``
    degrees of freedom, ``OFFSET_ALPHA``), the moment estimate ``sum (m^2 - expected (V - n) / V) / (V - n)``;
    else 0. A detector's bias that differs between images (a line's brightness, its angle to the
    pixel grid) is such an offset: it moves the sheet, and no correlation within a line shows it.
    """
    from scipy.special import chdtrc  # deferred: start-up time

    dof = len(means_px) - n_fitted
    if dof < 1:
        return 0.0
    stat = float(np.sum(means_px**2 / expected_var))
    if chdtrc(dof, stat) >= OFFSET_ALPHA:
        return 0.0
    share = dof / len(means_px)
    return max(0.0, float(np.sum(means_px**2 - share * expected_var)) / dof)
