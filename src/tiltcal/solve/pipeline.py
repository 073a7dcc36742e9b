"""The calibration pipeline: centre search -> closed form per view -> joint refinement.

``method="grac"`` (default): the paper's pipeline, tilt estimated. ``method="rac"``: Tsai's
RAC with the Lenz-Tsai centre, the frontal model (tilt fixed at 0): the baseline.

Per view, the closed form gives up to two hypotheses with ``lambda > 0``; when Eq. 36 does not
settle it (``selection="reprojection"``), each gets the small nonlinear solve of
``(lambda, tz, k1, k2)`` with the rest fixed (docs/model.md section 3 step 5) and the lower reprojection
error wins; ``selection="radial-fit"`` keeps the paper's Eq. 36 choice. The views' chosen closed
forms are combined by the median of each intrinsic, then one small solve over all views (shared
``lambda, k1, k2``, every view's ``tz``) gives the ``analytic`` result, which initialises the
joint refinement of all intrinsics and every view's pose.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tiltcal.base.errors import CalibrationError, shorten
from tiltcal.base.threads import single_threaded_blas
from tiltcal.model.camera import Intrinsics, Pose
from tiltcal.model.covariance import CameraCovariance, mahalanobis
from tiltcal.model.parameters import (
    COD,
    DEFAULT_MODEL,
    LENS_PARAMETER_NAMES,
    MIN_VIEW_POINTS,
    TZ,
    LensModel,
    intrinsic_mask,
    lens_model,
)
from tiltcal.model.points import label_indices
from tiltcal.model.rotations import matrix_to_rodrigues, rodrigues, tilt_matrix
from tiltcal.solve.acceptance import (
    MAX_SYSTEMATIC_Z,
    MAX_TILT_DEG,
    MIN_COMMON_POSES,
    ROUNDING_PX,
    WARN_SYSTEMATIC_Z,
    check_pixels,
    check_result,
    common_pattern_p,
    systematic_warning,
    systematic_z,
    tilt_angle_deg,
)
from tiltcal.solve.cod import COD_METHODS, CodResult, search_cod
from tiltcal.solve.grac import ClosedForm, closed_form
from tiltcal.solve.identifiability import NEAR_SINGULAR, diagnose, radial_distortion_z, shows_no_distortion
from tiltcal.solve.mirror import fit_cost as _cost
from tiltcal.solve.mirror import mirror_ambiguity, mirror_fits, mirror_weight, nearest_minimum
from tiltcal.solve.model_selection import AUTO, Candidate, ModelSelection, held_out_errors, radial_models, select_radial
from tiltcal.solve.pixel_aspect import LINEAR_Z, PixelAspect, aspect_step, measure_aspect, with_sensitivity
from tiltcal.solve.profile import Profile, needs_profile, profile_widening
from tiltcal.solve.refine import GaussianPrior, Refinement, refine
from tiltcal.solve.robust import median, ransac_view, refit_inliers, robust_refine
from tiltcal.solve.target_points import TargetPoints, distinct_points, refine_target_points
from tiltcal.solve.target_warp import (
    TargetWarp,
    board_frame,
    depth_range,
    measure_warp,
    target_extent,
    with_warp_sensitivity,
)
from tiltcal.solve.tilt_evidence import ALPHA, TiltEvidence, evidence_models, f_test, noise_variance, tilt_evidence
from tiltcal.solve.uncertainty import projection_uncertainty
from tiltcal.solve.view_noise import (
    MIN_CLUSTER_VIEWS,
    ViewNoise,
    chi2_tail,
    same_pose_groups,
    smooth_field,
    view_noise,
)
from tiltcal.solve.views import ViewGeometry, view_geometry, view_rows
from tiltcal.solve.zhang import homographies, planar_init, plane_coordinates

__all__ = [
    "Calibration",
    "calibrate",
    "solve_view",
    "select_hypothesis",
    "small_solve",
    "METHODS",
    "SELECTIONS",
    "CalibrationError",
    "CalibrationOptions",
    "view_rows",
    "distinct_rows",
]

METHODS = ("grac", "rac")
SELECTIONS = ("reprojection", "radial-fit")
RADIAL_FIT_MARGIN = 1.5
TILTED_START_DEG = 10.0  # an implied tilt from which planar captures also try the tilted start (_planar_start)
MIN_OUTLIER_SIGMA = 3.0
MAX_COORDINATE_MM = 1e12  # a target point farther than this (a billion km) is no calibration target in mm
# the model whose residuals decide the outliers before the model is chosen: flexible enough that the edge of a
# real lens is not model error (23 of OpenCV's 648 sample corners went with k2+tilt), then decided again
SCREEN_MODEL = "k3+tangential"
ASPECT_MODEL = "k3+tilt"  # the pitch ratio's check (_pixel_aspect)
FLAT = TargetWarp(np.zeros(2), np.zeros((2, 2)), (0.0, 1.0, 0.0, 1.0))  # board_warp: held flat, not fitted
MIN_ASPECT_POSES = MIN_CLUSTER_VIEWS  # fewer: errors correlated within views fit a ratio, unsized (_pixel_aspect)
MAX_ASPECT_ROUNDS = 4  # free_aspect: calibrations at the ratio measured, until it agrees with the one used
# the candidates' fits stop at a cost within ~0.001 residual variances of their minimum: the tests and the
# held-out errors compare costs to ~0.1 variance; the final fit runs to the default 1e-6
CANDIDATE_FTOL = 1e-3


@dataclass(frozen=True)
class CalibrationOptions:
    """The choices of :func:`calibrate` beyond the data, as one value (``batch`` ships it to workers).

    Its defaults are :func:`calibrate`'s and the command line's (:data:`DEFAULTS`).
    """
    method: str = "grac"
    cod_method: str = "residual"
    selection: str = "reprojection"
    outlier_rejection: bool = True
    outlier_sigma: float = 5.0
    max_tilt_deg: float = MAX_TILT_DEG
    model: str = AUTO
    tilt_prior: tuple[float, float, float] | None = None
    tilt_evidence: bool = True
    free_aspect: bool = False
    target_warp: bool = True
    refine_target: bool = False


DEFAULTS = CalibrationOptions()

@dataclass(frozen=True)
class Calibration:
    """A complete calibration, as :func:`calibrate` returns it.

    Angles are radians (``intrinsics.rho``, ``intrinsics.sigma``); the files and tables use
    degrees. :meth:`save` writes the calibration JSON (:mod:`tiltcal.formats.calibration_file`).

    Attributes
    ----------
    method : ``"grac"`` or ``"rac"``.
    image_size : ``(width, height)``, px.
    intrinsics : the refined :class:`~tiltcal.model.camera.Intrinsics`.
    poses : one :class:`~tiltcal.model.camera.Pose` per view, in ``view_ids`` order.
    analytic : the closed-form intrinsics before the refinement (``analytic_poses`` their poses).
    refinement : the final least-squares pass (covariance, residuals of every point, iterations).
    cod_search : the centre search, None when every view is planar (no closed form ran).
    cod_method : the centre criterion that ran (``"residual"`` for ``rac``, whatever was asked).
    view_rms_px : (V,) RMS of each view over its inliers.
    view_init : per view ``"grac-closed-form"``, ``"rac-closed-form"`` or ``"zhang-homography"``.
    inliers : (N,) bool, the points the final fit used (None: outlier rejection was off).
    view_of_point : (N,) view index (into ``view_ids``) of every input point.
    view_ids : the view labels, in order of first appearance.
    warnings : what the data cannot determine (:func:`tiltcal.solve.identifiability.diagnose`).
    model : the lens model of ``refinement`` (:class:`~tiltcal.model.parameters.LensModel`).
    model_selection : how ``model="auto"`` chose it (:class:`~tiltcal.solve.model_selection.ModelSelection`),
        None for a model asked by name.
    tilt_evidence : the nested-model tests of tilt against decentering
        (:class:`~tiltcal.solve.tilt_evidence.TiltEvidence`), None for ``method="rac"``.
    tilt_prior : the prior on the tilt the refinement used (:class:`~tiltcal.solve.refine.GaussianPrior`), or None.
    view_noise : each view's noise, whether they differ, and the cluster-robust widening of the
        intrinsics' sigmas (:class:`~tiltcal.solve.view_noise.ViewNoise`).
    profile : where tilt and decentering are both in the model, the profile of the tilt and the widening it
        gives (:class:`~tiltcal.solve.profile.Profile`); else None.
    bias : (C, C), the covariance of a term dropped on ambiguous evidence
        (:meth:`~tiltcal.solve.tilt_evidence.TiltEvidence.ambiguous`), added to every sigma; else None.
    pixel_aspect : the pitch ratio the data show against the one given
        (:class:`~tiltcal.solve.pixel_aspect.PixelAspect`); estimated with ``free_aspect``, its variance then
        carried into every sigma.
    target_warp : the target's deformation (:class:`~tiltcal.solve.target_warp.TargetWarp`: a planar board's bow
        and stretch, a 2.5-D target's stretch and depth scale): fitted (``estimated``, the parts the data show,
        their covariance in every sigma), else the check; measured, not fitted, with ``target_warp=False`` or
        ``refine_target``; None for a target with no extent in x or y.
    mirror : the tilt's other minimum, a mirror image within the noise (:func:`~tiltcal.solve.mirror.mirror_ambiguity`:
        the tilt's direction is undetermined, and ``bias`` covers both), or None.
    target_points : the target's points estimated with the camera (``refine_target``,
        :class:`~tiltcal.solve.target_points.TargetPoints`; the refinement is of them), or None.
    """

    method: str
    image_size: tuple[int, int]
    intrinsics: Intrinsics
    poses: tuple[Pose, ...]
    analytic: Intrinsics
    refinement: Refinement
    cod_search: CodResult | None
    view_rms_px: np.ndarray
    analytic_poses: tuple[Pose, ...]
    view_init: tuple[str, ...]
    inliers: np.ndarray | None
    view_of_point: np.ndarray
    view_ids: tuple[str, ...]
    cod_method: str = "residual"
    warnings: tuple[dict, ...] = ()
    model: LensModel = DEFAULT_MODEL
    model_selection: object | None = None
    tilt_evidence: object | None = None
    tilt_prior: object | None = None
    view_noise: ViewNoise | None = None
    profile: Profile | None = None
    bias: np.ndarray | None = None
    pixel_aspect: PixelAspect | None = None
    mirror: Refinement | None = None
    target_warp: TargetWarp | None = None
    target_points: TargetPoints | None = None

    @property
    def outliers(self) -> np.ndarray:
        """Indices (input order) of the points rejected as outliers."""
        return np.zeros(0, int) if self.inliers is None else np.flatnonzero(~self.inliers)

    @property
    def init(self) -> str:
        """The initialisation that ran: one of ``view_init``'s values, or ``"mixed"``."""
        kinds = sorted(set(self.view_init))
        return kinds[0] if len(kinds) == 1 else "mixed"

    @property
    def rms_px(self) -> float:
        return self.refinement.rms_px

    @property
    def intrinsic_covariance(self) -> np.ndarray:
        """Covariance of ``model.parameter_names`` (C, C): the refinement's, widened where the views' scatter says so
        (``view_noise.inflation``) and where the tilt's profile does (``profile``), plus ``bias`` and the share of
        an estimated pixel aspect and board warp (``pixel_aspect.extra``, ``target_warp.extra``)."""
        cov = self.refinement.intrinsic_covariance
        if self.view_noise is not None:
            cov = self.view_noise.widen(cov)
        if self.profile is not None:
            cov = cov + self.profile.extra
        return cov + self.nuisance_extra() if self.bias is None else cov + self.nuisance_extra() + self.bias

    def nuisance_extra(self) -> np.ndarray | float:
        """What an estimated pixel aspect, board warp and target points add to the intrinsics' covariance (C, C),
        or 0."""
        parts = (self.pixel_aspect, self.target_warp, self.target_points)
        extra = [x.extra for x in parts if x is not None and x.extra is not None]
        return sum(extra) if extra else 0.0

    @property
    def intrinsic_sigma(self) -> np.ndarray:
        """One-sigma of ``model.parameter_names`` (0 for a parameter held fixed), an array (C,)."""
        return np.sqrt(np.diag(self.intrinsic_covariance))

    @property
    def verdict(self) -> str | None:
        """The tilt evidence in one sentence about this calibration (what the CLI prints), or None.

        For a model asked by name, or a fit with a tilt prior, the evidence describes the data alone: the
        sentence then says which model the data would choose.
        """
        ev = self.tilt_evidence
        if ev is None:
            return None
        if ev.model == self.model and self.tilt_prior is None:
            return ev.sentence
        if ev.model == self.model:  # the prior's model is the data's: what the data say without it
            return f"without the tilt prior, {ev.finding}"
        prior = " and without the tilt prior" if self.tilt_prior is not None else ""
        return f"the data alone{prior} would choose {ev.model.name}, not {self.model.name}: {ev.finding}"

    def errors(self, truth: Intrinsics) -> np.ndarray:
        """Estimate minus ``truth`` for each of ``model.parameter_names`` (C,), as ``intrinsic_sigma`` (simulations)."""
        names = self.model.parameter_names
        return self.intrinsics.vector(names) - truth.vector(names)

    @property
    def determined(self) -> bool:
        """Every sigma finite: the data determine every estimated intrinsic and every pose (the gate refuses a fit
        that is not; a pose left free made the camera's joint covariance fail with a traceback)."""
        return bool(np.all(np.isfinite(self.intrinsic_covariance)) and np.all(np.isfinite(self.refinement.pose_sigma)))

    @property
    def camera_covariance(self) -> CameraCovariance:
        """The joint covariance of the intrinsics (:attr:`intrinsic_covariance`) and the poses following them."""
        return CameraCovariance.from_calibration(self)

    @property
    def fit_camera_covariance(self) -> CameraCovariance:
        """The joint covariance of the one fit: the refinement's, widened for the views' scatter (``view_noise``),
        without ``profile`` and ``bias`` (with an estimated pixel aspect's and board warp's share). The projection
        uncertainty's: those two widen along the tilt-decentering valley, where the cost (the projection's misfit)
        is flat, and carried linearly into the projection they move it where it does not move (1.5-1.7 times the
        actual error on the panel's planar captures)."""
        cov = self.refinement.intrinsic_covariance
        cov = cov if self.view_noise is None else self.view_noise.widen(cov)
        cov = cov + self.nuisance_extra()
        names, ls = self.model.parameter_names, self.refinement.parameter_covariance
        extra = None if self.view_noise is None else self.view_noise.pose_extra  # the poses' share of smooth errors
        return CameraCovariance.from_parameter_covariance(names, ls, cov, pose_extra=extra)

    @property
    def pose_sigma(self) -> np.ndarray:
        """One-sigma of every pose, (V, 6) in ``POSE_NAMES`` order (rad, mm), following :attr:`intrinsic_covariance`."""
        if not self.determined:  # only with acceptance=False: the least-squares poses', NaN where undetermined
            return self.refinement.pose_sigma
        return np.sqrt(np.diagonal(self.camera_covariance.pose, axis1=1, axis2=2))

    def projection_uncertainty(self, distance_mm: float | None = None, grid=(17, 13)) -> dict:
        """The ``"frame-aligned"`` projection-uncertainty map (:mod:`tiltcal.solve.uncertainty`), px.

        Of directions, or of the points at ``distance_mm`` along each pixel's ray; from :attr:`fit_camera_covariance`.
        Not :attr:`determined` (only with ``acceptance=False``): the camera-frame map, NaN where undetermined.
        """
        if not self.determined:
            return self.projection_uncertainty_camera_frame(grid)
        return projection_uncertainty(
            self.intrinsics, self.intrinsic_covariance, self.image_size, grid, self.model.parameter_names, self.poses,
            self.fit_camera_covariance, distance_mm,
        )

    def projection_uncertainty_camera_frame(self, grid=(17, 13)) -> dict:
        """The ``"camera-frame"`` map: a ray fixed in the lens frame, the intrinsics' covariance alone."""
        return projection_uncertainty(
            self.intrinsics, self.intrinsic_covariance, self.image_size, grid, self.model.parameter_names
        )

    @property
    def uncertainty(self) -> dict[str, float]:
        """One-sigma of each of the model's intrinsics by name: ``{"lambda": mm, "u0": px, ..., "sigma": rad}``."""
        return dict(zip(self.model.parameter_names, (float(s) for s in self.intrinsic_sigma)))


