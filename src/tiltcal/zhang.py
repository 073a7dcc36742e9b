"""Initialisation for planar views: Zhang's homography method, frontal and distortion-free.

A planar view makes the gRAC system lose its ``Z`` columns (docs/model.md section 6), so views whose
points are coplanar are initialised the usual way: a homography per view (normalised DLT), the
image of the absolute conic from all of them with zero skew and the aspect ratio fixed by the known
pixel pitches (``fx / fy = sy / sx``), then each pose from its homography. Tilt and distortion start
at 0; the refinement estimates them.

With one planar view the centre is not determined by the homography: it is fixed at the image
centre and only the focal length is solved.
"""

from __future__ import annotations

import numpy as np

from .camera import Intrinsics, Pose
from .rotations import matrix_to_rodrigues, nearest_rotation

__all__ = ["plane_frame", "homography", "planar_init", "is_planar"]


def is_planar(points_w: np.ndarray, rtol: float = 1e-6) -> bool:
    """Whether the points lie on one plane (smallest principal spread below ``rtol`` of the largest)."""
    pw = np.asarray(points_w, float)
    s = np.linalg.svd(pw - pw.mean(axis=0), compute_uv=False)
    return bool(s[-1] <= rtol * s[0])


def plane_frame(points_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``B`` and origin ``o`` with ``B @ (P - o)`` having ``z = 0`` for coplanar points."""
    pw = np.asarray(points_w, float)
    o = pw.mean(axis=0)
    _, _, vt = np.linalg.svd(pw - o)
    b = vt.copy()
    if np.linalg.det(b) < 0:
        b[2] = -b[2]
    return b, o


def homography(xy: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Homography ``H`` with ``pixels ~ H (x, y, 1)``: normalised DLT (Hartley)."""

    def norm(p):
        m = p.mean(axis=0)
        s = np.sqrt(2.0) / max(np.sqrt(((p - m) ** 2).sum(axis=1)).mean(), 1e-300)
        return np.array([[s, 0, -s * m[0]], [0, s, -s * m[1]], [0, 0, 1.0]])

    ta, tb = norm(xy), norm(pixels)
    a = np.column_stack([xy, np.ones(len(xy))]) @ ta.T
    b = np.column_stack([pixels, np.ones(len(pixels))]) @ tb.T
    z = np.zeros_like(a)
    rows = np.vstack([np.hstack([a, z, -b[:, 0:1] * a]), np.hstack([z, a, -b[:, 1:2] * a])])
    _, _, vt = np.linalg.svd(rows, full_matrices=False)
    h = np.linalg.solve(tb, vt[-1].reshape(3, 3) @ ta)
    return h / h[2, 2]


def _v(h: np.ndarray, i: int, j: int) -> np.ndarray:
    """Zhang's constraint row: ``h_i^T W h_j`` in ``(w11, w13, w22, w23, w33)`` (w12 = 0)."""
    a, b = h[:, i], h[:, j]
    return np.array([a[0] * b[0], a[0] * b[2] + a[2] * b[0], a[1] * b[1], a[1] * b[2] + a[2] * b[1], a[2] * b[2]])


def planar_init(
    views: list[tuple[np.ndarray, np.ndarray]],
    pixel_size_mm: tuple[float, float],
    image_size: tuple[int, int],
) -> tuple[Intrinsics, list[Pose]]:
    """Frontal, distortion-free intrinsics and every view's pose from planar views.

    ``views`` are ``(points_w (N, 3), pixels (N, 2))`` pairs, each coplanar (any plane).
    Raises ``ValueError`` when the homographies do not determine a camera.
    """
    sx, sy = (float(s) for s in pixel_size_mm)
    a = sy / sx  # fx = a fy
    frames, homs = [], []
    for pw, pix in views:
        b, o = plane_frame(pw)
        xy = ((np.asarray(pw, float) - o) @ b.T)[:, :2]
        frames.append((b, o))
        homs.append(homography(xy, np.asarray(pix, float)))
    if len(homs) >= 2:
        # W = K^-T K^-1 up to scale, with w12 = 0 and w11 = w22 / a^2: unknowns (w22, w13, w23, w33)
        rows = []
        for h in homs:
            for v in (_v(h, 0, 1), _v(h, 0, 0) - _v(h, 1, 1)):
                rows.append([v[0] / a**2 + v[2], v[1], v[3], v[4]])
        _, _, vt = np.linalg.svd(np.array(rows))
        w22, w13, w23, w33 = vt[-1] / vt[-1][0]
        w11 = 1.0 / a**2
        cx, cy = -w13 / w11, -w23
        f2 = w33 - w11 * cx**2 - cy**2
    else:
        cx, cy = (image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0
        # principal point known: solve f from h1^T W h2 = 0 and |h1|_W = |h2|_W with w33 = c + f^2
        h = np.linalg.solve(np.array([[1.0, 0, cx], [0, 1.0, cy], [0, 0, 1]]), homs[0])  # centred pixels
        # in centred pixels: W = diag(1/a^2, 1, f^2): h1.W.h2 = 0 -> f^2 = -(x1 x2 / a^2 + y1 y2) / (z1 z2)
        h1, h2 = h[:, 0], h[:, 1]
        f2_a = -(h1[0] * h2[0] / a**2 + h1[1] * h2[1]) / (h1[2] * h2[2]) if abs(h1[2] * h2[2]) > 1e-15 else np.nan
        f2_b = -((h1[0] ** 2 - h2[0] ** 2) / a**2 + h1[1] ** 2 - h2[1] ** 2) / (h1[2] ** 2 - h2[2] ** 2)
        good = [v for v in (f2_a, f2_b) if np.isfinite(v) and v > 0]
        f2 = float(np.mean(good)) if good else np.nan
    if not np.isfinite(f2) or f2 <= 0:
        raise ValueError("the planar views do not determine a focal length (too little perspective: tilt the board)")
    fy = np.sqrt(f2)
    k = np.array([[a * fy, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    kinv = np.linalg.inv(k)
    poses = []
    for (b, o), h in zip(frames, homs):
        m = kinv @ h
        scale = 1.0 / np.linalg.norm(m[:, 0])
        if (scale * m[:, 2])[2] < 0:
            scale = -scale
        r = nearest_rotation(
            np.column_stack([scale * m[:, 0], scale * m[:, 1], np.cross(scale * m[:, 0], scale * m[:, 1])])
        )
        t = scale * m[:, 2]
        # back to the user's world frame: P_plane = B (P - o) -> S = R B, T = t - R B o
        s = r @ b
        poses.append(Pose.from_arrays(matrix_to_rodrigues(s), t - s @ o))
    intr = Intrinsics(float(fy * sy), (float(cx), float(cy)), 0.0, 0.0, 0.0, 0.0, (sx, sy))
    return intr, poses
