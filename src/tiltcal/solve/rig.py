"""A rig of cameras calibrated jointly (docs/rig.md): every camera's intrinsics, its pose in the rig, every target pose.

Camera ``c`` sees the target of view ``v`` from the composed pose (rig pose after target pose)::

    P_c = R_c (R_v P + t_v) + t_c,

``(R_c, t_c)`` the camera-from-reference transform (the reference is camera 0: its rig pose is the identity and is
not a parameter), ``(R_v, t_v)`` the reference-from-target pose of view ``v``. The parameter vector is::

    [intrinsics of camera 0 | ... | camera K-1 | rig pose of camera 1 | ... | camera K-1 | target pose 0 | ...]

Every observation touches the "rig" block (the cameras' intrinsics and rig poses) and one target pose, so ``J^T J``
is the arrow matrix of a single camera (:mod:`tiltcal.solve.normal_equations`) with the rig block in the place of
the intrinsics: one step, and the covariance, cost ``O(G^2 V)`` with ``G`` the rig block's size. Each camera's
residuals and its ``(C + 6)^2`` blocks per view come from the compiled kernel (:class:`ReprojectionProblem`);
the chain rule through the composition (:func:`compose`) maps them onto the rig block and the target poses.

Each camera is first calibrated alone (:func:`tiltcal.solve.pipeline.calibrate`: no guess, its lens model chosen,
its outliers rejected); the rig starts from those fits. Each camera's residuals are weighted by its own noise
variance (from its fit alone), so the covariance ``s^2 (J^T W J)^-1`` weighs the cameras as their noise does.

A term a camera's verdict dropped on ambiguous evidence (:meth:`~tiltcal.solve.tilt_evidence.TiltEvidence.ambiguous`)
is judged again in the rig (:func:`_choice_bias`): the other cameras pin the target poses, so the rig often tells
what the camera alone could not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from tiltcal.base.errors import CalibrationError, shorten
from tiltcal.model.camera import Intrinsics, Pose, project
from tiltcal.model.covariance import CameraCovariance
from tiltcal.model.parameters import POSE_NAMES, POSE_SIZE, LensModel
from tiltcal.model.points import PointSet
from tiltcal.model.rotations import left_jacobian, matrix_to_rodrigues, rodrigues, skew_stack
from tiltcal.solve.normal_equations import NormalEquations, ParameterCovariance
from tiltcal.solve.pipeline import DEFAULTS, Calibration, CalibrationOptions, calibrate, distinct_rows
from tiltcal.solve.refine import ReprojectionProblem, _wrap_rotations, levenberg_marquardt
from tiltcal.solve.tilt_evidence import AMBIGUOUS_P, f_tail
from tiltcal.solve.triangulate import triangulate
from tiltcal.solve.view_noise import chi2_tail

__all__ = [
    "RIG_VIEW_P",
    "RIG_VIEW_RATIO",
    "RigCalibration",
    "calibrate_rig",
    "compose",
    "compose_pose",
    "invert",
    "rig_layout",
    "RigPoints",
    "triangulate_rig",
]

RIG_VIEW_P = 1e-6  # a view whose cameras disagree beyond this tail probability ...
RIG_VIEW_RATIO = 2.0  # ... and whose RMS the rig multiplies by more than this is refused (a label for two poses)


def compose(rig: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pose ``rig o target`` (..., 6) of poses ``(rvec, tvec)`` (..., 6), and its derivatives (..., 6, 6).

    ``R = R_r R_t``, ``t = R_r t_t + t_r`` (as ``cv2.composeRT(target, rig)``). With the left Jacobian ``J_l``
    (``dw = J_l(v) dv`` the rotation's change in the fixed frame), ``dw = J_l(v_r) dv_r + R_r J_l(v_t) dv_t``,
    ``dv = J_l(v)^-1 dw`` and ``dt = -[R_r t_t]x J_l(v_r) dv_r + dt_r + R_r dt_t``. Returns
    ``(pose, d pose / d rig, d pose / d target)``.
    """
    rig, target = np.asarray(rig, float), np.asarray(target, float)
    r_r, r_t = rodrigues(rig[..., :3]), rodrigues(target[..., :3])
    rot = matrix_to_rodrigues(r_r @ r_t)
    moved = np.einsum("...ij,...j->...i", r_r, target[..., 3:])
    pose = np.concatenate([rot, moved + rig[..., 3:]], axis=-1)
    jl_r = left_jacobian(rig[..., :3])
    back = np.linalg.inv(left_jacobian(rot))
    d_rig = np.zeros(pose.shape + (POSE_SIZE,))
    d_rig[..., :3, :3] = back @ jl_r
    d_rig[..., 3:, :3] = -skew_stack(moved) @ jl_r
    d_rig[..., 3:, 3:] = np.eye(3)
    d_target = np.zeros_like(d_rig)
    d_target[..., :3, :3] = back @ r_r @ left_jacobian(target[..., :3])
    d_target[..., 3:, 3:] = r_r
    return pose, d_rig, d_target


def compose_pose(outer: Pose, inner: Pose) -> Pose:
    """The :class:`~tiltcal.model.camera.Pose` ``outer o inner`` (:func:`compose`): ``P = R_o (R_i X + t_i) + t_o``."""
    p = compose(outer.vector(), inner.vector())[0]
    return Pose.from_arrays(p[:3], p[3:])


def invert(pose: np.ndarray) -> np.ndarray:
    """The inverse transform (..., 6) of poses ``(rvec, tvec)`` (..., 6): ``R^T``, ``-R^T t``."""
    pose = np.asarray(pose, float)
    r_t = np.swapaxes(rodrigues(pose[..., :3]), -1, -2)
    return np.concatenate([matrix_to_rodrigues(r_t), -np.einsum("...ij,...j->...i", r_t, pose[..., 3:])], axis=-1)