def _thin(view: np.ndarray, max_points: int) -> np.ndarray:
    """Indices of at most ``max_points`` points of every view, spread over the view.

    Deterministic: the points whose golden-ratio sequence ``frac(i * 0.618...)`` is smallest, a
    subset that never aligns with the rows of a grid as a stride could.
    """
    keep = []
    for idx in view_rows(view, int(view.max()) + 1):
        if len(idx) > max_points:
            idx = np.sort(idx[np.argsort((np.arange(len(idx)) * 0.6180339887498949) % 1.0)[:max_points]])
        keep.append(idx)
    return np.concatenate(keep)


def small_solve(
    points_w: np.ndarray,
    pixels: np.ndarray,
    view: np.ndarray,
    intrinsics: Intrinsics,
    poses,
    max_points: int = 400,
) -> Refinement:
    """``(lambda, k1, k2)`` shared and every view's ``tz``; the rest fixed (docs/model.md section 3 step 5).

    Only an initialiser of the full refinement, so each view is thinned to ``max_points`` points.
    """
    keep = _thin(np.asarray(view), max_points)
    free_pose = np.zeros((len(poses), 6), bool)
    free_pose[:, TZ] = True
    return refine(
        points_w[keep],
        pixels[keep],
        view[keep],
        intrinsics,
        poses,
        free_intrinsics=intrinsic_mask("lambda", "k1", "k2"),
        free_poses=free_pose,
        max_iterations=15,
    )


def select_hypothesis(
    points_w: np.ndarray, pixels: np.ndarray, cod_px, pixel_size_mm, tilted: bool = True, selection="reprojection"
) -> ClosedForm:
    """The closed form of one view for a known centre, with the hypothesis to keep.

    With ``selection="reprojection"`` every hypothesis with ``lambda > 0`` whose Eq. 36 residual is
    within ``RADIAL_FIT_MARGIN`` of the best gets the small solve and the lowest reprojection
    error wins; ``"radial-fit"`` keeps the Eq. 36 choice. Raises ``ValueError`` for a view the
    closed form cannot solve.
    """
    hyps = closed_form(points_w, pixels, cod_px, pixel_size_mm, tilted=tilted)
    if selection == "reprojection":  # Eq. 36 never chose wrong, its margin at least 1.24 (bench_selection.py)
        hyps = [h for h in hyps if h.radial_residual_mm <= RADIAL_FIT_MARGIN * hyps[0].radial_residual_mm]
    if selection == "radial-fit" or len(hyps) == 1:
        return hyps[0]
    one = np.zeros(len(points_w), int)
    rms = [small_solve(points_w, pixels, one, h.intrinsics, [h.pose]).rms_px for h in hyps]
    return hyps[int(np.argmin(np.where(np.isfinite(rms), rms, np.inf)))]


def solve_view(points_w: np.ndarray, pixels: np.ndarray, cod_px, pixel_size_mm, **choices) -> Refinement:
    """One view: :func:`select_hypothesis` (``choices``: its ``tilted``, ``selection``), then :func:`small_solve`."""
    h = select_hypothesis(points_w, pixels, cod_px, pixel_size_mm, **choices)
    return small_solve(points_w, pixels, np.zeros(len(points_w), int), h.intrinsics, [h.pose])


