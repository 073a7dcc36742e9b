"""Nonlinear refinement (docs/model.md section 5): Levenberg-Marquardt with the analytic Jacobian.

:class:`ReprojectionProblem` owns one reprojection problem: the points sorted by view, each view's
``segments`` (``(start, stop)`` rows of the sorted arrays), the parameter vector's layout
(:mod:`tiltcal.parameters`: intrinsics, then one pose block per view) with its pack and unpack, the
evaluation of residuals and normal equations, and the way back to the caller's point order. Every
view shares the intrinsics. The normal matrix ``J^T J`` is built view by view (each view touches
only the intrinsics and its own pose), so memory grows with the number of points only through the
residual and the per-point Jacobian.

The covariance of the free parameters is ``s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (2N - p)``;
:func:`cramer_rao` evaluates the same ``(J^T J)^-1`` at given (true) parameters with a known noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Intrinsics, Pose, project_lens_jacobian
from .parameters import N_INTRINSICS, POSE_SIZE, ROTATION
from .rotations import left_jacobian, rodrigues

__all__ = [
    "Refinement",
    "ReprojectionProblem",
    "refine",
    "reprojection_residuals",
    "cramer_rao",
    "levenberg_marquardt",
]


@dataclass(frozen=True)
class Refinement:
    """Result of :func:`refine`.

    ``covariance`` is over the full parameter vector (rows and columns of fixed parameters are 0),
    ``normal_matrix`` the ``J^T J`` it came from (same layout, every parameter).
    """

    intrinsics: Intrinsics
    poses: tuple[Pose, ...]
    residuals_px: np.ndarray  # (N, 2), measured - projected, in the caller's point order
    rms_px: float
    view_rms_px: np.ndarray
    covariance: np.ndarray
    free: np.ndarray
    iterations: int
    converged: bool
    normal_matrix: np.ndarray | None = None

    @property
    def intrinsic_covariance(self) -> np.ndarray:
        """The intrinsics' block of ``covariance``, (7, 7) in ``INTRINSIC_NAMES`` order."""
        return self.covariance[:N_INTRINSICS, :N_INTRINSICS]

    @property
    def intrinsic_sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.intrinsic_covariance))


