"""Issue 12's conveniences: the auto detector, the image size from detect's sidecar, square boards'
corner order, each view's worst point, and ``calibrate --exclude-views``."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import same_document
from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.formats.points_csv import read_points_csv, write_points_csv
from tiltcal.images.detect import _canonical_order, find_corners
from tiltcal.images.image_files import read_image, write_image
from tiltcal.images.sidecar import points_digest, sidecar_path
from tiltcal.images.targets import Board, board_corners
from tiltcal.model.camera import look_at_pose, project
from tiltcal.report.html import check_pair, html_page
from tiltcal.sim.render import render_target
from tiltcal.sim.simulate import paper_camera, planar_dataset

# one worker runs this module (pytest -n 2 --dist loadgroup): its module fixtures are made once, not per worker
pytestmark = pytest.mark.xdist_group("convenience")

LEFT = Path(__file__).parents[1] / "data" / "opencv_left" / "images"
PIXELS = ["--pixel-size", "0.01", "0.01"]
FAST = ["--model", "k2+tilt", "--no-tilt-evidence"]


def _doc(path) -> dict:
    return json.loads(Path(path).read_text())


# --- detect: auto, the image size --------------------------------------------------------------


@pytest.fixture(scope="module")
def left_detection(tmp_path_factory):
    """``tiltcal detect`` (default detector) on six of OpenCV's sample images, left05 among them."""
    out = tmp_path_factory.mktemp("left") / "left.csv"
    images = [str(LEFT / f"left0{i}.jpg") for i in range(1, 7)]
    assert main(["detect", *images, "--board", "9x6", "--square-mm", "25", "-o", str(out)]) == 0
    return out


def test_auto_falls_back_to_classic_where_the_sector_detector_misses(left_detection, tmp_path, capsys):
    side = _doc(sidecar_path(left_detection))
    assert side["detector"] == "auto"
    used = {Path(im["image"]).name: im["detector"] for im in side["images"]}
    assert used.pop("left05.jpg") == "classic" and set(used.values()) == {"sb"}
    assert all(im["status"] == "found" for im in side["images"])
    # the sector-based detector alone misses it: "not found", no detector
    out = tmp_path / "sb.csv"
    args = ["detect", str(LEFT / "left05.jpg"), str(LEFT / "left01.jpg"), "--board", "9x6", "--square-mm", "25"]
    assert main([*args, "--detector", "sb", "-o", str(out)]) == 0
    assert "left05.jpg: the 9x6 board was not found" in capsys.readouterr().err
    sb = _doc(sidecar_path(out))["images"]
    assert [(im["status"], im["detector"]) for im in sb] == [("not found", None), ("found", "sb")]
    assert sb[0]["image_size"] == [640, 480]  # decoded, so its size is known
    gray = read_image(LEFT / "left05.jpg")
    corners, which = find_corners(gray, (9, 6), "auto")
    assert which == "classic" and corners.shape == (54, 2)


