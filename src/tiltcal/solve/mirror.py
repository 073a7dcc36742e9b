"""The tilt's mirror minima: the global minimum, and whether the tilt's direction is determined (docs/model.md s. 8).

To first order a sensor tilt ``tau`` about one axis is a turn of the camera frame by ``tau`` and a shift of
the principal point by ``f tan(tau)`` (a tilt is a homography of the frontal image); the distortion, which
is centred on ``(u0, v0)``, is what tells ``tau`` from ``-tau``. Where it does so weakly the cost has two
minima, mirror images: the tilt about one axis flipped, the centre moved by ``2 f tan(tau)`` and the frame
turned back by ``2 tau``. On the wide-angle dash camera of ``tests/data/udacity_dashcam`` (k2+tangential+tilt)
they lie 177 px apart, their RMS 0.0012 px apart, and a fit from the closed form lands in either.

:func:`mirror_fits` refits from each mirror image of a fit: per axis whose tilt is ``MIRROR_SIGMAS``
sigmas from 0 (nearer, the two images are one basin), the tilt flipped and the centre moved by ``2 f tan``
of it either way (its sign depends on the tilt convention's handedness, so both are tried), the poses
first refitted alone (the frame's turn), then everything. :func:`mirror_ambiguity` says when the lowest
two are within the noise (``MIRROR_CHI2``, the 95 % point of a chi-square with one degree of freedom: the
data cannot choose between them): their difference then widens every sigma as a bias term ``d d^T``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tiltcal.solve.refine import Refinement, refine

__all__ = ["MIRROR_SIGMAS", "MIRROR_CHI2", "mirror_starts", "mirror_fits", "mirror_ambiguity"]

MIRROR_SIGMAS = 2.0
MIRROR_CHI2 = 3.84  # a cost difference below this many noise variances: the data cannot choose


def _cost(ref: Refinement) -> float:
    rss = float(np.sum(ref.residuals_px**2))
    return rss if ref.converged and np.isfinite(rss) else np.inf


def mirror_starts(ref: Refinement) -> list:
    """The mirror images of a fit's intrinsics (module docstring): up to four, each an ``Intrinsics``."""
    intr = ref.intrinsics
    names = ref.model.parameter_names
    sigma = ref.intrinsic_sigma
    sx, sy = intr.pixel_size_mm
    starts = []
    # rho turns about the sensor's x axis (the centre moves in v), sigma about its y axis (in u)
    for axis, centre, pitch in (("rho", 1, sy), ("sigma", 0, sx)):
        tau = intr.rho if axis == "rho" else intr.sigma
        s = sigma[names.index(axis)]
        if not (np.isfinite(s) and abs(tau) > MIRROR_SIGMAS * s):
            continue
        shift = 2.0 * intr.focal_length_mm * np.tan(tau) / pitch
        for sign in (1.0, -1.0):
            cod = list(intr.cod_px)
            cod[centre] += sign * shift
            starts.append(replace(intr, cod_px=(cod[0], cod[1]), **{axis: -tau}))
    return starts


def mirror_fits(ref: Refinement, pw, pix, view) -> list[Refinement]:
    """The converged fits of ``ref``'s model from each of :func:`mirror_starts` on the points ``(pw, pix, view)``."""
    out = []
    hold = np.zeros(ref.model.n_parameters, bool)
    for start in mirror_starts(ref):
        poses = refine(pw, pix, view, start, ref.poses, free_intrinsics=hold, model=ref.model).poses
        fit = refine(pw, pix, view, start, poses, model=ref.model, prior=ref.prior)
        if np.isfinite(_cost(fit)):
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
    for other in sorted(others, key=_cost):
        apart = np.abs(other.intrinsics.vector(names)[tilt] - x[tilt]) > MIRROR_SIGMAS * sigma[tilt]
        if apart.any() and (_cost(other) - _cost(best)) / max(s2, 1e-300) < MIRROR_CHI2:
            return other
    return None
