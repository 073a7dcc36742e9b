"""What the data cannot determine (docs/model.md section 6), said plainly.

:func:`diagnose` returns warnings, each ``{code, message, parameters}``:

``no-distortion``
    ``(k1, k2)`` is not significantly different from 0: its Mahalanobis distance from 0 (with their 2 x 2
    covariance) is below ``NO_DISTORTION_Z`` (3.44, the 99.73 % point of a chi with 2 degrees of freedom: "3 sigma"
    in two dimensions; :func:`no_distortion_z` for another number of radial terms). Without radial distortion a
    tilted sensor is a frontal camera with a rotated pose and a shifted principal point: a model with the tilt free
    cannot determine the tilt nor the centre (both marked, and the gate refuses it), while a frontal model's
    principal point rests on perspective alone, as in Zhang's method (nothing marked: a sensor tilt, if there is
    one, is then in ``u0, v0`` and the poses, the projection exact). ``model="auto"`` chooses the frontal model then
    (:func:`tiltcal.solve.pipeline.calibrate`).
``weak-distortion``
    The distance is below ``WEAK_DISTORTION_Z`` (20): the centre and the tilt are identified only
    through a distortion the data barely measure, where the model is far from linear, so their
    linearised sigmas are too small: by about 1.2 at a distance of 14 (11 views at 5 px noise) and
    1.7 at 7 (one view at 5 px), ``benchmarks/bench_sigma.py``; at 36 and more (one view at 1 px)
    they hold within the benchmark's 5 %. For a frontal model the warning says that a tilt is barely
    measurable and would be held by the centre and the poses (a 10 deg tilt with the radial terms 3.95
    sigma from 0 was taken as frontal, u0 moved by f tan(10 deg)).
``little-depth``
    A 2.5-D view whose depth range (along its thinnest principal direction) is under 5 % of its
    width: its closed form (which needs depth) is ill-conditioned.
``single-planar-view``
    One planar view: the centre, the tilt and the focal length trade against the pose.
``near-singular``
    The normal matrix ``J^T J`` (each parameter scaled to unit curvature) has an eigenvalue below
    ``1e-9`` of its largest: the data leave a combination of parameters free. The message names the
    combination (the null-space eigenvector, its largest components); its parameters are marked.
"""

from __future__ import annotations

import numpy as np

from tiltcal.base.errors import shorten
from tiltcal.model.covariance import mahalanobis
from tiltcal.model.parameters import parameter_names
from tiltcal.solve.views import view_geometry

__all__ = [
    "diagnose", "radial_distortion_z", "no_distortion_z", "shows_no_distortion", "NEAR_SINGULAR", "NO_DISTORTION_Z",
    "WEAK_DISTORTION_Z", "NEGLIGIBLE_SHIFT_PX",
]

NEAR_SINGULAR = 1e-9
NEGLIGIBLE_SHIFT_PX = 1e-6  # radial terms that move the image corner less than this: no distortion
NO_DISTORTION_Z = 3.44  # sqrt of the 99.73 % point of chi-square with 2 degrees of freedom (11.83)
# the same point for 1..8 radial terms ("3 sigma" in that many dimensions): k3's three terms need 3.76, not 3.44
_NO_DISTORTION_Z_BY_TERMS = (3.0, 3.439, 3.762, 4.031, 4.267, 4.479, 4.674, 4.855)


def no_distortion_z(n_terms: int) -> float:
    """The Mahalanobis distance from 0 below which ``n_terms`` radial terms show no distortion: the square root of
    the 99.73 % point of a chi-square with ``n_terms`` degrees of freedom (``NO_DISTORTION_Z`` for two). Held at
    two's for every model, a telephoto lens without distortion whose data chose ``k3`` (its radial terms at 3.71)
    was taken for a weakly distorted one, its tilt free, and refused as near-singular."""
    return _NO_DISTORTION_Z_BY_TERMS[min(max(int(n_terms), 1), len(_NO_DISTORTION_Z_BY_TERMS)) - 1]