def calibrate(
    points_w: np.ndarray,
    pixels: np.ndarray,
    view: np.ndarray,
    pixel_size_mm: tuple[float, float],
    image_size: tuple[int, int],
    method: str = DEFAULTS.method,
    cod_method: str = DEFAULTS.cod_method,
    selection: str = DEFAULTS.selection,
    outlier_rejection: bool = DEFAULTS.outlier_rejection,
    outlier_sigma: float = DEFAULTS.outlier_sigma,
    view_ids=None,
    max_tilt_deg: float = DEFAULTS.max_tilt_deg,
    acceptance: bool = True,
    model: str = DEFAULTS.model,
    tilt_prior: tuple[float, float, float] | None = DEFAULTS.tilt_prior,
    tilt_evidence: bool = DEFAULTS.tilt_evidence,
    data_rows=None,
    free_aspect: bool = DEFAULTS.free_aspect,
    target_warp: bool = DEFAULTS.target_warp,
    refine_target: bool = DEFAULTS.refine_target,
) -> Calibration:
    """Calibrate from 3-D target points and their pixels; no initial guess.

    The pipeline (docs/model.md sections 3-6): the centre of distortion is searched, each 2.5-D
    view gets the (g)RAC closed form and each planar view Zhang's homography method, and a
    Levenberg-Marquardt refinement estimates every intrinsic and every pose; then the
    identifiability diagnosis (:func:`tiltcal.solve.identifiability.diagnose`) is stored as ``warnings``.
    A result is returned only when it passes the acceptance gate (:mod:`tiltcal.solve.acceptance`).

    Exact duplicate rows (same view, world point and pixel) are counted once: the fit, its sigmas
    and its residual statistics see each point once; the copies share their original's residual
    and inlier flag, and a ``duplicate-rows`` warning names them.

    Parameters
    ----------
    points_w : (N, 3) array
        World points, mm.
    pixels : (N, 2) array
        Measured pixels ``(u, v)``: column, row, origin at the centre of the top-left pixel.
    view : (N,) array
        The view of each point: integers ``0..V-1`` or any labels (numbered in the order of first
        appearance; ``Calibration.view_ids`` keeps them). Points of one view share a camera pose.
    pixel_size_mm : (sx, sy)
        Known pixel pitches, mm per pixel. ``(1, 1)`` for an unknown pitch: lengths then come out in px.
    image_size : (width, height)
        Pixels. Every pixel must lie in the image (``acceptance.PIXEL_MARGIN_PX`` of slack).
    method : ``"grac"`` (default; the tilt is estimated) or ``"rac"`` (frontal sensor, tilt fixed at 0).
    cod_method : ``"residual"`` (default) or ``"paper"``: the centre-of-distortion criterion
        (:mod:`tiltcal.solve.cod`); ``rac`` always uses ``"residual"`` (Lenz-Tsai).
    selection : ``"reprojection"`` (default) or ``"radial-fit"``: how a view's gRAC hypothesis is
        chosen (:func:`select_hypothesis`).
    outlier_rejection : bool
        Default True: the closed form runs on the consensus of random samples and the refinement
        is robust, then rejects points beyond ``outlier_sigma`` robust sigmas (:mod:`tiltcal.solve.robust`);
        ``Calibration.outliers`` lists them. False: plain least squares on every point (the gate
        then refuses data with outliers).
    outlier_sigma : float
        The rejection threshold in robust sigmas (default 5), at least 3: below, the rejection cuts
        into the Gaussian noise itself and the sigmas of what is left would be too small.
    view_ids : sequence of str, optional
        The labels of views ``0..V-1`` when ``view`` holds indices (as
        :func:`tiltcal.formats.points_csv.read_points_csv` returns them):
        ``calibrate(pts.points_w, pts.pixels, pts.view, ..., view_ids=pts.view_ids)``.
    max_tilt_deg : float
        The largest sensor tilt accepted (default 45 deg): a larger one raises ``CalibrationError``.
    model : str
        The lens model: ``"auto"`` (default) chooses it from the data (:mod:`tiltcal.solve.model_selection`),
        or a name of :func:`tiltcal.model.parameters.lens_model` such as ``"k2+tilt"`` (the paper's model),
        ``"k3+tangential+tilt"`` or ``"rational+tangential+prism+tilt"``. ``method="rac"`` takes only
        models without ``+tilt``. With ``method="grac"`` the tilt evidence (:mod:`tiltcal.solve.tilt_evidence`)
        is computed for either.
    tilt_prior : (rho, sigma, sd), degrees, optional
        A known tilt (a Scheimpflug adapter's angle): a Gaussian term ``N((rho, sigma), sd^2)`` in the
        final refinement (the model then has the tilt); the evidence is computed without it.
    tilt_evidence : bool
        Default True. False skips the evidence for a model asked by name (three fewer fits, as fast as the
        model alone: for timing against a tool that fits one model); ``"auto"`` always computes it.
    free_aspect : bool
        Default False: the pitch ratio ``sx / sy`` given is checked against the one the data show
        (:mod:`tiltcal.solve.pixel_aspect`), and a calibration it refutes (beyond 5 sigma: a pitch typed
        wrong, which a fit would take for a tilt and decentering) is refused. True: the ratio is estimated
        (as OpenCV's ``fx != fy``), the calibration runs at it (``intrinsics.pixel_size_mm[0]`` is then
        ``sy`` times the ratio found) and its variance enters every sigma.
    target_warp : bool
        Default True: a planar target's bow (mrcal's two-parameter warp), its stretch along x (a print's scale) and
        a 2.5-D target's depth scale (:mod:`tiltcal.solve.target_warp`) are each fitted when the data show them
        (``Calibration.target_warp``, ``target-warp``, ``target-stretch`` and ``target-depth`` warnings). False holds
        the target as declared (``tiltcal calibrate --flat-target``: to compare with a tool that does, such as
        OpenCV); a deformation the data show is then warned of.
    refine_target : bool
        Default False. True estimates every target point's position with the camera (as OpenCV's
        ``calibrateCameraRO``; :mod:`tiltcal.solve.target_points`: the gauge held by three points): for a print
        stretched, a plate whose holes wander. The calibration is then of the points found
        (``Calibration.target_points``, a ``target-points`` warning when they differ from the nominal ones beyond
        chance), their share in every sigma; the board's warp is not fitted besides (the points hold it).
    data_rows : array_like of int, optional
        (N,) the 0-based data row of each point in its file, default its position: the messages that
        name a data row then count the file's rows (``tiltcal calibrate --exclude-views`` calibrates
        some rows of a CSV).
    acceptance : bool
        Default True: the acceptance gate. False returns the fit however wrong: only for studies of
        a method's failure (the RAC baseline of ``tiltcal demo`` and Table I on a tilted sensor),
        never for a measurement; the input checks still run.

    Returns
    -------
    Calibration
        The refined intrinsics and poses with their covariance, the closed-form start, the
        outliers and the warnings; ``CalibrationFile.from_calibration(cal).save(path)`` writes the JSON
        (:mod:`tiltcal.formats.calibration_file`).

    Raises
    ------
    CalibrationError
        With a one-line reason naming the view label or the data row (numbered from 1 in input
        order), for input the method cannot use and for a result that fails the gate.
    """
    pw, pix, view, view_ids, rows = _checked_input(
        points_w, pixels, view, view_ids, pixel_size_mm, image_size, method, cod_method, selection, outlier_sigma,
        data_rows,
    )
    model, tilt_prior = _checked_model(model, tilt_prior, method)
    try:
        max_tilt_deg = float(max_tilt_deg)
    except (TypeError, ValueError):
        raise CalibrationError(f"max_tilt_deg must be a number, got {max_tilt_deg!r:.40}") from None
    if not 0 < max_tilt_deg <= 90:
        raise CalibrationError(f"max_tilt_deg {max_tilt_deg!r} must lie in (0, 90] degrees")
    if tilt_prior is not None and tilt_angle_deg(*np.radians(tilt_prior[:2])) >= max_tilt_deg:
        raise CalibrationError(
            f"the tilt prior ({tilt_prior[0]:g}, {tilt_prior[1]:g} deg) is beyond max_tilt_deg {max_tilt_deg:g}: "
            "raise the limit (--max-tilt-deg) if the sensor really is tilted that much"
        )
    image_size = (int(image_size[0]), int(image_size[1]))
    pixel_size_mm = (float(pixel_size_mm[0]), float(pixel_size_mm[1]))
    check_pixels(pix, view, view_ids, image_size, rows)
    kept, to_kept, repeats = _unique_rows(view, pw, pix, rows)
    repeats += repeated_points(view[kept], pw[kept], rows[kept], view_ids)
    with single_threaded_blas():
        try:
            args = (view_ids, pixel_size_mm, image_size, method, cod_method, selection, outlier_rejection,
                    outlier_sigma, model, tilt_prior, tilt_evidence, free_aspect)
            cal = _calibrate_points(
                pw[kept], pix[kept], view[kept], *args, None if target_warp and not refine_target else FLAT
            )
            if refine_target:
                cal = _with_target_points(cal, pw[kept], pix[kept], view[kept], args)
            if model == AUTO and _tilt_may_hide(cal, pix[kept]):  # the tilt free, which such errors can hide
                args = (*args[:8], cal.model.with_parts(tilt=True).name, *args[9:])
                cal = _calibrate_points(
                    pw[kept], pix[kept], view[kept], *args, None if target_warp and not refine_target else FLAT
                )
                if refine_target:
                    cal = _with_target_points(cal, pw[kept], pix[kept], view[kept], args)
        except np.linalg.LinAlgError as exc:
            raise CalibrationError(f"the data are degenerate ({exc})") from None
        aspect = cal.pixel_aspect
        if acceptance and aspect is not None and aspect.wrong and not aspect.estimated:
            raise CalibrationError(
                f"{aspect.sentence}: a fit at the given ratio takes it for a sensor tilt and decentering; check the "
                "pixel size, or estimate the ratio (--free-aspect, which takes the lens for one without decentering: "
                "a lens both tilted and decentered, which a wrong ratio mimics, is then wrong)"
            )
        diagnosis = diagnose(cal, pw[kept])
        used = np.ones(len(kept), bool) if cal.inliers is None else cal.inliers
        ref = cal.refinement
        z_sys = systematic_z(ref.residuals_px[used], pix[kept][used], view[kept][used], len(view_ids))
        if acceptance and cal.view_noise is not None and cal.view_noise.undetermined:
            worst = int(np.nanargmax(cal.view_noise.cluster_ratio))
            raise CalibrationError(
                f"the corner errors are correlated within views ({cal.model.parameter_names[worst]}'s scatter between "
                f"views is {cal.view_noise.cluster_ratio[worst]:.3g} times what independent errors give), and "
                f"{cal.view_noise.n_groups} distinct poses are too few to measure by how much the sigmas must widen: "
                "give 5 views or more"
            )
        common_p = None  # errors correlated within images, sigmas widened by enough poses: is any pattern common?
        noise, evidence = cal.view_noise, cal.tilt_evidence
        unlike = _not_correlated_errors(cal) if z_sys > MAX_SYSTEMATIC_Z else None
        if z_sys > MAX_SYSTEMATIC_Z and not unlike:
            groups = np.arange(len(view_ids)) if noise.groups is None else noise.groups
            rotations = rodrigues(np.array([pose.rvec for pose in ref.poses]))
            common_p = common_pattern_p(
                ref.residuals_px[used], pix[kept][used], pw[kept][used], rotations, view[kept][used], groups, image_size
            )
        if acceptance:
            check_result(
                ref.intrinsics, ref.poses, ref, pw[kept], view[kept], used, image_size, max_tilt_deg,
                diagnosis=diagnosis,
                systematic=z_sys,
                view_ids=view_ids,
                common_p=common_p,
                not_correlated=unlike,
            )
        lacking = None if evidence is None or model == AUTO else evidence.missing(cal.model)
        if acceptance and lacking:  # the model asked for is biased by what it lacks (TiltEvidence.missing)
            raise CalibrationError(
                f"the data show {lacking}, which the model asked for ({cal.model.name}) lacks: its principal point"
                f"{' and tilt' if cal.model.has('tilt') else ''} would be biased beyond the sigmas; ask for "
                f"{evidence.model.name} or auto"
            )
    widening = 1.0 if cal.view_noise is None else float(np.sqrt(np.nanmax(cal.view_noise.inflation)))
    held = ""
    if model == AUTO and cal.tilt_evidence is not None and not cal.tilt_evidence.model.has("tilt") and cal.model.has(
        "tilt"
    ):  # _tilt_may_hide refitted with the tilt free
        held = (f"; auto holds the sensor tilt free, which errors this correlated can hide (the tilt tests alone would "
                f"choose {cal.tilt_evidence.model.name}, which has none)")
    diagnosis += systematic_warning(z_sys, common_p, widening, held)
    if cal.pixel_aspect is not None:
        diagnosis += cal.pixel_aspect.warnings()
    if cal.mirror is not None:
        diagnosis += mirror_warning(cal)
    if cal.target_warp is not None:
        diagnosis += cal.target_warp.warnings()
    if cal.target_points is not None:
        diagnosis += cal.target_points.warnings()
    if cal.inliers is not None:
        diagnosis += wrong_target_points(pw[kept], view[kept], cal.inliers)
    if cal.view_noise is not None:
        diagnosis += cal.view_noise.warnings(cal.model.parameter_names, view_ids)
    if repeats:
        ref = replace(ref, residuals_px=ref.residuals_px[to_kept])
        inliers = None if cal.inliers is None else cal.inliers[to_kept]
        cal = replace(cal, refinement=ref, inliers=inliers, view_of_point=view)
    return replace(cal, warnings=tuple(repeats + diagnosis))


LACKING_P = 0.01  # a model lacking a term its evidence leans to at this level is not spared (below)


