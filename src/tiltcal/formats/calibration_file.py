"""The calibration file: the one module that writes and reads tiltcal's calibration JSON.

:class:`CalibrationFile` holds what the file holds, as typed fields; :meth:`CalibrationFile.to_dict`
and :meth:`CalibrationFile.from_dict` sit side by side and are each other's inverse (tested), and
:meth:`CalibrationFile.from_calibration` is the one way a :class:`~tiltcal.solve.pipeline.Calibration`
becomes a document (``calibrate``, ``batch`` and a script's
``CalibrationFile.from_calibration(cal).save(path)`` all use it).

Schema (``tiltcal-calibration/1``; angles in degrees, lengths in mm, pixels in px; with
``length_unit = "px"``, i.e. ``pixel_size_mm = [1, 1]`` for an unknown pitch, every "mm" below is a
pixel and the distortion coefficients are in px^-n; the key names stay, as scripts rely on them)::

    schema                   "tiltcal-calibration/1"
    method                   "grac" | "rac"
    model                    the lens model (tiltcal.model.parameters), e.g. "k2+tilt", "k3+tangential+tilt";
                             a file without it is "k2+tilt" (every fit before the other models)
    image_size               [W, H] px
    pixel_size_mm            [sx, sy]
    length_unit              "mm" | "px"
    focal_length_mm          lambda
    center_of_distortion_px  [u0, v0]
    radial_mm                [k1 (mm^-2), k2 (mm^-4)] (whatever the model: also in distortion_mm)
    distortion_mm            {k1, k2, k3, k4, k5, k6, p1, p2, s1, s2, s3, s4}: every coefficient of the
                             camera in library units (k: mm^-2n, k4..k6 as k1..k3, p: mm^-1, s1 s3: mm^-1,
                             s2 s4: mm^-3), those outside the model held (0); optional (older files: k1, k2
                             from radial_mm, the others 0); its k1, k2 must equal radial_mm's
    tilt_deg                 {rho, sigma}: R = Ry(sigma) Rx(rho) (0, 0 for a model without tilt)
    rms_px                   RMS of the 2-D residual norm over the points used (outliers excluded)
    n_points                 points read (outliers included)
    views                    [{id, n_points, rvec, tvec_mm, euler_deg [theta, phi, psi], rms_px, init,
                              rvec_sigma (rad), tvec_sigma_mm: one-sigma of the pose, intrinsics marginalised,
                              worst_point: {row (0-based data row), residual_px} the largest residual of the
                              view's points used, or null (none used; older files)}]
    excluded_views           [labels]: views of the points CSV left out of the calibration (calibrate
                             --exclude-views); every row above is then still a row of that CSV
    opencv                   {camera_matrix 3x3, dist_coeffs (14), image_size, model (the coefficient
                              order), flags}: flags are the cv2.calibrateCamera flags of the same model
                              (opencv_flags), OpenCV's names, e.g. ["CALIB_FIX_ASPECT_RATIO",
                              "CALIB_ZERO_TANGENT_DIST", "CALIB_FIX_K3", "CALIB_TILTED_MODEL"]
    analytic                 the intrinsic keys above (distortion_mm included), from the closed form
    uncertainty              one-sigma of the intrinsic keys above, distortion_mm included (0 for a
                             parameter held fixed or outside the model)
    uncertainty_3sigma       three times ``uncertainty``
    init                     "grac-closed-form" | "rac-closed-form" | "zhang-homography" | "mixed"
    cod_search               {method, cod_px, score, rounds} or null (every view planar)
    refinement               {iterations, converged}
    model_selection          how model="auto" chose (tiltcal.solve.model_selection): {criterion, radial_choice,
                             chosen, candidates: [{model, n_parameters, rms_px, cv_rms_px, bic, chosen}]},
                             or null (a model asked by name; older files)
    tilt_evidence            the tests of tilt against decentering (tiltcal.solve.tilt_evidence): {verdict,
                             sentence (what it means), model, tests, ...}, or null (rac; older files)
    tilt_prior               {rho_deg, sigma_deg (the prior's means), sd_deg (one number, or [rho, sigma]
                             when they differ), noise_px}: the Gaussian prior on the tilt, or null
    covariance               {parameters (the model's intrinsics), intrinsics (C x C), pose_intrinsics (V x 6 x
                             C), poses (V x 6 x 6), model_spread (C x C, the model spread within intrinsics;
                             optional)}: the joint covariance of the intrinsics and the poses in
                             blocks (tiltcal.model.covariance; library units: mm, px, rad; poses in rvec,
                             tvec_mm order, views' order), or null (older files; a parameter left free)
    view_noise               the noise model of the sigmas (tiltcal.solve.view_noise): {view_sigma_px (per view,
                             in views' order), heterogeneity_p, views_differ, cluster_ratio and inflation
                             (by intrinsic name)}, or null (older files)
    profile                  {variance_factor: {rho, sigma}}: the tilt's profile where the model has tilt and
                             decentering (tiltcal.solve.profile), or null
    pixel_aspect             {given_ratio, ratio, sigma, z, estimated}: the pitch ratio sx/sy the data show
                             against the one given (tiltcal.solve.pixel_aspect); estimated with --free-aspect
    target_warp              {coefficients_mm, sigma_mm, chi2, estimated, extent_mm}: a planar board's bow
                             (tiltcal.solve.target_warp), null for a 2.5-D target; estimated when fitted
    target_points            {gauge, fixed ([point, axis] of the seven coordinates held), nominal_mm (M x 3),
                             deviation_mm (M x 3, found minus nominal), sigma_mm (M x 3), rms_deviation_mm,
                             max_deviation_mm, chi2, dof, p_value, shown}: the target's points estimated with
                             --refine-target (tiltcal.solve.target_points), or null
    outlier_rejection        bool
    n_outliers, outliers     [{view (label), row (0-based data row), residual_px}]
    projection_uncertainty   {definition ("frame-aligned": mrcal's, points fixed in the targets' frames after the
                             aligning rotation of the camera frame),
                             definition_text, distance_mm (null: directions), u, v (grid axes), sigma_px (rows x
                             cols), max_px, median_px, at_centre_px} (tiltcal.solve.uncertainty)
    projection_uncertainty_camera_frame   the same keys, definition "camera-frame": a ray fixed in the lens
                             frame, the intrinsics alone (what rigs and hand-eye calibrations need)
    warnings                 [{code, message, parameters}]
    unidentifiable           the intrinsics the warnings name
    elapsed_s                wall time of the calibration (optional)

Non-finite numbers are written as ``null`` (strict JSON) and read back as NaN.

Reading (:meth:`CalibrationFile.load`) takes a regular file of at most ``MAX_FILE_BYTES`` (64 MiB; a
pipe or a device is refused unopened) and checks every key it reads (:meth:`CalibrationFile.from_dict`):
numbers finite (``null`` where the writer puts it), counts whole, a known lens ``model``, labels at most
``tiltcal.model.points.MAX_LABEL_CHARS`` characters, a view's ``rvec`` at most ``MAX_ROTATION_RAD`` (4 pi) long,
its ``tvec_mm`` and the centre of distortion within ``MAX_COORDINATE`` (1e9 mm or px). A bad file is one
line naming the file and the key (``views[2].rvec: ...``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from tiltcal.base.atomic import write_json
from tiltcal.base.errors import InputError, shorten
from tiltcal.base.files import read_json_document
from tiltcal.formats import json_values as jv
from tiltcal.model.camera import Intrinsics, Pose, to_opencv
from tiltcal.model.covariance import CameraCovariance
from tiltcal.model.parameters import DEFAULT_MODEL, LENS_PARAMETER_NAMES, LensModel, lens_model
from tiltcal.model.points import PointSet
from tiltcal.model.rotations import matrix_to_euler
from tiltcal.solve.target_points import moved_points
from tiltcal.solve.target_warp import fitted_board
from tiltcal.solve.uncertainty import DEFINITIONS, projection_uncertainty

if TYPE_CHECKING:
    from tiltcal.solve.pipeline import Calibration

__all__ = [
    "SCHEMA",
    "DISTORTION_NAMES",
    "ViewRecord",
    "OutlierRecord",
    "CodSearchRecord",
    "CalibrationFile",
    "length_unit",
    "opencv_flags",
    "without_views",
    "prior_record",
]

SCHEMA = "tiltcal-calibration/1"
MAX_FILE_BYTES = 64 << 20
MAX_ROTATION_RAD = 4 * math.pi
MAX_COORDINATE = 1e9
DISTORTION_NAMES = LENS_PARAMETER_NAMES[3:15]  # k1..k6, p1, p2, s1..s4: the keys of distortion_mm
_COD, _RADIAL, _DISTORTION = "center_of_distortion_px", "radial_mm", "distortion_mm"
# the document's key of each of LENS_PARAMETER_NAMES, for messages
_INTRINSIC_KEYS = (
    "focal_length_mm", _COD, _COD, _RADIAL, _RADIAL,
    *(f"{_DISTORTION}.{n}" for n in DISTORTION_NAMES[2:]), "tilt_deg.rho", "tilt_deg.sigma",
)
OPENCV_MODEL = "CALIB_TILTED_MODEL: k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tauX tauY"
_OPENCV_RADIAL_FLAGS = {
    "k1": ("CALIB_FIX_K2", "CALIB_FIX_K3"), "k2": ("CALIB_FIX_K3",), "k3": (), "rational": ("CALIB_RATIONAL_MODEL",)
}


def without_views(pts: PointSet, labels) -> tuple[PointSet, np.ndarray]:
    """The points of ``pts`` outside the views ``labels`` (views renumbered in order) and their rows in ``pts``.

    What ``calibrate --exclude-views`` calibrates; ``rows`` (0-based) renumbers a file of it as the CSV's
    (:meth:`CalibrationFile.on_rows`). Raises :class:`~tiltcal.base.errors.InputError` for a label not in ``pts``.
    """
    index = {v: i for i, v in enumerate(pts.view_ids)}
    for label in labels:
        if label not in index:
            raise InputError(f"no view {shorten(label)!r} in the points CSV")
    drop = [index[v] for v in labels]
    rows = np.flatnonzero(~np.isin(pts.view, drop))
    ids = [v for v in pts.view_ids if v not in set(labels)]
    renumber = np.full(len(pts.view_ids), -1)
    renumber[[index[v] for v in ids]] = np.arange(len(ids))
    return PointSet(tuple(ids), renumber[pts.view[rows]], pts.points_w[rows], pts.pixels[rows]), rows


def length_unit(pixel_size_mm) -> str:
    """``"px"`` for the unknown-pitch convention ``pixel_size_mm = (1, 1)`` (also ``(r, 1)``, ``r`` the pitch ratio
    ``--free-aspect`` found: within 0.5-2), else ``"mm"``."""
    sx, sy = (float(s) for s in pixel_size_mm)
    return "px" if sy == 1.0 and 0.5 < sx < 2.0 else "mm"


def opencv_flags(model: LensModel | str, free_aspect: bool = False) -> list[str]:
    """The ``cv2.calibrateCamera`` flags that fit the same model as ``model``, by name, in OpenCV's bit order.

    ``CALIB_FIX_ASPECT_RATIO`` (one focal length: ``fx / fy = sy / sx``, the ratio of the camera matrix
    given; not with ``free_aspect``, the ratio estimated), ``CALIB_ZERO_TANGENT_DIST`` without ``+tangential``,
    the radial part (``k1``: ``CALIB_FIX_K2, CALIB_FIX_K3``; ``k2``: ``CALIB_FIX_K3``; ``k3``: none;
    ``rational``: ``CALIB_RATIONAL_MODEL``), then
    ``CALIB_THIN_PRISM_MODEL`` for ``+prism`` and ``CALIB_TILTED_MODEL`` for ``+tilt``. OpenCV holds
    ``k4..k6`` without the rational flag, ``s1..s4`` without the prism flag and ``tauX, tauY`` without
    the tilted flag; the last three enlarge the coefficient vector it returns (at most the 14 of
    ``OPENCV_MODEL``). Combine them with ``functools.reduce(operator.or_, (getattr(cv2, f) for f in flags))``.
    """
    model = lens_model(model)
    flags = [] if free_aspect else ["CALIB_FIX_ASPECT_RATIO"]
    if not model.has("tangential"):
        flags.append("CALIB_ZERO_TANGENT_DIST")
    flags += _OPENCV_RADIAL_FLAGS[model.radial]
    if model.has("prism"):
        flags.append("CALIB_THIN_PRISM_MODEL")
    if model.has("tilt"):
        flags.append("CALIB_TILTED_MODEL")
    return flags


def _evidence_record(cal) -> dict | None:
    """The ``tilt_evidence`` of a calibration, its sentence about this calibration (``Calibration.verdict``)."""
    return None if cal.tilt_evidence is None else {**cal.tilt_evidence.record(), "sentence": cal.verdict}


def prior_record(prior) -> dict | None:
    """The ``tilt_prior`` of the document: a :class:`~tiltcal.solve.refine.GaussianPrior` on the tilt, in degrees.

    ``{rho_deg, sigma_deg, sd_deg, noise_px}``: the means of ``rho`` and ``sigma`` (``None`` for one the
    prior does not name), their sd (one number when they agree, else ``[rho, sigma]``), the pixel noise
    it is weighed against. None for no prior.
    """
    if prior is None:
        return None
    by_name = dict(zip(prior.names, zip(prior.mean, prior.sd)))
    other = [n for n in by_name if n not in ("rho", "sigma")]
    if other:
        raise ValueError(f"tilt_prior: a prior on {', '.join(other)}; the file records a prior on rho and sigma")
    mean = {n: float(np.degrees(by_name[n][0])) if n in by_name else None for n in ("rho", "sigma")}
    sd = [float(np.degrees(by_name[n][1])) for n in ("rho", "sigma") if n in by_name]
    return {
        "rho_deg": mean["rho"],
        "sigma_deg": mean["sigma"],
        "sd_deg": sd[0] if len(set(sd)) == 1 else sd,
        "noise_px": float(prior.noise_px),
    }


@dataclass(frozen=True)
class ViewRecord:
    """One view of the file: its label, point count, pose, RMS (inliers), initialisation, pose sigmas.

    ``pose_sigma`` is the one-sigma of ``(rvec, tvec_mm)`` (6,), NaN when not known (older files).
    ``worst_row`` is the 0-based data row of the view's point used with the largest residual norm,
    ``worst_residual_px`` that norm (None and NaN when not known: no point used, older files).
    """

    id: str
    n_points: int
    pose: Pose
    rms_px: float
    init: str = ""
    pose_sigma: tuple[float, ...] = (math.nan,) * 6
    worst_row: int | None = None
    worst_residual_px: float = math.nan


@dataclass(frozen=True)
class OutlierRecord:
    """A rejected point: its view's label, its 0-based data row in the input, its residual norm."""

    view: str
    row: int
    residual_px: float


