"""The rig file: the one module that writes and reads tiltcal's rig JSON (``tiltcal rig calibrate``).

Schema (``tiltcal-rig/1``; angles in radians in rotation vectors, lengths in mm)::

    schema          "tiltcal-rig/1"
    cameras         [{name, ...every key of the calibration JSON (tiltcal-calibration/1) of that camera...,
                      rig_pose: {rvec, tvec_mm, rvec_sigma, tvec_sigma_mm}, noise_px}], in the order given;
                    rig_pose is the camera-from-reference transform P_c = R P_ref + t, the reference being
                    the first camera (its rig_pose the identity, sigmas 0); noise_px the camera's noise sigma (the
                    weight of its residuals). The intrinsics, views (poses composed: rig pose after target
                    pose), uncertainty, covariance and projection_uncertainty are the joint fit's; model_selection,
                    tilt_evidence and the warnings are the camera's own data's (its calibration alone)
    target_poses    {label: {rvec, tvec_mm, rvec_sigma, tvec_sigma_mm}}: reference-from-target, per view label
    rms_px          RMS of the 2-D residual norm over every camera's points used
    baseline_mm     {name: distance from the reference camera's centre}, every camera after the first
    opencv_stereo   {name: {R, T, E, F}}, every camera after the first: what cv2.stereoCalibrate returns for
                    (first camera, that camera): P_2 = R P_1 + T, E = [T]x R, F = K2^-T E K1^-1 / its (2, 2)
    covariance      {parameters: ["cam.lambda", ..., "cam.rx", ...], matrix}: the joint covariance of every
                    camera's intrinsics and every rig pose after the first (library units: mm, px, rad), of the
                    fit: without the model choice's spread (RigCalibration.fit_covariance), what moves the rays
                    and what triangulate uses; the sigmas in rig_pose and uncertainty include it
    refinement      {iterations, converged}
    warnings        [{code, message, parameters}]: the rig's own (rig-view)
    elapsed_s       wall time (optional)

A bad file is one line naming the file and the key (``cameras[1].rig_pose.rvec: ...``): among the checks, the
reference camera's ``rig_pose`` the identity, every other camera away from it (a baseline above 0), ``noise_px``
within [1e-9, 1e3] px, the covariance's entries within 1e30.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from tiltcal.base.atomic import write_json
from tiltcal.base.errors import InputError
from tiltcal.base.files import read_json_document
from tiltcal.formats import json_values as jv
from tiltcal.formats.calibration_file import MAX_FILE_BYTES, CalibrationFile, pose_vectors
from tiltcal.model.camera import Pose, to_opencv
from tiltcal.model.covariance import check_covariance
from tiltcal.model.rotations import skew

__all__ = ["SCHEMA", "RigCamera", "RigFile", "opencv_stereo", "is_rig_file"]

SCHEMA = "tiltcal-rig/1"
_RIG_KEYS = ("name", "rig_pose", "noise_px")
MIN_NOISE_PX, MAX_NOISE_PX = 1e-9, 1e3  # a camera's noise sigma: the weights of triangulation (its squares inverted)
MAX_COVARIANCE = 1e30  # beyond it a product of two entries overflows (the sigmas would come out NaN)


@dataclass(frozen=True)
class RigCamera:
    """One camera of a rig file: its name, calibration (the joint fit's values), rig pose and its sigma (6,)."""

    name: str
    calibration: CalibrationFile
    rig_pose: Pose
    rig_pose_sigma: tuple[float, ...]
    noise_px: float


@dataclass(frozen=True)
class RigFile:
    """Everything a rig JSON holds, typed (module docstring); ``covariance`` (G, G) over ``parameters``."""

    cameras: tuple[RigCamera, ...]
    view_ids: tuple[str, ...]
    target_poses: tuple[Pose, ...]
    target_pose_sigma: np.ndarray  # (V, 6)
    rms_px: float
    parameters: tuple[str, ...]
    covariance: np.ndarray
    iterations: int = 0
    converged: bool = True
    warnings: tuple[dict, ...] = ()
    elapsed_s: float | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, key: str) -> int:
        """The index of a camera given by name or by index (as text)."""
        if key in self.names:
            return self.names.index(key)
        if key.isdigit() and int(key) < len(self.cameras):
            return int(key)
        raise ValueError(f"no camera {key!r} (the rig's: {', '.join(self.names)}, or 0..{len(self.cameras) - 1})")

    @classmethod
    def from_rig(cls, rig, elapsed_s: float | None = None, uncertainty_distance_mm: float | None = None) -> RigFile:
        """The document of a :class:`~tiltcal.solve.rig.RigCalibration`."""
        cams = []
        for c, cal in enumerate(rig.calibrations):
            cf = CalibrationFile.from_calibration(cal).refitted(
                rig.intrinsics[c], rig.camera_poses(c), rig.residuals_px[c], cal.view_of_point, rig.inliers[c],
                rig.camera_covariance(c), rig.iterations, rig.converged, uncertainty_distance_mm,
            )
            sigma = tuple(float(s) for s in rig.rig_pose_sigma(c))
            cams.append(RigCamera(rig.names[c], cf, rig.rig_poses[c], sigma, float(rig.noise_px[c])))
        target_sigma = np.sqrt(np.diagonal(rig.covariance.pose(), axis1=1, axis2=2))
        return cls(
            tuple(cams), rig.view_ids, rig.target_poses, target_sigma, rig.rms_px, rig.parameter_names,
            rig.fit_covariance, rig.iterations, rig.converged, rig.warnings, elapsed_s,
        )

    def opencv_stereo(self, c: int) -> dict[str, np.ndarray]:
        """``R, T, E, F`` of (first camera, camera ``c``) as ``cv2.stereoCalibrate`` returns them."""
        k1, _ = to_opencv(self.cameras[0].calibration.intrinsics)
        k2, _ = to_opencv(self.cameras[c].calibration.intrinsics)
        return opencv_stereo(k1, k2, self.cameras[c].rig_pose)

    def to_dict(self) -> dict:
        """The JSON document (module docstring); :meth:`from_dict` reads it back."""
        cameras = []
        for cam in self.cameras:
            doc = {"name": cam.name, **cam.calibration.to_dict()}
            doc["rig_pose"] = _pose_record(cam.rig_pose, cam.rig_pose_sigma)
            doc["noise_px"] = float(cam.noise_px)
            cameras.append(doc)
        out = {
            "schema": SCHEMA,
            "cameras": cameras,
            "target_poses": {v: _pose_record(p, s) for v, p, s in zip(self.view_ids, self.target_poses,
                                                                       self.target_pose_sigma)},
            "rms_px": float(self.rms_px),
            "baseline_mm": {c.name: float(np.linalg.norm(c.rig_pose.tvec_mm)) for c in self.cameras[1:]},
            "opencv_stereo": {
                cam.name: {k: v.tolist() for k, v in self.opencv_stereo(c).items()}
                for c, cam in enumerate(self.cameras) if c
            },
            "covariance": {"parameters": list(self.parameters), "matrix": self.covariance.tolist()},
            "refinement": {"iterations": int(self.iterations), "converged": bool(self.converged)},
            "warnings": [dict(w) for w in self.warnings],
        }
        if self.elapsed_s is not None:
            out["elapsed_s"] = float(self.elapsed_s)
        return out

    @classmethod
    def from_dict(cls, doc: dict) -> RigFile:
        """Inverse of :meth:`to_dict`; ``KeyError``, ``TypeError`` or ``ValueError`` naming the key on a bad document.

        ``baseline_mm`` and ``opencv_stereo`` are derived from the cameras and are not read back.
        """
        doc = jv.json_object(doc, "the document")
        if doc.get("schema") != SCHEMA:
            raise ValueError(f"schema: {jv.shown(doc.get('schema'))}, expected {SCHEMA!r}")
        listed = jv.json_list(jv.member(doc, "cameras"), "cameras")
        if len(listed) < 2:
            raise ValueError(f"cameras: {len(listed)} camera(s), a rig has two or more")
        cams = tuple(_camera(c, f"cameras[{i}]") for i, c in enumerate(listed))
        if len({c.name for c in cams}) != len(cams):
            raise ValueError("cameras: two cameras share a name")
        if np.any(cams[0].rig_pose.vector() != 0):
            raise ValueError("cameras[0].rig_pose: the reference camera's pose in the rig is the identity (rvec and "
                             f"tvec_mm zeros), got {jv.shown(cams[0].rig_pose.vector().tolist())}")
        for i, cam in enumerate(cams[1:], 1):
            if not np.linalg.norm(cam.rig_pose.tvec_mm) > 0:
                raise ValueError(f"cameras[{i}].rig_pose.tvec_mm: a camera at the reference's centre (baseline 0)")
        targets = jv.json_object(jv.member(doc, "target_poses"), "target_poses")
        poses = [_pose(p, f"target_poses.{jv.label(v, 'target_poses')}") for v, p in targets.items()]
        cov = jv.json_object(jv.member(doc, "covariance"), "covariance")
        names = tuple(jv.text(x, "covariance.parameters") for x in jv.json_list(
            jv.member(cov, "parameters", "covariance"), "covariance.parameters"))
        expected = tuple(f"{c.name}.{p}" for c in cams for p in c.calibration.model.parameter_names)
        if names[: len(expected)] != expected or len(names) != len(expected) + 6 * (len(cams) - 1):
            raise ValueError("covariance.parameters: not the cameras' intrinsics then their rig poses")
        try:
            matrix = np.array(jv.member(cov, "matrix", "covariance"), dtype=float)
        except (TypeError, ValueError):
            raise ValueError("covariance.matrix: expected an array of numbers") from None
        if matrix.shape != (len(names),) * 2 or not np.all(np.isfinite(matrix)):
            raise ValueError(f"covariance.matrix: expected {len(names)} x {len(names)} finite numbers")
        check_covariance(matrix, "covariance.matrix")
        if not np.abs(matrix).max(initial=0.0) <= MAX_COVARIANCE:
            raise ValueError(f"covariance.matrix: an entry beyond {MAX_COVARIANCE:g} (a variance no calibration gives)")
        ref = jv.json_object(doc.get("refinement") or {}, "refinement")
        warnings = jv.json_list(doc.get("warnings", []), "warnings")
        return cls(
            cams,
            tuple(targets),
            tuple(p for p, _ in poses),
            np.array([s for _, s in poses], float).reshape(-1, 6),
            jv.nonnegative(jv.member(doc, "rms_px"), "rms_px"),
            names,
            matrix,
            jv.count(ref.get("iterations", 0), "refinement.iterations"),
            jv.flag(ref.get("converged", True), "refinement.converged"),
            tuple(dict(jv.json_object(w, f"warnings[{i}]")) for i, w in enumerate(warnings)),
            None if doc.get("elapsed_s") is None else jv.nonnegative(doc["elapsed_s"], "elapsed_s"),
        )

    def save(self, path: str | os.PathLike) -> None:
        """Write the JSON atomically (a temporary file beside ``path``, renamed)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> RigFile:
        """Read a rig JSON; :class:`~tiltcal.base.errors.InputError` naming the file and the key otherwise."""
        return read_json_document(path, MAX_FILE_BYTES, "a rig file", "tiltcal rig", cls.from_dict)


def is_rig_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a JSON document of this schema (an unreadable file: False, for its own reader to name)."""
    try:
        return read_json_document(path, MAX_FILE_BYTES, "a JSON file", "JSON document",
                                  lambda doc: isinstance(doc, dict) and doc.get("schema") == SCHEMA)
    except InputError:
        return False