def _tilt_may_hide(cal: Calibration, pix: np.ndarray) -> bool:
    """``auto`` chose a model without the tilt (nor the prism), from a distortion that makes a tilt measurable, for
    residuals systematic beyond ``MAX_SYSTEMATIC_Z`` over ``MIN_COMMON_POSES`` distinct poses or more: errors
    correlated within images that strong leave the tilt's tests without power, and can hide a real one (the paper's
    tilted camera, 8-11 views at 3 times the noise with fields of 3 times that: verdict "neither", u0 18-32 sigma
    off in 11 of 16 captures, the tilt's robust p 0.07-0.4). The calibration is then redone with the tilt free,
    whose sigmas hold it (docs/judgment.md)."""
    ev, noise, ref = cal.tilt_evidence, cal.view_noise, cal.refinement
    if ev is None or ev.distortion_z is not None or noise is None or noise.n_groups < MIN_COMMON_POSES:
        return False
    if cal.model.has("tilt") or cal.model.has("prism"):
        return False
    used = np.ones(len(pix), bool) if cal.inliers is None else cal.inliers
    z = systematic_z(ref.residuals_px[used], pix[used], cal.view_of_point[used], len(noise.sigma_px))
    return bool(z > MAX_SYSTEMATIC_Z)


def _not_correlated_errors(cal: Calibration) -> str | None:
    """Why residuals systematic beyond ``MAX_SYSTEMATIC_Z`` cannot be taken for errors correlated within images and
    told from a common misfit by :func:`~tiltcal.solve.acceptance.common_pattern_p` (docs/judgment.md), or None.

    The sigmas must be widened by ``MIN_COMMON_POSES`` distinct poses or more; the tilt evidence computed; the model
    must hold the tilt (a frontal one's principal point is biased by any tilt the errors hide), lack nothing
    the evidence leans to at ``LACKING_P`` (under correlated errors the robust tests are weak: ``k2`` asked for a
    decentered lens, 11 2.5-D views, came back 4-10 sigma off at robust p 4e-4 to 3e-2; at 0.05 the errors
    themselves lean to decentering often enough to refuse good captures) and hold what the evidence's model holds
    (``k2+tilt`` asked for a decentered lens the evidence finds indistinguishable: 12 of 20 captures 4-6 sigma
    off); no pixel pitch ratio the data refute
    held as given (a pitch 0.3 % off: f 11-18 sigma off, the ratio 49-88 sigma from the one given, which the
    aspect check could not call the cause as the residuals stay systematic at any ratio); no deformation of the
    target that the data show held as declared (a stretched print held: 13-36 sigma off). Each of these misfits
    leaves residuals that differ little between views: the fit takes them up."""
    noise, evidence, aspect, warp = cal.view_noise, cal.tilt_evidence, cal.pixel_aspect, cal.target_warp
    if noise is None or noise.n_groups < max(MIN_COMMON_POSES, MIN_CLUSTER_VIEWS):
        n = 1 if noise is None else noise.n_groups
        return (f"{n} distinct poses are too few to tell them from a misfit common to every image "
                f"({MIN_COMMON_POSES} or more)")
    if evidence is None:
        why = ("the target's points estimated (--refine-target), whose fit computes no tilt evidence"
               if cal.target_points is not None else "without the tilt evidence (--no-tilt-evidence)")
        return f"{why}, a lens term the model lacks is not looked for"
    if not (cal.model.has("tilt") or cal.model.has("prism")) and evidence.distortion_z is None:
        return (f"{cal.model.name} fixes the sensor tilt at 0, and errors this correlated leave the data unable to "
                "rule a tilt out (it would bias the principal point): ask for the model with +tilt, or auto, which "
                "then holds it free")
    lacking = evidence.missing(cal.model, LACKING_P)
    if lacking:
        return f"the data lean to {lacking}, which {cal.model.name} lacks"
    held = [part for part in ("tilt", "tangential") if evidence.model.has(part) and not cal.model.has(part)]
    if held and evidence.distortion_z is None:
        what = " and ".join({"tilt": "a sensor tilt", "tangential": "decentering"}[p] for p in held)
        return (f"the tilt evidence ({evidence.verdict}) keeps {what}, which {cal.model.name} lacks and errors this "
                f"correlated cannot rule out; ask for {evidence.model.name} or auto")
    if aspect is not None and not aspect.estimated and not aspect.frontal and aspect.z > aspect.limit_z:
        return f"{aspect.sentence} (--free-aspect estimates it)"
    if warp is not None and warp.unfitted:
        return "the data show the target deformed (its target_warp), and it is held as declared"
    return None


def _checked_input(
    points_w, pixels, view, view_ids, pixel_size_mm, image_size, method, cod_method, selection, k, data_rows
):
    """The arrays of :func:`calibrate` (``view`` as indices) and the labels, or :class:`CalibrationError`."""
    for name, value, choices in (("method", method, METHODS), ("cod_method", cod_method, COD_METHODS),
                                 ("selection", selection, SELECTIONS)):
        if value not in choices:
            raise CalibrationError(f"unknown {name} {value!r}; choose from {', '.join(choices)}")
    try:
        pw = np.asarray(points_w, float)
        pix = np.asarray(pixels, float)
        sizes = np.asarray(pixel_size_mm, float), np.asarray(image_size, float)
        k = float(k)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"the inputs are not numbers: {exc}") from None
    if pw.ndim != 2 or pw.shape[1] != 3 or pix.shape != (len(pw), 2) or np.shape(view) != (len(pw),) or not len(pw):
        raise CalibrationError(
            f"points_w must be (N, 3), pixels (N, 2) and view (N,): got {pw.shape}, {pix.shape}, {np.shape(view)}"
        )
    rows = np.arange(len(pw)) if data_rows is None else np.asarray(data_rows)
    if rows.shape != (len(pw),) or rows.dtype.kind not in "iu":
        raise CalibrationError(f"data_rows must be (N,) integers, one per point: got {rows.shape} {rows.dtype}")
    bad = np.flatnonzero(~np.all(np.isfinite(np.column_stack([pw, pix])), axis=1))
    if len(bad):
        raise CalibrationError(
            f"data row {rows[bad[0]] + 1}: a coordinate is not a finite number ({len(bad)} such rows)"
        )
    huge = np.flatnonzero(np.abs(pw).max(axis=1) > MAX_COORDINATE_MM)  # their squares overflow: "all identical" once
    if len(huge):
        raise CalibrationError(
            f"data row {rows[huge[0]] + 1}: a target coordinate beyond {MAX_COORDINATE_MM:.0e} mm ({len(huge)} such "
            "rows): not millimetres of a calibration target"
        )
    if sizes[0].shape != (2,) or not np.all(np.isfinite(sizes[0]) & (sizes[0] > 0)):
        raise CalibrationError(f"pixel_size_mm must be two positive numbers, got {pixel_size_mm!r}")
    if sizes[1].shape != (2,) or not np.all((sizes[1] >= 1) & (sizes[1] < 2**31) & (sizes[1] == np.round(sizes[1]))):
        raise CalibrationError(f"image_size must be two positive integers, got {image_size!r}")
    if not (np.isfinite(k) and k >= MIN_OUTLIER_SIGMA):  # below 3 the rejection truncates the noise itself
        raise CalibrationError(f"outlier_sigma must be a number of at least {MIN_OUTLIER_SIGMA:g}, got {k!r}")
    try:
        view, labels = label_indices(view)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(str(exc)) from None
    if view_ids is None:
        view_ids = labels
    elif (
        not isinstance(view_ids, list | tuple | np.ndarray)
        or len(view_ids) != len(labels)
        or labels != tuple(map(str, range(len(labels))))
    ):
        raise CalibrationError(
            f"view_ids must name each of the {len(labels)} views 0..V-1 that view holds, got {view_ids!r:.60}"
        )
    view_ids = tuple(str(v) for v in view_ids)
    if len(set(view_ids)) != len(view_ids):
        raise CalibrationError("view_ids holds the same label twice")
    return pw, pix, view, view_ids, rows


def _checked_model(model, tilt_prior, method: str):
    """``(model name or AUTO, (rho, sigma, sd) floats or None)``, or :class:`CalibrationError`."""
    if model != AUTO:
        try:
            model = lens_model(model).name
        except ValueError as exc:
            raise CalibrationError(str(exc)) from None
        if method == "rac" and lens_model(model).has("tilt"):
            raise CalibrationError(f"method rac is the frontal model: model {model} has a tilt (drop +tilt)")
    if tilt_prior is None:
        return model, None
    if method == "rac":
        raise CalibrationError("a tilt prior needs method grac (rac is the frontal model)")
    try:
        rho, sigma, sd = (float(x) for x in tilt_prior)
    except (TypeError, ValueError):
        raise CalibrationError(
            f"tilt_prior must be three numbers (rho, sigma, sd in degrees), got {tilt_prior!r:.60}"
        ) from None
    if not (all(np.isfinite([rho, sigma, sd])) and abs(rho) < 90 and abs(sigma) < 90 and sd > 0):
        raise CalibrationError(f"tilt_prior ({rho:g}, {sigma:g}, {sd:g}): rho, sigma within (-90, 90) deg, sd > 0")
    return model, (rho, sigma, sd)


def distinct_rows(view, points_w, pixels) -> tuple[np.ndarray, np.ndarray]:
    """The rows a calibration fits: each distinct ``(view, X, Y, Z, u, v)`` once, in input order.

    Returns ``(kept, to_kept)``: the indices of the first occurrences (sorted) and, for every input
    row, the index into ``kept`` of the row it repeats (itself for a first occurrence).
    """
    key = np.column_stack([view, points_w, pixels])
    # sort by one number per row (equal rows give equal numbers), stable: equal rows keep their order
    h = key @ np.array([1.0, 0.7548776662, 0.5698402910, 0.4301597090, 0.3247179572, 0.2451223338])
    order = np.argsort(h, kind="stable")
    ordered = key[order]
    if np.any((h[order][1:] == h[order][:-1]) & np.any(ordered[1:] != ordered[:-1], axis=1)):
        order = np.lexsort(key.T[::-1])  # distinct rows share the number: sort by every column
        ordered = key[order]
    starts = np.r_[True, np.any(ordered[1:] != ordered[:-1], axis=1)]
    group = np.cumsum(starts) - 1  # of every sorted row
    first = order[starts]  # each group's first input row
    rank = np.empty(len(first), int)
    rank[np.argsort(first)] = np.arange(len(first))  # groups numbered in input order
    to_kept = np.empty(len(key), int)
    to_kept[order] = rank[group]
    return np.sort(first), to_kept


def _unique_rows(view, pw, pix, rows) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """:func:`distinct_rows` and the ``duplicate-rows`` warning (``[]`` when every row is distinct)."""
    kept, to_kept = distinct_rows(view, pw, pix)
    n_copies = len(to_kept) - len(kept)
    if not n_copies:
        return kept, to_kept, []
    copy = int(np.flatnonzero(kept[to_kept] != np.arange(len(to_kept)))[0])
    message = (
        f"{n_copies} rows repeat another row exactly "
        f"(e.g. data row {rows[copy] + 1} = data row {rows[kept[to_kept[copy]]] + 1}); "
        "each point is counted once"
    )
    return kept, to_kept, [{"code": "duplicate-rows", "message": message, "parameters": []}]


