"""The argument parser: every command's options, their types and defaults."""

from __future__ import annotations

import argparse
import math

from tiltcal import __version__
from tiltcal.formats.export import EXPORT_FORMATS, RIG_EXPORT_FORMATS
from tiltcal.images.detect import DETECTOR_CHOICES, REFINERS
from tiltcal.model.parameters import lens_model
from tiltcal.solve.cod import COD_METHODS
from tiltcal.solve.pipeline import METHODS, SELECTIONS, CalibrationOptions

EXIT_USAGE = 2


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, unless the help already names it or there is none."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        unset = any(default is v for v in (None, False, argparse.SUPPRESS))
        if unset or "default" in text or not action.option_strings:
            return text
        shown = " ".join(map(str, default)) if isinstance(default, (list, tuple)) else default
        return f"{text} (default: {shown})"


class Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # one line, no usage dump
        if message == "the following arguments are required: command":  # a bare `tiltcal`: say where the list is
            message = "no command given: `tiltcal --help` lists them, `tiltcal demo` runs one on built-in data"
        self.exit(EXIT_USAGE, f"tiltcal: error: {message}\n")


def add_pixel_size(p, help: str, required: bool = False) -> None:
    p.add_argument("--pixel-size", nargs=2, type=PIXEL_MM, required=required, metavar=("SX", "SY"), help=help)


def add_image_size(p, help: str, flag: str = "--image-size") -> None:
    p.add_argument(flag, nargs=2, type=IMAGE_PX, metavar=("W", "H"), help=help)


def add_seed(p) -> None:
    p.add_argument("--seed", type=SEED, default=0, help="seed of the random numbers (the same seed, the same output)")


def add_quiet(p) -> None:
    p.add_argument(
        "--quiet", "-q", action="store_true", help="no progress bar (shown on stderr only when it is a terminal)"
    )


def number(kind, low, high, low_open: bool = False, unit: str = ""):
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


SEED = number(int, 0, 2**32 - 1)


NOISE_PX = number(float, 0.0, 100.0, unit=" px")


PIXEL_MM = number(float, 0.0, 1e3, low_open=True, unit=" mm")


IMAGE_PX = number(int, 1, 2**31 - 1)


SQUARE_MM = number(float, 1e-3, 1e6, unit=" mm")  # a micrometre to a kilometre
DISTANCE_MM = number(float, 1e-3, 1e9, unit=" mm")  # a micrometre to a thousand kilometres


