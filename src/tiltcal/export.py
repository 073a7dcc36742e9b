"""Reading a calibration JSON back, and exporting it for other tools.

``opencv-yaml``: what ``cv2.FileStorage`` reads, with the keys of OpenCV's calibration sample:
``camera_matrix`` (3x3), ``distortion_coefficients`` (1x14, the tilted model's order
``k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tauX tauY``), ``image_width``, ``image_height``; plus
``pixel_size_mm`` and ``rms_px`` for the record.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .camera import Intrinsics, Pose, to_opencv
from .io import InputError, file_mode

__all__ = ["CameraFile", "read_calibration_json", "write_opencv_yaml", "EXPORT_FORMATS"]

EXPORT_FORMATS = ("opencv-yaml",)


@dataclass(frozen=True)
class CameraFile:
    """A calibration JSON as the library's objects."""

    intrinsics: Intrinsics
    poses: tuple[Pose, ...]
    view_ids: tuple[str, ...]
    image_size: tuple[int, int]
    rms_px: float
    doc: dict


def read_calibration_json(path) -> CameraFile:
    """Read a ``tiltcal calibrate`` JSON. Raises :class:`InputError` with the reason."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: not a JSON file ({exc})") from None
    try:
        intr = Intrinsics(
            float(doc["focal_length_mm"]),
            (float(doc["center_of_distortion_px"][0]), float(doc["center_of_distortion_px"][1])),
            float(doc["radial_mm"][0]),
            float(doc["radial_mm"][1]),
            float(np.radians(doc["tilt_deg"]["rho"])),
            float(np.radians(doc["tilt_deg"]["sigma"])),
            (float(doc["pixel_size_mm"][0]), float(doc["pixel_size_mm"][1])),
        )
        poses = tuple(Pose.from_arrays(v["rvec"], v["tvec_mm"]) for v in doc.get("views", []))
        ids = tuple(str(v["id"]) for v in doc.get("views", []))
        size = (int(doc["image_size"][0]), int(doc["image_size"][1]))
        rms = float(doc.get("rms_px", np.nan))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{p}: not a tiltcal calibration (missing or bad key: {exc})") from None
    if not (intr.focal_length_mm > 0 and min(intr.pixel_size_mm) > 0 and min(size) > 0):
        raise InputError(f"{p}: focal length, pixel size and image size must be positive")
    if not np.all(np.isfinite(intr.vector())):
        raise InputError(f"{p}: non-finite intrinsics")
    return CameraFile(intr, poses, ids, size, rms, doc)


def write_opencv_yaml(cam: CameraFile, path) -> None:
    """Write ``cam`` for ``cv2.FileStorage`` (atomically: a temporary file beside ``path``, renamed)."""
    import cv2

    k, d = to_opencv(cam.intrinsics)
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.stem}.", suffix=p.suffix or ".yml", dir=p.parent)
    os.close(fd)
    try:
        fs = cv2.FileStorage(tmp, cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", int(cam.image_size[0]))
        fs.write("image_height", int(cam.image_size[1]))
        fs.write("camera_matrix", k)
        fs.write("distortion_coefficients", d.reshape(1, 14))
        fs.write("pixel_size_mm", np.array(cam.intrinsics.pixel_size_mm, float).reshape(1, 2))
        fs.write("rms_px", float(cam.rms_px))
        fs.release()
        os.chmod(tmp, file_mode())
        os.replace(tmp, p)
    finally:
        Path(tmp).unlink(missing_ok=True)
