"""``tiltcal detect`` (targets and laser lines) and ``tiltcal undistort``."""

from __future__ import annotations

import sys
from pathlib import Path

from tiltcal.base.atomic import atomic_path, check_outputs, output_files, write_json, write_text
from tiltcal.base.errors import InputError, one_line
from tiltcal.cli.parser import progress_of
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.export import UNDISTORTED_CAMERA_FILE, undistorted_camera_yaml
from tiltcal.formats.laser_files import laser_csv_text
from tiltcal.formats.points_csv import write_points_csv
from tiltcal.images.detect import detect_images, detect_outputs, detection_points, summarise_failures
from tiltcal.images.image_files import write_image
from tiltcal.images.laser_line import detect_laser_images
from tiltcal.images.sidecar import points_digest
from tiltcal.images.targets import parse_target
from tiltcal.images.undistort import (
    check_output_size,
    output_camera,
    output_paths,
    read_source,
    undistort_image,
    undistortion_maps,
)


def detect_command(args) -> int:
    if args.laser:
        return _detect_laser(args)
    if args.board is None:
        raise InputError("--board is required (the target; or --laser for laser-line images)")
    target = parse_target(args.board, args.square_mm)
    board = target.board
    if not args.images and not args.manifest:
        raise InputError("no images (give image files or --manifest)")
    out, sidecar = detect_outputs(args.output, args.images, args.manifest)
    results = detect_images(
        args.images, target, args.detector, args.manifest, progress=progress_of(args), refine=args.refine,
        strict=args.strict,
    )
    for r in results:
        if r.status != "found":
            print(f"tiltcal: {one_line(r.message)}", file=sys.stderr)
    reason = summarise_failures(results)
    if reason:
        raise InputError(reason)  # the one error line, after the lines of the images
    pts = detection_points(results, target)
    doc = {
        "board": list(board),
        "square_mm": target.pitch_mm,
        "target": target.spec,
        "detector": args.detector if target.kind == "checkerboard" else target.kind,
        "refine": args.refine if target.kind in ("checkerboard", "charuco") else "none",
        "image_size": next(list(r.image_size) for r in results if r.status == "found"),
        "images": [
            {
                "image": r.image,
                "view": r.view,
                "z_mm": r.z_mm,
                "status": r.status,
                "detector": r.detector,
                "image_size": None if r.image_size is None else list(r.image_size),
            }
            for r in results
        ],
    }
    # both files or neither: the CSV waits in its temporary file until the sidecar is written
    with atomic_path(out) as csv_tmp:
        write_points_csv(csv_tmp, pts.view_ids, pts.view, pts.points_w, pts.pixels)
        write_json(sidecar, {**doc, "points_sha256": points_digest(csv_tmp)})
    n_found = sum(r.status == "found" for r in results)
    print(
        f"{n_found} of {len(results)} images: {len(pts.pixels)} {'circles' if 'circles' in target.kind else 'corners'} "
        f"in {len(pts.view_ids)} view(s); "
        f"wrote {out} and {sidecar}"
    )
    # a board not found is what calibration captures have; a file that cannot be used is a failure
    return 1 if any(r.status not in ("found", "not found") for r in results) else 0


def _detect_laser(args) -> int:
    if not args.images:
        raise InputError("no images (give the laser-line image files)")
    check_outputs([args.output], args.images)
    found = detect_laser_images(args.images)
    for path, _, line in found:
        if not len(line):
            print(f"tiltcal: {path}: no laser line found", file=sys.stderr)
    if not any(len(line) for _, _, line in found):
        raise InputError("no laser line found in any image")
    write_text(args.output, laser_csv_text([(view, line.uv) for _, view, line in found if len(line)]))
    n = sum(len(line) for _, _, line in found)
    n_found = sum(bool(len(line)) for _, _, line in found)
    print(f"{n_found} of {len(found)} images: {n} laser pixels; wrote {args.output}")
    return 0


def undistort_command(args) -> int:
    cam = CalibrationFile.load(args.camera)
    record = Path(args.output) / UNDISTORTED_CAMERA_FILE
    targets = output_paths(args.images, args.output, args.camera)  # refused before the folder is made
    for image, target in zip(args.images, targets):
        if target.name == record.name:
            raise InputError(f"{image}: its undistorted image would replace {record}, the camera undistort writes")
    check_outputs([*targets, record], [*args.images, args.camera], folders="created")
    size = tuple(cam.image_size)
    new_size = tuple(args.size) if args.size else size
    check_output_size(new_size)
    try:
        k = output_camera(cam.intrinsics, size, args.alpha, new_size)
    except InputError as exc:
        raise InputError(f"{args.camera}: {exc}") from None
    maps = None
    written: list[str] = []  # the files of the folder, known as they are written (output_files moves them)
    # every image and camera_matrix.yml appear together at the end: a killed run leaves the folder as it was
    with output_files(args.output, written) as stage:
        for name, target in zip(args.images, targets):
            img = read_source(name, size)
            if isinstance(img, str):
                print(f"tiltcal: {one_line(name)}: {img}", file=sys.stderr)
                continue
            if maps is None:
                maps = undistortion_maps(cam.intrinsics, new_size, k)
            try:
                write_image(stage / target.name, undistort_image(img, maps))
            except OSError as exc:
                print(f"tiltcal: {one_line(target)}: cannot write: {one_line(exc.strerror or exc)}", file=sys.stderr)
                continue
            written.append(target.name)
        write_text(stage / record.name, undistorted_camera_yaml(k, new_size, args.alpha, args.camera))
        written.append(record.name)
    n_images = len(written) - 1
    print(
        f"undistorted {n_images} of {len(args.images)} images into {args.output} "
        f"({new_size[0]} x {new_size[1]} px, fx {k[0, 0]:.6g} fy {k[1, 1]:.6g} cx {k[0, 2]:.6g} cy {k[1, 2]:.6g}; "
        f"{UNDISTORTED_CAMERA_FILE})"
    )
    return 0 if n_images == len(args.images) else 1