def shows_no_distortion(ref, image_size) -> bool:
    """Whether a fit's radial terms are within :func:`no_distortion_z` of 0 (:func:`radial_distortion_z`)."""
    return radial_distortion_z(ref, image_size) < no_distortion_z(len(ref.model.radial_idxs))
WEAK_DISTORTION_Z = 20.0


def _span(values: np.ndarray) -> str:
    """``"1.2-3.4"``, or ``"3.3"`` when the two ends print alike."""
    lo, hi = f"{values.min():.1f}", f"{values.max():.1f}"
    return lo if lo == hi else f"{lo}-{hi}"


def diagnose(cal, points_w) -> list[dict]:
    """Identifiability warnings for a :class:`~tiltcal.solve.pipeline.Calibration` of the world points ``points_w``.

    ``calibrate`` stores them as ``Calibration.warnings``; views are named by their labels.
    """
    pw = np.asarray(points_w, float)
    ids = cal.view_ids
    out = []
    free = cal.refinement.free
    model = cal.refinement.model
    radial = list(model.radial_idxs)
    tilt = list(model.tilt_idxs)
    if free[radial].all():
        out += _distortion_significance(cal, radial, bool(tilt) and free[tilt].all())
    used = slice(None) if cal.inliers is None else cal.inliers  # the outliers are not the target
    geometry = view_geometry(pw[used], None, cal.view_of_point[used], len(ids))
    planar = geometry.planar
    extent = geometry.extent_mm  # along the principal axes
    shallow = np.flatnonzero(~planar & (extent[:, 2] < 0.05 * extent[:, 0]))
    if len(shallow):  # one warning for them all (a line per view flooded the terminal of a long capture)
        pct = 100 * extent[shallow, 2] / extent[shallow, 0]
        names = ", ".join(shorten(ids[v]) for v in shallow[:5]) + (
            f" and {len(shallow) - 5} more" if len(shallow) > 5 else "")
        what = f"view {names}: its depth range is {pct[0]:.1f} %" if len(shallow) == 1 else (
            f"views {names}: their depth ranges are {_span(pct)} %")
        out.append(
            {
                "code": "little-depth",
                "message": f"{what} of the width; the closed form needs depth (docs/model.md section 6)",
                "parameters": [],
            }
        )
    poses = len(planar) if cal.view_noise is None else cal.view_noise.n_groups  # views of one pose count once
    if poses == 1 and planar.all():
        what = "a single planar view" if len(planar) == 1 else f"{len(planar)} planar views of a single pose"
        out.append(
            {
                "code": "single-planar-view",
                "message": f"{what}: the centre of distortion, the tilt and the focal length are poorly "
                "determined; add views of the board in other orientations, or a 2.5-D view",
                "parameters": ["lambda", "u0", "v0", "rho", "sigma"],
            }
        )
    out += _null_space(cal.refinement, ids)
    return out


def radial_distortion_z(ref, image_size) -> float:
    """How many (joint, Mahalanobis) sigmas a fit's radial terms lie from 0; 0 for a model without them.

    ``ref`` a :class:`~tiltcal.solve.refine.Refinement`, ``image_size`` (W, H) px. A distortion that moves the
    image corner less than ``NEGLIGIBLE_SHIFT_PX`` counts as 0 (noise-free data: rounding measures nothing).
    """
    model = ref.model
    radial = list(model.radial_idxs)
    if not radial:
        return 0.0
    k = ref.intrinsics.vector(model.parameter_names)[radial]
    cov = ref.intrinsic_covariance[np.ix_(radial, radial)]
    z = mahalanobis(k, cov)
    if not np.isfinite(z) or _corner_shift_px(ref.intrinsics, image_size, model, k, radial) < NEGLIGIBLE_SHIFT_PX:
        z = 0.0
    return z