@dataclass(frozen=True)
class CodSearchRecord:
    """How the centre search went: its criterion, result (px), final score and number of rounds."""

    method: str
    cod_px: tuple[float, float]
    score: float
    rounds: int


@dataclass(frozen=True)
class CalibrationFile:
    """Everything a calibration JSON holds, typed; angles in radians as in :class:`~tiltcal.model.camera.Intrinsics`.

    ``intrinsic_sigma`` is the (17,) one-sigma in ``LENS_PARAMETER_NAMES`` order, library units (rad for
    the tilt): 0 for a parameter held fixed or outside ``model``, NaN for one not known. ``model``
    (a :class:`~tiltcal.model.parameters.LensModel` or its name) is the lens model fitted; ``model_selection``,
    ``tilt_evidence`` and ``tilt_prior`` the document's JSON objects of those keys (or None).
    ``excluded_views`` are the labels of the CSV's views left out (:meth:`on_rows`).
    """

    method: str
    image_size: tuple[int, int]
    intrinsics: Intrinsics
    intrinsic_sigma: np.ndarray  # (17,) one-sigma in LENS_PARAMETER_NAMES order, library units (rad)
    rms_px: float
    n_points: int
    views: tuple[ViewRecord, ...]
    analytic: Intrinsics | None = None
    init: str = ""
    cod_search: CodSearchRecord | None = None
    iterations: int = 0
    converged: bool = True
    outlier_rejection: bool = False
    outliers: tuple[OutlierRecord, ...] = ()
    warnings: tuple[dict, ...] = ()
    projection_uncertainty: dict | None = field(default=None, compare=False)
    projection_uncertainty_camera_frame: dict | None = field(default=None, compare=False)
    elapsed_s: float | None = None
    model: LensModel = DEFAULT_MODEL
    model_selection: dict | None = None
    tilt_evidence: dict | None = None
    tilt_prior: dict | None = None
    excluded_views: tuple[str, ...] = ()
    view_noise: dict | None = None
    profile: dict | None = None
    camera_covariance: CameraCovariance | None = field(default=None, compare=False)
    pixel_aspect: dict | None = None
    target_warp: dict | None = None
    target_points: dict | None = None

    def __post_init__(self):
        sigma = np.asarray(self.intrinsic_sigma, float)
        if sigma.shape != (len(LENS_PARAMETER_NAMES),):
            raise ValueError(
                f"intrinsic_sigma: {sigma.shape} values, expected {len(LENS_PARAMETER_NAMES)} in LENS_PARAMETER_NAMES "
                "order (0 outside the model; LensModel.expand makes them of a model's)"
            )
        object.__setattr__(self, "intrinsic_sigma", sigma)
        object.__setattr__(self, "model", lens_model(self.model))

    # --- derived ---------------------------------------------------------------------------

    @property
    def poses(self) -> tuple[Pose, ...]:
        return tuple(v.pose for v in self.views)

    @property
    def view_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.views)

    @property
    def length_unit(self) -> str:
        return length_unit(self.intrinsics.pixel_size_mm)

    @property
    def aspect_estimated(self) -> bool:
        """Whether the calibration estimated the pixel pitch ratio (``--free-aspect``)."""
        return bool(self.pixel_aspect and self.pixel_aspect.get("estimated"))

    @property
    def target_fitted(self) -> bool:
        """Whether the calibration fitted the target itself (its deformation or its points), which no OpenCV file
        holds: its residuals are those of :meth:`fitted_points`."""
        return bool(self.target_points) or bool(self.target_warp and self.target_warp.get("estimated"))

    def fitted_points(self, points_w: np.ndarray) -> np.ndarray:
        """The target points the calibration fitted: ``points_w`` (N, 3) as given, the points it found
        (``target_points``: :func:`tiltcal.solve.target_points.moved_points`), or on the deformed target when it
        fitted one (``target_warp.estimated``: :func:`tiltcal.solve.target_warp.fitted_board`)."""
        if self.target_points:
            tp = self.target_points
            found = np.asarray(tp["nominal_mm"], float) + np.asarray(tp["deviation_mm"], float)
            return moved_points(points_w, tp["nominal_mm"], found)
        return fitted_board(self.target_warp, points_w)

    @property
    def uncertainty(self) -> dict[str, float]:
        """One-sigma of every intrinsic by name (``LENS_PARAMETER_NAMES``; rad for the tilt; 0 outside the model)."""
        return dict(zip(LENS_PARAMETER_NAMES, (float(s) for s in self.intrinsic_sigma)))

    @property
    def unidentifiable(self) -> list[str]:
        """The intrinsics the warnings name (pose parameters, ``rx[view]``..., left out)."""
        return sorted({p for w in self.warnings for p in w.get("parameters", []) if "[" not in p})

    # --- from a calibration -------------------------------------------------------------------

    @classmethod
    def from_calibration(
        cls, cal: Calibration, elapsed_s: float | None = None, uncertainty_distance_mm: float | None = None
    ) -> CalibrationFile:
        """The document of a :class:`~tiltcal.solve.pipeline.Calibration` (the projection-uncertainty maps included).

        ``uncertainty_distance_mm``: the map is of the points at that range along each ray (default: directions).
        """
        counts = np.bincount(cal.view_of_point, minlength=len(cal.poses))
        pose_sigma = cal.pose_sigma  # (V, 6), every view at once (a model spread included)
        res = cal.refinement.residuals_px
        worst = _worst_points(res, cal.view_of_point, cal.inliers, len(cal.poses))
        views = tuple(
            ViewRecord(str(vid), int(n), pose, float(rms), init, tuple(float(t) for t in sig), *w)
            for vid, n, pose, rms, init, sig, w in zip(
                cal.view_ids, counts, cal.poses, cal.view_rms_px, cal.view_init, pose_sigma, worst
            )
        )
        outliers = tuple(
            OutlierRecord(str(cal.view_ids[cal.view_of_point[i]]), int(i), float(np.hypot(*res[i])))
            for i in cal.outliers
        )
        cod = None
        if cal.cod_search is not None:
            cod = CodSearchRecord(
                cal.cod_method, cal.cod_search.cod_px, float(cal.cod_search.score), int(cal.cod_search.rounds)
            )
        model = lens_model(cal.model)
        return cls(
            method=cal.method,
            image_size=cal.image_size,
            intrinsics=cal.intrinsics,
            intrinsic_sigma=model.expand(np.asarray(cal.intrinsic_sigma, float), fill=0.0),
            rms_px=float(cal.rms_px),
            n_points=int(len(cal.view_of_point)),
            views=views,
            analytic=cal.analytic,
            init=cal.init,
            cod_search=cod,
            iterations=int(cal.refinement.iterations),
            converged=bool(cal.refinement.converged),
            outlier_rejection=cal.inliers is not None,
            outliers=outliers,
            warnings=tuple(cal.warnings),
            projection_uncertainty=cal.projection_uncertainty(uncertainty_distance_mm),
            projection_uncertainty_camera_frame=cal.projection_uncertainty_camera_frame(),
            elapsed_s=elapsed_s,
            model=model,
            model_selection=None if cal.model_selection is None else cal.model_selection.record(),
            tilt_evidence=_evidence_record(cal),
            tilt_prior=prior_record(cal.tilt_prior),
            view_noise=None if cal.view_noise is None else cal.view_noise.record(model.parameter_names),
            profile=None if cal.profile is None else cal.profile.record(),
            camera_covariance=_camera_covariance(cal),
            pixel_aspect=None if cal.pixel_aspect is None else cal.pixel_aspect.record(),
            target_warp=None if cal.target_warp is None else cal.target_warp.record(),
            target_points=None if cal.target_points is None else cal.target_points.record(),
        )

    def refitted(
        self, intrinsics: Intrinsics, poses, residuals_px: np.ndarray, view_of_point: np.ndarray,
        inliers: np.ndarray | None, covariance: CameraCovariance, iterations: int, converged: bool,
        uncertainty_distance_mm: float | None = None,
    ) -> CalibrationFile:
        """This file with another fit of the same points: its intrinsics, poses (one per view), residuals (N, 2) of
        every point (input order), the points used, and the joint covariance of intrinsics and poses (sigmas, the
        projection-uncertainty maps). The rest (model choice, evidence, warnings) stays: a rig's camera
        (:mod:`tiltcal.formats.rig_file`)."""
        model = self.model
        used = np.ones(len(view_of_point), bool) if inliers is None else np.asarray(inliers, bool)
        n = len(self.views)
        sq = np.bincount(view_of_point[used], np.sum(residuals_px[used] ** 2, axis=1), n)
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(sq / np.bincount(view_of_point[used], minlength=n))
        sigma = np.sqrt(np.diagonal(covariance.pose, axis1=1, axis2=2))
        worst = _worst_points(residuals_px, view_of_point, inliers, n)
        views = tuple(
            replace(v, pose=p, rms_px=float(r), pose_sigma=tuple(float(t) for t in s), worst_row=w[0],
                    worst_residual_px=w[1])
            for v, p, r, s, w in zip(self.views, poses, rms, sigma, worst)
        )
        outliers = tuple(replace(o, residual_px=float(np.hypot(*residuals_px[o.row]))) for o in self.outliers)
        names, k = model.parameter_names, covariance.intrinsic
        return replace(
            self,
            intrinsics=intrinsics,
            intrinsic_sigma=model.expand(np.sqrt(np.diag(k)), fill=0.0),
            rms_px=float(np.sqrt(np.mean(np.sum(residuals_px[used] ** 2, axis=1)))),
            views=views,
            outliers=outliers,
            iterations=int(iterations),
            converged=bool(converged),
            camera_covariance=covariance,
            projection_uncertainty=projection_uncertainty(
                intrinsics, k, self.image_size, names=names, poses=poses, camera_covariance=covariance,
                distance_mm=uncertainty_distance_mm,
            ),
            projection_uncertainty_camera_frame=projection_uncertainty(intrinsics, k, self.image_size, names=names),
        )

    # --- the JSON document ------------------------------------------------------------------

    def to_dict(self) -> dict:
        """The JSON document (see the module docstring); :meth:`from_dict` reads it back."""
        k, d = to_opencv(self.intrinsics)
        sig = self.intrinsic_sigma
        with np.errstate(over="ignore"):  # a sigma near the largest float: infinite, written as null
            three_sigma = 3.0 * sig
        doc = {
            "schema": SCHEMA,
            "method": self.method,
            "model": self.model.name,
            "image_size": [int(s) for s in self.image_size],
            "pixel_size_mm": [float(s) for s in self.intrinsics.pixel_size_mm],
            "length_unit": self.length_unit,
            **intrinsics_to_dict(self.intrinsics),
            "rms_px": float(self.rms_px),
            "n_points": int(self.n_points),
            "views": [
                {
                    "id": v.id,
                    "n_points": int(v.n_points),
                    "rvec": [float(t) for t in v.pose.rvec],
                    "tvec_mm": [float(t) for t in v.pose.tvec_mm],
                    "euler_deg": [float(t) for t in np.degrees(matrix_to_euler(v.pose.matrix))],
                    "rms_px": float(v.rms_px),
                    "init": v.init,
                    "rvec_sigma": [float(t) for t in v.pose_sigma[:3]],
                    "tvec_sigma_mm": [float(t) for t in v.pose_sigma[3:]],
                    "worst_point": None
                    if v.worst_row is None
                    else {"row": int(v.worst_row), "residual_px": float(v.worst_residual_px)},
                }
                for v in self.views
            ],
            "opencv": {
                "camera_matrix": k.tolist(),
                "dist_coeffs": d.tolist(),
                "image_size": [int(s) for s in self.image_size],
                "model": OPENCV_MODEL,
                "flags": opencv_flags(self.model, self.aspect_estimated),
            },
            "analytic": None if self.analytic is None else intrinsics_to_dict(self.analytic),
            "uncertainty": _values_to_dict(sig),
            "uncertainty_3sigma": _values_to_dict(three_sigma),
            "init": self.init,
            "cod_search": None
            if self.cod_search is None
            else {
                "method": self.cod_search.method,
                "cod_px": [float(c) for c in self.cod_search.cod_px],
                "score": float(self.cod_search.score),
                "rounds": int(self.cod_search.rounds),
            },
            "refinement": {"iterations": int(self.iterations), "converged": bool(self.converged)},
            "model_selection": self.model_selection,
            "tilt_evidence": self.tilt_evidence,
            "tilt_prior": self.tilt_prior,
            "view_noise": self.view_noise,
            "profile": self.profile,
            "pixel_aspect": self.pixel_aspect,
            "target_warp": self.target_warp,
            "target_points": self.target_points,
            "covariance": _covariance_record(self.camera_covariance),
            "outlier_rejection": bool(self.outlier_rejection),
            "n_outliers": len(self.outliers),
            "outliers": [
                {"view": o.view, "row": int(o.row), "residual_px": float(o.residual_px)} for o in self.outliers
            ],
            "projection_uncertainty": self.projection_uncertainty,
            "projection_uncertainty_camera_frame": self.projection_uncertainty_camera_frame,
            "warnings": [dict(w) for w in self.warnings],
            "unidentifiable": self.unidentifiable,
            "excluded_views": list(self.excluded_views),
        }
        if self.elapsed_s is not None:
            doc["elapsed_s"] = float(self.elapsed_s)
        return doc

    @classmethod
    def from_dict(cls, doc: dict) -> CalibrationFile:
        """Inverse of :meth:`to_dict`. Raises ``KeyError``, ``TypeError`` or ``ValueError`` on a bad document.

        The intrinsics, ``pixel_size_mm`` and ``image_size`` are required; every other key is optional
        (files of older versions lack some), but a key that is present must be well formed: numbers
        finite (``null``, read as NaN, where the writer puts it for an unknown value: a sigma, an
        RMS), counts whole, labels strings of at most ``MAX_LABEL_CHARS`` characters, and a view's
        ``rvec`` at most ``MAX_ROTATION_RAD`` long, its ``tvec_mm`` and the centre within
        ``MAX_COORDINATE``, the ``model`` a lens model, ``model_selection``, ``tilt_evidence`` and
        ``tilt_prior`` objects or null. Each message starts with the key path (``views[2].rvec: ...``).
        """
        doc = jv.json_object(doc, "the document")
        model = _model(doc.get("model", DEFAULT_MODEL.name), "model")
        intr = intrinsics_from_dict(doc, jv.pair(jv.member(doc, "pixel_size_mm"), float, "pixel_size_mm"))
        size = jv.pair(jv.member(doc, "image_size"), int, "image_size")
        unknown = np.flatnonzero(np.isnan(intr.vector(LENS_PARAMETER_NAMES)))
        if len(unknown):
            raise ValueError(f"{_INTRINSIC_KEYS[unknown[0]]}: null, expected a number")
        if not (intr.focal_length_mm > 0 and min(intr.pixel_size_mm) > 0 and min(size) > 0):
            raise ValueError("focal_length_mm, pixel_size_mm and image_size must be positive")
        if not (intr.focal_length_mm < 1e6 and max(intr.pixel_size_mm) < 1e6):
            raise ValueError("focal_length_mm and pixel_size_mm must be below 1e6 (mm, or px for an unknown pitch)")
        jv.within(intr.cod_px, MAX_COORDINATE, "center_of_distortion_px")
        views = tuple(_view(v, f"views[{i}]") for i, v in enumerate(jv.json_list(doc.get("views", []), "views")))
        outliers = jv.json_list(doc.get("outliers", []), "outliers")
        warnings = jv.json_list(doc.get("warnings", []), "warnings")
        cod = doc.get("cod_search")
        ref = jv.json_object(doc.get("refinement") or {}, "refinement")
        return cls(
            method=jv.text(doc.get("method", "grac"), "method"),
            image_size=size,
            intrinsics=intr,
            intrinsic_sigma=_sigmas(doc["uncertainty"], model)
            if doc.get("uncertainty")
            else model.expand(np.full(model.n_parameters, np.nan)),
            rms_px=jv.nonnegative(doc.get("rms_px"), "rms_px"),
            n_points=jv.count(doc["n_points"], "n_points") if "n_points" in doc else sum(v.n_points for v in views),
            views=views,
            analytic=intrinsics_from_dict(doc["analytic"], intr.pixel_size_mm, "analytic")
            if doc.get("analytic")
            else None,
            init=jv.text(doc.get("init", ""), "init"),
            cod_search=None if not cod else _cod_from_dict(cod),
            iterations=jv.count(ref.get("iterations", 0), "refinement.iterations"),
            converged=jv.flag(ref.get("converged", True), "refinement.converged"),
            outlier_rejection=jv.flag(doc.get("outlier_rejection", False), "outlier_rejection"),
            outliers=tuple(_outlier(o, f"outliers[{i}]") for i, o in enumerate(outliers)),
            warnings=tuple(_warning(w, f"warnings[{i}]") for i, w in enumerate(warnings)),
            projection_uncertainty=_uncertainty_map(doc.get("projection_uncertainty")),
            projection_uncertainty_camera_frame=_uncertainty_map(
                doc.get("projection_uncertainty_camera_frame"), "projection_uncertainty_camera_frame"
            ),
            elapsed_s=None if doc.get("elapsed_s") is None else jv.nonnegative(doc["elapsed_s"], "elapsed_s"),
            model=model,
            model_selection=_model_selection(doc.get("model_selection")),
            tilt_evidence=_tilt_evidence(doc.get("tilt_evidence")),
            tilt_prior=_tilt_prior(doc.get("tilt_prior")),
            view_noise=None if doc.get("view_noise") is None else dict(jv.json_object(doc["view_noise"], "view_noise")),
            profile=None if doc.get("profile") is None else dict(jv.json_object(doc["profile"], "profile")),
            pixel_aspect=None if doc.get("pixel_aspect") is None else dict(
                jv.json_object(doc["pixel_aspect"], "pixel_aspect")
            ),
            target_warp=_target_warp(doc.get("target_warp")),
            target_points=_target_points(doc.get("target_points")),
            excluded_views=tuple(
                jv.label(x, f"excluded_views[{i}]")
                for i, x in enumerate(jv.json_list(doc.get("excluded_views", []), "excluded_views"))
            ),
            camera_covariance=_covariance_from_dict(doc.get("covariance"), model, len(views)),
        )

    def on_rows(self, rows, excluded_views=()) -> CalibrationFile:
        """This file of a calibration of some rows of a points CSV, its rows renumbered as the CSV's.

        ``rows`` (the CSV's 0-based data row of each row calibrated, in order) renumbers the outliers
        and every view's worst point; ``excluded_views`` are the labels of the views left out.
        """
        rows = np.asarray(rows, int)
        outliers = tuple(replace(o, row=int(rows[o.row])) for o in self.outliers)
        views = tuple(v if v.worst_row is None else replace(v, worst_row=int(rows[v.worst_row])) for v in self.views)
        return replace(self, outliers=outliers, views=views, excluded_views=tuple(excluded_views))

    # --- files ------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> None:
        """Write the JSON atomically (a temporary file beside ``path``, renamed)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> CalibrationFile:
        """Read a calibration JSON. Raises :class:`~tiltcal.base.errors.InputError` naming the file and the reason.

        The file must be a regular file (a pipe or a device is refused before it is opened, so
        neither blocks) of at most ``MAX_FILE_BYTES``; its document is checked by :meth:`from_dict`.
        """
        return read_json_document(path, MAX_FILE_BYTES, "a calibration file", "tiltcal calibration", cls.from_dict)


def pose_vectors(doc: dict, key: str) -> tuple[list[float], list[float]]:
    """``(rvec, tvec_mm)`` of a pose object ``doc`` (a view's, a rig pose), checked: three numbers each, the rotation
    at most ``MAX_ROTATION_RAD``, the translation within ``MAX_COORDINATE``; ``ValueError`` naming ``key``."""
    rvec = jv.numbers(jv.member(doc, "rvec", key), 3, f"{key}.rvec")
    tvec = jv.numbers(jv.member(doc, "tvec_mm", key), 3, f"{key}.tvec_mm")
    if not math.hypot(*rvec) <= MAX_ROTATION_RAD:
        raise ValueError(f"{key}.rvec: expected a rotation of at most 4 pi rad, got {jv.shown(rvec)}")
    jv.within(tvec, MAX_COORDINATE, f"{key}.tvec_mm")
    return rvec, tvec


def _view(v, key: str) -> ViewRecord:
    v = jv.json_object(v, key)
    rvec, tvec = pose_vectors(v, key)
    return ViewRecord(
        jv.label(jv.member(v, "id", key), f"{key}.id"),
        jv.count(v.get("n_points", 0), f"{key}.n_points"),
        Pose.from_arrays(rvec, tvec),
        jv.nonnegative(v.get("rms_px"), f"{key}.rms_px"),
        jv.text(v.get("init", ""), f"{key}.init"),
        tuple(
            jv.nonnegative(x, f"{key}.{name}")
            for name in ("rvec_sigma", "tvec_sigma_mm")
            for x in jv.numbers(v.get(name, [None] * 3), 3, f"{key}.{name}")
        ),
        *_worst_point(v.get("worst_point"), f"{key}.worst_point"),
    )


def _camera_covariance(cal) -> CameraCovariance | None:
    """The blocks of a calibration's covariance, None when a parameter is left free (infinite variance)."""
    try:
        return CameraCovariance.from_calibration(cal)
    except (ValueError, np.linalg.LinAlgError):
        return None


def _covariance_record(cov: CameraCovariance | None) -> dict | None:
    if cov is None:
        return None
    return {
        "parameters": list(cov.names),
        "intrinsics": cov.intrinsic.tolist(),
        "pose_intrinsics": cov.cross.tolist(),
        "poses": cov.pose.tolist(),
        "model_spread": cov.spread.tolist(),
    }


def _covariance_from_dict(c, model: LensModel, n_views: int) -> CameraCovariance | None:
    if c is None:
        return None
    c = jv.json_object(c, "covariance")
    listed = jv.json_list(jv.member(c, "parameters", "covariance"), "covariance")
    names = tuple(jv.text(x, "covariance.parameters") for x in listed)
    if names != model.parameter_names:
        expected = list(model.parameter_names)
        raise ValueError(f"covariance.parameters: {jv.shown(list(names))}, expected the model's {expected}")
    blocks = {}
    for key in ("intrinsics", "pose_intrinsics", "poses", "model_spread"):
        if key == "model_spread" and c.get(key) is None:
            blocks[key] = None
            continue
        try:
            blocks[key] = np.array(jv.member(c, key, "covariance"), dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"covariance.{key}: expected an array of numbers") from None
    if len(blocks["poses"]) != n_views:
        raise ValueError(f"covariance.poses: {len(blocks['poses'])} poses for {n_views} views")
    try:
        return CameraCovariance(
            names, blocks["intrinsics"], blocks["pose_intrinsics"], blocks["poses"], blocks["model_spread"]
        )
    except ValueError as exc:  # named by the fields of CameraCovariance: the file's keys instead
        field_key = {"intrinsic": "intrinsics", "cross": "pose_intrinsics", "pose": "poses", "spread": "model_spread"}
        name, _, reason = str(exc).partition(":")
        raise ValueError(f"covariance.{field_key.get(name, name)}:{reason}") from None


def _worst_point(w, key: str) -> tuple[int | None, float]:
    """``(row, residual_px)`` of a view's ``worst_point`` (``(None, nan)`` for null or absent)."""
    if w is None:
        return None, math.nan
    w = jv.json_object(w, key)
    row = jv.count(jv.member(w, "row", key), f"{key}.row")
    return row, jv.nonnegative(jv.member(w, "residual_px", key), f"{key}.residual_px")


def _worst_points(res: np.ndarray, view: np.ndarray, inliers: np.ndarray | None, n_views: int) -> list[tuple]:
    """``(row, residual norm)`` of each view's point used with the largest residual (the first of equals).

    ``(None, nan)`` for a view without a point used. Sorted once, not a pass per view.
    """
    norm = np.hypot(res[:, 0], res[:, 1])
    used = np.flatnonzero(np.ones(len(norm), bool) if inliers is None else inliers)
    order = used[np.lexsort((-norm[used], view[used]))]  # by view, then residual descending (stable)
    out: list[tuple] = [(None, math.nan)] * n_views
    first = np.r_[True, view[order][1:] != view[order][:-1]] if len(order) else np.zeros(0, bool)
    for i in order[first]:
        out[int(view[i])] = (int(i), float(norm[i]))
    return out


def _outlier(o, key: str) -> OutlierRecord:
    o = jv.json_object(o, key)
    return OutlierRecord(
        jv.label(jv.member(o, "view", key), f"{key}.view"),
        jv.count(jv.member(o, "row", key), f"{key}.row"),
        jv.nonnegative(jv.member(o, "residual_px", key), f"{key}.residual_px"),
    )


def _warning(w, key: str) -> dict:
    """A warning ``{code, message, parameters}`` (parameters: names; optional), kept as it is."""
    w = jv.json_object(w, key)
    jv.text(jv.member(w, "code", key), f"{key}.code")
    jv.text(jv.member(w, "message", key), f"{key}.message")
    names = jv.json_list(w.get("parameters", []), f"{key}.parameters")
    for name in names:
        jv.text(name, f"{key}.parameters")
    return dict(w)


def _model(x, key: str) -> LensModel:
    try:
        return lens_model(jv.text(x, key))
    except ValueError as exc:
        raise ValueError(f"{key}: {exc}") from None


def _sigmas(doc, model: LensModel) -> np.ndarray:
    """The ``uncertainty`` block: (17,) one-sigma in ``LENS_PARAMETER_NAMES`` order, none negative.

    Without ``distortion_mm`` (older files) the sigmas of the model's coefficients beyond ``k1, k2``
    are not known (NaN), those outside the model 0.
    """
    sig, complete = _values_and_presence(doc, "uncertainty")
    if not complete:
        beyond = set(model.parameter_names) & set(DISTORTION_NAMES[2:])
        sig[[i for i, n in enumerate(LENS_PARAMETER_NAMES) if n in beyond]] = np.nan
    if np.any(sig < 0):
        raise ValueError("uncertainty: a negative sigma")
    return sig


def _optional_number(x, key: str) -> None:
    """A number or ``null`` (checked only)."""
    if x is not None:
        jv.number(x, key)


def _model_selection(ms) -> dict | None:
    """The ``model_selection`` object (or null), with what the report reads checked; kept as it is."""
    if ms is None:
        return None
    key = "model_selection"
    ms = jv.json_object(ms, key)
    if "chosen" in ms:
        _model(ms["chosen"], f"{key}.chosen")
    for name in ("criterion", "radial_choice"):
        if name in ms:
            jv.text(ms[name], f"{key}.{name}")
    for i, c in enumerate(jv.json_list(ms.get("candidates", []), f"{key}.candidates")):
        at = f"{key}.candidates[{i}]"
        c = jv.json_object(c, at)
        _model(jv.member(c, "model", at), f"{at}.model")
        jv.count(jv.member(c, "n_parameters", at), f"{at}.n_parameters")
        for name in ("rms_px", "cv_rms_px", "bic"):
            _optional_number(c.get(name), f"{at}.{name}")
        jv.flag(c.get("chosen", False), f"{at}.chosen")
    return dict(ms)


def _tilt_evidence(te) -> dict | None:
    """The ``tilt_evidence`` object (or null), its ``verdict`` and ``sentence`` strings where present."""
    if te is None:
        return None
    te = jv.json_object(te, "tilt_evidence")
    for name in ("verdict", "sentence"):
        if name in te:
            jv.text(te[name], f"tilt_evidence.{name}")
    return dict(te)


def _target_warp(tw) -> dict | None:
    """The ``target_warp`` object (or null), what :meth:`CalibrationFile.fitted_points` reads of it checked: the bow's
    two coefficients and the extent's four values, finite; the flags true or false; the stretch and the depth scale
    numbers, and the depth range two when the depth scale is fitted (a file of 0.3 without the later keys: a bow);
    the board's frame, when given, a rotation and an origin."""
    if tw is None:
        return None
    key = "target_warp"
    tw = dict(jv.json_object(tw, key))
    for name, n in (("coefficients_mm", 2), ("extent_mm", 4)):
        values = jv.numbers(jv.member(tw, name, key), n, f"{key}.{name}")
        jv.within(values, MAX_COORDINATE, f"{key}.{name}")
    x0, x1, y0, y1 = tw["extent_mm"]
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"{key}.extent_mm: [x_min, x_max, y_min, y_max] with x_min < x_max and y_min < y_max")
    for name in ("estimated", "bow_estimated", "stretch_estimated", "depth_scale_estimated"):
        if name in tw:
            jv.flag(tw[name], f"{key}.{name}")
    for name in ("stretch", "depth_scale"):
        if name in tw:
            jv.within([jv.number(tw[name], f"{key}.{name}")], MAX_COORDINATE, f"{key}.{name}")
    if tw.get("depth_scale_estimated") or tw.get("depth_range_mm") is not None:
        jv.within(jv.numbers(jv.member(tw, "depth_range_mm", key), 2, f"{key}.depth_range_mm"), MAX_COORDINATE,
                  f"{key}.depth_range_mm")
    if tw.get("board_frame") is not None:  # a board declared in another plane than Z = const
        frame = jv.json_object(tw["board_frame"], f"{key}.board_frame")
        rows = jv.json_list(jv.member(frame, "rotation", f"{key}.board_frame"), f"{key}.board_frame.rotation")
        rotation = np.array([jv.numbers(r, 3, f"{key}.board_frame.rotation[{i}]") for i, r in enumerate(rows)])
        if (rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
                or np.linalg.det(rotation) <= 0):
            raise ValueError(f"{key}.board_frame.rotation: not a rotation (3 orthonormal rows, determinant +1)")
        jv.within(jv.numbers(jv.member(frame, "origin_mm", f"{key}.board_frame"), 3, f"{key}.board_frame.origin_mm"),
                  MAX_COORDINATE, f"{key}.board_frame.origin_mm")
    return tw