COUNT = number(int, 1, 1_000_000)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="tiltcal", description="Calibrate cameras with a tilted sensor (generalized RAC).")
    p.add_argument("--version", action="version", version=f"tiltcal {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)

    c = sub.add_parser("calibrate", help="calibrate from a CSV of 3-D points and pixels")
    c.add_argument("points", help="CSV with the header view,X,Y,Z,u,v (mm, px)")
    add_pixel_size(
        c, "pixel pitch in mm, from the sensor's data sheet; 1 1 when unknown (lengths are then in pixels)", True
    )
    add_image_size(
        c,
        "image size in pixels (default: the image_size of the sidecar tiltcal detect wrote beside the CSV, "
        "e.g. points.csv.detect.json)",
    )
    c.add_argument(
        "--exclude-views",
        action="append",
        metavar="A,B",
        help="leave these views (the CSV's labels, comma-separated; repeatable) out of the calibration",
    )
    add_calibration_options(c, METHODS, COD_METHODS, SELECTIONS)
    c.add_argument(
        "--uncertainty-distance",
        type=DISTANCE_MM,
        metavar="MM",
        help="the projection uncertainty of the points at this range along each ray (default: of directions, "
        "points at infinity); mm, or px for an unknown pitch",
    )
    c.add_argument("--output", "-o", help="write the calibration JSON here (without it, only the table is printed)")

    d = sub.add_parser("demo", help="simulate the paper's camera and calibrate it with RAC and gRAC")
    d.add_argument("--noise", type=NOISE_PX, default=0.1, help="Gaussian pixel noise per coordinate, px")
    add_seed(d)

    s = sub.add_parser("simulate", help="write a simulated points CSV (or checkerboard images) and its truth")
    s.add_argument(
        "--output", "-o", required=True, help="points CSV to write (with --images, --laser or --rig: a folder)"
    )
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
        "--noise-gray", type=number(float, 0.0, 255.0), help="with --images: sensor noise, grey levels (default 1.5)"
    )
    s.add_argument(
        "--laser",
        action="store_true",
        help="a laser profile sensor (docs: Laser triangulation): a folder with points.csv, laser.csv, "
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
        type=number(int, 1, 10_000),
        help="points: 1 (default) the paper's single 2.5-D view, more: camera placements around a 2.5-D board; "
        "images: board poses (default 8) or, with --manifest, camera placements (default 3); "
        "--laser: board poses (default 10); --rig: board poses (default 15)",
    )
    s.add_argument(
        "--corners", type=number(int, 2, 1000), help="points (2.5-D): board corners per side (default 21)"
    )
    s.add_argument("--noise", type=NOISE_PX, default=0.1, help="points: Gaussian pixel noise per coordinate, px")
    s.add_argument(
        "--rig",
        type=number(int, 2, 8),
        metavar="N",
        help="a stereo-PIV rig of N Scheimpflug cameras viewing a light sheet: a folder with a points CSV per "
        "camera (CAM.csv; with --images, CAM/VIEW.png), pixels.csv and points_truth.csv (held-out points of the "
        "measurement volume, its reference camera's frame) and truth.json",
    )
    tilt = number(float, -89.0, 89.0, unit=" deg")
    s.add_argument(
        "--tilt",
        nargs=2,
        type=tilt,
        metavar=("RHO", "SIGMA"),
        help="sensor tilt in degrees (default: the paper's camera, 0 4; with --laser the profile sensor's, 5 0.5)",
    )
    add_seed(s)
    add_quiet(s)
    dt = sub.add_parser(
        "detect",
        help="find a target's points (checkerboard, ChArUco, circle grid) or laser lines in images; write the CSV",
    )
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
        "charuco:11x8:15:11:DICT_5X5_100, circles:4x11:20[:DIAM] or acircles:4x11:20[:DIAM] (docs: Targets)",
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
    dt.add_argument(
        "--strict",
        action="store_true",
        help="refuse the run when the images where the board is found differ in size (default: keep those of "
        "the size most have, name the others and leave them out)",
    )
    dt.add_argument("--output", "-o", required=True, help="points CSV to write (and OUTPUT.detect.json beside it)")
    add_quiet(dt)

    x = sub.add_parser("export", help="export a calibration for other tools")
    x.add_argument("camera", help="calibration JSON from tiltcal calibrate")
    x.add_argument(
        "--format", choices=EXPORT_FORMATS, default=EXPORT_FORMATS[0], help="the file to write: OpenCV's YAML"
    )
    x.add_argument("--output", "-o", required=True, help="the file to write (cv2.FileStorage reads it)")

    u = sub.add_parser("undistort", help="write frontal, distortion-free images")
    u.add_argument("camera", help="calibration JSON from tiltcal calibrate")
    u.add_argument("images", nargs="+", help="images of that camera (any size OpenCV reads; depth and channels kept)")
    u.add_argument(
        "--alpha",
        type=number(float, 0.0, 1.0),
        help="the output camera as OpenCV's getOptimalNewCameraMatrix: 0 keeps only valid pixels (no black "
        "border), 1 keeps every input pixel (default: the same focal length, the principal point at the centre "
        "of distortion, moved by half the size difference with --size)",
    )
    add_image_size(u, "size of the undistorted images, px (default: the calibration's image size)", "--size")
    u.add_argument(
        "--output",
        "-o",
        required=True,
        help="folder for the undistorted images (same names) and camera_matrix.yml, their pinhole camera",
    )

    r = sub.add_parser("report", help="figures and an HTML page of a calibration (or of a rig)")
    r.add_argument("camera", help="calibration JSON from tiltcal calibrate, or RIG.json from tiltcal rig calibrate")
    r.add_argument(
        "points", nargs="+", help="the points CSV it was calibrated from (a rig: each camera's, in the rig's order)"
    )
    r.add_argument("--output", "-o", required=True, help="folder for the PNGs and index.html")
    add_quiet(r)

    e = sub.add_parser("experiment", help="reproduce the paper's experiments (figures and tables)")
    esub = e.add_subparsers(dest="experiment", required=True, parser_class=Parser)
    ns = esub.add_parser("noise-sweep", help="the paper's Fig. 5: error against pixel noise")
    ns.add_argument("--output", "-o", required=True, help="folder for noise_sweep.csv and noise_sweep.png")
    ns.add_argument("--trials", type=COUNT, default=100, help="simulated captures per noise level")
    ns.add_argument("--levels", default="0.05:1.0:0.05", help="noise levels, px: START:STOP:STEP or a list A,B,C")
    add_seed(ns)
    add_cluster_options(ns)
    add_quiet(ns)
    rv = esub.add_parser("rac-vs-grac", help="the paper's Table I, simulated and on Zhang's real points")
    rv.add_argument("--output", "-o", required=True, help="folder for table.md and table.csv")
    rv.add_argument("--data", help="a folder holding zhang_msr/ (default: the copy shipped with tiltcal)")
    add_seed(rv)
    cs = esub.add_parser("cod", help="centre-of-distortion study: score maps, search paths, comparison")
    cs.add_argument("--output", "-o", required=True, help="folder for cod.png, cod_comparison.csv and .md")
    cs.add_argument("--trials", type=COUNT, default=10, help="simulated captures searched by both criteria")
    add_seed(cs)
    add_cluster_options(cs)
    add_quiet(cs)

    io_ = sub.add_parser("import-opencv", help="a tiltcal calibration JSON from an OpenCV calibration file")
    io_.add_argument("camera", help="OpenCV calibration (YAML, XML or JSON, the keys of OpenCV's tutorial)")
    add_pixel_size(
        io_,
        "pixel pitch in mm (lambda = fy SY; with fx != fy the pitch becomes lambda/fx, SY); required "
        "unless the file records pixel_size_mm (tiltcal's export)",
    )
    add_image_size(io_, "image size in pixels, if the file lacks it")
    io_.add_argument("--output", "-o", required=True, help="calibration JSON to write")

    cm = sub.add_parser("compare", help="the projection difference of two calibrations, px")
    cm.add_argument("a", help="the reference: a tiltcal calibration JSON or an OpenCV calibration file (its pixels)")
    cm.add_argument("b", help="the camera compared with it: a tiltcal calibration JSON or an OpenCV file")
    cm.add_argument("--pixels", metavar="POINTS.csv", help="compare at the pixels of this points CSV, not a grid")
    cm.add_argument("--step-px", type=number(float, 1.0, 1e6, unit=" px"), default=16.0, help="grid spacing, px")
    add_image_size(cm, "image size, if neither file gives it")
    add_pixel_size(
        cm,
        "pitch of the OpenCV files, mm (the difference in pixels does not depend on it; default: the "
        "file's pixel_size_mm, else the other file's pitch)",
    )
    cm.add_argument("--output", "-o", help="write the comparison JSON here")

    la = sub.add_parser("laser", help="laser triangulation: calibrate the light sheet, measure profiles in mm")
    lsub = la.add_subparsers(dest="laser_command", required=True, parser_class=Parser)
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

    rg = sub.add_parser("rig", help="multi-camera rigs: calibrate jointly, triangulate points, export for OpenCV")
    rsub = rg.add_subparsers(dest="rig_command", required=True, parser_class=Parser)
    rc = rsub.add_parser(
        "calibrate", help="calibrate every camera, its pose in the rig and every target pose jointly"
    )
    rc.add_argument(
        "points", nargs="+", metavar="CAM.csv",
        help="one points CSV per camera (view,X,Y,Z,u,v), two or more; a view label two CSVs share is one target "
        "pose seen by both; the first camera is the rig's reference",
    )
    add_pixel_size(rc, "pixel pitch of every camera, mm; 1 1 when unknown (lengths are then in pixels)", True)
    add_image_size(rc, "image size of every camera, px (default: each CSV's detect sidecar)")
    rc.add_argument("--names", metavar="A,B", help="the cameras' names, comma-separated (default: the CSV file names)")
    add_calibration_options(rc, METHODS, COD_METHODS, SELECTIONS, rig=True)
    rc.add_argument(
        "--uncertainty-distance", type=DISTANCE_MM, metavar="MM",
        help="each camera's projection uncertainty of the points at this range (default: of directions)",
    )
    rc.add_argument("--output", "-o", required=True, help="write the rig JSON (RIG.json) here")
    rt = rsub.add_parser("triangulate", help="3-D points (mm, reference camera's frame) of pixels seen by 2+ cameras")
    rt.add_argument("rig", help="RIG.json from tiltcal rig calibrate")
    rt.add_argument("pixels", help="CSV with the header point,camera,u,v (camera by name or index)")
    rt.add_argument(
        "--pixel-noise", type=number(float, 1e-9, 100.0, unit=" px"), metavar="PX",
        help="noise sigma of the pixels measured, per coordinate, every camera's (default: each camera's calibration "
        "noise, noise_px in RIG.json)",
    )
    rt.add_argument(
        "--output", "-o", required=True,
        help="write POINTS.csv (point,x_mm,y_mm,z_mm,sigma_mm,rms_px,n_cameras,sigma_pixels_mm,sigma_rig_mm,p_value)",
    )
    rx = rsub.add_parser("export", help="export two cameras of a rig as OpenCV's stereo calibration file")
    rx.add_argument("rig", help="RIG.json from tiltcal rig calibrate")
    rx.add_argument("--format", choices=RIG_EXPORT_FORMATS, default="opencv", help="opencv: a cv2.FileStorage YAML")
    rx.add_argument(
        "--cameras", metavar="A,B", help="the two cameras, by name or index (default: the first two)"
    )
    rx.add_argument(
        "--alpha", type=number(float, -1.0, 1.0), default=-1.0,
        help="stereoRectify's free scaling: -1 (OpenCV's default), 0 (only valid pixels) to 1 (every pixel kept)",
    )
    rx.add_argument(
        "--rectify", choices=("zero-disparity", "free"), default="zero-disparity",
        help="stereoRectify's principal points: zero-disparity (OpenCV's default, CALIB_ZERO_DISPARITY: the same in "
        "both rectified images) or free (flags 0: each image kept in its frame; for convergent rigs)",
    )
    rx.add_argument("--output", "-o", required=True, help="write the YAML here")

    b = sub.add_parser("batch", help="calibrate many cameras (one points CSV each) in parallel")
    b.add_argument("inputs", nargs="*", help="points CSV files")
    add_pixel_size(b, "shared pixel pitch, mm")
    add_image_size(b, "shared image size, px")
    b.add_argument("--manifest", help="CSV file,sx,sy,width,height: per-file sizes")
    add_calibration_options(b, METHODS, COD_METHODS, SELECTIONS)
    b.add_argument("--output", "-o", required=True, help="folder for one JSON per camera and summary.csv")
    add_cluster_options(b)
    add_quiet(b)
    return p