TWO_POSES_FRACTION = 0.25  # a view with this share of its target points twice (at other pixels) holds two images


WRONG_POINT_VIEWS = 3  # a target point rejected in this many of its views or more, and in ...
WRONG_POINT_FRACTION = 2 / 3  # ... this share of them: its declared position is the likelier error


def wrong_target_points(points_w: np.ndarray, view: np.ndarray, inliers: np.ndarray) -> list[dict]:
    """A ``target-point-outliers`` warning naming the target points rejected as outliers in most of the views that
    see them (``WRONG_POINT_VIEWS`` and ``WRONG_POINT_FRACTION``): a detection error is one view's, a target point
    declared wrong (a typo, a damaged board) is wrong in every view, and the outlier rejection alone hides it (a
    point typed 1 mm off in the 12 views of a capture: 12 rows rejected, nothing said)."""
    nominal, point = distinct_points(points_w)
    pairs, where = np.unique(np.column_stack([point, view]), axis=0, return_inverse=True)
    bad_pair = np.zeros(len(pairs), bool)
    np.logical_or.at(bad_pair, np.ravel(where), ~np.asarray(inliers, bool))
    seen = np.bincount(pairs[:, 0], minlength=len(nominal))
    rejected = np.bincount(pairs[:, 0], bad_pair.astype(int), minlength=len(nominal)).astype(int)
    wrong = np.flatnonzero((rejected >= WRONG_POINT_VIEWS) & (rejected >= WRONG_POINT_FRACTION * seen))
    if not len(wrong):
        return []
    named = "; ".join(f"({', '.join(f'{c:g}' for c in nominal[m])}): {rejected[m]} of {seen[m]} views"
                      for m in wrong[:5])
    more = f" and {len(wrong) - 5} more" if len(wrong) > 5 else ""
    message = (f"target point{'s' if len(wrong) > 1 else ''} rejected as outliers in most of the views that see "
               f"{'them' if len(wrong) > 1 else 'it'}, declared at {named}{more}: the declared position is likelier "
               "wrong than every detection (a typo, a damaged board); check the target's coordinates")
    return [{"code": "target-point-outliers", "message": message, "parameters": []}]


def repeated_points(view, points_w, rows, view_ids) -> list[dict]:
    """A ``repeated-points`` warning for target points a view has twice at different pixels, or a
    :class:`CalibrationError` when a view has at least ``MIN_VIEW_POINTS`` of them and ``TWO_POSES_FRACTION``
    of its points: one label then holds two images (two sessions appended, their labels restarting at 0),
    and a fit of one pose drops one image's points as outliers (616 of 1,320).

    A few repeats (a detector that found one corner twice) are left to the outlier rejection.
    """
    key = np.column_stack([view, points_w])
    order = np.lexsort(key.T[::-1])
    same = np.all(key[order][1:] == key[order][:-1], axis=1)
    if not same.any():
        return []
    second, first = order[1:][same], order[:-1][same]  # each repeat and the row before it in its group
    starts = np.r_[True, ~same]  # the first row of each distinct (view, point), in sorted order
    n_views = len(view_ids)
    points = np.bincount(view[order][starts], minlength=n_views)  # distinct target points per view
    group_start = np.flatnonzero(starts[:-1])  # a group of one row at the very end repeats nothing
    twice = np.zeros(len(order), bool)
    twice[group_start] = same[group_start]  # the group's next row is the same point
    repeated = np.bincount(view[order][twice], minlength=n_views)  # target points held more than once
    two_images = (repeated >= MIN_VIEW_POINTS) & (repeated >= TWO_POSES_FRACTION * np.maximum(points, 1))
    worst = int(np.flatnonzero(two_images)[0]) if two_images.any() else int(np.argmax(repeated / np.maximum(points, 1)))
    pair = int(np.flatnonzero(view[second] == worst)[0])
    a, b = sorted((int(rows[first[pair]]) + 1, int(rows[second[pair]]) + 1))
    verb = "appears" if repeated[worst] == 1 else "appear"
    what = (f"view {shorten(view_ids[worst])}: {repeated[worst]} of its {points[worst]} target points {verb} "
            f"more than once at different pixels (e.g. data rows {a} and {b})")
    if two_images.any():
        raise CalibrationError(
            f"{what}: one label holds two images (sessions appended with labels restarting?); give each image "
            "its own view label"
        )
    views = int(np.count_nonzero(repeated))
    also = f" (and in {views - 1} other view{'s' if views > 2 else ''})" if views > 1 else ""
    message = (f"{what}{also}: both copies are fitted unless the outlier rejection drops one (a copy that moves "
               "with its neighbours is kept); check the detection")
    return [{"code": "repeated-points", "message": message, "parameters": []}]


def _calibrate_points(
    pw, pix, view, view_ids, pixel_size_mm, image_size, method, cod_method, selection, outlier_rejection, outlier_sigma,
    model=AUTO, tilt_prior=None, with_evidence=True, free_aspect=False, board_warp=None, board=None,
) -> Calibration:
    """:func:`calibrate` on checked, distinct rows, before the gate (no warnings yet).

    ``board_warp`` (:class:`~tiltcal.solve.target_warp.TargetWarp`): fit the board deformed so (the closed forms
    from the flat one); ``FLAT``: hold it flat; None: fit the warp when the data show one (a planar target).
    ``board`` (N, 3): the points to fit instead of ``pw`` (the target's points found, ``refine_target``), the
    closed forms from ``pw`` (a planar board's are Zhang's); with ``board_warp`` ``FLAT``.
    """
    fixed = None if model == AUTO else lens_model(model)
    tilted = method == "grac" and (fixed is None or fixed.has("tilt"))
    centre_method = cod_method if method == "grac" else "residual"
    geometry = view_geometry(pw, pix, view, len(view_ids))
    _check_views(view_ids, geometry)

    keep, cod = None, None
    if outlier_rejection:
        keep, cod = _initial_inliers(pw, pix, view, geometry, pixel_size_mm, image_size, centre_method)
    fit = slice(None) if keep is None else keep
    analytic, poses, cod, view_init = _initialise(
        pw[fit], pix[fit], view[fit], view_ids, pixel_size_mm, image_size, tilted, centre_method, selection, cod,
        geometry.planar,
    )
    free = intrinsic_mask(*(n for n in DEFAULT_MODEL.parameter_names if tilted or n not in ("rho", "sigma")))
    if tilted and geometry.planar.all():
        analytic, poses = _planar_start(pw[fit], pix[fit], view[fit], analytic, poses, image_size, free)
    flat = pw  # the target as declared; pw is the one fitted (bowed, when a warp is fitted)
    if board_warp is not None and board_warp is not FLAT:  # closed forms from the flat board, fits of the bowed one
        pw = board_warp.board(flat)
    if board is not None:
        pw = np.asarray(board, float)
    # outliers against an adequate model: the one asked for, or (auto) a flexible one, and again after the choice
    screen = fixed or lens_model(SCREEN_MODEL).with_parts(tilt=method == "grac")
    rejection = outlier_sigma if outlier_rejection else None
    ref, inliers = _fit(pw, pix, view, view_ids, analytic, poses, screen, None, rejection, keep)
    used = slice(None) if inliers is None else inliers
    on_used = replace(ref, residuals_px=ref.residuals_px[used])  # robust_refine gives every point's residual
    checked = board_warp is None or board_warp is FLAT
    frame = board_frame(pw[used]) if checked else None  # a board in another plane, or its grid turned: its own frame
    board_pw = pw[used] if frame is None else frame.to_board(pw[used])
    extent = target_extent(board_pw) if checked else None
    warp = None
    if extent is not None:  # a bowed or stretched target (solve/target_warp): fitted when the data show it
        depths = depth_range(board_pw)
        warp = replace(_target_warp(pw[used], pix[used], view[used], on_used, extent, depths, frame),
                       held_flat=board_warp is FLAT)
        if warp.significant:  # the fits from here on are of the bowed board, from the flat one's
            pw = warp.board(flat)
            ref, inliers = _fit(pw, pix, view, view_ids, ref.intrinsics, ref.poses, screen, None, rejection, inliers)
            used = slice(None) if inliers is None else inliers
            on_used = replace(ref, residuals_px=ref.residuals_px[used])
    if free_aspect:  # the whole calibration again at the ratio the data show, until they agree; its variance carried
        inner = warp if warp is not None and warp.significant else board_warp
        at_given = _calibrate_points(
            flat, pix, view, view_ids, pixel_size_mm, image_size, method, cod_method, selection, outlier_rejection,
            outlier_sigma, model, tilt_prior, with_evidence, board_warp=inner, board=board,
        )
        if at_given.pixel_aspect.decentered:  # the evidence's decentering explains the data at the ratio given
            return at_given
        aspect = _pixel_aspect(pw[used], pix[used], view[used], on_used, image_size)
        ratio = aspect.ratio
        for _ in range(MAX_ASPECT_ROUNDS):  # far from the given ratio the first measure is not the last (5 % off)
            pitch = (ratio * pixel_size_mm[1], pixel_size_mm[1])
            cal = _calibrate_points(
                flat, pix, view, view_ids, pitch, image_size, method, cod_method, selection, outlier_rejection,
                outlier_sigma, model, tilt_prior, with_evidence, board_warp=inner, board=board,
            )
            there = cal.pixel_aspect
            if not np.isfinite(there.sigma) or abs(there.ratio - ratio) <= there.sigma:
                break
            ratio = there.ratio
        aspect = replace(there, given=aspect.given, ratio=ratio) if np.isfinite(there.sigma) else aspect
        if inner is not None and inner is not FLAT and (cal.target_warp is None or not cal.target_warp.estimated):
            cal = replace(cal, target_warp=_fitted_warp(inner, cal, flat, view))
        kept = slice(None) if cal.inliers is None else cal.inliers
        final = replace(cal.refinement, residuals_px=cal.refinement.residuals_px[kept])  # of the points it fitted
        cal = replace(cal, pixel_aspect=with_sensitivity(aspect, final, pw[kept], view[kept]))
        return _with_sentence_sigmas(cal)
    chosen, selection_result, evidence, fits = choose_model(
        pw[used], pix[used], view[used], on_used, method, fixed, with_evidence
    )
    tilt_fit, front_fit = (None, None) if evidence is None else (  # the aspect from the evidence's fits if any
        fits.get(evidence.models["tilt"]), fits.get(evidence.models["neither"])
    )
    aspect = _pixel_aspect(pw[used], pix[used], view[used], on_used, image_size, tilt_fit, front_fit)
    if evidence is not None and evidence.verdict == "decentering":  # it explains the data at the given ratio
        aspect = replace(aspect, decentered=True)
    if fixed is None and tilt_prior is None and evidence is not None:
        judged = [fits[m] for m in {evidence.models["tilt"], chosen} if m in fits]
        z = min(radial_distortion_z(f, image_size) for f in judged)
        if any(shows_no_distortion(f, image_size) for f in judged):  # a tilt is a homography of the frontal image
            evidence = evidence.without_distortion(z)
        elif evidence.verdict == "indistinguishable" and _leaves_free(fits[chosen]):
            evidence = evidence.with_both_free()  # a degenerate candidate dropped, not the calibration refused
        if evidence.model != chosen:
            chosen = evidence.model
            selection_result = replace(selection_result, chosen=chosen)
    prior = None
    if tilt_prior is not None:
        chosen = chosen.with_parts(tilt=True)
        data_fit = fits.get(chosen) or fits.get(evidence.models["both"] if evidence else chosen, ref)
        if data_fit.model.has("tilt"):  # judged against the nearest minimum within the noise (solve/mirror)
            mirrors = mirror_fits(data_fit, pw[used], pix[used], view[used])
            noise = view_noise(data_fit, data_fit.residuals_px, view[used], pw[used])
            scale = float(np.max(noise.inflation[list(data_fit.model.tilt_idxs)]))
            data_fit = nearest_minimum(data_fit, mirrors, np.radians(tilt_prior[:2]), scale)
            if data_fit.model == chosen:
                fits[chosen] = data_fit  # the final fit starts there
        prior = tilt_prior_term(tilt_prior, data_fit)
        _check_prior_agrees(prior, data_fit)
    if chosen != ref.model or prior is not None or outlier_rejection and selection_result is not None:
        start = fits.get(chosen, ref)
        start_intr = restricted(start.intrinsics, chosen)
        # the outliers decided again, against the chosen model's residuals
        ref, inliers = _fit(pw, pix, view, view_ids, start_intr, start.poses, chosen, prior, rejection, inliers)
    used = slice(None) if inliers is None else inliers
    mirrors = []
    if ref.model.has("tilt") and prior is None:  # the global minimum: from the tilt's mirror images (solve/mirror)
        on_used = replace(ref, residuals_px=ref.residuals_px[used])
        mirrors = mirror_fits(on_used, pw[used], pix[used], view[used])
        lowest = min(mirrors, key=_cost, default=None)
        if lowest is not None and _cost(lowest) < _cost(on_used):
            mirrors = [on_used] + [m for m in mirrors if m is not lowest]
            ref, inliers = _fit(pw, pix, view, view_ids, lowest.intrinsics, lowest.poses, ref.model, prior,
                                rejection, inliers)
            used = slice(None) if inliers is None else inliers
    noise = view_noise(ref, ref.residuals_px[used], view[used], pw[used])
    tilt = list(ref.model.tilt_idxs)
    scale = float(np.max(noise.inflation[tilt])) if tilt else 1.0  # correlated errors: a cost difference shrinks
    mirror = mirror_ambiguity(replace(ref, residuals_px=ref.residuals_px[used]), mirrors, scale)
    profile = None
    # the valley: the tilt's profile (a tilt prior holds the tilt itself: its covariance already says so)
    if needs_profile(ref) and prior is None and np.all(np.isfinite(ref.intrinsic_covariance)):
        profile = profile_widening(ref, pw[used], pix[used], view[used], noise.widen(ref.intrinsic_covariance))
        if profile.lower is not None:  # a lower minimum on the profile: the fit from there, then its profile
            lower = profile.lower
            ref, inliers = _fit(pw, pix, view, view_ids, lower.intrinsics, lower.poses, ref.model, prior, rejection,
                                inliers)
            used = slice(None) if inliers is None else inliers
            noise = view_noise(ref, ref.residuals_px[used], view[used], pw[used])
            profile = profile_widening(ref, pw[used], pix[used], view[used], noise.widen(ref.intrinsic_covariance))
    # the poses' share of errors smooth over each image (solve/view_noise): no scatter between views sizes it
    noise = replace(noise, field=smooth_field(ref, pw[used], pix[used], view[used], image_size))
    bias = None
    names = ref.model.parameter_names
    if evidence is not None and fixed is None and prior is None and evidence.ambiguous():
        x = ref.intrinsics.vector(names)
        d = np.array([fits[evidence.models[k]].intrinsics.vector(names) - x for k in evidence.ambiguous()])
        bias = d.T @ d
    if mirror is not None:  # two mirror minima within the noise: the sigmas cover both, each by its likelihood
        d = mirror.intrinsics.vector(names) - ref.intrinsics.vector(names)
        w = mirror_weight(replace(ref, residuals_px=ref.residuals_px[used]), mirror, scale)
        bias = w * np.outer(d, d) if bias is None else bias + w * np.outer(d, d)
    cal = Calibration(
        method,
        image_size,
        ref.intrinsics,
        ref.poses,
        analytic,
        ref,
        cod,
        ref.view_rms_px,
        tuple(poses),
        tuple(view_init),
        inliers,
        view,
        view_ids,
        centre_method,
        model=ref.model,
        model_selection=selection_result,
        tilt_evidence=evidence,
        tilt_prior=prior,
        view_noise=noise,
        profile=profile,
        bias=bias,
        pixel_aspect=aspect,
        mirror=mirror,
        target_warp=warp,  # the check; a fitted one with its sensitivity below
    )
    if evidence is not None and evidence.distortion_z is not None:  # the sentence's distance: the warning's
        cal = replace(cal, tilt_evidence=replace(evidence, distortion_z=radial_distortion_z(ref, image_size)))
    if warp is not None and warp.significant:
        cal = replace(cal, target_warp=_fitted_warp(warp, cal, flat, view))
    return _with_sentence_sigmas(cal)


