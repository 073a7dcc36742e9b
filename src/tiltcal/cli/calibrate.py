"""``tiltcal calibrate`` and ``tiltcal demo``."""

from __future__ import annotations

import sys
import time

from tiltcal.base.atomic import check_outputs
from tiltcal.base.errors import InputError, shorten
from tiltcal.cli.parser import calibration_options
from tiltcal.formats.calibration_file import CalibrationFile, without_views
from tiltcal.formats.points_csv import read_points_csv
from tiltcal.images.sidecar import sidecar_image_size, sidecar_path
from tiltcal.report.text import format_comparison, format_table, format_views
from tiltcal.sim.experiments import PAPER_MODELS
from tiltcal.sim.simulate import paper_dataset
from tiltcal.solve.pipeline import CalibrationError, calibrate


def _excluded_views(pts, values, points) -> tuple[list[str], object, object]:
    """``--exclude-views``: the labels left out, the points kept and their rows in the CSV (0-based).

    Each value is a view label or labels separated by commas; an unknown label is an :class:`InputError`.
    """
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


def calibrate_command(args) -> int:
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
            data_rows=rows,
            **vars(calibration_options(args)),
        )
    except CalibrationError as exc:  # the library names the row or view; the file is the CLI's to add
        raise CalibrationError(f"{args.points}: {exc}") from None
    cf = CalibrationFile.from_calibration(
        cal, elapsed_s=time.perf_counter() - t0, uncertainty_distance_mm=args.uncertainty_distance
    )
    if excluded:  # rows of the CSV, not of the rows calibrated
        cf = cf.on_rows(rows, excluded)
    if args.output is not None:
        cf.save(args.output)
    print(format_table(cf))
    print(format_views(cf, pts.points_w))
    if args.output is not None:
        print(f"wrote {args.output}")
    print(end="", flush=True)  # the table, then what to make of it (on a terminal in this order; stdout may be None)
    for w in cf.warnings:
        print(f"tiltcal: warning: {w['message']}", file=sys.stderr)
    if cal.verdict:
        print(f"tiltcal: {cal.verdict}", file=sys.stderr)
    return 0


def demo_command(args) -> int:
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
