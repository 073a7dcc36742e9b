"""The acceptance gate: a calibration is returned only when it is what the data allow.

:func:`calibrate <tiltcal.solve.pipeline.calibrate>` calls :func:`check_pixels` on its input and
:func:`check_result` on its final refinement; either raises :class:`~tiltcal.base.errors.CalibrationError`
with a one-line reason (the CLI exits 2 and writes nothing, ``batch`` marks the camera ``error``).
The limits, and why:

- every pixel lies in the stated image, within ``PIXEL_MARGIN_PX`` of its border (pixel centres
  run from 0 to ``W - 1``; a point outside is a wrong image size or a wrong row);
- the last least-squares pass converged, and it determines every intrinsic it estimated: a finite
  sigma, and no warning of :func:`~tiltcal.solve.identifiability.diagnose` marks one as unidentifiable
  (``no-distortion`` of a model with the tilt free, ``single-planar-view``, ``near-singular`` naming an
  intrinsic: the linearised sigmas are then not to be trusted, however small);
- the residuals of the points kept agree with the robust noise estimate of those points: each
  divided by the median-based sigma of its view (views may differ in noise), their RMS is at most
  ``MAX_RMS_OVER_ROBUST`` times their median-based sigma (Gaussian noise gives 1; a fit pulled by
  unrejected outliers, or a model that does not describe the data, gives more);
- the residuals are noise, not a smooth misfit: :func:`systematic_z`, the excess of their means
  over cells of each view, is at most ``MAX_SYSTEMATIC_Z`` (15). White noise gives 0 +- 1 on dense
  2.5-D views and -2 to -5 on 15 planar 10 x 10 boards (the poses absorb part of it), Zhang's real
  points 3.5-5.5, OpenCV's sample corners 9-12 (the k1 k2 model misses their lens at the edge). One
  simulated 2.5-D view: a pixel pitch 1 % wrong gives 263, a target 0.2 % too large 27, a camera
  bumped 3 px between two depths 45; 15 planar 10 x 10 views of a board 0.2 % wider than declared
  22-33. Between ``WARN_SYSTEMATIC_Z`` (5) and 15 the result is returned with a
  ``systematic-residuals`` warning (:func:`systematic_warning`): its sigmas do not include that misfit.
  Beyond 15 a pattern that differs from image to image is errors correlated within images (a detector's),
  which the sigmas are widened for (:mod:`tiltcal.solve.view_noise`), not a misfit: with ``MIN_COMMON_POSES``
  (8) distinct poses or more, the tilt evidence computed, a model that holds the tilt and lacks nothing the
  evidence leans to, no pitch ratio the data refute and no deformation of the target shown and held
  (``not_correlated``, decided by :func:`tiltcal.solve.pipeline.calibrate`), the result is refused only when
  :func:`common_pattern_p` finds a pattern common to the poses (``p < COMMON_P``, 0.05), and otherwise returned
  with the warning (11 2.5-D views with smooth errors of 1-3 times the noise per image give systematic z
  250-530: every one was refused before; ``benchmarks/bench_trust.py`` and ``bench_coverage.py`` measure both
  error rates, docs/benchmarks.md);
- the RMS is below ``MAX_RMS_FRACTION`` of the image diagonal (a fit 2 % of the image off is not a
  calibration, whatever the noise), and at least ``MIN_INLIER_FRACTION`` of the points were kept;
- at least ``MIN_NOISE_DOF`` (30) residuals beyond the parameters measure the noise (with 3 to 10, a
  tenth of the sigmas were 4 to 13 times too small);
- every view agrees with the others: its RMS below ``MAX_RMS_FRACTION`` of the image diagonal and,
  with three views or more, its robust sigma at most ``MAX_VIEW_NOISE_RATIO`` (20) times the median
  view's. A view of something else (another camera, a mislabelled file, a detector's garbage) looks
  like a noisy view to the per-view outlier test; accepted, it takes a wrong pose and, the noise being
  pooled, makes every sigma wrong (50 times too large for one such view among 1,000);
- the parameters are physically possible: a focal length between ``FOCAL_RANGE`` times the sensor
  diagonal (a 157 deg to 0.6 deg field of view), the centre of distortion inside the image grown by
  ``COD_MARGIN`` of its size on every side, a sensor tilt below ``max_tilt_deg`` (default 45 deg;
  the tilt angle is ``arccos(cos rho cos sigma)``, the angle between the sensor normal and the optic
  axis), every point in front of the camera and a radial distortion that does not fold back within
  the field of view of the data (``d r_d / d r = 1 + 3 k1 r^2 + 5 k2 r^4 > 0``).
"""