@dataclass(frozen=True)
class ReprojectionProblem:
    """Points, pixels and views of one refinement, sorted by view once.

    Build it with :meth:`from_points`; ``order`` maps the sorted rows to the caller's rows
    (``sorted = input[order]``), ``segments`` are the ``(start, stop)`` rows of each view in the
    sorted arrays, ``view`` the view index of every sorted row.
    """

    points_w: np.ndarray  # (N, 3), sorted by view
    pixels: np.ndarray  # (N, 2), sorted by view
    view: np.ndarray  # (N,), sorted
    order: np.ndarray  # (N,): sorted row i is input row order[i]
    segments: tuple[tuple[int, int], ...]
    pixel_size_mm: tuple[float, float]

    @classmethod
    def from_points(cls, points_w, pixels, view, pixel_size_mm) -> ReprojectionProblem:
        """``view`` (N,) holds ``0..V-1``; every index must have points."""
        view = np.asarray(view)
        order = np.argsort(view, kind="stable")
        v_sorted = view[order]
        starts = np.flatnonzero(np.r_[True, v_sorted[1:] != v_sorted[:-1]])
        stops = np.r_[starts[1:], len(v_sorted)]
        pix = np.zeros((len(view), 2)) if pixels is None else np.asarray(pixels, float)[order]
        return cls(
            np.asarray(points_w, float)[order],
            pix,
            np.repeat(np.arange(len(starts)), stops - starts),
            order,
            tuple((int(a), int(b)) for a, b in zip(starts, stops)),
            (float(pixel_size_mm[0]), float(pixel_size_mm[1])),
        )

    @property
    def n_views(self) -> int:
        return len(self.segments)

    @property
    def n_parameters(self) -> int:
        return N_INTRINSICS + POSE_SIZE * self.n_views

    def pack(self, intrinsics: Intrinsics, poses) -> np.ndarray:
        """The parameter vector of ``intrinsics`` and one pose per view."""
        if len(poses) != self.n_views:
            raise ValueError(f"{len(poses)} poses for {self.n_views} views: every pose must have points")
        return np.concatenate([intrinsics.vector()] + [p.vector() for p in poses])

    def unpack(self, x: np.ndarray) -> tuple[Intrinsics, tuple[Pose, ...]]:
        """Inverse of :meth:`pack`."""
        blocks = self.pose_blocks(x)
        return Intrinsics.from_vector(x[:N_INTRINSICS], self.pixel_size_mm), tuple(
            Pose.from_arrays(b[:3], b[3:]) for b in blocks
        )

    def pose_blocks(self, x: np.ndarray) -> np.ndarray:
        """The poses of ``x`` as a (V, 6) array (a view, no copy)."""
        return x[N_INTRINSICS:].reshape(self.n_views, POSE_SIZE)

    def free_mask(self, free_intrinsics, free_poses=None) -> np.ndarray:
        """The mask of estimated parameters: ``free_intrinsics`` (7,), ``free_poses`` (V, 6) or all."""
        poses = np.ones(POSE_SIZE * self.n_views, bool) if free_poses is None else np.asarray(free_poses, bool).ravel()
        return np.concatenate([np.asarray(free_intrinsics, bool), poses])

    def to_input_order(self, rows: np.ndarray) -> np.ndarray:
        """Per-point rows of the sorted problem back in the caller's order."""
        out = np.empty_like(rows)
        out[self.order] = rows
        return out

    def view_rms(self, residuals_sorted: np.ndarray) -> np.ndarray:
        """RMS of the 2-D residual norm of each view, (V,)."""
        starts, stops = np.array(self.segments).T
        return np.sqrt(np.add.reduceat(np.sum(residuals_sorted**2, axis=1), starts) / (stops - starts))

    def evaluate(self, x: np.ndarray, jacobian: bool = True, weights: np.ndarray | None = None):
        """Residual ``r = pixels - projection`` (N, 2, sorted), and ``J^T J``, ``J^T r`` of the projection.

        With ``weights`` (N, sorted) the residual and the Jacobian rows of point ``i`` are scaled by
        ``sqrt(w_i)`` (iteratively reweighted least squares for a robust loss).

        The rotation columns are first taken in the local form ``d(S P)/dw = -[S P]x`` for
        ``S <- exp([w]x) S``, then mapped to the Rodrigues vector by the left Jacobian of each view
        (``dw = J_l(v) dv``), so no per-point 3 x 3 products are needed.
        """
        intr = Intrinsics.from_vector(x[:N_INTRINSICS], self.pixel_size_mm)
        poses = self.pose_blocks(x)
        q = np.empty_like(self.points_w)  # S P_w, view by view
        for v, (a, b) in enumerate(self.segments):
            q[a:b] = self.points_w[a:b] @ rodrigues(poses[v, :3]).T
        mode = "parameter-major" if jacobian else False
        pix, d_int, d_pts = project_lens_jacobian(intr, q + poses[self.view, 3:], mode)
        r = self.pixels - pix
        sw = None if weights is None else np.sqrt(weights)
        if sw is not None:
            r = r * sw[:, None]
        if not jacobian:
            return r, None, None
        n_block = N_INTRINSICS + POSE_SIZE
        rot = N_INTRINSICS + np.array(ROTATION)
        jac = np.empty((n_block, 2, len(q)))  # parameter-major: row k is d(u, v)/d p_k of every point
        jac[:N_INTRINSICS] = d_int
        # row a of d_pts times -[q]x is (q x a): the local rotation columns, for every point at once
        qx, qy, qz = q[:, 0], q[:, 1], q[:, 2]
        ax, ay, az = d_pts
        jac[rot[0]] = qy * az - qz * ay
        jac[rot[1]] = qz * ax - qx * az
        jac[rot[2]] = qx * ay - qy * ax
        jac[N_INTRINSICS + 3 :] = d_pts
        if sw is not None:
            jac *= sw
        jtj = np.zeros((self.n_parameters, self.n_parameters))
        jtr = np.zeros(self.n_parameters)
        t = np.eye(n_block)
        for v, (a, b) in enumerate(self.segments):
            jv = jac[:, :, a:b].reshape(n_block, -1)
            t[rot[0] : rot[-1] + 1, rot[0] : rot[-1] + 1] = left_jacobian(poses[v, :3])
            start = N_INTRINSICS + POSE_SIZE * v
            idx = np.r_[0:N_INTRINSICS, start : start + POSE_SIZE]
            jtj[np.ix_(idx, idx)] += t.T @ (jv @ jv.T) @ t
            jtr[idx] += t.T @ (jv @ r[a:b].T.reshape(-1))
        return r, jtj, jtr

    def residuals(self, intrinsics: Intrinsics, poses) -> np.ndarray:
        """Measured minus projected pixels ``(N, 2)`` in the caller's order."""
        return self.to_input_order(self.evaluate(self.pack(intrinsics, poses), False)[0])


