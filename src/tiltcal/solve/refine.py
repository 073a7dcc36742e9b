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

from tiltcal.model.camera import Intrinsics, Pose, project_lens_jacobian
from tiltcal.model.parameters import DEFAULT_MODEL, POSE_SIZE, ROTATION, LensModel, lens_model
from tiltcal.model.rotations import left_jacobian, rodrigues
from tiltcal.solve.normal_equations import NormalEquations, ParameterCovariance
from tiltcal.solve.views import view_order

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

# a chunk of padding costs about as much as this many points of work (batched products, reductions)
_CHUNK_COST_POINTS = 16
_CHUNK_SIZES = (8, 16, 32, 64, 128, 256, 512)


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
    sorted arrays, ``view`` the view index of every sorted row.

    For the normal equations each view's points are cut into chunks of ``chunk`` points, the last
    one padded (``slot`` places the sorted row ``i`` at row ``slot[i]`` of the padded arrays; a pad
    repeats its view's first point with weight 0), so that ``J^T J`` of every chunk is one product
    of a batch and each view's block the sum of its chunks (``chunk_starts``).
    """

    points_w: np.ndarray  # (N, 3), sorted by view
    pixels: np.ndarray  # (N, 2), sorted by view
    view: np.ndarray  # (N,), sorted
    order: np.ndarray  # (N,): sorted row i is input row order[i]
    segments: tuple[tuple[int, int], ...]
    pixel_size_mm: tuple[float, float]
    model: LensModel
    base: Intrinsics | None  # the values of the parameters outside the model (None: 0)
    chunk: int
    slot: np.ndarray  # (N,) row of each sorted point in the padded arrays
    chunk_view: np.ndarray  # (K,) view of each chunk
    chunk_starts: np.ndarray  # (V,) first chunk of each view
    padded_points_w: np.ndarray  # (K * chunk, 3)
    padded_pixels: np.ndarray  # (K * chunk, 2)
    pad_slots: np.ndarray  # rows of the padded arrays that hold no point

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
        counts = stops - starts
        pix = np.zeros((len(view), 2)) if pixels is None else np.asarray(pixels, float)[order]
        pw = np.asarray(points_w, float)[order]
        cost = [np.sum(-(-counts // c)) * (c + _CHUNK_COST_POINTS) for c in _CHUNK_SIZES]
        chunk = _CHUNK_SIZES[int(np.argmin(cost))]
        n_chunks = -(-counts // chunk)
        chunk_starts = np.cumsum(n_chunks) - n_chunks
        view_index = np.repeat(np.arange(len(starts)), counts)
        slot = chunk_starts[view_index] * chunk + np.arange(len(view)) - starts[view_index]
        source = np.repeat(starts, n_chunks * chunk)  # every padded row: its view's first point ...
        source[slot] = np.arange(len(view))  # ... unless it holds a point
        return cls(
            pw,
            pix,
            view_index,
            order,
            tuple((int(a), int(b)) for a, b in zip(starts, stops)),
            (float(pixel_size_mm[0]), float(pixel_size_mm[1])),
            model,
            base,
            chunk,
            slot,
            np.repeat(np.arange(len(starts)), n_chunks),
            chunk_starts,
            pw[source],
            pix[source],
            np.setdiff1d(np.arange(len(source)), slot, assume_unique=True),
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

        The rotation columns are first taken in the local form ``d(S P)/dw = -[S P]x`` for
        ``S <- exp([w]x) S``, then mapped to the Rodrigues vector by the left Jacobian of each view
        (``dw = J_l(v) dv``) on the view's blocks, so no per-point 3 x 3 products are needed.
        """
        intr = self.intrinsics(x)
        n_c = self.n_intrinsics
        poses = self.pose_blocks(x)
        k, c = len(self.chunk_view), self.chunk
        rot = rodrigues(poses[:, :3])[self.chunk_view]  # (K, 3, 3)
        q = self.padded_points_w.reshape(k, c, 3) @ rot.transpose(0, 2, 1)  # S P_w of every chunk, (K, c, 3)
        n_block = n_c + POSE_SIZE
        # each chunk's Jacobian is one contiguous (C + 6, 2 c) matrix; jac is its parameter-major view
        chunks = np.empty((k, n_block, 2, c)) if jacobian else None
        jac = None if chunks is None else chunks.transpose(1, 2, 0, 3)  # (C + 6, 2, K, c)
        mode = "parameter-major" if jacobian else False
        out = None if jac is None else (jac[:n_c], jac[n_c + 3 :])
        pix, _, d_pts = project_lens_jacobian(
            intr, q + poses[self.chunk_view, None, 3:], mode, out, self.model.parameter_names
        )
        r_pad = (self.padded_pixels.reshape(k, c, 2) - pix).reshape(-1, 2)
        if weights is not None:
            sw = np.sqrt(np.asarray(weights, float))
            r_pad[self.slot] *= sw[:, None]
        r_pad[self.pad_slots] = 0.0
        r = r_pad[self.slot]
        if not jacobian:
            return r, None
        rot_rows = n_c + np.array(ROTATION)
        # row a of d_pts times -[q]x is (q x a): the local rotation columns, for every point at once
        qx, qy, qz = q[..., 0], q[..., 1], q[..., 2]
        ax, ay, az = d_pts
        jac[rot_rows[0]] = qy * az - qz * ay
        jac[rot_rows[1]] = qz * ax - qx * az
        jac[rot_rows[2]] = qx * ay - qy * ax
        if weights is not None:
            w_pad = np.zeros(k * c)
            w_pad[self.slot] = sw
            chunks *= w_pad.reshape(k, 1, 1, c)
        chunks[self.pad_slots // c, :, :, self.pad_slots % c] = 0.0
        b = chunks.reshape(k, n_block, 2 * c)
        blocks = np.add.reduceat(b @ b.transpose(0, 2, 1), self.chunk_starts, axis=0)
        r_cols = r_pad.reshape(k, c, 2).transpose(0, 2, 1).reshape(k, 2 * c, 1)  # columns in b's (axis, point) order
        grads = np.add.reduceat((b @ r_cols)[..., 0], self.chunk_starts, axis=0)
        # local rotation -> Rodrigues vector: columns and rows of each view's block times J_l
        jl = left_jacobian(poses[:, :3])
        blocks[:, :, rot_rows] = blocks[:, :, rot_rows] @ jl
        blocks[:, rot_rows, :] = jl.transpose(0, 2, 1) @ blocks[:, rot_rows, :]
        grads[:, rot_rows] = (jl.transpose(0, 2, 1) @ grads[:, rot_rows, None])[..., 0]
        return r, NormalEquations.from_view_blocks(blocks, grads, n_c)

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
    object with ``.free(mask).step(mu) -> (step, predicted decrease)``,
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
        system = eq.free(free)
        improved = False
        for trial in range(40):
            try:
                step, predicted = system.step(mu)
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
