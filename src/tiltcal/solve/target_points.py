"""A target's points estimated with the camera (``--refine-target``; OpenCV's ``calibrateCameraRO``; docs/model.md).

A printed board is not the one declared: a print stretched 0.3 % in one axis, a laser-cut plate whose holes
wander, a board bowed in a way no two-parameter warp (:mod:`tiltcal.solve.target_warp`) describes. Every view
sees the same points, so their positions are estimable with the intrinsics and the poses: the parameter vector is
the single camera's with each distinct target point's displacement ``delta_m`` (3,) appended to the intrinsics'
block, ``P_m = P_m^nominal + delta_m``,

    x = [intrinsics (C) | delta_0 ... delta_{M-1} (3M) | pose 0 | ... | pose V-1],

one Levenberg-Marquardt refinement over all of it (the arrow matrix of :mod:`tiltcal.solve.normal_equations`, the
points in the global block: ``O((C + 3M)^2 V)`` a step). The board's position, orientation and scale are the poses'
(a similarity of every point moved with the inverse of every pose predicts the same pixels): seven coordinates are
held at their nominal values, the gauge (:func:`gauge_mask`): all three of the first point, all three of the point
farthest from it (its distance, the board's scale, stays the nominal one: a print uniformly too large changes only
the poses' translations, not the intrinsics), and of the point farthest from the line through those two, its
coordinate along the target's normal. The intrinsics do not depend on that choice; the deviations do (they are the
board's shape relative to those three points).

What the points' freedom adds to the intrinsics' covariance, ``extra = K_joint - K_fixed`` (the intrinsic block of
the joint least squares' covariance against the one with the points held at their estimates, both at the estimate),
is carried into every sigma (:attr:`TargetPoints.extra`), as an estimated warp's share is.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.base.errors import CalibrationError
from tiltcal.model.parameters import POSE_SIZE, LensModel
from tiltcal.model.rotations import rodrigues
from tiltcal.solve.normal_equations import NormalEquations
from tiltcal.solve.refine import Refinement, ReprojectionProblem, levenberg_marquardt
from tiltcal.solve.view_noise import chi2_tail

__all__ = [
    "MIN_TARGET_VIEWS", "TARGET_P", "TargetPoints", "distinct_points", "gauge_mask", "moved_points",
    "refine_target_points",
]

TARGET_P = 1e-4  # the deviations are "shown" (a warning names them) with their chi-square tail below this
MIN_TARGET_VIEWS = 5  # fewer are refused: 3 views of an exact board gave a chi-square of 420 on 155 and a false verdict
MAX_ITERATIONS = 100


@dataclass(frozen=True)
class TargetPoints:
    """The target's points as the data show them (:func:`refine_target_points`).

    ``nominal_mm`` (M, 3) the distinct points as declared (first appearance order), ``refined_mm`` (M, 3) their
    estimates, ``covariance_mm2`` (M, 3, 3) each point's covariance (0 on the gauge's coordinates), ``fixed``
    (M, 3) the gauge's seven coordinates, ``point_of_row`` (N,) each input row's point; ``extra`` (C, C) what the
    points' freedom adds to the intrinsics' covariance (``model_names`` order); ``chi2`` the deviations' Mahalanobis
    distance from the nominal board, squared, over ``dof = 3 M - 7`` degrees of freedom; ``noise_variance`` the
    joint fit's, px^2 (the points' degrees of freedom counted).
    """

    nominal_mm: np.ndarray
    refined_mm: np.ndarray
    covariance_mm2: np.ndarray
    fixed: np.ndarray
    point_of_row: np.ndarray
    extra: np.ndarray
    model_names: tuple[str, ...]
    chi2: float
    dof: int
    noise_variance: float

    @property
    def deviations_mm(self) -> np.ndarray:
        """(M, 3) refined minus nominal."""
        return self.refined_mm - self.nominal_mm

    @property
    def sigma_mm(self) -> np.ndarray:
        """(M,) each point's RMS 3-D uncertainty, ``sqrt(trace)``."""
        return np.sqrt(np.trace(self.covariance_mm2, axis1=1, axis2=2))

    @property
    def rms_deviation_mm(self) -> float:
        return float(np.sqrt(np.mean(np.sum(self.deviations_mm**2, axis=1))))

    @property
    def p_value(self) -> float:
        """The chi-square tail of :attr:`chi2`: small when the board is not the nominal one."""
        return float(chi2_tail(self.dof, np.array([self.chi2]))[0])

    @property
    def shown(self) -> bool:
        return self.p_value < TARGET_P

    def record(self) -> dict:
        """The JSON-ready ``target_points`` of the calibration file (:mod:`tiltcal.formats.calibration_file`)."""
        sigma = np.sqrt(np.clip(np.diagonal(self.covariance_mm2, axis1=1, axis2=2), 0.0, None))
        return {
            "gauge": "three points held: all of the first and of the farthest from it, the normal coordinate of "
                     "the farthest from their line",
            "fixed": [[int(m), int(a)] for m, a in zip(*np.nonzero(self.fixed))],
            "nominal_mm": self.nominal_mm.tolist(),
            "deviation_mm": self.deviations_mm.tolist(),
            "sigma_mm": sigma.tolist(),
            "rms_deviation_mm": self.rms_deviation_mm,
            "max_deviation_mm": float(np.max(np.linalg.norm(self.deviations_mm, axis=1))),
            "chi2": float(self.chi2),
            "dof": int(self.dof),
            "p_value": self.p_value,
            "shown": bool(self.shown),
        }

    def moved(self, points_w: np.ndarray) -> np.ndarray:
        """``points_w`` (N, 3) with every nominal point found here replaced by its estimate (others as they are)."""
        return moved_points(points_w, self.nominal_mm, self.refined_mm)

    def warnings(self) -> list[dict]:
        """A ``target-points`` warning when the board is not the nominal one beyond chance."""
        if not self.shown:
            return []
        worst = int(np.argmax(np.sum(self.deviations_mm**2, axis=1)))
        at = ", ".join(f"{c:g}" for c in self.nominal_mm[worst])
        message = (
            f"the target is not the one declared: its points deviate by {self.rms_deviation_mm:.3g} mm RMS from the "
            f"nominal ones (at most {np.linalg.norm(self.deviations_mm[worst]):.3g} mm, the point declared at ({at})), "
            f"chi-square {self.chi2:.4g} on {self.dof} degrees of freedom; estimated (--refine-target), its share "
            "in every sigma"
        )
        return [{"code": "target-points", "message": message, "parameters": []}]


