"""The tilt's mirror minima: the global minimum, and whether the tilt's direction is determined (docs/model.md s. 8).

To first order a sensor tilt ``tau`` about one axis is a turn of the camera frame by ``tau`` and a shift of
the principal point by ``f tan(tau)`` (a tilt is a homography of the frontal image); the distortion, which
is centred on ``(u0, v0)``, is what tells ``tau`` from ``-tau``. Where it does so weakly the cost has two
minima, mirror images: the tilt about one axis flipped, the centre moved by ``2 f tan(tau)`` and the frame
turned back by ``2 tau``. On the wide-angle dash camera of ``tests/data/udacity_dashcam`` (k2+tangential+tilt)
they lie 177 px apart, their RMS 0.0012 px apart, and a fit from the closed form lands in either.

:func:`mirror_fits` refits from each mirror image of a fit: per axis whose tilt is ``MIRROR_SIGMAS``
sigmas from 0 (nearer, the two images are one basin), the tilt flipped and the centre moved by ``2 f tan``
of it (``v0 + 2 f tan(rho)``, ``u0 - 2 f tan(sigma)``: the frontal image's centre kept; without distortion the
mirror then fits to 0.01 px where the other sign leaves 5-6 px), the poses first refitted alone (the
frame's turn), then everything. :func:`mirror_ambiguity` says when the lowest
two are within the noise (``MIRROR_CHI2``, the 95 % point of a chi-square with one degree of freedom: the
data cannot choose between them): their difference then widens every sigma as a bias term ``w d d^T``, ``w`` the
other minimum's share of the likelihood (:func:`mirror_weight`): the expected square of the error of picking the
lowest when either may hold (carried whole, ``d d^T`` made the sigmas of ``k2+tangential+tilt`` on a frontal
lens, whose truth lies between the two, 1.6 times the scatter).
A tilt prior is judged against the nearest of the minima within the noise (:func:`nearest_minimum`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tiltcal.solve.refine import Refinement, refine

__all__ = [
    "MIRROR_SIGMAS", "MIRROR_CHI2", "fit_cost", "mirror_starts", "mirror_fits", "mirror_ambiguity", "mirror_weight",
    "nearest_minimum",
]

MIRROR_SIGMAS = 2.0
MIRROR_CHI2 = 3.84  # a cost difference below this many noise variances: the data cannot choose
SAME_TILT_RAD = 1e-6  # two fits whose tilts differ by less are one minimum
SEARCH_FTOL = 1e-3  # noise variances: far below MIRROR_CHI2 (the lowest is refitted to the default's)


def fit_cost(ref: Refinement) -> float:
    """The sum of squares of a usable fit; infinite for one that did not converge."""
    rss = float(np.sum(ref.residuals_px**2))
    return rss if ref.converged and np.isfinite(rss) else np.inf


def mirror_starts(ref: Refinement) -> list:
    """The mirror images of a fit's intrinsics (module docstring): one per axis, each an ``Intrinsics``."""
    intr = ref.intrinsics
    names = ref.model.parameter_names
    sigma = ref.intrinsic_sigma
    sx, sy = intr.pixel_size_mm
    starts = []
    # rho turns about the sensor's x axis: the frontal image's centre is at v0 + f tan(rho); sigma about its y axis:
    # at u0 - f tan(sigma) (R = Ry(sigma) Rx(rho)); the mirror keeps that centre with the tilt flipped
    for axis, centre, pitch, side in (("rho", 1, sy, 1.0), ("sigma", 0, sx, -1.0)):
        tau = intr.rho if axis == "rho" else intr.sigma
        s = sigma[names.index(axis)]
        if not (np.isfinite(s) and abs(tau) > MIRROR_SIGMAS * s):
            continue
        cod = list(intr.cod_px)
        cod[centre] += side * 2.0 * intr.focal_length_mm * np.tan(tau) / pitch
        starts.append(replace(intr, cod_px=(cod[0], cod[1]), **{axis: -tau}))
    return starts


def mirror_fits(ref: Refinement, pw, pix, view) -> list[Refinement]:
    """The converged fits of ``ref``'s model from each of :func:`mirror_starts` on the points ``(pw, pix, view)``."""
    out = []
    hold = np.zeros(ref.model.n_parameters, bool)
    for start in mirror_starts(ref):
        poses = refine(pw, pix, view, start, ref.poses, free_intrinsics=hold, model=ref.model, ftol=SEARCH_FTOL).poses
        fit = refine(pw, pix, view, start, poses, model=ref.model, prior=ref.prior, ftol=SEARCH_FTOL)
        if np.isfinite(fit_cost(fit)):
            out.append(fit)
    return out


def mirror_ambiguity(best: Refinement, others: list[Refinement], inflation: float = 1.0) -> Refinement | None:
    """The other minimum within the noise of ``best``, or None: its tilt ``MIRROR_SIGMAS`` sigmas away and its cost
    within ``MIRROR_CHI2`` noise variances times ``inflation`` (errors correlated within views make a cost
    difference that much less telling: the view noise's widening of the tilt, :mod:`tiltcal.solve.view_noise`)."""
    s2 = best.parameter_covariance.noise_variance * max(inflation, 1.0)
    names = best.model.parameter_names
    tilt = list(best.model.tilt_idxs)
    x = best.intrinsics.vector(names)
    sigma = best.intrinsic_sigma
    for other in sorted(others, key=fit_cost):
        gap = np.abs(other.intrinsics.vector(names)[tilt] - x[tilt])
        apart = (gap > MIRROR_SIGMAS * sigma[tilt]) & (gap > SAME_TILT_RAD)  # noise-free: rounding is one minimum
        if apart.any() and (fit_cost(other) - fit_cost(best)) / max(s2, 1e-300) < MIRROR_CHI2:
            return other
    return None


def mirror_weight(best: Refinement, other: Refinement, inflation: float = 1.0) -> float:
    """The share of the likelihood of ``other`` among the two minima (equal priors), ``1 / (1 + exp(D / 2))`` with
    ``D`` their cost difference in noise variances times ``inflation`` (as :func:`mirror_ambiguity`): 1/2 at
    equal costs, 0.13 at ``MIRROR_CHI2``."""
    s2 = best.parameter_covariance.noise_variance * max(inflation, 1.0)
    gap = max(fit_cost(other) - fit_cost(best), 0.0) / max(s2, 1e-300)
    return float(1.0 / (1.0 + np.exp(0.5 * gap)))


def nearest_minimum(best: Refinement, others: list[Refinement], tilt_rad, inflation: float = 1.0) -> Refinement:
    """Of ``best`` and the minima within the noise of the lowest (``MIRROR_CHI2`` noise variances times
    ``inflation``, as :func:`mirror_ambiguity`), the one whose tilt ``(rho, sigma)`` is nearest ``tilt_rad``: what
    a tilt prior is judged against (a prior at the other mirror minimum was refused as 21 sigma apart)."""
    fits = [best, *others]
    low = min(fit_cost(f) for f in fits)
    s2 = best.parameter_covariance.noise_variance * max(inflation, 1.0)
    near = [f for f in fits if (fit_cost(f) - low) / max(s2, 1e-300) < MIRROR_CHI2]
    return min(near, key=lambda f: float(np.hypot(f.intrinsics.rho - tilt_rad[0], f.intrinsics.sigma - tilt_rad[1])))