def levenberg_marquardt(evaluate, x0, free, max_iterations=100, ftol=1e-6, xtol=1e-10):
    """Minimise ``|r(x)|^2`` over ``x[free]`` with Marquardt's diagonal damping.

    Stops when a step lowers the cost by less than ``ftol`` times the residual variance
    ``|r|^2 / (m - n)``: the step then moved the parameters by about ``sqrt(ftol)`` (0.001) of
    their standard deviation or less. Also stops on a relative step below ``xtol`` or when no
    step lowers the cost (converged to machine precision, e.g. on noise-free data).

    ``evaluate(x, jacobian)`` returns ``(r, JtJ, Jtr)`` where ``J = dr/dx`` of the model
    *prediction* (so the Gauss-Newton step is ``+(JtJ)^-1 Jtr`` for ``r = data - prediction``).
    Returns ``(x, JtJ, r, iterations, converged)``.
    """
    x = np.array(x0, float)
    idx = np.flatnonzero(free)
    r, jtj, jtr = evaluate(x, True)
    cost = float(np.sum(r**2))
    mu = 1e-6
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (the count is returned)
        a = jtj[np.ix_(idx, idx)]
        g = jtr[idx]
        d = np.diag(a).copy()
        d[d <= 0] = 1.0
        improved = False
        for trial in range(30):
            try:
                step = np.linalg.solve(a + mu * np.diag(d), g)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            if not np.all(np.isfinite(step)):  # degenerate data: damp harder, never evaluate a non-finite x
                mu *= 10.0
                continue
            x_new = x.copy()
            x_new[idx] += step
            # the first trial usually succeeds: evaluate its Jacobian with it (one projection saved)
            r_new, jtj_new, jtr_new = evaluate(x_new, trial == 0)
            cost_new = float(np.sum(r_new**2)) if np.all(np.isfinite(r_new)) else np.inf
            if cost_new <= cost:
                improved = True
                break
            mu *= 10.0
        if not improved:
            converged = True  # no descent direction left at machine precision
            break
        small_step = np.all(np.abs(step) <= xtol * (np.abs(x[idx]) + xtol))
        small_cost = cost - cost_new <= ftol * cost_new / max(r.size - idx.size, 1)
        x = x_new
        r, jtj, jtr = (r_new, jtj_new, jtr_new) if jtj_new is not None else evaluate(x, True)
        cost = float(np.sum(r**2))
        mu = max(mu / 10.0, 1e-12)
        if small_step or small_cost:
            converged = True
            break
    return x, jtj, r, it, converged


