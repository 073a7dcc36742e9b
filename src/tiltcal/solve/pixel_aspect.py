"""The pixel aspect: is the pitch ratio the data show the one given? (docs/model.md section 6)

The pitches ``sx, sy`` are inputs (:mod:`tiltcal.model.camera`). A ratio ``sx / sy`` typed 0.3 % off, or a
board printed 0.3 % wide in one axis, scales the image along one axis: no frontal lens model has that
freedom, so a fit absorbs it in the tilt and the decentering, confidently wrong (a lens with neither: the
tilt 70-116 sigma off on 12 planar views). The ratio is identified to first order by perspective (as
OpenCV's ``fx != fy``), the tilt's own change of aspect is of second order (``1 - cos tilt``), so the data
measure it beside a tilt.

:func:`measure_aspect` profiles the cost over ``sx``: the fit again at ``sx (1 - STEP)`` and ``sx (1 + STEP)``,
every parameter refitted, and a parabola through the three costs. With ``RSS(e) = RSS_min + a (e - e^)^2``
(``e`` the relative change of ``sx``) the estimate is ``e^`` and its variance ``s^2 / a`` (the profile
likelihood's, which for a linear model is the marginal), widened as the focal length's variance is for
errors correlated within views (:mod:`tiltcal.solve.view_noise`): an aspect scales the image as the focal
length does, along one axis. :attr:`PixelAspect.wrong` (``z`` beyond ``ASPECT_Z``) refuses the calibration,
unless the aspect is estimated (``free_aspect``): then the calibration runs at the measured pitch and every
intrinsic's covariance gains ``g g^T var(e)``, ``g`` its change per unit ``e`` (:func:`with_sensitivity`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.solve.refine import Refinement, refine

__all__ = [
    "ASPECT_STEP", "ASPECT_Z", "WARN_ASPECT_Z", "PixelAspect", "measure_aspect", "with_pitch", "with_sensitivity",
]

NOISE_FLOOR_PX = 1e-9  # as the tilt evidence's: a residual scale below this is rounding
ASPECT_STEP = 2e-3  # the profile's step in e = relative change of sx
MIN_ASPECT_STEP = 1e-7
MAX_ASPECT_MOVE = 0.01  # the longest Newton step of the profile, in e
MAX_ASPECT_STEPS = 8
ASPECT_Z = 5.0  # an aspect this many sigmas from the given one refuses the calibration (docs/model.md s. 6)
WARN_ASPECT_Z = 3.5  # ... and this many gives a pixel-aspect warning


@dataclass(frozen=True)
class PixelAspect:
    """The pitch ratio ``sx / sy`` the data show against the one given.

    Attributes
    ----------
    given : the ratio given (``pixel_size_mm[0] / pixel_size_mm[1]``).
    ratio, sigma : the ratio the data show and its one-sigma.
    estimated : whether the calibration estimates it (``free_aspect``); else it is a check.
    sensitivity : (C,) change of each of the model's intrinsics per unit relative change of ``sx``, or None.
    explains : the fit at the ratio found leaves residuals that are noise (no systematic misfit, a view noise
        the views can size): a wrong ratio is then what the data show, not a symptom of another error (a
        camera that moved between the images of a view also changes the ratio a fit finds, and the gate's
        other rules name it).
    """

    given: float
    ratio: float
    sigma: float
    estimated: bool = False
    sensitivity: np.ndarray | None = None
    explains: bool = True  # the fit at the ratio found leaves noise: the misfit is the aspect's, not another's

    @property
    def z(self) -> float:
        """How many sigmas the data's ratio lies from the given one."""
        return abs(self.ratio - self.given) / self.sigma if self.sigma > 0 else 0.0

    @property
    def wrong(self) -> bool:
        """The given ratio is refuted: beyond ``ASPECT_Z`` sigmas, and the ratio found explains the misfit."""
        return bool(self.explains and np.isfinite(self.z) and self.z > ASPECT_Z)

    @property
    def extra(self) -> np.ndarray | None:
        """``g g^T var(e)``: the covariance the estimated aspect adds to the intrinsics, (C, C); None for a check."""
        if not self.estimated or self.sensitivity is None:
            return None
        var_e = (self.sigma / self.given) ** 2
        return np.outer(self.sensitivity, self.sensitivity) * var_e

    @property
    def sentence(self) -> str:
        return (f"the data say the pixel pitch ratio sx/sy is {self.ratio:.4f} +- {self.sigma:.2g}, not the "
                f"{self.given:.4f} given ({self.z:.0f} sigma; or the target is stretched along one axis)")

    def warnings(self) -> list[dict]:
        """A ``pixel-aspect`` warning: the estimated ratio, or a given one ``WARN_ASPECT_Z`` sigmas or more off."""
        if self.estimated:
            message = (f"the pixel pitch ratio sx/sy is estimated: {self.ratio:.5f} +- {self.sigma:.2g} "
                       f"({self.given:.5f} given; its variance is in every sigma)")
        elif self.explains and np.isfinite(self.z) and self.z >= WARN_ASPECT_Z:
            message = f"{self.sentence}: check the pixel size, or estimate the ratio (--free-aspect)"
        else:
            return []
        return [{"code": "pixel-aspect", "message": message, "parameters": []}]

    def record(self) -> dict:
        """The JSON-ready ``pixel_aspect`` of the calibration file."""
        return {
            "given_ratio": float(self.given),
            "ratio": float(self.ratio),
            "sigma": float(self.sigma),
            "z": float(self.z),
            "estimated": bool(self.estimated),
        }


