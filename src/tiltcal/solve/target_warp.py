"""A target that is not the one declared: mrcal's two-parameter warp, a stretch and a depth scale, chosen like the
lens model (docs/model.md section 6).

A printed board bows. Declared flat, a sag of 0.5 mm over 200 mm moved the focal length by 0.6-0.8 % (3-4
sigma on 12 views, 11 with 15) with nothing in the residuals to warn: the poses and the distortion absorb
most of it. mrcal's deformation of a flat board, ``z = c_x (1 - x_n^2) + c_y (1 - y_n^2)`` with ``x_n, y_n``
the board coordinates scaled to ``[-1, 1]`` over its extent, is two parameters shared by every view (the
sag at the board's centre along x and along y, mm).

A print also stretches: a printer's or a plotter's feed scales one axis, 0.3 % is common. Declared as
printed, 15 views of a print 0.3 % wide in x were refused as systematic in 16 of 20 captures and returned 4 to
40 sigma wrong in the others (the tilt and the decentering absorb it). The stretch ``s`` scales the board's x
about its centre, ``x' = x_c + (x - x_c)(1 + s)``; the y pitch is the gauge (a uniform scale of a planar board
only scales the poses' translations, which the data cannot tell from the pitch given), so ``s`` is the x pitch
over the y pitch, minus 1. Separable from a wrong pixel pitch ratio because the board turns in its plane
between views (the pixel aspect is in the image's axes, the stretch in the board's).

A 2.5-D target's depths can be off the same way (a spacer 1 % thick, grids printed large: the same against the y
pitch): ``d`` scales them about the middle of their range, ``z' = z_c + (z - z_c)(1 + d)``. Declared as built, 11
views with the depth steps 1 % long were refused as systematic; fitted, every estimate was within 1 sigma. A
2.5-D target has no bow here (mrcal's warp is of one plane).

:func:`measure_warp` takes the Gauss-Newton step on ``(c_x, c_y, s)`` (``(s, d)`` for a 2.5-D target) with every
other parameter refitted to first order (:mod:`tiltcal.solve.nuisance`), and refits with the points deformed while
the step is long. Each part is fitted when it is beyond chance, like a lens term: the bow when its two
coefficients' Mahalanobis distance squared is above ``WARP_CHI2`` (18.4, a chi-square with 2 degrees of freedom
at ``p = 1e-4``, the tilt evidence's ``ALPHA``), the stretch and the depth scale when more than ``STRETCH_Z`` (3.89,
the same ``p`` with one degree of freedom) sigmas from 0, the covariance widened as the focal length's for errors
correlated within views. The calibration then fits the deformed target (``Calibration.target_warp``), and every
sigma gains ``G^T cov G``, ``G`` (k, C) each intrinsic's change per unit of each fitted part.

A planar board declared in another plane than ``Z = const`` (``Y = 0``, or any other), or at ``Z = 0`` with its grid
turned in the plane, is deformed in its own frame (:class:`BoardFrame`): its x axis along its grid, its normal the
bow's direction.
Taken for a 2.5-D target, such a board 1 mm bowed gave f 3-3.5 sigma off with a warning, or was refused as
systematic; now it is fitted as the same board declared at ``Z = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.model.covariance import mahalanobis
from tiltcal.solve.nuisance import PointJacobians, nuisance_step, point_jacobians
from tiltcal.solve.refine import Refinement, refine
from tiltcal.solve.views import planar_spread

__all__ = [
    "WARP_CHI2", "STRETCH_Z", "BoardFrame", "board_frame", "TargetWarp", "fitted_board", "target_extent",
    "depth_range", "warp_basis", "warped",
    "deformation_columns", "measure_warp", "with_warp_sensitivity",
]

WARP_CHI2 = 18.42  # chi-square with 2 degrees of freedom at p = 1e-4
STRETCH_Z = 3.891  # sqrt of the chi-square with 1 degree of freedom at p = 1e-4
LINEAR_Z = 3.0  # a step this many sigmas long or less is taken as it is; a longer one is refitted
MAX_WARP_STEPS = 4
MIN_BOW_BASIS = 1e-3  # a bow coefficient whose basis stays below this at every point is not measured (2 rows)
MAX_FRAME_POINTS = 256  # distinct points whose nearest neighbours give the grid's direction (board_frame)
GRID_COHERENCE = 0.9  # their directions' agreement modulo 90 deg (|mean exp(4 i theta)|) that makes them one grid


@dataclass(frozen=True)
class BoardFrame:
    """A planar board's own frame: ``rotation`` (3, 3), its rows the board's x, y and normal in world
    coordinates, and ``origin_mm`` (3,), a point of the plane; board coordinates ``(p - origin) R^T``."""

    rotation: np.ndarray
    origin_mm: np.ndarray

    def to_board(self, points_w: np.ndarray) -> np.ndarray:
        return (np.asarray(points_w, float) - self.origin_mm) @ self.rotation.T

    def to_world(self, points_b: np.ndarray) -> np.ndarray:
        return np.asarray(points_b, float) @ self.rotation + self.origin_mm

    def record(self) -> dict:
        return {"rotation": [[float(x) for x in row] for row in self.rotation],
                "origin_mm": [float(x) for x in self.origin_mm]}


def _spread(points_w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points' centroid (3,), principal spreads (3,) and axes (3, 3), largest first."""
    origin = points_w.mean(axis=0)
    _, spread, axes = np.linalg.svd(points_w - origin, full_matrices=False)
    return origin, spread, axes


