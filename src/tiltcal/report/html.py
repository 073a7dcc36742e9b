"""The visual report of a calibration: six PNG figures and one ``index.html`` that shows them.

The report describes a calibration JSON (:class:`~tiltcal.formats.calibration_file.CalibrationFile`) and
the points CSV it was calibrated from. The residuals are recomputed (measured minus projected,
with the file's intrinsics and poses) and the pair is checked before anything is written
(:func:`check_pair`): the same view labels and point counts, the outliers on rows of the views
the file names, and the RMS over the points used equal to the file's ``rms_px``, overall and per
view. Otherwise the CSV is not the one the calibration came from: :class:`~tiltcal.base.errors.InputError`.

The numbers shown are then calibrate's: the RMS over the points used (the file's ``rms_px``) and
each view's RMS (the file's, outliers excluded). Rejected points are drawn apart, labelled
"outlier (rejected)"; a figure that does not show every point says how many lie beyond its axes.

Each figure has its own function (typed inputs and the output path); :func:`write_report` checks
the pair, then calls them and writes the page (:func:`html_page`). The files (``REPORT_FILES``) are
written into a staging folder and replace those of the output folder together, ``index.html``
last (:func:`tiltcal.base.atomic.output_files`): a failure or a kill leaves the previous report (or no
folder) as it was, never a page showing figures that are missing or of another calibration.
"""

from __future__ import annotations

import html
import math
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import output_files, write_text
from tiltcal.base.errors import InputError, shorten
from tiltcal.base.parallel import in_two_processes
from tiltcal.base.progress import Progress
from tiltcal.formats.calibration_file import CalibrationFile, without_views
from tiltcal.images.undistort import distort_points
from tiltcal.model.camera import Intrinsics, Pose, pixels_to_normalized, project_lens, to_lens_views
from tiltcal.model.parameters import LENS_PARAMETER_NAMES
from tiltcal.model.points import PointSet
from tiltcal.report.figures import pyplot, save_figure, view_styles
from tiltcal.report.text import intrinsic_rows, px
from tiltcal.solve.pipeline import distinct_rows

__all__ = [
    "FIGURES",
    "REPORT_FILES",
    "OUTLIER_LABEL",
    "RMS_RTOL",
    "CheckedResiduals",
    "residuals",
    "calibrated_points",
    "check_pair",
    "camera_centre",
    "camera_frustum",
    "camera_frusta",
    "every_kth",
    "plot_residual_scatter",
    "plot_residual_vectors",
    "plot_view_rms",
    "plot_distortion",
    "plot_poses",
    "plot_projection_uncertainty",
    "html_page",
    "write_report",
]

FIGURES = (
    ("residual_scatter.png", "Residuals (measured minus projected) of the points used, by view; outliers marked"),
    ("residual_vectors.png", "Residual vectors over the image, magnified; outliers marked"),
    ("view_rms.png", "RMS reprojection error of each view over its points used (outliers excluded)"),
    ("distortion.png", "Distortion field: where the lens and tilt move each pixel of a frontal pinhole image"),
    ("poses.png", "The target and the cameras (frustums along each optic axis; world frame, mm)"),
    ("projection_uncertainty.png", "Projection uncertainty: how far the point each pixel sees may move (1 sigma, px; "
     "low where the data are)"),
)
MAX_LABELLED_VIEWS = 80  # up to this many views, each bar of view_rms.png has its label

REPORT_FILES = (*(name for name, _ in FIGURES), "index.html")  # every file of a report, in the order they appear

OUTLIER_LABEL = "outlier (rejected)"
# the one style of a rejected point in every figure: visible on white and on the dark colour maps
_OUTLIER_STYLE = {"marker": "X", "ms": 8, "mfc": "white", "mec": "black", "mew": 1.0, "ls": "none"}

RMS_RTOL = 1e-6  # recomputed against the file's RMS, relative ...
RMS_ATOL_PX = 1e-6  # ... plus absolute (noise-free data), px: CSV rounding is far below both

MAX_LEGEND_VIEWS = 12  # more views: no per-view legend in the scatter
MAX_ARROWS = 10_000  # residual vectors and observed-point markers drawn at most (every k-th point beyond; 20,000
# arrows overprinted each other and took a sixth of a 1,000-view report)
MAX_FRUSTA = 200  # cameras drawn at most in the 3-D figure (every k-th beyond)
MAX_SCATTER_POINTS = 100_000  # residuals drawn at most in the scatter (every k-th point beyond)
MAX_POSE_LABELS = 12  # at most this many cameras are labelled in the poses figure
FRUSTUM_DEPTH = 0.2  # frustum depth over the median camera-to-target distance
MAX_OUTLIER_ROWS = 50  # outliers listed in the HTML (the JSON has them all)


@dataclass(frozen=True)
class CheckedResiduals:
    """Residuals of a points CSV under its calibration file, checked against the file.

    Attributes
    ----------
    px : (N, 2) array
        Measured minus projected pixels, px, in the CSV's row order.
    inlier : (N,) bool array
        False on the rows the file lists as outliers (rejected by calibrate).
    rms_px : float
        The file's RMS of the 2-D residual norm over the inliers (verified against ``px``).
    view_rms_px : (V,) array
        The file's RMS of each view over its inliers (verified against ``px``), px.
    """

    px: np.ndarray
    inlier: np.ndarray
    rms_px: float
    view_rms_px: np.ndarray


def residuals(cf: CalibrationFile, pts: PointSet) -> np.ndarray:
    """Measured minus projected pixels ``(N, 2)`` with the file's intrinsics, poses and board warp.

    Raises
    ------
    InputError
        If the views of the CSV are not those of the file (labels, in order, and point counts).
    """
    if len(cf.views) != len(pts.view_ids):
        raise InputError(f"the calibration has {len(cf.views)} views, the points CSV {len(pts.view_ids)}")
    if tuple(cf.view_ids) != tuple(pts.view_ids):
        raise InputError("the views of the points CSV are not those of the calibration (labels differ)")
    counts = np.bincount(pts.view, minlength=len(cf.views))
    for rec, n in zip(cf.views, counts):
        if rec.n_points != n:
            raise InputError(f"view {shorten(rec.id)!r} has {n} points in the CSV, {rec.n_points} in the calibration")
    fitted = cf.fitted_points(pts.points_w)  # on the bowed board, when the calibration fitted one
    return pts.pixels - project_lens(cf.intrinsics, to_lens_views(fitted, pts.view, cf.poses))


