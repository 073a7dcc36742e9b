"""Parameters beside the lens: a step on them with every other parameter refitted (docs/model.md section 6).

An imperfection of the capture (a pixel pitch ratio typed wrong, a board that is not flat) is a parameter
``e`` (k,) the fit does not hold free. At a converged fit with Jacobian ``J`` (every intrinsic and pose) and
the columns ``j = d prediction / d e`` (2N, k), the Gauss-Newton step on ``(x, e)`` together gives, with
``D = (J^T J)^-1 J^T j`` (P, k) and the Schur complement ``S = j^T j - j^T J D`` (k, k):

    e^ = S^-1 (j^T r - D^T J^T r),   cov(e^) = s^2 S^-1,   d x / d e = -D,

the estimate of ``e`` with everything else refitted to first order, its covariance (the profile's, which for a
linear model is the marginal) and how every intrinsic moves with it. One solve of the fit's own normal
equations (:class:`~tiltcal.solve.normal_equations.NormalEquations`, a right-hand side per column) and one pass
over the views for ``J^T j``: no refit. :mod:`tiltcal.solve.pixel_aspect` and :mod:`tiltcal.solve.target_warp`
iterate it with a refit at the estimate while the step is large (the model is not linear that far).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.model.covariance import mahalanobis
from tiltcal.model.rotations import rodrigues
from tiltcal.solve.model_selection import group_sums
from tiltcal.solve.refine import Refinement, ReprojectionProblem
from tiltcal.solve.view_noise import inflation, widened

__all__ = ["NuisanceStep", "PointJacobians", "point_jacobians", "nuisance_step"]

NOISE_FLOOR_PX = 1e-9  # as the tilt evidence's: a residual scale below this is rounding


@dataclass(frozen=True)
class NuisanceStep:
    """:func:`nuisance_step`'s result: ``step`` (k,), its ``covariance`` (k, k) and ``sensitivity`` (k, C), the
    change of each of the fit's intrinsics per unit of each parameter (``-D``'s intrinsic rows)."""

    step: np.ndarray
    covariance: np.ndarray
    sensitivity: np.ndarray
    view_scores: np.ndarray | None = None  # (V, k): each view's share of the score, sum_n (j - J D)_n . r_n
    noise_variance: float = 1.0  # the s^2 of covariance = s^2 S^-1

    def cluster_ratio(self, groups: np.ndarray | None = None) -> np.ndarray:
        """(k,): the step's cluster-robust variance over its model one, the views of one pose (``groups``, (V,))
        summed: ``diag(S^-1 (sum_g u_g u_g^T) S^-1) / diag(s^2 S^-1)``, ``u_g`` the views' scores. About 1 with
        independent errors (the fit's leverage within a view neglected: slightly less); errors correlated within
        views make it larger, and the step's sigma then too small by its square root (as
        :func:`~tiltcal.solve.view_noise.cluster_ratios` for the intrinsics)."""
        u = self.view_scores if groups is None else group_sums(self.view_scores, groups)
        model = np.diag(self.covariance)
        inv = self.covariance / max(self.noise_variance, 1e-300)
        robust = np.einsum("ik,gk,gl,il->i", inv, u, u, inv)
        with np.errstate(divide="ignore", invalid="ignore"):
            return robust / model

    def cluster_covariance(self, groups: np.ndarray | None, widen: float = 1.0) -> np.ndarray:
        """:attr:`covariance` widened for errors correlated within views: each parameter's variance times the larger
        of ``widen`` (the focal length's widening) and its own :func:`~tiltcal.solve.view_noise.inflation` of
        :meth:`cluster_ratio` over the poses ``groups`` (V,; None: ``widen`` alone). The focal length's alone was
        not enough: 11 2.5-D views with smooth errors per image of 1-3 times the noise showed a stretch beyond
        ``target_warp.STRETCH_Z`` in 3 of 20 captures of a flat-printed target (the fitted stretch then left a
        pattern common to every view), and a pitch ratio estimated 9 sigma from the truth."""
        factor = np.full(len(self.step), max(float(widen), 1.0))
        if groups is not None and self.view_scores is not None:
            factor = np.maximum(factor, inflation(self.cluster_ratio(groups), int(np.max(groups)) + 1))
        return widened(self.covariance, factor)

    @property
    def z(self) -> float:
        """The step's Mahalanobis length: how many (joint) sigmas from the value it was taken at."""
        return mahalanobis(self.step, self.covariance)


@dataclass(frozen=True)
class PointJacobians:
    """The derivatives of every point's predicted pixel at a fit (:func:`point_jacobians`), in the fit's point order:
    ``d_intrinsics`` (N, 2, C), ``d_pose`` (N, 2, 6) of its view's pose (rvec, tvec), ``d_world`` (N, 2, 3) of the
    world point, ``pixels`` (N, 2) the prediction."""

    d_intrinsics: np.ndarray
    d_pose: np.ndarray
    d_world: np.ndarray
    pixels: np.ndarray


def point_jacobians(ref: Refinement, points_w: np.ndarray, view: np.ndarray) -> PointJacobians:
    """:class:`PointJacobians` of the points ``points_w`` of the views ``view`` (N,) at ``ref``, all views at once:
    the refinement's own rows (:meth:`~tiltcal.solve.refine.ReprojectionProblem.jacobian_rows`), the world point's
    by ``d/dP_w = d/dt S`` (``P_l = S P_w + t``)."""
    pw, view = np.asarray(points_w, float), np.asarray(view)
    problem = ReprojectionProblem.from_points(pw, None, view, ref.intrinsics.pixel_size_mm, ref.model, ref.intrinsics)
    r, rows = problem.jacobian_rows(problem.pack(ref.intrinsics, ref.poses))
    rows, predicted = problem.to_input_order(rows), problem.to_input_order(-r)  # r = 0 - prediction
    n_c = ref.model.n_parameters
    rot = rodrigues(np.array([p.rvec for p in ref.poses], float).reshape(-1, 3))[view]
    return PointJacobians(rows[:, :, :n_c], rows[:, :, n_c:], rows[:, :, n_c + 3 :] @ rot, predicted)


def nuisance_step(
    ref: Refinement, points_w, view, columns: np.ndarray, jacobians: PointJacobians | None = None
) -> NuisanceStep:
    """The Gauss-Newton step on the parameters whose prediction derivatives are ``columns`` (N, 2, k) (module
    docstring), at the converged fit ``ref`` of ``points_w`` with the views ``view`` (the fit's own points and
    order: its residuals and normal equations). ``jacobians``: :func:`point_jacobians`' output, if at hand."""
    columns = np.asarray(columns, float)
    k = columns.shape[-1]
    eq = ref.normal_equations
    n_c = eq.n_intrinsics
    jac = jacobians or point_jacobians(ref, points_w, view)
    view = np.asarray(view)
    g_c = np.einsum("nac,nak->kc", jac.d_intrinsics, columns)
    g_p = np.zeros((eq.n_views, 6, k))
    np.add.at(g_p, np.asarray(view), np.einsum("nap,nak->npk", jac.d_pose, columns))  # each view's J_p^T j
    g_p = g_p.transpose(2, 0, 1)  # (k, V, 6)
    free = ref.free
    d = np.array([
        replace(eq, g_c=g_c[i], g_p=g_p[i], u_views=None, g_views=None).free(free).step(0.0)[0] for i in range(k)
    ])  # (k, P): (J^T J)^-1 J^T j
    g = np.concatenate([g_c, g_p.reshape(k, -1)], axis=1) * free  # J^T j over the free parameters
    schur = np.einsum("nak,nal->kl", columns, columns) - g @ d.T
    jr = np.einsum("nak,na->k", columns, ref.residuals_px)
    jtr = np.concatenate([eq.g_c, eq.g_p.ravel()]) * free  # J^T r of the fit (0 at its minimum, kept for rigour)
    s2 = max(ref.parameter_covariance.noise_variance, NOISE_FLOOR_PX**2)  # noise-free data: rounding is no evidence
    try:
        inv = np.linalg.inv(0.5 * (schur + schur.T))
    except np.linalg.LinAlgError:
        inv = np.full((k, k), np.inf)
    step = inv @ (jr - d @ jtr)
    poses = d[:, n_c:].reshape(k, eq.n_views, 6)[:, view]  # (k, N, 6): each point's view's rows of D
    reduced = columns - np.einsum("nac,kc->nak", jac.d_intrinsics, d[:, :n_c]) - np.einsum(
        "nap,knp->nak", jac.d_pose, poses)  # j - J D: the part of j the fit's parameters cannot take up
    scores = np.einsum("nak,na->nk", reduced, ref.residuals_px)
    view_scores = np.stack([np.bincount(view, scores[:, i], minlength=eq.n_views) for i in range(k)], axis=1)
    return NuisanceStep(step, s2 * inv, -d[:, :n_c], view_scores, s2)
