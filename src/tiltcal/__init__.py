"""tiltcal: calibration of cameras with a tilted sensor (Kumar & Ahuja's generalized RAC).

The library is usable on its own::

    from tiltcal import calibrate, read_points_csv
    pts = read_points_csv("points.csv")
    cal = calibrate(pts.points_w, pts.pixels, pts.view, (0.01, 0.01), (640, 480))

Modules: :mod:`~tiltcal.model.camera` (model), :mod:`~tiltcal.model.rotations`, :mod:`~tiltcal.solve.grac`
(gRAC and RAC closed forms), :mod:`~tiltcal.solve.cod` (centre of distortion),
:mod:`~tiltcal.solve.refine` (Levenberg-Marquardt, covariance, Cramér-Rao bound),
:mod:`~tiltcal.solve.pipeline` (the pipeline), :mod:`~tiltcal.formats.calibration_file` (the JSON),
:mod:`~tiltcal.sim.simulate`, :mod:`~tiltcal.formats.points_csv`, :mod:`~tiltcal.report.text`, :mod:`~tiltcal.cli`,
:mod:`~tiltcal.formats.opencv_file` (OpenCV's calibration files, :func:`read_opencv`),
:mod:`~tiltcal.report.projection_diff` (the difference of two cameras, px).
"""

from importlib import import_module
from importlib.util import find_spec

__version__ = "0.3.0.dev0"

__all__ = [
    "Calibration",
    "CalibrationError",
    "CalibrationFile",
    "CalibrationOptions",
    "calibrate",
    "INTRINSIC_NAMES",
    "Intrinsics",
    "Pose",
    "project",
    "to_opencv",
    "from_opencv",
    "InputError",
    "read_points_csv",
    "read_opencv",
    "OpenCVCalibration",
    "ProjectionDiff",
]

# what each public name is imported from, on first use (PEP 562): `tiltcal --version` needs no NumPy
_SOURCE = {
    "Calibration": "solve.pipeline",
    "CalibrationError": "base.errors",
    "CalibrationFile": "formats.calibration_file",
    "CalibrationOptions": "solve.pipeline",
    "calibrate": "solve.pipeline",
    "INTRINSIC_NAMES": "model.camera",
    "Intrinsics": "model.camera",
    "Pose": "model.camera",
    "project": "model.camera",
    "to_opencv": "model.camera",
    "from_opencv": "model.camera",
    "InputError": "base.errors",
    "read_points_csv": "formats.points_csv",
    "read_opencv": "formats.opencv_file",
    "OpenCVCalibration": "formats.opencv_file",
    "ProjectionDiff": "report.projection_diff",
}


def __getattr__(name: str):
    if name in _SOURCE:
        return getattr(import_module(f".{_SOURCE[name]}", __name__), name)
    if not name.startswith("_") and find_spec(f"{__name__}.{name}") is not None:  # a module: tiltcal.model.camera
        return import_module(f".{name}", __name__)
    raise AttributeError(f"module 'tiltcal' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