def _planar(spread: np.ndarray) -> bool:
    """One plane, as the views' geometry judges it (:func:`~tiltcal.solve.views.planar_spread`; a board declared with
    ``Z`` jittered by 1e-9 mm, or by 3e-7 of its extent, is planar), and not one point."""
    return bool(spread[0] > 0 and planar_spread(spread))


def board_frame(points_w: np.ndarray) -> BoardFrame | None:
    """The :class:`BoardFrame` of points (N, 3) that lie in one plane (:func:`_planar`), else None (a 2.5-D target,
    whose depths are along ``Z``: a lattice is a stack along each of its axes, and a frame found from the points'
    places took a 9 x 6 grid in 10 steps for a stack along its y, every pose 1 % off with exit 0); None too for a
    board at exactly one ``Z`` whose grid runs along X and Y, which is its own frame.

    The board's x runs along its grid: the mean direction, modulo 90 deg, from each of up to ``MAX_FRAME_POINTS``
    of its distinct points to its nearest neighbour, or 45 deg from it when that gives the tighter bounding box (an
    asymmetric circle grid's nearest neighbours are diagonal); when those directions do not agree
    (``GRID_COHERENCE``: random points, two boards turned apart), the world's X in the plane, as declared. The bow's
    basis and the stretch are then along the board's edges: a grid turned 30 deg in the plane Z = 0 had its 1 mm
    bow reported as 1.59 mm, 8 sigma, with the basis along X and Y. Of the four directions, the one nearest the
    world's X (or Y when X is the plane's normal); the normal, the bow's positive direction, points along the world
    axis nearest it (``+Y`` for a board at ``Y = 0``)."""
    pw = _distinct(np.asarray(points_w, float))  # each target point once (a view each: 144,000 rows of 36 points)
    if len(pw) < 3:
        return None
    origin, spread, axes = _spread(pw)
    if not _planar(spread):
        return None
    normal = axes[2] * np.sign(axes[2][np.argmax(np.abs(axes[2]))])  # along the world axis nearest it: +Y for Y = 0
    u = axes[0] - (axes[0] @ normal) * normal
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    q = _distinct(np.round((pw - origin) @ np.column_stack([u, v]), 9))
    d = _nearest_steps(q)
    resultant = np.mean(np.exp(4j * np.arctan2(d[:, 1], d[:, 0])))
    world_x = np.eye(3)[0] if abs(normal[0]) < 0.9 else np.eye(3)[1]
    if abs(resultant) >= GRID_COHERENCE:  # a grid: its direction modulo 90 deg
        phi = 0.25 * np.angle(resultant)
        # an asymmetric circle grid's nearest neighbours are diagonal: of phi and phi + 45 deg, the tighter box's
        phi = min((phi, phi + np.pi / 4), key=lambda a: float(np.prod(np.ptp(q @ [[np.cos(a), -np.sin(a)],
                                                                                  [np.sin(a), np.cos(a)]], axis=0))))
    else:  # no one grid (random points, two boards turned apart): the world's X in the plane, as declared
        phi = float(np.arctan2(world_x @ v, world_x @ u))
    candidates = [np.cos(phi + k * np.pi / 2) * u + np.sin(phi + k * np.pi / 2) * v for k in range(4)]
    x = max(candidates, key=lambda c: float(c @ world_x))
    rotation = np.array([x, np.cross(normal, x), normal])
    if np.ptp(pw[:, 2]) == 0 and np.abs(rotation - np.eye(3)).max() <= 1e-9:
        return None  # already the board's own frame
    return BoardFrame(rotation, origin)


