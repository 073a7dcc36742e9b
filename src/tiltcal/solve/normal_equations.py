"""The normal equations of a reprojection problem in blocks, solved through the Schur complement.

Every view touches only the intrinsics and its own pose, so ``J^T J`` of the parameter vector
``[intrinsics | pose 0 | pose 1 | ...]`` (docs/model.md section 5) is an arrow matrix::

    [[U,     W_0, W_1, ...],      U   (C, C)  intrinsics
     [W_0^T, V_0, 0,   ...],      W_v (C, 6)  intrinsics x pose of view v
     [W_1^T, 0,   V_1, ...],      V_v (6, 6)  pose of view v
     ...]

and ``J^T r = [g_c | g_0 | g_1 | ...]``. Eliminating the poses (as every bundle adjuster does) leaves
the reduced system of the intrinsics alone::

    S dc = g_c - sum_v W_v V_v^-1 g_v,      S = U - sum_v W_v V_v^-1 W_v^T,
    dp_v = V_v^-1 (g_v - W_v^T dc),

so a step, the covariance of the intrinsics (``S^-1``) and each pose's covariance cost
``O(C^2 V)`` time and memory: the ``(C + 6V)^2`` matrix is never formed (:meth:`NormalEquations.dense`
builds it for tests and small problems only).

Everything is solved on the Jacobi-scaled system (each parameter scaled to unit curvature,
``A' = D^-1 A D^-1`` with ``D = sqrt(diag A)``), where Marquardt's damping ``A + mu diag(A)`` is
``A' + mu I``. A parameter held fixed gets an identity row and column and a zero gradient.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcal.base.compiled import kernel
from tiltcal.model.parameters import POSE_SIZE

_schur = kernel("tiltcal.solve._schur")

__all__ = [
    "NormalEquations",
    "FreeNormalEquations",
    "Spectrum",
    "ParameterCovariance",
    "NullDirection",
    "UNCONSTRAINED",
]

UNCONSTRAINED = 1e-15  # an eigenvalue below this fraction of the largest: a direction the data leave free


@dataclass(frozen=True)
class NormalEquations:
    """``J^T J`` and ``J^T r`` in blocks (module docstring), over every parameter, fixed or not.

    ``u`` (C, C), ``w`` (V, C, 6), ``v`` (V, 6, 6), ``g_c`` (C,), ``g_p`` (V, 6); ``u_views`` (V, C, C), when
    kept, each view's share of ``u`` (a prior's information is in ``u`` only), ``g_views`` (V, C) of ``g_c``.
    """

    u: np.ndarray
    w: np.ndarray
    v: np.ndarray
    g_c: np.ndarray
    g_p: np.ndarray
    u_views: np.ndarray | None = None
    g_views: np.ndarray | None = None

    @classmethod
    def from_view_blocks(cls, blocks: np.ndarray, gradients: np.ndarray, n_intrinsics: int) -> NormalEquations:
        """From each view's ``(C + 6)^2`` block of ``J^T J`` (V, C+6, C+6) and of ``J^T r`` (V, C+6)."""
        c = n_intrinsics
        u_views, g_views = blocks[:, :c, :c], gradients[:, :c]
        return cls(u_views.sum(axis=0), blocks[:, :c, c:], blocks[:, c:, c:], g_views.sum(axis=0), gradients[:, c:],
                   u_views, g_views)

    @property
    def n_intrinsics(self) -> int:
        return self.u.shape[0]

    @property
    def n_views(self) -> int:
        return self.v.shape[0]

    def view_shares(self, free_c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Each view's share of the reduced normal equations of the free intrinsics (every pose eliminated).

        With ``Y_v = W_v V_v^-1``: ``A_v = U_v - Y_v W_v^T`` (V, c, c), ``b_v = g_v - Y_v g_pv`` (V, c) and
        their sum ``S = U - sum_v Y_v W_v^T`` (c, c) (a prior's information is in ``S`` only). Returns
        ``(idx, A, b, S)`` with ``idx`` the indices of the free intrinsics. Needs ``u_views`` and ``g_views``.
        """
        idx = np.flatnonzero(np.asarray(free_c, bool))
        y = self.w[:, idx] @ np.linalg.pinv(self.v, hermitian=True)  # (V, c, 6)
        a = self.u_views[:, idx[:, None], idx] - y @ self.w[:, idx].transpose(0, 2, 1)
        b = self.g_views[:, idx] - (y @ self.g_p[:, :, None])[..., 0]
        s = self.u[np.ix_(idx, idx)] - np.einsum("vij,vkj->ik", y, self.w[:, idx])
        return idx, a, b, s

    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        """The full ``J^T J`` (P, P) and ``J^T r`` (P,): O(V^2) memory, for tests and small problems."""
        c, n = self.n_intrinsics, self.n_views
        a = np.zeros((c + POSE_SIZE * n,) * 2)
        a[:c, :c] = self.u
        a[:c, c:] = self.w.transpose(1, 0, 2).reshape(c, -1)
        a[c:, :c] = a[:c, c:].T
        idx = c + POSE_SIZE * np.arange(n)[:, None] + np.arange(POSE_SIZE)
        a[idx[:, :, None], idx[:, None, :]] = self.v
        return a, np.concatenate([self.g_c, self.g_p.ravel()])

    def damped_step(self, free: np.ndarray, mu: float) -> tuple[np.ndarray, float]:
        """``self.free(free).step(mu)`` in one compiled call (``_schur.c``): the Levenberg-Marquardt loop's step.

        Raises ``numpy.linalg.LinAlgError`` when the damped system is singular.
        """
        c = self.n_intrinsics
        free = np.asarray(free, float)
        step = np.empty(len(free))
        predicted = _schur.scaled_step(
            *(np.ascontiguousarray(a, float) for a in (self.u, self.w, self.v, self.g_c, self.g_p)),
            free[:c], free[c:], float(mu), step,
        )
        if predicted is None:
            raise np.linalg.LinAlgError("the damped normal equations are singular")
        return step, predicted

    def free(self, free: np.ndarray) -> FreeNormalEquations:
        """The system of the free parameters (``free`` (P,) over the whole vector), Jacobi-scaled."""
        c, n = self.n_intrinsics, self.n_views
        free = np.asarray(free, bool)
        free_c, free_p = free[:c], free[c:].reshape(n, POSE_SIZE)
        d_c = _scale(np.diag(self.u), free_c)
        d_p = _scale(np.diagonal(self.v, axis1=1, axis2=2), free_p)
        u = self.u / np.outer(d_c, d_c) * np.outer(free_c, free_c)
        w = self.w / (d_c[:, None] * d_p[:, None, :]) * (free_c[:, None] & free_p[:, None, :])
        v = self.v / (d_p[:, :, None] * d_p[:, None, :]) * (free_p[:, :, None] & free_p[:, None, :])
        # unit curvature (0 where the data do not touch a free parameter); a fixed parameter an identity row
        u[np.diag_indices(c)] = np.where(free_c, np.diag(u), 1.0)
        six = np.arange(POSE_SIZE)
        v[:, six, six] = np.where(free_p, v[:, six, six], 1.0)
        return FreeNormalEquations(u, w, v, self.g_c / d_c * free_c, self.g_p / d_p * free_p, d_c, d_p, free_c, free_p)


def _scale(diagonal: np.ndarray, free: np.ndarray) -> np.ndarray:
    """``sqrt`` of the curvatures; 1 where the parameter is fixed or the data do not touch it."""
    d = np.sqrt(np.where(free & (diagonal > 0), diagonal, 1.0))
    return np.where(np.isfinite(d), d, 1.0)


@dataclass(frozen=True)
class FreeNormalEquations:
    """The Jacobi-scaled normal equations of the free parameters (:meth:`NormalEquations.free`).

    Same blocks as :class:`NormalEquations` in scaled units (unit diagonal); ``d_c`` (C,) and
    ``d_p`` (V, 6) are the scales, ``free_c``, ``free_p`` the masks.
    """

    u: np.ndarray
    w: np.ndarray
    v: np.ndarray
    g_c: np.ndarray
    g_p: np.ndarray
    d_c: np.ndarray
    d_p: np.ndarray
    free_c: np.ndarray
    free_p: np.ndarray

    def step(self, mu: float) -> tuple[np.ndarray, float]:
        """The damped Gauss-Newton step ``(A + mu diag A)^-1 J^T r`` over the whole vector (0 where fixed).

        Also returns the decrease of ``|r|^2`` the linear model predicts for it,
        ``2 h^T g - h^T A h = h'^T g' + mu |h'|^2`` in scaled units (``(A' + mu I) h' = g'``).
        Raises ``numpy.linalg.LinAlgError`` when the damped system is singular.
        """
        u, w, v, g_c, g_p = (np.ascontiguousarray(a, float) for a in (self.u, self.w, self.v, self.g_c, self.g_p))
        dc, dp = np.empty_like(g_c), np.empty_like(g_p)
        # the module docstring's reduced system with the damping on both blocks (compiled: _schur.c)
        if not _schur.damped_step(u, w, v, g_c, g_p, float(mu), dc, dp):
            raise np.linalg.LinAlgError("the damped normal equations are singular")
        predicted = float(dc @ self.g_c + np.sum(dp * self.g_p) + mu * (dc @ dc + np.sum(dp * dp)))
        return np.concatenate([dc / self.d_c * self.free_c, (dp / self.d_p * self.free_p).ravel()]), predicted

    def spectrum(self) -> Spectrum:
        """The undamped system decomposed: each pose block, then the Schur complement on their pseudo-inverses.

        The largest eigenvalue of the scaled ``J^T J`` lies between ``m`` and ``2 m``, ``m`` the largest
        eigenvalue of ``U'`` and of every ``V'_v`` (the matrix is at most twice its block diagonal):
        ``m`` is the reference of "unconstrained". A pose direction below it is left free by the data
        and, ``J^T J`` being a Gram matrix (``V_v n = 0`` implies ``W_v n = 0``), is not coupled to the
        intrinsics. An eigenvector ``n`` of ``S' = U' - sum_v W'_v V'_v^+ W'_v^T`` is the direction
        ``(n, -Y^T n)`` of every parameter (``Y_v = W'_v V'_v^+``: the poses follow at no cost), whose
        curvature per unit length is ``lambda / (1 + |Y^T n|^2)``.
        """
        p_w, p_vec = np.linalg.eigh(self.v)
        top = max(float(np.linalg.eigvalsh(self.u)[-1]), float(p_w[:, -1].max(initial=0.0)), 1e-300)
        p_free = p_w <= UNCONSTRAINED * top
        inv_w = np.where(p_free, 0.0, 1.0 / np.where(p_free, 1.0, p_w))
        v_pinv = (p_vec * inv_w[:, None, :]) @ p_vec.transpose(0, 2, 1)
        y = self.w @ v_pinv
        s_w, s_vec = np.linalg.eigh(self.u - np.einsum("vij,vkj->ik", y, self.w))
        s_poses = -np.einsum("vij,ik->vjk", y, s_vec)  # (V, 6, C): the poses' part of each direction
        length2 = 1.0 + np.sum(s_poses**2, axis=(0, 1))
        return Spectrum(top, p_w, p_vec, v_pinv, y, s_w, s_vec, s_poses, length2)

    def covariance(self, noise_variance: float) -> ParameterCovariance:
        """``noise_variance (J^T J)^-1`` of the free parameters, its intrinsic block from the Schur complement.

        A direction of curvature below ``UNCONSTRAINED`` of the largest (:meth:`spectrum`) gives an
        infinite variance to every parameter it involves (a component above 1e-3), never a false zero.
        """
        sp = self.spectrum()
        c_free = sp.s_w / sp.length2 <= UNCONSTRAINED * sp.top
        inv_w = np.where(c_free, 0.0, 1.0 / np.where(c_free, 1.0, sp.s_w))
        s_inv = (sp.s_vec * inv_w) @ sp.s_vec.T
        unit_c = sp.s_vec[:, c_free] ** 2 / sp.length2[c_free]
        unit_p = sp.s_poses[:, :, c_free] ** 2 / sp.length2[c_free]
        p_null = sp.p_vec**2 * (sp.p_w <= UNCONSTRAINED * sp.top)[:, None, :]
        free_c = np.sum(unit_c, axis=1) > 1e-6
        free_p = (np.sum(unit_p, axis=2) > 1e-6) | (np.sum(p_null, axis=2) > 1e-6)
        return ParameterCovariance(
            noise_variance, s_inv, sp.v_pinv, sp.y, self.d_c, self.d_p, self.free_c, self.free_p, free_c, free_p
        )

    def null_directions(self, threshold: float) -> list[NullDirection]:
        """Free-parameter directions of curvature below ``threshold`` of the largest (:meth:`spectrum`)."""
        sp = self.spectrum()
        out = []
        curvature = sp.s_w / sp.length2 / sp.top
        for k in np.flatnonzero((curvature < threshold) & np.any(sp.s_vec[self.free_c] != 0, axis=0)):
            scale = np.sqrt(sp.length2[k])
            out.append(NullDirection(float(curvature[k]), sp.s_vec[:, k] / scale, sp.s_poses[:, :, k] / scale))
        for v, k in zip(*np.nonzero(sp.p_w < threshold * sp.top)):
            pose = np.zeros_like(self.d_p)
            pose[v] = sp.p_vec[v, :, k] * self.free_p[v]
            if np.any(pose[v] != 0):
                out.append(NullDirection(float(sp.p_w[v, k] / sp.top), np.zeros_like(self.d_c), pose))
        return out


@dataclass(frozen=True)
class Spectrum:
    """:meth:`FreeNormalEquations.spectrum`, scaled units: ``top`` the reference eigenvalue ``m``;
    ``p_w`` (V, 6), ``p_vec`` (V, 6, 6) of the pose blocks, ``v_pinv`` their pseudo-inverses, ``y``
    (V, C, 6) ``W' V'^+``; ``s_w`` (C,), ``s_vec`` (C, C) of the Schur complement, ``s_poses``
    (V, 6, C) the poses' part of each of its directions and ``length2`` (C,) their squared lengths.
    """

    top: float
    p_w: np.ndarray
    p_vec: np.ndarray
    v_pinv: np.ndarray
    y: np.ndarray
    s_w: np.ndarray
    s_vec: np.ndarray
    s_poses: np.ndarray
    length2: np.ndarray


@dataclass(frozen=True)
class NullDirection:
    """A nearly free direction of the scaled parameters: intrinsics (C,), poses (V, 6), unit length."""

    eigenvalue: float  # of the scaled J^T J, relative to its largest
    intrinsics: np.ndarray
    poses: np.ndarray


@dataclass(frozen=True)
class ParameterCovariance:
    """Covariance of the refined parameters from the Schur complement (:meth:`FreeNormalEquations.covariance`).

    ``intrinsic`` (C, C) is always there; the pose blocks are computed on demand (:meth:`pose`,
    :meth:`cross`, :meth:`joint`), each ``O(C^2)`` per view. Fixed parameters have 0 variance. A
    parameter in a direction the data do not constrain has an infinite variance and NaN
    covariances, never a false zero.
    """

    noise_variance: float
    s_inv: np.ndarray  # (C, C) pseudo-inverse of S', scaled units
    v_pinv: np.ndarray  # (V, 6, 6)
    y: np.ndarray  # (V, C, 6), W' V'^+
    d_c: np.ndarray
    d_p: np.ndarray
    free_c: np.ndarray
    free_p: np.ndarray
    unconstrained_c: np.ndarray
    unconstrained_p: np.ndarray

    @property
    def n_views(self) -> int:
        return len(self.d_p)

    @property
    def intrinsic(self) -> np.ndarray:
        """Covariance of the intrinsics (C, C): ``s^2 S^-1``, the poses marginalised."""
        c = self.noise_variance * self.s_inv / np.outer(self.d_c, self.d_c) * np.outer(self.free_c, self.free_c)
        return _mark(c, self.unconstrained_c, self.unconstrained_c)

    def pose(self, views=None) -> np.ndarray:
        """Covariance of the poses ``views`` (default all): (V, 6, 6), or (6, 6) for one index.

        ``V_v^-1 + V_v^-1 W_v^T S^-1 W_v V_v^-1``, order ``POSE_NAMES``.
        """
        sel = _views(views, self.n_views)
        y, d = self.y[sel], self.d_p[sel]
        c = self.v_pinv[sel] + np.einsum("vij,ik,vkl->vjl", y, self.s_inv, y)
        mask = self.free_p[sel]
        c = self.noise_variance * c / (d[:, :, None] * d[:, None, :]) * (mask[:, :, None] & mask[:, None, :])
        c = _mark(c, self.unconstrained_p[sel], self.unconstrained_p[sel])
        return c[0] if _single(views) else c

    def cross(self, views=None) -> np.ndarray:
        """Covariance of the intrinsics with the poses ``views``: (V, C, 6), or (C, 6) for one index."""
        sel = _views(views, self.n_views)
        c = -np.einsum("ik,vkj->vij", self.s_inv, self.y[sel])
        mask = self.free_c[None, :, None] & self.free_p[sel][:, None, :]
        c = self.noise_variance * c / (self.d_c[None, :, None] * self.d_p[sel][:, None, :]) * mask
        c = _mark(c, self.unconstrained_c, self.unconstrained_p[sel], variances=False)
        return c[0] if _single(views) else c

    def joint(self, view: int) -> np.ndarray:
        """Covariance of ``[intrinsics | pose of view]``, (C + 6, C + 6)."""
        cross = self.cross(view)
        return np.block([[self.intrinsic, cross], [cross.T, self.pose(view)]])

    def sigma_poses(self) -> np.ndarray:
        """One-sigma of every pose parameter, (V, 6)."""
        return np.sqrt(np.diagonal(self.pose(), axis1=1, axis2=2))

    def dense(self) -> np.ndarray:
        """The whole (P, P) covariance: O(V^2) memory, for tests and small problems."""
        c, n = len(self.d_c), self.n_views
        out = np.zeros((c + POSE_SIZE * n,) * 2)
        out[:c, :c] = self.intrinsic
        out[:c, c:] = self.cross().transpose(1, 0, 2).reshape(c, -1)
        out[c:, :c] = out[:c, c:].T
        # pose-pose: V_v^+ on the diagonal blocks plus Y_v^T S^-1 Y_u for every pair
        yd = (self.y / self.d_p[:, None, :] * self.free_p[:, None, :]).transpose(1, 0, 2).reshape(c, -1)
        pp = self.noise_variance * yd.T @ self.s_inv @ yd
        idx = POSE_SIZE * np.arange(n)[:, None] + np.arange(POSE_SIZE)
        pp[idx[:, :, None], idx[:, None, :]] = self.pose()
        bad = self.unconstrained_p.ravel()
        pp[bad, :] = np.nan
        pp[:, bad] = np.nan
        pp[bad, bad] = np.inf
        out[c:, c:] = pp
        return out


def _single(views) -> bool:
    return views is not None and np.ndim(views) == 0


def _views(views, n: int) -> np.ndarray:
    return np.arange(n) if views is None else np.atleast_1d(np.asarray(views, int))


def _mark(cov: np.ndarray, rows: np.ndarray, cols: np.ndarray, variances: bool = True) -> np.ndarray:
    """NaN in the rows and columns of unconstrained parameters, infinity on their variances.

    ``cov`` is (..., R, K) with ``rows`` (..., R) and ``cols`` (..., K) masks (broadcast);
    ``variances``: its diagonal holds variances (a square block of one set of parameters).
    """
    rows = np.broadcast_to(rows, cov.shape[:-1])
    cols = np.broadcast_to(cols, cov.shape[:-2] + cov.shape[-1:])
    bad = rows[..., :, None] | cols[..., None, :]
    if not bad.any():
        return cov
    cov = np.where(bad, np.nan, cov)
    if variances:
        diag = np.diagonal(bad, axis1=-2, axis2=-1).copy()
        cov[..., np.arange(cov.shape[-1]), np.arange(cov.shape[-1])] = np.where(
            diag, np.inf, np.diagonal(cov, axis1=-2, axis2=-1)
        )
    return cov
