"""Command-line interface: parses arguments and calls the library; nothing else.

Every failure the user can cause prints one line ``tiltcal: error: ...`` on stderr and exits 2;
Ctrl-C and SIGTERM print one line and exit 130 and 143 (:func:`main`).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager

from . import __version__

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage dump
        self.exit(EXIT_USAGE, f"tiltcal: error: {message}\n")


def _number(kind, low, high, low_open: bool = False, unit: str = ""):
    """An argparse type: a ``kind`` number in ``[low, high]`` (``(low, high]`` when ``low_open``)."""

    def parse(s: str):
        try:
            v = kind(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not {'an integer' if kind is int else 'a number'}") from None
        if not ((low < v) if low_open else (low <= v)) or not v <= high:  # NaN fails too
            span = f"{'(' if low_open else '['}{low:g}, {high:g}]{unit}"
            raise argparse.ArgumentTypeError(f"{s!r} must lie in {span}")
        return v

    return parse


SEED = _number(int, 0, 2**32 - 1)
NOISE_PX = _number(float, 0.0, 100.0, unit=" px")
PIXEL_MM = _number(float, 0.0, 1e3, low_open=True, unit=" mm")
IMAGE_PX = _number(int, 1, 2**31 - 1)
SQUARE_MM = _number(float, 1e-3, 1e6, unit=" mm")  # a micrometre to a kilometre
COUNT = _number(int, 1, 1_000_000)


def _build_parser() -> argparse.ArgumentParser:
    from .cod import COD_METHODS
    from .detect import DETECTOR_CHOICES, REFINERS
    from .export import EXPORT_FORMATS
    from .pipeline import METHODS, SELECTIONS

    p = _Parser(prog="tiltcal", description="Calibrate cameras with a tilted sensor (generalized RAC).")
    p.add_argument("--version", action="version", version=f"tiltcal {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    c = sub.add_parser("calibrate", help="calibrate from a CSV of 3-D points and pixels")
    c.add_argument("points", help="CSV with the header view,X,Y,Z,u,v (mm, px)")
    c.add_argument(
        "--pixel-size", nargs=2, type=PIXEL_MM, required=True, metavar=("SX", "SY"), help="pixel pitch in mm"
    )
    c.add_argument(
        "--image-size",
        nargs=2,
        type=IMAGE_PX,
        metavar=("W", "H"),
        help="image size in pixels (default: the image_size of POINTS.detect.json, which tiltcal detect writes)",
    )
    c.add_argument(
        "--exclude-views",
        action="append",
        metavar="A,B",
        help="leave these views (the CSV's labels, comma-separated; repeatable) out of the calibration",
    )
    _calibration_options(c, METHODS, COD_METHODS, SELECTIONS)
    c.add_argument("--output", "-o", help="write the calibration JSON here")

    d = sub.add_parser("demo", help="simulate the paper's camera and calibrate it with RAC and gRAC")
    d.add_argument("--noise", type=NOISE_PX, default=0.1, help="pixel noise, px (default 0.1)")
    d.add_argument("--seed", type=SEED, default=0)

    s = sub.add_parser("simulate", help="write a simulated points CSV (or checkerboard images) and its truth")
    s.add_argument("--output", "-o", required=True, help="points CSV to write (with --images: a folder)")
    s.add_argument("--images", action="store_true", help="render images of the --board target instead of points")
    s.add_argument(
        "--planar",
        action="store_true",
        help="points: views of a flat board (--board corners, --square-mm pitch; --views default 12) instead "
        "of the 2.5-D target",
    )
    s.add_argument(
        "--manifest",
        action="store_true",
        help="with --images: a 2.5-D capture (board moved along its normal) and its manifest.csv",
    )
    s.add_argument(
        "--board",
        help="with --planar: inner corners COLSxROWS (default 9x6); with --images: a target (default 9x6), 9x6, "
        "checkerboard:9x6:10, charuco:11x8:15:11:DICT_5X5_100, circles:4x11:20[:DIAM] or acircles:4x11:20[:DIAM]",
    )
    s.add_argument(
        "--square-mm",
        type=SQUARE_MM,
        help="with --images or --planar: square size, mm (default 10, or the size in --board)",
    )
    s.add_argument(
        "--noise-gray", type=_number(float, 0.0, 255.0), help="with --images: sensor noise, grey levels (default 1.5)"
    )
    s.add_argument(
        "--laser",
        action="store_true",
        help="a laser profile sensor (README, Laser triangulation): a folder with points.csv, laser.csv, "
        "profile.csv and truth.json; with --images, board and laser-line images instead of the two CSVs of pixels",
    )
    s.add_argument(
        "--saturate",
        action="store_true",
        help="with --images --laser: a laser bright enough to clip (a flat-topped line)",
    )
    s.add_argument("--truth", help="write the true intrinsics and poses as JSON here")
    s.add_argument(
        "--views",
        type=_number(int, 1, 10_000),
        help="points: 1 (default) the paper's single 2.5-D view, more: camera placements around a 2.5-D board; "
        "images: board poses (default 8) or, with --manifest, camera placements (default 3); "
        "--laser: board poses (default 10)",
    )
    s.add_argument("--corners", type=_number(int, 2, 1000), help="board corners per side (default 21)")
    s.add_argument("--noise", type=NOISE_PX, default=0.1, help="pixel noise, px")
    tilt = _number(float, -89.0, 89.0, unit=" deg")
    s.add_argument("--tilt", nargs=2, type=tilt, metavar=("RHO", "SIGMA"), help="sensor tilt in degrees")
    s.add_argument("--seed", type=SEED, default=0)
    dt = sub.add_parser("detect", help="find checkerboard corners in images; write the points CSV")
    dt.add_argument("images", nargs="*", help="image files (with --manifest, optional)")
    dt.add_argument(
        "--laser",
        action="store_true",
        help="find the laser line's sub-pixel centre instead (Steger's method) and write a laser CSV view,u,v; "
        "an image's view is its name up to the extension and a '.laser' before it (pose03.laser.png: pose03)",
    )
    dt.add_argument(
        "--board",
        help="the target (required without --laser): inner corners COLSxROWS (9x6, with --square-mm), "
        "checkerboard:9x6:10, "
        "charuco:11x8:15:11:DICT_5X5_100, circles:4x11:20[:DIAM] or acircles:4x11:20[:DIAM] (README, Targets)",
    )
    dt.add_argument("--square-mm", type=SQUARE_MM, help="square size, mm (optional when --board gives it)")
    dt.add_argument("--manifest", help="CSV image,view,z_mm: a 2.5-D capture (images of one view share a pose)")
    dt.add_argument(
        "--detector",
        choices=DETECTOR_CHOICES,
        default="auto",
        help="OpenCV detector: auto (default: sb, then classic where sb finds nothing), sb or classic",
    )
    dt.add_argument(
        "--refine",
        choices=REFINERS,
        default="saddle",
        help="corner refinement: saddle (default: tiltcal's blurred-saddle fit) or none (OpenCV's corners)",
    )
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
    ns.add_argument("--trials", type=COUNT, default=100)
    ns.add_argument("--levels", default="0.05:1.0:0.05", help="START:STOP:STEP or a list, px (default 0.05:1.0:0.05)")
    ns.add_argument("--seed", type=SEED, default=0)
    _cluster_args(ns)
    rv = esub.add_parser("rac-vs-grac", help="the paper's Table I, simulated and on Zhang's real points")
    rv.add_argument("--output", "-o", required=True, help="folder for table.md and table.csv")
    rv.add_argument("--data", help="a folder holding zhang_msr/ (default: the copy shipped with tiltcal)")
    rv.add_argument("--seed", type=SEED, default=0)
    cs = esub.add_parser("cod", help="centre-of-distortion study: score maps, search paths, comparison")
    cs.add_argument("--output", "-o", required=True, help="folder for cod.png, cod_comparison.csv and .md")
    cs.add_argument("--trials", type=COUNT, default=10)
    cs.add_argument("--seed", type=SEED, default=0)
    _cluster_args(cs)

    io_ = sub.add_parser("import-opencv", help="a tiltcal calibration JSON from an OpenCV calibration file")
    io_.add_argument("camera", help="OpenCV calibration (YAML, XML or JSON, the keys of OpenCV's tutorial)")
    io_.add_argument(
        "--pixel-size",
        nargs=2,
        type=PIXEL_MM,
        metavar=("SX", "SY"),
        help="pixel pitch in mm (lambda = fy SY; with fx != fy the pitch becomes lambda/fx, SY); required "
        "unless the file records pixel_size_mm (tiltcal's export)",
    )
    io_.add_argument(
        "--image-size", nargs=2, type=IMAGE_PX, metavar=("W", "H"), help="image size in pixels, if the file lacks it"
    )
    io_.add_argument("--output", "-o", required=True, help="calibration JSON to write")

    cm = sub.add_parser("compare", help="the projection difference of two calibrations, px")
    cm.add_argument("a", help="tiltcal calibration JSON or OpenCV calibration file")
    cm.add_argument("b", help="tiltcal calibration JSON or OpenCV calibration file")
    cm.add_argument("--pixels", metavar="POINTS.csv", help="compare at the pixels of this points CSV, not a grid")
    cm.add_argument(
        "--step-px", type=_number(float, 1.0, 1e6, unit=" px"), default=16.0, help="grid spacing, px (default 16)"
    )
    cm.add_argument(
        "--image-size", nargs=2, type=IMAGE_PX, metavar=("W", "H"), help="image size, if neither file gives it"
    )
    cm.add_argument(
        "--pixel-size",
        nargs=2,
        type=PIXEL_MM,
        metavar=("SX", "SY"),
        help="pitch of the OpenCV files, mm (the difference in pixels does not depend on it; default: the "
        "file's pixel_size_mm, else the other file's pitch)",
    )
    cm.add_argument("--output", "-o", help="write the comparison JSON here")

    la = sub.add_parser("laser", help="laser triangulation: calibrate the light sheet, measure profiles in mm")
    lsub = la.add_subparsers(dest="laser_command", required=True, parser_class=_Parser)
    lc = lsub.add_parser("calibrate", help="fit the laser sheet to laser-line pixels of calibration views")
    lc.add_argument("camera", help="calibration JSON from tiltcal calibrate (the views the laser lines were seen in)")
    lc.add_argument("laser", help="CSV with the header view,u,v[,z_mm]: laser-line pixels of those views")
    lc.add_argument(
        "--method",
        choices=("joint", "two-step"),
        default="joint",
        help="joint (default: camera, poses and sheet refined together) or two-step (rays on the boards, a plane fit)",
    )
    lc.add_argument("--output", "-o", required=True, help="write the sheet (PLANE.json) here")
    lm = lsub.add_parser("measure", help="3-D points (mm, camera frame) of laser-line pixels on an object")
    lm.add_argument("camera", help="the calibration JSON the sheet was calibrated with")
    lm.add_argument("plane", help="PLANE.json from tiltcal laser calibrate")
    lm.add_argument("profile", help="CSV with columns u,v (and any others, passed through)")
    lm.add_argument("--output", "-o", required=True, help="write the points CSV here (adds x_mm,y_mm,z_mm,sigma_mm)")

    b = sub.add_parser("batch", help="calibrate many cameras (one points CSV each) in parallel")
    b.add_argument("inputs", nargs="*", help="points CSV files")
    b.add_argument("--pixel-size", nargs=2, type=PIXEL_MM, metavar=("SX", "SY"), help="shared pixel pitch, mm")
    b.add_argument("--image-size", nargs=2, type=IMAGE_PX, metavar=("W", "H"), help="shared image size, px")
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
        type=_number(float, 3.0, 1e6),
        default=5.0,
        help="reject points beyond this many robust sigmas (default 5, at least 3)",
    )
    p.add_argument(
        "--max-tilt-deg",
        type=_number(float, 0, 90, low_open=True, unit=" degrees"),
        default=45.0,
        help="refuse a sensor tilt beyond this many degrees (default 45, at most 90)",
    )
    p.add_argument(
        "--model",
        type=_lens_model_name,
        default="auto",
        metavar="NAME",
        help="lens model: auto (default: chosen from the data) or a radial part k1|k2|k3|rational, then any "
        "of +tangential +prism +tilt; e.g. k2+tilt (the paper's model), k2 (Tsai's), k3+tangential+tilt",
    )
    p.add_argument(
        "--tilt-prior",
        nargs=3,
        action=_TiltPrior,
        metavar=("RHO", "SIGMA", "SD"),
        help="a Gaussian prior on the sensor tilt, degrees: means RHO, SIGMA within (-90, 90), one-sigma SD > 0 "
        "(the model gets the tilt if it lacks it)",
    )
    p.add_argument(
        "--no-tilt-evidence",
        action="store_true",
        help="with --model NAME: skip the tilt-against-decentering tests (three fewer fits)",
    )


def _lens_model_name(s: str) -> str:
    """An argparse type: ``auto`` or a lens model's name (:func:`tiltcal.parameters.lens_model`), canonical."""
    if s == "auto":
        return s
    from .parameters import lens_model

    try:
        return lens_model(s).name
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class _TiltPrior(argparse.Action):
    """``--tilt-prior RHO SIGMA SD``: three numbers, degrees; RHO and SIGMA within (-90, 90), SD > 0."""

    def __call__(self, parser, namespace, values, option_string=None):
        out = []
        for name, text in zip(("RHO", "SIGMA", "SD"), values):
            try:
                v = float(text)
            except ValueError:
                parser.error(f"argument {option_string}: {name} {text!r} is not a number")
            if name == "SD" and not 0 < v < math.inf:
                parser.error(f"argument {option_string}: SD {text!r} must be positive (degrees)")
            if name != "SD" and not -90 < v < 90:
                parser.error(f"argument {option_string}: {name} {text!r} must lie in (-90, 90) deg")
            out.append(v)
        setattr(namespace, self.dest, tuple(out))


