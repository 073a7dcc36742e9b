"""Exporting a calibration for other tools.

``opencv-yaml``: what ``cv2.FileStorage`` reads, with the keys of OpenCV's camera-calibration
tutorial: ``nr_of_frames``, ``image_width``, ``image_height``, ``camera_matrix`` (3x3),
``distortion_coefficients`` (1x14, the tilted model's order ``k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4
tauX tauY``), ``avg_reprojection_error`` (px, RMS over the points used), ``per_view_reprojection_errors``
(Vx1, each view's RMS), ``extrinsic_parameters`` (Vx6, each view's ``rvec`` then ``tvec``, the pose
``cv2.projectPoints`` takes), ``calibration_flags`` (the ``cv2.calibrateCamera`` flags of the same
model, OpenCV's names joined by ``" | "``, as :func:`tiltcal.formats.calibration_file.opencv_flags`); plus
``lens_model`` (tiltcal's model name, e.g. ``k3+tangential+tilt``), ``pixel_size_mm`` and ``rms_px``
for the record. The 14 coefficients always describe the camera (those outside the model are held, 0).

``UNDISTORTED_CAMERA_FILE`` (``camera_matrix.yml``, written by ``tiltcal undistort`` beside its images):
the pinhole camera of the undistorted images in the same keys, ``image_width``, ``image_height``,
``camera_matrix`` and ``distortion_coefficients`` (1x5 zeros), plus ``alpha`` (``-1`` for the default
camera) and ``source`` (the calibration it came from): ``cv2.FileStorage`` and ``tiltcal import-opencv``
read it.

``tiltcal rig export --format opencv`` (:func:`stereo_yaml`): OpenCV's stereo calibration file of two cameras of
a rig, ``M1 D1 M2 D2 R T E F`` as ``cv2.stereoCalibrate`` returns them (camera 2 from camera 1: ``P_2 = R P_1 +
T``; ``D`` the 14 coefficients above) and ``R1 R2 P1 P2 Q`` as ``cv2.stereoRectify`` returns them for the first
camera's image size, ``alpha`` and its flags (``CALIB_ZERO_DISPARITY`` or 0), plus ``image_width``,
``image_height``, ``camera_1``, ``camera_2`` (the names), ``alpha``, ``rectify_flags`` (the integer passed to
``stereoRectify``: ``cv2.CALIB_ZERO_DISPARITY``, 1024, or 0). ``F`` maps undistorted
pixels (``cv2.undistortPoints`` with ``P = M``), as OpenCV's.
"""

from __future__ import annotations

import os

import numpy as np

from tiltcal.base.atomic import write_text
from tiltcal.formats.calibration_file import CalibrationFile, opencv_flags
from tiltcal.formats.rig_file import RigFile, opencv_stereo
from tiltcal.model.camera import Pose, to_opencv
from tiltcal.solve.rig import compose, invert

__all__ = [
    "EXPORT_FORMATS",
    "UNDISTORTED_CAMERA_FILE",
    "opencv_yaml",
    "write_opencv_yaml",
    "export",
    "undistorted_camera_yaml",
    "RIG_EXPORT_FORMATS",
    "stereo_yaml",
]

EXPORT_FORMATS = ("opencv-yaml",)
RIG_EXPORT_FORMATS = ("opencv",)
UNDISTORTED_CAMERA_FILE = "camera_matrix.yml"