def add_calibration_options(p, methods, cod_methods, selections, rig: bool = False) -> None:
    """The options of ``calibrate`` that ``batch`` shares (:class:`tiltcal.solve.pipeline.CalibrationOptions`);
    ``rig``: without ``--tilt-prior``, ``--flat-target`` and ``--refine-target`` (a rig holds its target as given and
    takes no prior)."""
    p.add_argument("--method", choices=methods, default="grac", help="grac (tilted sensor) or rac (frontal)")
    p.add_argument(
        "--cod-method",
        choices=cod_methods,
        default="residual",
        help="centre-of-distortion search: residual (the refined fit's residual) or paper (the paper's score E, "
        "500-1,000x slower)",
    )
    p.add_argument(
        "--selection",
        choices=selections,
        default="reprojection",
        help="gRAC hypothesis selection: reprojection (a small nonlinear solve on each) or radial-fit (Eq. 36)",
    )
    p.add_argument("--no-outlier-rejection", action="store_true", help="use every point (plain least squares)")
    p.add_argument(
        "--outlier-sigma",
        type=number(float, 3.0, 1e6),
        default=5.0,
        help="reject points beyond this many robust sigmas (at least 3)",
    )
    p.add_argument(
        "--max-tilt-deg",
        type=number(float, 0, 90, low_open=True, unit=" degrees"),
        default=45.0,
        help="refuse a sensor tilt beyond this many degrees (at most 90)",
    )
    p.add_argument(
        "--model",
        type=_lens_model_name,
        default="auto",
        metavar="NAME",
        help="lens model: auto (default: chosen from the data) or a radial part k1|k2|k3|rational, then any "
        "of +tangential +prism +tilt; e.g. k2+tilt (the paper's model), k2 (Tsai's), k3+tangential+tilt",
    )
    if not rig:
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
    if not rig:
        p.add_argument(
            "--flat-target",
            action="store_true",
            help="hold the target as declared: a planar board flat, its x pitch and a 2.5-D target's depths as given "
            "(default: a board's bow, mrcal's two-parameter warp, its stretch along x and a 2.5-D target's depth scale "
            "are each fitted when the data show them; as declared compares with tools that assume it, such as OpenCV)",
        )
        p.add_argument(
            "--refine-target",
            action="store_true",
            help="estimate every target point's position with the camera (as OpenCV's calibrateCameraRO; the gauge "
            "held by three points): a print stretched, a plate whose holes wander; the deviations in the JSON",
        )
    p.add_argument(
        "--free-aspect",
        action="store_true",
        help="estimate the pixel pitch ratio sx/sy (OpenCV's fx != fy) instead of checking the one given "
        "against the data (a ratio the data refute beyond 5 sigma is refused)",
    )