def _rms(res: np.ndarray) -> float:
    """RMS of the 2-D residual norm of ``res`` (n, 2), px."""
    return float(np.sqrt(np.mean(np.sum(res**2, axis=1))))


def _agrees(recomputed: float, recorded: float) -> bool:
    return abs(recomputed - recorded) <= RMS_RTOL * abs(recorded) + RMS_ATOL_PX


def calibrated_points(cf: CalibrationFile, pts: PointSet) -> tuple[CalibrationFile, PointSet]:
    """The file and the points of the rows it was calibrated from, numbered alike.

    A file with ``excluded_views`` (``calibrate --exclude-views``) names rows of the whole CSV: the
    excluded views' rows are dropped from ``pts`` and the file's rows renumbered as the rest's (its
    ``excluded_views`` then empty). Otherwise both as given.

    Raises
    ------
    InputError
        An excluded view not in ``pts``, or a row of the file in an excluded view.
    """
    if not cf.excluded_views:
        return cf, pts
    sub, rows = without_views(pts, cf.excluded_views)
    to_sub = np.full(len(pts.view), -1)
    to_sub[rows] = np.arange(len(rows))
    named = [o.row for o in cf.outliers] + [v.worst_row for v in cf.views if v.worst_row is not None]
    bad = [r for r in named if not 0 <= r < len(to_sub) or to_sub[r] < 0]
    if bad:
        raise InputError(f"row {bad[0]} of the calibration is not a row of the views it calibrated")
    outliers = tuple(replace(o, row=int(to_sub[o.row])) for o in cf.outliers)
    views = tuple(v if v.worst_row is None else replace(v, worst_row=int(to_sub[v.worst_row])) for v in cf.views)
    return replace(cf, outliers=outliers, views=views, excluded_views=()), sub


def check_reportable(cf: CalibrationFile, path: str | os.PathLike) -> None:
    """Refuse a calibration that holds no fit to report: one imported from OpenCV (``method`` ``opencv``).

    Such a file has the camera and the poses but no points, residuals or sigmas, so no CSV can be "its"
    points CSV; the message says so and what to do instead, rather than a disagreement of point counts.

    Raises
    ------
    InputError
        Naming ``path``.
    """
    if cf.method == "opencv":
        raise InputError(
            f"{path}: a calibration imported from OpenCV (tiltcal import-opencv) holds no points, residuals or "
            "sigmas to report: calibrate the points with tiltcal calibrate, or compare the two cameras with "
            "tiltcal compare"
        )


def check_pair(cf: CalibrationFile, pts: PointSet) -> CheckedResiduals:
    """Check that ``pts`` is the CSV ``cf`` was calibrated from, and return its residuals.

    The views must match (:func:`residuals`), every outlier of the file must be a row of the view
    it names, and the RMS over the other rows must equal the file's ``rms_px`` and each view's
    ``rms_px`` (within ``RMS_RTOL`` relative plus ``RMS_ATOL_PX``).

    A file with ``excluded_views`` is checked against the CSV's other views (:func:`calibrated_points`);
    the residuals returned are then those of the other views' rows.

    Raises
    ------
    InputError
        With a one-line reason, on the first disagreement.
    """
    cf, pts = calibrated_points(cf, pts)
    res = residuals(cf, pts)
    inlier = np.ones(len(res), bool)
    for o in cf.outliers:
        if not 0 <= o.row < len(res) or pts.view_ids[pts.view[o.row]] != o.view:
            raise InputError(
                f"outlier row {o.row} of view {shorten(o.view)!r} is not a row of that view in the points CSV"
            )
        inlier[o.row] = False
    distinct = np.zeros(len(res), bool)
    distinct[distinct_rows(pts.view, pts.points_w, pts.pixels)[0]] = True  # calibrate counts a repeated row once
    inlier &= distinct
    rms = _rms(res[inlier])
    if not _agrees(rms, cf.rms_px):
        raise InputError(
            f"the RMS over the points used is {rms:.6g} px with this CSV, the calibration says {cf.rms_px:.6g} px"
        )
    view_rms = np.array([v.rms_px for v in cf.views], float)
    n_v = len(cf.views)
    used = np.bincount(pts.view[inlier], minlength=n_v)
    sq = np.bincount(pts.view[inlier], weights=np.sum(res[inlier] ** 2, axis=1), minlength=n_v)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms_views = np.where(used > 0, np.sqrt(sq / np.maximum(used, 1)), np.nan)  # as _rms of each view's rows
    for v, rec in enumerate(cf.views):
        r = float(rms_views[v])
        if not _agrees(r, rec.rms_px):
            raise InputError(
                f"view {shorten(rec.id)!r}: RMS {r:.6g} px with this CSV, the calibration says {rec.rms_px:.6g} px"
            )
        if rec.worst_row is not None:
            w = rec.worst_row
            if not (0 <= w < len(res) and pts.view[w] == v and inlier[w]):
                raise InputError(f"view {shorten(rec.id)!r}: its worst point, row {w}, is not a row of it used")
            if not _agrees(float(np.hypot(*res[w])), rec.worst_residual_px):
                raise InputError(
                    f"view {shorten(rec.id)!r}: the residual of its worst point (row {w}) is "
                    f"{np.hypot(*res[w]):.6g} px with this CSV, the calibration says {rec.worst_residual_px:.6g} px"
                )
    return CheckedResiduals(res, inlier, float(cf.rms_px), view_rms)


# --- geometry of the poses figure ------------------------------------------------------------


def camera_centre(pose: Pose) -> np.ndarray:
    """The centre of projection in the world frame, ``-S^T T`` (3,), mm."""
    return -pose.matrix.T @ np.asarray(pose.tvec_mm)


def camera_frustum(intrinsics: Intrinsics, pose: Pose, image_size: tuple[int, int], depth_mm: float) -> np.ndarray:
    """The viewing pyramid of a camera, in the world frame: ``(5, 3)`` mm.

    Row 0 is the centre of projection; rows 1-4 are where the rays of the image corners
    ``(0, 0), (W-1, 0), (W-1, H-1), (0, H-1)`` reach the lens-frame depth ``depth_mm`` along
    the optic axis. A corner whose ray the model cannot invert (extreme distortion) takes its
    pinhole ray instead.
    """
    return camera_frusta(intrinsics, [pose], image_size, depth_mm)[0]


