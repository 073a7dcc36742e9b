"""Command-line interface: parses arguments and calls the library; nothing else.

Every failure the user can cause prints one line ``tiltcal: error: ...`` on stderr and exits 2.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np

from . import __version__

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage dump
        self.exit(EXIT_USAGE, f"tiltcal: error: {message}\n")


def _positive(kind):
    def parse(s: str):
        try:
            v = kind(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not a number") from None
        if not np.isfinite(v) or v <= 0:
            raise argparse.ArgumentTypeError(f"{s!r} must be positive")
        return v

    return parse


def _nonnegative(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a number") from None
    if not np.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"{s!r} must be zero or positive")
    return v


def _build_parser() -> argparse.ArgumentParser:
    from .cod import COD_METHODS
    from .detect import DETECTORS
    from .export import EXPORT_FORMATS
    from .pipeline import METHODS, SELECTIONS

    p = _Parser(prog="tiltcal", description="Calibrate cameras with a tilted sensor (generalized RAC).")
    p.add_argument("--version", action="version", version=f"tiltcal {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    c = sub.add_parser("calibrate", help="calibrate from a CSV of 3-D points and pixels")
    c.add_argument("points", help="CSV with the header view,X,Y,Z,u,v (mm, px)")
    c.add_argument(
        "--pixel-size", nargs=2, type=_positive(float), required=True, metavar=("SX", "SY"), help="pixel pitch in mm"
    )
    c.add_argument(
        "--image-size", nargs=2, type=_positive(int), required=True, metavar=("W", "H"), help="image size in pixels"
    )
    _calibration_options(c, METHODS, COD_METHODS, SELECTIONS)
    c.add_argument("--output", "-o", help="write the calibration JSON here")

    d = sub.add_parser("demo", help="simulate the paper's camera and calibrate it with RAC and gRAC")
    d.add_argument("--noise", type=_nonnegative, default=0.1, help="pixel noise, px (default 0.1)")
    d.add_argument("--seed", type=int, default=0)

    s = sub.add_parser("simulate", help="write a simulated points CSV (or checkerboard images) and its truth")
    s.add_argument("--output", "-o", required=True, help="points CSV to write (with --images: a folder)")
    s.add_argument("--images", action="store_true", help="render checkerboard images instead of points")
    s.add_argument(
        "--manifest",
        action="store_true",
        help="with --images: a 2.5-D capture (board moved along its normal) and its manifest.csv",
    )
    s.add_argument("--board", default="9x6", help="with --images: inner corners COLSxROWS (default 9x6)")
    s.add_argument("--square-mm", type=_positive(float), default=10.0, help="with --images: square size, mm")
    s.add_argument("--noise-gray", type=_nonnegative, default=1.5, help="with --images: sensor noise, grey levels")
    s.add_argument("--truth", help="write the true intrinsics and poses as JSON here")
    s.add_argument(
        "--views",
        type=_positive(int),
        help="points: 1 (default) the paper's single 2.5-D view, more: camera placements around a 2.5-D board; "
        "images: board poses (default 8) or, with --manifest, camera placements (default 3)",
    )
    s.add_argument("--corners", type=_positive(int), default=21, help="board corners per side")
    s.add_argument("--noise", type=_nonnegative, default=0.1, help="pixel noise, px")
    s.add_argument("--tilt", nargs=2, type=float, metavar=("RHO", "SIGMA"), help="sensor tilt in degrees")
    s.add_argument("--seed", type=int, default=0)
    dt = sub.add_parser("detect", help="find checkerboard corners in images; write the points CSV")
    dt.add_argument("images", nargs="*", help="image files (with --manifest, optional)")
    dt.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6")
    dt.add_argument("--square-mm", type=_positive(float), required=True, help="square size, mm")
    dt.add_argument("--manifest", help="CSV image,view,z_mm: a 2.5-D capture (images of one view share a pose)")
    dt.add_argument("--detector", choices=DETECTORS, default=DETECTORS[0], help="OpenCV detector (default sb)")
    dt.add_argument("--output", "-o", required=True, help="points CSV to write (and OUTPUT.detect.json beside it)")

    x = sub.add_parser("export", help="export a calibration for other tools")
    x.add_argument("camera", help="calibration JSON from tiltcal calibrate")
    x.add_argument("--format", choices=EXPORT_FORMATS, default=EXPORT_FORMATS[0])
    x.add_argument("--output", "-o", required=True)

    u = sub.add_parser("undistort", help="write frontal, distortion-free images")
    u.add_argument("camera", help="calibration JSON from tiltcal calibrate")
    u.add_argument("images", nargs="+")
    u.add_argument("--output", "-o", required=True, help="folder for the undistorted images (same names)")

    r = sub.add_parser("report", help="figures and an HTML page of a calibration")
    r.add_argument("camera", help="calibration JSON from tiltcal calibrate")
    r.add_argument("points", help="the points CSV it was calibrated from")
    r.add_argument("--output", "-o", required=True, help="folder for the PNGs and index.html")

    e = sub.add_parser("experiment", help="reproduce the paper's experiments (figures and tables)")
    esub = e.add_subparsers(dest="experiment", required=True, parser_class=_Parser)
    ns = esub.add_parser("noise-sweep", help="the paper's Fig. 5: error against pixel noise")
    ns.add_argument("--output", "-o", required=True, help="folder for noise_sweep.csv and noise_sweep.png")
    ns.add_argument("--trials", type=_positive(int), default=100)
    ns.add_argument("--levels", default="0.05:1.0:0.05", help="START:STOP:STEP or a list, px (default 0.05:1.0:0.05)")
    ns.add_argument("--seed", type=int, default=0)
    _cluster_args(ns)
    rv = esub.add_parser("rac-vs-grac", help="the paper's Table I, simulated and on Zhang's real points")
    rv.add_argument("--output", "-o", required=True, help="folder for table.md and table.csv")
    rv.add_argument("--data", help="a folder holding zhang_msr/ (default: the copy shipped with tiltcal)")
    rv.add_argument("--seed", type=int, default=0)
    cs = esub.add_parser("cod", help="centre-of-distortion study: score maps, search paths, comparison")
    cs.add_argument("--output", "-o", required=True, help="folder for cod.png, cod_comparison.csv and .md")
    cs.add_argument("--trials", type=_positive(int), default=10)
    cs.add_argument("--seed", type=int, default=0)
    _cluster_args(cs)

    b = sub.add_parser("batch", help="calibrate many cameras (one points CSV each) in parallel")
    b.add_argument("inputs", nargs="*", help="points CSV files")
    b.add_argument("--pixel-size", nargs=2, type=_positive(float), metavar=("SX", "SY"), help="shared pixel pitch, mm")
    b.add_argument("--image-size", nargs=2, type=_positive(int), metavar=("W", "H"), help="shared image size, px")
    b.add_argument("--manifest", help="CSV file,sx,sy,width,height: per-file sizes")
    _calibration_options(b, METHODS, COD_METHODS, SELECTIONS)
    b.add_argument("--output", "-o", required=True, help="folder for one JSON per camera and summary.csv")
    _cluster_args(b)
    return p


def _calibration_options(p, methods, cod_methods, selections) -> None:
    """The options of ``calibrate`` that ``batch`` shares (:class:`tiltcal.pipeline.CalibrationOptions`)."""
    p.add_argument("--method", choices=methods, default="grac", help="grac (tilted sensor, default) or rac (frontal)")
    p.add_argument("--cod-method", choices=cod_methods, default="residual", help="centre-of-distortion search")
    p.add_argument("--selection", choices=selections, default="reprojection", help="gRAC hypothesis selection")
    p.add_argument("--no-outlier-rejection", action="store_true", help="use every point (plain least squares)")
    p.add_argument(
        "--outlier-sigma",
        type=_positive(float),
        default=5.0,
        help="reject points beyond this many robust sigmas (default 5)",
    )


def _options(args):
    from .pipeline import CalibrationOptions

    return CalibrationOptions(
        method=args.method,
        cod_method=args.cod_method,
        selection=args.selection,
        outlier_rejection=not args.no_outlier_rejection,
        outlier_sigma=args.outlier_sigma,
    )


def _cluster_args(p) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=_positive(int), help="start a local dask cluster of N worker processes")
    g.add_argument("--scheduler", metavar="ADDRESS", help="submit to an existing dask scheduler, tcp://HOST:PORT")


def _experiment(args) -> int:
    from . import experiments as ex
    from . import figures
    from .atomic import write_text
    from .io import InputError, make_output_dir, rows_to_csv, rows_to_markdown

    if args.experiment == "noise-sweep":
        try:
            levels = ex.parse_levels(args.levels)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        out = make_output_dir(args.output)
        rows = ex.noise_sweep(levels, args.trials, args.seed, args.workers, args.scheduler)
        write_text(out / "noise_sweep.csv", rows_to_csv(rows))
        figures.plot_noise_sweep(rows, out / "noise_sweep.png")
        print(f"wrote {out / 'noise_sweep.csv'} and noise_sweep.png: {len(levels)} levels x {args.trials} trials")
    elif args.experiment == "rac-vs-grac":
        out = make_output_dir(args.output)
        md, csv_text = ex.table1_report(args.data, args.seed)
        write_text(out / "table.md", md)
        write_text(out / "table.csv", csv_text)
        print(md)
    else:
        out = make_output_dir(args.output)
        study = ex.cod_study(trials=args.trials, seed=args.seed, workers=args.workers, scheduler=args.scheduler)
        figures.plot_cod_study(study, out / "cod.png")
        write_text(out / "cod_comparison.csv", rows_to_csv(study["comparison"]))
        md = rows_to_markdown(study["comparison"])
        write_text(out / "cod_comparison.md", md + "\n")
        print(md)
        print(f"wrote {out / 'cod.png'}")
    return 0


def _batch(args) -> int:
    from .batch import plan_batch, run_batch
    from .io import InputError

    if not args.inputs and not args.manifest:
        raise InputError("no input files (give CSV files or --manifest)")
    cams = plan_batch(args.inputs, args.pixel_size, args.image_size, args.manifest)
    rows = run_batch(cams, args.output, _options(args), args.workers, args.scheduler)
    ok = sum(r["status"] == "ok" for r in rows)
    for r in rows:
        if r["status"] != "ok":
            where = "" if r["error"].startswith(r["file"]) else f"{r['file']}: "
            print(f"tiltcal: {where}{r['error']}", file=sys.stderr)
    print(f"{ok} of {len(rows)} cameras calibrated; wrote {args.output}/summary.csv")
    return 0 if ok == len(rows) else 1


def _calibrate(args) -> int:
    from .io import read_points_csv
    from .pipeline import calibrate
    from .report import format_table

    pts = read_points_csv(args.points)
    t0 = time.perf_counter()
    cal = calibrate(
        pts.points_w,
        pts.pixels,
        pts.view,
        tuple(args.pixel_size),
        tuple(args.image_size),
        view_ids=pts.view_ids,
        **vars(_options(args)),
    )
    cf = cal.to_file(elapsed_s=time.perf_counter() - t0)
    for w in cf.warnings:
        print(f"tiltcal: warning: {w['message']}", file=sys.stderr)
    if args.output:
        cf.save(args.output)
    print(format_table(cf))
    if args.output:
        print(f"wrote {args.output}")
    return 0


def _demo(args) -> int:
    from .pipeline import calibrate
    from .report import format_comparison
    from .simulate import paper_dataset

    data = paper_dataset(noise_px=args.noise, seed=args.seed)
    print(
        f"The paper's camera (docs/model.md section 7): one 2.5-D view, {len(data.pixels)} points, "
        f"{args.noise} px noise, seed {args.seed}."
    )
    cols = {"truth": (data.intrinsics, None)}
    for method in ("rac", "grac"):
        t0 = time.perf_counter()
        cal = calibrate(data.points_w, data.pixels, data.view, data.intrinsics.pixel_size_mm, data.image_size, method)
        dt = time.perf_counter() - t0
        cols[f"{method} analytic"] = (cal.analytic, None)
        cols[f"{method} refined"] = (cal.intrinsics, cal.rms_px)
        print(f"  {method}: {dt * 1000:.0f} ms")
    print(format_comparison(cols))
    print(
        "RAC assumes a frontal sensor: its refined centre of distortion absorbs the 4 degree tilt and its RMS is "
        "higher; gRAC recovers the tilt and reaches the noise floor (RMS ~ noise * sqrt(2))."
    )
    return 0


def _simulate(args) -> int:
    from dataclasses import replace

    from .atomic import write_json
    from .io import write_points_csv
    from .simulate import multiview_dataset, paper_camera, paper_dataset, truth_dict

    cam = paper_camera()
    if args.tilt:
        cam = replace(cam, rho=float(np.radians(args.tilt[0])), sigma=float(np.radians(args.tilt[1])))
    if args.images:
        return _simulate_images(args, cam)
    if (args.views or 1) == 1:
        data = paper_dataset(args.noise, args.seed, cam)
    else:
        data = multiview_dataset(cam, args.views, args.noise, args.seed, corners=args.corners)
    ids = [str(v) for v in range(len(data.poses))]
    write_points_csv(args.output, ids, data.view, data.points_w, data.pixels)
    if args.truth:
        write_json(args.truth, truth_dict(data.intrinsics, data.image_size, data.poses, ids, noise_px=args.noise))
    print(f"wrote {args.output}: {len(data.pixels)} points in {len(data.poses)} view(s)")
    return 0


def _detect(args) -> int:
    from pathlib import Path

    from .atomic import write_json
    from .detect import detect_images, detection_points, parse_board, summarise_failures
    from .io import InputError, write_points_csv

    board = parse_board(args.board)
    if not args.images and not args.manifest:
        raise InputError("no images (give image files or --manifest)")
    results = detect_images(args.images, board, args.detector, args.manifest)
    for r in results:
        if r.status != "found":
            print(f"tiltcal: {r.message}", file=sys.stderr)
    reason = summarise_failures(results)
    if reason:
        raise InputError(reason)
    pts = detection_points(results, board, args.square_mm)
    out = Path(args.output)
    sidecar = out.with_name(out.name + ".detect.json")
    write_json(
        sidecar,
        {
            "board": list(board),
            "square_mm": args.square_mm,
            "detector": args.detector,
            "images": [{"image": r.image, "view": r.view, "z_mm": r.z_mm, "status": r.status} for r in results],
        },
    )
    write_points_csv(out, pts.view_ids, pts.view, pts.points_w, pts.pixels)
    n_found = sum(r.status == "found" for r in results)
    print(
        f"{n_found} of {len(results)} images: {len(pts.pixels)} corners in {len(pts.view_ids)} view(s); "
        f"wrote {out} and {sidecar}"
    )
    return 0


def _export(args) -> int:
    from .calibration_file import CalibrationFile
    from .export import export

    export(CalibrationFile.load(args.camera), args.output, args.format)
    print(f"wrote {args.output}")
    return 0


def _undistort(args) -> int:
    from pathlib import Path

    from .calibration_file import CalibrationFile
    from .detect import quiet_cv2
    from .io import make_output_dir
    from .render import write_image
    from .undistort import undistort_image, undistortion_maps

    cam = CalibrationFile.load(args.camera)
    out = make_output_dir(args.output)
    cv2 = quiet_cv2()
    maps: dict[tuple[int, int], tuple] = {}
    failed = 0
    for name in args.images:
        img = cv2.imread(name, cv2.IMREAD_UNCHANGED)
        if img is None:
            reason = "not a readable image" if Path(name).exists() else "no such file"
            print(f"tiltcal: {name}: {reason}", file=sys.stderr)
            failed += 1
            continue
        size = (img.shape[1], img.shape[0])
        if size != tuple(cam.image_size):
            print(
                f"tiltcal: {name}: {size[0]}x{size[1]}, but the camera is {cam.image_size[0]}x{cam.image_size[1]}",
                file=sys.stderr,
            )
            failed += 1
            continue
        if size not in maps:
            maps[size] = undistortion_maps(cam.intrinsics, size)
        write_image(out / Path(name).name, undistort_image(img, maps[size]))
    print(f"undistorted {len(args.images) - failed} of {len(args.images)} images into {out}")
    return 0 if failed == 0 else 1


def _report(args) -> int:
    from .calibration_file import CalibrationFile
    from .io import read_points_csv
    from .report_html import write_report

    index = write_report(CalibrationFile.load(args.camera), read_points_csv(args.points), args.output)
    print(f"wrote {index}")
    return 0


def _simulate_images(args, cam) -> int:
    from .atomic import write_json, write_text
    from .detect import parse_board
    from .io import make_output_dir, rows_to_csv
    from .render import Board, capture, write_image
    from .simulate import PAPER_IMAGE_SIZE, truth_dict

    cols, rows = parse_board(args.board)
    board = Board(cols, rows, args.square_mm)
    kind = "2.5d" if args.manifest else "planar"
    n_views = args.views or (3 if args.manifest else 8)
    out = make_output_dir(args.output)
    shots = capture(
        cam, board, PAPER_IMAGE_SIZE, kind=kind, n_views=n_views, seed=args.seed, noise_gray=args.noise_gray
    )
    for shot in shots:
        write_image(out / shot.name, shot.image)
    images = [
        {"image": s.name, "view": s.view, "z_mm": s.z_mm, "rvec": list(s.pose.rvec), "tvec_mm": list(s.pose.tvec_mm)}
        for s in shots
    ]
    board_doc = {"cols": cols, "rows": rows, "square_mm": args.square_mm}
    write_json(out / "truth.json", truth_dict(cam, PAPER_IMAGE_SIZE, board=board_doc, kind=kind, images=images))
    if args.manifest:
        manifest = [{"image": s.name, "view": s.view, "z_mm": s.z_mm} for s in shots]
        write_text(out / "manifest.csv", rows_to_csv(manifest))
    print(f"wrote {len(shots)} images, truth.json{' and manifest.csv' if args.manifest else ''} to {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from .io import InputError, one_line
    from .parallel import ClusterError
    from .pipeline import CalibrationError

    args = _build_parser().parse_args(argv)
    handlers = {
        "calibrate": _calibrate,
        "demo": _demo,
        "simulate": _simulate,
        "experiment": _experiment,
        "batch": _batch,
        "detect": _detect,
        "export": _export,
        "undistort": _undistort,
        "report": _report,
    }
    try:
        # numeric warnings of degenerate data are not for the user's terminal: errors are reported
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            return handlers[args.command](args)
    except (InputError, CalibrationError, ClusterError) as exc:
        print(f"tiltcal: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        reason = f"{exc.filename or ''}: {exc.strerror or exc}"
        print(f"tiltcal: error: {one_line(reason)}", file=sys.stderr)
        return EXIT_USAGE
    except np.linalg.LinAlgError as exc:
        print(f"tiltcal: error: the data is degenerate ({one_line(exc)})", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