from __future__ import annotations

import numpy as np

from tiltcal.base.errors import CalibrationError, shorten
from tiltcal.model.camera import Intrinsics, distort_frontal, to_lens_views
from tiltcal.model.parameters import LENS_PARAMETER_NAMES
from tiltcal.solve.robust import median, robust_scale, view_scales

__all__ = [
    "check_pixels",
    "check_result",
    "tilt_angle_deg",
    "MAX_TILT_DEG",
    "PIXEL_MARGIN_PX",
    "MAX_RMS_OVER_ROBUST",
    "MAX_SYSTEMATIC_Z",
    "WARN_SYSTEMATIC_Z",
    "systematic_warning",
    "systematic_z",
    "common_pattern_p",
    "sign_flip_p",
    "COMMON_P",
    "MIN_COMMON_POSES",
    "MAX_RMS_FRACTION",
    "MAX_VIEW_NOISE_RATIO",
    "MIN_NOISE_DOF",
    "MIN_INLIER_FRACTION",
    "FOCAL_RANGE",
    "COD_MARGIN",
]

MAX_TILT_DEG = 45.0
PIXEL_MARGIN_PX = 2.0
MAX_RMS_OVER_ROBUST = 1.5
MAX_SYSTEMATIC_Z = 15.0
WARN_SYSTEMATIC_Z = 5.0
COMMON_P = 0.05  # a pattern common to the poses at this level refuses a systematic z beyond MAX_SYSTEMATIC_Z
MIN_COMMON_POSES = 8  # fewer: common_pattern_p cannot reach COMMON_P (its least value is 2^(1 - G))
SYSTEMATIC_GRID = 6
SYSTEMATIC_CELL_POINTS = 10
MAX_RMS_FRACTION = 0.02
MAX_VIEW_NOISE_RATIO = 20.0
MIN_NOISE_DOF = 30
ROUNDING_PX = 1e-6  # residuals this small are the rounding of the input (a CSV's 10 digits): no pattern is judged
HINTS = {  # what to do about a warning that refuses the result
    "no-distortion": "without distortion a tilt cannot be measured: use a model without +tilt (auto does), "
    "or cover more of the image with the target (the distortion is what makes the tilt measurable)",
    "near-singular": "add views in other orientations, or a 2.5-D view",
}
MIN_INLIER_FRACTION = 0.5
FOCAL_RANGE = (0.1, 100.0)
COD_MARGIN = 0.5


def tilt_angle_deg(rho: float, sigma: float) -> float:
    """Angle between the sensor normal and the optic axis, degrees: ``arccos(cos rho cos sigma)``."""
    return float(np.degrees(np.arccos(np.clip(np.cos(rho) * np.cos(sigma), -1.0, 1.0))))


def check_pixels(pixels: np.ndarray, view: np.ndarray, view_ids, image_size, rows=None) -> None:
    """Raise :class:`CalibrationError` naming the first data row whose pixel lies outside the image.

    ``rows`` (N,) is each point's 0-based data row in its file (default: its position); the message
    numbers rows from 1, as :func:`tiltcal.formats.points_csv.read_points_csv` numbers data rows.
    """
    pix = np.asarray(pixels, float)
    w, h = image_size
    lo, hi = -PIXEL_MARGIN_PX, np.array([w - 1.0, h - 1.0]) + PIXEL_MARGIN_PX
    outside = np.flatnonzero(np.any((pix < lo) | (pix > hi), axis=1))
    if len(outside):
        i = int(outside[0])
        row = i if rows is None else int(rows[i])
        raise CalibrationError(
            f"data row {row + 1} (view {shorten(view_ids[view[i]])}): pixel ({pix[i, 0]:.6g}, {pix[i, 1]:.6g}) lies "
            f"outside the {w}x{h} image ({len(outside)} such rows); check the image size and the row"
        )


