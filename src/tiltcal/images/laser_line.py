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

The smoothing ``sigma_px`` follows the line's width unless given: the scale at which the line's
scale-normalised curvature peaks (:func:`_line_scale`), the profile's std for a Gaussian line, more for
a flat (saturated) top, which keeps the smoothed profile a single maximum (Steger's
``sigma >= half-width / sqrt(3)`` for a bar) and its centre where the two flanks balance.

A point is kept where the curvature across the line stands out of the noise (``min_snr``), is a
fair part of the line's (``min_relative_strength``: not where the line fades), and dominates the
curvature along it (not a speckle grain on the line's convex flank), its grey changing slowly along
the line (``ALONG_SLOPE``: not the line's end, at a gap); and at least ``2.5 sigma_px``
from the border, nearer which the mirrored image moves a slanted line's centre (0.1 px at
``1.5 sigma_px``, 0.005 px at ``2.5 sigma_px``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tiltcal.base.errors import InputError
from tiltcal.base.files import check_input_file
from tiltcal.images.image_files import read_image

__all__ = ["LaserLine", "detect_laser_line", "laser_view_label", "detect_laser_images"]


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
    noise_gray : float
        The estimated std of the image noise, grey.
    """

    uv: np.ndarray
    sigma_px: np.ndarray
    strength: np.ndarray
    saturated: np.ndarray
    smoothing_px: float
    noise_gray: float

    def __len__(self) -> int:
        return len(self.uv)


def _noise_std(img: np.ndarray, floor: float) -> float:
    """The std of white noise in ``img`` (grey), at least ``floor``.

    The median absolute response of the kernel ``[[1, -2, 1], [-2, 4, -2], [1, -2, 1]]`` (norm 6),
    which cancels smooth shading; the median ignores the line, a small part of the image.
    """
    from scipy.ndimage import convolve  # deferred: start-up time

    kernel = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])
    r = convolve(img, kernel, mode="reflect")
    return max(float(np.median(np.abs(r))) / (0.6745 * 6.0), floor)


def _derivatives(img: np.ndarray, s: float, orders=((0, 1), (1, 0), (0, 2), (1, 1), (2, 0))) -> list[np.ndarray]:
    """Derivatives ``(H, W)`` of ``img`` smoothed by a Gaussian of std ``s`` px, mirrored at the border.

    ``orders`` are ``(along v, along u)``: by default ``Lu, Lv, Luu, Luv, Lvv``. The sampled Gaussian,
    normalised, and its derivatives, to ``4 s`` (``scipy.ndimage.gaussian_filter``'s kernels, to 1e-14;
    OpenCV's separable filter is twice as fast).
    """
    import cv2  # deferred: start-up time

    x = np.arange(-int(4.0 * s + 0.5), int(4.0 * s + 0.5) + 1.0)
    g = np.exp(-0.5 * (x / s) ** 2)
    g /= g.sum()
    kernels = (g, x / s**2 * g, (x**2 / s**4 - 1.0 / s**2) * g)  # correlation kernels: G(-x), G'(-x), G''(-x)
    return [cv2.sepFilter2D(img, cv2.CV_64F, kernels[ou], kernels[ov], borderType=cv2.BORDER_REFLECT)
            for ov, ou in orders]


def _derivatives_at(padded: np.ndarray, pad: int, uv: np.ndarray, s: float):
    """``Lu, Lv, Luu, Luv, Lvv`` ``(M,)`` at sub-pixel points ``uv`` (M, 2), each within 1.5 px of the image.

    The Gaussian's derivatives at the point's offsets summed over the ``(2 r + 2)^2`` pixels around it,
    ``r = ceil(4 s)``; ``padded`` is the image mirrored by ``pad >= r + 2`` px.
    """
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
    return at(0, 1), at(1, 0), at(0, 2), at(1, 1), at(2, 0)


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


# the smoothings tried by the scale selection, px (2^(k/2) from 1 to 8)
SCALES_PX = tuple(2.0 ** (k / 2) for k in range(7))


def _line_scale(img: np.ndarray, noise: float, min_snr: float) -> float:
    """The smoothing (px) at which the line's scale-normalised curvature ``s^1.5 (-lambda)`` peaks.

    For a Gaussian profile of std ``w`` that is ``s = w`` (Lindeberg's ridge strength, gamma = 3/4);
    a flat (saturated) top moves it up with the top's width. The statistic at each scale is the
    median of the ``K`` strongest pixels, ``K`` the number of ridge pixels at 2 px (about the line's
    length: the median is then the line's typical curvature, which speckle barely moves), less three
    times the noise's; the peak is refined by a parabola in ``log s``. 2 px without a line.
    """
    lu, lv, luu, luv, lvv = _derivatives(img, 2.0)
    lam, nu, nv = _ridge(luu, luv, lvv)
    t = -(nu * lu + nv * lv) / np.where(lam < 0, lam, 1.0)
    count = int(np.count_nonzero((lam < -min_snr * _curvature_noise(noise, 2.0)) & (np.abs(t) <= 0.5)))
    if count == 0:
        return 2.0
    k = min(max(count, 16), img.size)
    values = []
    for s in SCALES_PX:
        luu, luv, lvv = _derivatives(img, s, ((0, 2), (1, 1), (2, 0)))
        strength = (np.hypot(0.5 * (luu - lvv), luv) - 0.5 * (luu + lvv)).ravel()  # -lambda
        values.append(s**1.5 * (np.median(np.partition(strength, -k)[-k:]) - 3.0 * _curvature_noise(noise, s)))
    i = int(np.argmax(values))
    if 0 < i < len(values) - 1:  # the parabola through the peak and its neighbours, in log2 s (steps of 1/2)
        a, b, c = values[i - 1 : i + 2]
        return float(2.0 ** ((i + 0.5 * (a - c) / (a - 2 * b + c)) / 2)) if a - 2 * b + c < 0 else SCALES_PX[i]
    return float(SCALES_PX[i])


def _curvature_noise(noise: float, s: float) -> float:
    """The std of a second derivative ``L_nn`` of white noise of std ``noise`` smoothed by ``s``.

    ``noise sqrt(3 / (16 pi)) / s^3``.
    """
    return noise * np.sqrt(3.0 / (16.0 * np.pi)) / s**3


# a point's grey may change along the line by at most this times the curvature across it times sigma
# (a line's end, its bright part smoothed into a gap, has |t . g| / (-lambda) of 1.4-3.7 px, the line
# with speckle 0.2 up to 1.0 px, 99 % below 0.8 px: at sigma 1.85 px)
ALONG_SLOPE = 0.6

# Newton steps at the sub-pixel point after the first at the pixel (converged to 1e-4 px after 2)
NEWTON_STEPS = 3


def detect_laser_line(
    gray: np.ndarray,
    *,
    sigma_px: float | None = None,
    min_snr: float = 8.0,
    min_relative_strength: float = 0.25,
    saturation_level: float | None = None,
) -> LaserLine:
    """The sub-pixel centre points of a bright laser line (Steger's ridge detector, see the module docstring).

    Parameters
    ----------
    gray : numpy.ndarray
        ``(H, W)`` grey image: uint8, uint16 or float.
    sigma_px : float, optional
        The Gaussian smoothing (px); default from the line's width (:func:`_line_scale`, 1-8 px: the
        profile's std for a Gaussian line).
    min_snr : float
        A point's curvature ``-lambda`` must exceed ``min_snr`` times its std on pure image noise
        (the noise estimated from the image).
    min_relative_strength : float
        ... and ``min_relative_strength`` times the line's typical curvature (the 90th percentile of
        the points'): no points where the line fades (its ends, a gap's edges).
    saturation_level : float, optional
        The grey at which the sensor clips; default the dtype's maximum for integer images, none for float.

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
    levels = np.diff(np.unique(img))
    noise = _noise_std(img, (levels.min() if levels.size else 1.0) / np.sqrt(12.0))  # at least the quantisation's
    s = _line_scale(img, noise, min_snr) if sigma_px is None else float(sigma_px)
    d = _derivatives(img, s)
    lam, nu, nv = _ridge(d[2], d[3], d[4])
    column = np.abs(nv) >= np.abs(nu)  # the line runs more along the rows: its crossing with the pixel's column
    slope = lam * np.where(column, nv, nu)
    step = -(nu * d[0] + nv * d[1]) / np.where(lam < 0, slope, 1.0)
    cand = (lam < -min_snr * _curvature_noise(noise, s)) & (np.abs(step) <= 1.0)
    if cand.any():  # the line's part of the candidates (refining the faint ones would be slow and vain)
        cand &= lam <= 0.5 * min_relative_strength * np.percentile(lam[cand], 0.1)
    v, u = np.nonzero(cand)
    if len(u) == 0:
        return _empty(s, noise)
    col = column[v, u]
    pixel = np.column_stack([u, v]).astype(float)
    uv = pixel + np.column_stack([np.where(col, 0.0, step[v, u]), np.where(col, step[v, u], 0.0)])
    pad = int(np.ceil(4.0 * s)) + 2  # the window of _derivatives_at at a point within 1.5 px of the image
    padded = np.pad(img, pad, mode="symmetric")
    h, w = img.shape
    for _ in range(NEWTON_STEPS):
        uv = np.clip(uv, pixel - 1.5, pixel + 1.5)  # a point that runs away is dropped below
        lu, lv, luu, luv, lvv = _derivatives_at(padded, pad, uv, s)
        lam_p, nu_p, nv_p = _ridge(luu, luv, lvv)
        across = np.where(col, nv_p, nu_p)  # the normal's part along the pixel's column (row)
        ok = (lam_p < 0) & (np.abs(across) >= 0.5)
        dstep = -(nu_p * lu + nv_p * lv) / np.where(ok, lam_p * across, 1.0)
        uv = uv + np.column_stack([np.where(col, 0.0, dstep), np.where(col, dstep, 0.0)]) * ok[:, None]
    offset = np.where(col, uv[:, 1] - pixel[:, 1], uv[:, 0] - pixel[:, 0])
    keep = ok & (offset >= -0.5) & (offset < 0.5) & (lam_p < -min_snr * _curvature_noise(noise, s))
    keep &= np.abs(luu + lvv - lam_p) <= -lam_p  # a line, not a line's convex flank crossed by a speckle grain
    keep &= np.abs(nu_p * lv - nv_p * lu) <= -ALONG_SLOPE * s * lam_p  # not a line's end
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
        from scipy.ndimage import binary_dilation  # deferred: start-up time

        near = binary_dilation(img >= saturation_level, np.ones((3, 3), bool))
        saturated = near[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
    return LaserLine(uv, sigma, strength, saturated, s, noise)


def _one_per_place(uv: np.ndarray, strength: np.ndarray, radius: float = 0.5):
    """Drop each point within ``radius`` px of a stronger one (a column's and a row's crossing near 45 deg)."""
    from scipy.spatial import cKDTree  # deferred: start-up time

    pairs = cKDTree(uv).query_pairs(radius, output_type="ndarray")
    weaker = np.where(strength[pairs[:, 0]] < strength[pairs[:, 1]], pairs[:, 0], pairs[:, 1])
    keep = np.ones(len(uv), bool)
    keep[weaker] = False
    order = np.lexsort((uv[keep, 1], uv[keep, 0]))
    return uv[keep][order], strength[keep][order]


def _empty(s: float, noise: float) -> LaserLine:
    return LaserLine(np.empty((0, 2)), np.empty(0), np.empty(0), np.empty(0, bool), s, noise)


def laser_view_label(path) -> str:
    """The calibration view of a laser image: its file name without the extension and a ``.laser`` before it.

    ``pose03.laser.png`` and ``pose03.png`` are both view ``pose03`` (the board image of the same pose).
    """
    stem = Path(path).stem
    return stem[: -len(".laser")] if stem.endswith(".laser") and len(stem) > len(".laser") else stem


def detect_laser_images(paths) -> list[tuple[str, str, LaserLine]]:
    """``(path, view label, LaserLine)`` of each image file (:func:`laser_view_label`, :func:`detect_laser_line`).

    Images are read as stored (16-bit kept; colour turned grey). Raises :class:`~tiltcal.base.errors.InputError`
    naming the file: not a file, not an image, or a second image of the same view.
    """
    import cv2  # deferred: start-up time

    seen: dict[str, str] = {}
    out = []
    for path in paths:
        label = laser_view_label(path)
        if label in seen:
            raise InputError(f"{path}: a second image of view {label!r} (the first: {seen[label]})")
        seen[label] = str(path)
        check_input_file(path)
        img = read_image(path, unchanged=True)
        if img is None or img.size == 0:
            raise InputError(f"{path}: cannot read the image")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        try:
            out.append((str(path), label, detect_laser_line(img)))
        except ValueError as exc:
            raise InputError(f"{path}: {exc}") from None
    return out