def moved_points(points_w: np.ndarray, nominal_mm: np.ndarray, refined_mm: np.ndarray) -> np.ndarray:
    """``points_w`` (N, 3) with every row equal to a point of ``nominal_mm`` (M, 3) replaced by that point's
    ``refined_mm`` (M, 3); the other rows as they are."""
    pw, nominal = np.asarray(points_w, float), np.asarray(nominal_mm, float)
    both, inverse = np.unique(np.vstack([nominal, pw]), axis=0, return_inverse=True)
    inverse = np.ravel(inverse)
    which = np.full(len(both), -1)
    which[inverse[: len(nominal)]] = np.arange(len(nominal))
    found = which[inverse[len(nominal) :]]
    return np.where((found >= 0)[:, None], np.asarray(refined_mm, float)[np.maximum(found, 0)], pw)


def distinct_points(points_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct target points (M, 3), in order of first appearance, and each row's index into them (N,)."""
    pw = np.asarray(points_w, float)
    unique, first, inverse = np.unique(pw, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return unique[order], rank[np.ravel(inverse)]


def gauge_mask(nominal_mm: np.ndarray) -> np.ndarray:
    """(M, 3) bool: the seven coordinates held (module docstring): the first point, the farthest from it, and the
    coordinate along the target's normal of the point farthest from the line through the two.

    Raises
    ------
    CalibrationError
        When the points do not span a plane (fewer than three, or all on one line).
    """
    p = np.asarray(nominal_mm, float)
    fixed = np.zeros(p.shape, bool)
    if len(p) < 3:
        raise CalibrationError(f"--refine-target needs a target of three points or more, got {len(p)}")
    a = 0
    b = int(np.argmax(np.linalg.norm(p - p[a], axis=1)))
    axis = p[b] - p[a]
    off_line = np.cross(p - p[a], axis)
    c = int(np.argmax(np.linalg.norm(off_line, axis=1)))
    normal = np.cross(p[b] - p[a], p[c] - p[a])
    if np.linalg.norm(normal) <= 1e-9 * max(np.linalg.norm(axis), 1e-300) ** 2:
        raise CalibrationError("--refine-target needs a target whose points span a plane; these lie on one line")
    fixed[a] = fixed[b] = True
    fixed[c, int(np.argmax(np.abs(normal)))] = True
    return fixed


@dataclass(frozen=True)
class _TargetProblem:
    """The joint problem: the camera's problem (its points moved each evaluation), each sorted row's point."""

    problem: ReprojectionProblem
    nominal_sorted: np.ndarray  # (N, 3) the nominal point of each sorted row
    point_sorted: np.ndarray  # (N,) the point of each sorted row
    n_points: int

    @property
    def n_global(self) -> int:
        return self.problem.n_intrinsics + 3 * self.n_points

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x of the camera's problem, delta (M, 3))``."""
        c, g = self.problem.n_intrinsics, self.n_global
        return np.concatenate([x[:c], x[g:]]), x[c:g].reshape(-1, 3)

    def evaluate(self, x: np.ndarray, jacobian: bool = True):
        """Residuals (N, 2, sorted) and the normal equations with the points in the global block (module docstring)."""
        cam, delta = self.split(x)
        moved = replace(self.problem, points_w=np.ascontiguousarray(self.nominal_sorted + delta[self.point_sorted]))
        if not jacobian:
            return moved.evaluate(cam, False)
        r, rows = moved.jacobian_rows(cam)
        c, m, n_v = self.problem.n_intrinsics, self.n_points, self.problem.n_views
        view, point = self.problem.view, self.point_sorted
        rot = rodrigues(moved.pose_blocks(cam)[:, :3].copy())[view]
        jc, jp = rows[:, :, :c], rows[:, :, c:]
        jw = rows[:, :, c + 3 :] @ rot  # d prediction / d P_w = d/dt R (P_l = R P_w + t)
        g = self.n_global
        u = np.zeros((g, g))
        u[:c, :c] = np.einsum("nai,naj->ij", jc, jc)
        ce = np.zeros((m, c, 3))
        np.add.at(ce, point, np.einsum("nai,naj->nij", jc, jw))
        u[:c, c:] = ce.transpose(1, 0, 2).reshape(c, 3 * m)
        u[c:, :c] = u[:c, c:].T
        ee = np.zeros((m, 3, 3))
        np.add.at(ee, point, np.einsum("nai,naj->nij", jw, jw))
        diag = c + 3 * np.arange(m)[:, None] + np.arange(3)
        u[diag[:, :, None], diag[:, None, :]] = ee
        w = np.zeros((n_v, g, POSE_SIZE))
        np.add.at(w[:, :c], view, np.einsum("nai,naj->nij", jc, jp))
        we = np.zeros((n_v, m, 3, POSE_SIZE))
        np.add.at(we, (view, point), np.einsum("nai,naj->nij", jw, jp))
        w[:, c:] = we.reshape(n_v, 3 * m, POSE_SIZE)
        v = np.zeros((n_v, POSE_SIZE, POSE_SIZE))
        np.add.at(v, view, np.einsum("nai,naj->nij", jp, jp))
        g_e = np.zeros((m, 3))
        np.add.at(g_e, point, np.einsum("nai,na->ni", jw, r))
        g_c = np.concatenate([np.einsum("nai,na->i", jc, r), g_e.ravel()])
        g_p = np.zeros((n_v, POSE_SIZE))
        np.add.at(g_p, view, np.einsum("nai,na->ni", jp, r))
        return r, NormalEquations(u, w, v, g_c, g_p)


def refine_target_points(
    ref: Refinement, points_w: np.ndarray, pixels: np.ndarray, view: np.ndarray, model: LensModel | None = None
) -> TargetPoints:
    """The target's points estimated with the intrinsics and the poses, from the converged fit ``ref`` of the nominal
    points ``points_w`` (N, 3), ``pixels`` (N, 2) and views ``view`` (N,) (the fit's own points: its inliers), in
    ``ref``'s lens model or ``model`` (every one of its intrinsics estimated, the terms ``ref`` lacks from 0).

    Raises
    ------
    CalibrationError
        With fewer than ``MIN_TARGET_VIEWS`` views; when the points do not span a plane, or the views do not
        determine them (in too few orientations: a combination of the points and the intrinsics is left free).
    """
    nominal, point = distinct_points(points_w)
    fixed = gauge_mask(nominal)
    n_views = len(np.unique(view))
    if n_views < MIN_TARGET_VIEWS:
        raise CalibrationError(f"--refine-target needs {MIN_TARGET_VIEWS} views or more, got {n_views}: fewer do not "
                               "determine the target's points well enough to judge them")
    lens = ref.model if model is None else model
    problem = ReprojectionProblem.from_points(points_w, pixels, view, ref.intrinsics.pixel_size_mm, lens,
                                              ref.intrinsics)
    joint = _TargetProblem(problem, nominal[point][problem.order], point[problem.order], len(nominal))
    c = problem.n_intrinsics
    x0 = np.concatenate([ref.intrinsics.vector(lens.parameter_names), np.zeros(3 * len(nominal)),
                         np.concatenate([p.vector() for p in ref.poses])])
    free_c = ref.free[: ref.model.n_parameters] if model is None else np.ones(c, bool)
    free = np.concatenate([free_c, ~fixed.ravel(), ref.free[ref.model.n_parameters :]])
    x, eq, r, _, _ = levenberg_marquardt(joint.evaluate, x0, free, MAX_ITERATIONS)
    n_free = int(free.sum())
    s2 = float(np.sum(r**2)) / max(r.size - n_free, 1)
    cov = eq.free(free).covariance(s2).intrinsic  # (C + 3M)^2: the intrinsics and the points, the poses marginalised
    points_cov = cov[c:, c:]
    if not np.all(np.isfinite(points_cov)):
        raise CalibrationError(
            "--refine-target: the views do not determine the target's points (a combination of the points and the "
            "intrinsics is left free): give more views, in more orientations"
        )
    held = free.copy()
    held[c : joint.n_global] = False
    fixed_cov = eq.free(held).covariance(s2).intrinsic[:c, :c]
    extra = _psd(cov[:c, :c] - fixed_cov)
    delta = x[c : joint.n_global]
    est = free[c : joint.n_global]
    sub = points_cov[np.ix_(est, est)]
    chi2 = float(delta[est] @ np.linalg.solve(sub, delta[est]))
    blocks = np.zeros((len(nominal), 3, 3))
    idx = 3 * np.arange(len(nominal))[:, None] + np.arange(3)
    blocks[:] = points_cov[idx[:, :, None], idx[:, None, :]]
    return TargetPoints(nominal, nominal + delta.reshape(-1, 3), blocks, fixed, point, extra,
                        tuple(lens.parameter_names), chi2, int(est.sum()), s2)


def _psd(a: np.ndarray) -> np.ndarray:
    """The symmetric part of ``a`` with its negative eigenvalues (rounding) set to zero."""
    w, v = np.linalg.eigh(0.5 * (a + a.T))
    return (v * np.clip(w, 0.0, None)) @ v.T