def systematic_z(residuals_px: np.ndarray, pixels: np.ndarray, view: np.ndarray, n_views: int) -> float:
    """How far the residuals are from white noise: the normalised excess of their cell means.

    Each view's points are cut into up to ``SYSTEMATIC_GRID x SYSTEMATIC_GRID`` cells over their own
    bounding box, as many as give about ``SYSTEMATIC_CELL_POINTS`` points a cell (a 10 x 10 board: 3 x 3
    cells); in every cell the mean residual, in units of the view's robust sigma, gives ``n |mean|^2``,
    a chi-square with 2 degrees of freedom when the residuals are noise. Over the ``C`` cells holding
    at least 3 points the sum ``T`` is ``chi^2(2C)``; returns ``(T - 2C) / sqrt(4C)``, about N(0, 1) for
    noise (less, as the fit absorbs some), 0 when no cell qualifies. A model error (wrong pixel size,
    target scale, a moved camera) is smooth over the image and shows as a large value. A view's sigma
    counts as at least ``ROUNDING_PX``: noise-free data written to a CSV keep a rounding pattern of 3e-8 px.

    Parameters
    ----------
    residuals_px, pixels : (N, 2) arrays, px. view : (N,) view indices below ``n_views``.
    """
    s = np.maximum(view_scales(residuals_px, view, n_views), ROUNDING_PX)[view]  # below: rounding, not a misfit
    counts = np.bincount(view, minlength=n_views)
    grid = np.clip(np.floor(np.sqrt(counts / SYSTEMATIC_CELL_POINTS)), 1, SYSTEMATIC_GRID).astype(int)[view]
    lo = np.full((n_views, 2), np.inf)
    hi = np.full((n_views, 2), -np.inf)
    np.minimum.at(lo, view, pixels)
    np.maximum.at(hi, view, pixels)
    frac = (pixels - lo[view]) / np.maximum(hi[view] - lo[view], 1e-9)
    cx, cy = (np.minimum((frac[:, k] * grid).astype(int), grid - 1) for k in (0, 1))
    cell = (view * SYSTEMATIC_GRID + cy) * SYSTEMATIC_GRID + cx
    n = np.bincount(cell, minlength=n_views * SYSTEMATIC_GRID**2)
    sums = [np.bincount(cell, residuals_px[:, k] / s, minlength=len(n)) for k in (0, 1)]
    full = n >= 3
    cells = int(full.sum())
    if not cells:
        return 0.0
    t = float(np.sum((sums[0][full] ** 2 + sums[1][full] ** 2) / n[full]))
    return (t - 2 * cells) / np.sqrt(4 * cells)


def common_pattern_p(
    residuals_px: np.ndarray,
    pixels: np.ndarray,
    points_w: np.ndarray,
    rotations: np.ndarray,
    view: np.ndarray,
    groups: np.ndarray,
    image_size,
) -> float:
    """p-value of "no misfit common to the poses", in the image and on the target (sign-flip tests).

    A misfit of the lens or of the pixel geometry is the same in every image; one of the target's geometry is
    the same on every view of the target. Errors correlated within each image (a detector's, the lighting's)
    differ from image to image. :func:`sign_flip_p` tests the residuals' means over cells of the image and,
    turned into the target's frame by each view's rotation, over cells of the target's two main axes; the
    smaller p-value, doubled (Bonferroni), is returned.

    Parameters
    ----------
    residuals_px, pixels : (N, 2) arrays, px. points_w : (N, 3) target points, mm. rotations : (V, 3, 3) each
        view's rotation, world to camera. view : (N,) view indices. groups : (V,) the pose of each view
        (:func:`~tiltcal.solve.view_noise.same_pose_groups`). image_size : ``(width, height)``, px.
    """
    g = np.asarray(groups)[view]
    n = SYSTEMATIC_GRID
    scale = n / np.asarray(image_size, float)
    cx, cy = (np.clip((pixels[:, k] * scale[k]).astype(int), 0, n - 1) for k in (0, 1))
    in_image = sign_flip_p(residuals_px, cy * n + cx, g)
    centred = points_w - points_w.mean(axis=0)
    axes = np.linalg.svd(centred, full_matrices=False)[2][:2]  # (2, 3): the target's two main axes
    uv = centred @ axes.T
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    tx, ty = (np.clip(((uv[:, k] - lo[k]) / max(hi[k] - lo[k], 1e-12) * n).astype(int), 0, n - 1) for k in (0, 1))
    lifted = np.column_stack([residuals_px, np.zeros(len(residuals_px))])
    on_target = np.einsum("nji,nj->ni", rotations[view], lifted)  # R^T r: the residual turned into the target's frame
    return min(1.0, 2.0 * min(in_image, sign_flip_p(on_target, ty * n + tx, g)))