def _target_points(tp) -> dict | None:
    """The ``target_points`` object (or null): its nominal points and deviations, M x 3 finite numbers each."""
    if tp is None:
        return None
    key = "target_points"
    tp = dict(jv.json_object(tp, key))
    rows = {}
    for name in ("nominal_mm", "deviation_mm"):
        values = jv.json_list(jv.member(tp, name, key), f"{key}.{name}")
        rows[name] = [jv.numbers(v, 3, f"{key}.{name}[{i}]") for i, v in enumerate(values)]
        jv.within([x for v in rows[name] for x in v], MAX_COORDINATE, f"{key}.{name}")
    m = len(rows["nominal_mm"])
    if m != len(rows["deviation_mm"]):
        raise ValueError(f"{key}: {m} nominal points but {len(rows['deviation_mm'])} deviations")
    sigma = jv.json_list(tp.get("sigma_mm", [[0.0] * 3] * m), f"{key}.sigma_mm")
    if len(sigma) != m:
        raise ValueError(f"{key}.sigma_mm: {len(sigma)} rows for {m} points")
    rows["sigma_mm"] = [[jv.nonnegative(x, f"{key}.sigma_mm[{i}]") for x in jv.numbers(v, 3, f"{key}.sigma_mm[{i}]")]
                        for i, v in enumerate(sigma)]
    for i, f in enumerate(jv.json_list(tp.get("fixed", []), f"{key}.fixed")):
        point, axis = jv.pair(f, int, f"{key}.fixed[{i}]")
        if not (0 <= point < m and 0 <= axis < 3):
            raise ValueError(f"{key}.fixed[{i}]: expected [point < {m}, axis < 3], got {jv.shown(f)}")
    for name in ("rms_deviation_mm", "max_deviation_mm", "chi2", "p_value"):
        rows[name] = jv.nonnegative(jv.member(tp, name, key), f"{key}.{name}")
    rows["dof"] = jv.count(jv.member(tp, "dof", key), f"{key}.dof")
    rows["shown"] = jv.flag(tp.get("shown", False), f"{key}.shown")
    return {**tp, **rows}


