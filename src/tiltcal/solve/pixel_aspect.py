"""The pixel aspect: is the pitch ratio the data show the one given? (docs/model.md section 6)

The pitches ``sx, sy`` are inputs (:mod:`tiltcal.model.camera`). A ratio ``sx / sy`` typed 0.3 % off, or a
board printed 0.3 % wide in one axis, scales the image along one axis: no frontal lens model has that
freedom, so a fit absorbs it in the tilt and the decentering, confidently wrong (a lens with neither: the
tilt 70-116 sigma off on 12 planar views). The ratio is identified to first order by perspective (as
OpenCV's ``fx != fy``), the tilt's own change of aspect is of second order (``1 - cos tilt``), so the data
measure it beside a tilt.

:func:`measure_aspect` takes the Gauss-Newton step on ``e``, the relative change of ``sx``, with every other
parameter refitted to first order (:mod:`tiltcal.solve.nuisance`: the Schur complement of the fit's own normal
equations, no refit when the ratio given is right): the estimate, its variance (the profile likelihood's, which
for a linear model is the marginal) and each intrinsic's sensitivity to it. Its variance is widened as the focal
length's variance is for errors correlated within views (:mod:`tiltcal.solve.view_noise`): an aspect scales the
image as the focal length does, along one axis. :attr:`PixelAspect.wrong` (``z`` beyond ``ASPECT_Z``) refuses the
calibration, unless the aspect is estimated (``free_aspect``): then the calibration runs at the measured pitch and
every intrinsic's covariance gains ``g g^T var(e)``, ``g`` its change per unit ``e``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.solve.nuisance import NuisanceStep, nuisance_step, point_jacobians
from tiltcal.solve.refine import Refinement, refine

__all__ = [
    "ASPECT_Z", "WARN_ASPECT_Z", "PixelAspect", "aspect_step", "measure_aspect", "with_pitch", "with_sensitivity",
]

LINEAR_Z = 3.0  # a step this many sigmas long or less is taken as it is (linear); a longer one is refitted
MAX_ASPECT_MOVE = 0.05  # the longest step refitted at once, in e
MAX_ASPECT_STEPS = 8
ASPECT_Z = 5.0  # an aspect this many sigmas from the given one refuses the calibration (docs/model.md s. 6)
WARN_ASPECT_Z = 3.5  # ... and this many gives a pixel-aspect warning
FEW_POSES_ASPECT_Z = 20.0  # the refusal with fewer than 5 distinct poses (their errors' correlation unsized)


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
    frontal : measured with a frontal model, the radial distortion not being measurable: a sensor tilt then
        changes the frontal camera's aspect too (``1 - cos tilt``), so the ratio is reported, never refused.
    decentered : the tilt evidence's verdict at the given ratio is decentering alone, which explains the data as a
        wrong ratio with a tilt would (the ratio is measured without decentering): the simpler explanation is kept,
        the ratio reported, not refused. A lens decentered along one axis (p1 8e-4, p2 0) showed a ratio 16-41
        sigma off and was refused with every model, the true one included; a pitch typed 0.3 % off gave the
        verdict "both" in 48 of 48 captures (planar and 2.5-D, four lenses), one-axis decentering "decentering"
        in 32 of 32.
    """

    given: float
    ratio: float
    sigma: float
    estimated: bool = False
    sensitivity: np.ndarray | None = None
    explains: bool = True  # the fit at the ratio found leaves noise: the misfit is the aspect's, not another's
    frontal: bool = False  # measured with a frontal model: the distortion is not measurable (a tilt would bias it)
    few_poses: bool = False  # fewer than 5 distinct poses: correlated errors unsized, refused beyond FEW_POSES_ASPECT_Z
    decentered: bool = False  # the tilt evidence's verdict is decentering alone: it explains the data at this ratio

    @property
    def z(self) -> float:
        """How many sigmas the data's ratio lies from the given one."""
        return abs(self.ratio - self.given) / self.sigma if self.sigma > 0 else 0.0

    @property
    def limit_z(self) -> float:
        """The distance that refuses the given ratio: ``ASPECT_Z``, or ``FEW_POSES_ASPECT_Z`` with few poses."""
        return FEW_POSES_ASPECT_Z if self.few_poses else ASPECT_Z

    @property
    def wrong(self) -> bool:
        """The given ratio is refuted: beyond :attr:`limit_z` sigmas, and the ratio found explains the misfit."""
        return bool(self.explains and not (self.frontal or self.decentered) and np.isfinite(self.z)
                    and self.z > self.limit_z)

    @property
    def extra(self) -> np.ndarray | None:
        """``g g^T var(e)``: the covariance the estimated aspect adds to the intrinsics, (C, C); None for a check."""
        if not self.estimated or self.sensitivity is None:
            return None
        var_e = (self.sigma / self.given) ** 2
        return np.outer(self.sensitivity, self.sensitivity) * var_e

    @property
    def sentence(self) -> str:
        if self.few_poses:  # one or few poses: other errors of the data fit a ratio too
            return (f"the data do not fit the pixel pitch and the target as given: a pitch ratio sx/sy of "
                    f"{self.ratio:.4f} +- {self.sigma:.2g} would, {self.z:.0f} sigma from the {self.given:.4f} given "
                    "(a wrong pixel pitch, wrong target dimensions, or a camera that moved between images)")
        return (f"the data say the pixel pitch ratio sx/sy is {self.ratio:.4f} +- {self.sigma:.2g}, not the "
                f"{self.given:.4f} given ({self.z:.0f} sigma; or the target is stretched along one axis)")

    def warnings(self) -> list[dict]:
        """A ``pixel-aspect`` warning: the estimated ratio, or a given one ``WARN_ASPECT_Z`` sigmas or more off."""
        if self.estimated:
            message = (f"the pixel pitch ratio sx/sy is estimated: {self.ratio:.5f} +- {self.sigma:.2g} "
                       f"({self.given:.5f} given; its variance is in every sigma), with a lens model without "
                       "decentering: a decentered lens would be taken for this ratio and a tilt")
        elif self.decentered and np.isfinite(self.z) and self.z >= WARN_ASPECT_Z:
            message = (f"{self.sentence}: or the lens is decentered, which the data show and which explains them at "
                       "the ratio given, so that ratio is kept; if the pixel size is in doubt, measure it")
        elif self.frontal and np.isfinite(self.z) and self.z >= WARN_ASPECT_Z:
            message = (f"{self.sentence}: without measurable distortion a sensor tilt changes the frontal camera's "
                       "aspect too (1 - cos tilt); check the pixel size; --free-aspect fits the camera the data show")
        elif self.explains and self.few_poses and np.isfinite(self.z) and self.z >= WARN_ASPECT_Z:
            message = (f"{self.sentence}: with fewer than 5 distinct poses the errors' correlation within views cannot "
                       "be sized, so this is not refused; check the pixel size, or estimate the ratio (--free-aspect)")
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
            "frontal": bool(self.frontal),
            "decentered": bool(self.decentered),
        }