def _options(args):
    from .pipeline import CalibrationOptions

    return CalibrationOptions(
        method=args.method,
        cod_method=args.cod_method,
        selection=args.selection,
        outlier_rejection=not args.no_outlier_rejection,
        outlier_sigma=args.outlier_sigma,
        max_tilt_deg=args.max_tilt_deg,
        model=args.model,
        tilt_prior=args.tilt_prior,
        tilt_evidence=not args.no_tilt_evidence,
    )


def _cluster_args(p) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=_number(int, 1, 256), help="start a local dask cluster of N worker processes")
    g.add_argument("--scheduler", metavar="ADDRESS", help="submit to an existing dask scheduler, tcp://HOST:PORT")


_EXPERIMENT_FILES = {
    "noise-sweep": ("noise_sweep.csv", "noise_sweep.png"),
    "rac-vs-grac": ("table.md", "table.csv"),
    "cod": ("cod.png", "cod_comparison.csv", "cod_comparison.md"),
}


def _experiment(args) -> int:
    from pathlib import Path

    from . import experiments as ex
    from . import figures
    from .atomic import check_outputs, output_files, write_text
    from .io import InputError, rows_to_csv, rows_to_markdown

    names = _EXPERIMENT_FILES[args.experiment]
    data = args.experiment == "rac-vs-grac" and args.data is not None
    inputs = sorted((Path(args.data) / "zhang_msr").rglob("*")) if data else []
    check_outputs([Path(args.output) / n for n in names], inputs, folders="created")
    if args.experiment == "noise-sweep":
        try:
            levels = ex.parse_levels(args.levels)
        except ValueError as exc:
            raise InputError(str(exc)) from None
    # the folder exists during the run (it cannot be made: an error now, not after the run) and
    # the files appear together at its end: an interrupted run leaves the folder as it was
    with output_files(args.output, names) as stage:
        if args.experiment == "noise-sweep":
            rows = ex.noise_sweep(levels, args.trials, args.seed, args.workers, args.scheduler)
            write_text(stage / "noise_sweep.csv", rows_to_csv(rows))
            figures.plot_noise_sweep(rows, stage / "noise_sweep.png")
            summary = f"wrote {Path(args.output) / 'noise_sweep.csv'} and noise_sweep.png: "
            summary += f"{len(levels)} levels x {args.trials} trials"
        elif args.experiment == "rac-vs-grac":
            summary, csv_text = ex.table1_report(args.data, args.seed)
            write_text(stage / "table.md", summary)
            write_text(stage / "table.csv", csv_text)
        else:
            study = ex.cod_study(trials=args.trials, seed=args.seed, workers=args.workers, scheduler=args.scheduler)
            figures.plot_cod_study(study, stage / "cod.png")
            write_text(stage / "cod_comparison.csv", rows_to_csv(study["comparison"]))
            md = rows_to_markdown(study["comparison"])
            write_text(stage / "cod_comparison.md", md + "\n")
            summary = f"{md}\nwrote {Path(args.output) / 'cod.png'}"
    print(summary)
    return 0