def refine(
    points_w: np.ndarray,
    pixels: np.ndarray,
    view: np.ndarray,
    intrinsics: Intrinsics,
    poses: tuple[Pose, ...] | list[Pose],
    free_intrinsics: tuple[bool, ...] | np.ndarray = (True,) * N_INTRINSICS,
    free_poses: np.ndarray | None = None,
    max_iterations: int = 300,
    weights: np.ndarray | None = None,
    ftol: float = 1e-6,
) -> Refinement:
    """Refine intrinsics and poses by minimising the pixel reprojection error.

    Parameters
    ----------
    view : (N,) int array
        Index ``0..V-1`` of each point's pose in ``poses``.
    free_intrinsics : 7 bools
        Which of ``INTRINSIC_NAMES`` are estimated (RAC fixes ``rho, sigma`` at their value).
    free_poses : (V, 6) bool array, optional
        Which pose parameters are estimated (default: all).
    weights : (N,) array, optional
        Per-point weights of the squared residual (a robust loss by reweighting). The returned
        residuals are unweighted; the covariance is that of the weighted problem.
    ftol : float
        Stop when a step lowers the cost by less than ``ftol`` residual variances (see
        :func:`levenberg_marquardt`): 1e-6 moves the parameters by 0.001 sigma at most.
    """
    problem = ReprojectionProblem.from_points(points_w, pixels, view, intrinsics.pixel_size_mm)
    x0 = problem.pack(intrinsics, poses)
    free = problem.free_mask(free_intrinsics, free_poses)
    w_s = None if weights is None else np.asarray(weights, float)[problem.order]
    evaluate = lambda x, jac: problem.evaluate(x, jac, w_s)  # noqa: E731
    x, jtj, r, it, ok = levenberg_marquardt(evaluate, x0, free, max_iterations, ftol)
    if w_s is not None:
        r = problem.evaluate(x, False)[0]
    idx = np.flatnonzero(free)
    s2 = float(np.sum(r**2)) / max(r.size - idx.size, 1)
    cov = np.zeros((x.size, x.size))
    cov[np.ix_(idx, idx)] = s2 * _inverse(jtj[np.ix_(idx, idx)])
    intr, pose_tuple = problem.unpack(x)
    return Refinement(
        intr,
        pose_tuple,
        problem.to_input_order(r),
        float(np.sqrt(np.mean(np.sum(r**2, axis=1)))),
        problem.view_rms(r),
        cov,
        free,
        it,
        ok,
        jtj,
    )


def reprojection_residuals(points_w, pixels, view, intrinsics: Intrinsics, poses) -> np.ndarray:
    """Measured minus projected pixels ``(N, 2)``, in the input order."""
    problem = ReprojectionProblem.from_points(points_w, pixels, view, intrinsics.pixel_size_mm)
    return problem.residuals(intrinsics, poses)


def _inverse(a: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive (semi-)definite matrix, scaled for conditioning.

    Directions the matrix does not constrain at all (eigenvalue below 1e-15 of the largest after
    scaling) give an infinite variance to every parameter they involve, never a false zero.
    """
    d = np.sqrt(np.maximum(np.diag(a), 1e-300))
    w, v = np.linalg.eigh(a / np.outer(d, d))
    small = w <= 1e-15 * max(w[-1], 1e-300)
    inv = (v[:, ~small] / w[~small]) @ v[:, ~small].T / np.outer(d, d)
    free = np.sum(v[:, small] ** 2, axis=1) > 1e-6
    inv[free, :] = np.nan
    inv[:, free] = np.nan
    inv[free, free] = np.inf
    return inv


def cramer_rao(
    points_w, view, intrinsics: Intrinsics, poses, noise_px: float, free_intrinsics=(True,) * N_INTRINSICS
) -> np.ndarray:
    """Cramér-Rao covariance ``noise^2 (J^T J)^-1`` of the free parameters at the given truth."""
    problem = ReprojectionProblem.from_points(points_w, None, view, intrinsics.pixel_size_mm)
    _, jtj, _ = problem.evaluate(problem.pack(intrinsics, poses))
    idx = np.flatnonzero(problem.free_mask(free_intrinsics))
    cov = np.zeros_like(jtj)
    cov[np.ix_(idx, idx)] = noise_px**2 * _inverse(jtj[np.ix_(idx, idx)])
    return cov
