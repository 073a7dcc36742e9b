"""A board that is not flat: mrcal's two-parameter warp, chosen like the lens model (docs/model.md section 6).

A printed board bows. Declared flat, a sag of 0.5 mm over 200 mm moved the focal length by 0.6-0.8 % (3-4
sigma on 12 views, 11 with 15) with nothing in the residuals to warn: the poses and the distortion absorb
most of it. mrcal's deformation of a flat board, ``z = c_x (1 - x_n^2) + c_y (1 - y_n^2)`` with ``x_n, y_n``
the board coordinates scaled to ``[-1, 1]`` over its extent, is two parameters shared by every view (the
sag at the board's centre along x and along y, mm).

:func:`measure_warp` takes the Gauss-Newton step on ``(c_x, c_y)`` with every other parameter refitted to
first order (:mod:`tiltcal.solve.nuisance`), and refits with the points warped while the step is long. The
warp is part of the calibration when its two coefficients are jointly beyond chance: their Mahalanobis
distance squared above ``WARP_CHI2`` (18.4, a chi-square with 2 degrees of freedom at ``p = 1e-4``, the tilt
evidence's ``ALPHA``), their covariance widened as the focal length's for errors correlated within views.
The calibration then fits the warped board (``Calibration.target_warp``), and every sigma gains
``G^T cov(c) G``, ``G`` (2, C) each intrinsic's change per unit of each coefficient. Only for a planar target
declared in a plane ``Z = constant`` (a board declared in another plane, ``X = 0``, is not checked).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.model.covariance import mahalanobis
from tiltcal.solve.nuisance import NuisanceStep, nuisance_step, point_jacobians
from tiltcal.solve.refine import Refinement, refine

__all__ = [
    "WARP_CHI2", "TargetWarp", "board_extent", "warp_basis", "warped", "warp_step", "measure_warp",
    "with_warp_sensitivity",
]

WARP_CHI2 = 18.42  # chi-square with 2 degrees of freedom at p = 1e-4
LINEAR_Z = 3.0  # a step this many sigmas long or less is taken as it is; a longer one is refitted
MAX_WARP_STEPS = 4


@dataclass(frozen=True)
class TargetWarp:
    """The board's warp: ``coefficients_mm`` ``(c_x, c_y)`` and their ``covariance`` (2, 2), mm, over the board's
    ``extent_mm`` ``(x_min, x_max, y_min, y_max)``; ``estimated`` when the calibration fits the warped board, with
    ``sensitivity`` (2, C), the change of each intrinsic per mm of each coefficient."""

    coefficients_mm: np.ndarray
    covariance: np.ndarray
    extent_mm: tuple[float, float, float, float]
    estimated: bool = False
    sensitivity: np.ndarray | None = None
    few_poses: bool = False  # fewer than 5 distinct poses: measured, never fitted (correlated errors unsized)
    held_flat: bool = False  # target_warp=False (--flat-target): measured, not fitted

    @property
    def chi2(self) -> float:
        """The coefficients' Mahalanobis distance from a flat board, squared."""
        return mahalanobis(self.coefficients_mm, self.covariance) ** 2

    @property
    def shown(self) -> bool:
        """Beyond chance: ``chi2`` above ``WARP_CHI2``."""
        return bool(np.isfinite(self.chi2) and self.chi2 > WARP_CHI2)

    @property
    def significant(self) -> bool:
        """Shown by the data, and to be fitted: not held flat, 5 distinct poses or more."""
        return self.shown and not (self.few_poses or self.held_flat)

    @property
    def sigma_mm(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))

    @property
    def extra(self) -> np.ndarray | None:
        """``G^T cov(c) G`` (C, C): what the estimated warp adds to the intrinsics' covariance; None when not fitted."""
        if not self.estimated or self.sensitivity is None:
            return None
        return self.sensitivity.T @ self.covariance @ self.sensitivity

    def warnings(self) -> list[dict]:
        """A ``target-warp`` warning when the calibration fits the warped board, or the data show a bow it does not."""
        (cx, cy), (sx, sy) = self.coefficients_mm, self.sigma_mm
        if not self.estimated and self.shown:
            why = "held flat (--flat-target)" if self.held_flat else "not fitted with fewer than 5 distinct poses"
            message = (f"the board may not be flat: the data show a bow of {cx:.3f} +- {sx:.2g} mm along x and "
                       f"{cy:.3f} +- {sy:.2g} mm along y (chi-square {self.chi2:.0f}), {why}: the sigmas do not "
                       "include it")
            return [{"code": "target-warp", "message": message, "parameters": []}]
        if not self.estimated:
            return []
        message = (f"the board is not flat: it bows by {cx:.3f} +- {sx:.2g} mm along x and {cy:.3f} +- {sy:.2g} mm "
                   f"along y at its centre (chi-square {self.chi2:.0f}); the calibration fits the bowed board, and "
                   "the sigmas include the warp's")
        return [{"code": "target-warp", "message": message, "parameters": []}]

    def record(self) -> dict:
        """The JSON-ready ``target_warp`` of the calibration file."""
        return {
            "coefficients_mm": [float(c) for c in self.coefficients_mm],
            "sigma_mm": [float(s) for s in self.sigma_mm],
            "chi2": float(self.chi2),
            "estimated": bool(self.estimated),
            "held_flat": bool(self.held_flat),
            "few_poses": bool(self.few_poses),
            "extent_mm": [float(e) for e in self.extent_mm],
        }