def rig_layout(n_intrinsics: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Where each camera's parameters sit in the rig block: ``(intrinsic_starts (K + 1,), rig_pose_starts (K,))``.

    Camera ``c``'s intrinsics are ``[intrinsic_starts[c], intrinsic_starts[c + 1])``, its rig pose the six from
    ``rig_pose_starts[c]`` (-1 for camera 0, the reference).
    """
    starts = np.r_[0, np.cumsum(n_intrinsics)].astype(int)
    poses = starts[-1] + POSE_SIZE * (np.arange(len(n_intrinsics)) - 1)
    poses[0] = -1
    return starts, poses


@dataclass(frozen=True)
class _CameraData:
    """One camera's part of the joint problem: its points used, their views in the rig's numbering, its problem."""

    problem: ReprojectionProblem  # the points used, in the camera's own view numbering (0..V_c-1)
    views: np.ndarray  # (V_c,) the rig's view index of each of the camera's views
    weight: float  # 1 / noise variance of the camera's fit alone
    free: np.ndarray  # (C,) the intrinsics the camera's fit estimated
    alone: np.ndarray  # (V_c,) each view's weighted sum of squares in the camera's fit alone


@dataclass(frozen=True)
class RigCalibration:
    """A rig calibrated jointly (:func:`calibrate_rig`).

    ``names``, ``calibrations`` (each camera alone: its model choice, verdict, warnings), ``intrinsics`` and
    ``rig_poses`` (camera-from-reference, ``rig_poses[0]`` the identity) per camera; ``view_ids`` and
    ``target_poses`` (reference-from-target) per view label; ``camera_views[c]`` the rig's view index of each of
    camera ``c``'s views (its ``calibrations[c].view_ids`` order); ``residuals_px[c]`` (N_c, 2) measured minus
    projected for every point of camera ``c`` in its input order (outliers included), ``inliers[c]`` the points
    used (each distinct row once); ``noise_px[c]`` the camera's noise sigma, its residuals' weight;
    ``covariance`` the joint least-squares covariance, its ``intrinsic`` block the rig block (:func:`rig_layout`),
    its pose blocks the target poses; ``spread`` and ``fit_spread`` what each camera's calibration alone adds to its
    least squares (:attr:`rig_covariance`, :attr:`fit_covariance`); ``choice_bias`` (G, G) the rig's covariance of
    the terms its cameras' verdicts dropped on evidence the rig finds ambiguous too (:func:`_choice_bias`), or None;
    ``warnings`` the rig's own (``rig-view``).
    """

    names: tuple[str, ...]
    calibrations: tuple[Calibration, ...]
    intrinsics: tuple[Intrinsics, ...]
    rig_poses: tuple[Pose, ...]
    view_ids: tuple[str, ...]
    target_poses: tuple[Pose, ...]
    camera_views: tuple[np.ndarray, ...]
    residuals_px: tuple[np.ndarray, ...]
    inliers: tuple[np.ndarray, ...]
    noise_px: tuple[float, ...]
    covariance: ParameterCovariance
    iterations: int
    converged: bool
    warnings: tuple[dict, ...] = ()
    spread: tuple[np.ndarray, ...] = ()
    fit_spread: tuple[np.ndarray, ...] = ()
    choice_bias: np.ndarray | None = None

    @property
    def rig_covariance(self) -> np.ndarray:
        """Covariance (G, G) of the rig block (:attr:`parameter_names`): the joint least squares' plus, through each
        camera's intrinsics, what its calibration alone adds to its least-squares covariance (``spread[c]``: an
        estimated pitch ratio's share, the tilt's profile, an ambiguous term's bias; :func:`_spread`), carried by the
        regression of the rig block on the camera's intrinsics ``R_c = K_{.c} K_cc^-1``: ``K + sum_c R_c E_c R_c^T``,
        plus the rig's own ``choice_bias``. The sigmas of the rig poses and the intrinsics: the camera frame's
        orientation, as a calibration's poses."""
        out = self._widened(self.spread)
        return out if self.choice_bias is None else out + self.choice_bias

    @property
    def fit_covariance(self) -> np.ndarray:
        """:attr:`rig_covariance` with each camera's fit spread only (``fit_spread[c]``: an estimated pitch ratio's
        share, not the model choice's profile and bias; as
        :attr:`~tiltcal.solve.pipeline.Calibration.fit_camera_covariance`): what moves the rays, for triangulation.
        The model choice's terms move the camera frame along the tilt-decentering valley, where the rays do not
        move; carried linearly into triangulated points they would move them (35 times the actual error on the
        stereo PIV benchmark's indistinguishable tilts)."""
        return self._widened(self.fit_spread)

    def _widened(self, spreads) -> np.ndarray:
        k = self.covariance.intrinsic
        out = k.copy()
        for c, extra in enumerate(spreads):
            i = self.intrinsic_slice(c)
            est = np.diag(k[i, i]) > 0
            idx = np.flatnonzero(est) + i.start
            reg = k[:, idx] @ np.linalg.inv(k[np.ix_(idx, idx)])
            out += reg @ extra[np.ix_(est, est)] @ reg.T
        return 0.5 * (out + out.T)

    @property
    def n_cameras(self) -> int:
        return len(self.names)

    @property
    def layout(self) -> tuple[np.ndarray, np.ndarray]:
        return rig_layout([cal.model.n_parameters for cal in self.calibrations])

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """The rig block's parameters: ``name.lambda``, ..., then ``name.rx`` ... of every camera after the first."""
        out = [f"{n}.{p}" for n, cal in zip(self.names, self.calibrations) for p in cal.model.parameter_names]
        return tuple(out + [f"{n}.{p}" for n in self.names[1:] for p in POSE_NAMES])

    @property
    def rms_px(self) -> float:
        """RMS of the 2-D residual norm over every camera's points used."""
        sq = [np.sum(r[u] ** 2) for r, u in zip(self.residuals_px, self.inliers)]
        return float(np.sqrt(sum(sq) / sum(int(u.sum()) for u in self.inliers)))

    def camera_rms_px(self, c: int) -> float:
        r = self.residuals_px[c][self.inliers[c]]
        return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))

    def intrinsic_slice(self, c: int) -> slice:
        starts, _ = self.layout
        return slice(int(starts[c]), int(starts[c + 1]))

    def rig_pose_covariance(self, c: int) -> np.ndarray:
        """Covariance (6, 6) of camera ``c``'s rig pose ``(rvec, tvec_mm)``; zeros for the reference."""
        _, at = self.layout
        if at[c] < 0:
            return np.zeros((POSE_SIZE, POSE_SIZE))
        k = self.rig_covariance
        return k[at[c] : at[c] + POSE_SIZE, at[c] : at[c] + POSE_SIZE]

    def rig_pose_sigma(self, c: int) -> np.ndarray:
        return np.sqrt(np.diag(self.rig_pose_covariance(c)))

    def intrinsic_covariance(self, c: int) -> np.ndarray:
        s = self.intrinsic_slice(c)
        return self.rig_covariance[s, s]

    def camera_poses(self, c: int) -> tuple[Pose, ...]:
        """Camera ``c``'s camera-from-target pose of each of its views (``calibrations[c].view_ids`` order)."""
        rig = self.rig_poses[c].vector()
        targets = np.array([self.target_poses[v].vector() for v in self.camera_views[c]])
        poses = compose(np.broadcast_to(rig, targets.shape), targets)[0]
        return tuple(Pose.from_arrays(p[:3], p[3:]) for p in poses)

    def camera_covariance(self, c: int) -> CameraCovariance:
        """The joint covariance of camera ``c``'s intrinsics and its composed poses (:meth:`camera_poses`), as a
        single camera's (:class:`~tiltcal.model.covariance.CameraCovariance`): what its projection uncertainty and
        its calibration file use. The intrinsics' block is :meth:`intrinsic_covariance`'s (its fit's spread
        included), the poses following it."""
        starts, at = self.layout
        cov, views = self.covariance, self.camera_views[c]
        intr = self.intrinsic_slice(c)
        rig = self.rig_poses[c].vector()
        targets = np.array([self.target_poses[v].vector() for v in views])
        _, d_rig, d_target = compose(np.broadcast_to(rig, targets.shape), targets)
        k = cov.intrinsic
        cross = cov.cross(views)  # (V_c, G, 6): Cov(rig block, target pose)
        pose = d_target @ cov.pose(views) @ np.swapaxes(d_target, 1, 2)
        with_intr = d_target @ np.swapaxes(cross[:, intr, :], 1, 2)  # (V_c, 6, C)
        if at[c] >= 0:
            r = slice(int(at[c]), int(at[c]) + POSE_SIZE)
            rt = d_rig @ cross[:, r, :] @ np.swapaxes(d_target, 1, 2)
            pose = pose + d_rig @ k[r, r] @ np.swapaxes(d_rig, 1, 2) + rt + np.swapaxes(rt, 1, 2)
            with_intr = with_intr + d_rig @ k[r, intr]
        pose = 0.5 * (pose + np.swapaxes(pose, 1, 2))
        ls = CameraCovariance(self.calibrations[c].model.parameter_names, k[intr, intr], with_intr, pose)
        return ls.with_intrinsic(self.intrinsic_covariance(c))

    def view_rms_px(self, c: int) -> np.ndarray:
        """RMS (V_c,) of each of camera ``c``'s views over its points used (NaN for a view without one)."""
        cal = self.calibrations[c]
        used = self.inliers[c]
        sq = np.bincount(cal.view_of_point[used], np.sum(self.residuals_px[c][used] ** 2, axis=1), len(cal.view_ids))
        n = np.bincount(cal.view_of_point[used], minlength=len(cal.view_ids))
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(sq / n)

    def baseline_mm(self, c: int) -> float:
        """Distance between camera ``c``'s centre and the reference camera's, mm."""
        return float(np.linalg.norm(self.rig_poses[c].tvec_mm))


