"""``tiltcal laser calibrate`` and ``tiltcal laser measure``."""

from __future__ import annotations

import math
import sys

import numpy as np

from tiltcal.base.atomic import check_outputs
from tiltcal.base.errors import InputError
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.laser_files import PlaneFile, read_laser_csv, read_profile_csv, write_points_csv
from tiltcal.laser.sheet import MIN_RAY_SHEET_ANGLE_DEG, SheetError, fit_sheet, measure_profile, sheet_warnings


def laser_command(args) -> int:
    return _laser_calibrate(args) if args.laser_command == "calibrate" else _laser_measure(args)


def _laser_calibrate(args) -> int:
    check_outputs([args.output], [args.camera, args.laser])
    camera = CalibrationFile.load(args.camera)
    if camera.camera_covariance is None:
        raise InputError(
            f"{args.camera}: no covariance of the intrinsics and poses (written before tiltcal 0.2 or by "
            "import-opencv, or a "
            "parameter the data left free): calibrate again with this version"
        )
    laser = read_laser_csv(args.laser, camera.view_ids, camera.image_size)
    corner_noise = camera.rms_px / math.sqrt(2.0)  # the RMS of the 2-D residual: per coordinate
    two = None
    try:
        fit = fit_sheet(camera.intrinsics, camera.poses, camera.camera_covariance, laser, args.method, corner_noise)
        if fit.method != "two-step":  # the two-step beside the joint, for comparison
            two = fit_sheet(camera.intrinsics, camera.poses, camera.camera_covariance, laser, "two-step")
    except SheetError as exc:
        raise SheetError(f"{args.laser}: {exc}") from None
    warns = sheet_warnings(fit, camera.camera_covariance, camera.intrinsics, laser.view_ids)
    for w in warns:
        print(f"tiltcal: warning: {w['message']}", file=sys.stderr)
    plane = PlaneFile.from_fit(fit, laser, camera, two, warns)
    plane.save(args.output)
    shown = [(fit, fit.method)] + ([(two, "two-step, for comparison")] if two is not None else [])
    for f, label in shown:
        n = f.sheet.normal
        print(
            f"sheet ({label}): normal ({n[0]:.6f}, {n[1]:.6f}, {n[2]:.6f}) +- {f.normal_sigma_deg:.3g} deg, "
            f"distance {f.sheet.distance_mm:.4f} +- {f.distance_sigma_mm:.3g} mm (one sigma)"
        )
    corr = plane.line_correlation
    print(
        f"{plane.n_points} laser pixels in {len(plane.views)} views: rms {plane.rms_px:.3f} px, "
        f"{plane.rms_mm * 1e3:.1f} um off the sheet; noise {plane.noise_px:.3f} px"
        + (f", correlated along the lines (variance x{corr:.2g})" if corr > 1 else "")
    )
    print(f"wrote {args.output}")
    return 0


def _laser_measure(args) -> int:
    check_outputs([args.output], [args.camera, args.plane, args.profile])
    camera = CalibrationFile.load(args.camera)
    plane = PlaneFile.load(args.plane)
    if not plane.belongs_to(camera):
        raise InputError(f"{args.plane}: calibrated with another camera than {args.camera}")
    profile = read_profile_csv(args.profile, camera.image_size)
    res = measure_profile(
        plane.intrinsics, plane.names, plane.sheet, plane.covariance, plane.noise_px, profile.pixels
    )
    bad = ~np.isfinite(res.sigma_mm)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise InputError(
            f"{args.profile}: row {i + 1}: its ray meets the sheet behind the camera or within "
            f"{MIN_RAY_SHEET_ANGLE_DEG:g} deg of its plane"
        )
    write_points_csv(args.output, profile, res.points_mm, res.sigma_mm)
    print(f"{len(res.sigma_mm)} points, median sigma {np.median(res.sigma_mm) * 1e3:.1f} um; wrote {args.output}")
    return 0