def _batch(args) -> int:
    from .batch import plan_batch, run_batch
    from .io import InputError

    if not args.inputs and not args.manifest:
        raise InputError("no input files (give CSV files or --manifest)")
    cams = plan_batch(args.inputs, args.pixel_size, args.image_size, args.manifest)
    manifest = [args.manifest] if args.manifest else []
    rows = run_batch(cams, args.output, _options(args), args.workers, args.scheduler, inputs=manifest)
    ok = sum(r["status"] == "ok" for r in rows)
    for r in rows:
        if r["status"] == "error":
            where = "" if r["error"].startswith(r["file"]) else f"{r['file']}: "
            print(f"tiltcal: {where}{r['error']}", file=sys.stderr)
    unfinished = [r for r in rows if r["status"] == "unfinished"]
    if unfinished:  # the cluster failed: one line for all its cameras (their rows hold the reason)
        reason = unfinished[0]["error"]
        print(f"tiltcal: error: {len(unfinished)} of {len(rows)} cameras unfinished: {reason}", file=sys.stderr)
    print(f"{ok} of {len(rows)} cameras calibrated; wrote {args.output}/summary.csv")
    return EXIT_USAGE if unfinished else 0 if ok == len(rows) else 1


def _excluded_views(pts, values, points) -> tuple[list[str], object, object]:
    """``--exclude-views``: the labels left out, the points kept and their rows in the CSV (0-based).

    Each value is a view label or labels separated by commas; an unknown label is an :class:`InputError`.
    """
    from .calibration_file import without_views
    from .io import InputError, shorten

    index = {v: i for i, v in enumerate(pts.view_ids)}
    excluded: dict[str, None] = {}
    for value in values or ():
        for label in [value] if value in index else value.split(","):
            label = label if label in index else label.strip()
            if label not in index:
                known = ", ".join(shorten(v) for v in pts.view_ids[:10]) + (", ..." if len(pts.view_ids) > 10 else "")
                raise InputError(f"{points}: --exclude-views: no view {shorten(label)!r} (the CSV's views: {known})")
            excluded[label] = None
    if len(excluded) == len(pts.view_ids):
        raise InputError(f"{points}: --exclude-views leaves no view to calibrate")
    kept, rows = without_views(pts, list(excluded))
    return list(excluded), kept, rows


