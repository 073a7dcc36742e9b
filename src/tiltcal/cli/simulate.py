"""``tiltcal simulate``: points, rendered images, laser scenes."""

from __future__ import annotations

import math
import os
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import check_outputs, output_files, write_json, write_text
from tiltcal.base.errors import InputError
from tiltcal.base.files import rows_to_csv
from tiltcal.cli.parser import progress_of
from tiltcal.formats.laser_files import laser_csv_text
from tiltcal.formats.points_csv import write_points_csv
from tiltcal.images.image_files import write_image
from tiltcal.images.targets import parse_target
from tiltcal.sim.render import capture, capture_names, target_pixels
from tiltcal.sim.rig import render_rig, rig_images, rig_truth, stereo_piv_rig, volume_points
from tiltcal.sim.simulate import (
    PAPER_IMAGE_SIZE,
    laser_scene,
    laser_truth,
    multiview_dataset,
    paper_camera,
    paper_dataset,
    planar_dataset,
    render_laser_scene,
    scheimpflug_camera,
    truth_dict,
)


def simulate_command(args) -> int:
    cam = paper_camera()
    if args.tilt:
        cam = replace(cam, rho=math.radians(args.tilt[0]), sigma=math.radians(args.tilt[1]))
    if args.saturate and not (args.laser and args.images):
        raise InputError("--saturate needs --images --laser (it makes the rendered laser line clip)")
    if args.rig:
        return _simulate_rig(args)
    if args.laser:
        return _simulate_laser(args)
    if args.images:
        return _simulate_images(args, cam)
    check_outputs([args.output] + ([args.truth] if args.truth is not None else []))
    if args.planar:
        board = _target(args)
        if board.kind != "checkerboard":
            raise InputError(f"--planar simulates a checkerboard's corners, not a {board.kind} board (--images does)")
        n_views = args.views or 12
        data = planar_dataset(cam, n_views, args.noise, args.seed, corners=board.board, pitch_mm=board.pitch_mm)
    elif (args.views or 1) == 1:
        data = paper_dataset(args.noise, args.seed, cam)
    else:
        data = multiview_dataset(cam, args.views, args.noise, args.seed, corners=args.corners or 21)
    ids = [str(v) for v in range(len(data.poses))]
    write_points_csv(args.output, ids, data.view, data.points_w, data.pixels)
    if args.truth is not None:
        write_json(args.truth, truth_dict(data.intrinsics, data.image_size, data.poses, ids, noise_px=args.noise))
    print(f"wrote {args.output}: {len(data.pixels)} points in {len(data.poses)} view(s)")
    return 0


def _refuse_inapplicable(args, mode: str, first: dict[str, bool] | None = None,
                         last: dict[str, bool] | None = None) -> None:
    """One line naming the first option given that ``mode`` (a scene of its own board: ``--laser``, ``--rig``) does
    not take: the board's and the output's options, with the mode's own ``first`` and ``last``."""
    options = {
        **(first or {}),
        "--planar": args.planar,
        "--manifest": args.manifest,
        "--truth (truth.json is in the folder)": args.truth is not None,
        "--board": args.board is not None,
        "--square-mm": args.square_mm is not None,
        "--corners": args.corners is not None,
        **(last or {}),
        "--noise-gray without --images": args.noise_gray is not None and not args.images,
    }
    given = [name for name, on in options.items() if on]
    if given:
        raise InputError(f"{given[0]} does not apply to {mode}")


def _simulate_laser(args) -> int:
    _refuse_inapplicable(args, "--laser (its board is 11x8 corners of 7 mm)")
    if args.views is not None and args.views < 2:
        raise InputError("--laser needs --views 2 or more (the sheet needs lines in two board poses)")
    cam = scheimpflug_camera()
    if args.tilt:
        cam = replace(cam, rho=math.radians(args.tilt[0]), sigma=math.radians(args.tilt[1]))
    scene = laser_scene(cam, n_views=args.views or 10, noise_px=args.noise, seed=args.seed)
    ids = [f"pose{v:02d}" for v in range(len(scene.boards.poses))]
    profile = rows_to_csv(
        [{"point": i, "u": repr(u), "v": repr(v)} for i, (u, v) in enumerate(scene.profile_pixels.tolist())]
    )
    truth = laser_truth(scene, ids, noise_px=args.noise)
    images_of = [f"{i}.png" for i in ids] + [f"{i}.laser.png" for i in ids]
    names = (images_of if args.images else ["points.csv", "laser.csv"]) + ["profile.csv", "truth.json"]
    check_outputs([os.path.join(args.output, n) for n in names], folders="created")  # before any rendering
    pixels = []
    if args.images:
        gray = 1.5 if args.noise_gray is None else args.noise_gray
        images = render_laser_scene(scene, gray, args.seed, saturate=args.saturate, progress=progress_of(args))
        truth["laser_truth_px"] = {i: img.truth_uv.round(6).tolist() for i, (_, img) in zip(ids, images)}
        pixels = [board for board, _ in images] + [img.image for _, img in images]
    with output_files(args.output, names) as stage:
        if args.images:
            for name, image in zip(names, pixels):
                write_image(stage / name, image)
        else:
            b = scene.boards
            write_points_csv(stage / "points.csv", ids, b.view, b.points_w, b.pixels)
            write_text(stage / "laser.csv", laser_csv_text([(ids[v], scene.laser_pixels[scene.laser_view == v])
                                                            for v in range(len(ids))]))
        write_text(stage / "profile.csv", profile)
        write_json(stage / "truth.json", truth)
    what = names[-4:] if not args.images else [f"{len(pixels)} images"] + names[-2:]
    print(f"wrote {', '.join(what)} to {args.output}")
    return 0