def test_detect_records_the_image_size_and_calibrate_uses_it(left_detection, tmp_path, capsys):
    side = _doc(sidecar_path(left_detection))
    assert side["image_size"] == [640, 480] and all(im["image_size"] == [640, 480] for im in side["images"])
    common = [str(left_detection), "--pixel-size", "1", "1", "--method", "rac", "--model", "k2"]
    common += ["--no-outlier-rejection"]
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["calibrate", *common, "-o", str(a)]) == 0
    assert main(["calibrate", *common, "--image-size", "640", "480", "-o", str(b)]) == 0
    da, db = _doc(a), _doc(b)
    da.pop("elapsed_s"), db.pop("elapsed_s")
    assert da["image_size"] == [640, 480] and same_document(da, db)
    capsys.readouterr()
    c = tmp_path / "c.json"
    assert main(["calibrate", *common, "--image-size", "1280", "960", "-o", str(c)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and not c.exists()
    assert "--image-size 1280 960 disagrees" in err[0] and "image_size 640 480" in err[0] and "left.csv" in err[0]


@pytest.fixture
def planar_csv(tmp_path):
    """Six planar views of the paper's camera (labels 0..5), 0.1 px noise."""
    data = planar_dataset(paper_camera(), 6, 0.1, 3)
    path = tmp_path / "p.csv"
    write_points_csv(path, [str(v) for v in range(6)], data.view, data.points_w, data.pixels)
    return path


def _write_sidecar(csv, views, image_size=None):
    doc = {"board": [9, 6], "square_mm": 10.0, "detector": "auto"}
    if image_size is not None:
        doc["image_size"] = image_size
    doc["images"] = [
        {"image": f"{v}.png", "view": v, "z_mm": 0.0, "status": "found", "image_size": image_size} for v in views
    ]
    doc["points_sha256"] = points_digest(csv)
    sidecar_path(csv).write_text(json.dumps(doc))


def _calibrate(csv, *extra):
    return main(["calibrate", str(csv), *PIXELS, *FAST, *map(str, extra)])


def test_without_image_size_or_a_usable_sidecar_calibrate_asks_for_it(planar_csv, tmp_path, capsys):
    out = tmp_path / "o.json"
    views = [str(v) for v in range(6)]
    cases = [
        (None, "no image size: give --image-size W H (no p.csv.detect.json beside it)"),
        ((views, None), "p.csv.detect.json: no image_size, as an older tiltcal detect wrote it)"),
        ((views[:5], [640, 480]), "its images are not the views of the points CSV"),
        ((views, [640, "480"]), "is not two positive whole numbers"),
    ]
    for sidecar, reason in cases:
        if sidecar is not None:
            _write_sidecar(planar_csv, *sidecar)
        assert _calibrate(planar_csv, "-o", out) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and reason in err[0] and str(planar_csv) in err[0] and not out.exists(), err
        # --image-size works as before beside a sidecar that says nothing about this CSV's size
        assert _calibrate(planar_csv, "--image-size", 640, 480) == 0
        capsys.readouterr()
    sidecar_path(planar_csv).write_text("{not json")
    assert _calibrate(planar_csv, "-o", out) == 2 and "not the sidecar of tiltcal detect" in capsys.readouterr().err
    assert _calibrate(planar_csv, "--image-size", 640, 480) == 0
    # the sidecar is an input: calibrate never writes over it
    _write_sidecar(planar_csv, views, [640, 480])
    before = sidecar_path(planar_csv).read_bytes()
    assert _calibrate(planar_csv, "-o", sidecar_path(planar_csv)) == 2
    assert sidecar_path(planar_csv).read_bytes() == before


def test_batch_takes_the_image_size_from_the_sidecar_too(planar_csv, tmp_path, capsys):
    _write_sidecar(planar_csv, [str(v) for v in range(6)], [640, 480])
    assert main(["batch", str(planar_csv), *PIXELS, *FAST, "-o", str(tmp_path / "fleet")]) == 0
    assert _doc(tmp_path / "fleet" / "p.json")["image_size"] == [640, 480]
    capsys.readouterr()
    rc = main(["batch", str(planar_csv), *PIXELS, *FAST, "--image-size", "800", "600", "-o", str(tmp_path / "f2")])
    assert rc == 1 and "--image-size 800 600 disagrees" in capsys.readouterr().err


def test_images_of_another_size_are_left_out_or_refused_with_strict(tmp_path, capsys):
    shot = render_target(paper_camera(), _pose(0.0), Board(9, 6, 10.0), (640, 480), supersample=1)
    names = []
    for name, img in [("a.png", shot), ("blank.png", np.full((100, 120), 128, np.uint8)), ("b.png", shot)]:
        write_image(tmp_path / name, img)
        names.append(str(tmp_path / name))
    names.append(str(tmp_path / "c.png"))
    write_image(tmp_path / "c.png", np.pad(shot, ((0, 20), (0, 40)), constant_values=115))  # 680 x 500
    out = tmp_path / "pts.csv"
    assert main(["detect", *names, "--board", "9x6", "--square-mm", "10", "-o", str(out), "--strict"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and not out.exists() and not sidecar_path(out).exists(), err
    assert err[0].startswith(f"tiltcal: error: {tmp_path / 'c.png'}: 680 x 500 px, but 2 images are 640 x 480 px")
    assert main(["detect", *names, "--board", "9x6", "--square-mm", "10", "-o", str(out)]) == 1  # left out
    err = capsys.readouterr().err.splitlines()
    assert err[-1].startswith(f"tiltcal: {tmp_path / 'c.png'}: 680 x 500 px, not the 640 x 480 px of most images")
    assert [i["status"] for i in _doc(sidecar_path(out))["images"]] == ["found", "not found", "found", "other size"]
    # a board-less image of another size gives no points: it does not stop the run, its size is recorded
    assert main(["detect", *names[:3], "--board", "9x6", "--square-mm", "10", "-o", str(out)]) == 0
    side = _doc(sidecar_path(out))
    assert side["image_size"] == [640, 480] and side["images"][1]["image_size"] == [120, 100]


# --- square boards ------------------------------------------------------------------------------


def _pose(roll_deg: float, centre=(30.0, 30.0, 0.0), distance=330.0):
    centre = np.asarray(centre)
    eye = centre + distance * np.array([np.sin(0.3), 0.1, -np.cos(0.3)])
    return look_at_pose(eye, centre, np.radians(roll_deg))


def _rotation_to_truth(corners, truth, n) -> list[int]:
    """The quarter turns k of the truth's lattice that the detected order is (within 1.5 px)."""
    grid = truth.reshape(n, n, 2)
    return [k for k in range(4) if np.abs(np.rot90(grid, k).reshape(-1, 2) - corners).max() < 1.5]


def test_square_board_order_is_one_of_its_four_rotations_whatever_order_comes():
    cam = paper_camera()
    truth = project(cam, _pose(20.0, distance=250.0), board_corners(Board(7, 7, 10.0)))
    grid = truth.reshape(7, 7, 2)
    outs = [_canonical_order(np.rot90(grid, k).reshape(-1, 2).copy(), (7, 7)) for k in range(4)]
    for o in outs[1:]:
        assert np.array_equal(o, outs[0])
    first = outs[0]
    assert np.argmin(first.sum(axis=1)) == 0  # the first corner is the one nearest the top-left
    row = first.reshape(7, 7, 2)[:, -1] - first.reshape(7, 7, 2)[:, 0]
    assert np.all(row[:, 0] > np.abs(row[:, 1]))  # rows run along +u
    # a board whose counts differ keeps the 180-degree rule
    nine = project(cam, _pose(0.0, distance=250.0), board_corners(Board(9, 6, 10.0)))
    assert np.array_equal(_canonical_order(nine[::-1].copy(), (9, 6)), nine)


@pytest.fixture(scope="module")
def square_shots():
    """Rendered 7x7 boards at rolls of 0, 90 and 270 degrees, each placement at two depths (one 2.5-D view).

    ``[(roll, quarter turns of the canonical order from the truth's, [(image, true corners) per depth])]``.
    """
    cam = replace(paper_camera(), cod_px=(200.0, 150.0))  # a 400 x 300 image, the board in its middle
    board = Board(7, 7, 10.0)
    out = []
    for roll, expected in [(0.0, 0), (90.0, 3), (270.0, 1)]:
        pose = _pose(roll)
        images = [
            (
                # the order is what is tested, not the corners' last 0.01 px: no edge supersampling
                render_target(
                    cam, pose, board, (400, 300), z_mm=z, supersample=2, rng=np.random.default_rng(1),
                    edge_supersample=None,
                ),
                project(cam, pose, board_corners(board, z)),
            )
            for z in (0.0, 30.0)
        ]
        out.append((roll, expected, images))
    return out


@pytest.mark.parametrize("detector", ["classic", "auto"])
def test_square_board_images_of_one_view_agree_at_every_roll(square_shots, detector):
    """Every image of a placement has one order, the rows along +u.

    OpenCV's classic detector returns this board at a roll of 270 degrees in two different
    rotations at the two depths; the canonical order agrees.
    """
    for roll, expected, images in square_shots:
        ks = [_rotation_to_truth(find_corners(img, (7, 7), detector)[0], truth, 7) for img, truth in images]
        assert ks == [[expected], [expected]], (roll, ks)


# --- each view's RMS and worst point -------------------------------------------------------------


def test_each_views_worst_point_names_a_planted_bad_corner(planar_csv, tmp_path, capsys):
    pts = read_points_csv(planar_csv)
    row = int(np.flatnonzero(pts.view == 2)[17])
    bad = pts.pixels.copy()
    bad[row] += (0.8, -0.6)  # 1 px: far beyond the 0.1 px noise, below what the gate refuses
    csv = tmp_path / "bad.csv"
    write_points_csv(csv, pts.view_ids, pts.view, pts.points_w, bad)
    out = tmp_path / "cam.json"
    assert _calibrate(csv, "--image-size", 640, 480, "--no-outlier-rejection", "-o", out) == 0
    printed = capsys.readouterr().out
    doc = _doc(out)
    worst = [v["worst_point"] for v in doc["views"]]
    assert worst[2]["row"] == row and worst[2]["residual_px"] > 0.6
    assert all(w["residual_px"] < 0.5 for i, w in enumerate(worst) if i != 2)
    assert doc["excluded_views"] == []
    # the residual is the file's own: measured minus projected with the file's camera
    cf = CalibrationFile.load(out)
    res = np.hypot(*(bad[row] - project(cf.intrinsics, cf.poses[2], pts.points_w[row : row + 1])[0]))
    assert abs(res - worst[2]["residual_px"]) < 1e-9
    # the view's RMS and points were there already, and agree with the points
    in_view = pts.view == 2
    r = bad[in_view] - project(cf.intrinsics, cf.poses[2], pts.points_w[in_view])
    assert abs(np.sqrt(np.mean(np.sum(r**2, axis=1))) - doc["views"][2]["rms_px"]) < 1e-9
    assert doc["views"][2]["n_points"] == int(in_view.sum())
    # printed: a line per view with its worst point's row, world point and residual
    line = next(t for t in printed.splitlines() if t.split()[:1] == ["2"])
    x, y, z = pts.points_w[row]
    assert f"row {row} ({x:.6g}, {y:.6g}, {z:.6g}), {worst[2]['residual_px']:.3f} px" in line
    # the report checks it against the CSV and shows it
    check_pair(cf, read_points_csv(csv))
    page = html_page(cf, pts.points_w)
    assert f"<td>{row}</td><td>{x:.6g}, {y:.6g}, {z:.6g}</td>" in page
    wrong = replace(cf, views=tuple(replace(v, worst_residual_px=v.worst_residual_px + 0.1) for v in cf.views))
    with pytest.raises(Exception, match="the residual of its worst point"):
        check_pair(wrong, read_points_csv(csv))
    # with rejection on, a 5 px corner is an outlier: listed there, and not the view's worst point used
    bad[row] += (4.0, -3.0)
    write_points_csv(csv, pts.view_ids, pts.view, pts.points_w, bad)
    assert _calibrate(csv, "--image-size", 640, 480, "-o", out) == 0
    doc = _doc(out)
    assert row in [o["row"] for o in doc["outliers"]] and doc["views"][2]["worst_point"]["row"] != row


def test_worst_points_read_back_and_old_files_lack_them(planar_csv, tmp_path):
    out = tmp_path / "cam.json"
    assert _calibrate(planar_csv, "--image-size", 640, 480, "-o", out) == 0
    doc = _doc(out)
    back = CalibrationFile.from_dict(json.loads(json.dumps(doc)))
    assert same_document(back.to_dict(), doc)
    for v in doc["views"]:
        v.pop("worst_point")
    doc.pop("excluded_views")
    old = CalibrationFile.from_dict(doc)
    assert all(v.worst_row is None for v in old.views) and old.excluded_views == ()
    assert "<td></td><td></td><td></td>" in html_page(old)
    doc["views"][0]["worst_point"] = {"row": -1, "residual_px": 0.1}
    with pytest.raises(ValueError, match=r"views\[0\]\.worst_point\.row"):
        CalibrationFile.from_dict(doc)


# --- --exclude-views ------------------------------------------------------------------------------


def test_exclude_views_equals_calibrating_the_csv_without_them(planar_csv, tmp_path, capsys):
    pts = read_points_csv(planar_csv)
    keep = ~np.isin(pts.view, [1, 4])
    rows = np.flatnonzero(keep)
    ids = ["0", "2", "3", "5"]
    renumber = {0: 0, 2: 1, 3: 2, 5: 3}
    short = tmp_path / "short.csv"
    write_points_csv(short, ids, [renumber[v] for v in pts.view[keep]], pts.points_w[keep], pts.pixels[keep])
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert _calibrate(short, "--image-size", 640, 480, "-o", a) == 0
    capsys.readouterr()
    rc = _calibrate(planar_csv, "--image-size", 640, 480, "--exclude-views", "1", "--exclude-views", "4", "-o", b)
    assert rc == 0
    printed = capsys.readouterr().out
    assert "excluded views (2): 1, 4" in printed
    da, db = _doc(a), _doc(b)
    assert db["excluded_views"] == ["1", "4"] and [v["id"] for v in db["views"]] == ids
    for d in (da, db):
        d.pop("elapsed_s")
    da["excluded_views"] = ["1", "4"]
    for o in da["outliers"]:  # the rows of the short CSV are rows of the whole one
        o["row"] = int(rows[o["row"]])
    for v in da["views"]:
        v["worst_point"]["row"] = int(rows[v["worst_point"]["row"]])
    assert same_document(da, db)
    # comma-separated is the same; the report takes the whole CSV
    c = tmp_path / "c.json"
    assert _calibrate(planar_csv, "--image-size", 640, 480, "--exclude-views", "4,1", "-o", c) == 0
    dc = _doc(c)
    dc.pop("elapsed_s")
    assert dc["excluded_views"] == ["4", "1"] and same_document({**dc, "excluded_views": ["1", "4"]}, db)
    assert main(["report", str(b), str(planar_csv), "-o", str(tmp_path / "rep")]) == 0
    assert "Views left out of the calibration (2): 1, 4." in (tmp_path / "rep" / "index.html").read_text()
    # the short CSV is not the CSV of a file that excluded views from a longer one
    assert main(["report", str(b), str(short), "-o", str(tmp_path / "rep2")]) == 2
    assert "no view '1' in the points CSV" in capsys.readouterr().err


def test_exclude_views_refuses_an_unknown_label_and_excluding_everything(planar_csv, tmp_path, capsys):
    out = tmp_path / "o.json"
    for views, reason in [
        ("2,seven", "--exclude-views: no view 'seven' (the CSV's views: 0, 1, 2, 3, 4, 5)"),
        ("0,1,2,3,4,5", "--exclude-views leaves no view to calibrate"),
    ]:
        assert _calibrate(planar_csv, "--image-size", 640, 480, "--exclude-views", views, "-o", out) == 2
        err = capsys.readouterr().err.splitlines()
        assert err == [f"tiltcal: error: {planar_csv}: {reason}"] and not out.exists()


def test_exclude_views_names_rows_of_the_whole_csv_in_errors(planar_csv, tmp_path, capsys):
    pts = read_points_csv(planar_csv)
    pix = pts.pixels.copy()
    row = int(np.flatnonzero(pts.view == 3)[5])
    pix[row] = (700.0, 10.0)  # outside the 640 x 480 image
    csv = tmp_path / "out.csv"
    write_points_csv(csv, pts.view_ids, pts.view, pts.points_w, pix)
    assert _calibrate(csv, "--image-size", 640, 480, "--exclude-views", "1") == 2
    assert f"data row {row + 1} (view 3)" in capsys.readouterr().err
    assert _calibrate(csv, "--image-size", 640, 480, "--exclude-views", "3") == 0


def test_a_sidecar_is_used_only_with_the_csv_it_was_written_with(planar_csv, tmp_path, capsys):
    """Found by the breaker: another detection's sidecar (same view labels, 1280 x 960) set a wrong size at exit 0."""
    views = [str(v) for v in range(6)]
    _write_sidecar(planar_csv, views, [640, 480])
    doc = _doc(sidecar_path(planar_csv))
    for changed in ({"points_sha256": "0" * 64}, {"image_size": [1280, 960]}):  # another CSV's; a hand-edited size
        sidecar_path(planar_csv).write_text(json.dumps({**doc, **changed}))
        capsys.readouterr()
        assert _calibrate(planar_csv, "-o", tmp_path / "o.json") == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "give --image-size W H" in err[0] and not (tmp_path / "o.json").exists(), err


@pytest.mark.parametrize("name,quick_start", [("left01.jpg", "fits"), ("left07.jpg", "fails"), ("left04.jpg", None)])
def test_the_quick_search_gives_the_precise_searchs_corners(name, quick_start):
    """With the saddle fit the sector-based detector searches with OpenCV's default flags first: left01's quick
    start fits every corner, left07's leaves two 1.2-1.3 px off (so the precise search runs), in left04 it finds
    nothing (the precise search finds it). Each gives the corners of the precise search's start."""
    from tiltcal.images.corners import half_window, refine_corners
    from tiltcal.images.detect import _find

    gray = read_image(LEFT / name)
    corners, used = find_corners(gray, (9, 6), "auto")
    start = _find(gray, (9, 6), "sb")
    precise = refine_corners(gray, start, half_window(start.reshape(6, 9, 2)))
    assert used == "sb" and precise.ok.all() and np.abs(corners - precise.xy).max() < 1e-3
    quick = _find(gray, (9, 6), "sb", quick=True)
    if quick_start is None:
        assert quick is None
    else:
        fits = refine_corners(gray, quick, half_window(quick.reshape(6, 9, 2))).ok.all()
        assert fits == (quick_start == "fits")