def _csv_rows(text: str, rows) -> str:
    """A library message about the rows calibrated, its ``data row N`` (1-based) renumbered as the CSV's."""
    import re

    return re.sub(r"data row (\d+)", lambda m: f"data row {int(rows[int(m.group(1)) - 1]) + 1}", text)


def _calibrate(args) -> int:
    from dataclasses import replace

    from .atomic import check_outputs
    from .detect import sidecar_image_size, sidecar_path
    from .io import read_points_csv
    from .pipeline import CalibrationError, calibrate
    from .report import format_table, format_views

    if args.output is not None:
        check_outputs([args.output], [args.points, sidecar_path(args.points)])
    pts = read_points_csv(args.points)
    image_size = sidecar_image_size(args.points, pts.view_ids, args.image_size)
    excluded, used, rows = _excluded_views(pts, args.exclude_views, args.points)
    t0 = time.perf_counter()
    try:
        cal = calibrate(
            used.points_w,
            used.pixels,
            used.view,
            tuple(args.pixel_size),
            tuple(image_size),
            view_ids=used.view_ids,
            **vars(_options(args)),
        )
    except CalibrationError as exc:  # the library names the row or view; the file is the CLI's to add
        raise CalibrationError(f"{args.points}: {_csv_rows(str(exc), rows) if excluded else exc}") from None
    cf = cal.to_file(elapsed_s=time.perf_counter() - t0)
    if excluded:  # rows of the CSV, not of the rows calibrated
        cf = cf.on_rows(rows, excluded)
        cf = replace(cf, warnings=tuple({**w, "message": _csv_rows(w["message"], rows)} for w in cf.warnings))
    for w in cf.warnings:
        print(f"tiltcal: warning: {w['message']}", file=sys.stderr)
    if cal.verdict:
        print(f"tiltcal: {cal.verdict}", file=sys.stderr)
    if args.output is not None:
        cf.save(args.output)
    print(format_table(cf))
    print(format_views(cf, pts.points_w))
    if args.output is not None:
        print(f"wrote {args.output}")
    return 0