def sign_flip_p(values: np.ndarray, cell: np.ndarray, group: np.ndarray) -> float:
    """Fisher's randomisation test that the groups' mean patterns do not agree.

    ``m_gc`` is the mean of ``values`` (a vector) over group ``g``'s points in cell ``c`` (0 where it holds fewer than
    3). The statistic ``T = sum_c |sum_g m_gc|^2 / sum_g |m_gc|^2`` is large when the groups' patterns agree.
    Patterns independent between groups and symmetric leave the distribution of ``T`` unchanged when any group's
    whole pattern changes sign, whatever their correlation within the group; the p-value is the share of the
    ``2^(G-1)`` sign patterns (up to 12 groups; beyond, 4,095 drawn with a fixed seed and the identity) whose
    ``T`` is at least the observed one. It cannot be below ``2^(1-G)`` (``MIN_COMMON_POSES``). A fit takes up
    part of a common pattern, which makes the test conservative. Only cells with 3 points of two groups or more
    count; with none, 0 (sparse views: the test cannot show that the patterns differ).

    Parameters
    ----------
    values : (N, d) array. cell, group : (N,) non-negative int arrays.
    """
    n_groups, n_cells, dim = int(np.max(group)) + 1, int(np.max(cell)) + 1, values.shape[1]
    key = group * n_cells + cell
    n = np.bincount(key, minlength=n_groups * n_cells)
    sums = np.stack([np.bincount(key, values[:, k], minlength=len(n)) for k in range(dim)], axis=-1)
    means = np.where((n >= 3)[:, None], sums / np.maximum(n, 1)[:, None], 0.0).reshape(n_groups, n_cells * dim)
    spread = np.sum(means.reshape(n_groups, n_cells, dim) ** 2, axis=(0, 2))
    cells = (spread > 0) & (np.sum((n >= 3).reshape(n_groups, n_cells), axis=0) >= 2)
    if not cells.any():  # no cell holds 3 points of two groups: nothing shows that the patterns differ
        return 0.0
    if n_groups <= 12:  # every sign pattern, the first group's sign fixed (T is even)
        signs = 1.0 - 2.0 * ((np.arange(2 ** (n_groups - 1))[:, None] >> np.arange(n_groups)) & 1)
    else:
        drawn = np.random.default_rng(0).choice([-1.0, 1.0], size=(4095, n_groups))
        signs = np.vstack([np.ones(n_groups), drawn])
    flipped = (signs @ means).reshape(len(signs), n_cells, dim)
    t = np.sum(np.sum(flipped**2, axis=-1)[:, cells] / spread[cells], axis=1)
    return float(np.mean(t >= t[0] * (1 - 1e-12)))  # signs[0] is the identity


def systematic_warning(z: float, common_p: float | None = None, widening: float = 1.0, held: str = "") -> list[dict]:
    """The ``systematic-residuals`` warning for a :func:`systematic_z` between the two limits, or beyond the upper
    one with no pattern common to the poses (``common_p``, :func:`common_pattern_p`, at least ``COMMON_P``; its
    message gives ``widening``, the largest factor the intrinsics' sigmas are widened by, and ``held``, a clause
    on what the model holds free because of it), else ``[]``."""
    if z > MAX_SYSTEMATIC_Z and common_p is not None and common_p >= COMMON_P:
        message = (
            f"the corner errors are correlated within each image: a smooth pattern per image ({z:.0f} sigma beyond "
            f"white noise) that differs from image to image (p = {common_p:.2g} for a pattern common to them), as a "
            "corner detector's errors do, not a lens or target misfit; the values stand, the intrinsics' sigmas are "
            f"widened for these errors (up to {widening:.2g} times) and each pose's by its image's pattern{held}. "
            "Not seen this way: an error alike in every image. Fewer such errors: a better sub-pixel detector; "
            "narrower sigmas: more views"
        )
        return [{"code": "systematic-residuals", "message": message, "parameters": []}]
    if not WARN_SYSTEMATIC_Z < z <= MAX_SYSTEMATIC_Z:
        return []
    message = (
        f"the residuals have a smooth pattern ({z:.0f} sigma beyond noise over the image): the model misses part "
        "of the lens or the target geometry, and the sigmas do not include it"
    )
    return [{"code": "systematic-residuals", "message": message, "parameters": []}]