def opencv_stereo(k1: np.ndarray, k2: np.ndarray, pose: Pose) -> dict[str, np.ndarray]:
    """``R, T, E, F`` of ``cv2.stereoCalibrate`` for camera matrices ``k1``, ``k2`` (3, 3) and camera 2's pose in
    camera 1's frame (``P_2 = R P_1 + T``): ``E = [T]x R``, ``F = K2^-T E K1^-1`` scaled to ``F[2, 2] = 1``."""
    r, t = pose.matrix, np.asarray(pose.tvec_mm, float)
    e = skew(t) @ r
    f = np.linalg.inv(k2).T @ e @ np.linalg.inv(k1)
    if abs(f[2, 2]) > 0:
        f = f / f[2, 2]
    return {"R": r, "T": t.reshape(3, 1), "E": e, "F": f}


def _pose_record(pose: Pose, sigma) -> dict:
    return {
        "rvec": [float(t) for t in pose.rvec],
        "tvec_mm": [float(t) for t in pose.tvec_mm],
        "rvec_sigma": [float(s) for s in sigma[:3]],
        "tvec_sigma_mm": [float(s) for s in sigma[3:]],
    }


def _pose(p, key: str) -> tuple[Pose, tuple[float, ...]]:
    p = jv.json_object(p, key)
    rvec, tvec = pose_vectors(p, key)
    sigma = tuple(
        jv.nonnegative(x, f"{key}.{name}")
        for name in ("rvec_sigma", "tvec_sigma_mm")
        for x in jv.numbers(p.get(name, [None] * 3), 3, f"{key}.{name}")
    )
    return Pose.from_arrays(rvec, tvec), sigma


def _camera(c, key: str) -> RigCamera:
    c = jv.json_object(c, key)
    name = jv.label(jv.member(c, "name", key), f"{key}.name")
    pose, sigma = _pose(jv.member(c, "rig_pose", key), f"{key}.rig_pose")
    noise = jv.nonnegative(jv.member(c, "noise_px", key), f"{key}.noise_px")
    if not MIN_NOISE_PX <= noise <= MAX_NOISE_PX:
        raise ValueError(f"{key}.noise_px: expected a noise sigma within [{MIN_NOISE_PX:g}, {MAX_NOISE_PX:g}] px, "
                         f"got {jv.shown(noise)}")
    try:
        cf = CalibrationFile.from_dict({k: v for k, v in c.items() if k not in _RIG_KEYS})
    except KeyError as exc:
        raise ValueError(f"{key}: missing key {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{key}.{exc}") from None
    return RigCamera(name, cf, pose, sigma, noise)
