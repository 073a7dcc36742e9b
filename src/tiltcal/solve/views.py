"""Per-view statistics of a calibration's points, for every view at once (linear in points and views).

:func:`view_geometry` gives each view's point count, centroid, principal axes and spreads of the
world points, the ranges along those axes and of the pixels: what the input checks, the choice
between the 2.5-D closed form and Zhang's method, and the identifiability diagnosis need.
:func:`segment_gram` sums outer products per view (the normal matrices of per-view linear systems).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "ViewGeometry",
    "view_geometry",
    "view_order",
    "view_rows",
    "segment_gram",
    "target_neighbours",
    "PLANAR_RTOL",
    "SINGLE_VIEW_PLANAR_RTOL",
    "planar_spread",
    "COLLINEAR_RTOL",
]

PLANAR_RTOL = 1e-2  # smallest principal spread below this fraction of the largest: a plane
# one view alone: a plane below this (Zhang's method cannot calibrate one view; the 2.5-D closed form does from
# about 1e-3, and one view of two grids 0.5 mm apart over 100 mm, 8.6e-3, was calibrated right in 20 of 20)
SINGLE_VIEW_PLANAR_RTOL = 1e-6
COLLINEAR_RTOL = 1e-9  # middle spread below this fraction of the largest: a line
_GRAM_ROWS = 8192  # rows per block of segment_gram: bounded memory for any number of points


@dataclass(frozen=True)
class ViewGeometry:
    """What :func:`view_geometry` returns, one row per view.

    ``counts`` (V,); ``centroid_mm`` (V, 3); ``axes`` (V, 3, 3), rows the principal directions of the
    world points by decreasing spread (a right-handed frame); ``spread_mm`` (V, 3) the singular values
    of the centred points; ``extent_mm`` (V, 3) their range along each axis; ``pixel_extent_px`` (V, 2).
    """

    counts: np.ndarray
    centroid_mm: np.ndarray
    axes: np.ndarray
    spread_mm: np.ndarray
    extent_mm: np.ndarray
    pixel_extent_px: np.ndarray

    @property
    def planar(self) -> np.ndarray:
        """(V,) bool: the view's world points lie on one plane (:func:`planar_spread`; of a single view,
        ``SINGLE_VIEW_PLANAR_RTOL``)."""
        return planar_spread(self.spread_mm, PLANAR_RTOL if len(self.counts) > 1 else SINGLE_VIEW_PLANAR_RTOL)

    @property
    def collinear(self) -> np.ndarray:
        """(V,) bool: the view's world points lie on one line (or one point)."""
        return self.spread_mm[:, 1] <= COLLINEAR_RTOL * self.spread_mm[:, 0]


def planar_spread(spread_mm: np.ndarray, rtol: float = PLANAR_RTOL) -> np.ndarray:
    """Whether points of principal spreads ``spread_mm`` (..., 3), largest first, lie on one plane: the least spread
    at most ``rtol`` of the most (the one criterion of the views and of the target's deformation)."""
    spread = np.asarray(spread_mm, float)
    return spread[..., 2] <= rtol * spread[..., 0]


def view_order(view: np.ndarray) -> np.ndarray:
    """The rows sorted by view, in their order within a view (a stable sort); one pass when they already are."""
    view = np.asarray(view)
    if len(view) < 2 or bool(np.all(view[1:] >= view[:-1])):
        return np.arange(len(view))
    return np.argsort(view, kind="stable")


def view_rows(view: np.ndarray, n_views: int) -> list[np.ndarray]:
    """The input rows of each view, ``[rows of view 0, rows of view 1, ...]`` (index arrays)."""
    return np.split(view_order(view), np.cumsum(np.bincount(view, minlength=n_views))[:-1])


def _sorted_segments(view: np.ndarray, n_views: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(order, starts, counts)``: the rows sorted by view and where each view starts (every view has rows)."""
    order = view_order(view)
    counts = np.bincount(view, minlength=n_views)
    return order, np.cumsum(counts) - counts, counts


def view_geometry(points_w: np.ndarray, pixels: np.ndarray | None, view: np.ndarray, n_views: int) -> ViewGeometry:
    """:class:`ViewGeometry` of ``points_w`` (N, 3) mm and ``pixels`` (N, 2) px; ``view`` (N,) in ``0..V-1``.

    Every view must have at least one point. ``pixels`` None: ``pixel_extent_px`` is 0.
    """
    order, starts, counts = _sorted_segments(view, n_views)
    p = np.asarray(points_w, float)[order]
    pix = np.zeros((len(order), 2)) if pixels is None else np.asarray(pixels, float)[order]
    v = view[order]
    centroid = np.add.reduceat(p, starts) / counts[:, None]
    c = p - centroid[v]
    scatter = segment_gram(c, starts)
    w, vec = np.linalg.eigh(scatter)  # ascending
    axes = vec[:, :, ::-1].transpose(0, 2, 1).copy()  # rows by decreasing spread
    axes[:, 2] *= np.sign(np.linalg.det(axes))[:, None]  # right-handed
    spread = np.sqrt(np.maximum(w[:, ::-1], 0.0))
    along = np.einsum("nj,nkj->nk", c, axes[v])
    extent = np.maximum.reduceat(along, starts) - np.minimum.reduceat(along, starts)
    pixel_extent = np.maximum.reduceat(pix, starts) - np.minimum.reduceat(pix, starts)
    return ViewGeometry(counts, centroid, axes, spread, extent, pixel_extent)


def segment_gram(rows: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """``sum a a^T`` over the rows ``a`` of each segment: ``rows`` (M, k) sorted by segment, ``starts`` (S,).

    Returns (S, k, k). Blocks of ``_GRAM_ROWS`` rows at a time keep the memory bounded.
    """
    m, k = rows.shape
    seg = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, m]))
    out = np.zeros((len(starts), k, k))
    for lo in range(0, m, _GRAM_ROWS):
        blk, sv = rows[lo : lo + _GRAM_ROWS], seg[lo : lo + _GRAM_ROWS]
        first = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
        out[sv[first]] += np.add.reduceat(blk[:, :, None] * blk[:, None, :], first)
    return out


def target_neighbours(points_w: np.ndarray, view: np.ndarray, rows: np.ndarray, k: int = 8) -> np.ndarray:
    """The ``k`` nearest other points of the same view on the target, for the sorted rows ``rows``: (len(rows), k).

    Nearest in world coordinates (the board's own grid, whatever the pose). A view of ``k`` points or
    fewer repeats its points to fill the row. Brute force against the points of each row's view: time
    and memory ``len(rows)`` times the view's point count, so ask only for the points that need it.
    """
    pw, view, rows = np.asarray(points_w, float), np.asarray(view), np.asarray(rows, int)
    out = np.empty((len(rows), k), int)
    for v in np.unique(view[rows]):
        mine = rows[view[rows] == v]
        members = np.flatnonzero(view == v)
        d2 = np.sum((pw[mine][:, None, :] - pw[members][None, :, :]) ** 2, axis=2)
        d2[members[None, :] == mine[:, None]] = np.inf  # not itself
        m = min(k, len(members) - 1)
        near = np.argpartition(d2, m - 1, axis=1)[:, :m] if m > 0 else np.zeros((len(mine), 1), int)
        out[np.searchsorted(rows, mine)] = members[near[:, np.arange(k) % max(m, 1)]]
    return out