def check_result(
    intrinsics: Intrinsics,
    poses,
    refinement,
    points_w: np.ndarray,
    view: np.ndarray,
    inliers: np.ndarray,
    image_size,
    max_tilt_deg: float = MAX_TILT_DEG,
    diagnosis=(),
    systematic: float = 0.0,
    view_ids=None,
    common_p: float | None = None,
    not_correlated: str | None = None,
) -> None:
    """Raise :class:`CalibrationError` unless the final refinement is an acceptable calibration.

    Parameters
    ----------
    intrinsics, poses : the refined parameters (one pose per view).
    refinement : the final :class:`~tiltcal.solve.refine.Refinement`; ``residuals_px`` (N, 2) for every point.
    points_w : (N, 3) world points, mm; ``view`` (N,) their view indices.
    inliers : (N,) bool, the points the final pass used (the only ones the checks look at).
    image_size : ``(width, height)``, px.
    max_tilt_deg : the largest sensor tilt accepted, degrees.
    diagnosis : the warnings of :func:`tiltcal.solve.identifiability.diagnose`: one whose ``parameters`` name
        an estimated intrinsic refuses the result, and the first warning explains a fit that did not
        converge.
    systematic : :func:`systematic_z` of the inliers' residuals (the caller has it for the warning too).
    view_ids : the view labels, for the messages (default: the view indices).
    common_p : :func:`common_pattern_p`, given only when the sigmas are widened by the scatter between
        ``MIN_COMMON_POSES`` distinct poses or more: a ``systematic`` beyond ``MAX_SYSTEMATIC_Z`` is then refused
        only when ``common_p`` is below ``COMMON_P`` (module docstring).
    not_correlated : why such residuals cannot be taken for errors correlated within images (the caller's
        reason, ending the refusal's message), or None.
    """
    because = [d["message"] for d in diagnosis]
    diagonal_px = float(np.hypot(*image_size))
    r = np.asarray(refinement.residuals_px)[inliers]
    rms = float(np.sqrt(np.mean(r**2)))  # per axis
    if not (refinement.converged and np.isfinite(rms) and np.all(np.isfinite(intrinsics.vector(LENS_PARAMETER_NAMES)))):
        why = because[0] if because else "the data do not determine a calibration (too little depth, or views?)"
        if diagnosis and diagnosis[0]["code"] in HINTS:
            why = f"{why}; {HINTS[diagnosis[0]['code']]}"
        raise CalibrationError(f"the refinement did not converge ({refinement.iterations} iterations): {why}")
    dof = r.size - int(np.sum(refinement.free))
    if dof < MIN_NOISE_DOF:
        raise CalibrationError(
            f"{len(r)} points for {int(np.sum(refinement.free))} parameters leave {dof} residuals to measure the "
            f"noise (at least {MIN_NOISE_DOF} needed for sigmas that hold): add points or views"
        )
    # a view of something else explains every other symptom (an insignificant distortion, heavy tails)
    _check_views_agree(r, np.asarray(view)[inliers], len(poses), diagonal_px, view_ids)
    sigma = np.sqrt(np.diag(refinement.intrinsic_covariance))
    model_names = refinement.model.parameter_names
    free = np.asarray(refinement.free)[: len(sigma)]
    if not np.all(np.isfinite(sigma[free])):
        names = ", ".join(n for n, s, f in zip(model_names, sigma, free) if f and not np.isfinite(s))
        free_combination = [d["message"] for d in diagnosis if d["code"] == "near-singular"] + because
        why = f": {free_combination[0]}" if free_combination else ""
        raise CalibrationError(f"the data do not determine {names}{why}")
    # a pose the data leave free (views of a near-plane started as 2.5-D) has no sigma: the file would hold none, and
    # the camera's joint covariance could not be formed (a traceback once)
    loose = np.flatnonzero(~np.all(np.isfinite(refinement.pose_sigma), axis=1))
    if len(loose):
        name = (lambda v: shorten(view_ids[v])) if view_ids is not None else str
        which = ", ".join(name(v) for v in loose[:5]) + (f" and {len(loose) - 5} more" if len(loose) > 5 else "")
        raise CalibrationError(f"the data do not determine the pose of view {which}: too little depth, or too few "
                               "points in it")
    names = [n for n, f in zip(model_names, free) if f]
    for warning in diagnosis:
        if any(p in names for p in warning["parameters"]):  # the data leave an estimated intrinsic free
            code = warning["code"]
            hint = f": {HINTS[code]}" if code in HINTS else ""  # single-planar-view says what to add
            if code == "near-singular" and all(p[0] in "kps" and p[1:].isdigit() for p in warning["parameters"]):
                hint = (": the model's own distortion terms trade against each other (the rational model's "
                        "numerator against its denominator, or prism against decentering); use fewer terms")
            raise CalibrationError(f"{warning['message']}; refused{hint}")
    kept = float(np.mean(inliers))
    if kept < MIN_INLIER_FRACTION:
        raise CalibrationError(
            f"only {100 * kept:.0f} % of the points agree with the fit (at least {100 * MIN_INLIER_FRACTION:.0f} % "
            "needed): the data hold more outliers than signal, or the model does not describe them"
        )
    if rms > MAX_RMS_FRACTION * diagonal_px:
        raise CalibrationError(
            f"reprojection RMS {rms:.3g} px per axis, {100 * rms / diagonal_px:.1f} % of the image diagonal: "
            "the model does not describe these data (wrong image size, pixel size or view labels?)"
        )
    kept_w, kept_view = np.asarray(points_w, float)[inliers], np.asarray(view)[inliers]
    n_views = len(poses)
    z = r / np.maximum(view_scales(r, kept_view, n_views), 1e-12)[kept_view, None]  # each view by its own noise
    ratio = float(np.sqrt(np.mean(z**2)) / max(robust_scale(z), 1e-12))
    if ratio > MAX_RMS_OVER_ROBUST and rms > 1e-9 * diagonal_px:
        raise CalibrationError(
            f"the residuals' RMS is {ratio:.2f} times their robust noise estimate (each view by its own; at most "
            f"{MAX_RMS_OVER_ROBUST:g}): outliers the fit kept, or a lens the model does not describe"
        )
    if systematic > MAX_SYSTEMATIC_Z and (common_p is None or common_p < COMMON_P):
        raise CalibrationError(
            f"the residuals are systematic, not noise: their means over image regions lie {systematic:.0f} sigma "
            f"beyond what noise gives (at most {MAX_SYSTEMATIC_Z:g}): wrong pixel size or target dimensions, "
            "a camera that moved between the images of a view, or a lens the model does not describe"
            + (f" (a pattern common to every image: p = {common_p:.2g})" if common_p is not None else "")
            + (f"; not taken for errors correlated within images: {not_correlated}" if not_correlated else "")
        )
    _check_physical(intrinsics, poses, kept_w, kept_view, image_size, max_tilt_deg)