def _tilt_prior(tp) -> dict | None:
    """The ``tilt_prior`` object (or null): its means and ``noise_px`` numbers, ``sd_deg`` one or two."""
    if tp is None:
        return None
    key = "tilt_prior"
    tp = jv.json_object(tp, key)
    for name in ("rho_deg", "sigma_deg"):
        _optional_number(tp.get(name), f"{key}.{name}")
    if "noise_px" in tp:
        jv.nonnegative(tp["noise_px"], f"{key}.noise_px")
    sd = tp.get("sd_deg")
    for x in sd if isinstance(sd, list) and len(sd) in (1, 2) else [sd]:
        jv.nonnegative(x, f"{key}.sd_deg")
    return dict(tp)


def _uncertainty_map(pu, key: str = "projection_uncertainty") -> dict | None:
    """A projection-uncertainty block, checked: grid axes, a rows x cols grid of numbers or nulls, its definition.

    A file without ``definition`` (before 0.3) holds the camera-frame map.
    """
    if pu is None:
        return None
    pu = jv.json_object(pu, key)
    definition = pu.get("definition", "camera-frame")
    if not isinstance(definition, str) or definition not in DEFINITIONS:
        raise ValueError(f"{key}.definition: {shorten(str(definition))!r}, expected one of {', '.join(DEFINITIONS)}")
    if pu.get("distance_mm") is not None:
        jv.nonnegative(pu["distance_mm"], f"{key}.distance_mm")
    u, v, grid = jv.member(pu, "u", key), jv.member(pu, "v", key), jv.member(pu, "sigma_px", key)
    if not (isinstance(u, list) and isinstance(v, list) and isinstance(grid, list) and len(u) >= 2 and len(v) >= 2):
        raise ValueError(f"{key}: u, v and sigma_px must be lists (a grid of at least 2 x 2)")
    jv.numbers(u, len(u), f"{key}.u")
    jv.numbers(v, len(v), f"{key}.v")
    if len(grid) != len(v) or any(not isinstance(row, list) or len(row) != len(u) for row in grid):
        raise ValueError(f"{key}: sigma_px must be {len(v)} rows of {len(u)} values")
    for row in grid:
        jv.numbers(row, len(u), f"{key}.sigma_px")
        for x in row:
            jv.nonnegative(x, f"{key}.sigma_px")
    for name in ("max_px", "median_px", "at_centre_px"):
        jv.nonnegative(jv.member(pu, name, key), f"{key}.{name}")
    return pu