def _demo(args) -> int:
    from .experiments import PAPER_MODELS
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
        # the RAC column shows what a frontal model does to a tilted sensor: the gate would refuse it
        cal = calibrate(
            data.points_w, data.pixels, data.view, data.intrinsics.pixel_size_mm, data.image_size, method,
            acceptance=method == "grac", model=PAPER_MODELS[method],
        )
        dt = time.perf_counter() - t0
        cols[f"{method} analytic"] = (cal.analytic, None)
        cols[f"{method} refined"] = (cal.intrinsics, cal.rms_px)
        print(f"  {method}: {dt * 1000:.0f} ms")
    print(format_comparison(cols))
    print(
        "RAC assumes a frontal sensor: its refined centre of distortion absorbs the 4 degree tilt and its RMS is "
        "higher; gRAC recovers the tilt and reaches the noise floor (RMS ~ noise * sqrt(2))."
    )
    t0 = time.perf_counter()
    auto = calibrate(data.points_w, data.pixels, data.view, data.intrinsics.pixel_size_mm, data.image_size)
    print(
        f"tiltcal's default (--model auto, {(time.perf_counter() - t0) * 1000:.0f} ms) chose {auto.model.name}: "
        f"{auto.tilt_evidence.sentence}."
    )
    return 0


def _simulate(args) -> int:
    from dataclasses import replace

    from .atomic import check_outputs, write_json
    from .io import InputError, write_points_csv
    from .simulate import multiview_dataset, paper_camera, paper_dataset, planar_dataset, truth_dict

    cam = paper_camera()
    if args.tilt:
        cam = replace(cam, rho=math.radians(args.tilt[0]), sigma=math.radians(args.tilt[1]))
    if args.saturate and not (args.laser and args.images):
        raise InputError("--saturate needs --images --laser (it makes the rendered laser line clip)")
    if args.laser:
        return _simulate_laser(args)
    if args.images:
        return _simulate_images(args, cam)
    check_outputs([args.output] + ([args.truth] if args.truth is not None else []))
    if args.planar:
        from .detect import parse_board

        board = parse_board(args.board or "9x6")
        pitch = 10.0 if args.square_mm is None else args.square_mm
        data = planar_dataset(cam, args.views or 12, args.noise, args.seed, corners=board, pitch_mm=pitch)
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