def _memory_yaml():
    import cv2  # deferred: start-up time

    return cv2.FileStorage(".yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)


def write_opencv_yaml(cf: CalibrationFile, path: str | os.PathLike) -> None:
    """Write ``cf`` for ``cv2.FileStorage`` (atomically: a temporary file beside ``path``, renamed).

    OpenCV formats the document in memory and tiltcal writes the file: OpenCV never opens a path, so
    none can crash it (a path that is not UTF-8) or make it log to stderr (a file it cannot open),
    and a write error is the one-line ``OSError`` of :func:`tiltcal.base.atomic.write_text` naming ``path``.
    """
    write_text(path, opencv_yaml(cf))


def opencv_yaml(cf: CalibrationFile) -> str:
    """The text of the ``opencv-yaml`` export of ``cf`` (the module docstring lists its keys)."""
    k, d = to_opencv(cf.intrinsics)
    fs = _memory_yaml()
    fs.write("nr_of_frames", len(cf.views))
    fs.write("image_width", int(cf.image_size[0]))
    fs.write("image_height", int(cf.image_size[1]))
    fs.write("camera_matrix", k)
    fs.write("distortion_coefficients", d.reshape(1, 14))
    fs.write("calibration_flags", " | ".join(opencv_flags(cf.model, cf.aspect_estimated)))
    fs.write("avg_reprojection_error", float(cf.rms_px))
    if cf.views:
        fs.write("per_view_reprojection_errors", np.array([[v.rms_px] for v in cf.views], float))
        fs.write("extrinsic_parameters", np.array([[*v.pose.rvec, *v.pose.tvec_mm] for v in cf.views], float))
    fs.write("lens_model", cf.model.name)
    fs.write("pixel_size_mm", np.array(cf.intrinsics.pixel_size_mm, float).reshape(1, 2))
    fs.write("rms_px", float(cf.rms_px))
    return fs.releaseAndGetString()


def export(cf: CalibrationFile, path: str | os.PathLike, fmt: str = "opencv-yaml") -> None:
    """Write ``cf`` in the format ``fmt`` (one of ``EXPORT_FORMATS``)."""
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; choose from {', '.join(EXPORT_FORMATS)}")
    write_opencv_yaml(cf, path)


def undistorted_camera_yaml(
    camera_matrix: np.ndarray, image_size: tuple[int, int], alpha: float | None, source: str
) -> str:
    """The text of ``UNDISTORTED_CAMERA_FILE``: the pinhole camera (3 x 3) of ``image_size`` undistorted images."""
    fs = _memory_yaml()
    fs.write("image_width", int(image_size[0]))
    fs.write("image_height", int(image_size[1]))
    fs.write("camera_matrix", np.asarray(camera_matrix, float))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.write("alpha", -1.0 if alpha is None else float(alpha))
    fs.write("source", str(source))
    return fs.releaseAndGetString()


def stereo_yaml(rig: RigFile, first: int, second: int, alpha: float = -1.0, zero_disparity: bool = True) -> str:
    """OpenCV's stereo calibration file (module docstring) of cameras ``first`` and ``second`` of ``rig``, as text."""
    import cv2  # deferred: start-up time

    cams = rig.cameras[first], rig.cameras[second]
    (k1, d1), (k2, d2) = (to_opencv(c.calibration.intrinsics) for c in cams)
    relative = compose(cams[1].rig_pose.vector(), invert(cams[0].rig_pose.vector()))[0]  # camera 2 from camera 1
    stereo = opencv_stereo(k1, k2, Pose.from_arrays(relative[:3], relative[3:]))
    size = tuple(int(s) for s in cams[0].calibration.image_size)
    flags = cv2.CALIB_ZERO_DISPARITY if zero_disparity else 0
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(k1, d1, k2, d2, size, stereo["R"], stereo["T"], flags=flags,
                                                alpha=alpha)
    fs = _memory_yaml()
    fs.write("camera_1", cams[0].name)
    fs.write("camera_2", cams[1].name)
    fs.write("image_width", size[0])
    fs.write("image_height", size[1])
    for key, value in (("M1", k1), ("D1", d1.reshape(1, 14)), ("M2", k2), ("D2", d2.reshape(1, 14))):
        fs.write(key, value)
    for key in ("R", "T", "E", "F"):
        fs.write(key, stereo[key])
    for key, value in (("R1", r1), ("R2", r2), ("P1", p1), ("P2", p2), ("Q", q)):
        fs.write(key, value)
    fs.write("alpha", float(alpha))
    fs.write("rectify_flags", int(flags))
    return fs.releaseAndGetString()
