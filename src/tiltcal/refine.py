"""Nonlinear refinement (SPEC.md section 5): Levenberg-Marquardt with the analytic Jacobian.

The parameter vector is ``[intrinsics (7, INTRINSIC_NAMES order) | pose of view 0 (rvec, tvec) |
pose of view 1 | ...]``; every view shares the intrinsics. The normal matrix ``J^T J`` is built
view by view (each view touches only the intrinsics and its own pose), so memory grows with the
number of points only through the residual and the per-point Jacobian.

The covariance of the free parameters is ``s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (2N - p)``;
:func:`cramer_rao` evaluates the same ``(J^T J)^-1`` at given (true) parameters with a known noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import INTRINSIC_NAMES, Intrinsics, Pose, project_lens_jacobian
from .rotations import left_jacobian, rodrigues

__all__ = [
    "Refinement",
    "refine",
    "reprojection_residuals",
    "normal_equations",
    "cramer_rao",
    "levenberg_marquardt",
    "N_INTRINSICS",
]

N_INTRINSICS = len(INTRINSIC_NAMES)


@dataclass(frozen=True)
class Refinement:
    """Result of :func:`refine`.

    ``covariance`` is over the full parameter vector; rows and columns of fixed parameters are 0.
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

    @property
    def intrinsic_sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance)[:N_INTRINSICS])


def _unpack(x, pixel_size_mm, n_views):
    intr = Intrinsics.from_vector(x[:N_INTRINSICS], pixel_size_mm)
    poses = x[N_INTRINSICS:].reshape(n_views, 6)
    return intr, poses


def normal_equations(x, points_w, pixels, view, segments, pixel_size_mm, jacobian=True, weights=None):
    """Residual ``r = pixels - projection`` (N, 2), and ``J^T J``, ``J^T r`` of the projection.

    With ``weights`` (N,) the residual and the Jacobian rows of point ``i`` are scaled by
    ``sqrt(w_i)`` (iteratively reweighted least squares for a robust loss).

    ``segments`` are the ``(start, stop)`` rows of each view in the (view-sorted) arrays.
    The rotation columns are first taken in the local form ``d(S P)/dw = -[S P]x`` for
    ``S <- exp([w]x) S``, then mapped to the Rodrigues vector by the left Jacobian of each view
    (``dw = J_l(v) dv``), so no per-point 3 x 3 products are needed.
    """
    n_views = len(segments)
    intr, poses = _unpack(x, pixel_size_mm, n_views)
    q = np.empty_like(points_w)  # S P_w, view by view
    for v, (a, b) in enumerate(segments):
        q[a:b] = points_w[a:b] @ rodrigues(poses[v, :3]).T
    pix, d_int, d_pts = project_lens_jacobian(intr, q + poses[view, 3:], "parameter-major" if jacobian else False)
    r = pixels - pix
    sw = None if weights is None else np.sqrt(weights)
    if sw is not None:
        r = r * sw[:, None]
    if not jacobian:
        return r, None, None
    n13 = N_INTRINSICS + 6
    jac = np.empty((n13, 2, len(q)))  # parameter-major: row k is d(u, v)/d p_k of every point
    jac[:N_INTRINSICS] = d_int
    # row a of d_pts times -[q]x is (q x a): the local rotation columns, for every point at once
    qx, qy, qz = q[:, 0], q[:, 1], q[:, 2]
    ax, ay, az = d_pts
    jac[N_INTRINSICS] = qy * az - qz * ay
    jac[N_INTRINSICS + 1] = qz * ax - qx * az
    jac[N_INTRINSICS + 2] = qx * ay - qy * ax
    jac[N_INTRINSICS + 3 :] = d_pts
    if sw is not None:
        jac *= sw
    npar = N_INTRINSICS + 6 * n_views
    jtj = np.zeros((npar, npar))
    jtr = np.zeros(npar)
    t = np.eye(n13)
    for v, (a, b) in enumerate(segments):
        jv = jac[:, :, a:b].reshape(n13, -1)
        t[N_INTRINSICS : N_INTRINSICS + 3, N_INTRINSICS : N_INTRINSICS + 3] = left_jacobian(poses[v, :3])
        idx = np.r_[0:N_INTRINSICS, N_INTRINSICS + 6 * v : N_INTRINSICS + 6 * v + 6]
        jtj[np.ix_(idx, idx)] += t.T @ (jv @ jv.T) @ t
        jtr[idx] += t.T @ (jv @ r[a:b].T.reshape(-1))
    return r, jtj, jtr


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