def board_extent(points_w: np.ndarray) -> tuple[float, float, float, float] | None:
    """``(x_min, x_max, y_min, y_max)`` of a planar target (every point at one ``Z``, a non-zero extent), else None."""
    pw = np.asarray(points_w, float)
    if not len(pw) or np.any(pw[:, 2] != pw[0, 2]):
        return None
    x0, y0 = pw[:, :2].min(axis=0)
    x1, y1 = pw[:, :2].max(axis=0)
    return (float(x0), float(x1), float(y0), float(y1)) if x1 > x0 and y1 > y0 else None


def warp_basis(points_w: np.ndarray, extent) -> np.ndarray:
    """``(1 - x_n^2, 1 - y_n^2)`` (N, 2) of each point, ``x_n, y_n`` its board coordinates scaled to ``[-1, 1]``."""
    x0, x1, y0, y1 = extent
    pw = np.asarray(points_w, float)
    xn = (2.0 * pw[:, 0] - (x0 + x1)) / (x1 - x0)
    yn = (2.0 * pw[:, 1] - (y0 + y1)) / (y1 - y0)
    return np.column_stack([1.0 - xn**2, 1.0 - yn**2])


def warped(points_w: np.ndarray, coefficients_mm, extent) -> np.ndarray:
    """The points of the flat board ``points_w`` on the board warped by ``coefficients_mm``."""
    pw = np.array(points_w, float)
    pw[:, 2] += warp_basis(points_w, extent) @ np.asarray(coefficients_mm, float)
    return pw


def warp_step(ref: Refinement, points_w, view, basis: np.ndarray) -> NuisanceStep:
    """The :func:`~tiltcal.solve.nuisance.nuisance_step` on ``(c_x, c_y)`` at the fit ``ref`` of ``points_w``
    (warped or not): a point moves along the board's normal (its world ``Z``) by ``basis`` (N, 2) per mm."""
    jac = point_jacobians(ref, points_w, view)
    columns = jac.d_world[:, :, 2:3] * np.asarray(basis, float)[:, None, :]
    return nuisance_step(ref, points_w, view, columns, jac)


def measure_warp(ref: Refinement, pw, pix, view, extent) -> tuple[TargetWarp, Refinement]:
    """The :class:`TargetWarp` of a converged fit ``ref`` of the flat board's points ``(pw, pix, view)``, and the
    fit of the warped board nearest it (``ref`` unless the step was long: then refitted, ``MAX_WARP_STEPS`` at most).
    """
    basis = warp_basis(pw, extent)
    c, fit = np.zeros(2), ref
    for _ in range(MAX_WARP_STEPS):
        step = warp_step(fit, warped(pw, c, extent), view, basis)
        if not np.all(np.isfinite(step.covariance)) or not np.all(np.isfinite(step.step)):
            return TargetWarp(np.zeros(2), np.diag([np.inf, np.inf]), extent), ref
        if step.z <= LINEAR_Z:
            break
        c = c + step.step
        fit = refine(warped(pw, c, extent), pix, view, fit.intrinsics, fit.poses, model=fit.model, prior=fit.prior)
        step = replace(step, step=np.zeros(2))
    return TargetWarp(c + step.step, step.covariance, extent), fit


def with_warp_sensitivity(warp: TargetWarp, ref: Refinement, pw, view) -> TargetWarp:
    """``warp`` fitted by ``ref`` (on the warped points): with each intrinsic's change per mm of each coefficient."""
    basis = warp_basis(pw, warp.extent_mm)
    step = warp_step(ref, warped(pw, warp.coefficients_mm, warp.extent_mm), view, basis)
    return replace(warp, estimated=True, sensitivity=step.sensitivity)
