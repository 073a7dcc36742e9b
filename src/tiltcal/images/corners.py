"""Checkerboard corners of calibration grade: a least-squares fit of a blurred-saddle model per corner.

The model. Near an inner corner a checkerboard is two edges crossing at the corner ``c``: under any
homography (a board seen in perspective) they stay straight, and radial distortion bends them
slightly. Each edge ``i = 1, 2`` has a unit normal ``n_i = (cos t_i, sin t_i)``, tangent ``e_i``
and curvature ``k_i``; the signed distance of a pixel ``x`` (``q = x - c``) from it is
``d_i = n_i . q + k_i (e_i . q)^2 / 2``. The ideal image is ``a + b sgn(d_1) sgn(d_2)``; blurred by an
isotropic Gaussian of sigma ``s`` (lens blur and pixel integration) it is, for straight edges,
exactly

    I(x) = a + b g(d_1 / s, d_2 / s; r),   r = n_1 . n_2,
    g(h, k; r) = E[sgn(h + z_1) sgn(k + z_2)] = 4 Phi_2(h, k; r) - 2 Phi(h) - 2 Phi(k) + 1,

with ``(z_1, z_2)`` standard bivariate normal of correlation ``r`` and ``Phi_2`` its CDF (Owen's T
function gives it in closed form). Nine parameters per corner: ``c`` (2), ``t_1, t_2``,
``k_1, k_2``, ``a``, ``b``, ``log s``, fitted by Levenberg-Marquardt to the pixels of a window of
radius ``h`` around ``c`` weighted by ``w = (1 - |x - c|^6 / h^6)^2``, re-centred on ``c`` at every
iteration (pixels are used as they are, not interpolated).

Why it is unbiased: without curvature the pattern, the model and the window are all point-symmetric
about the corner, so the residuals are even and the model's derivatives with respect to ``c`` odd:
the true corner is a stationary point even where the model is not exact (e.g. the blur is not
Gaussian). What breaks the symmetry is edge curvature (an even term, which the ``k_i`` absorb; odd,
cubic bending keeps the symmetry) and other edges inside the window, which :func:`half_window`
keeps out: the nearest other edge is a corner spacing away (``spacing * sin(angle)`` on a grid
sheared to ``angle``), the window's radius is 0.6 spacings, which leaves room for a blur of up to
a tenth of a spacing (3 sigma) at 80 degrees. A larger window averages more noise: 0.6 spacings
measured 0.85 times the error of 0.4 where noise dominates. The window is flat in the
middle (more pixels count than with a Gaussian) and smooth at its rim (a pixel's weight changes
continuously as the corner moves).

Uncertainty. With ``J`` the model's Jacobian, ``W`` the window weights and ``H = J^T W J``, the
covariance of the parameters is the weighted least-squares sandwich ``s_n^2 H^-1 (J^T W^2 J) H^-1``,
``s_n^2 = sum(w e^2) / (sum(w) - tr(H^-1 J^T W^2 J))`` the grey-level noise of the residuals ``e``
(it assumes white pixel noise; a renderer's aliasing and an imperfect model are not in it).

Every call is vectorised over corners: all patches share one size (the largest window), arrays are
``(N, P)`` residuals and ``(N, P, 9)`` Jacobians, solved with a batched ``np.linalg.solve``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcal.base.compiled import kernel

_saddle_kernel = kernel("tiltcal.images._saddle")

__all__ = [
    "CornerFit",
    "refine_corners",
    "half_window",
    "WINDOW_SPACING",
    "MAX_START_OFFSET_PX",
    "MIN_CONTRAST_TO_NOISE",
    "MAX_WINDOW_PX",
]

WINDOW_SPACING = 0.6  # the window's radius, in corner spacings (see half_window)
MAX_START_OFFSET_PX = 1.5  # how far the refined corner may move from the corner it started from
MIN_CONTRAST_TO_NOISE = 3.0  # a corner's half-contrast over its fit's residual noise, at least
MAX_WINDOW_PX = 200  # the largest window radius (a patch of 400 x 400 pixels per corner)
_MARGIN = 2  # extra pixels of the patch around the window, so that it can follow the corner
_MAX_ITER = 40
_STEP_TOL_PX = 1e-4
_N_PARAM = 9  # cx, cy, t1, t2, k1, k2, a, b, log s


@dataclass(frozen=True)
class CornerFit:
    """Refined corners and what the fit says about each.

    Attributes
    ----------
    xy : ndarray
        ``(N, 2)`` refined corners, px, OpenCV's convention (the origin at the centre of the top-left
        pixel); where ``ok`` is False, the input corner.
    covariance : ndarray
        ``(N, 2, 2)`` covariance of ``xy``, px^2, from the fit (residual noise and the Jacobian);
        NaN where ``ok`` is False.
    noise_gray : ndarray
        ``(N,)`` RMS grey-level residual of each patch's fit (in the input's units).
    blur_px : ndarray
        ``(N,)`` fitted edge blur, px: the Gaussian sigma of lens blur and pixel integration
        together (about ``sqrt(blur^2 + 1/12)`` for a Gaussian lens blur and square pixels).
    ok : ndarray
        ``(N,)`` bool: the fit converged, its window stayed inside the image, the corner within
        :data:`MAX_START_OFFSET_PX` of the start (rounded to a pixel), the two edges are distinct (at least 25 degrees
        apart), the blur is below a third of the window and the half-contrast ``b`` is at least
        ``MIN_CONTRAST_TO_NOISE`` times the residual noise. On real images the residual is mostly what
        the model misses (uneven light, JPEG): on OpenCV's samples it is 8-19 grey levels against a
        half-contrast of 80-110, and a threshold of 10 gave up on 10 % of those corners.
    """

    xy: np.ndarray
    covariance: np.ndarray
    noise_gray: np.ndarray
    blur_px: np.ndarray
    ok: np.ndarray


def half_window(corners_grid: np.ndarray) -> int:
    """The window radius for a board's corners: :data:`WINDOW_SPACING` times their smallest spacing.

    Parameters
    ----------
    corners_grid : ndarray
        ``(rows, cols, 2)`` the detected corners of one board, px, row by row.

    Returns
    -------
    int
        ``round(0.6 * spacing)`` clipped to 3-20 px, ``spacing`` the smallest distance between
        neighbouring corners: the window (and a blur of up to ``spacing / 10`` around it) never
        reaches another edge than the corner's two.
    """
    g = np.asarray(corners_grid, dtype=float)
    if g.ndim != 3 or g.shape[2] != 2 or min(g.shape[:2]) < 2:
        raise ValueError(f"corners_grid must be (rows, cols, 2) with at least 2 x 2 corners, got {g.shape}")
    spacing = min(np.linalg.norm(np.diff(g, axis=0), axis=2).min(), np.linalg.norm(np.diff(g, axis=1), axis=2).min())
    return int(np.clip(round(WINDOW_SPACING * spacing), 3, 20))


def _saddle(h: np.ndarray, k: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, ...]:
    """``g(h, k; r)`` of the module docstring and its derivatives ``dg/dh, dg/dk, dg/dr``, each (N, P), of ``h, k``
    (N, P) and ``r`` (N, 1): the compiled :mod:`tiltcal.images._saddle`.

    ``g = erf(h / sqrt 2) erf(k / sqrt 2) + (2 / pi) int_0^asin(r) exp(-(h^2 - 2 h k sin t + k^2) / (2 cos^2 t)) dt``
    (Plackett's identity, the integral by Gauss-Legendre as in Drezner and Wesolowsky 1990), ``dg/dh = 2 phi(h)
    erf((k - r h) / (sqrt 2 q))``, ``dg/dr = 2 / (pi q) exp(-(h^2 - 2 r h k + k^2) / (2 q^2))``, ``q = sqrt(1 - r^2)``.
    It replaces SciPy's Owen's T (``g = 1 - 4 (T(h, a_h) + T(k, a_k) + beta)``, Owen 1956, Eq. 2.1), its tests'
    reference, which took half of a detection's time.
    """
    h, k = np.ascontiguousarray(h, dtype=float), np.ascontiguousarray(k, dtype=float)
    out = tuple(np.empty_like(h) for _ in range(4))
    _saddle_kernel.saddle(h, k, np.ascontiguousarray(r, dtype=float).ravel(), *out)
    return out


def _geometry(p: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, ...]:
    """Signed distances ``d_1, d_2`` (N, P) of the pixels at ``(dx, dy)`` from the corner ``p[:, :2]``."""
    qx, qy = dx - p[:, :1], dy - p[:, 1:2]
    out = []
    for t, k in ((p[:, 2:3], p[:, 4:5]), (p[:, 3:4], p[:, 5:6])):
        c, s = np.cos(t), np.sin(t)
        along = -s * qx + c * qy  # e . q
        normal = c * qx + s * qy  # n . q
        out += [normal + 0.5 * k * along * along, normal, along, c, s]
    return tuple(out)


def _model(p: np.ndarray, dx: np.ndarray, dy: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The model's grey levels (N, P) at the pixels and, with ``jacobian``, its Jacobian (N, P, 9)."""
    d1, n1, e1, c1, s1, d2, n2, e2, c2, s2 = _geometry(p, dx, dy)
    sig = np.exp(p[:, 8:9])
    r = np.cos(p[:, 2:3] - p[:, 3:4])
    h, k = d1 / sig, d2 / sig
    g, gh, gk, gr = _saddle(h, k, r)
    a, b = p[:, 6:7], p[:, 7:8]
    value = a + b * g  # I(x) = a + b g(d_1 / s, d_2 / s; n_1 . n_2), the module docstring's model
    if not jacobian:
        return value, None
    mh, mk = b * gh / sig, b * gk / sig  # dM/dd_1, dM/dd_2
    k1, k2 = p[:, 4:5], p[:, 5:6]
    dr = b * gr * np.sin(p[:, 2:3] - p[:, 3:4])  # dM/dr * dr/dt_1; dr/dt_2 is its negative
    jac = np.empty(value.shape + (_N_PARAM,))
    # dd_i/dc = -n_i - k_i (e_i . q) e_i, with e_i = (-sin t_i, cos t_i)
    jac[..., 0] = mh * (-c1 + k1 * e1 * s1) + mk * (-c2 + k2 * e2 * s2)
    jac[..., 1] = mh * (-s1 - k1 * e1 * c1) + mk * (-s2 - k2 * e2 * c2)
    jac[..., 2] = mh * (e1 - k1 * e1 * n1) - dr  # dn/dt = e, de/dt = -n
    jac[..., 3] = mk * (e2 - k2 * e2 * n2) + dr
    jac[..., 4] = mh * 0.5 * e1 * e1
    jac[..., 5] = mk * 0.5 * e2 * e2
    jac[..., 6] = 1.0
    jac[..., 7] = g
    jac[..., 8] = -(mh * d1 + mk * d2)
    return value, jac


def _weights(p: np.ndarray, dx: np.ndarray, dy: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """The window ``(1 - |x - c|^6 / h^6)^2`` inside radius ``h``, 0 outside, (N, P)."""
    u = ((dx - p[:, :1]) ** 2 + (dy - p[:, 1:2]) ** 2) / radius[:, None] ** 2
    return np.where(u < 1.0, (1.0 - u**3) ** 2, 0.0)


def _weighted_gram(jac: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``sum_p w_p J_p J_p^T`` (N, K, K) of ``jac`` (N, P, K) and ``w`` (N, P): one batched product (a three-operand
    einsum is not one and took a third of the corner fit)."""
    return (jac * w[..., None]).transpose(0, 2, 1) @ jac


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``a x = b``: ``a`` (N, K, K) positive semi-definite, ``b`` (N, K) or (N, K, M).

    A tiny ridge keeps a flat patch's singular ``a`` solvable; a non-finite system is replaced by
    the identity (its corner then fails :attr:`CornerFit.ok`).
    """
    eye = np.eye(a.shape[1])
    rhs = b if b.ndim == 3 else b[..., None]
    bad = ~np.all(np.isfinite(a), axis=(1, 2)) | ~np.all(np.isfinite(rhs), axis=(1, 2))
    a = np.where(bad[:, None, None], eye, a)
    ridge = 1e-12 * np.trace(a, axis1=1, axis2=2)[:, None, None] + 1e-30
    x = np.linalg.solve(a + ridge * eye, np.where(bad[:, None, None], 0.0, rhs))
    return x if b.ndim == 3 else x[..., 0]


def _start(patch: np.ndarray, dx: np.ndarray, dy: np.ndarray, w: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Starting parameters (N, 9): the edges' bisector from a weighted quadratic fit, their angle by search.

    By symmetry the principal axes of the quadratic that best fits a corner are the bisectors of its
    edges; the angle between the edges is then picked from 10-170 degrees in steps of 20 (the blur 1 px, ``a, b``
    by linear least squares), each candidate scored with the product of two erf (the model for
    perpendicular edges).
    """
    from scipy.special import erf  # deferred: start-up time

    qx, qy = dx - xy[:, :1], dy - xy[:, 1:2]
    basis = np.stack([np.ones_like(qx), qx, qy, qx * qx, qx * qy, qy * qy], axis=2)
    coef = _solve(_weighted_gram(basis, w), np.einsum("npi,np->ni", basis, w * patch))
    bisector = 0.5 * np.arctan2(coef[:, 4], coef[:, 3] - coef[:, 5])
    best_cost = np.full(len(xy), np.inf)
    best = np.zeros((len(xy), _N_PARAM))
    for angle in np.radians(np.arange(10.0, 171.0, 20.0)):
        t1 = bisector + 0.5 * angle + 0.5 * np.pi  # normals of edges at bisector +- angle / 2
        t2 = bisector - 0.5 * angle + 0.5 * np.pi
        g = erf((np.cos(t1)[:, None] * qx + np.sin(t1)[:, None] * qy) / np.sqrt(2.0)) * erf(
            (np.cos(t2)[:, None] * qx + np.sin(t2)[:, None] * qy) / np.sqrt(2.0)
        )
        sw, sg, sgg = w.sum(1), (w * g).sum(1), (w * g * g).sum(1)
        si, sgi = (w * patch).sum(1), (w * g * patch).sum(1)
        det = sw * sgg - sg * sg
        det = np.where(np.abs(det) > 1e-12 * sw * sw, det, np.inf)
        b = (sw * sgi - sg * si) / det
        a = (si - b * sg) / sw
        cost = (w * (patch - a[:, None] - b[:, None] * g) ** 2).sum(1)
        better = cost < best_cost
        best_cost = np.where(better, cost, best_cost)
        best[better] = np.column_stack([xy, t1, t2, np.zeros((len(xy), 2)), a, b, np.zeros(len(xy))])[better]
    return best


def refine_corners(gray: np.ndarray, corners: np.ndarray, half_window_px: int | np.ndarray) -> CornerFit:
    """Refine checkerboard corners by fitting the blurred-saddle model of the module docstring.

    Parameters
    ----------
    gray : ndarray
        ``(H, W)`` grey image: 8- or 16-bit integers or floats (any scale); colour is refused.
    corners : ndarray
        ``(N, 2)`` starting corners, px (OpenCV's convention), within about 1 px of the truth, e.g.
        ``findChessboardCornersSB``'s or ``cornerSubPix``'s.
    half_window_px : int or ndarray
        The window's radius, px, one for all or ``(N,)`` (see :func:`half_window`); at least 2.

    Returns
    -------
    CornerFit
        The refined corners, their covariance, each fit's residual noise and blur, and ``ok``.

    Raises
    ------
    ValueError
        When ``gray`` is not a 2-D real image, ``corners`` not ``(N, 2)`` finite, or a window radius
        under 2 px.
    """
    img = np.asarray(gray)
    if img.ndim != 2 or not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
        raise ValueError(f"gray must be a 2-D grey image of integers or floats, got {img.dtype} {img.shape}")
    if img.size == 0:
        raise ValueError("gray is an empty image")
    start = np.asarray(corners, dtype=float)
    if start.ndim != 2 or start.shape[1] != 2:
        raise ValueError(f"corners must be (N, 2), got {start.shape}")
    if not np.all(np.isfinite(start)):
        raise ValueError("corners must be finite")
    n = len(start)
    radius = np.asarray(half_window_px, dtype=float)
    if radius.shape not in ((), (n,)):
        raise ValueError(f"half_window_px must be one number or one per corner ({n}), got {radius.shape}")
    radius = np.broadcast_to(radius, (n,)).copy()
    if np.any(~((radius >= 2) & (radius <= MAX_WINDOW_PX))):
        raise ValueError(f"half_window_px must be 2 to {MAX_WINDOW_PX} px")
    if n == 0:
        empty = np.zeros((0,))
        return CornerFit(np.zeros((0, 2)), np.zeros((0, 2, 2)), empty, empty, np.zeros(0, dtype=bool))

    # one patch for all: the disc of the largest window plus a margin for the corner to move in
    half = int(np.ceil(radius.max())) + _MARGIN
    oy, ox = np.mgrid[-half : half + 1, -half : half + 1]
    disc = ox**2 + oy**2 <= half**2
    centre = np.round(start).astype(int)
    px, py = centre[:, :1] + ox[disc], centre[:, 1:] + oy[disc]
    inside = (centre[:, 0] - half >= 0) & (centre[:, 1] - half >= 0)
    inside &= (centre[:, 0] + half < img.shape[1]) & (centre[:, 1] + half < img.shape[0])
    patch = img[np.clip(py, 0, img.shape[0] - 1), np.clip(px, 0, img.shape[1] - 1)].astype(float)
    finite = np.all(np.isfinite(patch), axis=1)
    patch = np.where(finite[:, None], patch, 0.0)
    # pixel coordinates relative to the starting corner keep the numbers small
    dx, dy = px - start[:, :1], py - start[:, 1:]

    with np.errstate(all="ignore"):  # a flat patch's fit wanders off; it is flagged, not fatal
        return _fit(patch, dx, dy, radius, start, centre, inside & finite)


def _fit(patch, dx, dy, radius, start, centre, usable) -> CornerFit:
    """Levenberg-Marquardt on all patches at once: :func:`refine_corners` past the checks of its input.

    ``patch, dx, dy`` (N, P) grey levels and pixel offsets from ``start`` (N, 2); ``radius`` (N,)
    windows; ``centre`` (N, 2) the rounded starts the patches are centred on; ``usable`` (N,) the
    patches inside the image and finite.
    """
    n = len(start)
    p = _start(patch, dx, dy, _weights(np.zeros((n, 2)), dx, dy, radius), np.zeros((n, 2)))
    lam = np.full(n, 1e-3)
    done = np.zeros(n, dtype=bool)
    value, jac = _model(p, dx, dy, jacobian=True)
    for _ in range(_MAX_ITER):
        # only the corners still moving: a corner once done is never changed again (each row is its own fit)
        a = np.flatnonzero(~done)
        pa, la, da_x, da_y, patch_a = p[a], lam[a], dx[a], dy[a], patch[a]
        w = _weights(pa, da_x, da_y, radius[a])
        res = patch_a - value[a]
        cost = (w * res * res).sum(1)
        hess = _weighted_gram(jac[a], w)
        grad = np.einsum("npi,np->ni", jac[a], w * res)
        diag = np.einsum("nii->ni", hess)
        step = _solve(hess + (la[:, None] * diag)[:, :, None] * np.eye(_N_PARAM), grad)
        trial = pa + step
        trial_value, trial_jac = _model(trial, da_x, da_y, jacobian=True)
        trial_cost = (w * (patch_a - trial_value) ** 2).sum(1)
        accept = np.isfinite(trial_cost) & (trial_cost <= cost)
        small = np.all(np.abs(step[:, :2]) < _STEP_TOL_PX, axis=1)
        done[a] = small & (trial_cost <= cost * (1 + 1e-12))
        take = a[accept]
        p[take], value[take], jac[take] = trial[accept], trial_value[accept], trial_jac[accept]
        lam[a] = np.where(accept, la / 3.0, np.minimum(la * 4.0, 1e8))
        if done.all():
            break

    # the covariance of the weighted least squares (sandwich) and the residual noise
    w = _weights(p, dx, dy, radius)
    res = patch - value
    hess = _weighted_gram(jac, w)
    meat = _weighted_gram(jac, w * w)
    inv = _solve(hess, np.broadcast_to(np.eye(_N_PARAM), hess.shape))
    cov_p = inv @ meat @ inv
    dof = w.sum(1) - np.einsum("nij,nji->n", inv, meat)
    noise2 = (w * res * res).sum(1) / np.maximum(dof, 1.0)
    cov = noise2[:, None, None] * cov_p[:, :2, :2]
    noise = np.sqrt(noise2)
    blur = np.exp(p[:, 8])
    xy = start + p[:, :2]

    ok = done & usable & np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(cov), axis=(1, 2))
    ok &= np.max(np.abs(xy - centre), axis=1) <= MAX_START_OFFSET_PX
    ok &= np.abs(np.cos(p[:, 2] - p[:, 3])) < np.cos(np.radians(25.0))
    ok &= (blur > 0.05) & (blur < radius / 3.0)
    ok &= np.abs(p[:, 7]) > MIN_CONTRAST_TO_NOISE * noise
    ok &= np.abs(p[:, 7]) > 1e-3 * np.maximum(np.abs(p[:, 6]), 1.0)  # a flat patch fits exactly: no contrast, no corner
    return CornerFit(
        xy=np.where(ok[:, None], xy, start),
        covariance=np.where(ok[:, None, None], cov, np.nan),
        noise_gray=noise,
        blur_px=blur,
        ok=ok,
    )