def _sorted_views(view):
    order = np.argsort(view, kind="stable")
    v_sorted = view[order]
    starts = np.flatnonzero(np.r_[True, v_sorted[1:] != v_sorted[:-1]])
    stops = np.r_[starts[1:], len(v_sorted)]
    return order, np.repeat(np.arange(len(starts)), stops - starts), list(zip(starts, stops))


def refine(
    points_w: np.ndarray,
    pixels: np.ndarray,
    view: np.ndarray,
    intrinsics: Intrinsics,
    poses: tuple[Pose, ...] | list[Pose],
    free_intrinsics: tuple[bool, ...] | np.ndarray = (True,) * 7,
    free_poses: np.ndarray | None = None,
    max_iterations: int = 100,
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
    pw = np.asarray(points_w, float)
    pix = np.asarray(pixels, float)
    order, vs, segments = _sorted_views(np.asarray(view))
    if len(segments) != len(poses):
        raise ValueError("every pose must have points")
    pw_s, pix_s = pw[order], pix[order]
    n_views = len(poses)
    x0 = np.concatenate([intrinsics.vector()] + [p.vector() for p in poses])
    free = np.concatenate(
        [
            np.asarray(free_intrinsics, bool),
            np.ones(6 * n_views, bool) if free_poses is None else np.asarray(free_poses, bool).ravel(),
        ]
    )
    size = intrinsics.pixel_size_mm

    w_s = None if weights is None else np.asarray(weights, float)[order]

    def evaluate(x, jac):
        return normal_equations(x, pw_s, pix_s, vs, segments, size, jac, w_s)

    x, jtj, r, it, ok = levenberg_marquardt(evaluate, x0, free, max_iterations, ftol=ftol)
    if w_s is not None:
        r = normal_equations(x, pw_s, pix_s, vs, segments, size, False)[0]
    idx = np.flatnonzero(free)
    dof = max(r.size - idx.size, 1)
    s2 = float(np.sum(r**2)) / dof
    cov = np.zeros((x.size, x.size))
    a = jtj[np.ix_(idx, idx)]
    cov[np.ix_(idx, idx)] = s2 * _inverse(a)
    intr, pose_arr = _unpack(x, size, n_views)
    res = np.empty_like(r)
    res[order] = r
    sq = np.sum(r**2, axis=1)
    view_rms = np.array([np.sqrt(sq[a:b].mean()) for a, b in segments])
    return Refinement(
        intr,
        tuple(Pose.from_arrays(p[:3], p[3:]) for p in pose_arr),
        res,
        float(np.sqrt(sq.mean())),
        view_rms,
        cov,
        free,
        it,
        ok,
    )


def reprojection_residuals(points_w, pixels, view, intrinsics: Intrinsics, poses) -> np.ndarray:
    """Measured minus projected pixels ``(N, 2)``, in the input order."""
    pw = np.asarray(points_w, float)
    order, vs, segments = _sorted_views(np.asarray(view))
    x = np.concatenate([intrinsics.vector()] + [p.vector() for p in poses])
    r = normal_equations(x, pw[order], np.asarray(pixels, float)[order], vs, segments, intrinsics.pixel_size_mm, False)[
        0
    ]
    out = np.empty_like(r)
    out[order] = r
    return out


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
    points_w, view, intrinsics: Intrinsics, poses, noise_px: float, free_intrinsics=(True,) * 7
) -> np.ndarray:
    """Cramér-Rao covariance ``noise^2 (J^T J)^-1`` of the free parameters at the given truth."""
    pw = np.asarray(points_w, float)
    order, vs, segments = _sorted_views(np.asarray(view))
    x = np.concatenate([intrinsics.vector()] + [p.vector() for p in poses])
    _, jtj, _ = normal_equations(x, pw[order], np.zeros((len(pw), 2)), vs, segments, intrinsics.pixel_size_mm)
    free = np.concatenate([np.asarray(free_intrinsics, bool), np.ones(6 * len(poses), bool)])
    idx = np.flatnonzero(free)
    cov = np.zeros_like(jtj)
    cov[np.ix_(idx, idx)] = noise_px**2 * _inverse(jtj[np.ix_(idx, idx)])
    return cov