def _cod_from_dict(cod) -> CodSearchRecord:
    key = "cod_search"
    cod = jv.json_object(cod, key)
    cod_px = jv.pair(jv.member(cod, "cod_px", key), float, f"{key}.cod_px")
    jv.within(cod_px, MAX_COORDINATE, f"{key}.cod_px")
    return CodSearchRecord(
        jv.text(jv.member(cod, "method", key), f"{key}.method"),
        cod_px,
        jv.number(jv.member(cod, "score", key), f"{key}.score"),
        jv.count(jv.member(cod, "rounds", key), f"{key}.rounds"),
    )


# --- the intrinsic keys ---------------------------------------------------------------------------


def intrinsics_to_dict(intr: Intrinsics) -> dict:
    """The intrinsic keys of the document (degrees for the tilt; ``distortion_mm`` every coefficient)."""
    return {
        "focal_length_mm": float(intr.focal_length_mm),
        "center_of_distortion_px": [float(intr.cod_px[0]), float(intr.cod_px[1])],
        "radial_mm": [float(intr.k1), float(intr.k2)],
        "distortion_mm": {n: intr.value(n) for n in DISTORTION_NAMES},
        "tilt_deg": {"rho": float(np.degrees(intr.rho)), "sigma": float(np.degrees(intr.sigma))},
    }


