"""Nonlinear refinement (docs/model.md section 5): Levenberg-Marquardt with the analytic Jacobian.

:class:`ReprojectionProblem` owns one reprojection problem: the points sorted by view, each view's
``segments`` (``(start, stop)`` rows of the sorted arrays), the parameter vector's layout
(:mod:`tiltcal.model.parameters`: intrinsics, then one pose block per view) with its pack and unpack, the
evaluation of residuals and normal equations, and the way back to the caller's point order. Every
view shares the intrinsics, so the normal equations are an arrow matrix, kept in blocks and solved
through the Schur complement over the poses (:mod:`tiltcal.solve.normal_equations`): time and memory grow
linearly with the number of points and of views.

The covariance of the free parameters is ``s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (2N - p)``;
:func:`cramer_rao_bound` evaluates the same ``(J^T J)^-1`` at given (true) parameters with a known noise.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from tiltcal.base.compiled import kernel
from tiltcal.model.camera import Intrinsics, Pose
from tiltcal.model.parameters import DEFAULT_MODEL, LENS_PARAMETER_NAMES, POSE_SIZE, LensModel, lens_model
from tiltcal.solve.normal_equations import NormalEquations, ParameterCovariance
from tiltcal.solve.views import view_order

_reprojection = kernel("tiltcal.solve._reprojection")

__all__ = [
    "GaussianPrior",
    "Refinement",
    "ReprojectionProblem",
    "refine",
    "reprojection_residuals",
    "cramer_rao_bound",
    "cramer_rao",
    "levenberg_marquardt",
]

@dataclass(frozen=True)
class GaussianPrior:
    """A Gaussian prior on some intrinsics: ``names`` ~ N(``mean``, ``sd``^2), library units (rad for the tilt).

    In the pixel cost it is the residual ``noise_px (mean - value) / sd`` per parameter: the cost
    ``|r|^2 / noise^2 + |(value - mean) / sd|^2`` times ``noise^2``, with ``noise_px`` the pixel noise
    (from a fit without the prior).
    """

    names: tuple[str, ...]
    mean: tuple[float, ...]
    sd: tuple[float, ...]
    noise_px: float

    def __post_init__(self):
        if not (len(self.names) == len(self.mean) == len(self.sd)) or not self.names:
            raise ValueError("a prior needs one mean and one sd per parameter")
        if not all(np.isfinite(self.mean)) or not all(s > 0 and np.isfinite(s) for s in self.sd):
            raise ValueError("a prior's means must be finite and its sds positive")
        if not (self.noise_px > 0 and np.isfinite(self.noise_px)):
            raise ValueError("a prior's noise_px must be positive")

    def weights(self) -> np.ndarray:
        """``(noise_px / sd)^2`` per parameter: the prior's information in the pixel cost."""
        return (self.noise_px / np.asarray(self.sd, float)) ** 2