def _lens_model_name(s: str) -> str:
    """An argparse type: ``auto`` or a lens model's name (:func:`tiltcal.model.parameters.lens_model`), canonical."""
    if s == "auto":
        return s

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


def calibration_options(args):
    return CalibrationOptions(
        method=args.method,
        cod_method=args.cod_method,
        selection=args.selection,
        outlier_rejection=not args.no_outlier_rejection,
        outlier_sigma=args.outlier_sigma,
        max_tilt_deg=args.max_tilt_deg,
        model=args.model,
        tilt_prior=getattr(args, "tilt_prior", None),
        tilt_evidence=not args.no_tilt_evidence,
        free_aspect=args.free_aspect,
        target_warp=not getattr(args, "flat_target", False),
        refine_target=getattr(args, "refine_target", False),
    )


def add_cluster_options(p) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--workers",
        type=number(int, 1, 256),
        help="start a local dask cluster of N worker processes (the cluster extra: pip install 'tiltcal[cluster]')",
    )
    g.add_argument(
        "--scheduler", metavar="ADDRESS", help="submit to an existing dask scheduler, tcp://HOST:PORT (cluster extra)"
    )


def progress_of(args) -> bool | None:
    """The library's ``progress`` for a command with ``--quiet``: never with it, else on a terminal only."""
    return False if args.quiet else None
