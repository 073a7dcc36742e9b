"""The sub-pixel centre of a laser line in an image (Steger's ridge detector).

:func:`detect_laser_line` finds the centre of a bright line as the ridge of the image smoothed by a
Gaussian (Steger 1998): at each pixel the Hessian ``H`` of the smoothed image gives the line's normal
``n`` (the eigenvector of its most negative eigenvalue ``lambda``) and the gradient ``g`` the offset
to the centre. A ridge is chosen over a Gaussian fit along the normal because it needs no profile
model: a flat (saturated) top, speckle and a skewed profile change the curvature, not the place where
the derivative across the line vanishes, and one set of separable filters serves the whole image.

The centre is found where the ridge crosses each column (a line more horizontal than vertical at that
pixel) or each row (more vertical), so each position along the line gives one point: the Newton step
along the column, ``dv = -(n . g) / (lambda n_v)``, repeated with the derivatives evaluated at the
sub-pixel point (the Gaussian's derivatives summed over the pixels around it, exactly, not
interpolated), and the pixel whose half-open interval ``[v - 0.5, v + 0.5)`` holds the crossing keeps it.

The smoothing ``sigma_px`` follows the line's width unless given: for a Gaussian profile of std ``w``
smoothed by ``s``, ``(L - background) / -L_nn = w^2 + s^2`` at the centre, measured on the strongest
ridge pixels, and ``sigma_px = max(w, 1)``; a flat top widens ``w`` so that the smoothed profile keeps
a single maximum (Steger's ``sigma >= half-width / sqrt(3)`` for a bar).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LaserLine", "detect_laser_line"]


@dataclass(frozen=True)
class LaserLine:
    """The detected centre points of a laser line.

    Attributes
    ----------
    uv : numpy.ndarray
        ``(M, 2)`` sub-pixel centres ``(u, v)``, pixels (OpenCV origin: pixel centres at integers); a
        point on a column has an integer ``u``, on a row an integer ``v``.
    sigma_px : numpy.ndarray
        ``(M,)`` one-sigma of each centre across the line from the image noise (px): the noise of the
        derivative across the line over the curvature, ``sigma_noise / (sqrt(8 pi) s^2 |lambda|)``.
        Speckle, correlated along the line, is not in it.
    strength : numpy.ndarray
        ``(M,)`` the ridge's curvature ``-lambda`` at the point, grey per px^2.
    saturated : numpy.ndarray
        ``(M,)`` bool: a pixel at the saturation level lies within 1 px of the point.
    smoothing_px : float
        The Gaussian ``sigma`` used, px.
    noise_grey : float
        The estimated std of the image noise, grey.
    """

    uv: np.ndarray
    sigma_px: np.ndarray
    strength: np.ndarray
    saturated: np.ndarray
    smoothing_px: float
    noise_grey: float

    def __len__(self) -> int:
        return len(self.uv)


def _noise_std(img: np.ndarray, floor: float) -> float:
    """The std of white noise in ``img`` (grey): the median absolute response of a Laplacian-of-Laplacian kernel.

    The kernel ``[[1, -2, 1], [-2, 4, -2], [1, -2, 1]]`` (norm 6) cancels smooth shading; the median
    ignores the line, a small part of the image.
    """
    from scipy.ndimage import convolve

    kernel = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])
    r = convolve(img, kernel, mode="reflect")
    return max(float(np.median(np.abs(r))) / (0.6745 * 6.0), floor)


def _hessian(img: np.ndarray, s: float):
    """The smoothed image and its derivatives at every pixel, each ``(H, W)``: ``L, Lu, Lv, Luu, Luv, Lvv``."""
    from scipy.ndimage import gaussian_filter

    orders = ((0, 0), (0, 1), (1, 0), (0, 2), (1, 1), (2, 0))  # (along v, along u)
    return [gaussian_filter(img, s, order=o, mode="reflect", truncate=4.0) for o in orders]


def _derivatives_at(padded: np.ndarray, pad: int, uv: np.ndarray, s: float):
    """``L, Lu, Lv, Luu, Luv, Lvv`` ``(M,)`` at sub-pixel points ``uv`` (M, 2): the Gaussian's derivatives
    summed over the ``(2 r + 1)^2`` pixels around each point (``padded`` the image padded by ``pad >= r + 1``)."""
    r = int(np.ceil(4.0 * s))
    base = np.floor(uv).astype(np.int64)
    k = np.arange(-r, r + 2)
    du = base[:, 0, None] + k - uv[:, 0, None]  # (M, K): pixel minus point
    dv = base[:, 1, None] + k - uv[:, 1, None]

    def kernels(d):  # G, dG/dx, d2G/dx2 at the point's offsets, x = point - pixel = -d
        g = np.exp(-0.5 * (d / s) ** 2) / (np.sqrt(2.0 * np.pi) * s)
        return g, d / s**2 * g, (d**2 / s**4 - 1.0 / s**2) * g

    gu, gv = kernels(du), kernels(dv)
    rows = base[:, 1, None] + k + pad
    cols = base[:, 0, None] + k + pad
    patch = padded[rows[:, :, None], cols[:, None, :]]  # (M, K, K): [v, u]
    at = lambda a, b: np.einsum("mij,mi,mj->m", patch, gv[a], gu[b])  # noqa: E731
    return at(0, 0), at(0, 1), at(1, 0), at(0, 2), at(1, 1), at(2, 0)


def _ridge(luu, luv, lvv):
    """The most negative eigenvalue ``lambda`` of the Hessian and its unit eigenvector ``(n_u, n_v)``."""
    half = 0.5 * (luu - lvv)
    root = np.hypot(half, luv)
    lam = 0.5 * (luu + lvv) - root
    # eigenvector of [[luu, luv], [luv, lvv]] for lam: (luv, lam - luu) or (lam - lvv, luv), the better conditioned
    a = np.where(half >= 0, luv, lam - lvv)
    b = np.where(half >= 0, lam - luu, luv)
    norm = np.hypot(a, b)
    degenerate = norm == 0
    nu = np.where(degenerate, 1.0, a / np.where(degenerate, 1.0, norm))
    nv = np.where(degenerate, 0.0, b / np.where(degenerate, 1.0, norm))
    return lam, nu, nv


def _line_width(img: np.ndarray, background: float, s: float, threshold: float) -> float | None:
    """The std ``w`` (px) of the line's profile, from ``(L - background) / -lambda = w^2 + s^2`` at its
    strongest ridge pixels smoothed by ``s`` (None: no ridge above ``threshold``)."""
    d = _hessian(img, s)
    lam, nu, nv = _ridge(d[3], d[4], d[5])
    offset = -(nu * d[1] + nv * d[2]) / np.where(lam < 0, lam, -1.0)
    centre = (lam < -threshold) & (np.abs(offset) < 0.5)
    if not centre.any():
        return None
    strong = centre & (lam <= np.percentile(lam[centre], 50))
    w2 = np.median((d[0][strong] - background) / -lam[strong]) - s**2
    return float(np.sqrt(max(w2, 0.0)))


def detect_laser_line(
    gray: np.ndarray,
    *,
    sigma_px: float | None = None,
    min_snr: float = 8.0,
    min_relative_strength: float = 0.25,
    saturation_level: float | None = None,
    iterations: int = 3,
) -> LaserLine:
    """The sub-pixel centre points of a bright laser line (Steger's ridge detector, see the module docstring).

    Parameters
    ----------
    gray : numpy.ndarray
        ``(H, W)`` grey image: uint8, uint16 or float.
    sigma_px : float, optional
        The Gaussian smoothing (px); default from the line's width (its profile's std, at least 1 px).
    min_snr : float
        A point's curvature ``-lambda`` must exceed ``min_snr`` times its std on pure image noise
        (the noise estimated from the image).
    min_relative_strength : float
        ... and ``min_relative_strength`` times the line's typical curvature (the 90th percentile of
        the points'): no points where the line fades (its ends, a gap's edges).
    saturation_level : float, optional
        The grey at which the sensor clips; default the dtype's maximum for integer images, none for float.
    iterations : int
        Newton steps at the sub-pixel point after the first at the pixel.

    Returns
    -------
    LaserLine
        ``M`` points, possibly none (an image without a line).

    Raises
    ------
    ValueError
        ``gray`` is not a 2-D real array, is empty, or holds non-finite values.
    """
    arr = np.asarray(gray)
    if arr.ndim != 2:
        raise ValueError(f"a laser-line image must be a 2-D grey array, not of shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"the laser-line image is empty (shape {arr.shape})")
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)) or arr.dtype == bool:
        raise ValueError(f"a laser-line image must hold integer or float grey levels, not {arr.dtype}")
    img = arr.astype(np.float64)
    if not np.isfinite(img).all():
        raise ValueError("the laser-line image holds NaN or infinite values")
    integer = np.issubdtype(arr.dtype, np.integer)
    if saturation_level is None and integer:
        saturation_level = float(np.iinfo(arr.dtype).max)
    span = float(img.max() - img.min())
    noise = _noise_std(img, 0.3 if integer else 1e-4 * span)
    background = float(np.median(img))
    lam_noise = lambda s: noise * np.sqrt(3.0 / (16.0 * np.pi)) / s**3  # noqa: E731  std of L_nn on white noise

    s = sigma_px
    if s is None:
        s = 2.0
        for _ in range(2):  # the width at a smoothing near it
            w = _line_width(img, background, s, min_snr * lam_noise(s))
            if w is None:
                break
            s, last = max(w, 1.0), s
            if abs(s - last) < 0.1 * last:
                break
    s = float(s)
    d = _hessian(img, s)
    lam, nu, nv = _ridge(d[3], d[4], d[5])
    column = np.abs(nv) >= np.abs(nu)  # the line runs more along the rows: its crossing with the pixel's column
    slope = lam * np.where(column, nv, nu)
    step = -(nu * d[1] + nv * d[2]) / np.where(lam < 0, slope, 1.0)
    cand = (lam < -min_snr * lam_noise(s)) & (np.abs(step) <= 1.0)
    v, u = np.nonzero(cand)
    if len(u) == 0:
        return _empty(s, noise)
    col = column[v, u]
    pixel = np.column_stack([u, v]).astype(float)
    uv = pixel + np.column_stack([np.where(col, 0.0, step[v, u]), np.where(col, step[v, u], 0.0)])
    pad = int(np.ceil(4.0 * s)) + 2
    padded = np.pad(img, pad, mode="symmetric")
    h, w = img.shape
    for _ in range(iterations):
        uv = np.clip(uv, pixel - 1.5, pixel + 1.5)  # a point that runs away is dropped below
        _, lu, lv, luu, luv, lvv = _derivatives_at(padded, pad, uv, s)
        lam_p, nu_p, nv_p = _ridge(luu, luv, lvv)
        across = np.where(col, nv_p, nu_p)  # the normal's part along the pixel's column (row)
        ok = (lam_p < 0) & (np.abs(across) >= 0.5)
        dstep = -(nu_p * lu + nv_p * lv) / np.where(ok, lam_p * across, 1.0)
        uv = uv + np.column_stack([np.where(col, 0.0, dstep), np.where(col, dstep, 0.0)]) * ok[:, None]
    offset = np.where(col, uv[:, 1] - pixel[:, 1], uv[:, 0] - pixel[:, 0])
    keep = ok & (offset >= -0.5) & (offset < 0.5) & (lam_p < -min_snr * lam_noise(s))
    keep &= np.abs(luu + lvv - lam_p) <= -lam_p  # a line, not a line's convex flank crossed by a speckle grain
    margin = 2.5 * s  # nearer the border the mirrored image moves a slanted line's centre (0.1 px at 1.5 s)
    keep &= (uv[:, 0] >= margin) & (uv[:, 0] <= w - 1 - margin) & (uv[:, 1] >= margin) & (uv[:, 1] <= h - 1 - margin)
    uv, strength = uv[keep], -lam_p[keep]
    if len(uv) == 0:
        return _empty(s, noise)
    keep = strength >= min_relative_strength * np.percentile(strength, 90)
    uv, strength = _one_per_place(uv[keep], strength[keep])
    sigma = noise / (np.sqrt(8.0 * np.pi) * s**2 * strength)
    if saturation_level is None:
        saturated = np.zeros(len(uv), bool)
    else:
        from scipy.ndimage import binary_dilation

        near = binary_dilation(img >= saturation_level, np.ones((3, 3), bool))
        saturated = near[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
    return LaserLine(uv, sigma, strength, saturated, s, noise)


def _one_per_place(uv: np.ndarray, strength: np.ndarray, radius: float = 0.5):
    """Drop each point within ``radius`` px of a stronger one (a column's and a row's crossing near 45 deg)."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(uv).query_pairs(radius, output_type="ndarray")
    weaker = np.where(strength[pairs[:, 0]] < strength[pairs[:, 1]], pairs[:, 0], pairs[:, 1])
    keep = np.ones(len(uv), bool)
    keep[weaker] = False
    order = np.lexsort((uv[keep, 1], uv[keep, 0]))
    return uv[keep][order], strength[keep][order]


def _empty(s: float, noise: float) -> LaserLine:
    return LaserLine(np.empty((0, 2)), np.empty(0), np.empty(0), np.empty(0, bool), s, noise)