def _leaves_free(fit: Refinement, group: str | None = None) -> bool:
    """Whether a fit leaves a combination of its parameters free: what the gate refuses (``NEAR_SINGULAR``); with
    ``group`` (``"radial"``...), one that is mostly (half its squared length or more) that group's parameters."""
    nulls = fit.normal_equations.free(fit.free).null_directions(NEAR_SINGULAR)
    if group is None:
        return bool(nulls)
    idx = list(getattr(fit.model, f"{group}_idxs"))
    return any(np.sum(n.intrinsics[idx] ** 2) >= 0.5 * np.sum(n.intrinsics**2) > 0 for n in nulls)


def _degenerate(evidence: TiltEvidence, fits: dict) -> bool:
    """Whether the evidence's radial part is a degenerate candidate: its model leaves a combination of radial terms
    free (with each other), or its frontal model leaves any free (a weak distortion's centre against u0, v0)."""
    return _leaves_free(fits[evidence.model], "radial") or _leaves_free(fits[evidence.models["neither"]])


def _with_sentence_sigmas(cal: Calibration) -> Calibration:
    """The calibration with its tilt evidence's sigmas those of its table (its covariance, all terms included)."""
    evidence = cal.tilt_evidence
    if evidence is None or evidence.model != cal.model or not cal.determined:
        return cal
    return replace(cal, tilt_evidence=evidence.with_sigmas(cal.refinement, cal.intrinsic_covariance,
                                                           cal.camera_covariance.pose))


def mirror_warning(cal: Calibration) -> list[dict]:
    """The ``tilt-direction`` warning of a calibration with two mirror minima within the noise."""
    m, intr = cal.mirror, cal.intrinsics
    other = m.intrinsics
    message = (
        f"the tilt's direction is undetermined: a mirror minimum (rho {np.degrees(other.rho):.2f}, sigma "
        f"{np.degrees(other.sigma):.2f} deg, centre ({other.cod_px[0]:.1f}, {other.cod_px[1]:.1f}) px, RMS "
        f"{m.rms_px:.5f} px) fits within the noise of this one (rho {np.degrees(intr.rho):.2f}, sigma "
        f"{np.degrees(intr.sigma):.2f} deg, RMS {cal.rms_px:.5f} px); the sigmas cover both"
    )
    return [{"code": "tilt-direction", "message": message, "parameters": []}]


def _with_target_points(cal: Calibration, pw, pix, view, args) -> Calibration:
    """``refine_target``: the target's points estimated with the camera (:mod:`tiltcal.solve.target_points`, on the
    inliers of ``cal``, the calibration of the nominal points), then the calibration of the points found, its lens
    model held.

    The model: the one asked for, or (``auto``) the one chosen on the nominal points unless the flexible model of
    the outlier screen (with the tilt for ``grac``), fitted with the points too, explains the data better beyond
    chance (its cost's drop a chi-square of the extra terms, tail below the tilt evidence's ``ALPHA``). A model
    chosen again on points found in a model confirms that model: found in the nominal choice, a stretched print's
    points kept a wrong one (k2+tangential for a tilted lens, u0 32 sigma off); found in the flexible model, a
    clean 30 x 30 board's points made decentering "detected" (p = 0) and moved f 6 sigma. For the same reason the
    tilt evidence is not computed on the points found (its tests would need every model fitted with the points).
    The sigmas' noise variance is the joint fit's (the points' degrees of freedom counted), the pitch ratio's
    sigma widened by the points' freedom."""
    method, asked = args[3], args[8]

    def target_points(cal: Calibration, model=None) -> TargetPoints:
        used = slice(None) if cal.inliers is None else cal.inliers
        ref = replace(cal.refinement, residuals_px=cal.refinement.residuals_px[used])
        return refine_target_points(ref, pw[used], pix[used], view[used], model)

    points, model = target_points(cal), cal.model
    flexible = lens_model(SCREEN_MODEL).with_parts(tilt=method == "grac")
    if asked == AUTO and flexible != cal.model:
        try:
            wide = target_points(cal, flexible)
        except CalibrationError:  # the flexible model and the points together left free: the chosen one stands
            wide = None
        extra = flexible.n_parameters - cal.model.n_parameters
        if wide is not None and extra > 0:
            drop = max(points.rss - wide.rss, 0.0) / wide.noise_variance
            if chi2_tail(extra, np.array([drop]))[0] < ALPHA:
                points, model = wide, flexible
    named = list(args)
    named[8], named[10] = model.name, False
    cal = _calibrate_points(pw, pix, view, *named, FLAT, points.moved(pw))
    ref = cal.refinement
    pc = replace(ref.parameter_covariance, noise_variance=points.noise_variance)
    cal = replace(cal, refinement=replace(ref, parameter_covariance=pc), target_points=points)
    if cal.pixel_aspect is not None:  # the ratio against points that are themselves estimated: its sigma widened
        aspect = cal.pixel_aspect
        cal = replace(cal, pixel_aspect=replace(aspect, sigma=aspect.sigma * np.sqrt(max(points.aspect_widening, 1.0))))
    return _with_sentence_sigmas(cal)


def _fitted_warp(warp: TargetWarp, cal: Calibration, flat: np.ndarray, view: np.ndarray) -> TargetWarp:
    """``warp`` as the calibration ``cal`` fitted it (on the flat points ``flat`` warped): with its sensitivity."""
    kept = slice(None) if cal.inliers is None else cal.inliers
    final = replace(cal.refinement, residuals_px=cal.refinement.residuals_px[kept])  # of the points it fitted
    f = final.model.focal_length_idxs[0]
    noise = cal.view_noise
    widen = 1.0 if noise is None else float(max(noise.inflation[f], 1.0))
    groups = None if noise is None else (np.arange(len(noise.sigma_px)) if noise.groups is None else noise.groups)
    return with_warp_sensitivity(warp, final, flat[kept], view[kept], widen, groups)


