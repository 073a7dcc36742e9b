"""tiltcal: calibration of cameras with a tilted sensor (Kumar & Ahuja's generalized RAC).

The library is usable on its own::

    from tiltcal import calibrate, read_points_csv
    pts = read_points_csv("points.csv")
    cal = calibrate(pts.points_w, pts.pixels, pts.view, (0.01, 0.01), (640, 480))

Modules: :mod:`~tiltcal.camera` (model), :mod:`~tiltcal.rotations`, :mod:`~tiltcal.grac`
(gRAC and RAC closed forms), :mod:`~tiltcal.cod` (centre of distortion),
:mod:`~tiltcal.refine` (Levenberg-Marquardt, covariance, Cramér-Rao bound),
:mod:`~tiltcal.pipeline` (the pipeline), :mod:`~tiltcal.calibration_file` (the JSON),
:mod:`~tiltcal.simulate`, :mod:`~tiltcal.io`, :mod:`~tiltcal.report`, :mod:`~tiltcal.cli`.
"""

__version__ = "0.2.0.dev0"

from .calibration_file import CalibrationFile  # noqa: E402
from .camera import INTRINSIC_NAMES, Intrinsics, Pose, from_opencv, project, to_opencv  # noqa: E402
from .io import InputError, read_points_csv  # noqa: E402
from .pipeline import Calibration, CalibrationError, CalibrationOptions, calibrate  # noqa: E402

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
]
