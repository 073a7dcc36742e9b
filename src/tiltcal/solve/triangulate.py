"""Triangulation of points seen by calibrated tilted-sensor cameras: a ray intersection, then Gauss-Newton.

The start is the least-squares intersection of the observations' rays. A ray removes the tilt exactly
(the sensor-to-frontal map is a homography, paper Eq. 4) and the distortion only approximately, by
two guarded fixed-point steps, so that no iterative undistortion can diverge. Gauss-Newton on the
pixel reprojection error through the forward model (:func:`tiltcal.model.camera.project_lens`) then
makes the point exact: noise-free pixels give it to rounding, whatever the lens model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np

from tiltcal.model.camera import (
    Intrinsics,
    Pose,
    distort_frontal,
    pixels_to_sensor,
    project_lens_jacobian,
    sensor_to_frontal,
)

__all__ = ["Triangulation", "triangulate", "point_jacobian"]

STEP_TOLERANCE = 1e-9  # a step below this fraction of the point's mean distance to its cameras ends the solve
RCOND = 1e-12  # a 3 x 3 normal matrix with det <= RCOND trace^3 is singular (parallel rays)


@dataclass(frozen=True)
class Triangulation:
    """Triangulated points; a point that could not be solved has NaN rows.

    Attributes
    ----------
    points_mm : (P, 3) array
        The points in the reference frame, mm.
    covariance_mm2 : (P, 3, 3) array
        Their covariance ``(J^T W J)^-1`` from the pixel noise alone (the cameras taken as exact), mm^2.
    rms_px : (P,) array
        RMS over the point's observations of the norm of the 2-D reprojection error, pixels.
    n_cameras : (P,) int array
        How many different cameras see the point.
    converged : (P,) bool array
        The solve ended on its step tolerance, the normal matrix was regular and the point is in
        front of every camera that sees it.
    """

    points_mm: np.ndarray
    covariance_mm2: np.ndarray
    rms_px: np.ndarray
    n_cameras: np.ndarray
    converged: np.ndarray


def point_jacobian(intrinsics: Intrinsics, pose: Pose, points_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of reference-frame points and their derivative with respect to the point.

    Parameters
    ----------
    intrinsics : Intrinsics
    pose : Pose
        Camera from reference: ``P_l = S P + T``.
    points_ref : (N, 3) array
        Points in the reference frame, mm.

    Returns
    -------
    pixels : (N, 2) array
    d_pixels_d_point : (N, 2, 3) array
        ``d pixel / d P = (d pixel / d P_l) S``, pixels per mm.
    """
    s = pose.matrix
    lens = np.asarray(points_ref, float) @ s.T + np.asarray(pose.tvec_mm)
    pixels, _, d_lens = project_lens_jacobian(intrinsics, lens, names=())
    return pixels, d_lens[..., 0:1] * s[0] + d_lens[..., 1:2] * s[1] + d_lens[..., 2:3] * s[2]