def _target_warp(pw, pix, view, screen: Refinement, extent, depths=None, frame=None) -> TargetWarp:
    """The target's deformation (:func:`~tiltcal.solve.target_warp.measure_warp`) at the outlier screen's fit, its
    covariance widened for correlated errors (the focal length's widening, or each part's own cluster ratio where
    larger: :meth:`~tiltcal.solve.nuisance.NuisanceStep.cluster_covariance`); never fitted with fewer than
    ``MIN_CLUSTER_VIEWS`` distinct poses (their errors' correlation, which a warp could fit, is not measurable):
    warned of. A part the data show at a fit without the decentering or the tilt (a model asked by name) is
    measured again with them free: the check is of the target, and a lens misfit leaks into it (``k2+tilt`` on a
    decentered lens fitted a stretch at 11 sigma; freeing their columns to first order in the step was not
    enough, the valley curves). Nothing shown, no refit: a named model's time is unchanged on a clean capture."""

    def measured(fit: Refinement) -> TargetWarp:
        noise = view_noise(fit, fit.residuals_px, view, pw)
        widen = float(max(noise.inflation[fit.model.focal_length_idxs[0]], 1.0))
        groups = np.arange(len(noise.sigma_px)) if noise.groups is None else noise.groups
        warp, _ = measure_warp(fit, pw, pix, view, extent, depths, frame, groups, widen)
        few = noise.n_groups < MIN_CLUSTER_VIEWS or noise.undetermined
        return replace(warp, few_poses=bool(few))

    warp = measured(screen)
    wide = screen.model.with_parts(tangential=True, tilt=True)
    if wide != screen.model and (warp.shown or warp.stretch_shown or warp.depth_shown):
        warp = measured(refine(pw, pix, view, restricted(screen.intrinsics, wide), screen.poses, model=wide))
    return warp


def _pixel_aspect(pw, pix, view, screen: Refinement, image_size, base=None, front=None) -> PixelAspect:
    """The pitch ratio the data show (:func:`~tiltcal.solve.pixel_aspect.measure_aspect`), measured on the tilt
    evidence's tilt-only and frontal fits ``base`` and ``front`` (the chosen radial part), or else with
    ``ASPECT_MODEL`` and its frontal part refitted from the outlier screen's fit: with a tilt, whose own change
    of aspect (``1 - cos tilt``) biased a frontal model's ratio by 3-5 sigma on a 5 deg tilt, and without
    decentering, which with a tilt absorbs a wrong ratio (its sigma 30 times wider). The ratio explains the misfit
    (:attr:`~tiltcal.solve.pixel_aspect.PixelAspect.explains`) when the fit at it leaves residuals that are
    not systematic (``WARN_SYSTEMATIC_Z``). With fewer than ``MIN_ASPECT_POSES`` (5) distinct poses, the fewest
    that size errors correlated within views (:mod:`tiltcal.solve.view_noise`), a ratio is refused only beyond
    ``FEW_POSES_ASPECT_Z`` (20) sigmas, with a message that names wrong target dimensions too: with 3 views,
    smooth errors of 3 times the noise fit a ratio 8 sigma from the right one, and in one 2.5-D view a target
    0.2 % too large in x and y fits one 23 sigma off. Without measurable distortion the
    ratio is measured with the frontal model and reported, not refused (``PixelAspect.frontal``)."""
    model = lens_model(ASPECT_MODEL) if base is None else base.model  # with the tilt for rac too
    flat_model = model.with_parts(tilt=False)
    if base is None or front is None:  # the check is of the data, not of the model asked
        model, flat_model = lens_model(ASPECT_MODEL), lens_model(ASPECT_MODEL).with_parts(tilt=False)
        base = refine(pw, pix, view, restricted(screen.intrinsics, model), screen.poses, model=model)
        front = refine(pw, pix, view, restricted(screen.intrinsics, flat_model), screen.poses, model=flat_model)
    frontal = shows_no_distortion(base, image_size)
    if frontal:  # no distortion: the tilt is not identifiable, the frontal camera is (with its aspect)
        model = flat_model
        aspect, at_ratio = measure_aspect(front, pw, pix, view)
    else:  # a large tilt mimics a wrong ratio (1 - cos tilt: 9 deg for 1 %): also from the frontal camera's ratio
        aspect, at_ratio = measure_aspect(base, pw, pix, view)
        seen, front_at = measure_aspect(front, pw, pix, view)
        other = None
        if abs(seen.ratio - aspect.ratio) > LINEAR_Z * aspect.sigma:  # the two cameras disagree: which basin?
            other = refine(pw, pix, view, restricted(front_at.intrinsics, model), front_at.poses, model=model)
        if other is not None and _cost(other) < _cost(at_ratio):
            aspect, at_ratio = measure_aspect(other, pw, pix, view)
            aspect = replace(aspect, given=base.intrinsics.pixel_size_mm[0] / base.intrinsics.pixel_size_mm[1],
                             ratio=aspect.ratio)
    if not np.isfinite(aspect.sigma):
        return aspect
    noise = view_noise(at_ratio, at_ratio.residuals_px, view, pw)  # widened as the focal length is, or by its own
    n_views = at_ratio.normal_equations.n_views
    clean = systematic_z(at_ratio.residuals_px, pix, view, n_views) <= WARN_SYSTEMATIC_Z and not noise.undetermined
    groups = np.arange(n_views) if noise.groups is None else noise.groups
    step = aspect_step(at_ratio, pw, view)
    wide = step.cluster_covariance(groups, noise.inflation[model.focal_length_idxs[0]])
    widen = float(np.sqrt(wide[0, 0] / step.covariance[0, 0])) if step.covariance[0, 0] > 0 else 1.0
    # a ratio change that moves no pixel by more than the input's rounding is not measured (noise-free CSV data
    # gave a ratio 5e-10 off at 44 sigma): the sigma is at least ROUNDING_PX over the image's half width
    width = float(image_size[0]) if image_size else float(np.ptp(np.asarray(pix, float)[:, 0]))
    rounding = ROUNDING_PX * aspect.given / (0.5 * max(width, 1.0))
    return replace(aspect, sigma=max(aspect.sigma * widen, rounding), explains=bool(clean) and not frontal,
                   frontal=bool(frontal), few_poses=noise.n_groups < MIN_ASPECT_POSES)


def _fit(pw, pix, view, view_ids, intrinsics, poses, model, prior, outlier_sigma, inliers):
    """The calibration's fit of ``model`` from ``(intrinsics, poses)``: the one place that chooses how it is fitted.

    With ``outlier_sigma`` (rejection on), :func:`~tiltcal.solve.robust.robust_refine` from the consensus
    ``inliers``; without it, one least-squares :func:`~tiltcal.solve.refine.refine` of every point
    (``inliers`` None). Returns the refinement (residuals of every point) and the inlier mask.
    """
    if outlier_sigma is None:
        return refine(pw, pix, view, intrinsics, poses, model=model, prior=prior), None
    return robust_refine(
        pw, pix, view, intrinsics, poses, None, outlier_sigma, init_inliers=inliers, view_ids=view_ids, model=model,
        prior=prior,
    )


def restricted(intrinsics: Intrinsics, model: LensModel) -> Intrinsics:
    """``intrinsics`` with every distortion coefficient and tilt outside ``model`` set to 0 (a start for its fit)."""
    outside = [n for n in LENS_PARAMETER_NAMES[3:] if n not in model.parameter_names]
    return Intrinsics.from_vector(np.zeros(len(outside)), intrinsics.pixel_size_mm, tuple(outside), intrinsics)


def choose_model(pw, pix, view, start: Refinement, method: str, fixed: LensModel | None, with_evidence: bool = True):
    """The lens model (:mod:`tiltcal.solve.model_selection`) and the tilt evidence (:mod:`tiltcal.solve.tilt_evidence`).

    ``start`` is a fit on these points (the outlier screen's). Returns ``(model, ModelSelection or None,
    TiltEvidence or None, fits)`` with ``fits`` every refinement made, by model. A model asked by name
    (``fixed``) is kept; with ``method="grac"`` its evidence is computed all the same, unless ``with_evidence``
    is False. When the evidence's model leaves a combination of its radial terms free (the rational model's
    numerator against its denominator: a degenerate candidate, which the gate would refuse), or its frontal model
    leaves any free (a distortion too weak to place its centre: ``k3`` on a telephoto lens, f 20,000 px, left
    ``u0`` free), the next simpler radial part is judged instead (issue 23: a degenerate candidate is dropped, not
    the calibration refused).

    Tilt and decentering trade along a curved valley with more than one minimum (a simulated decentered
    lens: a spurious one at a 2.8 deg tilt, 16 noise variances above the true one), so each fit of the
    evidence also starts from the fits nested in it, and the lowest cost is kept.
    """
    fits: dict[LensModel, Refinement] = {start.model: start}
    groups = same_pose_groups(start)  # views of one pose: one unit of the held-out errors and the tests
    tried: set[tuple[LensModel, int]] = set()  # (model, id of the origin) already fitted

    def fit(model: LensModel, *origins: Refinement) -> Refinement:
        tries = [fits[model]] if model in fits else []
        for o in origins:
            if (model, id(o)) not in tried and o is not fits.get(model):
                tried.add((model, id(o)))
                start_intr = restricted(o.intrinsics, model)
                tries.append(refine(pw, pix, view, start_intr, o.poses, model=model, ftol=CANDIDATE_FTOL))
        fits[model] = min(tries, key=_cost)
        return fits[model]

    def evidence_of(radial_model: LensModel, origin: Refinement):
        models = evidence_models(radial_model)
        neither = fit(models["neither"], origin)
        tilt = fit(models["tilt"], origin)
        decentering = fit(models["decentering"], neither)  # from a frontal fit: the tilt's turn of the frame undone
        both = fit(models["both"], origin, tilt, decentering)
        found = {"neither": neither, "tilt": tilt, "decentering": decentering, "both": both}
        return tilt_evidence(found, {k: held_out_errors(r, view, groups) for k, r in found.items()}, groups)

    tilted = method == "grac"
    if fixed is not None:
        return fixed, None, evidence_of(fixed, start) if tilted and with_evidence else None, fits
    first = radial_models(tilted)[0]  # the simplest, from the fits nested in it: the right minimum of the valley
    if tilted:
        neither = fit(first.with_parts(tilt=False, tangential=False), start)
        nested = (fit(first.with_parts(tangential=False), start), fit(first.with_parts(tilt=False), neither))
    else:
        nested = (fit(first.with_parts(tangential=False), start),)
    origin = fit(first, start, *nested)
    radial_fits = [origin]
    for model in radial_models(tilted)[1:]:  # each from the last: the extra terms start at 0
        radial_fits.append(fit(model, origin))
        origin = radial_fits[-1]

    def candidates() -> list[Candidate]:
        return [Candidate(m, r, held_out_errors(r, view, groups), len(view)) for m, r in fits.items()]

    rich = {r.model for r in radial_fits}
    radial, criterion = select_radial([c for c in candidates() if c.model in rich])
    if tilted:
        evidence = evidence_of(radial.model, radial.refinement)
        at = [r.model for r in radial_fits].index(radial.model)
        while at > 0 and _degenerate(evidence, fits):
            at -= 1
            radial = next(c for c in candidates() if c.model == radial_fits[at].model)
            evidence = evidence_of(radial.model, radial.refinement)
        chosen = evidence.model
    else:
        evidence = None
        plain = fit(radial.model.with_parts(tangential=False), radial.refinement)
        s2, dof = noise_variance(radial.refinement)
        held_out = (held_out_errors(plain, view, groups), held_out_errors(radial.refinement, view, groups))
        decentering = f_test("decentering against neither", plain, radial.refinement, s2, dof, held_out, groups)
        chosen = radial.model if decentering.significant else plain.model
    return chosen, ModelSelection(tuple(candidates()), criterion, radial.model, chosen), evidence, fits