def _distortion_significance(cal, radial, tilt_free: bool) -> list[dict]:
    """``no-distortion`` or ``weak-distortion`` from the Mahalanobis distance of the radial terms from 0."""
    model = cal.refinement.model
    terms = ", ".join(model.parameter_names[i] for i in radial)
    z = radial_distortion_z(cal.refinement, cal.image_size)
    if z < no_distortion_z(len(radial)):
        if not tilt_free:  # a frontal model: the principal point from perspective (Zhang), nothing marked
            message = (
                f"no measurable radial distortion ({terms} jointly {z:.1f} sigma from 0): the principal point "
                "rests on perspective alone, and a sensor tilt is not identifiable (a tilt is a homography of "
                "the frontal image): if the sensor is tilted, u0, v0 and the poses hold it; the projection is exact"
            )
            return [{"code": "no-distortion", "message": message, "parameters": []}]
        message = (
            f"no measurable radial distortion ({terms} jointly {z:.1f} sigma from 0): u0, v0, rho, sigma are not "
            "identifiable (a tilt is a homography of the frontal image)"
        )
        return [{"code": "no-distortion", "message": message, "parameters": ["u0", "v0", "rho", "sigma"]}]
    if z < WEAK_DISTORTION_Z and not tilt_free:  # the centre from perspective; a tilt barely measurable
        message = (
            f"weak radial distortion ({terms} jointly {z:.1f} sigma from 0): a sensor tilt is barely measurable, and "
            "if the sensor is tilted, u0, v0 and the poses hold it (a 10 deg tilt moves the centre by f tan(10 deg)); "
            "the projection is what these data determine"
        )
        return [{"code": "weak-distortion", "message": message, "parameters": []}]
    if z < WEAK_DISTORTION_Z:
        message = (
            f"weak radial distortion ({terms} jointly {z:.1f} sigma from 0): u0, v0, rho, sigma rest on it, and "
            "their sigmas may be too small (by 1.2x at 14 sigma, 1.7x at 7; more views or less noise help)"
        )
        return [{"code": "weak-distortion", "message": message, "parameters": []}]  # determined, if loosely
    return []


def _corner_shift_px(intrinsics, image_size, model, k, radial) -> float:
    """How far the radial terms move a point at the image corner, px (``sum |k_n| r^(2n+1)``)."""
    sx, sy = intrinsics.pixel_size_mm
    r = 0.5 * float(np.hypot(image_size[0] * sx, image_size[1] * sy))
    powers = np.array([int(model.parameter_names[i][1]) for i in radial])  # k1 -> 1, ..., k6 -> 6 (3 for k4..)
    powers = np.where(powers > 3, powers - 3, powers)
    return float(np.sum(np.abs(k) * r ** (2 * powers + 1)) / min(sx, sy))


def _null_space(ref, ids) -> list[dict]:
    """Near-singular directions of the final refinement's normal equations (on the inliers).

    Found on the Schur complement over the poses and on each pose block
    (:meth:`~tiltcal.solve.normal_equations.FreeNormalEquations.null_directions`): linear in the views.
    """
    names = parameter_names(ids, ref.model)
    out = []
    for null in ref.normal_equations.free(ref.free).null_directions(NEAR_SINGULAR):
        comp = np.concatenate([null.intrinsics, null.poses.ravel()])
        big = np.argsort(-np.abs(comp))[:5]
        big = [int(i) for i in big if abs(comp[i]) >= 0.2]
        combo = " ".join(f"{'+' if comp[i] >= 0 else '-'} {abs(comp[i]):.2f} {names[i]}" for i in big).lstrip("+ ")
        out.append(
            {
                "code": "near-singular",
                "message": f"the data leave a combination of parameters free (normal matrix eigenvalue "
                f"{null.eigenvalue:.1e} of the largest): {combo} (each scaled to unit curvature)",
                "parameters": [names[i] for i in big],
            }
        )
    return out