def _detect(args) -> int:
    from .atomic import atomic_path, write_json
    from .detect import detect_images, detect_outputs, detection_points, points_digest, summarise_failures
    from .io import InputError, one_line, write_points_csv
    from .targets import parse_target

    if args.laser:
        return _detect_laser(args)
    if args.board is None:
        raise InputError("--board is required (the target; or --laser for laser-line images)")
    target = parse_target(args.board, args.square_mm)
    board = target.board
    if not args.images and not args.manifest:
        raise InputError("no images (give image files or --manifest)")
    out, sidecar = detect_outputs(args.output, args.images, args.manifest)
    results = detect_images(args.images, target, args.detector, args.manifest, refine=args.refine)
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
    from .atomic import check_outputs, write_text
    from .io import InputError
    from .laser_file import laser_csv_text
    from .laser_line import detect_laser_images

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


def _export(args) -> int:
    from .atomic import check_outputs
    from .calibration_file import CalibrationFile
    from .export import export

    check_outputs([args.output], [args.camera])
    export(CalibrationFile.load(args.camera), args.output, args.format)
    print(f"wrote {args.output}")
    return 0


def _import_opencv(args) -> int:
    from .atomic import check_outputs
    from .io import InputError
    from .opencv_file import OpenCVCalibration, implied_model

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


def _compare(args) -> int:
    from .atomic import check_outputs, write_json
    from .io import read_points_csv
    from .projection_diff import compare_files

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


def _undistort(args) -> int:
    from .calibration_file import CalibrationFile
    from .io import make_output_dir, one_line
    from .render import write_image
    from .undistort import output_paths, read_source, undistort_image, undistortion_maps

    cam = CalibrationFile.load(args.camera)
    targets = output_paths(args.images, args.output, args.camera)  # refused before the folder is made
    out = make_output_dir(args.output)
    size = tuple(cam.image_size)
    maps = None
    failed = 0
    for name, target in zip(args.images, targets):
        img = read_source(name, size)
        if isinstance(img, str):
            print(f"tiltcal: {one_line(name)}: {img}", file=sys.stderr)
            failed += 1
            continue
        if maps is None:
            maps = undistortion_maps(cam.intrinsics, size)
        try:
            write_image(target, undistort_image(img, maps))
        except OSError as exc:
            print(f"tiltcal: {one_line(target)}: cannot write: {one_line(exc.strerror or exc)}", file=sys.stderr)
            failed += 1
    print(f"undistorted {len(args.images) - failed} of {len(args.images)} images into {out}")
    return 0 if failed == 0 else 1


def _report(args) -> int:
    from pathlib import Path

    from .atomic import check_outputs
    from .calibration_file import CalibrationFile
    from .io import InputError, read_points_csv
    from .report_html import REPORT_FILES, check_pair, write_report

    check_outputs([Path(args.output) / f for f in REPORT_FILES], [args.camera, args.points], folders="created")
    cf, pts = CalibrationFile.load(args.camera), read_points_csv(args.points)
    try:
        check_pair(cf, pts)
    except InputError as exc:
        raise InputError(f"{args.points} is not the points CSV of {args.camera}: {exc}") from None
    index = write_report(cf, pts, args.output)
    print(f"wrote {index}")
    return 0


def _laser(args) -> int:
    return _laser_calibrate(args) if args.laser_command == "calibrate" else _laser_measure(args)


def _laser_calibrate(args) -> int:
    from .atomic import check_outputs
    from .calibration_file import CalibrationFile
    from .io import InputError
    from .laser import SheetError, fit_sheet, sheet_warnings
    from .laser_file import PlaneFile, read_laser_csv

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
    import numpy as np

    from .atomic import check_outputs
    from .calibration_file import CalibrationFile
    from .io import InputError
    from .laser import MIN_RAY_SHEET_ANGLE_DEG, measure_profile
    from .laser_file import PlaneFile, read_profile_csv, write_points_csv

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