def calibrate_rig(
    captures: Sequence[PointSet],
    pixel_size_mm: Sequence[float],
    image_sizes: Sequence[tuple[int, int]],
    names: Sequence[str],
    options: CalibrationOptions = DEFAULTS,
) -> RigCalibration:
    """Calibrate a rig of cameras jointly from each camera's points; no initial guess.

    Parameters
    ----------
    captures : one :class:`~tiltcal.model.points.PointSet` per camera
        A view label shared by two cameras is one target pose, seen by both; target points in the target's frame, mm.
    pixel_size_mm : (sx, sy), mm per pixel, every camera's.
    image_sizes : one ``(width, height)`` per camera, px.
    names : the cameras' names (unique), the first the reference.
    options : each camera's calibration options (:class:`~tiltcal.solve.pipeline.CalibrationOptions`): its lens
        model (``"auto"`` chooses per camera) and the rest; the rig holds the target as given (flat) and takes no
        tilt prior.

    Every camera is calibrated alone (:func:`~tiltcal.solve.pipeline.calibrate`), the rig poses start at the
    medoid of the relative poses the shared views give, then one Levenberg-Marquardt refinement estimates every
    camera's intrinsics (those its own fit estimated), every rig pose and every target pose.

    Raises
    ------
    CalibrationError
        One line naming the camera (and the view): a camera that cannot be calibrated alone, a camera that shares
        no view with the others, a view whose points in two cameras cannot be one rigid target pose.
    """
    names = tuple(str(n) for n in names)
    if len(captures) < 2:
        raise CalibrationError("a rig needs two cameras or more")
    if len(set(names)) != len(names) or len(names) != len(captures):
        raise CalibrationError(f"the cameras need one distinct name each, got {list(names)}")
    if options.tilt_prior is not None:
        raise CalibrationError("a tilt prior is not taken by a rig (one prior for every camera's tilt): calibrate "
                               "the cameras alone with it, or the rig without it")
    if options.refine_target:
        raise CalibrationError("a rig holds its target as given: refine the target's points with one camera "
                               "(calibrate --refine-target) and give the rig the points found")
    options = CalibrationOptions(**{**vars(options), "target_warp": False})
    cals = []
    for name, pts, size in zip(names, captures, image_sizes):
        try:
            cals.append(calibrate(pts.points_w, pts.pixels, pts.view, pixel_size_mm, size, view_ids=pts.view_ids,
                                  **vars(options)))
        except CalibrationError as exc:
            raise CalibrationError(f"camera {shorten(name)}: {exc}") from None
    view_ids, camera_views = _rig_views(cals)
    _check_connected(names, camera_views)
    _check_distinct(names, captures)
    rig0, targets0, each = _start(cals, camera_views, len(view_ids))
    data = [_camera_data(cal, pts, cv) for cal, pts, cv in zip(cals, captures, camera_views)]
    start = _Start(data, rig_layout([cal.model.n_parameters for cal in cals]),
                   [cal.intrinsics.vector(cal.model.parameter_names) for cal in cals], rig0, targets0, each)
    fit = _joint_fit(start, ())
    split: list[int] = []  # views set apart (each camera its own target pose), one at a time, the worst first
    while (bad := _disagreeing(fit)) and len(split) < MAX_SPLIT_VIEWS:
        split.append(bad[0].view)
        fit = _joint_fit(start, split)
    for v in split:  # each against the rig of the others: wrong, or only dragged by the wrong ones
        worst = [d for d in _disagreeing(_merged(fit, v)) if d.view == v]
        if worst:
            raise CalibrationError(worst[0].message(names, view_ids, refused=True))
    if split:
        fit = _joint_fit(start, ())
    judged = _disagreeing(fit, warn=True)
    refused = [d for d in judged if d.ratio > RIG_VIEW_RATIO]
    if refused:
        raise CalibrationError(refused[0].message(names, view_ids, refused=True))
    warnings = tuple({"code": "rig-view", "message": d.message(names, view_ids, refused=False), "parameters": []}
                     for d in judged) + _single_shared_views(names, view_ids, camera_views)
    choice_bias = _choice_bias(fit, cals, captures)
    return _result(fit, names, cals, captures, view_ids, camera_views, warnings, choice_bias)


