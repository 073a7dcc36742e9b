"""``tiltcal export``, ``import-opencv``, ``compare`` and ``report``: calibration files in and out."""

from __future__ import annotations

import sys
from pathlib import Path

from tiltcal.base.atomic import check_outputs, write_json
from tiltcal.base.errors import InputError
from tiltcal.cli.parser import progress_of
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.export import export
from tiltcal.formats.opencv_file import OpenCVCalibration, implied_model
from tiltcal.formats.points_csv import read_points_csv
from tiltcal.formats.rig_file import RigFile, is_rig_file
from tiltcal.report.html import REPORT_FILES, check_pair, check_reportable, write_report
from tiltcal.report.projection_diff import compare_files
from tiltcal.report.rig import RIG_FILES, camera_folder, write_rig_report


def export_command(args) -> int:
    check_outputs([args.output], [args.camera])
    cf = CalibrationFile.load(args.camera)
    export(cf, args.output, args.format)
    if cf.target_fitted:  # the file's per-view errors reproduce with the fitted target's points, not the declared
        print(f"tiltcal: warning: {args.camera}: the calibration fitted the target (its deformation or its points), "
              "which OpenCV's file cannot hold: its per-view errors are those of the fitted target's points "
              "(CalibrationFile.fitted_points); the declared points project with the deformation's misfit added",
              file=sys.stderr)
    print(f"wrote {args.output}")
    return 0


def import_opencv_command(args) -> int:
    check_outputs([args.output], [args.camera])
    src = OpenCVCalibration.read(args.camera)
    pitch = args.pixel_size or src.pixel_size_mm
    if pitch is None:
        raise InputError(f"{args.camera}: the file does not record the pixel pitch: give --pixel-size SX SY")
    if src.image_size is None and args.image_size is None:
        raise InputError(f"{args.camera}: no image size in the file (image_width, image_height): give --image-size W H")
    cf = src.to_calibration_file(pitch, args.image_size)
    note = src.aspect_note(pitch)
    if note:
        print(f"tiltcal: warning: {args.camera}: {note}", file=sys.stderr)
    cf.save(args.output)
    nonzero = implied_model(cf.intrinsics)[1]
    views = f", {len(cf.views)} view(s)" if cf.views else ""
    w, h = cf.image_size
    print(
        f"{args.camera}: model {cf.model.name} (non-zero: {', '.join(nonzero) or 'none'}), {w} x {h} px{views}; "
        f"wrote {args.output}"
    )
    return 0


def compare_command(args) -> int:
    inputs = [args.a, args.b] + ([args.pixels] if args.pixels else [])
    if args.output is not None:
        check_outputs([args.output], inputs)
    pixels = read_points_csv(args.pixels).pixels if args.pixels else None
    result = compare_files(args.a, args.b, pixels, args.image_size, args.step_px, args.pixel_size)
    if args.output is not None:
        write_json(args.output, result.to_dict())
    print("\n".join(result.lines()))
    if args.output is not None:
        print(f"wrote {args.output}")
    return 0


def report_command(args) -> int:
    if is_rig_file(args.camera):
        return _rig_report(args)
    if len(args.points) != 1:
        CalibrationFile.load(args.camera)  # not a calibration either: its reader names what is wrong
        raise InputError(f"{args.camera} is one camera's calibration: give its one points CSV")
    args.points = args.points[0]
    check_outputs([Path(args.output) / f for f in REPORT_FILES], [args.camera, args.points], folders="created")
    cf = CalibrationFile.load(args.camera)
    check_reportable(cf, args.camera)
    pts = read_points_csv(args.points)
    try:
        check_pair(cf, pts)
    except InputError as exc:
        raise InputError(f"{args.points} is not the points CSV of {args.camera}: {exc}") from None
    index = write_report(cf, pts, args.output, progress=progress_of(args))
    print(f"wrote {index}")
    return 0


def _rig_report(args) -> int:
    rig = RigFile.load(args.camera)
    outputs = [Path(args.output) / f for f in RIG_FILES] + [
        Path(args.output) / camera_folder(i) / f for i in range(len(rig.cameras)) for f in REPORT_FILES
    ]
    check_outputs(outputs, [args.camera, *args.points], folders="created")
    captures = [read_points_csv(p) for p in args.points]
    try:
        index = write_rig_report(rig, captures, args.output, progress=progress_of(args))
    except InputError as exc:
        raise InputError(f"{args.camera}: {exc}") from None
    print(f"wrote {index}")
    return 0