def _simulate_laser(args) -> int:
    from dataclasses import replace

    from .atomic import check_outputs, output_files, write_json, write_text
    from .io import InputError, rows_to_csv, write_points_csv
    from .laser_file import laser_csv_text
    from .simulate import laser_scene, laser_truth, render_laser_scene, scheimpflug_camera

    ignored = {
        "--planar": args.planar,
        "--manifest": args.manifest,
        "--truth (truth.json is in the folder)": args.truth is not None,
        "--board": args.board is not None,
        "--square-mm": args.square_mm is not None,
        "--corners": args.corners is not None,
        "--noise-gray without --images": args.noise_gray is not None and not args.images,
    }
    given = [name for name, on in ignored.items() if on]
    if given:
        raise InputError(f"{given[0]} does not apply to --laser (its board is 11x8 corners of 7 mm)")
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
    if args.images:
        gray = 1.5 if args.noise_gray is None else args.noise_gray
        images = render_laser_scene(scene, gray, args.seed, saturate=args.saturate)
        names = [f"{i}.png" for i in ids] + [f"{i}.laser.png" for i in ids]
        truth["laser_truth_px"] = {i: img.truth_uv.round(6).tolist() for i, (_, img) in zip(ids, images)}
        pixels = [board for board, _ in images] + [img.image for _, img in images]
    else:
        names, pixels = ["points.csv", "laser.csv"], []
    names += ["profile.csv", "truth.json"]
    check_outputs([os.path.join(args.output, n) for n in names], folders="created")
    with output_files(args.output, names) as stage:
        if args.images:
            from .render import write_image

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


def _simulate_images(args, cam) -> int:
    from pathlib import Path

    from .atomic import check_outputs, output_files, write_json, write_text
    from .io import rows_to_csv
    from .render import Board, capture, target_pixels, write_image
    from .simulate import PAPER_IMAGE_SIZE, truth_dict
    from .targets import parse_target

    spec = args.board or "9x6"
    square = 10.0 if args.square_mm is None and ":" not in spec else args.square_mm
    target = parse_target(spec, square)
    cols, rows = target.board
    # a checkerboard as before (render_board); the other targets through render_target
    board = Board(cols, rows, target.pitch_mm) if target.kind == "checkerboard" else target
    kind = "2.5d" if args.manifest else "planar"
    n_views = args.views or (3 if args.manifest else 8)
    shots = capture(
        cam, board, PAPER_IMAGE_SIZE, kind=kind, n_views=n_views, seed=args.seed,
        noise_gray=1.5 if args.noise_gray is None else args.noise_gray,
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
    names = [s.name for s in shots] + ["truth.json"] + (["manifest.csv"] if args.manifest else [])
    check_outputs([Path(args.output) / n for n in names], folders="created")
    with output_files(args.output, names) as stage:
        for shot in shots:
            write_image(stage / shot.name, shot.image)
        write_json(stage / "truth.json", truth)
        if args.manifest:
            write_text(stage / "manifest.csv", rows_to_csv(manifest))
    extra = " and manifest.csv" if args.manifest else ""
    print(f"wrote {len(shots)} images, truth.json{extra} to {args.output}")
    return 0


class _Terminated(BaseException):
    """A terminating signal, raised in the main thread so that every ``finally`` runs.

    Not an ``Exception``: no ``except Exception`` of the library (or of dask) swallows it.
    """

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


_TERMINATING = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))
# a signal's exception raised inside a finaliser is printed and dropped by Python (sys.unraisablehook):
# it is raised again at once; and a command still running GIVE_UP_S after the signal exits there
GIVE_UP_S = 15.0


@contextmanager
def _signals_raise() -> Iterator[None]:
    """SIGINT raises KeyboardInterrupt, SIGTERM and SIGHUP :class:`_Terminated`, during the block.

    Only where their action is Python's default (an ignored signal stays ignored, as under ``nohup``),
    and only in the main thread, the one that runs signal handlers. An exception Python drops (raised
    inside a finaliser) is raised again; ``GIVE_UP_S`` after the signal the process exits regardless.
    """
    caught: list = []  # [signum, time of the signal]

    def exception(signum: int) -> BaseException:
        return KeyboardInterrupt() if signum == signal.SIGINT else _Terminated(signum)

    def deliver(signum, frame):
        if not caught:
            caught[:] = [signum, time.monotonic()]
            signal.setitimer(signal.ITIMER_REAL, GIVE_UP_S)
        raise exception(signum)

    def again(_signum, frame):
        left = GIVE_UP_S - (time.monotonic() - caught[1])
        if left <= 0:
            from .atomic import remove_pending

            remove_pending()  # the command did not unwind in time: what it created goes all the same
            os._exit(_stopped(caught[0]))
        signal.setitimer(signal.ITIMER_REAL, left)
        raise exception(caught[0])

    def dropped(unraisable):
        if caught and isinstance(unraisable.exc_value, KeyboardInterrupt | _Terminated):
            signal.setitimer(signal.ITIMER_REAL, 0.001)  # raise it again, where it can unwind the command
        else:
            hook(unraisable)

    names = [signal.SIGINT, *_TERMINATING]
    defaults = {signal.SIGINT: signal.default_int_handler}
    installed = []
    if threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer"):
        installed = [s for s in names if signal.getsignal(s) == defaults.get(s, signal.SIG_DFL)]
    saved = {s: signal.getsignal(s) for s in [*installed, *([signal.SIGALRM] if installed else [])]}
    hook = sys.unraisablehook
    for s in installed:
        signal.signal(s, deliver)
    if installed:
        signal.signal(signal.SIGALRM, again)
        sys.unraisablehook = dropped
    try:
        yield
    finally:
        if installed:
            signal.setitimer(signal.ITIMER_REAL, 0)
            sys.unraisablehook = hook
        for s, handler in saved.items():
            signal.signal(s, handler)