MAX_SPLIT_VIEWS = 5  # at most this many views set apart while the rig is judged (more: the worst is refused)


@dataclass(frozen=True)
class _Start:
    """What every joint fit starts from: the cameras' data, the rig block's layout, the fits alone."""

    data: list[_CameraData]
    layout: tuple[np.ndarray, np.ndarray]
    intrinsics: list[np.ndarray]
    rig: np.ndarray  # (K, 6)
    targets: np.ndarray  # (V, 6)
    each: list[np.ndarray]  # per camera (V_c, 6): its own target poses


@dataclass(frozen=True)
class _JointFit:
    """A joint fit (:func:`_joint_fit`): its vector, normal equations, weighted residuals, the cameras' data (their
    view numbering, split views included) and the free mask."""

    x: np.ndarray
    eq: NormalEquations
    r: np.ndarray
    iterations: int
    converged: bool
    data: list[_CameraData]
    free: np.ndarray
    label: np.ndarray  # (n_views,) the rig's view index of each target pose (a split copy: its view's)
    layout: tuple[np.ndarray, np.ndarray]

    @property
    def n_views(self) -> int:
        return len(self.label)

    @property
    def n_rig(self) -> int:
        starts, at = self.layout
        return int(starts[-1]) + POSE_SIZE * (len(at) - 1)

    def view_costs(self) -> np.ndarray:
        """(K, n_views) each camera's weighted sum of squares of each target pose's points (0 where it sees none)."""
        out = np.zeros((len(self.data), self.n_views))
        first = 0
        for c, d in enumerate(self.data):
            r = self.r[first : first + len(d.problem.view)]
            first += len(d.problem.view)
            out[c] = np.bincount(d.views[d.problem.view], np.sum(r**2, axis=1), self.n_views)
        return out


def _joint_fit(start: _Start, split) -> _JointFit:
    """The joint refinement from ``start``, the views ``split`` (the rig's indices) given one target pose per camera."""
    data, targets, label = [], [start.targets], list(range(len(start.targets)))
    for c, d in enumerate(start.data):
        views = d.views.copy()
        for v in split:
            k = np.flatnonzero(views == v)
            if len(k) and any(v in e.views for e in start.data[:c]):  # not the first camera to see it: its own
                views[k] = len(label)
                targets.append(start.each[c][k])
                label.append(v)
        data.append(replace(d, views=views))
    starts, at = start.layout
    x0 = np.concatenate(start.intrinsics + [start.rig[1:].ravel(), np.vstack(targets).ravel()])
    free = np.ones(len(x0), bool)
    for c, d in enumerate(data):
        free[starts[c] : starts[c + 1]] = d.free
    return _refined(x0, free, data, start.layout, np.array(label))


def _refined(x0, free, data, layout, label: np.ndarray) -> _JointFit:
    starts, at = layout
    n_views = len(label)
    n_rig = int(starts[-1]) + POSE_SIZE * (len(at) - 1)
    evaluate = lambda x, jac: _evaluate(x, jac, data, starts, at, n_rig, n_views)  # noqa: E731
    x, eq, r, iterations, converged = levenberg_marquardt(evaluate, x0, free, 300)
    if _wrap_rotations(x[starts[-1] :].reshape(-1, POSE_SIZE)):
        r, eq = evaluate(x, True)
    return _JointFit(x, eq, r, int(iterations), bool(converged), data, free, label, layout)


def _merged(fit: _JointFit, v: int) -> _JointFit:
    """``fit`` with the split view ``v`` one target pose again, refitted with everything else held."""
    data = [replace(d, views=np.where(fit.label[d.views] == v, v, d.views)) for d in fit.data]
    free = np.zeros(len(fit.x), bool)
    first = fit.n_rig + POSE_SIZE * v
    free[first : first + POSE_SIZE] = True
    return _refined(fit.x, free, data, fit.layout, fit.label)