PRIOR_CONFLICT_Z = 5.0  # a tilt prior this many (joint) sigmas from what the data alone give: refused


def _check_prior_agrees(prior: GaussianPrior, data_fit: Refinement) -> None:
    """:class:`CalibrationError` when the prior's tilt is ``PRIOR_CONFLICT_Z`` sigmas from the data's own estimate."""
    if not data_fit.model.has("tilt"):
        return
    idx = list(data_fit.model.tilt_idxs)
    estimate = data_fit.intrinsics.vector(data_fit.model.parameter_names)[idx]
    cov = data_fit.intrinsic_covariance[np.ix_(idx, idx)] + np.diag(np.square(prior.sd))
    diff = estimate - np.asarray(prior.mean)
    z = mahalanobis(diff, cov)  # 0 when singular: no evidence against the prior
    if np.isfinite(z) and z > PRIOR_CONFLICT_Z:
        rho, sigma = np.degrees(estimate)
        raise CalibrationError(
            f"the tilt prior (rho {np.degrees(prior.mean[0]):g}, sigma {np.degrees(prior.mean[1]):g} +- "
            f"{np.degrees(prior.sd[0]):g} deg) contradicts the data, which give rho {rho:.3f}, sigma {sigma:.3f} "
            f"deg ({z:.0f} sigma apart, at most {PRIOR_CONFLICT_Z:g}): a wrong prior, or not the mount assumed"
        )


def tilt_prior_term(tilt_prior, ref: Refinement) -> GaussianPrior:
    """The :class:`~tiltcal.solve.refine.GaussianPrior` of ``(rho, sigma, sd)`` degrees, its noise from ``ref``."""
    rho, sigma, sd = (float(x) for x in tilt_prior)
    noise = float(np.sqrt(noise_variance(ref)[0]))
    return GaussianPrior(("rho", "sigma"), (np.radians(rho), np.radians(sigma)), (np.radians(sd),) * 2, noise)


def _check_views(view_ids, geometry: ViewGeometry) -> None:
    """Views the closed forms and the refinement can use, or :class:`CalibrationError` naming the first that is not."""
    few = geometry.counts < MIN_VIEW_POINTS
    flat = (geometry.pixel_extent_px.min(axis=1) == 0) | (geometry.spread_mm[:, 0] == 0)
    line = geometry.collinear
    bad = np.flatnonzero(few | flat | line)
    if not len(bad):
        return
    v = int(bad[0])
    name = shorten(view_ids[v])
    if few[v]:
        raise CalibrationError(
            f"view {name}: {geometry.counts[v]} points; the closed form needs at least {MIN_VIEW_POINTS}"
        )
    if flat[v]:
        raise CalibrationError(f"view {name}: all points are identical along an axis; nothing to calibrate")
    raise CalibrationError(f"view {name}: the points are collinear; a view needs a plane or a volume of points")


def _initial_inliers(pw, pix, view, geometry: ViewGeometry, pixel_size_mm, image_size, cod_method="residual"):
    """Points the closed forms may use: random-sampling consensus per view (:mod:`tiltcal.solve.robust`).

    2.5-D views: the (g)RAC radial-line distance, first at the image centre with a 5 px threshold,
    then at the centre searched on those inliers with 5 robust sigmas. Planar views: OpenCV's
    RANSAC homography, 10 px (the homography ignores distortion), run only on a view whose
    least-squares homography misses a point by more than half that (else every point is an inlier).
    A view left with fewer than 8 inliers keeps all its points. The final inliers are decided after
    the refinement. Returns ``(mask, centre search on the inliers or None)``.
    """
    keep = np.ones(len(pw), bool)
    planar = geometry.planar
    rows = view_rows(view, len(planar))
    centre = ((image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0)
    deep = np.flatnonzero(~planar)
    for v in deep:
        idx = rows[v]
        m = ransac_view(pw[idx], pix[idx], centre, pixel_size_mm, threshold_px=5.0)
        keep[idx] = m if m.sum() >= MIN_VIEW_POINTS else True
    cod = None
    if len(deep):
        sel = keep & np.isin(view, deep)
        cod = search_cod(pw[sel], pix[sel], np.searchsorted(deep, view[sel]), pixel_size_mm, image_size, cod_method)
        for v in deep:
            idx = rows[v]
            m = refit_inliers(pw[idx], pix[idx], cod.cod_px, pixel_size_mm, keep[idx])
            keep[idx] = m if m.sum() >= MIN_VIEW_POINTS else True
    if planar.any():
        keep &= _homography_inliers(pw, pix, view, rows, geometry)
    return keep, cod


def _homography_inliers(pw, pix, view, rows, geometry: ViewGeometry, threshold_px: float = 10.0) -> np.ndarray:
    """Inliers of the planar views (True for the points of the other views); see :func:`_initial_inliers`."""
    n_views = len(geometry.planar)
    keep = np.ones(len(pw), bool)
    flat = geometry.planar[view]
    xy = plane_coordinates(pw, view, geometry)
    sub = np.cumsum(geometry.planar) - 1  # planar view index among the planar views
    h = homographies(xy[flat], pix[flat], sub[view[flat]], int(geometry.planar.sum()))
    x1 = np.column_stack([xy[flat], np.ones(int(flat.sum()))])
    p = np.einsum("nij,nj->ni", h[sub[view[flat]]], x1)
    miss = np.full(len(pw), 0.0)
    miss[flat] = np.hypot(*(p[:, :2] / p[:, 2:] - pix[flat]).T)
    worst = np.zeros(n_views)
    np.maximum.at(worst, view, miss)
    for v in np.flatnonzero(geometry.planar & (worst > 0.5 * threshold_px)):
        import cv2  # deferred: start-up time (only when a view needs sampling; 30 ms to import)

        idx = rows[v]
        _, mask = cv2.findHomography(xy[idx], pix[idx], cv2.RANSAC, threshold_px, maxIters=2000, confidence=0.999)
        if mask is not None and mask.sum() >= MIN_VIEW_POINTS:
            keep[idx] = mask.ravel().astype(bool)
    return keep


def _planar_start(pw, pix, view, zhang: Intrinsics, poses, image_size, free):
    """Zhang's frontal start, or the same homographies read as a tilted sensor when that fits better.

    A tilted sensor images (without distortion) like a frontal camera whose principal point is moved by
    ``lambda tan(tilt)``: Zhang's method puts it there. Read back as a tilt (docs/model.md section 6),
    the start is: the centre of distortion at the image centre, ``sigma = atan(-du / fx)``,
    ``rho = atan(dv / fy)`` for the principal point's offset ``(du, dv)``, ``lambda = f / (cos rho cos
    sigma)`` and each pose turned by the tilt (``S <- R^T S``, ``T <- R^T T``). From the frontal start a
    sensor tilted 25-40 deg could end in a wrong minimum (4 of 20 planar captures at 40 deg); when the
    implied tilt is ``TILTED_START_DEG`` (10 deg) or more, both starts are refined (plain least squares
    on the consensus) and the start with the lower cost is returned (the ``analytic`` result).
    """
    cx, cy = (image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0
    sx, sy = zhang.pixel_size_mm
    du, dv = zhang.cod_px[0] - cx, zhang.cod_px[1] - cy
    sigma = float(np.arctan2(-du * sx, zhang.focal_length_mm))
    rho = float(np.arctan2(dv * sy, zhang.focal_length_mm))
    if tilt_angle_deg(rho, sigma) < TILTED_START_DEG:
        return zhang, poses
    tilt = tilt_matrix(rho, sigma).T
    lam = zhang.focal_length_mm / (np.cos(rho) * np.cos(sigma))
    turned = replace(zhang, focal_length_mm=float(lam), cod_px=(cx, cy), rho=rho, sigma=sigma)
    turned_poses = [Pose.from_arrays(matrix_to_rodrigues(tilt @ p.matrix), tilt @ np.asarray(p.tvec_mm)) for p in poses]
    starts = ((zhang, poses), (turned, turned_poses))
    fits = [refine(pw, pix, view, i, p, free_intrinsics=free) for i, p in starts]
    costs = [float(np.sum(f.residuals_px**2)) if f.converged else np.inf for f in fits]
    return starts[int(np.argmin(costs))] if np.isfinite(min(costs)) else starts[0]


def _initialise(pw, pix, view, view_ids, pixel_size_mm, image_size, tilted, cod_method, selection, cod, planar):
    """Closed forms for the 2.5-D views, Zhang's method for the planar ones (docs/model.md section 6).

    The intrinsics come from the 2.5-D views when there are any (their closed form has the
    tilt and the centre), from the planar views otherwise; ``cod`` is a centre already searched
    (on the consensus of the outlier pass), ``planar`` (V,) which views are planar. Returns
    ``(intrinsics, poses, cod_result or None, per-view init labels)``.
    """
    n_views = len(view_ids)
    rows = view_rows(view, n_views)
    poses: list[Pose | None] = [None] * n_views
    labels = ["zhang-homography" if p else ("grac" if tilted else "rac") + "-closed-form" for p in planar]
    deep = [v for v in range(n_views) if not planar[v]]
    analytic = None
    if deep:
        m = np.isin(view, deep)
        sub_view = np.searchsorted(deep, view[m])
        if cod is None:
            cod = search_cod(pw[m], pix[m], sub_view, pixel_size_mm, image_size, method=cod_method)
        chosen = []
        for v in deep:
            idx = rows[v]
            try:
                chosen.append(select_hypothesis(pw[idx], pix[idx], cod.cod_px, pixel_size_mm, tilted, selection))
            except ValueError as exc:
                raise CalibrationError(f"view {shorten(view_ids[v])}: {exc}") from None
        # the views' closed forms combined: median of each intrinsic, then the shared small solve
        vec = median(np.stack([h.intrinsics.vector() for h in chosen]), axis=0)
        vec[list(COD)] = cod.cod_px
        init = small_solve(
            pw[m], pix[m], sub_view, Intrinsics.from_vector(vec, pixel_size_mm), [h.pose for h in chosen]
        )
        analytic = init.intrinsics
        for v, p in zip(deep, init.poses):
            poses[v] = p
    flat = np.flatnonzero(planar)
    if len(flat):
        m = planar[view]
        try:
            intr_p, poses_p = planar_init(pw[m], pix[m], np.searchsorted(flat, view[m]), pixel_size_mm, image_size)
        except ValueError as exc:
            raise CalibrationError(str(exc)) from None
        analytic = analytic or intr_p
        for v, p in zip(flat, poses_p):
            poses[v] = p
    return analytic, poses, cod, labels
