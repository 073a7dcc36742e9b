"""Sigmas where the likelihood is not quadratic: the profile of the tilt (docs/model.md section 9).

The least-squares covariance is the curvature of the cost at its minimum. Where tilt and decentering
are both in the model they trade along a long, flat, curved valley that may hold a second basin: on a
planar capture of a lens with both (the ``both`` truth of ``benchmarks/bench_coverage.py``) the errors of
``rho`` were 2.9 of the curvature's sigmas RMS, and the truth lay 5 sigmas away at a cost 2.8 noise
variances above the minimum, past a ridge. So for such a model (:func:`needs_profile`) each tilt angle
``x_i`` is profiled: held at ``estimate + t sigma_i`` for ``t`` in ``+-STEPS`` while every other parameter is
refitted (from the linear path along the valley), which gives the rise of the cost ``D(t)`` in noise
variances. The profile likelihood ``exp(-D / 2)`` on that grid (trapezoids, ``D(0) = 0``) gives the mean
square of ``t``, a basin's weight and a flat valley's width included; divided by what a quadratic cost
(``D = t^2``) gives on the same grid it is the variance factor ``f`` (1 for a quadratic cost). With
``f > 1`` the covariance gains ``(f - 1) c c^T / C_ii`` (``c`` the parameter's column of the covariance
``C``): its variance grows to the profile's, the others' with it by their regression on it. A profile
never narrows a sigma. A grid point whose cost is below the estimate's by more than ``LOWER_BY`` is a
lower minimum (:attr:`Profile.lower`): the pipeline refits from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcal.model.camera import Intrinsics
from tiltcal.solve.refine import Refinement, refine

__all__ = ["PROFILED", "STEPS", "LOWER_BY", "Profile", "profile_widening", "needs_profile"]

PROFILED = ("rho", "sigma")
STEPS = (1.0, 2.0, 4.0, 8.0)  # in the curvature's sigmas, each side
LOWER_BY = 1.0  # noise variances: a profile point this far below the estimate is a lower minimum


@dataclass(frozen=True)
class Profile:
    """What profiling found: ``factor`` (the variance factor of each profiled parameter, by name), the ``extra``
    covariance (C, C) in the model's order (0 where the cost is quadratic), and ``lower``: a refinement of
    lower cost than the estimate's (the start of a better fit), or None."""

    factor: dict
    extra: np.ndarray
    lower: Refinement | None = None

    def record(self) -> dict:
        return {"variance_factor": {k: float(v) for k, v in self.factor.items()}}


def needs_profile(ref: Refinement) -> bool:
    """Whether the model has the valley (module docstring): the tilt and the tangential terms both free (the
    pipeline does not profile a fit with a tilt prior, which holds the tilt itself)."""
    return ref.model.has("tilt") and ref.model.has("tangential")


def _mean_square(t: np.ndarray, rise: np.ndarray) -> float:
    """``int t^2 L dt / int L dt`` with ``L = exp(-rise / 2)``, trapezoids over the sorted grid ``t``."""
    order = np.argsort(t)
    t, like = t[order], np.exp(-0.5 * (rise[order] - min(0.0, float(np.min(rise)))))
    return float(np.trapezoid(t**2 * like, t) / np.trapezoid(like, t))


def profile_widening(ref: Refinement, points_w, pixels, view, covariance: np.ndarray, names=PROFILED) -> Profile:
    """The :class:`Profile` of ``ref`` (fitted on these points) for the free parameters ``names``.

    ``covariance`` (C, C) is the one to widen (the fit's, widened for correlated errors): the grid is in its
    sigmas and the rises in the noise variance widened alike (correlated errors raise the cost by that much
    more), so that a quadratic cost gives a factor of 1.
    """
    model = ref.model
    own = ref.intrinsic_covariance
    s2 = ref.parameter_covariance.noise_variance
    rss0 = float(np.sum(ref.residuals_px**2))
    x0 = ref.intrinsics.vector(model.parameter_names)
    free_c = np.asarray(ref.free[: len(x0)], bool)
    cov = np.asarray(covariance, float)
    extra = np.zeros_like(cov)
    grid = np.concatenate([[0.0], STEPS, -np.asarray(STEPS)])
    quadratic = _mean_square(grid, grid**2)
    factor, lower = {}, None
    for name in names:
        i = model.parameter_names.index(name) if name in model.parameter_names else -1
        sd = float(np.sqrt(cov[i, i])) if i >= 0 else 0.0
        if i < 0 or not (free_c[i] and np.isfinite(sd) and sd > 0 and own[i, i] > 0):
            continue
        widened = cov[i, i] / own[i, i]  # the cost's rise over a widened sigma: in widened noise variances
        slope = cov[:, i] / cov[i, i]  # the others' linear path along the valley: a start near its floor
        free = free_c.copy()
        free[i] = False
        t_done, rises = [0.0], [0.0]
        for t in grid[1:]:
            start = Intrinsics.from_vector(
                x0 + t * sd * slope, ref.intrinsics.pixel_size_mm, model.parameter_names, ref.intrinsics
            )
            fit = refine(points_w, pixels, view, start, ref.poses, free_intrinsics=free, model=model, ftol=1e-4)
            if not fit.converged:
                continue
            rise = (float(np.sum(fit.residuals_px**2)) - rss0) / (s2 * widened)
            t_done.append(t)
            rises.append(rise)
            if rise < -LOWER_BY and (lower is None or np.sum(fit.residuals_px**2) < np.sum(lower.residuals_px**2)):
                lower = fit
        f = _mean_square(np.array(t_done), np.array(rises)) / quadratic if len(t_done) == len(grid) else 1.0
        factor[name] = f
        if f > 1.0 and cov[i, i] > 0:
            extra += (f - 1.0) * np.outer(cov[:, i], cov[:, i]) / cov[i, i]
    return Profile(factor, extra, lower)