def _spread(cal: Calibration, model_choice: bool) -> np.ndarray:
    """What a camera's calibration alone adds to its least-squares covariance (C, C) that the rig carries: an estimated
    pitch ratio's share and, with ``model_choice``, the tilt's profile and a mirror minimum's bias (not the bias of a
    term its verdict dropped: the rig judges that itself, :func:`_choice_bias`).

    Not the widening for errors correlated within views (``view_noise``): on the stereo PIV benchmark's white noise
    it widened u0 by 1.17 in the median and the rig poses' sigmas by 20-30 % (RMS z 0.65-0.81, against 0.85-1.03
    without it); the rig's sigmas assume independent corner errors.
    """
    extra = np.zeros_like(cal.refinement.intrinsic_covariance) + cal.nuisance_extra()
    if model_choice and cal.profile is not None:
        extra = extra + cal.profile.extra
    if model_choice and cal.mirror is not None:
        names = cal.model.parameter_names
        d = cal.mirror.intrinsics.vector(names) - cal.intrinsics.vector(names)
        extra = extra + np.outer(d, d)
    return 0.5 * (extra + extra.T)


def _choice_bias(fit: _JointFit, cals, captures) -> np.ndarray | None:
    """The rig's covariance (G, G) of the terms its cameras' verdicts dropped on ambiguous evidence, or None.

    For each camera whose model was chosen (``auto``) and each term its verdict dropped with the term's test below
    ``AMBIGUOUS_P``, the rig is fitted again with that camera's model holding the term (:func:`_with_model`: from
    the rig's answer, the term at zero; the camera alone often leaves it free) and the term tested in the rig, ``F``
    on its two parameters as the camera's own test. Where the rig too leans to the term (``p < AMBIGUOUS_P``) the
    difference ``d`` of the rig block between the two rig fits enters the sigmas, ``d d^T``; where it does not,
    nothing does. Carried from the camera alone instead, the camera's difference moved the relative pose's sigmas to
    4-68 times the least squares' where the rig pins the term down (RMS z 0.64-0.89 on the stereo PIV benchmark).
    """
    starts, at = fit.layout
    n_rig = fit.n_rig
    cost, n_obs = float(np.sum(fit.r**2)), int(fit.r.size)
    bias = None
    for c, cal in enumerate(cals):
        evidence = cal.tilt_evidence
        if cal.model_selection is None or evidence is None:
            continue
        for term in evidence.ambiguous():
            alt = _with_model(fit, cals, captures, c, evidence.models[term])
            q = int(alt.free.sum()) - int(fit.free.sum())
            s2 = float(np.sum(alt.r**2)) / max(n_obs - int(alt.free.sum()), 1)
            f = (cost - float(np.sum(alt.r**2))) / max(q, 1) / max(s2, 1e-300)
            if q != 2 or f_tail(f, q, n_obs - int(alt.free.sum())) >= AMBIGUOUS_P:
                continue
            d = np.zeros(n_rig)
            alt_starts, _ = alt.layout
            for k in range(len(cals)):
                x_k = alt.x[alt_starts[k] : alt_starts[k + 1]]
                names = cals[k].model.parameter_names
                alt_k = alt.data[k].problem.intrinsics(x_k).vector(names)
                d[starts[k] : starts[k + 1]] = alt_k - fit.x[starts[k] : starts[k + 1]]
            d[starts[-1] :] = alt.x[alt_starts[-1] : alt.n_rig] - fit.x[starts[-1] : n_rig]
            d[~fit.free[:n_rig]] = 0.0
            bias = np.outer(d, d) if bias is None else bias + np.outer(d, d)
    return bias


def _with_model(fit: _JointFit, cals, captures, c: int, model: LensModel) -> _JointFit:
    """The rig refitted from ``fit`` with camera ``c`` in ``model`` (its parameters nested in ``model``'s, the others
    started at zero and estimated), on the same points with the same weights: the costs compare."""
    cal, pts = cals[c], captures[c]
    starts, _ = fit.layout
    chosen = cal.model.parameter_names
    intrinsics = fit.data[c].problem.intrinsics(fit.x[starts[c] : starts[c + 1]])
    was_free = dict(zip(chosen, fit.data[c].free))
    rows = np.flatnonzero(_used(cal, pts))
    problem = ReprojectionProblem.from_points(
        pts.points_w[rows], pts.pixels[rows], cal.view_of_point[rows], intrinsics.pixel_size_mm, model, intrinsics
    )
    data = list(fit.data)
    data[c] = replace(data[c], problem=problem, free=np.array([was_free.get(n, True) for n in model.parameter_names]))
    layout = rig_layout([model.n_parameters if k == c else cals[k].model.n_parameters for k in range(len(cals))])
    vectors = [fit.x[starts[k] : starts[k + 1]] for k in range(len(cals))]
    vectors[c] = intrinsics.vector(model.parameter_names)
    x0 = np.concatenate(vectors + [fit.x[starts[-1] :]])
    free = np.ones(len(x0), bool)
    for k, d in enumerate(data):
        free[layout[0][k] : layout[0][k + 1]] = d.free
    return _refined(x0, free, data, layout, fit.label)


def _rig_views(cals: Sequence[Calibration]) -> tuple[tuple[str, ...], tuple[np.ndarray, ...]]:
    """The rig's view labels (first appearance over the cameras in order) and each camera's views' indices."""
    index: dict[str, int] = {}
    for cal in cals:
        for label in cal.view_ids:
            index.setdefault(label, len(index))
    return tuple(index), tuple(np.array([index[v] for v in cal.view_ids], int) for cal in cals)


def _check_connected(names: Sequence[str], camera_views: Sequence[np.ndarray]) -> None:
    """Refuse a camera without a view label shared with the reference camera's group: its rig pose is unknown."""
    reached, grow = {0}, True
    while grow:
        seen = set(np.concatenate([camera_views[c] for c in reached]).tolist())
        more = {c for c, v in enumerate(camera_views) if c not in reached and seen & set(v.tolist())}
        reached |= more
        grow = bool(more)
    for c, views in enumerate(camera_views):
        if c in reached:
            continue
        others = set(np.concatenate([v for k, v in enumerate(camera_views) if k != c]).tolist())
        alone = not others & set(views.tolist())
        raise CalibrationError(
            f"camera {shorten(names[c])} shares no view label with "
            + ("any other camera" if alone else f"camera {shorten(names[0])} or the cameras that share one with it")
            + ": its pose in the rig is undetermined (a view label shared by two cameras is one target pose)"
        )