def triangulate(
    intrinsics: Sequence[Intrinsics], poses: Sequence[Pose], point: np.ndarray, camera: np.ndarray,
    pixels: np.ndarray, noise_px: Sequence[float], start_mm: np.ndarray | None = None, iterations: int = 20,
) -> Triangulation:
    """Triangulate points from their pixels in two or more calibrated cameras.

    Parameters
    ----------
    intrinsics, poses : sequences of C
        The cameras; ``poses[c]`` maps the reference frame to camera ``c``'s lens frame.
    point : (M,) int array
        The point ``0..P-1`` of each observation.
    camera : (M,) int array
        The camera ``0..C-1`` of each observation.
    pixels : (M, 2) array
        The observed pixels (OpenCV origin).
    noise_px : sequence of C floats
        Each camera's pixel noise sigma: the weights ``1 / sigma^2`` of the cost and of the covariance.
    start_mm : (P, 3) array, optional
        Starting points, mm; default the rays' least-squares intersection. Sets ``P`` when given, else
        ``P = max(point) + 1``.
    iterations : int
        The most Gauss-Newton steps per point.

    Returns
    -------
    Triangulation
        A point seen by fewer than two cameras, or whose rays are (nearly) parallel, has NaN rows and
        ``converged`` False; it raises nothing.

    Notes
    -----
    Each point has its own Gauss-Newton solve, all of them vectorised. A step that does not lower the
    weighted cost is halved; a point's solve ends when its step falls below ``STEP_TOLERANCE`` times its
    mean distance to its cameras (a full step is then taken, a halved one not: the cost has stopped
    decreasing). A point still moving after ``iterations`` steps, or behind a camera that sees it, is
    returned with ``converged`` False.
    """
    point, camera, pixels, sigma = _checked(intrinsics, poses, point, camera, pixels, noise_px)
    n_points = len(start_mm) if start_mm is not None else (int(point.max()) + 1 if point.size else 0)
    if point.size and point.max() >= n_points:
        raise ValueError(f"point index {point.max()} for {n_points} starting points")
    rotations = np.array([p.matrix for p in poses]).reshape(-1, 3, 3)
    centres = -np.einsum("cji,cj->ci", rotations, np.array([p.tvec_mm for p in poses], float).reshape(-1, 3))
    seen = np.zeros((n_points, len(poses)), bool)
    seen[point, camera] = True
    n_cameras = seen.sum(axis=1)
    n_obs = np.bincount(point, minlength=n_points)

    if start_mm is None:
        x, ok = _intersect_rays(intrinsics, rotations, centres, point, camera, pixels, n_points)
    else:
        x = np.array(start_mm, float).reshape(n_points, 3)
        ok = np.all(np.isfinite(x), axis=1)
    ok &= n_cameras >= 2
    x[~ok] = np.nan
    reach = _sum_by_point(np.linalg.norm(x[point] - centres[camera], axis=1), point, n_points) / np.maximum(n_obs, 1)
    weight = 1.0 / sigma[camera] ** 2
    solve = partial(_normal_equations, list(zip(intrinsics, poses)), rotations, point, camera, pixels, weight)

    # Gauss-Newton; a step that does not lower the cost is halved; the solve ends when the step falls below tolerance
    h, g, cost, _, _ = solve(x, ok)
    inverse, regular = _invert(h)
    ok &= regular
    step = -_times(inverse, g)
    shrink = np.ones(n_points)
    done, converged = ~ok, np.zeros(n_points, bool)
    for _ in range(iterations):
        if done.all():
            break
        small = ~done & (shrink * np.linalg.norm(step, axis=1) <= STEP_TOLERANCE * reach)
        full = small & (shrink == 1.0)
        x[full] += step[full]  # the last full step is taken: its error is second order in it
        converged |= small
        done |= small
        trying = ~done
        trial = x + shrink[:, None] * step
        h, g, trial_cost, _, _ = solve(trial, trying)
        better = trying & (trial_cost <= cost)
        inverse, regular = _invert(h)
        failed = better & ~regular
        better &= regular
        x[better], cost[better], shrink[better] = trial[better], trial_cost[better], 1.0
        step[better] = -_times(inverse[better], g[better])
        shrink[trying & ~better] *= 0.5
        ok &= ~failed
        done |= failed

    h, _, _, squares, behind = solve(x, ok)
    covariance, regular = _invert(h)
    ok &= regular
    x[~ok], covariance[~ok] = np.nan, np.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(ok, np.sqrt(squares / n_obs), np.nan)
    return Triangulation(x, covariance, rms, n_cameras, converged & ok & ~behind)


def _checked(intrinsics, poses, point, camera, pixels, noise_px):
    """The observations as arrays, or ``ValueError`` naming what is inconsistent."""
    if len(intrinsics) != len(poses) or len(noise_px) != len(poses):
        raise ValueError(f"{len(intrinsics)} intrinsics, {len(poses)} poses and {len(noise_px)} noise sigmas")
    sigma = np.asarray(noise_px, float)
    if not np.all(np.isfinite(sigma) & (sigma > 0)):
        raise ValueError(f"noise_px must be positive and finite, got {sigma}")
    point, camera = np.asarray(point), np.asarray(camera)
    pixels = np.asarray(pixels, float)
    m = len(point)
    if point.shape != (m,) or camera.shape != (m,) or pixels.shape != (m, 2):
        raise ValueError(f"point {point.shape}, camera {camera.shape}, pixels {pixels.shape}: want (M,), (M,), (M, 2)")
    for name, index, top in (("point", point, None), ("camera", camera, len(poses))):
        if m and (not np.issubdtype(index.dtype, np.integer) or index.min() < 0 or (top and index.max() >= top)):
            raise ValueError(f"{name} indices must be integers in 0..{'P-1' if top is None else top - 1}")
    return point.astype(np.intp), camera.astype(np.intp), pixels, sigma


