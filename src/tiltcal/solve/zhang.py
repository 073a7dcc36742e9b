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

from tiltcal.model.camera import Intrinsics, Pose
from tiltcal.model.rotations import matrix_to_rodrigues, nearest_rotation
from tiltcal.solve.views import ViewGeometry, segment_gram, view_geometry, view_order

__all__ = ["plane_coordinates", "homographies", "planar_init"]


def plane_coordinates(points_w: np.ndarray, view: np.ndarray, geometry: ViewGeometry) -> np.ndarray:
    """In-plane coordinates ``(x, y)`` (N, 2) of every point in its view's plane frame ``B (P - o)``.

    ``B`` is the view's principal axes and ``o`` its centroid (:class:`~tiltcal.solve.views.ViewGeometry`); for a
    planar view the third coordinate is 0.
    """
    return np.einsum("nj,nkj->nk", np.asarray(points_w, float) - geometry.centroid_mm[view], geometry.axes[view, :2])


def homographies(xy: np.ndarray, pixels: np.ndarray, view: np.ndarray, n_views: int) -> np.ndarray:
    """Homography ``H_v`` of every view, ``pixels ~ H_v (x, y, 1)``: normalised DLT (Hartley), (V, 3, 3).

    Each view's points are moved to their centroid and scaled to a mean distance of sqrt(2), in the
    plane and in the image; the null vector of the 9 x 9 normal matrix of the DLT rows of each view
    gives ``H``, brought back and scaled to ``H[2, 2] = 1``.
    """
    order = view_order(view)
    counts = np.bincount(view, minlength=n_views)
    starts = np.cumsum(counts) - counts
    v = view[order]

    def normaliser(p):  # (V, 3, 3) similarity of each view
        m = np.add.reduceat(p, starts) / counts[:, None]
        dist = np.add.reduceat(np.hypot(*(p - m[v]).T), starts) / counts
        s = np.sqrt(2.0) / np.maximum(dist, 1e-300)
        t = np.zeros((n_views, 3, 3))
        t[:, 0, 0] = t[:, 1, 1] = s
        t[:, :2, 2] = -s[:, None] * m
        t[:, 2, 2] = 1.0
        return t

    p_xy, p_pix = np.asarray(xy, float)[order], np.asarray(pixels, float)[order]
    ta, tb = normaliser(p_xy), normaliser(p_pix)
    a = np.einsum("nij,nj->ni", ta[v], np.column_stack([p_xy, np.ones(len(v))]))
    b = np.einsum("nij,nj->ni", tb[v], np.column_stack([p_pix, np.ones(len(v))]))
    z = np.zeros_like(a)
    rows = np.empty((2 * len(v), 9))  # two DLT rows per point, interleaved: each view's rows stay together
    rows[0::2] = np.hstack([a, z, -b[:, 0:1] * a])
    rows[1::2] = np.hstack([z, a, -b[:, 1:2] * a])
    _, vec = np.linalg.eigh(segment_gram(rows, 2 * starts))
    h = np.linalg.solve(tb, vec[:, :, 0].reshape(n_views, 3, 3) @ ta)
    return h / h[:, 2:, 2:]


def _v(h: np.ndarray, i: int, j: int) -> np.ndarray:
    """Zhang's constraint rows of homographies (V, 3, 3): ``h_i^T W h_j`` in ``(w11, w13, w22, w23, w33)`` (w12 = 0)."""
    a, b = h[:, :, i], h[:, :, j]
    return np.stack(
        [a[:, 0] * b[:, 0], a[:, 0] * b[:, 2] + a[:, 2] * b[:, 0], a[:, 1] * b[:, 1],
         a[:, 1] * b[:, 2] + a[:, 2] * b[:, 1], a[:, 2] * b[:, 2]],
        axis=1,
    )


def planar_init(
    points_w: np.ndarray,
    pixels: np.ndarray,
    view: np.ndarray,
    pixel_size_mm: tuple[float, float],
    image_size: tuple[int, int],
    geometry: ViewGeometry | None = None,
) -> tuple[Intrinsics, list[Pose]]:
    """Frontal, distortion-free intrinsics and every view's pose from planar views.

    ``view`` (N,) numbers the views ``0..V-1``, each coplanar (any plane); ``geometry`` is their
    :func:`~tiltcal.solve.views.view_geometry` when the caller has it. Raises ``ValueError`` when the
    homographies do not determine a camera.
    """
    n_views = int(view.max()) + 1
    geometry = geometry or view_geometry(points_w, pixels, view, n_views)
    sx, sy = (float(s) for s in pixel_size_mm)
    a = sy / sx  # fx = a fy
    homs = homographies(plane_coordinates(points_w, view, geometry), pixels, view, n_views)
    if n_views >= 2:
        # W = K^-T K^-1 up to scale, with w12 = 0 and w11 = w22 / a^2: unknowns (w22, w13, w23, w33)
        v = np.concatenate([_v(homs, 0, 1), _v(homs, 0, 0) - _v(homs, 1, 1)])
        rows = np.column_stack([v[:, 0] / a**2 + v[:, 2], v[:, 1], v[:, 3], v[:, 4]])
        _, _, vt = np.linalg.svd(rows, full_matrices=False)  # (2V, 4): the reduced SVD, linear in views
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
    m = np.linalg.inv(k) @ homs
    scale = 1.0 / np.linalg.norm(m[:, :, 0], axis=1)
    scale = np.where(scale * m[:, 2, 2] < 0, -scale, scale)[:, None]
    r1, r2 = scale * m[:, :, 0], scale * m[:, :, 1]
    r = nearest_rotation(np.stack([r1, r2, np.cross(r1, r2)], axis=2))
    # back to the user's world frame: P_plane = B (P - o) -> S = R B, T = t - R B o
    s = r @ geometry.axes
    t = scale * m[:, :, 2] - np.einsum("vij,vj->vi", s, geometry.centroid_mm)
    poses = [Pose.from_arrays(rv, tv) for rv, tv in zip(matrix_to_rodrigues(s), t)]
    intr = Intrinsics(float(fy * sy), (float(cx), float(cy)), 0.0, 0.0, 0.0, 0.0, (sx, sy))
    return intr, poses
