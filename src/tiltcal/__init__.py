"""tiltcal: calibration of cameras with a tilted sensor (Kumar & Ahuja's generalized RAC).

The library is usable on its own::

    from tiltcal import calibrate, read_points_csv
    pts = read_points_csv("points.csv")
    cal = calibrate(pts.points_w, pts.pixels, pts.view, (0.01, 0.01), (640, 480))

Modules: :mod:`~tiltcal.camera` (model), :mod:`~tiltcal.rotations`, :mod:`~tiltcal.grac`
(gRAC and RAC closed forms), :mod:`~tiltcal.cod` (centre of distortion),
:mod:`~tiltcal.refine` (Levenberg-Marquardt, covariance, Cramér-Rao bound),
:mod:`~tiltcal.pipeline` (the pipeline), :mod:`~tiltcal.calibration_file` (the JSON),
:mod:`~tiltcal.simulate`, :mod:`~tiltcal.io`, :mod:`~tiltcal.report`, :mod:`~tiltcal.cli`,
:mod:`~tiltcal.opencv_file` (OpenCV's calibration files, :func:`read_opencv`),
:mod:`~tiltcal.projection_diff` (the difference of two cameras, px).
"""

__version__ = "0.2.0.dev0"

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
    "Calibration": "pipeline",
    "CalibrationError": "pipeline",
    "CalibrationFile": "calibration_file",
    "CalibrationOptions": "pipeline",
    "calibrate": "pipeline",
    "INTRINSIC_NAMES": "camera",
    "Intrinsics": "camera",
    "Pose": "camera",
    "project": "camera",
    "to_opencv": "camera",
    "from_opencv": "camera",
    "InputError": "io",
    "read_points_csv": "io",
    "read_opencv": "opencv_file",
    "OpenCVCalibration": "opencv_file",
    "ProjectionDiff": "projection_diff",  # the function is tiltcal.projection_diff.projection_diff (the module's name)
}


def __getattr__(name: str):
    from importlib import import_module
    from importlib.util import find_spec

    if name in _SOURCE:
        return getattr(import_module(f".{_SOURCE[name]}", __name__), name)
    if not name.startswith("_") and find_spec(f"{__name__}.{name}") is not None:  # a module: tiltcal.camera
        return import_module(f".{name}", __name__)
    raise AttributeError(f"module 'tiltcal' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