def _intersect_rays(intrinsics, rotations, centres, point, camera, pixels, n_points):
    """The least-squares intersection ``X = argmin sum |(I - d d^T)(X - C)|^2`` of each point's rays.

    Returns the points (P, 3) and whether each one's normal matrix ``sum (I - d d^T)`` is regular.
    """
    direction = np.empty((len(point), 3))
    for c, intr in enumerate(intrinsics):
        obs = camera == c
        lam = intr.focal_length_mm
        sensor = pixels_to_sensor(pixels[obs], intr.cod_px, intr.pixel_size_mm)
        pf = sensor_to_frontal(sensor, intr.tilt, lam)  # exact: the tilt is a homography (paper Eq. 4)
        q = pf
        for _ in range(2):  # fixed-point undistortion Q <- Q + P_f - d(Q), each step kept only if it helps
            miss = pf - distort_frontal(intr, q)
            trial = q + miss
            better = np.linalg.norm(pf - distort_frontal(intr, trial), axis=1) < np.linalg.norm(miss, axis=1)
            q = np.where(better[:, None], trial, q)
        lens = np.concatenate([q, np.full((len(q), 1), lam)], axis=1)
        direction[obs] = lens @ rotations[c]  # S^T d_l
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    projector = np.eye(3) - direction[:, :, None] * direction[:, None, :]
    a = _sum_by_point(projector, point, n_points)
    seen_from = centres[camera]
    b = _sum_by_point(seen_from - direction * np.sum(direction * seen_from, axis=1, keepdims=True), point, n_points)
    inverse, regular = _invert(a)
    return _times(inverse, b), regular


def _normal_equations(cameras, rotations, point, camera, pixels, weight, x, active):
    """``J^T W J`` (P, 3, 3), ``J^T W r`` (P, 3), ``r^T W r`` (P,), ``r^T r`` (P,) and "behind a camera" (P,).

    Over the observations (``point, camera, pixels, weight``, each (M, ...)) of the points ``x`` (P, 3)
    marked ``active`` (P,) bool; zeros (False) for the others. ``cameras`` are ``(Intrinsics, Pose)`` pairs.
    """
    n_points = len(x)
    obs = np.flatnonzero(active[point])
    residual, jac, depth = np.empty((obs.size, 2)), np.empty((obs.size, 2, 3)), np.empty(obs.size)
    seen_by = camera[obs]
    for c, (intr, pose) in enumerate(cameras):
        sel = seen_by == c
        xs = x[point[obs[sel]]]
        pix, jac[sel] = point_jacobian(intr, pose, xs)
        residual[sel] = pix - pixels[obs[sel]]
        depth[sel] = xs @ rotations[c, 2] + pose.tvec_mm[2]
    w, p = weight[obs], point[obs]
    wj = w[:, None, None] * jac
    squares = np.sum(residual * residual, axis=1)
    with np.errstate(invalid="ignore"):
        h = _sum_by_point(np.sum(wj[:, :, :, None] * jac[:, :, None, :], axis=1), p, n_points)
        g = _sum_by_point(np.sum(wj * residual[:, :, None], axis=1), p, n_points)
        cost = _sum_by_point(w * squares, p, n_points)
    behind = _sum_by_point((depth <= 0).astype(float), p, n_points) > 0
    return h, g, cost, _sum_by_point(squares, p, n_points), behind


def _sum_by_point(values: np.ndarray, point: np.ndarray, n_points: int) -> np.ndarray:
    """Sums ``(P, ...)`` of per-observation ``values`` ``(M, ...)`` over the observations of each point."""
    k = int(np.prod(values.shape[1:]))
    flat = values.reshape(len(point), k)
    index = (point[:, None] * k + np.arange(k)).ravel()
    sums = np.bincount(index, weights=flat.ravel(), minlength=n_points * k)
    return sums.reshape((n_points,) + values.shape[1:])


def _invert(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses (P, 3, 3) of symmetric positive semi-definite matrices (P, 3, 3) and whether each is regular.

    The adjugate over the determinant; regular where ``det > RCOND trace^3`` (then the smallest eigenvalue
    exceeds ``RCOND`` times the largest), else NaN.
    """
    a00, a01, a02, a11, a12, a22 = (a[:, i, j] for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    regular = det > RCOND * (a00 + a11 + a22) ** 3  # False for NaN too
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(regular, 1.0 / det, np.nan)
    adjugate = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], axis=-1).reshape(-1, 3, 3)
    return adjugate * scale[:, None, None], regular


def _times(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Products ``m v`` (P, 3) of matrices (P, 3, 3) and vectors (P, 3)."""
    return np.sum(m * v[:, None, :], axis=2)