def camera_frusta(intrinsics: Intrinsics, poses: Sequence[Pose], image_size: tuple[int, int], depth_mm: float):
    """:func:`camera_frustum` of every pose ``(V, 5, 3)``: the corners' rays back-projected once."""
    w, h = image_size
    corners = np.array([[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]])
    n = pixels_to_normalized(intrinsics, corners)
    pinhole = (corners - np.asarray(intrinsics.cod_px)) * np.asarray(intrinsics.pixel_size_mm)
    n = np.where(np.isfinite(n), n, pinhole / intrinsics.focal_length_mm)
    lens = np.vstack([np.zeros(3), np.column_stack([n * depth_mm, np.full(4, depth_mm)])])
    rot = np.array([p.matrix for p in poses]).reshape(-1, 3, 3)
    tvec = np.array([p.tvec_mm for p in poses], float).reshape(-1, 1, 3)
    return (lens[None] - tvec) @ rot  # P_w = S^T (P_l - T)


# --- the figures -------------------------------------------------------------------------------


def _scatter_limit(res: np.ndarray, inlier: np.ndarray, rms_px: float) -> float:
    """Half-width of the scatter's axes (px): every inlier inside, at least 4 RMS."""
    return 1.1 * max(4.0 * rms_px, float(np.max(np.abs(res[inlier]), initial=0.0)), 1e-6)


def every_kth(mask: np.ndarray, limit: int) -> tuple[np.ndarray, int]:
    """``(mask', k)``: the rows of ``mask`` thinned to every ``k``-th one (in order), at most about ``limit`` of them.

    A figure of half a million arrows or markers is a solid blob that takes a quarter of a minute to draw; every
    k-th point keeps the pattern (the captions say which fraction is drawn).
    """
    rows = np.flatnonzero(mask)
    k = max(1, math.ceil(len(rows) / max(limit, 1)))
    out = np.zeros(len(mask), bool)
    out[rows[::k]] = True
    return out, k


def ordinal(k: int) -> str:
    """``2nd``, ``3rd``, ``11th``, ``21st``: ``k`` with its English suffix."""
    suffix = "th" if 10 <= k % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"{k}{suffix}"


def _drawn(k: int, n: int) -> str:
    """The caption's note of a thinned figure: empty when every point is drawn."""
    return "" if k == 1 else f"; every {ordinal(k)} of {n:,} points drawn"


def plot_residual_scatter(
    residuals_px: np.ndarray,
    view: np.ndarray,
    view_ids: Sequence[str],
    inlier: np.ndarray,
    rms_px: float,
    path: str | os.PathLike,
) -> None:
    """The residuals ``(du, dv)`` of every point used, by view, with the RMS circle; outliers marked.

    Parameters
    ----------
    residuals_px : (N, 2) array
        Measured minus projected, px.
    view : (N,) int array
        The view of each point, an index into ``view_ids``.
    view_ids : sequence of str
        The view labels (V,).
    inlier : (N,) bool array
        False for the points calibrate rejected.
    rms_px : float
        Calibrate's RMS over the inliers, px (the radius of the dashed circle).
    path : path of the PNG.

    The axes hold every inlier; outliers beyond them are counted in the figure.
    """
    plt = pyplot()
    res, view, inlier = np.asarray(residuals_px, float), np.asarray(view), np.asarray(inlier, bool)
    lim = _scatter_limit(res, inlier, rms_px)
    fig, ax = plt.subplots(figsize=(8.2, 6.2), layout="constrained")
    styles = view_styles(len(view_ids))
    drawn, k = every_kth(inlier, MAX_SCATTER_POINTS)
    if len(view_ids) <= MAX_LEGEND_VIEWS:  # one series a view, for the legend
        for v, (colour, marker) in enumerate(styles):
            m = drawn & (view == v)
            ax.plot(res[m, 0], res[m, 1], marker, ls="none", ms=3, mew=0, color=colour, label=str(view_ids[v]))
    else:  # one series a style (at most 100): a thousand views drew in 3 s a view, 2 s as coloured scatters
        series: dict = {}
        style = np.array([series.setdefault(st, len(series)) for st in styles])[view]
        for s, (colour, marker) in enumerate(series):
            m = drawn & (style == s)
            ax.plot(res[m, 0], res[m, 1], marker, ls="none", ms=3, mew=0, color=colour)
    out = ~inlier
    if out.any():
        ax.plot(res[out, 0], res[out, 1], label=f"{OUTLIER_LABEL}: {int(out.sum())}", **_OUTLIER_STYLE)
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(
        rms_px * np.cos(t), rms_px * np.sin(t), "k--", lw=1, label=f"RMS {rms_px:.3f} px ({int(inlier.sum())} used)"
    )
    beyond = np.any(np.abs(res) > lim, axis=1)
    if beyond.any():
        far = float(np.max(np.hypot(res[beyond, 0], res[beyond, 1])))
        ax.text(
            0.02,
            0.02,
            f"beyond the axes: {int(beyond.sum())} {OUTLIER_LABEL}, up to {far:.1f} px",
            transform=ax.transAxes,
            fontsize=8,
            bbox={"fc": "white", "ec": "0.6"},
        )
    ax.axhline(0, color="0.7", lw=0.5, zorder=0)
    ax.axvline(0, color="0.7", lw=0.5, zorder=0)
    ax.set(xlim=(-lim, lim), ylim=(-lim, lim), xlabel="du (px)", ylabel="dv (px)", aspect="equal")
    ax.set_title(f"Residuals, measured - projected (every point used is inside the axes{_drawn(k, int(inlier.sum()))})",
                 fontsize=10)
    title = "view" if len(view_ids) <= MAX_LEGEND_VIEWS else f"{len(view_ids)} views (not listed)"
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), markerscale=1.5, title=title)
    save_figure(fig, path)
    plt.close(fig)


