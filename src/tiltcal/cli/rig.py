"""``tiltcal rig calibrate``, ``tiltcal rig triangulate`` and ``tiltcal rig export``."""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import check_outputs, write_text
from tiltcal.base.errors import CalibrationError, InputError, shorten
from tiltcal.cli.parser import calibration_options
from tiltcal.formats.export import stereo_yaml
from tiltcal.formats.points_csv import read_points_csv
from tiltcal.formats.rig_file import RigFile
from tiltcal.formats.rig_points_csv import read_rig_pixels, write_rig_points
from tiltcal.images.sidecar import sidecar_image_size, sidecar_path
from tiltcal.solve.rig import calibrate_rig, triangulate_rig


def rig_command(args) -> int:
    return {"calibrate": _calibrate, "triangulate": _triangulate, "export": _export}[args.rig_command](args)


def _names(args) -> list[str]:
    if args.names is None:
        names = [Path(p).stem for p in args.points]
        if len(set(names)) == len(names):
            return names
        print("tiltcal: warning: two CSVs share a file name: the cameras are named by their positions, 0, 1, ... "
              "(--names to name them)", file=sys.stderr)
        return [str(i) for i in range(len(args.points))]
    names = [n.strip() for n in args.names.split(",")]
    if len(names) != len(args.points):
        raise InputError(f"--names gives {len(names)} names for {len(args.points)} points CSVs")
    if len(set(names)) != len(names) or not all(names):
        raise InputError(f"--names: every camera needs its own, non-empty name (got {shorten(args.names, 80)})")
    return names


def _calibrate(args) -> int:
    if len(args.points) < 2:
        raise InputError("a rig needs two points CSVs or more (one per camera)")
    names = _names(args)
    check_outputs([args.output], [*args.points, *(sidecar_path(p) for p in args.points)])
    captures = [read_points_csv(p) for p in args.points]
    sizes = [sidecar_image_size(p, c.view_ids, args.image_size) for p, c in zip(args.points, captures)]
    options = calibration_options(args)
    t0 = time.perf_counter()
    try:
        rig = calibrate_rig(captures, tuple(args.pixel_size), sizes, names, options)
    except CalibrationError as exc:
        raise CalibrationError(f"{_files(args.points, names, str(exc))}") from None
    rf = RigFile.from_rig(rig, time.perf_counter() - t0, args.uncertainty_distance)
    rf.save(args.output)
    for c, cam in enumerate(rf.cameras):
        cf = cam.calibration
        sig = cam.rig_pose_sigma
        where = "reference" if c == 0 else (
            f"at {rf.to_dict()['baseline_mm'][cam.name]:.4g} mm, rotation +- {max(sig[:3]) * 57.29577951:.2g} deg, "
            f"translation +- {max(sig[3:]):.2g} mm"
        )
        print(
            f"{cam.name}: {cf.model.name}, f {cf.intrinsics.focal_length_mm:.6g} mm, rms {cf.rms_px:.4f} px over "
            f"{len(cf.views)} views; {where}"
        )
    print(f"rig: {len(rf.view_ids)} target poses, rms {rf.rms_px:.4f} px")
    print(f"wrote {args.output}", flush=True)
    for c, cal in enumerate(rig.calibrations):
        for w in cal.warnings:
            print(f"tiltcal: warning: {rig.names[c]}: {w['message']}", file=sys.stderr)
        if cal.verdict:
            print(f"tiltcal: {rig.names[c]}: {cal.verdict}", file=sys.stderr)
    for w in rig.warnings:
        print(f"tiltcal: warning: {w['message']}", file=sys.stderr)
    return 0


def _files(points, names, message: str) -> str:
    """A library message naming a camera: the file of the camera it names first added."""
    found = [(m.start(), p) for p, n in zip(points, names)
             if (m := re.search(rf"camera {re.escape(shorten(n))}(?=[: ]|'s)", message))]
    return f"{min(found)[1]}: {message}" if found else message


def _triangulate(args) -> int:
    check_outputs([args.output], [args.rig, args.pixels])
    rig = RigFile.load(args.rig)
    pixels = read_rig_pixels(args.pixels, rig)
    noise = [c.noise_px for c in rig.cameras] if args.pixel_noise is None else [args.pixel_noise] * len(rig.cameras)
    result = triangulate_rig(
        [c.calibration.intrinsics for c in rig.cameras], [c.calibration.model for c in rig.cameras],
        [c.rig_pose for c in rig.cameras], noise, rig.covariance, pixels.point, pixels.camera, pixels.pixels,
    )
    write_rig_points(args.output, pixels.point_ids, result)
    bad = int((~result.converged).sum())
    print(
        f"{len(pixels.point_ids)} points from {len(pixels.pixels)} pixels: median sigma "
        f"{_median(result.sigma_mm):.3g} mm ({_median(result.sigma_pixels_mm):.3g} from the pixels, "
        f"{_median(result.sigma_rig_mm):.3g} from the rig), median rms {_median(result.rms_px):.3g} px"
    )
    print(f"wrote {args.output}")
    if bad:
        print(f"tiltcal: warning: {bad} points not triangulated (fewer than two cameras, parallel rays or behind a "
              "camera): their rows are empty", file=sys.stderr)
    far = np.flatnonzero(result.p_value < MISMATCH_P)
    if len(far):
        worst = far[np.argmax(result.rms_px[far])]
        print(f"tiltcal: warning: {len(far)} points reproject beyond their pixel noise (p < {MISMATCH_P:g}; the worst, "
              f"point {shorten(pixels.point_ids[worst])!r}, by {result.rms_px[worst]:.3g} px RMS): wrong "
              "correspondences, or pixels noisier than --pixel-noise (column p_value)", file=sys.stderr)
    return 1 if bad or len(far) else 0


MISMATCH_P = 1e-6  # a point reprojecting beyond this chi-square tail is named: a wrong correspondence


def _median(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else float("nan")


def _export(args) -> int:
    check_outputs([args.output], [args.rig])
    rig = RigFile.load(args.rig)
    keys = args.cameras.split(",") if args.cameras else ["0", "1"]
    if len(keys) != 2:
        raise InputError(f"--cameras: two cameras, got {shorten(args.cameras, 80)}")
    try:
        first, second = (rig.camera(k.strip()) for k in keys)
    except ValueError as exc:
        raise InputError(f"{args.rig}: --cameras: {exc}") from None
    if first == second:
        raise InputError("--cameras: two different cameras")
    write_text(args.output, stereo_yaml(rig, first, second, args.alpha, args.rectify == "zero-disparity"))
    print(f"wrote {args.output} ({rig.names[first]} and {rig.names[second]})")
    return 0