RIG_VOLUME_POINTS = 1000  # held-out points of a rig's measurement volume (pixels.csv, points_truth.csv)


def _simulate_rig(args) -> int:
    """``--rig N``: a folder with each camera's points CSV (or images), the volume's pixels and truth, truth.json."""
    _refuse_inapplicable(
        args, "--rig (its cameras and board are the stereo-PIV rig's)", first={"--laser": args.laser},
        last={"--tilt (the sensors have the Scheimpflug tilt of the sheet, 5 deg)": args.tilt is not None},
    )
    if args.views is not None and args.views < 3:
        raise InputError("--rig needs --views 3 or more (the last two poses are seen by one camera each)")
    scene = stereo_piv_rig(args.rig, args.views or 15, args.noise, seed=args.seed)
    points, pixels = volume_points(scene, RIG_VOLUME_POINTS, args.noise, np.random.default_rng((args.seed, 1)))
    out = Path(args.output)
    images = rig_images(scene) if args.images else ()
    csvs = [] if args.images else [f"{n}.csv" for n in scene.names]
    names = csvs + ["pixels.csv", "points_truth.csv", "truth.json"]
    check_outputs([out / n for n in names] + [out / c / f"{v}.png" for c, v in images], folders="created")
    seen = [
        {"point": i, "camera": name, "u": repr(u), "v": repr(v)}
        for i, row in enumerate(np.stack(pixels, axis=1).tolist())
        for name, (u, v) in zip(scene.names, row)
        if math.isfinite(u)
    ]
    truth_rows = [
        {"point": i, "x_mm": repr(x), "y_mm": repr(y), "z_mm": repr(z)} for i, (x, y, z) in enumerate(points.tolist())
    ]
    with ExitStack() as stack:  # the cameras' folders, then the top folder's files (truth.json last) appear on success
        stage = stack.enter_context(output_files(out, names))
        if args.images:
            folders = {
                name: stack.enter_context(output_files(out / name, [f"{v}.png" for c, v in images if c == name]))
                for name in dict.fromkeys(c for c, _ in images)
            }
            gray = 1.5 if args.noise_gray is None else args.noise_gray
            rendered = render_rig(scene, np.random.default_rng((args.seed, 2)), gray, progress_of(args))
            for (name, label), image in zip(images, rendered):
                write_image(folders[name] / f"{label}.png", image)
        else:
            for name, d in zip(scene.names, scene.captures):
                write_points_csv(stage / f"{name}.csv", scene.view_ids, d.view, d.points_w, d.pixels)
        write_text(stage / "pixels.csv", rows_to_csv(seen, ["point", "camera", "u", "v"]))
        write_text(stage / "points_truth.csv", rows_to_csv(truth_rows))
        write_json(stage / "truth.json", rig_truth(scene, args.noise))
    what = f"{len(images)} images" if args.images else f"{len(scene.names)} points CSVs"
    print(
        f"wrote {what}, pixels.csv ({len(points)} held-out points), points_truth.csv and truth.json to {args.output}: "
        f"{len(scene.names)} cameras, {len(scene.view_ids)} board poses"
    )
    return 0


def _simulate_images(args, cam) -> int:
    target = _target(args)
    cols, rows = target.board
    kind = "2.5d" if args.manifest else "planar"
    n_views = args.views or (3 if args.manifest else 8)
    names = capture_names(kind, n_views) + ["truth.json"] + (["manifest.csv"] if args.manifest else [])
    check_outputs([Path(args.output) / n for n in names], folders="created")  # before any rendering
    shots = capture(
        cam, target, PAPER_IMAGE_SIZE, kind=kind, n_views=n_views, seed=args.seed,
        noise_gray=1.5 if args.noise_gray is None else args.noise_gray, progress=progress_of(args),
    )
    images = [
        {
            "image": s.name,
            "view": s.view,
            "z_mm": s.z_mm,
            "rvec": list(s.pose.rvec),
            "tvec_mm": list(s.pose.tvec_mm),
            # the true image of every point id, inside the image or not
            "points_px": target_pixels(cam, s.pose, target, s.z_mm).round(6).tolist(),
        }
        for s in shots
    ]
    board_doc = {"cols": cols, "rows": rows, "square_mm": target.pitch_mm, "target": target.spec}
    truth = truth_dict(cam, PAPER_IMAGE_SIZE, board=board_doc, kind=kind, images=images)
    manifest = [{"image": s.name, "view": s.view, "z_mm": s.z_mm} for s in shots]
    with output_files(args.output, names) as stage:
        for shot in shots:
            write_image(stage / shot.name, shot.image)
        write_json(stage / "truth.json", truth)
        if args.manifest:
            write_text(stage / "manifest.csv", rows_to_csv(manifest))
    extra = " and manifest.csv" if args.manifest else ""
    print(f"wrote {len(shots)} image{'s' if len(shots) != 1 else ''}, truth.json{extra} to {args.output}")
    return 0


def _target(args):
    """``--board`` (default 9x6) and ``--square-mm`` (default 10 mm unless the spec gives the size)."""
    spec = args.board or "9x6"
    return parse_target(spec, 10.0 if args.square_mm is None and ":" not in spec else args.square_mm)