def _distinct(points: np.ndarray) -> np.ndarray:
    """The distinct rows of ``points`` (N, D), in lexicographic order (``np.unique(axis=0)``'s, a tenth of its time)."""
    if len(points) < 2:
        return points
    p = points[np.lexsort(points.T[::-1])]
    return p[np.r_[True, np.any(p[1:] != p[:-1], axis=1)]]


def _nearest_steps(points: np.ndarray, block: int = 16) -> np.ndarray:
    """From each of up to ``MAX_FRAME_POINTS`` of the distinct ``points`` (N, D), evenly taken, the step (M, D) to its
    nearest neighbour among all; ``block`` of them at a time (memory ``block N``, not ``M N D``: 200,000 points)."""
    taken = np.arange(0, len(points), max(1, len(points) // MAX_FRAME_POINTS))[:MAX_FRAME_POINTS]
    norms = np.einsum("ij,ij->i", points, points)
    nearest = np.empty(len(taken), int)
    for i in range(0, len(taken), block):
        rows = taken[i : i + block]
        dist = norms[None, :] - 2.0 * points[rows] @ points.T  # |a - b|^2 - |a|^2: the same order along each row
        dist[np.arange(len(rows)), rows] = np.inf  # the point itself
        nearest[i : i + block] = np.argmin(dist, axis=1)
    return points[nearest] - points[taken]


@dataclass(frozen=True)
class TargetWarp:
    """The target's deformation from the one declared: a planar board's bow ``coefficients_mm`` ``(c_x, c_y)`` and
    their ``covariance`` (2, 2), mm, over the target's ``extent_mm`` ``(x_min, x_max, y_min, y_max)``; the ``stretch``
    of its x pitch (relative) with its ``stretch_sigma``; a 2.5-D target's ``depth_scale`` (relative, of its depths
    about the middle of its ``depth_range_mm`` ``(z_min, z_max)``) with its ``depth_scale_sigma``. ``estimated``
    when the calibration fits the deformed target (the parts :attr:`parts`), with ``sensitivity`` (k, C), the change
    of each intrinsic per unit of each fitted part; ``joint_covariance`` (4, 4) is that of ``(c_x, c_y, s, d)``
    measured together (infinite variances for the parts a target does not have: a 2.5-D target's bow, a planar
    board's depth scale)."""

    coefficients_mm: np.ndarray
    covariance: np.ndarray
    extent_mm: tuple[float, float, float, float]
    estimated: bool = False
    sensitivity: np.ndarray | None = None
    few_poses: bool = False  # fewer than 5 distinct poses: measured, never fitted (correlated errors unsized)
    held_flat: bool = False  # target_warp=False (--flat-target): measured, not fitted
    stretch: float = 0.0  # the x pitch over the y pitch, minus 1
    stretch_sigma: float = np.inf
    joint_covariance: np.ndarray | None = None
    fitted: tuple[bool, bool, bool] | None = None  # (bow, stretch, depth) as the calibration fitted them
    depth_range_mm: tuple[float, float] | None = None  # a 2.5-D target's; None for a planar board
    depth_scale: float = 0.0  # the depths over the y pitch, minus 1
    depth_scale_sigma: float = np.inf
    frame: BoardFrame | None = None  # a planar board's own frame (another plane, or its grid turned), or None

    @property
    def bow_measured(self) -> np.ndarray:
        """Which of ``(c_x, c_y)`` the data measure (2,): not ``c_y`` on a board of two rows, whose ``1 - y_n^2`` is
        0 at every point (nor ``c_x`` on two columns)."""
        return np.isfinite(np.diag(self.covariance))

    @property
    def chi2(self) -> float:
        """The measured bow coefficients' Mahalanobis distance from a flat board, squared (NaN when none is)."""
        m = self.bow_measured
        return mahalanobis(self.coefficients_mm[m], self.covariance[np.ix_(m, m)]) ** 2 if m.any() else np.nan

    @property
    def shown(self) -> bool:
        """A bow beyond chance: ``chi2`` above ``WARP_CHI2`` (``STRETCH_Z^2`` when one coefficient is measured: the
        same ``p``)."""
        limit = WARP_CHI2 if self.bow_measured.all() else STRETCH_Z**2
        return bool(np.isfinite(self.chi2) and self.chi2 > limit)

    stretch_z = property(lambda self: _sigmas(self.stretch, self.stretch_sigma), doc="The stretch's sigmas from 0.")
    depth_z = property(lambda self: _sigmas(self.depth_scale, self.depth_scale_sigma),
                       doc="The depth scale's sigmas from 0.")
    stretch_shown = property(lambda self: _beyond(self.stretch_z), doc="A stretch beyond chance (``STRETCH_Z``).")
    depth_shown = property(lambda self: _beyond(self.depth_z), doc="A depth scale beyond chance (``STRETCH_Z``).")

    def _fits(self, part: int, shown: bool) -> bool:
        """Part ``part`` (bow, stretch, depth) fitted: as decided when the calibration fitted it (``fitted``: its
        final sigmas may put it either side of the threshold), else shown and not held, with 5 poses or more."""
        return self.fitted[part] if self.fitted is not None else shown and not (self.few_poses or self.held_flat)

    fits_bow = property(lambda self: self._fits(0, self.shown), doc="The bow is (to be) fitted.")
    fits_stretch = property(lambda self: self._fits(1, self.stretch_shown), doc="The stretch is (to be) fitted.")
    fits_depth = property(lambda self: self._fits(2, self.depth_shown), doc="The depth scale is (to be) fitted.")

    @property
    def unfitted(self) -> bool:
        """Some part is shown by the data and not fitted (held as declared, or too few poses)."""
        return (self.shown and not self.fits_bow) or (self.stretch_shown and not self.fits_stretch) or (
            self.depth_shown and not self.fits_depth
        )

    @property
    def significant(self) -> bool:
        """Some part is shown by the data, and to be fitted."""
        return self.fits_bow or self.fits_stretch or self.fits_depth

    @property
    def parts(self) -> tuple[bool, bool, bool, bool]:
        """Which of ``(c_x, c_y, s, d)`` the deformed target has (of the bow, the coefficients measured)."""
        bow_x, bow_y = (bool(b) for b in self.fits_bow & self.bow_measured)
        return (bow_x, bow_y, self.fits_stretch, self.fits_depth)

    def board(self, points_w: np.ndarray) -> np.ndarray:
        """The declared target's points ``points_w`` on the target as fitted (the parts shown)."""
        c = np.where(self.parts, [*self.coefficients_mm, self.stretch, self.depth_scale], 0.0)
        return warped(points_w, c[:2], self.extent_mm, c[2], c[3], self.depth_range_mm, self.frame)

    @property
    def sigma_mm(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))

    @property
    def extra(self) -> np.ndarray | None:
        """``G^T cov G`` (C, C): what the fitted deformation adds to the intrinsics' covariance; None if not fitted."""
        if not self.estimated or self.sensitivity is None:
            return None
        parts = np.asarray(self.parts, bool)
        return self.sensitivity.T @ self.joint_covariance[np.ix_(parts, parts)] @ self.sensitivity

    def warnings(self) -> list[dict]:
        """For each part (the bow, the stretch, the depth scale), a warning (``target-warp``, ``target-stretch``,
        ``target-depth``) when the calibration fits it, or when the data show it and it is not fitted."""
        bow = " and ".join(f"{c:.3f} +- {s:.2g} mm along {ax}" if np.isfinite(s) else f"an unmeasured amount along {ax}"
                           for c, s, ax in zip(self.coefficients_mm, self.sigma_mm, "xy"))
        stretch = _relative(self.stretch, self.stretch_sigma, self.stretch_z, "than its y pitch")
        depth = _relative(self.depth_scale, self.depth_scale_sigma, self.depth_z, "than declared against its y pitch")
        return [
            *self._warning("target-warp", self.shown, self.fits_bow,
                           f"the board may not be flat: the data show a bow of {bow} (chi-square {self.chi2:.0f})",
                           f"the board is not flat: it bows by {bow} at its centre (chi-square {self.chi2:.0f}); the "
                           "calibration fits the bowed board, and the sigmas include the warp's"),
            *self._warning("target-stretch", self.stretch_shown, self.fits_stretch,
                           f"the board may be stretched: the data say its x pitch is {stretch}",
                           f"the board is stretched: its x pitch is {stretch}; the calibration fits the stretched "
                           "board, and the sigmas include the stretch's",
                           "; measure the print, or estimate every point (--refine-target)"),
            *self._warning("target-depth", self.depth_shown, self.fits_depth,
                           f"the target's depths may be wrong: the data say its depth steps are {depth}",
                           f"the target's depths are not as declared: its depth steps are {depth}; the calibration "
                           "fits the target so scaled, and the sigmas include it", "; measure the target"),
        ]

    def _warning(self, code: str, shown: bool, fits: bool, seen: str, fitted: str, hint: str = "") -> list[dict]:
        """One part's warning: ``fitted`` when the calibration fits it, ``seen`` (and why not, ``hint``) when the data
        show it and it is not fitted, else none."""
        if shown and not fits:
            why = ("held as declared (--flat-target, or a camera of a rig)" if self.held_flat
                   else "not fitted with fewer than 5 distinct poses")
            message = f"{seen}, {why}: the sigmas do not include it{hint}"
        elif self.estimated and fits:
            message = fitted
        else:
            return []
        return [{"code": code, "message": message, "parameters": []}]

    def record(self) -> dict:
        """The JSON-ready ``target_warp`` of the calibration file (null for what the target does not have); read back
        by :func:`fitted_board`."""
        return {
            "coefficients_mm": [float(c) for c in self.coefficients_mm],
            "sigma_mm": [_finite(s) for s in self.sigma_mm],
            "chi2": _finite(self.chi2),
            "estimated": bool(self.estimated),
            "held_flat": bool(self.held_flat),
            "few_poses": bool(self.few_poses),
            "extent_mm": [float(e) for e in self.extent_mm],
            "bow_estimated": bool(self.estimated and self.fits_bow),
            "stretch": float(self.stretch),
            "stretch_sigma": _finite(self.stretch_sigma),
            "stretch_z": _finite(self.stretch_z),
            "stretch_estimated": bool(self.estimated and self.fits_stretch),
            "depth_range_mm": None if self.depth_range_mm is None else [float(z) for z in self.depth_range_mm],
            "depth_scale": float(self.depth_scale),
            "depth_scale_sigma": _finite(self.depth_scale_sigma),
            "depth_scale_z": _finite(self.depth_z),
            "depth_scale_estimated": bool(self.estimated and self.fits_depth),
            "board_frame": None if self.frame is None else self.frame.record(),
        }


def _relative(value: float, sigma: float, z: float, than: str) -> str:
    """``0.298 +- 0.027 % longer than ... (11 sigma)`` of a relative change ``value``."""
    longer = "longer" if value > 0 else "shorter"
    return f"{100 * abs(value):.3f} +- {100 * sigma:.2g} % {longer} {than} ({z:.0f} sigma)"


def _sigmas(value: float, sigma: float) -> float:
    return abs(value) / sigma if sigma > 0 else 0.0


def _beyond(z: float) -> bool:
    return bool(np.isfinite(z) and z > STRETCH_Z)


def _finite(x) -> float | None:
    return float(x) if np.isfinite(x) else None


def fitted_board(record: dict | None, points_w: np.ndarray) -> np.ndarray:
    """The declared points ``points_w`` on the target as a calibration file's ``target_warp`` ``record``
    (:meth:`TargetWarp.record`, checked) says it was fitted: as given when not estimated (or no record), else
    with the parts estimated (a file of 0.3, without the ``*_estimated`` keys, fitted a bow only)."""
    if not record or not record.get("estimated"):
        return np.asarray(points_w, float)
    bow = record["coefficients_mm"] if record.get("bow_estimated", True) else (0.0, 0.0)
    stretch = record.get("stretch", 0.0) if record.get("stretch_estimated") else 0.0
    depth = record.get("depth_scale", 0.0) if record.get("depth_scale_estimated") else 0.0
    frame = record.get("board_frame")
    frame = None if frame is None else BoardFrame(np.asarray(frame["rotation"], float),
                                                    np.asarray(frame["origin_mm"], float))
    return warped(points_w, bow, record["extent_mm"], stretch, depth, record.get("depth_range_mm"), frame)


def target_extent(points_w: np.ndarray) -> tuple[float, float, float, float] | None:
    """``(x_min, x_max, y_min, y_max)`` of any target's points (N, 3), or None without an extent in x and in y."""
    pw = np.asarray(points_w, float)
    if not len(pw):
        return None
    (x0, y0), (x1, y1) = pw[:, :2].min(axis=0), pw[:, :2].max(axis=0)
    return (float(x0), float(x1), float(y0), float(y1)) if x1 > x0 and y1 > y0 else None


def depth_range(points_w: np.ndarray) -> tuple[float, float] | None:
    """``(z_min, z_max)`` of a 2.5-D target's points (N, 3), or None for a planar board (:func:`_planar`, the views'
    criterion: measured on the ``Z`` range instead, a board jittered by 2.3e-7 of its extent was 2.5-D here and
    planar to the views, its bow unchecked and u0 94 sigma off)."""
    pw = np.asarray(points_w, float)
    if len(pw) < 3:
        return None
    return None if _planar(_spread(pw)[1]) else (float(pw[:, 2].min()), float(pw[:, 2].max()))


def warp_basis(points_w: np.ndarray, extent) -> np.ndarray:
    """``(1 - x_n^2, 1 - y_n^2)`` (N, 2) of each point, ``x_n, y_n`` its board coordinates scaled to ``[-1, 1]``."""
    x0, x1, y0, y1 = extent
    pw = np.asarray(points_w, float)
    xn = (2.0 * pw[:, 0] - (x0 + x1)) / (x1 - x0)
    yn = (2.0 * pw[:, 1] - (y0 + y1)) / (y1 - y0)
    return np.column_stack([1.0 - xn**2, 1.0 - yn**2])


def warped(points_w: np.ndarray, coefficients_mm, extent, stretch: float = 0.0, depth_scale: float = 0.0,
           depth_range_mm=None, frame: BoardFrame | None = None) -> np.ndarray:
    """The declared points ``points_w`` on the target warped by ``coefficients_mm`` (a planar board's bow), its x
    stretched by ``1 + stretch`` about the extent's centre and its depths scaled by ``1 + depth_scale`` about the
    middle of ``depth_range_mm``; in the board's ``frame`` when given (``extent`` then in its coordinates)."""
    if frame is not None:
        return frame.to_world(warped(frame.to_board(points_w), coefficients_mm, extent, stretch, depth_scale,
                                     depth_range_mm))
    pw = np.array(points_w, float)
    if np.any(np.asarray(coefficients_mm, float) != 0):
        pw[:, 2] += warp_basis(points_w, extent) @ np.asarray(coefficients_mm, float)
    if stretch:
        x_c = 0.5 * (extent[0] + extent[1])
        pw[:, 0] = x_c + (pw[:, 0] - x_c) * (1.0 + stretch)
    if depth_scale:
        z_c = 0.5 * (depth_range_mm[0] + depth_range_mm[1])
        pw[:, 2] = z_c + (pw[:, 2] - z_c) * (1.0 + depth_scale)
    return pw


def deformation_columns(ref: Refinement, points_w, view, flat: np.ndarray, extent, depth_range_mm=None,
                        parts=(True, True, True, False), frame: BoardFrame | None = None
                        ) -> tuple[np.ndarray, PointJacobians]:
    """``d prediction / d (c_x, c_y, s, d)`` (N, 2, k) at the fit ``ref`` of ``points_w`` (the target as fitted, of the
    views ``view``), the ``parts`` asked, and the point Jacobians: a point moves along the board's normal (world
    ``Z``, or the ``frame``'s) by the bow's basis per mm (of its declared place ``flat``), along the board's x by
    ``x - x_c`` per unit of stretch, and along ``Z`` by ``z - z_c`` per unit of depth scale."""
    jac = point_jacobians(ref, points_w, view)
    board = np.asarray(flat, float) if frame is None else frame.to_board(flat)
    axes = np.eye(3) if frame is None else frame.rotation  # rows: the board's x, y and normal in the world
    x_c = 0.5 * (extent[0] + extent[1])
    z_c = 0.0 if depth_range_mm is None else 0.5 * (depth_range_mm[0] + depth_range_mm[1])
    per_unit = np.column_stack([warp_basis(board, extent), board[:, 0] - x_c, board[:, 2] - z_c])  # (N, 4)
    chosen = np.asarray(parts, bool)
    directions = axes[np.array([2, 2, 0, 2])[chosen]]  # (k, 3): where each part moves a point
    columns = np.einsum("nij,kj->nik", jac.d_world, directions) * per_unit[:, None, chosen]
    return columns, jac


def measure_warp(ref: Refinement, pw, pix, view, extent, depth_range_mm=None,
                 frame: BoardFrame | None = None, groups: np.ndarray | None = None,
                 widen: float = 1.0) -> tuple[TargetWarp, Refinement]:
    """The :class:`TargetWarp` of a converged fit ``ref`` of the declared target's points ``(pw, pix, view)``: a
    planar board's bow and stretch, or (``depth_range_mm`` given) a 2.5-D target's stretch and depth scale; and
    the fit of the deformed target nearest it (``ref`` unless the step was long: then refitted, ``MAX_WARP_STEPS``
    at most). ``extent`` and ``depth_range_mm`` are in the board's ``frame`` when it is given. Each part's
    variance is widened for correlated errors by at least ``widen`` and by its own cluster-robust ratio over the
    views' poses ``groups`` (V,), when given (:meth:`~tiltcal.solve.nuisance.NuisanceStep.cluster_covariance`)."""
    board = np.asarray(pw, float) if frame is None else frame.to_board(pw)
    # 2 rows: no c_y (its basis 0 at every point; 1e-15 by rounding, 4e-6 with Z measured, in the board's own frame:
    # a bow of 5e11 mm once)
    bow = (depth_range_mm is None) & np.any(warp_basis(board, extent) > MIN_BOW_BASIS, axis=0)
    measured = np.array([*bow, True, depth_range_mm is not None])
    c, fit = np.zeros(4), ref

    def deformed(c):
        return warped(pw, c[:2], extent, c[2], c[3], depth_range_mm, frame)

    for _ in range(MAX_WARP_STEPS):
        columns, jac = deformation_columns(fit, deformed(c), view, pw, extent, depth_range_mm, measured, frame)
        step = nuisance_step(fit, None, view, columns, jac)
        bad = not (np.all(np.isfinite(step.covariance)) and np.all(np.isfinite(step.step)))
        if bad or np.any(np.diag(step.covariance) <= 0):  # the data do not measure it
            return TargetWarp(np.zeros(2), np.diag([np.inf, np.inf]), extent, depth_range_mm=depth_range_mm,
                              frame=frame), ref
        if step.z <= LINEAR_Z:
            break
        c[measured] += step.step
        fit = refine(deformed(c), pix, view, fit.intrinsics, fit.poses, model=fit.model, prior=fit.prior)
        step = replace(step, step=np.zeros_like(step.step))
    c[measured] += step.step
    cov = np.diag(np.where(measured, 0.0, np.inf))
    cov[np.ix_(measured, measured)] = step.cluster_covariance(groups, widen)
    sigma = np.sqrt(np.diag(cov))
    warp = TargetWarp(c[:2], cov[:2, :2], extent, stretch=float(c[2]), stretch_sigma=float(sigma[2]),
                      joint_covariance=cov, depth_range_mm=depth_range_mm, depth_scale=float(c[3]),
                      depth_scale_sigma=float(sigma[3]), frame=frame)
    return warp, fit


def with_warp_sensitivity(warp: TargetWarp, ref: Refinement, pw, view, widen: float = 1.0,
                          groups: np.ndarray | None = None) -> TargetWarp:
    """``warp`` fitted by ``ref`` (on the declared points ``pw`` deformed): with each intrinsic's change per unit of
    each fitted part, and the fitted parts' covariance as this fit gives it, widened for correlated errors by
    ``widen`` and the parts' own ratios over ``groups``
    (:meth:`~tiltcal.solve.nuisance.NuisanceStep.cluster_covariance`). The check's, at a fit without the
    deformation, holds its misfit: measured there, a print 2 % stretched widened u0's sigma 5.5 times."""
    parts = np.asarray(warp.parts, bool)
    columns, jac = deformation_columns(ref, warp.board(pw), view, pw, warp.extent_mm, warp.depth_range_mm, parts,
                                       warp.frame)
    step = nuisance_step(ref, None, view, columns, jac)
    joint = np.array(warp.joint_covariance, float)
    joint[np.ix_(parts, parts)] = step.cluster_covariance(groups, widen)
    sigma = np.sqrt(np.diag(joint))
    return replace(warp, estimated=True, fitted=(warp.fits_bow, warp.fits_stretch, warp.fits_depth),
                   sensitivity=step.sensitivity, joint_covariance=joint,
                   covariance=joint[:2, :2], stretch_sigma=float(sigma[2]), depth_scale_sigma=float(sigma[3]))