def plot_residual_vectors(
    pixels: np.ndarray,
    residuals_px: np.ndarray,
    inlier: np.ndarray,
    rms_px: float,
    cod_px: tuple[float, float],
    image_size: tuple[int, int],
    path: str | os.PathLike,
) -> None:
    """The residual of each point used as an arrow at its pixel, magnified; outliers marked.

    Parameters
    ----------
    pixels : (N, 2) array
        Measured pixels ``(u, v)``.
    residuals_px : (N, 2) array
        Measured minus projected, px.
    inlier : (N,) bool array
        False for the points calibrate rejected: drawn as markers, their arrows left out (they
        would not fit the magnification of the others; the legend gives their largest norm).
    rms_px : float
        Calibrate's RMS over the inliers, px (the length of the key arrow).
    cod_px : ``(u0, v0)``, the centre of distortion.
    image_size : ``(W, H)``, px.
    path : path of the PNG.
    """
    plt = pyplot()
    pix, res, inlier = np.asarray(pixels, float), np.asarray(residuals_px, float), np.asarray(inlier, bool)
    w, h = image_size
    norm = np.hypot(res[:, 0], res[:, 1])
    scale = 0.05 * max(w, h) / max(float(np.percentile(norm[inlier], 95)), 1e-12)
    fig, ax = plt.subplots(figsize=(8.5, 7.0), layout="constrained")
    drawn, k = every_kth(inlier, MAX_ARROWS)
    q = ax.quiver(
        pix[drawn, 0],
        pix[drawn, 1],
        res[drawn, 0],
        res[drawn, 1],
        angles="xy",
        scale_units="xy",
        scale=1.0 / scale,
        width=0.0018,
        color="tab:blue",
    )
    ax.quiverkey(
        q, 0.80, 1.03, rms_px, f"{rms_px:.3f} px (RMS)", labelpos="E", coordinates="axes", fontproperties={"size": 8}
    )
    out = ~inlier
    if out.any():
        label = f"{OUTLIER_LABEL}: {int(out.sum())}, up to {norm[out].max():.1f} px (arrows not drawn)"
        ax.plot(pix[out, 0], pix[out, 1], label=label, **_OUTLIER_STYLE)
    ax.plot(*cod_px, "+", color="tab:red", ms=14, mew=2, ls="none", label="centre of distortion")
    ax.set(xlim=(0, w - 1), ylim=(h - 1, 0), xlabel="u (px)", ylabel="v (px)", aspect="equal")
    ax.set_title(
        f"Residual vectors, magnified {scale:.0f}x (a systematic pattern means a model error"
        f"{_drawn(k, int(inlier.sum()))})", loc="left", fontsize=10
    )
    fig.legend(loc="outside lower center", ncol=2, fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def plot_view_rms(
    view_ids: Sequence[str],
    view_rms_px: np.ndarray,
    n_outliers: np.ndarray,
    rms_px: float,
    n_used: int,
    path: str | os.PathLike,
) -> None:
    """Bars of each view's RMS over its points used, the overall RMS dashed, outliers counted.

    Up to ``MAX_LABELLED_VIEWS`` views each bar is labelled (and the figure grows with them); beyond,
    the bars alone, in a figure of fixed width.

    Parameters
    ----------
    view_ids : sequence of str
        The view labels (V,).
    view_rms_px : (V,) array
        Each view's RMS over its inliers, px (the file's).
    n_outliers : (V,) int array
        Points rejected in each view (written under its label when not 0).
    rms_px : float
        Calibrate's RMS over all the points used, px.
    n_used : int
        The number of points used (inliers).
    path : path of the PNG.
    """
    plt = pyplot()
    n_views = len(view_ids)
    heights = np.asarray(view_rms_px, float)
    labelled = n_views <= MAX_LABELLED_VIEWS  # beyond, a label per view is unreadable: bars only, a fixed width
    width_in = 0.35 * n_views + 2.5 if labelled else 0.35 * MAX_LABELLED_VIEWS + 2.5
    fig, ax = plt.subplots(figsize=(max(6.0, width_in), 4.4), layout="constrained")
    x = np.arange(n_views)
    colours = [c for c, _ in view_styles(n_views)]
    if labelled:
        ax.bar(x, heights, color=colours, width=0.7)
    else:  # bars narrower than a pixel: one collection of lines, not a thousand rectangles
        bar_pt = (max(6.0, width_in) - 1.0) * 72.0 / max(n_views, 1)  # the axes' width shared out, points
        ax.vlines(x, 0.0, np.nan_to_num(heights), colors=colours, lw=max(0.5, bar_pt))
    ax.axhline(rms_px, color="k", ls="--", lw=1, label=f"all views: {rms_px:.3f} px over the {n_used} points used")
    top = max(float(np.nanmax(heights, initial=0.0)), rms_px)
    if labelled:
        ticks = [str(v) if k == 0 else f"{v}\n{k} rejected" for v, k in zip(view_ids, np.asarray(n_outliers, int))]
        ax.set_xticks(x, ticks, rotation=90 if n_views > 8 else 0, fontsize=8)
    ax.set(xlabel="view", ylabel="RMS reprojection error (px)", ylim=(0, 1.15 * top if top > 0 else 1.0))
    ax.set_title("Per-view RMS over the points used (outliers excluded)", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    save_figure(fig, path)
    plt.close(fig)


def plot_distortion(intrinsics: Intrinsics, image_size: tuple[int, int], path: str | os.PathLike) -> None:
    """How far the lens and the tilt move each pixel of a frontal pinhole image (contours and arrows, px).

    Parameters
    ----------
    intrinsics : the calibrated camera.
    image_size : ``(W, H)``, px.
    path : path of the PNG.
    """
    plt = pyplot()
    w, h = image_size
    fig, ax = plt.subplots(figsize=(8.5, 6.4), layout="constrained")
    gu, gv = np.meshgrid(np.linspace(0, w - 1, 25), np.linspace(0, h - 1, 19))
    grid = np.column_stack([gu.ravel(), gv.ravel()])
    disp = distort_points(intrinsics, grid) - grid
    fu, fv = np.meshgrid(np.linspace(0, w - 1, 160), np.linspace(0, h - 1, 120))
    fine = np.column_stack([fu.ravel(), fv.ravel()])
    fmag = np.hypot(*(distort_points(intrinsics, fine) - fine).T).reshape(fu.shape)
    cs = ax.contourf(fu, fv, fmag, levels=12, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="displacement (px)", shrink=0.85)
    ax.quiver(
        grid[:, 0], grid[:, 1], disp[:, 0], disp[:, 1], angles="xy", scale_units="xy", scale=1.0, color="w", width=0.002
    )
    ax.plot(*intrinsics.cod_px, "r+", ms=14, mew=2, ls="none", label="centre of distortion")
    ax.plot((w - 1) / 2, (h - 1) / 2, "wx", ms=9, mew=1.5, ls="none", label="image centre")
    ax.set(xlim=(0, w - 1), ylim=(h - 1, 0), xlabel="u (px)", ylabel="v (px)", aspect="equal")
    ax.set_title(f"Distortion and tilt: up to {np.nanmax(fmag):.1f} px (arrows to scale, 1:1)", fontsize=10)
    ax.legend(fontsize=8, loc="upper right", facecolor="0.85")
    save_figure(fig, path)
    plt.close(fig)


def plot_poses(
    poses: Sequence[Pose],
    view_ids: Sequence[str],
    points_w: np.ndarray,
    intrinsics: Intrinsics | Sequence[Intrinsics],
    image_size: tuple[int, int] | Sequence[tuple[int, int]],
    path: str | os.PathLike,
) -> None:
    """The target points and a frustum per camera, in 3-D with equal scaling on the three axes.

    Parameters
    ----------
    poses : sequence of Pose
        World-to-lens poses (V,).
    view_ids : sequence of str
        The view labels (V,).
    points_w : (N, 3) array
        The target points, world mm (each drawn once, however many views hold it).
    intrinsics : the calibrated camera (the frustums' field of view), or one per pose (a rig's cameras).
    image_size : ``(W, H)``, px, or one per pose.
    path : path of the PNG.

    Each frustum (:func:`camera_frustum`) points from the camera's centre along its optic axis,
    ``FRUSTUM_DEPTH`` of the median camera-to-target distance deep; a dotted line continues the
    axis to the target; of more than ``MAX_FRUSTA`` cameras every k-th is drawn (the title says so). Each label
    sits just beyond its camera, away from the target, or beside
    that place when it would overlap another label (:func:`_place_pose_labels`); a label that
    cannot be placed is left out, and the title says how many cameras are labelled.
    """
    plt = pyplot()
    pw = np.unique(np.asarray(points_w, float), axis=0)  # each target point once, not once a view (drawn twice)
    n_all = len(poses)
    k = max(1, math.ceil(n_all / MAX_FRUSTA))  # very many cameras: every k-th drawn (a thousand took 0.9 s)
    if k > 1:
        poses, view_ids = list(poses)[::k], list(view_ids)[::k]
        if not isinstance(intrinsics, Intrinsics):
            intrinsics, image_size = list(intrinsics)[::k], list(image_size)[::k]
    n_views = len(poses)
    styles = view_styles(n_views)
    centroid = pw.mean(axis=0)
    centres = np.array([camera_centre(p) for p in poses])
    away = centres - centroid
    dist = np.linalg.norm(away, axis=1)
    depth = FRUSTUM_DEPTH * float(np.median(dist))
    label_at = centres + 0.12 * float(np.median(dist)) * away / np.maximum(dist, 1e-12)[:, None]
    fig = plt.figure(figsize=(8.0, 7.2), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    ax.scatter(pw[:, 0], pw[:, 1], pw[:, 2], s=2, c="0.45", depthshade=False, label="target points")
    from mpl_toolkits.mplot3d.art3d import Line3DCollection  # deferred: start-up time

    if isinstance(intrinsics, Intrinsics):
        frusta = camera_frusta(intrinsics, poses, image_size, depth)
    else:  # a rig: each camera its own
        frusta = np.concatenate([camera_frusta(i, [p], s, depth) for i, p, s in zip(intrinsics, poses, image_size)])
    colours = [c for c, _ in styles]
    # three collections, not six lines a camera (a thousand cameras drew in 30 s): the edges from the centre,
    # the image rectangle, and the optic axis on to the depth of the target's centroid
    edges = np.stack([np.repeat(frusta[:, :1], 4, axis=1), frusta[:, 1:]], axis=2).reshape(-1, 2, 3)
    rectangle = np.stack([frusta[:, 1:], np.roll(frusta[:, 1:], -1, axis=1)], axis=2).reshape(-1, 2, 3)
    axes_dir = np.array([p.matrix[2] for p in poses]).reshape(-1, 3)
    reach = np.einsum("vk,vk->v", axes_dir, centroid - frusta[:, 0])
    optic = np.stack([frusta[:, 0], frusta[:, 0] + axes_dir * reach[:, None]], axis=1)
    for segments, per_view, width, line in ((edges, 4, 1.0, "solid"), (rectangle, 4, 1.6, "solid"),
                                            (optic, 1, 0.8, "dotted")):
        ax.add_collection3d(Line3DCollection(segments, colors=np.repeat(colours, per_view, axis=0).reshape(-1, 4)
                                             if n_views else "k", linewidths=width, linestyles=line))
    everything = np.vstack([pw, label_at, frusta.reshape(-1, 3)])
    lo, hi = everything.min(axis=0), everything.max(axis=0)
    span = np.maximum(hi - lo, 0.05 * float(np.max(hi - lo)) + 1e-9) * 1.08
    mid = 0.5 * (lo + hi)
    ax.set(xlim=(mid[0] - span[0] / 2, mid[0] + span[0] / 2), ylim=(mid[1] - span[1] / 2, mid[1] + span[1] / 2))
    ax.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
    ax.set_box_aspect(span)  # the limits' spans: one mm is as long on every axis
    from matplotlib.ticker import FixedLocator, MaxNLocator  # deferred: start-up time

    # as many ticks as an axis is long: a short axis (a rig's Y) with the long ones' count overprints its labels;
    # one at its middle when it is too short for two
    for axis, length, centre in zip((ax.xaxis, ax.yaxis, ax.zaxis), span / span.max(), mid):
        axis.set_major_locator(MaxNLocator(round(6 * length)) if length >= 0.25 else FixedLocator([round(centre)]))
    ax.set(xlabel="X (mm)", ylabel="Y (mm)")
    ax.set_zlabel("Z (mm)", labelpad=12)
    ax.legend(fontsize=8, loc="upper left")
    n_labelled = _place_pose_labels(fig, ax, label_at, view_ids, [c for c, _ in styles])
    which = "every camera labelled" if n_labelled == n_views else f"{n_labelled} of {n_views} cameras labelled"
    drawn = "" if k == 1 else f", every {ordinal(k)} of {n_all} drawn"
    ax.set_title(f"{n_all} camera(s) and the target, equal scale on X, Y, Z ({which}{drawn})", fontsize=10)
    save_figure(fig, path)
    plt.close(fig)


def _place_pose_labels(fig, ax, label_at: np.ndarray, view_ids: Sequence[str], colours: Sequence) -> int:
    """Label the cameras at ``label_at`` (V, 3), none overlapping another; return how many were placed.

    The labels are 2-D texts at the projections of ``label_at`` (the layout is settled first),
    so their real boxes on the canvas can be compared. A label that would overlap one already
    placed is tried one label height above or below, one width to a side, or diagonally, and
    left out if all overlap. Every k-th view is tried first, at most ``MAX_POSE_LABELS`` placed and
    ``4 MAX_POSE_LABELS`` views tried.
    """
    from matplotlib.transforms import offset_copy  # deferred: start-up time
    from mpl_toolkits.mplot3d import proj3d  # deferred: start-up time

    n_views = len(view_ids)
    step = math.ceil(n_views / MAX_POSE_LABELS)
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    xs, ys, _ = proj3d.proj_transform(*label_at.T, ax.get_proj())
    style = {"fontsize": 9, "weight": "bold", "ha": "center", "va": "center"}
    style["bbox"] = {"fc": "white", "ec": "none", "alpha": 0.75, "pad": 1.0}
    boxes = []
    for tried, v in enumerate(sorted(range(n_views), key=lambda i: (i % step != 0, i))):
        if len(boxes) == MAX_POSE_LABELS or tried == 4 * MAX_POSE_LABELS:  # crowded: a few labels, not minutes
            break
        size = None
        for sx, sy in ((0, 0), (0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (-1, 1), (1, -1), (-1, -1)):
            dx, dy = (0.0, 0.0) if size is None else (sx * size[0], sy * size[1])
            at = offset_copy(ax.transData, fig=fig, x=dx, y=dy, units="points")
            # above every collection (mplot3d orders those by depth, up to zorder 1 + their count)
            text = ax.text2D(xs[v], ys[v], str(view_ids[v]), transform=at, color=colours[v], zorder=1e6, **style)
            box = text.get_window_extent(renderer).padded(3)
            if not any(box.overlaps(b) for b in boxes):
                boxes.append(box)
                break
            text.remove()
            size = size or (box.width * 72.0 / fig.dpi, box.height * 72.0 / fig.dpi)  # points: any dpi
    return len(boxes)


def plot_projection_uncertainty(
    uncertainty: dict | None,
    pixels: np.ndarray,
    inlier: np.ndarray,
    image_size: tuple[int, int],
    path: str | os.PathLike,
) -> None:
    """The projection-uncertainty map (1 sigma, major axis, px) with the observed points on it.

    Parameters
    ----------
    uncertainty : dict or None
        The file's ``projection_uncertainty``: ``u`` (cols,), ``v`` (rows,) grid axes in px,
        ``sigma_px`` (rows, cols) with ``None`` where the ray cannot be computed, ``max_px``,
        ``at_centre_px``. None: the figure says the file has no map.
    pixels : (N, 2) array
        The measured pixels, drawn as markers with an edge (where the calibration had data).
    inlier : (N,) bool array
        False for the points calibrate rejected (the outlier marker).
    image_size : ``(W, H)``, px.
    path : path of the PNG.
    """
    plt = pyplot()
    w, h = image_size
    pix, inlier = np.asarray(pixels, float), np.asarray(inlier, bool)
    fig, ax = plt.subplots(figsize=(8.5, 6.6), layout="constrained")
    grid = [] if not uncertainty else uncertainty["sigma_px"]
    z = None if not uncertainty else np.array([[np.nan if x is None else x for x in row] for row in grid], float)
    if z is not None and np.isfinite(z).any():
        cs = ax.contourf(uncertainty["u"], uncertainty["v"], z, levels=12, cmap="magma")
        fig.colorbar(cs, ax=ax, label="1 sigma, major axis (px)", shrink=0.85)
        ax.set_title(
            f"Projection uncertainty: {px(uncertainty['at_centre_px'])} at the centre, "
            f"{px(uncertainty['max_px'])} at worst",
            fontsize=10,
        )
    else:
        what = "undetermined everywhere" if uncertainty else "not in this calibration file"
        ax.text(0.5, 0.5, f"projection uncertainty {what}", ha="center", transform=ax.transAxes)
    drawn, k = every_kth(inlier, MAX_ARROWS)
    ax.plot(
        pix[drawn, 0],
        pix[drawn, 1],
        "o",
        ms=3.5,
        mfc="cyan",
        mec="black",
        mew=0.5,
        ls="none",
        label=f"observed point used ({int(inlier.sum())}{_drawn(k, int(inlier.sum()))})",
    )
    if (~inlier).any():
        ax.plot(pix[~inlier, 0], pix[~inlier, 1], label=f"{OUTLIER_LABEL}: {int((~inlier).sum())}", **_OUTLIER_STYLE)
    ax.set(xlim=(0, w - 1), ylim=(h - 1, 0), xlabel="u (px)", ylabel="v (px)", aspect="equal")
    fig.legend(loc="outside lower center", ncol=2, fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


# --- the page ------------------------------------------------------------------------------------


def _sigma_text(sigma: float) -> str:
    if sigma == 0:
        return "fixed"
    return "" if math.isnan(sigma) else f"{sigma:.3g}"


def _px(x) -> str:
    """A pixel figure of a record (a number, or null: not known)."""
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.5f}"


def _tilt_evidence_html(te: dict | None) -> str:
    """The verdict of the tilt evidence and its sentence (the file's ``tilt_evidence``), or nothing."""
    if not te:
        return ""
    esc = html.escape
    verdict = f"<b>{esc(str(te.get('verdict', '?')))}</b>"
    model = f" (model {esc(str(te['model']))})" if isinstance(te.get("model"), str) else ""
    sentence = f": {esc(str(te['sentence']))}" if te.get("sentence") else ""
    return f"<h2>Tilt or decentering</h2>\n<p>Verdict: {verdict}{model}{sentence}.</p>"


def _model_selection_html(ms: dict | None) -> str:
    """The file's ``model_selection``: each candidate's parameters, RMS and held-out RMS, the chosen one marked."""
    if not ms:
        return ""
    esc = html.escape
    rows = "".join(
        f"<tr><td>{esc(str(c.get('model', '?')))}</td><td>{c.get('n_parameters', '')}</td>"
        f"<td>{_px(c.get('rms_px'))}</td><td>{_px(c.get('cv_rms_px'))}</td>"
        f"<td>{'chosen' if c.get('chosen') else ''}</td></tr>"
        for c in ms.get("candidates", [])
    )
    how = f" by {esc(str(ms['criterion']))}" if ms.get("criterion") else ""
    chosen = f"<b>{esc(str(ms['chosen']))}</b>" if ms.get("chosen") else "?"
    return (
        f"<h2>Lens model selection</h2>\n<p>Chosen: {chosen}{how}.</p>\n"
        "<table><tr><th>candidate</th><th>parameters</th><th>RMS (px)</th><th>CV RMS (px)</th><th>chosen</th></tr>"
        f"{rows}</table>"
    )


def _tilt_prior_html(tp: dict | None) -> str:
    """One line on the Gaussian prior on the tilt (the file's ``tilt_prior``), or nothing."""
    if not tp:
        return ""
    sd = tp.get("sd_deg")
    sd_text = " / ".join("?" if x is None else f"{x:g}" for x in (sd if isinstance(sd, list) else [sd]))
    means = ", ".join(
        f"{name} {tp[f'{name}_deg']:g} deg" for name in ("rho", "sigma") if tp.get(f"{name}_deg") is not None
    )
    noise = f" (weighed against {tp['noise_px']:g} px of noise)" if tp.get("noise_px") is not None else ""
    return f"<p>A Gaussian prior held the tilt near {html.escape(means)}, sd {sd_text} deg{noise}.</p>"


def _worst_html(v, points_w: np.ndarray | None) -> str:
    """The cells of a view's worst point: its data row, world point (when the CSV is given), residual."""
    if v.worst_row is None:
        return "<td></td><td></td><td></td>"
    where = ""
    if points_w is not None and 0 <= v.worst_row < len(points_w):
        where = ", ".join(f"{x:.6g}" for x in points_w[v.worst_row])
    return f"<td>{v.worst_row}</td><td>{where}</td><td>{v.worst_residual_px:.3f}</td>"


MAX_TARGET_ROWS = 10  # the target points' section lists this many of the largest deviations


def _target_points_html(tp: dict | None) -> str:
    """The target's points found (``--refine-target``): the summary and the largest deviations, or nothing."""
    if not tp:
        return ""
    nominal, dev = np.asarray(tp["nominal_mm"], float), np.asarray(tp["deviation_mm"], float)
    sigma = np.asarray(tp.get("sigma_mm", np.zeros_like(dev)), float)
    order = np.argsort(-np.linalg.norm(dev, axis=1))[:MAX_TARGET_ROWS]
    rows = "".join(
        "<tr><td>" + ", ".join(f"{c:g}" for c in nominal[m]) + "</td>"
        + "".join(f"<td>{d:+.4f} &plusmn; {s:.4f}</td>" for d, s in zip(dev[m], sigma[m])) + "</tr>"
        for m in order
    )
    verdict = "differ from the nominal ones beyond chance" if tp.get("shown") else "agree with the nominal ones"
    return (
        f"<h2>Target points (--refine-target)</h2>\n<p>{len(nominal)} points estimated with the camera, the gauge "
        f"{html.escape(str(tp.get('gauge', '')))}: they {verdict} (chi-square {tp['chi2']:.4g} on {tp['dof']} "
        f"degrees of freedom, p = {tp['p_value']:.2g}); deviations {tp['rms_deviation_mm']:.4f} mm RMS, "
        f"{tp['max_deviation_mm']:.4f} mm at most.</p>\n<table><tr><th>point declared at (mm)</th><th>dx (mm)</th>"
        f"<th>dy (mm)</th><th>dz (mm)</th></tr>{rows}</table>"
    )


def html_page(cf: CalibrationFile, points_w: np.ndarray | None = None) -> str:
    """The ``index.html`` of a report: the file's parameters, RMS, views, outliers, warnings, figures.

    The intrinsics are in :func:`~tiltcal.report.text.intrinsic_rows`' display units (lengths in the
    file's ``length_unit``, the tilt in degrees), a row for each parameter of the file's lens model;
    every RMS is the file's (calibrate's). The tilt evidence (verdict and sentence), the model
    selection (a row per candidate) and the tilt prior are shown when the file has them. Each view's
    row has its worst point (data row, residual; its world point from ``points_w``, the points CSV's,
    when given); the views left out (``excluded_views``) are named under the table.
    """
    esc = html.escape
    n_out = len(cf.outliers)
    n_used = cf.n_points - n_out
    rejected = f"{n_out} outliers rejected" if cf.outlier_rejection else "outlier rejection off"
    values = intrinsic_rows(cf.intrinsics.vector(LENS_PARAMETER_NAMES), cf.intrinsics.pixel_size_mm, cf.model)
    sigmas = intrinsic_rows(cf.intrinsic_sigma, cf.intrinsics.pixel_size_mm, cf.model)
    rows = [f'<tr><td>lens model</td><td colspan="3">{esc(cf.model.name)}</td></tr>']
    rows += [
        f"<tr><td>{esc(name)}</td><td>{value:.8g}</td><td>{_sigma_text(sigma)}</td><td>{esc(unit)}</td></tr>"
        for (name, value, unit), (_, sigma, _) in zip(values, sigmas)
    ]
    rows.append(
        f"<tr><td>RMS reprojection error over the {n_used} points used ({rejected})</td>"
        f"<td>{cf.rms_px:.5f}</td><td></td><td>px</td></tr>"
    )
    per_view = Counter(o.view for o in cf.outliers)
    views = "".join(
        f"<tr><td>{esc(v.id)}</td><td>{v.n_points}</td><td>{per_view.get(v.id, 0)}</td><td>{v.rms_px:.5f}</td>"
        f"<td>{esc(v.init)}</td>{_worst_html(v, points_w)}</tr>"
        for v in cf.views
    )
    excluded = (
        f"<p>Views left out of the calibration ({len(cf.excluded_views)}): {esc(', '.join(cf.excluded_views))}.</p>"
        if cf.excluded_views
        else ""
    )
    outliers = "".join(
        f"<tr><td>{esc(o.view)}</td><td>{o.row}</td><td>{o.residual_px:.3f}</td></tr>"
        for o in cf.outliers[:MAX_OUTLIER_ROWS]
    )
    if n_out > MAX_OUTLIER_ROWS:
        outliers += f'<tr><td colspan="3">and {n_out - MAX_OUTLIER_ROWS} more (all in the calibration JSON)</td></tr>'
    outlier_table = (
        f"<h2>Rejected points</h2><table><tr><th>view</th><th>data row (0-based)</th><th>residual (px)</th></tr>"
        f"{outliers}</table>"
        if n_out
        else ""
    )
    warnings = "".join(f"<li>{esc(str(w.get('message', w)))}</li>" for w in cf.warnings)
    warning_list = f'<h2>Warnings</h2><ul class="warnings">{warnings}</ul>' if warnings else ""
    pu = cf.projection_uncertainty
    pu_text = (
        f"<p>Projection uncertainty (1 sigma; {esc(pu.get('definition_text', 'camera frame fixed'))}): "
        f"{px(pu['at_centre_px'])} at the image centre, median {px(pu['median_px'])}, "
        f"{px(pu['max_px'])} at worst.</p>"
        if pu
        else ""
    )
    sx, sy = cf.intrinsics.pixel_size_mm
    pitch = "unknown (lengths in px)" if cf.length_unit == "px" else f"{sx:g} x {sy:g} mm"
    figs = "\n".join(
        f'<figure><img src="{esc(f)}" alt="{esc(c)}"><figcaption>{esc(c)}</figcaption></figure>' for f, c in FIGURES
    )
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>tiltcal calibration report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}
td:first-child{{text-align:left}}figure{{margin:2em 0}}img{{max-width:100%}}figcaption{{color:#555}}</style>
</head><body>
<h1>Calibration report</h1>
<p>Method <b>{esc(cf.method)}</b>, initialisation {esc(cf.init or "?")},
{cf.n_points} points in {len(cf.views)} view(s), {n_used} used ({rejected}),
image {cf.image_size[0]} x {cf.image_size[1]} px, pixel pitch {pitch}.</p>
<table><tr><th>parameter</th><th>value</th><th>std. dev.</th><th>unit</th></tr>
{"".join(rows)}
</table>
{pu_text}
{_tilt_prior_html(cf.tilt_prior)}
{_tilt_evidence_html(cf.tilt_evidence)}
{_model_selection_html(cf.model_selection)}
{_target_points_html(cf.target_points)}
<h2>Views</h2>
<table><tr><th>view</th><th>points</th><th>rejected</th><th>RMS over the points used (px)</th>
<th>initialisation</th><th>worst point: data row (0-based)</th><th>X, Y, Z</th><th>its residual (px)</th></tr>
{views}</table>
{excluded}
{outlier_table}
{warning_list}
{figs}
</body></html>
"""


def write_report(
    cf: CalibrationFile, pts: PointSet, out_dir: str | os.PathLike, progress: bool | None = None, processes: int = 2
) -> Path:
    """Check the pair (:func:`check_pair`), then write the six figures and ``index.html`` into ``out_dir``.

    The files of ``REPORT_FILES`` appear together once all are written, ``index.html`` last; on any
    failure (a kill included) ``out_dir`` is as it was, and removed again if it was created here.

    Parameters
    ----------
    cf : the calibration file.
    pts : the points CSV it was calibrated from.
    out_dir : the output folder, created (with its parents) only once the pair has been checked.
    progress : a bar on stderr over the figures (:class:`~tiltcal.base.progress.Progress`; None: on a terminal).
    processes : 2 draws half of the figures in a forked copy of this process (on Linux with 2 cores or more,
        :func:`~tiltcal.base.parallel.in_two_processes`); 1 draws them all here (a caller that inspects them).

    Returns
    -------
    Path
        The ``index.html`` written.

    Raises
    ------
    InputError
        If ``pts`` is not the CSV of ``cf`` (nothing is created).
    OSError
        Naming the folder or file that cannot be written (:mod:`tiltcal.base.atomic`).
    """
    page = html_page(cf, pts.points_w)  # the rows of the whole CSV; the figures show the rows calibrated
    cf, pts = calibrated_points(cf, pts)
    checked = check_pair(cf, pts)
    n_outliers = np.bincount(pts.view[~checked.inlier], minlength=len(cf.views))
    figures = [
        lambda f: plot_residual_scatter(checked.px, pts.view, cf.view_ids, checked.inlier, checked.rms_px, f),
        lambda f: plot_residual_vectors(
            pts.pixels, checked.px, checked.inlier, checked.rms_px, cf.intrinsics.cod_px, cf.image_size, f
        ),
        lambda f: plot_view_rms(
            cf.view_ids, checked.view_rms_px, n_outliers, checked.rms_px, int(checked.inlier.sum()), f
        ),
        lambda f: plot_distortion(cf.intrinsics, cf.image_size, f),
        lambda f: plot_poses(cf.poses, cf.view_ids, pts.points_w, cf.intrinsics, cf.image_size, f),
        lambda f: plot_projection_uncertainty(cf.projection_uncertainty, pts.pixels, checked.inlier, cf.image_size, f),
        lambda f: write_text(f, page),
    ]  # in the order of REPORT_FILES, index.html last
    bar = Progress(len(figures), "report", enabled=progress)
    try:
        with output_files(out_dir, REPORT_FILES) as stage:
            pyplot()  # imported once, before the fork
            jobs = [partial(draw, stage / name) for draw, name in zip(figures, REPORT_FILES, strict=True)]
            in_two_processes(jobs, bar.advance, fork=processes > 1)  # a thousand views: 3.5-3.9 s in one process
    finally:
        bar.stop()
    return Path(out_dir) / "index.html"
