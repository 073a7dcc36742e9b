"""A target's points estimated with the camera (``--refine-target``; OpenCV's ``calibrateCameraRO``; docs/model.md).

A printed board is not the one declared: a print stretched 0.3 % in one axis, a laser-cut plate whose holes
wander, a board bowed in a way no two-parameter warp (:mod:`tiltcal.solve.target_warp`) describes. Every view
sees the same points, so their positions are estimable with the intrinsics and the poses: the parameter vector is
the single camera's with each distinct target point's displacement ``delta_m`` (3,) appended to the intrinsics'
block, ``P_m = P_m^nominal + delta_m``,

    x = [intrinsics (C) | delta_0 ... delta_{M-1} (3M) | pose 0 | ... | pose V-1],

one Levenberg-Marquardt refinement over all of it, each step with the points eliminated first
(:class:`PointNormalEquations`: ``O(M (C + 6V)^2)``). The board's position, orientation and scale are the poses'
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
from tiltcal.solve.normal_equations import UNCONSTRAINED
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
    estimates, ``covariance_mm2`` (M, 3, 3) each point's covariance (0 on the coordinates held), ``fixed``
    (M, 3) the coordinates held: the gauge's seven, and every coordinate of a point seen in one view only (it could
    lie anywhere along its ray); ``point_of_row`` (N,) each input row's point; ``extra`` (C, C) what the
    points' freedom adds to the intrinsics' covariance (``model_names`` order); ``chi2`` the deviations' Mahalanobis
    distance from the nominal board, squared, over ``dof`` degrees of freedom (``3 M - 7`` when every point is seen
    twice or more); ``noise_variance`` the
    joint fit's, px^2 (the points' degrees of freedom counted); ``aspect_widening`` how much the points' freedom
    widens the variance of the pixel pitch ratio (:meth:`_TargetProblem.aspect_widening`: a print stretched along
    one axis and a pitch ratio typed wrong differ only through the board's turns in the image); ``rss`` the joint
    fit's sum of squares, px^2 (models compare by it).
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
    aspect_widening: float = 1.0
    rss: float = 0.0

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
                     "the farthest from their line; a point seen in one view held too",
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
class PointNormalEquations:
    """``J^T J`` and ``J^T r`` of the joint problem in blocks, the parameter vector ``[intrinsics (C) | points (3M) |
    poses (6V)]``: ``u`` (C, C), ``ce`` (M, C, 3) intrinsics-point, ``ee`` (M, 3, 3) each point's own, ``wc`` (V, C,
    6) intrinsics-pose, ``we`` (V, M, 3, 6) point-pose, ``v`` (V, 6, 6); ``g_c`` (C,), ``g_e`` (M, 3), ``g_p``
    (V, 6).

    A step eliminates the points first (each a 3 x 3 block: bundle adjustment's Schur complement), leaving the
    dense system of the intrinsics and the poses, ``S = A_yy - A_ye E^-1 A_ey`` (``(C + 6V)^2``): ``O(M (C + 6V)^2)``
    a step, linear in the points (a 30 x 30 board in 20 views: the dense global block took 107 s).
    """

    u: np.ndarray
    ce: np.ndarray
    ee: np.ndarray
    wc: np.ndarray
    we: np.ndarray
    v: np.ndarray
    g_c: np.ndarray
    g_e: np.ndarray
    g_p: np.ndarray

    @property
    def sizes(self) -> tuple[int, int, int]:
        """``(C, M, V)``."""
        return self.u.shape[0], self.ee.shape[0], self.v.shape[0]

    def _blocks(self, free: np.ndarray):
        """``A_yy`` (Y, Y) over ``y = [intrinsics | poses]``, ``A_ye`` (Y, M, 3), ``E`` (M, 3, 3), ``g_y``, ``g_e`` with
        the fixed parameters' rows and columns zero, and the masks."""
        c, m, n_v = self.sizes
        free = np.asarray(free, bool)
        fy = np.concatenate([free[:c], free[c + 3 * m :]])
        fe = free[c : c + 3 * m].reshape(m, 3)
        ny = c + POSE_SIZE * n_v
        a_yy = np.zeros((ny, ny))
        a_yy[:c, :c] = self.u
        a_yy[:c, c:] = self.wc.transpose(1, 0, 2).reshape(c, -1)
        a_yy[c:, :c] = a_yy[:c, c:].T
        idx = c + POSE_SIZE * np.arange(n_v)[:, None] + np.arange(POSE_SIZE)
        a_yy[idx[:, :, None], idx[:, None, :]] = self.v
        a_ye = np.concatenate([self.ce.transpose(1, 0, 2), self.we.transpose(0, 3, 1, 2).reshape(-1, m, 3)])
        a_yy *= np.outer(fy, fy)
        a_ye = a_ye * fy[:, None, None] * fe[None]
        ee = self.ee * (fe[:, :, None] & fe[:, None, :])
        g_y = np.concatenate([self.g_c, self.g_p.ravel()]) * fy
        return a_yy, a_ye, ee, g_y, self.g_e * fe, fy, fe

    def damped_step(self, free: np.ndarray, mu: float) -> tuple[np.ndarray, float]:
        """The Levenberg-Marquardt step ``(A + mu diag A)^-1 J^T r`` over the whole vector (0 where fixed) and the
        decrease of ``|r|^2`` its linear model predicts, as :meth:`NormalEquations.damped_step`; raises
        ``numpy.linalg.LinAlgError`` when the damped system is singular."""
        a_yy, a_ye, ee, g_y, g_e, fy, fe = self._blocks(free)
        d_y, d_e = np.diag(a_yy).copy(), np.diagonal(ee, axis1=1, axis2=2).copy()
        a_yy[np.diag_indices(len(d_y))] = np.where(fy, d_y * (1.0 + mu), 1.0)
        three = np.arange(3)
        ee[:, three, three] = np.where(fe, d_e * (1.0 + mu), 1.0)
        y, e = _solve(a_yy, a_ye, ee, g_y, g_e)
        c, m, _ = self.sizes
        step = np.concatenate([y[:c], e.ravel(), y[c:]])
        g = np.concatenate([g_y[:c], g_e.ravel(), g_y[c:]])
        damping = np.concatenate([d_y[:c], d_e.ravel(), d_y[c:]])
        return step, float(step @ g + mu * np.sum(damping * step**2))

    def quadratic(self, free: np.ndarray) -> float:
        """``g^T A^-1 g`` over the free parameters of the undamped system and its right-hand side."""
        a_yy, a_ye, ee, g_y, g_e, fy, fe = self._blocks(free)
        a_yy[np.diag_indices(len(fy))] = np.where(fy, np.diag(a_yy), 1.0)
        three = np.arange(3)
        ee[:, three, three] = np.where(fe, np.diagonal(ee, axis1=1, axis2=2), 1.0)
        y, e = _solve(a_yy, a_ye, ee, g_y, g_e)
        return float(y @ g_y + e.ravel() @ g_e.ravel())

    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        """The full ``J^T J`` (P, P) and ``J^T r`` (P,) in the vector's order: for tests and small problems."""
        c, m, n_v = self.sizes
        a_yy, a_ye, _, g_y, _, _, _ = self._blocks(np.ones(c + 3 * m + POSE_SIZE * n_v, bool))
        y = np.r_[np.arange(c), c + 3 * m + np.arange(POSE_SIZE * n_v)]
        e = c + np.arange(3 * m)
        a = np.zeros((len(y) + len(e),) * 2)
        a[np.ix_(y, y)] = a_yy
        a[np.ix_(y, e)] = a_ye.reshape(len(y), -1)
        a[np.ix_(e, y)] = a[np.ix_(y, e)].T
        blocks = c + 3 * np.arange(m)[:, None] + np.arange(3)
        a[blocks[:, :, None], blocks[:, None, :]] = self.ee
        g = np.zeros(len(a))
        g[y], g[e] = g_y, self.g_e.ravel()
        return a, g

    def covariances(self, free: np.ndarray, noise_variance: float):
        """``(K_joint, K_fixed, points, info)`` at the undamped system: the intrinsics' covariance (C, C) with the
        points estimated and with them held, each point's covariance (M, 3, 3) (0 on fixed coordinates), and
        ``info(delta)``, the points' marginal information ``delta^T Sigma_ee^-1 delta`` of a displacement (3M,)
        (``E - A_ey A_yy^-1 A_ye``); None when the system leaves a combination free."""
        a_yy, a_ye, ee, _, _, fy, fe = self._blocks(free)
        a_yy[np.diag_indices(len(fy))] = np.where(fy, np.diag(a_yy), 1.0)
        three = np.arange(3)
        ee[:, three, three] = np.where(fe, np.diagonal(ee, axis1=1, axis2=2), 1.0)
        w = np.linalg.eigvalsh(ee)
        if not np.all(w[:, 0] > UNCONSTRAINED ** 0.5 * w[:, -1]):  # a point the views leave free (rays too alike)
            return None
        try:
            e_inv = np.linalg.inv(ee)
            t = np.einsum("ymk,mkl->yml", a_ye, e_inv)
            schur = a_yy - t.reshape(len(fy), -1) @ a_ye.reshape(len(fy), -1).T
            s_inv, a_inv = _scaled_inverse(schur), _scaled_inverse(a_yy)
        except np.linalg.LinAlgError:
            return None
        if s_inv is None or a_inv is None:
            return None
        c, _, _ = self.sizes
        points = (e_inv + np.einsum("ymk,yz,zml->mkl", t, s_inv, t)) * (fe[:, :, None] & fe[:, None, :])
        ye = a_ye.reshape(len(fy), -1)

        def info(delta: np.ndarray) -> float:
            d = np.asarray(delta, float).reshape(-1, 3) * fe
            b = ye @ d.ravel()
            return float(np.einsum("mk,mkl,ml->", d, ee, d) - b @ a_inv @ b)

        k_joint = noise_variance * s_inv[:c, :c] * np.outer(fy[:c], fy[:c])
        k_fixed = noise_variance * a_inv[:c, :c] * np.outer(fy[:c], fy[:c])
        return k_joint, k_fixed, noise_variance * points, info


def _solve(a_yy, a_ye, ee, g_y, g_e) -> tuple[np.ndarray, np.ndarray]:
    """``A [y; e] = [g_y; g_e]`` with the points' blocks eliminated (:class:`PointNormalEquations`)."""
    e_inv = np.linalg.inv(ee)
    t = np.einsum("ymk,mkl->yml", a_ye, e_inv).reshape(len(g_y), -1)
    schur = a_yy - t @ a_ye.reshape(len(g_y), -1).T
    d = np.sqrt(np.abs(np.diag(schur)))
    d = np.where(d > 0, d, 1.0)
    y = np.linalg.solve(schur / np.outer(d, d), (g_y - t @ g_e.ravel()) / d) / d
    e = np.einsum("mkl,ml->mk", e_inv, g_e - np.einsum("ymk,y->mk", a_ye, y))
    return y, e


def _scaled_inverse(a: np.ndarray) -> np.ndarray | None:
    """The inverse of a symmetric positive matrix by its Jacobi-scaled eigen-decomposition; None when an eigenvalue
    is below ``UNCONSTRAINED`` of the largest (a direction the data leave free)."""
    d = np.sqrt(np.abs(np.diag(a)))
    d = np.where(d > 0, d, 1.0)
    w, vec = np.linalg.eigh(a / np.outer(d, d))
    if not w[0] > UNCONSTRAINED * w[-1]:
        return None
    return (vec / w) @ vec.T / np.outer(d, d)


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

    def aspect_widening(self, x: np.ndarray, free: np.ndarray) -> float:
        """The variance factor of the pixel pitch ratio ``sx / sy`` that the points' freedom adds: its information
        ``j^T j - g^T A^-1 g`` (``j`` the predictions' derivative by the ratio, ``-(u - u0)``, ``g = J^T j``, ``A``
        the normal matrix) with the points held over the same with them estimated, at ``x``."""
        r, eq = self.evaluate(x)
        cam, _ = self.split(x)
        moved_u = self.problem.pixels[:, 0] - r[:, 0]  # the predicted u of each sorted row
        column = np.zeros_like(r)
        column[:, 0] = -(moved_u - self.problem.intrinsics(cam).cod_px[0])
        rows = self._rows(x)
        c = self.problem.n_intrinsics
        jc, jp, jw = rows[:, :, :c], rows[:, :, c : c + POSE_SIZE], rows[:, :, c + POSE_SIZE :]
        g_e = np.zeros_like(eq.g_e)
        np.add.at(g_e, self.point_sorted, np.einsum("nai,na->ni", jw, column))
        g_p = np.zeros_like(eq.g_p)
        np.add.at(g_p, self.problem.view, np.einsum("nai,na->ni", jp, column))
        j = replace(eq, g_c=np.einsum("nai,na->i", jc, column), g_e=g_e, g_p=g_p)  # J^T j in the place of J^T r
        jj = float(np.sum(column**2))
        held = np.asarray(free, bool).copy()
        held[c : self.n_global] = False
        info = [jj - j.quadratic(f) for f in (held, free)]
        return info[0] / info[1] if info[1] > 0 else float("inf")

    def _rows(self, x: np.ndarray) -> np.ndarray:
        """Every sorted row's prediction derivatives (N, 2, C + 6 + 3): intrinsics, pose, world point."""
        cam, delta = self.split(x)
        moved = replace(self.problem, points_w=np.ascontiguousarray(self.nominal_sorted + delta[self.point_sorted]))
        _, rows = moved.jacobian_rows(cam)
        rot = rodrigues(moved.pose_blocks(cam)[:, :3].copy())[self.problem.view]
        return np.concatenate([rows, rows[:, :, -3:] @ rot], axis=2)

    def evaluate(self, x: np.ndarray, jacobian: bool = True):
        """Residuals (N, 2, sorted) and the normal equations in blocks (:class:`PointNormalEquations`)."""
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
        u = np.einsum("nai,naj->ij", jc, jc)
        ce = np.zeros((m, c, 3))
        np.add.at(ce, point, np.einsum("nai,naj->nij", jc, jw))
        ee = np.zeros((m, 3, 3))
        np.add.at(ee, point, np.einsum("nai,naj->nij", jw, jw))
        wc = np.zeros((n_v, c, POSE_SIZE))
        np.add.at(wc, view, np.einsum("nai,naj->nij", jc, jp))
        we = np.zeros((n_v, m, 3, POSE_SIZE))
        np.add.at(we, (view, point), np.einsum("nai,naj->nij", jw, jp))
        v = np.zeros((n_v, POSE_SIZE, POSE_SIZE))
        np.add.at(v, view, np.einsum("nai,naj->nij", jp, jp))
        g_e = np.zeros((m, 3))
        np.add.at(g_e, point, np.einsum("nai,na->ni", jw, r))
        g_p = np.zeros((n_v, POSE_SIZE))
        np.add.at(g_p, view, np.einsum("nai,na->ni", jp, r))
        return r, PointNormalEquations(u, ce, ee, wc, we, v, np.einsum("nai,na->i", jc, r), g_e, g_p)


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
    pairs = np.unique(np.column_stack([point, np.asarray(view)]), axis=0)
    fixed[np.bincount(pairs[:, 0], minlength=len(nominal)) < 2] = True  # seen once: anywhere along its ray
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
    found = eq.covariances(free, s2)
    if found is None:
        raise CalibrationError(
            "--refine-target: the views do not determine the target's points (a combination of the points and the "
            "intrinsics is left free): give more views, in more orientations"
        )
    k_joint, k_fixed, blocks, info = found
    delta = x[c : joint.n_global]
    return TargetPoints(nominal, nominal + delta.reshape(-1, 3), blocks, fixed, point, _psd(k_joint - k_fixed),
                        tuple(lens.parameter_names), info(delta) / s2, int((~fixed).sum()), s2,
                        joint.aspect_widening(x, free), float(np.sum(r**2)))


def _psd(a: np.ndarray) -> np.ndarray:
    """The symmetric part of ``a`` with its negative eigenvalues (rounding) set to zero."""
    w, v = np.linalg.eigh(0.5 * (a + a.T))
    return (v * np.clip(w, 0.0, None)) @ v.T