def _stopped(signum: int) -> int:
    """One line on stderr (if it is still there) and the exit code ``128 + signum``."""
    what = "interrupted" if signum == signal.SIGINT else "terminated"
    try:
        print(f"tiltcal: {what} ({signal.Signals(signum).name})", file=sys.stderr)
    except OSError:  # the terminal is gone (SIGHUP)
        pass
    return 128 + signum


class _NamedStdout:
    """``sys.stdout`` whose write errors (a full disk) name it, as every OSError names its file.

    A reader that closes the pipe early (``| head``) only stops the printing: the command goes on,
    writes its files and exits with its own code, as the report it prints is not its output.
    """

    def __init__(self, stream):
        self._stream = stream
        self._closed_pipe = False

    def _call(self, method: str, *args):
        if self._closed_pipe:
            return len(args[0]) if args else None
        try:
            return getattr(self._stream, method)(*args)
        except BrokenPipeError:
            self._closed_pipe = True
            try:  # the interpreter flushes stdout again at exit: point it where a write cannot fail
                os.dup2(os.open(os.devnull, os.O_WRONLY), self._stream.fileno())
            except (OSError, ValueError):
                pass
            return len(args[0]) if args else None
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, "standard output") from None

    def write(self, text: str) -> int:
        return self._call("write", text)

    def flush(self) -> None:
        self._call("flush")

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextmanager
def _named_stdout() -> Iterator[None]:
    """``sys.stdout`` is a :class:`_NamedStdout` during the block, flushed at its end."""
    saved = sys.stdout
    sys.stdout = _NamedStdout(saved)
    try:
        yield
        sys.stdout.flush()
    finally:
        sys.stdout = saved


def _run(argv: list[str] | None) -> int:
    from .atomic import os_error_text
    from .errors import CalibrationError, ClusterError
    from .io import InputError, one_line

    args = _build_parser().parse_args(argv)  # --version and --help end here, before NumPy is imported
    import numpy as np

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
        "import-opencv": _import_opencv,
        "compare": _compare,
        "laser": _laser,
    }
    try:
        # numeric warnings of degenerate data are not for the user's terminal: errors are reported
        with warnings.catch_warnings(), np.errstate(all="ignore"), _named_stdout():
            warnings.simplefilter("ignore", RuntimeWarning)
            return handlers[args.command](args)
    except (InputError, CalibrationError, ClusterError) as exc:
        print(f"tiltcal: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"tiltcal: error: {one_line(os_error_text(exc))}", file=sys.stderr)
        return EXIT_USAGE
    except np.linalg.LinAlgError as exc:
        print(f"tiltcal: error: the data is degenerate ({one_line(exc)})", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:  # what a number of views the solver cannot hold asks for (issue 10 makes it linear)
        print("tiltcal: error: out of memory: the input is too large for this machine", file=sys.stderr)
        return EXIT_USAGE


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit code.

    0 success, 1 some items failed (batch, undistort), 2 an error (one line on stderr), 128 + N
    when stopped by signal N: 130 for Ctrl-C (SIGINT), 143 for SIGTERM, 129 for SIGHUP, after one
    line on stderr. Errors and signals unwind the command, so its temporary files are removed and
    an output folder it created and left empty is removed again (:mod:`tiltcal.atomic`).
    """
    if (sys.argv[1:] if argv is None else argv) == ["--version"]:  # before the parser: its choices import NumPy
        print(f"tiltcal {__version__}")
        return 0
    try:
        with _signals_raise():
            return _run(argv)
    except KeyboardInterrupt:
        return _stopped(signal.SIGINT)
    except _Terminated as exc:
        return _stopped(exc.signum)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