@dataclass(frozen=True)
class Refinement:
    """Result of :func:`refine`.

    ``parameter_covariance`` holds the covariance of the intrinsics (in ``model.parameter_names``
    order) and, on demand, of the poses (:class:`~tiltcal.solve.normal_equations.ParameterCovariance`);
    ``normal_equations`` the blocks of ``J^T J`` it came from (a prior's information included);
    ``free`` (C + 6V,) marks the estimated parameters.
    """

    intrinsics: Intrinsics
    poses: tuple[Pose, ...]
    residuals_px: np.ndarray  # (N, 2), measured - projected, in the caller's point order
    rms_px: float
    view_rms_px: np.ndarray
    parameter_covariance: ParameterCovariance
    free: np.ndarray
    iterations: int
    converged: bool
    normal_equations: NormalEquations
    model: LensModel = DEFAULT_MODEL
    prior: GaussianPrior | None = None

    @property
    def intrinsic_covariance(self) -> np.ndarray:
        """Covariance of the intrinsics, (C, C) in ``model.parameter_names`` order (the poses marginalised)."""
        return self.parameter_covariance.intrinsic

    @property
    def intrinsic_sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.intrinsic_covariance))

    @property
    def pose_sigma(self) -> np.ndarray:
        """One-sigma of every pose parameter, (V, 6) in ``POSE_NAMES`` order (rad, mm)."""
        return self.parameter_covariance.sigma_poses()

    @property
    def covariance(self) -> np.ndarray:
        """Deprecated: the whole (7 + 6V)^2 covariance; use ``intrinsic_covariance`` or ``parameter_covariance``."""
        warnings.warn(
            "Refinement.covariance builds the whole (C + 6V)^2 matrix and is deprecated; use intrinsic_covariance "
            "or parameter_covariance.pose(v) / .cross(v)",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.parameter_covariance.dense()

    @property
    def normal_matrix(self) -> np.ndarray:
        """Deprecated: the whole ``J^T J``; use ``normal_equations`` (its blocks)."""
        warnings.warn(
            "Refinement.normal_matrix builds the whole (C + 6V)^2 matrix and is deprecated; use normal_equations",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.normal_equations.dense()[0]


@dataclass(frozen=True)
class ReprojectionProblem:
    """Points, pixels and views of one refinement, sorted by view once.

    Build it with :meth:`from_points`; ``order`` maps the sorted rows to the caller's rows
    (``sorted = input[order]``), ``segments`` are the ``(start, stop)`` rows of each view in the
    sorted arrays, ``view`` the view index of every sorted row. The residuals and each view's block of the
    normal equations come from one pass of the compiled kernel (``_reprojection.c``) over the sorted points.
    """

    points_w: np.ndarray  # (N, 3), sorted by view
    pixels: np.ndarray  # (N, 2), sorted by view
    view: np.ndarray  # (N,), sorted
    order: np.ndarray  # (N,): sorted row i is input row order[i]
    segments: tuple[tuple[int, int], ...]
    pixel_size_mm: tuple[float, float]
    model: LensModel
    base: Intrinsics | None  # the values of the parameters outside the model (None: 0)
    starts: np.ndarray  # (V + 1,) int64: the first sorted row of each view, then N
    columns: np.ndarray  # (C,) int64: each intrinsic's index in LENS_PARAMETER_NAMES
    lens: np.ndarray  # (19,): the 17 lens parameters (base's, 0 without) then sx, sy

    @classmethod
    def from_points(
        cls, points_w, pixels, view, pixel_size_mm, model: LensModel = DEFAULT_MODEL, base: Intrinsics | None = None
    ) -> ReprojectionProblem:
        """``view`` (N,) holds ``0..V-1``; every index must have points. ``model`` names the estimated
        intrinsics, ``base`` holds the others (default 0)."""
        view = np.asarray(view)
        order = view_order(view)
        v_sorted = view[order]
        starts = np.flatnonzero(np.r_[True, v_sorted[1:] != v_sorted[:-1]])
        stops = np.r_[starts[1:], len(v_sorted)]
        pix = np.zeros((len(view), 2)) if pixels is None else np.asarray(pixels, float)[order]
        return cls(
            np.ascontiguousarray(np.asarray(points_w, float)[order]),
            np.ascontiguousarray(pix),
            np.repeat(np.arange(len(starts)), stops - starts),
            order,
            tuple((int(a), int(b)) for a, b in zip(starts, stops)),
            (float(pixel_size_mm[0]), float(pixel_size_mm[1])),
            model,
            base,
            np.r_[starts, len(v_sorted)].astype(np.int64),
            np.array([LENS_PARAMETER_NAMES.index(n) for n in model.parameter_names], np.int64),
            np.r_[np.zeros(len(LENS_PARAMETER_NAMES)) if base is None else base.vector(LENS_PARAMETER_NAMES),
                  pixel_size_mm].astype(float),
        )

    @property
    def n_views(self) -> int:
        return len(self.segments)

    @property
    def n_intrinsics(self) -> int:
        return self.model.n_parameters

    @property
    def n_parameters(self) -> int:
        return self.n_intrinsics + POSE_SIZE * self.n_views

    def pack(self, intrinsics: Intrinsics, poses) -> np.ndarray:
        """The parameter vector of ``intrinsics`` (the model's parameters) and one pose per view."""
        if len(poses) != self.n_views:
            raise ValueError(f"{len(poses)} poses for {self.n_views} views: every pose must have points")
        return np.concatenate([intrinsics.vector(self.model.parameter_names)] + [p.vector() for p in poses])

    def intrinsics(self, x: np.ndarray) -> Intrinsics:
        """The intrinsics of ``x``: the model's from ``x``, the others from ``base``."""
        return Intrinsics.from_vector(x[: self.n_intrinsics], self.pixel_size_mm, self.model.parameter_names, self.base)

    def unpack(self, x: np.ndarray) -> tuple[Intrinsics, tuple[Pose, ...]]:
        """Inverse of :meth:`pack`."""
        return self.intrinsics(x), tuple(Pose.from_arrays(b[:3], b[3:]) for b in self.pose_blocks(x))

    def pose_blocks(self, x: np.ndarray) -> np.ndarray:
        """The poses of ``x`` as a (V, 6) array (a view, no copy)."""
        return x[self.n_intrinsics :].reshape(self.n_views, POSE_SIZE)

    def free_mask(self, free_intrinsics=None, free_poses=None) -> np.ndarray:
        """The mask of estimated parameters: ``free_intrinsics`` (C,) or all, ``free_poses`` (V, 6) or all."""
        intr = np.ones(self.n_intrinsics, bool) if free_intrinsics is None else np.asarray(free_intrinsics, bool)
        if intr.shape != (self.n_intrinsics,):
            raise ValueError(f"free_intrinsics must be {self.n_intrinsics} flags, one per {self.model.name} parameter")
        poses = np.ones(POSE_SIZE * self.n_views, bool) if free_poses is None else np.asarray(free_poses, bool).ravel()
        return np.concatenate([intr, poses])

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
        """Residual ``r = pixels - projection`` (N, 2, sorted) and the :class:`NormalEquations` of the projection.

        With ``weights`` (N, sorted) the residual and the Jacobian rows of point ``i`` are scaled by
        ``sqrt(w_i)`` (iteratively reweighted least squares for a robust loss).

        The projection and its derivatives are :func:`~tiltcal.model.camera.project_lens_jacobian`'s, computed
        with each view's ``(C + 6)^2`` block of ``J^T J`` in one pass of the compiled kernel: the rotation
        columns in the local form ``d(S P)/dw = -[S P]x`` for ``S <- exp([w]x) S``, mapped to the Rodrigues
        vector by the view's left Jacobian (``dw = J_l(v) dv``).
        """
        n_c, n_v = self.n_intrinsics, self.n_views
        r = np.empty_like(self.pixels)
        blocks = np.empty((n_v, n_c + POSE_SIZE, n_c + POSE_SIZE) if jacobian else 0)
        grads = np.empty((n_v, n_c + POSE_SIZE) if jacobian else 0)
        w = np.empty(0) if weights is None else np.ascontiguousarray(weights, float)
        _reprojection.evaluate(*self._kernel_inputs(x), w, r, blocks, grads)
        return r, NormalEquations.from_view_blocks(blocks, grads, n_c) if jacobian else None

    def _kernel_inputs(self, x: np.ndarray) -> tuple:
        """The kernel's points, pixels, starts, poses (V, 6), lens (the model's parameters from ``x``, the others
        from ``base``, then sx, sy) and columns."""
        lens = self.lens.copy()
        lens[self.columns] = x[: self.n_intrinsics]
        poses = np.ascontiguousarray(x[self.n_intrinsics :], float)
        return self.points_w, self.pixels, self.starts, poses, lens, self.columns

    def jacobian_rows(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(r, J)``: the residuals (N, 2) and every point's two rows of the prediction's Jacobian (N, 2, C + 6: the
        model's intrinsics, then its view's rvec and tvec), sorted; the rows :meth:`evaluate`'s blocks are made of."""
        n_c, n_v = self.n_intrinsics, self.n_views
        r = np.empty_like(self.pixels)
        rows = np.empty((len(self.view), 2, n_c + POSE_SIZE))
        blocks, grads = np.empty((n_v, n_c + POSE_SIZE, n_c + POSE_SIZE)), np.empty((n_v, n_c + POSE_SIZE))
        _reprojection.evaluate(*self._kernel_inputs(x), np.empty(0), r, blocks, grads, rows)
        return r, rows

    def residuals(self, intrinsics: Intrinsics, poses) -> np.ndarray:
        """Measured minus projected pixels ``(N, 2)`` in the caller's order."""
        return self.to_input_order(self.evaluate(self.pack(intrinsics, poses), False)[0])


def levenberg_marquardt(evaluate, x0, free, max_iterations=100, ftol=1e-6, xtol=1e-10):
    """Minimise ``|r(x)|^2`` over ``x[free]`` with Marquardt's diagonal damping and Nielsen's update.

    The damping ``mu`` (relative to the diagonal, i.e. on the unit-curvature scale) starts at 1e-5 (fewest
    evaluations over planar and 2.5-D captures of 10 to 200 views among 1e-8 .. 1e-3).
    After a step that lowers the cost, with ``rho`` the actual over the predicted decrease,
    ``mu *= max(1/3, 1 - (2 rho - 1)^3)``; after one that does not, ``mu *= nu`` with ``nu`` doubling
    from 2 (Nielsen 1999; Madsen, Nielsen & Tingleff, *Methods for non-linear least squares*, 2004).

    Stops when a step lowers the cost by less than ``ftol`` times the residual variance
    ``|r|^2 / (m - n)``: the step then moved the parameters by about ``sqrt(ftol)`` (0.001) of
    their standard deviation or less. Also stops on a relative step below ``xtol`` or when no
    step lowers the cost (converged to machine precision, e.g. on noise-free data).

    ``evaluate(x, jacobian)`` returns ``(r, normal_equations)`` where the normal equations (an
    object with ``.damped_step(mask, mu) -> (step, predicted decrease)``,
    :class:`~tiltcal.solve.normal_equations.NormalEquations`) are those of ``J = dr/dx`` of the model
    *prediction* (so the Gauss-Newton step is ``+(JtJ)^-1 Jtr`` for ``r = data - prediction``).
    Returns ``(x, normal_equations, r, iterations, converged)``.
    """
    x = np.array(x0, float)
    free = np.asarray(free, bool)
    idx = np.flatnonzero(free)
    r, eq = evaluate(x, True)
    cost = float(np.sum(r**2))
    mu, nu = 1e-5, 2.0
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (the count is returned)
        improved = False
        for trial in range(40):
            try:
                step, predicted = eq.damped_step(free, mu)
            except np.linalg.LinAlgError:
                mu, nu = mu * nu, nu * 2.0
                continue
            if not np.all(np.isfinite(step)):  # degenerate data: damp harder, never evaluate a non-finite x
                mu, nu = mu * nu, nu * 2.0
                continue
            x_new = x + step
            # the first trial usually succeeds: evaluate its Jacobian with it (one projection saved)
            r_new, eq_new = evaluate(x_new, trial == 0)
            cost_new = float(np.sum(r_new**2)) if np.all(np.isfinite(r_new)) else np.inf
            if cost_new <= cost:
                improved = True
                break
            mu, nu = mu * nu, nu * 2.0
        if not improved:
            converged = True  # no descent direction left at machine precision
            break
        rho = (cost - cost_new) / predicted if predicted > 0 else 1.0
        mu, nu = max(mu * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-15), 2.0
        small_step = np.all(np.abs(step[idx]) <= xtol * (np.abs(x[idx]) + xtol))
        small_cost = cost - cost_new <= ftol * cost_new / max(r.size - idx.size, 1)
        x = x_new
        r, eq = (r_new, eq_new) if eq_new is not None else evaluate(x, True)
        cost = float(np.sum(r**2))
        if small_step or small_cost:
            converged = True
            break
    return x, eq, r, it, converged


def refine(
    points_w: np.ndarray,
    pixels: np.ndarray,
    view: np.ndarray,
    intrinsics: Intrinsics,
    poses: tuple[Pose, ...] | list[Pose],
    free_intrinsics: tuple[bool, ...] | np.ndarray | None = None,
    free_poses: np.ndarray | None = None,
    max_iterations: int = 300,
    weights: np.ndarray | None = None,
    ftol: float = 1e-6,
    model: LensModel | str = DEFAULT_MODEL,
    prior: GaussianPrior | None = None,
) -> Refinement:
    """Refine intrinsics and poses by minimising the pixel reprojection error.

    Parameters
    ----------
    view : (N,) int array
        Index ``0..V-1`` of each point's pose in ``poses``.
    free_intrinsics : C bools, optional
        Which of the model's parameters (``model.parameter_names``) are estimated (default all).
    free_poses : (V, 6) bool array, optional
        Which pose parameters are estimated (default: all).
    weights : (N,) array, optional
        Per-point weights of the squared residual, finite and non-negative (a robust loss by
        reweighting, or ``1 / sigma_i^2``). The returned residuals are unweighted; the covariance is
        that of the weighted problem, its noise scale from the weighted residuals of the points of
        non-zero weight.
    ftol : float
        Stop when a step lowers the cost by less than ``ftol`` residual variances (see
        :func:`levenberg_marquardt`): 1e-6 moves the parameters by 0.001 sigma at most.
    model : LensModel or name
        The intrinsics in the parameter vector (default ``k2+tilt``, the paper's); every other
        coefficient of ``intrinsics`` is held at its value.
    prior : GaussianPrior, optional
        A Gaussian term on some of the model's parameters (:class:`GaussianPrior`), e.g. a known tilt.

    Rotation vectors come back at most pi long (the same rotation), the covariance taken there.
    """
    model = lens_model(model)
    problem = ReprojectionProblem.from_points(points_w, pixels, view, intrinsics.pixel_size_mm, model, intrinsics)
    x0 = problem.pack(intrinsics, poses)
    free = problem.free_mask(free_intrinsics, free_poses)
    w_s = None
    if weights is not None:
        w_s = np.asarray(weights, float)[problem.order]
        if w_s.shape != (len(problem.view),) or not np.all(np.isfinite(w_s) & (w_s >= 0)):
            raise ValueError("weights must be one finite, non-negative number per point")
    evaluate = lambda x, jac: problem.evaluate(x, jac, w_s)  # noqa: E731
    if prior is not None:
        evaluate = _with_prior(evaluate, model.index(*prior.names), prior)
    x, eq, r, it, ok = levenberg_marquardt(evaluate, x0, free, max_iterations, ftol)
    if _wrap_rotations(problem.pose_blocks(x)):  # the same rotations, |rvec| <= pi: their sigmas mean something
        r, eq = evaluate(x, True)
    r = r[: len(problem.view)]  # without the prior's rows
    # the noise of the weighted problem: its residuals over the points it counts
    counted = len(r) if w_s is None else int(np.count_nonzero(w_s))
    s2 = float(np.sum(r**2)) / max(2 * counted - int(free.sum()), 1)
    if w_s is not None:
        r = problem.evaluate(x, False)[0]
    intr, pose_tuple = problem.unpack(x)
    return Refinement(
        intr,
        pose_tuple,
        problem.to_input_order(r),
        float(np.sqrt(np.mean(np.sum(r**2, axis=1)))),
        problem.view_rms(r),
        eq.free(free).covariance(s2),
        free,
        it,
        ok,
        eq,
        model,
        prior,
    )


def _with_prior(evaluate, index: np.ndarray, prior: GaussianPrior):
    """``evaluate`` with the prior's residuals ``sqrt(w) (mean - value)`` appended (rows of 2) and information added."""
    w = prior.weights()
    mean = np.asarray(prior.mean, float)

    def with_prior(x, jacobian):
        r, eq = evaluate(x, jacobian)
        r_prior = np.zeros(-(-len(index) // 2) * 2)
        r_prior[: len(index)] = np.sqrt(w) * (mean - x[index])
        if eq is not None:
            u, g = eq.u.copy(), eq.g_c.copy()
            u[index, index] += w
            g[index] += w * (mean - x[index])
            eq = replace(eq, u=u, g_c=g)
        return np.vstack([r, r_prior.reshape(-1, 2)]), eq

    return with_prior


def _wrap_rotations(poses: np.ndarray) -> bool:
    """Rotation vectors of the (V, 6) poses longer than pi replaced, in place, by the same rotation's shorter one."""
    angle = np.linalg.norm(poses[:, :3], axis=1)
    long = angle > np.pi
    poses[long, :3] *= (1.0 - 2.0 * np.pi / angle[long])[:, None]
    return bool(long.any())


def reprojection_residuals(
    points_w, pixels, view, intrinsics: Intrinsics, poses, model: LensModel | str = DEFAULT_MODEL
) -> np.ndarray:
    """Measured minus projected pixels ``(N, 2)``, in the input order (every coefficient of ``intrinsics``)."""
    problem = ReprojectionProblem.from_points(
        points_w, pixels, view, intrinsics.pixel_size_mm, lens_model(model), intrinsics
    )
    return problem.residuals(intrinsics, poses)


def cramer_rao_bound(
    points_w, view, intrinsics: Intrinsics, poses, noise_px: float, free_intrinsics=None,
    model: LensModel | str = DEFAULT_MODEL,
) -> ParameterCovariance:
    """Cramér-Rao covariance ``noise^2 (J^T J)^-1`` of the free parameters at the given truth.

    ``.intrinsic`` is the (C, C) bound of the model's intrinsics (the poses unknown); ``.pose(v)``,
    ``.joint(v)`` those of view ``v``.
    """
    problem = ReprojectionProblem.from_points(
        points_w, None, view, intrinsics.pixel_size_mm, lens_model(model), intrinsics
    )
    _, eq = problem.evaluate(problem.pack(intrinsics, poses))
    return eq.free(problem.free_mask(free_intrinsics)).covariance(noise_px**2)


def cramer_rao(points_w, view, intrinsics: Intrinsics, poses, noise_px: float, free_intrinsics=None) -> np.ndarray:
    """Deprecated: the whole (7 + 6V)^2 matrix of :func:`cramer_rao_bound` (use that)."""
    warnings.warn(
        "cramer_rao builds the whole (7 + 6V)^2 matrix and is deprecated; use cramer_rao_bound(...).intrinsic",
        DeprecationWarning,
        stacklevel=2,
    )
    return cramer_rao_bound(points_w, view, intrinsics, poses, noise_px, free_intrinsics).dense()