def _check_distinct(names: Sequence[str], captures: Sequence[PointSet]) -> None:
    """Refuse two cameras with the same pixels in the same views (one CSV given twice: a rig of one camera)."""
    for a in range(len(captures)):
        for b in range(a + 1, len(captures)):
            pa, pb = captures[a], captures[b]
            if pa.pixels.shape == pb.pixels.shape and np.array_equal(pa.pixels, pb.pixels) and np.array_equal(
                    np.asarray(pa.view_ids)[pa.view], np.asarray(pb.view_ids)[pb.view]):
                raise CalibrationError(f"cameras {shorten(names[a])} and {shorten(names[b])} have the same pixels in "
                                       "the same views: one camera's points given twice?")


def _single_shared_views(names, view_ids, camera_views) -> tuple[dict, ...]:
    """A ``rig-single-view`` warning for each view that is the only one a camera shares with the others: the rig
    poses rest on that view alone, and a wrong label there (another pose under its label) cannot be detected."""
    alone: dict[int, list[str]] = {}
    for c, views in enumerate(camera_views):
        others = set(np.concatenate([v for k, v in enumerate(camera_views) if k != c]).tolist())
        shared = sorted(others & set(views.tolist()))
        if len(shared) == 1:
            alone.setdefault(shared[0], []).append(shorten(names[c]))
    return tuple(
        {"code": "rig-single-view", "parameters": [],
         "message": f"camera{'s' if len(cams) > 1 else ''} {' and '.join(cams)} share{'' if len(cams) > 1 else 's'} "
                    f"one view only with the others ('{shorten(view_ids[v])}'): the rig's poses rest on it, and a "
                    "wrong label there cannot be detected; share two views or more"}
        for v, cams in alone.items()
    )


