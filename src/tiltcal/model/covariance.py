"""The joint covariance of a calibration's intrinsics and poses, kept in blocks (docs/model.md section 10).

A calibration's normal equations are an arrow matrix (:mod:`tiltcal.solve.normal_equations`), so the views'
poses are independent given the intrinsics and the whole covariance is fixed by three kinds of block:
the intrinsics' ``K`` (C, C), each pose's cross-covariance with them ``X_v`` (6, C) and each pose's own
``P_v`` (6, 6). Every other block follows: ``Cov(pose_v, pose_w) = X_v K^+ X_w^T`` for ``v != w``. The
memory grows linearly with the views.

With ``B_v = X_v K^+`` (how a pose follows the intrinsics) and ``C_v = P_v - B_v X_v^T`` (what is left
of it when they are known), the information matrix is the arrow::

    H_kk = K^+ + sum_v B_v^T C_v^-1 B_v,     H_kv = -B_v^T C_v^-1,     H_vv = C_v^-1,

which is how :mod:`tiltcal.laser.sheet` uses a calibration as the prior of its joint refinement.

The calibration's intrinsic covariance is the widened one (``view_noise``, a model spread: what the
calibration JSON's ``uncertainty`` reports); the poses follow it through the least-squares ``B_v`` and
``C_v``: ``X_v = B_v K``, ``P_v = C_v + B_v K B_v^T``. ``spread`` is the part of ``K`` that is the model
spread (tilt evidence: how far the explanations the data cannot rule out move the intrinsics): not
information from the corners about the model fitted, so :meth:`whitening` (the corners as a prior)
leaves it out. Each ``C_v`` gains what an error field smooth over the view's image adds to its pose when the data
show one (:func:`tiltcal.solve.view_noise.smooth_field`): a pose is one view's, no scatter between views sizes it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcal.model.parameters import POSE_SIZE

__all__ = ["CameraCovariance", "check_covariance", "mahalanobis"]


@dataclass(frozen=True)
class CameraCovariance:
    """Covariance of ``[intrinsics | pose 0 | pose 1 | ...]`` in blocks (module docstring).

    ``names`` are the intrinsics (a lens model's ``parameter_names``, library units: mm, px, rad);
    ``intrinsic`` (C, C), ``cross`` (V, 6, C) ``Cov(pose_v, intrinsics)``, ``pose`` (V, 6, 6), the poses
    in ``POSE_NAMES`` order (rad, mm). A parameter held fixed has 0 variance.
    """

    names: tuple[str, ...]
    intrinsic: np.ndarray
    cross: np.ndarray
    pose: np.ndarray
    spread: np.ndarray | None = None  # (C, C), the model spread within ``intrinsic`` (None: 0)

    def __post_init__(self):
        c, v = len(self.names), len(self.pose)
        if self.spread is None:
            object.__setattr__(self, "spread", np.zeros((c, c)))
        shapes = {
            "intrinsic": (c, c), "cross": (v, POSE_SIZE, c), "pose": (v, POSE_SIZE, POSE_SIZE), "spread": (c, c)
        }
        for name, shape in shapes.items():
            a = np.asarray(getattr(self, name), float)
            if a.shape != shape:
                raise ValueError(f"{name}: shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: not every covariance is finite (a parameter the data leave free)")
            object.__setattr__(self, name, a)
        for name in ("intrinsic", "pose", "spread"):
            check_covariance(getattr(self, name), name)

    @property
    def n_views(self) -> int:
        return len(self.pose)

    @property
    def free(self) -> np.ndarray:
        """(C,) bool: the intrinsics that were estimated (non-zero variance)."""
        return np.diag(self.intrinsic) > 0

    @classmethod
    def from_calibration(cls, cal) -> CameraCovariance:
        """The blocks of a :class:`~tiltcal.solve.pipeline.Calibration`: its widened intrinsic covariance, and
        the poses following it through the refinement's least-squares blocks (module docstring)."""
        noise = cal.view_noise
        return cls.from_parameter_covariance(
            cal.model.parameter_names, cal.refinement.parameter_covariance, cal.intrinsic_covariance, cal.bias,
            None if noise is None else noise.pose_extra,
        )

    @classmethod
    def from_parameter_covariance(cls, names, ls, intrinsic=None, spread=None, pose_extra=None) -> CameraCovariance:
        """The blocks of a least-squares :class:`~tiltcal.solve.normal_equations.ParameterCovariance` ``ls`` (e.g.
        :func:`~tiltcal.solve.refine.cramer_rao_bound`'s), the intrinsics' block replaced by ``intrinsic`` when given
        (``spread`` the model spread within it), each pose's covariance given the intrinsics plus ``pose_extra``
        (V, 6, 6) when given (an error field each view's pose takes up)."""
        return _following(tuple(names), ls.intrinsic, ls.cross().transpose(0, 2, 1), ls.pose(), intrinsic, spread,
                          pose_extra)

    def with_intrinsic(self, intrinsic: np.ndarray, spread: np.ndarray | None = None) -> CameraCovariance:
        """The intrinsics' block replaced by ``intrinsic`` (C, C) (``spread`` the model spread within it), the poses
        following it through this covariance's regressions ``B_v`` (module docstring)."""
        return _following(self.names, self.intrinsic, self.cross, self.pose, intrinsic, spread)

    @property
    def information_covariance(self) -> np.ndarray:
        """``K`` less the model spread (C, C): what the corners say about the intrinsics of the model fitted."""
        return self.intrinsic - self.spread

    def conditional(self) -> tuple[np.ndarray, np.ndarray]:
        """``(B, C)``: each pose's regression on the intrinsics (V, 6, C) and its covariance given them (V, 6, 6)."""
        b = _regression(self.cross, self.intrinsic)
        return b, self.pose - b @ self.cross.transpose(0, 2, 1)

    def propagate(self, d_intrinsic: np.ndarray, d_pose: np.ndarray) -> np.ndarray:
        """Covariance of ``y = A_k dk + sum_v A_v dp_v``: ``d_intrinsic`` (..., M, C), ``d_pose`` (..., V, M, 6) ->
        (..., M, M), for each of any leading (batch) dimensions.

        Through the blocks: ``(A_k + sum_v A_v B_v) K (...)^T + sum_v A_v C_v A_v^T``, linear in the views.
        """
        b, cond = self.conditional()
        a = d_intrinsic + np.einsum("...vmj,vjc->...mc", d_pose, b)
        own = np.einsum("...vmi,vij,...vnj->...mn", d_pose, cond, d_pose)
        return np.einsum("...mc,cd,...nd->...mn", a, self.intrinsic, a) + own

    def cross_with_intrinsics(self, d_intrinsic: np.ndarray, d_pose: np.ndarray) -> np.ndarray:
        """``Cov(y, intrinsics)`` (M, C) of the ``y`` of :meth:`propagate`."""
        return d_intrinsic @ self.intrinsic + np.einsum("vmj,vjc->mc", d_pose, self.cross)

    def whitening(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(idx, L_k^-1, L_v^-1, B_v)``: the prior as whitened residuals of the free intrinsics ``idx``.

        ``|L_k^-1 dk|^2 + sum_v |L_v^-1 (dp_v - B_v dk)|^2`` is ``d^T H d`` (module docstring), with
        ``L_k L_k^T`` the :attr:`information_covariance` over ``idx`` and ``L_v L_v^T = C_v``. Raises
        ``numpy.linalg.LinAlgError`` when a block is not positive definite.
        """
        idx = np.flatnonzero(self.free)
        k = self.intrinsic[np.ix_(idx, idx)]
        b = self.cross[:, :, idx] @ np.linalg.inv(k)
        cond = self.pose - b @ self.cross[:, :, idx].transpose(0, 2, 1)
        lk = np.linalg.cholesky(self.information_covariance[np.ix_(idx, idx)])
        lv = np.linalg.cholesky(0.5 * (cond + cond.transpose(0, 2, 1)))
        return idx, np.linalg.inv(lk), np.linalg.inv(lv), b


def _following(names, k_ls, cross, pose, intrinsic=None, spread=None, pose_extra=None) -> CameraCovariance:
    """The blocks with the intrinsics' ``k_ls`` replaced by ``intrinsic``: ``X_v = B_v K``, ``P_v = C_v + B_v K B_v^T``
    (module docstring), ``C_v`` plus ``pose_extra`` when given."""
    b = _regression(cross, k_ls)
    cond = pose - b @ np.swapaxes(cross, 1, 2)
    if pose_extra is not None:
        cond = cond + pose_extra
    k = k_ls if intrinsic is None else np.asarray(intrinsic, float)
    pose = cond + b @ k @ np.swapaxes(b, 1, 2)
    return CameraCovariance(names, k, b @ k, 0.5 * (pose + np.swapaxes(pose, 1, 2)), spread)  # symmetric to rounding


def _regression(cross: np.ndarray, intrinsic: np.ndarray) -> np.ndarray:
    """``B_v = X_v K^+`` (V, 6, C), the pseudo-inverse over the estimated intrinsics only."""
    free = np.diag(intrinsic) > 0
    k_inv = np.zeros_like(intrinsic)
    k_inv[np.ix_(free, free)] = np.linalg.inv(intrinsic[np.ix_(free, free)])
    return cross @ k_inv


def check_covariance(a: np.ndarray, name: str) -> None:
    """Refuse a block (..., n, n) that is not a covariance: asymmetric, or with a negative eigenvalue."""
    scale = np.max(np.abs(a), initial=0.0)
    if np.any(np.abs(a - np.swapaxes(a, -1, -2)) > 1e-9 * scale):
        raise ValueError(f"{name}: not symmetric, not a covariance")
    d = np.sqrt(np.clip(np.diagonal(a, axis1=-2, axis2=-1), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = np.nan_to_num(a / (d[..., :, None] * d[..., None, :]))  # correlations: scale-free eigenvalues
    if np.any(np.diagonal(a, axis1=-2, axis2=-1) < 0) or np.any(np.linalg.eigvalsh(corr) < -1e-8):
        raise ValueError(f"{name}: not positive semi-definite, not a covariance")


def mahalanobis(x: np.ndarray, covariance: np.ndarray) -> float:
    """``sqrt(x^T C^-1 x)``: how many (joint) sigmas ``x`` (k,) lies from 0 under ``covariance`` (k, k); 0 when
    ``C`` is singular (the data do not measure ``x``: no evidence of it)."""
    x = np.asarray(x, float)
    try:
        return float(np.sqrt(max(x @ np.linalg.solve(covariance, x), 0.0)))
    except np.linalg.LinAlgError:
        return 0.0