def _check_views_agree(r: np.ndarray, view: np.ndarray, n_views: int, diagonal_px: float, view_ids) -> None:
    """Every view's residuals (of the points kept) within ``MAX_RMS_FRACTION`` of the image diagonal and, with
    three views or more, a robust sigma at most ``MAX_VIEW_NOISE_RATIO`` times the median view's.

    A view that is not an image of this target (another camera's, a mislabelled file, a detector's
    garbage) looks like a noisy view to the per-view outlier test; its pose is wrong and, the noise
    being pooled, every sigma too.
    """
    name = (lambda v: shorten(view_ids[v])) if view_ids is not None else str
    counts = np.maximum(np.bincount(view, minlength=n_views), 1)
    rms = np.sqrt(np.bincount(view, np.sum(r**2, axis=1), minlength=n_views) / (2 * counts))
    worst = int(np.argmax(rms))
    if rms[worst] > MAX_RMS_FRACTION * diagonal_px:
        raise CalibrationError(
            f"view {name(worst)}: reprojection RMS {rms[worst]:.3g} px per axis, "
            f"{100 * rms[worst] / diagonal_px:.1f} % of the image diagonal: not an image of this target with this "
            "camera (or its rows are mislabelled)"
        )
    if n_views < 3:
        return
    scales = view_scales(r, view, n_views)
    typical = max(float(median(scales)), 1e-5 * diagonal_px)  # a floor far below any detector's noise
    worst = int(np.argmax(scales))
    if scales[worst] > MAX_VIEW_NOISE_RATIO * typical:
        raise CalibrationError(
            f"view {name(worst)}: its residuals are {scales[worst] / typical:.0f} times the median view's (robust "
            f"sigma {scales[worst]:.3g} px against {typical:.3g} px; at most {MAX_VIEW_NOISE_RATIO:g}): not an image "
            "of this target with this camera, or its corners are wrong; remove it or fix it"
        )


