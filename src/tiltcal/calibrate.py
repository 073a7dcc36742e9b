"""The calibration pipeline: centre search -> closed form per view -> joint refinement.

``method="grac"`` (default): the paper's pipeline, tilt estimated. ``method="rac"``: Tsai's
RAC with the Lenz-Tsai centre, the frontal model (tilt fixed at 0): the baseline.

Per view, every closed-form hypothesis that survives ``lambda > 0`` is followed by the small
nonlinear solve of ``(lambda, tz, k1, k2)`` with the rest fixed (SPEC.md section 3 step 5) and
the hypothesis with the lower reprojection error is kept (``selection="reprojection"``);
``selection="radial-fit"`` keeps the paper's Eq. 36 choice instead. The views' closed forms are
combined by the median of each intrinsic (the ``analytic`` result), which initialises the joint
refinement of all intrinsics and every view's pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Intrinsics, Pose
from .cod import CodResult, search_cod
from .grac import closed_form
from .refine import Refinement, refine

__all__ = ["Calibration", "calibrate", "solve_view", "METHODS", "SELECTIONS", "CalibrationError"]

METHODS = ("grac", "rac")
SELECTIONS = ("reprojection", "radial-fit")
RADIAL_FIT_MARGIN = 4.0


class CalibrationError(ValueError):
    """The data cannot be calibrated (too few points, coplanar views, no solution...)."""


@dataclass(frozen=True)
class Calibration:
    """A complete calibration. Angles in radians; see :mod:`tiltcal.report` for the JSON."""

    method: str
    image_size: tuple[int, int]
    intrinsics: Intrinsics
    poses: tuple[Pose, ...]
    analytic: Intrinsics
    refinement: Refinement
    cod_search: CodResult
    view_rms_px: np.ndarray

    @property
    def rms_px(self) -> float:
        return self.refinement.rms_px

    @property
    def intrinsic_sigma(self) -> np.ndarray:
        """One-sigma of ``INTRINSIC_NAMES`` (0 for a parameter held fixed)."""
        return self.refinement.intrinsic_sigma


def _view_segments(view: np.ndarray) -> list[np.ndarray]:
    return [np.flatnonzero(view == v) for v in range(int(view.max()) + 1)]


def _small_solve(pw, pix, hyp, max_points: int = 800) -> Refinement:
    """``(lambda, tz, k1, k2)`` with the tilt, CoD and the rest of the pose fixed.

    Only an initialiser, so a view is thinned to at most ``max_points`` points, drawn by a fixed
    seed (deterministic, and never aligned with the rows of a grid as a stride could be).
    """
    if len(pw) > max_points:
        keep = np.sort(np.random.default_rng(0).choice(len(pw), max_points, replace=False))
        pw, pix = pw[keep], pix[keep]
    free_pose = np.zeros((1, 6), bool)
    free_pose[0, 5] = True
    return refine(
        pw,
        pix,
        np.zeros(len(pw), int),
        hyp.intrinsics,
        [hyp.pose],
        free_intrinsics=(True, False, False, True, True, False, False),
        free_poses=free_pose,
        max_iterations=15,
    )


def solve_view(
    points_w: np.ndarray,
    pixels: np.ndarray,
    cod_px: tuple[float, float],
    pixel_size_mm: tuple[float, float],
    tilted: bool = True,
    selection: str = "reprojection",
) -> Refinement:
    """Closed form of one view for a known centre, then the small ``(lambda, tz, k1, k2)`` solve.

    Every hypothesis with ``lambda > 0`` whose Eq. 36 residual is within ``RADIAL_FIT_MARGIN``
    of the best is solved and the lowest reprojection error wins (``selection="reprojection"``),
    or only the Eq. 36 choice is solved (``"radial-fit"``).
    Raises ``ValueError`` for a view the closed form cannot solve.
    """
    hyps = closed_form(points_w, pixels, cod_px, pixel_size_mm, tilted=tilted)
    if selection == "radial-fit":
        hyps = hyps[:1]
    else:  # a hypothesis that fits Eq. 36 four times worse than the best never won (bench_selection.py)
        hyps = [h for h in hyps if h.radial_residual_mm <= RADIAL_FIT_MARGIN * hyps[0].radial_residual_mm]
    solved = [_small_solve(points_w, pixels, h) for h in hyps]
    return min(solved, key=lambda s: s.rms_px if np.isfinite(s.rms_px) else np.inf)


def calibrate(
    points_w: np.ndarray,
    pixels: np.ndarray,
    view: np.ndarray,
    pixel_size_mm: tuple[float, float],
    image_size: tuple[int, int],
    method: str = "grac",
    cod_method: str = "residual",
    selection: str = "reprojection",
) -> Calibration:
    """Calibrate from 3-D target points and their pixels; no initial guess.

    Parameters
    ----------
    points_w : (N, 3) world points, mm.
    pixels : (N, 2) measured pixels ``(u, v)``.
    view : (N,) int, ``0..V-1``: points with one index share a camera pose (one 2.5-D view).
    pixel_size_mm : ``(sx, sy)``, known pixel pitches.
    image_size : ``(width, height)`` in pixels.

    Raises
    ------
    CalibrationError
        With a one-line reason, for data the method cannot calibrate.
    """
    if method not in METHODS:
        raise CalibrationError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    if selection not in SELECTIONS:
        raise CalibrationError(f"unknown selection {selection!r}; choose from {', '.join(SELECTIONS)}")
    pw = np.asarray(points_w, float)
    pix = np.asarray(pixels, float)
    view = np.asarray(view, int)
    tilted = method == "grac"
    segments = _view_segments(view)
    for v, idx in enumerate(segments):
        if len(idx) < 8:
            raise CalibrationError(f"view {v} has {len(idx)} points; the closed form needs at least 8")
        if np.ptp(pix[idx], axis=0).min() == 0 or np.ptp(pw[idx], axis=0).max() == 0:
            raise CalibrationError(f"view {v}: all points are identical along an axis; nothing to calibrate")

    cod = search_cod(pw, pix, view, pixel_size_mm, image_size, method=cod_method if tilted else "residual")
    per_view = []
    for v, idx in enumerate(segments):
        try:
            per_view.append(solve_view(pw[idx], pix[idx], cod.cod_px, pixel_size_mm, tilted, selection))
        except ValueError as exc:
            raise CalibrationError(f"view {v}: {exc}") from None

    vec = np.median(np.stack([s.intrinsics.vector() for s in per_view]), axis=0)
    vec[1:3] = cod.cod_px
    analytic = Intrinsics.from_vector(vec, pixel_size_mm)
    poses = [s.poses[0] for s in per_view]
    free = (True,) * 5 + ((True, True) if tilted else (False, False))
    ref = refine(pw, pix, view, analytic, poses, free_intrinsics=free)
    if not np.isfinite(ref.rms_px):
        raise CalibrationError("the refinement diverged")
    return Calibration(
        method, (int(image_size[0]), int(image_size[1])), ref.intrinsics, ref.poses, analytic, ref, cod, ref.view_rms_px
    )