def intrinsics_from_dict(doc: dict, pixel_size_mm, key: str = "") -> Intrinsics:
    """Inverse of :func:`intrinsics_to_dict`; ``key`` is where ``doc`` sits in the document, for messages."""
    return Intrinsics.from_vector(_values_from_dict(doc, key), pixel_size_mm, LENS_PARAMETER_NAMES)


def _values_to_dict(values: np.ndarray) -> dict:
    """Values in ``LENS_PARAMETER_NAMES`` order (library units) under the document's intrinsic keys."""
    v = np.asarray(values, float)
    return intrinsics_to_dict(Intrinsics.from_vector(v, (1.0, 1.0), LENS_PARAMETER_NAMES))


def _values_from_dict(doc: dict, key: str = "") -> np.ndarray:
    """Inverse of :func:`_values_to_dict`: (17,) in ``LENS_PARAMETER_NAMES`` order, radians for the tilt."""
    return _values_and_presence(doc, key)[0]


def _same_value(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def _values_and_presence(doc: dict, key: str = "") -> tuple[np.ndarray, bool]:
    """:func:`_values_from_dict`, and whether ``distortion_mm`` was there (without it: ``k3..s4`` are 0)."""
    doc = jv.json_object(doc, key or "the document")
    at = f"{key}." if key else ""
    cod, radial = jv.member(doc, "center_of_distortion_px", key), jv.member(doc, "radial_mm", key)
    tilt = jv.json_object(jv.member(doc, "tilt_deg", key), f"{at}tilt_deg")
    k1, k2 = jv.pair(radial, float, f"{at}radial_mm")
    coefficients = dict.fromkeys(DISTORTION_NAMES, 0.0)
    coefficients.update(k1=k1, k2=k2)
    present = doc.get(_DISTORTION) is not None
    if present:
        where = f"{at}{_DISTORTION}"
        block = jv.json_object(doc[_DISTORTION], where)
        for n in DISTORTION_NAMES:
            coefficients[n] = jv.number(jv.member(block, n, where), f"{where}.{n}")
        for i, n in enumerate(("k1", "k2")):
            if not _same_value(coefficients[n], (k1, k2)[i]):
                raise ValueError(f"{where}.{n}: {coefficients[n]!r} is not {at}radial_mm[{i}] ({(k1, k2)[i]!r})")
    values = {
        "lambda": jv.number(jv.member(doc, "focal_length_mm", key), f"{at}focal_length_mm"),
        **dict(zip(("u0", "v0"), jv.pair(cod, float, f"{at}center_of_distortion_px"))),
        **coefficients,
        "rho": np.radians(jv.number(jv.member(tilt, "rho", f"{at}tilt_deg"), f"{at}tilt_deg.rho")),
        "sigma": np.radians(jv.number(jv.member(tilt, "sigma", f"{at}tilt_deg"), f"{at}tilt_deg.sigma")),
    }
    return np.array([values[n] for n in LENS_PARAMETER_NAMES], float), present