def with_pitch(ref: Refinement, e: float):
    """``ref``'s intrinsics with ``sx`` times ``1 + e``."""
    sx, sy = ref.intrinsics.pixel_size_mm
    return replace(ref.intrinsics, pixel_size_mm=(sx * (1.0 + e), sy))


def _refit(ref: Refinement, pw, pix, view, e: float) -> Refinement:
    return refine(pw, pix, view, with_pitch(ref, e), ref.poses, model=ref.model, prior=ref.prior)


def aspect_step(ref: Refinement, points_w, view) -> NuisanceStep:
    """The :func:`~tiltcal.solve.nuisance.nuisance_step` on ``e``, the relative change of ``sx``: the predicted
    ``u = x / (sx (1 + e)) + u0`` moves by ``-(u - u0)`` per unit ``e``, ``v`` not at all."""
    jac = point_jacobians(ref, points_w, view)
    columns = np.zeros((len(view), 2, 1))
    columns[:, 0, 0] = -(jac.pixels[:, 0] - ref.intrinsics.cod_px[0])
    return nuisance_step(ref, points_w, view, columns, jac)


def measure_aspect(ref: Refinement, pw, pix, view) -> tuple[PixelAspect, Refinement]:
    """The :class:`PixelAspect` of a converged fit ``ref`` of the points ``(pw, pix, view)`` (module docstring),
    for independent errors, and the fit nearest the ratio found (``ref`` itself unless the ratio is far off).

    The step of :func:`aspect_step`; while it is more than ``LINEAR_Z`` sigmas long (the model is not linear
    that far: a pitch 1 % off), the fit again at its end (at most ``MAX_ASPECT_MOVE`` away) and another step.
    No refit when the given ratio is right.
    """
    sx, sy = ref.intrinsics.pixel_size_mm
    given = sx / sy
    centre, fit = 0.0, ref
    for _ in range(MAX_ASPECT_STEPS):
        step = aspect_step(fit, pw, view)
        e, var = float(step.step[0]), float(step.covariance[0, 0])
        if not (np.isfinite(e) and np.isfinite(var) and var > 0):
            return PixelAspect(given, given, np.inf), ref  # the data do not measure it
        if abs(e) <= LINEAR_Z * np.sqrt(var):
            break
        e = float(np.clip(e, -MAX_ASPECT_MOVE, MAX_ASPECT_MOVE))
        centre = (1.0 + centre) * (1.0 + e) - 1.0  # e compounds: sx (1 + centre) (1 + e)
        fit = _refit(fit, pw, pix, view, e)
        e = 0.0
    ratio = given * (1.0 + centre) * (1.0 + e)
    return PixelAspect(given, ratio, given * float(np.sqrt(var))), fit


def with_sensitivity(aspect: PixelAspect, ref: Refinement, pw, view) -> PixelAspect:
    """``aspect`` estimated by ``ref`` (a fit at its ratio): with each intrinsic's change per unit ``e``, for
    :attr:`PixelAspect.extra` (:func:`aspect_step`'s sensitivity)."""
    return replace(aspect, estimated=True, sensitivity=aspect_step(ref, pw, view).sensitivity[0])