def with_pitch(ref: Refinement, e: float):
    """``ref``'s intrinsics with ``sx`` times ``1 + e``."""
    sx, sy = ref.intrinsics.pixel_size_mm
    return replace(ref.intrinsics, pixel_size_mm=(sx * (1.0 + e), sy))


PROFILE_FTOL = 1e-3  # noise variances: the costs differ by 4 or more between the profile's points (h = 2 sigma)


def _refit(ref: Refinement, pw, pix, view, e: float) -> Refinement:
    return refine(pw, pix, view, with_pitch(ref, e), ref.poses, model=ref.model, prior=ref.prior, ftol=PROFILE_FTOL)


def measure_aspect(ref: Refinement, pw, pix, view) -> tuple[PixelAspect, Refinement]:
    """The :class:`PixelAspect` of a converged fit ``ref`` of the points ``(pw, pix, view)`` (module docstring),
    for independent errors, and the fit at the ratio found (whose view noise widens it).

    Newton steps on the profile, each from the fits at ``+-h`` around the last estimate and at most
    ``MAX_ASPECT_MOVE`` long; ``h`` starts at ``ASPECT_STEP`` and shrinks to twice the sigma found (a wide
    step's parabola is biased by the profile's cubic term: 4-6 sigma on the paper's view), until a step is
    shorter than ``h / 2`` at that resolution. About five refits when the given ratio is right.
    """
    sx, sy = ref.intrinsics.pixel_size_mm
    given = sx / sy
    s2 = max(ref.parameter_covariance.noise_variance, NOISE_FLOOR_PX**2)  # noise-free data: rounding is no evidence
    if not np.isfinite(s2):
        return PixelAspect(given, given, np.inf), ref
    h, centre, fit = ASPECT_STEP, 0.0, ref
    for _ in range(MAX_ASPECT_STEPS):
        cost = [float(np.sum(r.residuals_px**2)) for r in (_refit(fit, pw, pix, view, -h), fit,
                                                            _refit(fit, pw, pix, view, h))]
        curvature = (cost[0] + cost[2] - 2.0 * cost[1]) / (2.0 * h**2)  # a of RSS(e) = RSS_min + a (e - e^)^2
        if not np.all(np.isfinite(cost)) or cost[0] == cost[2] and curvature <= 0:
            return PixelAspect(given, given, np.inf), ref  # the data do not measure it
        if curvature > 0:
            step = -(cost[2] - cost[0]) / (4.0 * h * curvature)
            h_next = float(np.clip(2.0 * np.sqrt(s2 / curvature), MIN_ASPECT_STEP, ASPECT_STEP))
        else:  # not convex here (a large tilt mimics the aspect, 1 - cos tilt): downhill by the longest step
            step, h_next = -np.sign(cost[2] - cost[0]) * MAX_ASPECT_MOVE, h
        step = float(np.clip(step, -MAX_ASPECT_MOVE, MAX_ASPECT_MOVE))
        centre = (1.0 + centre) * (1.0 + step) - 1.0  # e compounds: sx (1 + centre) (1 + step)
        fit = _refit(fit, pw, pix, view, step)
        if abs(step) < 0.5 * h and h_next >= 0.5 * h:
            break
        h = h_next
    if curvature <= 0:
        return PixelAspect(given, given, np.inf), ref
    s2 = max(fit.parameter_covariance.noise_variance, NOISE_FLOOR_PX**2)  # the noise at the ratio found
    return PixelAspect(given, given * (1.0 + centre), given * float(np.sqrt(s2 / curvature))), fit


def with_sensitivity(aspect: PixelAspect, ref: Refinement, pw, pix, view) -> PixelAspect:
    """``aspect`` estimated by ``ref`` (a fit at its ratio): with each intrinsic's change per unit ``e``
    (central differences over two refits), for :attr:`PixelAspect.extra`."""
    names = ref.model.parameter_names
    plus, minus = (_refit(ref, pw, pix, view, s * ASPECT_STEP).intrinsics.vector(names) for s in (1.0, -1.0))
    return replace(aspect, estimated=True, sensitivity=(plus - minus) / (2.0 * ASPECT_STEP))