def _check_physical(intrinsics: Intrinsics, poses, points_w, view, image_size, max_tilt_deg) -> None:
    w, h = image_size
    sx, sy = intrinsics.pixel_size_mm
    diagonal = float(np.hypot(w * sx, h * sy))  # sensor diagonal, in the unit of the focal length
    f = intrinsics.focal_length_mm
    if not FOCAL_RANGE[0] * diagonal <= f <= FOCAL_RANGE[1] * diagonal:
        raise CalibrationError(
            f"focal length {f:.4g} is {f / diagonal:.3g} times the sensor diagonal ({diagonal:.4g}); a lens gives "
            f"{FOCAL_RANGE[0]:g} to {FOCAL_RANGE[1]:g}: wrong pixel size or image size, or degenerate data"
        )
    u0, v0 = intrinsics.cod_px
    if not (-COD_MARGIN * w <= u0 <= (1 + COD_MARGIN) * w and -COD_MARGIN * h <= v0 <= (1 + COD_MARGIN) * h):
        raise CalibrationError(
            f"centre of distortion ({u0:.1f}, {v0:.1f}) px is far outside the {w}x{h} image: degenerate data "
            "or a wrong image size"
        )
    tilt = tilt_angle_deg(intrinsics.rho, intrinsics.sigma)
    if tilt >= max_tilt_deg:
        raise CalibrationError(
            f"sensor tilt {tilt:.1f} deg is beyond {max_tilt_deg:g} deg (if the sensor really is tilted that much, "
            "raise the limit: --max-tilt-deg, or max_tilt_deg in the library)"
        )
    lens = to_lens_views(points_w, view, poses)
    if np.any(lens[:, 2] <= 0):
        raise CalibrationError("the fit puts points behind the camera: degenerate data")
    if folds(intrinsics, f * lens[:, :2] / lens[:, 2:]):
        raise CalibrationError(
            f"the distortion (k1 {intrinsics.k1:.3g}, k2 {intrinsics.k2:.3g}, ...) folds back within the field "
            "of view of the data: not a lens; degenerate data"
        )


def folds(intrinsics: Intrinsics, frontal_mm: np.ndarray) -> bool:
    """Whether the distortion folds back (``det dP_f/dQ <= 0``) within the field the ideal frontal points cover.

    Checked on the points and on 65 radii times 16 directions out to their largest radius: between the
    points a smooth model cannot fold unnoticed at that density.
    """
    r_max = float(np.max(np.hypot(frontal_mm[:, 0], frontal_mm[:, 1])))
    radius, angle = np.meshgrid(np.linspace(0.0, r_max, 65), np.linspace(0.0, 2 * np.pi, 16, endpoint=False))
    probe = np.column_stack([(radius * np.cos(angle)).ravel(), (radius * np.sin(angle)).ravel()])
    _, j = distort_frontal(intrinsics, np.vstack([frontal_mm, probe]), jacobian=True)
    return bool(np.any(j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0] <= 0))