def _start(cals, camera_views, n_views: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Rig poses (K, 6), target poses (V, 6) and each camera's own target poses (V_c, 6) from its fit alone.

    Each camera's rig pose is the medoid of the relative poses ``P_cv o P_av^-1`` of the views it shares with a
    camera ``a`` already placed (breadth-first from the reference): a view labelled wrongly does not move it.
    A target pose comes from the first camera that sees it.
    """
    poses = [np.array([p.vector() for p in cal.poses]) for cal in cals]
    rig = np.full((len(cals), POSE_SIZE), np.nan)
    rig[0] = 0.0
    placed = [0]
    while len(placed) < len(cals):
        for c in range(len(cals)):
            if not np.isnan(rig[c, 0]):
                continue
            for a in placed:
                shared, in_c, in_a = np.intersect1d(camera_views[c], camera_views[a], return_indices=True)
                if len(shared):
                    relative = compose(poses[c][in_c], invert(poses[a][in_a]))[0]  # camera c from camera a
                    rig[c] = compose(_medoid(relative), rig[a])[0]
                    placed.append(c)
                    break
    each = [compose(np.broadcast_to(invert(rig[c]), poses[c].shape), poses[c])[0] for c in range(len(cals))]
    targets = np.full((n_views, POSE_SIZE), np.nan)
    for c in reversed(range(len(cals))):  # the first camera that sees a view writes it last
        targets[camera_views[c]] = each[c]
    return rig, targets, each


def _medoid(poses: np.ndarray) -> np.ndarray:
    """The pose (6,) of ``poses`` (n, 6) nearest all the others: rotation angle times the distance plus translation."""
    scale = max(float(np.median(np.linalg.norm(poses[:, 3:], axis=1))), 1e-12)
    r = rodrigues(poses[:, :3])
    cos = np.clip((np.einsum("aij,bij->ab", r, r) - 1.0) / 2.0, -1.0, 1.0)
    dist = np.arccos(cos) * scale + np.linalg.norm(poses[:, None, 3:] - poses[None, :, 3:], axis=2)
    return poses[int(np.argmin(dist.sum(axis=1)))]


def _used(cal: Calibration, pts: PointSet) -> np.ndarray:
    """(N,) bool: the points the camera's fit used, each distinct row once (as calibrate counts them)."""
    used = np.zeros(len(cal.view_of_point), bool)
    used[distinct_rows(pts.view, pts.points_w, pts.pixels)[0]] = True
    return used if cal.inliers is None else used & cal.inliers


def _camera_data(cal: Calibration, pts: PointSet, views: np.ndarray) -> _CameraData:
    """The camera's points used (each distinct row once), its problem and its weight (its fit's noise variance,
    inverted)."""
    rows = np.flatnonzero(_used(cal, pts))
    problem = ReprojectionProblem.from_points(
        pts.points_w[rows], pts.pixels[rows], cal.view_of_point[rows], cal.intrinsics.pixel_size_mm, cal.model,
        cal.intrinsics,
    )
    if problem.n_views != len(cal.view_ids):
        raise CalibrationError("a view without points used")  # calibrate keeps points in every view
    weight = 1.0 / max(cal.refinement.parameter_covariance.noise_variance, 1e-24)
    alone = weight * np.bincount(cal.view_of_point[rows], np.sum(cal.refinement.residuals_px[rows] ** 2, axis=1),
                                 len(cal.view_ids))
    return _CameraData(problem, views, weight, cal.refinement.free[: cal.model.n_parameters], alone)


def _all_residuals(cal: Calibration, pts: PointSet, intrinsics: Intrinsics, poses: np.ndarray) -> np.ndarray:
    """Measured minus projected (N, 2) of every point of the camera (outliers included), in its input order."""
    problem = ReprojectionProblem.from_points(
        pts.points_w, pts.pixels, cal.view_of_point, intrinsics.pixel_size_mm, cal.model, intrinsics
    )
    return problem.residuals(intrinsics, [Pose.from_arrays(p[:3], p[3:]) for p in poses])


def _evaluate(x, jacobian: bool, data: Sequence[_CameraData], starts, at, n_rig: int, n_views: int):
    """Weighted residuals of every camera (stacked) and the rig's normal equations (module docstring)."""
    rs = []
    u = np.zeros((n_rig, n_rig))
    w = np.zeros((n_views, n_rig, POSE_SIZE))
    v = np.zeros((n_views, POSE_SIZE, POSE_SIZE))
    g_c, g_p = np.zeros(n_rig), np.zeros((n_views, POSE_SIZE))
    for c, d in enumerate(data):
        xc, d_rig, d_target = _camera_vector(x, d, c, starts, at, n_rig)
        weights = np.full(len(d.problem.view), d.weight)
        r, eq = d.problem.evaluate(xc, jacobian, weights)
        rs.append(r)
        if eq is None:
            continue
        i = slice(int(starts[c]), int(starts[c + 1]))
        # chain rule: the kernel's pose columns times d pose / d target (and d pose / d rig pose)
        u[i, i] += eq.u
        w[d.views, i, :] += eq.w @ d_target
        v[d.views] += np.swapaxes(d_target, 1, 2) @ eq.v @ d_target
        g_c[i] += eq.g_c
        g_p[d.views] += np.einsum("vji,vj->vi", d_target, eq.g_p)
        if at[c] >= 0:
            p = slice(int(at[c]), int(at[c]) + POSE_SIZE)
            wr = eq.w @ d_rig  # (V_c, C, 6)
            vr = eq.v @ d_rig  # (V_c, 6, 6)
            u[i, p] += wr.sum(axis=0)
            u[p, i] += wr.sum(axis=0).T
            u[p, p] += np.einsum("vji,vjk->ik", d_rig, vr)
            w[d.views, p, :] += np.swapaxes(vr, 1, 2) @ d_target
            g_c[p] += np.einsum("vji,vj->i", d_rig, eq.g_p)
    r = np.vstack(rs)
    return r, (NormalEquations(u, w, v, g_c, g_p) if jacobian else None)


def _camera_vector(x, d: _CameraData, c: int, starts, at, n_rig: int):
    """Camera ``c``'s kernel vector ``[its intrinsics | its composed poses]`` and the composition's derivatives."""
    targets = x[n_rig:].reshape(-1, POSE_SIZE)[d.views]
    rig = np.zeros(POSE_SIZE) if at[c] < 0 else x[at[c] : at[c] + POSE_SIZE]
    poses, d_rig, d_target = compose(np.broadcast_to(rig, targets.shape), targets)
    return np.concatenate([x[starts[c] : starts[c + 1]], poses.ravel()]), d_rig, d_target


@dataclass(frozen=True)
class _Disagreement:
    """A view whose cameras do not share one target pose beyond chance (:func:`_disagreeing`)."""

    view: int
    rise: float  # the weighted cost's rise from the cameras' fits alone
    dof: int
    p: float
    worst: int  # the camera whose RMS of the view rose most
    ratio: float  # that RMS over its fit alone's
    others: tuple[int, ...]

    def message(self, names, view_ids, refused: bool) -> str:
        others = ", ".join(shorten(names[c]) for c in self.others)
        what = (
            f"view {shorten(view_ids[self.view])!r}: camera {shorten(names[self.worst])}'s points and camera(s) "
            f"{others}'s do not fit one rigid target pose (chi-square rise {self.rise:.4g} for {self.dof} dof, "
            f"p = {self.p:.2g}; camera {shorten(names[self.worst])}'s RMS of the view {self.ratio:.3g} times its own "
            "fit's)"
        )
        if refused:
            return (f"{what}: one label for two target poses (images not taken together, labels that differ between "
                    "the cameras) or target coordinates in different frames")
        return (f"{what}: the target moved between the exposures, or the detections' errors are correlated; the "
                "rig's sigmas assume the cameras agree")


def _disagreeing(fit: _JointFit, warn: bool = False) -> list[_Disagreement]:
    """The views whose cameras cannot share one rigid target pose, the largest rise first.

    For a view seen by ``k`` cameras, the rise of the weighted cost from the cameras' fits alone to the rig's is
    about chi-square with ``6 (k - 1)`` degrees of freedom (the poses the rig ties together). Refused (returned):
    beyond the tail ``RIG_VIEW_P`` with a camera's RMS of the view ``RIG_VIEW_RATIO`` times its own fit's (the
    error it prevents: one label given to two target poses, unsynchronised or relabelled images, target points in
    different frames, which pull the rig pose off). With ``warn``, every view beyond the tail (a target that moved
    during the exposures, correlated detection errors: the ``rig-view`` warning).
    """
    cost = fit.view_costs()
    alone = np.zeros_like(cost)
    seen = np.zeros(cost.shape, bool)
    for c, d in enumerate(fit.data):
        alone[c, d.views] = d.alone
        seen[c, d.views] = True
    out = []
    for v in np.flatnonzero(seen.sum(axis=0) > 1):
        cams = np.flatnonzero(seen[:, v])
        rise = float(np.sum(cost[cams, v] - alone[cams, v]))
        dof = POSE_SIZE * (len(cams) - 1)
        p = chi2_tail(dof, max(rise, 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.sqrt(cost[cams, v] / alone[cams, v])
        worst = int(cams[np.nanargmax(ratio)])
        if p < RIG_VIEW_P and (warn or np.nanmax(ratio) > RIG_VIEW_RATIO):
            others = tuple(int(c) for c in cams if c != worst)
            out.append(_Disagreement(int(fit.label[v]), rise, dof, p, worst, float(np.nanmax(ratio)), others))
    return sorted(out, key=lambda d: -d.rise)


def _result(fit: _JointFit, names, cals, captures, view_ids, camera_views, warnings, choice_bias) -> RigCalibration:
    """The :class:`RigCalibration` of a joint fit without split views."""
    starts, at = fit.layout
    n_rig = fit.n_rig
    n_obs = sum(2 * len(d.problem.view) for d in fit.data)
    s2 = float(np.sum(fit.r**2)) / max(n_obs - int(fit.free.sum()), 1)
    covariance = fit.eq.free(fit.free).covariance(s2)
    intr = tuple(d.problem.intrinsics(fit.x[starts[c] : starts[c + 1]]) for c, d in enumerate(fit.data))
    rig = fit.x[starts[-1] : n_rig].reshape(-1, POSE_SIZE)
    targets = fit.x[n_rig:].reshape(-1, POSE_SIZE)
    rig_poses = (Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),) + tuple(Pose.from_arrays(p[:3], p[3:]) for p in rig)
    every_rig = np.vstack([np.zeros(POSE_SIZE), rig])
    composed = [compose(np.broadcast_to(every_rig[c], targets[cv].shape), targets[cv])[0]
                for c, cv in enumerate(camera_views)]
    residuals = tuple(_all_residuals(*a) for a in zip(cals, captures, intr, composed))
    inliers = tuple(_used(cal, pts) for cal, pts in zip(cals, captures))
    return RigCalibration(
        tuple(names), tuple(cals), intr, rig_poses, view_ids,
        tuple(Pose.from_arrays(p[:3], p[3:]) for p in targets), camera_views, residuals, inliers,
        tuple(float(np.sqrt(1.0 / d.weight)) for d in fit.data), covariance, fit.iterations, fit.converged, warnings,
        tuple(_spread(cal, True) for cal in cals), tuple(_spread(cal, False) for cal in cals), choice_bias,
    )


@dataclass(frozen=True)
class RigPoints:
    """Points triangulated by a rig (:func:`triangulate_rig`); NaN rows where a point could not be triangulated.

    ``points_mm`` (P, 3) in the reference camera's frame; ``covariance_mm2`` (P, 3, 3), the pixel noise's part plus
    the rig's; ``sigma_mm`` (P,) the RMS 3-D error ``sqrt(trace)``, and its two parts ``sigma_pixels_mm`` (the
    measurement's noise: independent between points) and ``sigma_rig_mm`` (the calibration's: shared by nearby
    points, a displacement between two exposures does not carry it); ``rms_px`` (P,) each point's reprojection
    RMS and ``p_value`` (P,) its chi-square tail under the pixel noise (a wrong correspondence: tiny);
    ``n_cameras`` and ``converged`` (P,).
    """

    points_mm: np.ndarray
    covariance_mm2: np.ndarray
    sigma_mm: np.ndarray
    sigma_pixels_mm: np.ndarray
    sigma_rig_mm: np.ndarray
    rms_px: np.ndarray
    p_value: np.ndarray
    n_cameras: np.ndarray
    converged: np.ndarray


def triangulate_rig(
    intrinsics: Sequence[Intrinsics], models: Sequence[LensModel], rig_poses: Sequence[Pose],
    noise_px: Sequence[float], covariance: np.ndarray, point: np.ndarray, camera: np.ndarray, pixels: np.ndarray,
) -> RigPoints:
    """Triangulate pixels seen by two or more cameras of a rig, with the uncertainty of the pixels and of the rig.

    ``noise_px`` is each camera's noise sigma of the pixels measured (their weights and the pixel part of the
    covariance); ``covariance`` (G, G) the rig block's (:func:`rig_layout`: every camera's ``models[c]`` intrinsics,
    then the rig poses after the first; :attr:`RigCalibration.fit_covariance`). The points come from
    :func:`tiltcal.solve.triangulate.triangulate` (the exact forward model, no iterative undistortion); their
    covariance is the pixel noise's ``(J^T W J)^-1`` plus ``D K D^T``, ``D`` the derivative of the points by the rig
    block (central differences of the solve restarted at the points, a step of 1e-3 sigma).
    """
    noise_px = [float(n) for n in noise_px]
    tri = triangulate(intrinsics, rig_poses, point, camera, pixels, noise_px)
    starts, at = rig_layout([m.n_parameters for m in models])
    theta = np.concatenate([i.vector(m.parameter_names) for i, m in zip(intrinsics, models)]
                           + [p.vector() for p in rig_poses[1:]])
    sigma = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    ok = tri.converged
    d = np.zeros((len(tri.points_mm), 3, len(theta)))

    def solved(x: np.ndarray) -> np.ndarray:
        intr = [Intrinsics.from_vector(x[starts[c] : starts[c + 1]], i.pixel_size_mm, m.parameter_names, i)
                for c, (i, m) in enumerate(zip(intrinsics, models))]
        poses = [rig_poses[0]] + [Pose.from_arrays(x[a : a + 3], x[a + 3 : a + 6]) for a in at[1:]]
        start = np.where(ok[:, None], tri.points_mm, 0.0)
        return triangulate(intr, poses, point, camera, pixels, noise_px, start, iterations=5).points_mm

    for j in np.flatnonzero(sigma > 0):
        h = 1e-3 * sigma[j]
        step = np.zeros_like(theta)
        step[j] = h
        d[:, :, j] = (solved(theta + step) - solved(theta - step)) / (2.0 * h)
    from_rig = d @ covariance @ np.swapaxes(d, 1, 2)
    cov = tri.covariance_mm2 + from_rig
    cov[~ok] = np.nan
    chi2 = np.zeros(len(ok))
    for c, (intr, pose) in enumerate(zip(intrinsics, rig_poses)):
        m = np.asarray(camera) == c
        r = np.asarray(pixels, float)[m] - project(intr, pose, np.nan_to_num(tri.points_mm[np.asarray(point)[m]]))
        chi2 += np.bincount(np.asarray(point)[m], np.sum(r**2, axis=1) / noise_px[c] ** 2, len(ok))
    dof = 2 * np.bincount(np.asarray(point), minlength=len(ok)) - 3
    p = np.full(len(ok), np.nan)
    for k in np.unique(dof[ok]):  # a handful of camera counts
        at_k = ok & (dof == k)
        p[at_k] = chi2_tail(int(k), chi2[at_k])
    trace = lambda a: np.sqrt(np.where(ok, np.trace(a, axis1=1, axis2=2), np.nan))  # noqa: E731
    return RigPoints(tri.points_mm, cov, trace(cov), trace(tri.covariance_mm2), trace(from_rig), tri.rms_px, p,
                     tri.n_cameras, ok)
