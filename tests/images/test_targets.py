"""Targets beyond checkerboards: specs, rendering, ChArUco and circle-grid detection, the CLI round trip."""

import json

import cv2
import numpy as np
import pytest

from tiltcal.base.errors import InputError
from tiltcal.cli.main import main
from tiltcal.images.detect import ImageResult, detection_points
from tiltcal.images.targets import Board, circle_bias, detect_target, parse_target
from tiltcal.model.camera import look_at_pose
from tiltcal.sim.render import render_target, target_pixels
from tiltcal.sim.simulate import paper_camera

CAM = paper_camera()
SIZE = (640, 480)
FAST = {"supersample": 2, "edge_supersample": 8}  # the tests' rendering: quicker than the default 3 and 12


def _pose(target, angle_deg=30.0, azimuth_deg=35.0, roll=0.2, shift_mm=(0.0, 0.0)):
    """Looking at the middle of the target's points (moved by ``shift_mm``) from ``angle_deg`` off its normal."""
    xy = target.points_mm()
    centre = np.array([*(xy.min(axis=0) + xy.max(axis=0)) / 2 + shift_mm, 0.0])
    span = target.span_mm
    dist = 220.0 * max(span[0] / 80.0, span[1] / 50.0)
    a, z = np.radians(angle_deg), np.radians(azimuth_deg)
    direction = np.array([np.sin(a) * np.cos(z), np.sin(a) * np.sin(z), -np.cos(a)])
    return look_at_pose(centre + dist * direction, centre, roll)


def _rms(d):
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


# --- specs ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec",
    [
        "checkerboard:9x6:10",
        "checkerboard:9x6:2.5",
        "charuco:11x8:15:11:DICT_5X5_100",
        "charuco:5x7:20:15:DICT_4X4_50",
        "circles:4x11:20:8",
        "acircles:4x11:20:6.5",
    ],
)
def test_a_spec_round_trips(spec):
    t = parse_target(spec)
    assert t.spec == spec and parse_target(t.spec) == t


def test_the_old_spelling_and_the_defaults():
    assert parse_target("9x6", 10.0) == parse_target("checkerboard:9x6:10")
    assert parse_target("checkerboard:9x6:10", 10.0).pitch_mm == 10.0  # both given, equal: fine
    assert parse_target("circles:4x11:20").diameter_mm == 8.0  # 0.4 spacing, OpenCV's gen_pattern.py
    assert parse_target("charuco:11x8:15:11:dict_5x5_100").dictionary == "DICT_5X5_100"
    t = parse_target("acircles:4x11:20")
    assert t.points_mm()[4].tolist() == [20.0, 20.0]  # row 1 shifted by one spacing
    assert t.points_mm()[1].tolist() == [40.0, 0.0]  # circles of a row two spacings apart
    assert parse_target("charuco:11x8:15:11:DICT_5X5_100").points_mm()[:2].tolist() == [[15, 15], [30, 15]]
    assert parse_target("charuco:11x8:15:11:DICT_5X5_100").min_points == 6


@pytest.mark.parametrize(
    "spec, square, words",
    [
        ("9x6", None, "give --square-mm"),
        ("9x", 10.0, "expected COLSxROWS"),
        ("2x6", 10.0, "3 to 1000"),
        ("checkerboard:9x6:10", 12.0, "--square-mm is 12"),
        ("checkerboard:9x6:ten", None, "not a number"),
        ("checkerboard:9x6:-1", None, "0.001 to 1e6 mm"),
        ("charuco:11x8:15:16:DICT_5X5_100", None, "smaller than the square"),
        ("charuco:11x8:15:11:DICT_9X9_1", None, "unknown dictionary"),
        ("charuco:11x8:15:11:__class__", None, "unknown dictionary"),
        ("charuco:30x30:15:11:DICT_5X5_100", None, "markers"),
        ("charuco:11x8:15", None, "number of ':' fields"),
        ("circles:4x11:20:20", None, "under the spacing"),
        ("circles:4x11:20:8:1", None, "number of ':' fields"),
        ("circles", None, "give its size"),
        ("hexagons:4x11:20", None, "unknown kind"),
        ("", None, "expected COLSxROWS"),
    ],
)
def test_a_bad_spec_is_one_clear_line(spec, square, words):
    with pytest.raises(InputError) as exc:
        parse_target(spec, square)
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_the_charuco_layout_is_opencvs():
    t = parse_target("charuco:5x4:15:11:DICT_5X5_100")
    ref = t.charuco_board().generateImage((750, 600), marginSize=0, borderBits=1)
    v, u = np.mgrid[0:600, 0:750]
    mine = t.reflectance((u + 0.5) / 10, (v + 0.5) / 10) * 255
    differ = mine != ref  # OpenCV's image rounds the marker cells' edges to its pixels
    edges = cv2.dilate(cv2.Canny(mine.astype(np.uint8), 50, 150), np.ones((3, 3), np.uint8)) > 0
    assert differ.mean() < 0.01 and not np.any(differ & ~edges)


def test_a_checkerboard_target_renders_as_render_target():
    pose = _pose(parse_target("9x6", 10.0))
    a = render_target(CAM, pose, Board(9, 6, 10.0), (160, 120), supersample=2, rng=np.random.default_rng(3))
    b = render_target(CAM, pose, parse_target("9x6", 10.0), (160, 120), supersample=2, edge_supersample=None,
                      rng=np.random.default_rng(3))  # fmt: skip
    assert np.array_equal(a, b)


# --- detection against the rendered truth --------------------------------------------------------------


def test_charuco_full_view_ids_and_accuracy():
    t = parse_target("charuco:7x5:15:11:DICT_5X5_100")
    pose = _pose(t)
    img = render_target(CAM, pose, t, SIZE, rng=np.random.default_rng(1), **FAST)
    ids, pix = detect_target(img, t)
    assert ids.tolist() == list(range(t.n_points))
    rms = _rms(pix - target_pixels(CAM, pose, t)[ids])
    assert rms < 0.15, rms  # measured 0.06-0.07 (OpenCV's refinement); a wrong id is tens of px off


def test_charuco_partial_view_keeps_the_ids_found():
    t = parse_target("charuco:7x5:15:11:DICT_5X5_100")
    pose = _pose(t, angle_deg=20.0, shift_mm=(-50.0, 0.0))  # the board's left half outside the image
    img = render_target(CAM, pose, t, SIZE, rng=np.random.default_rng(2), **FAST)
    truth = target_pixels(CAM, pose, t)
    inside = (truth[:, 0] > 0) & (truth[:, 0] < SIZE[0])
    assert 6 < inside.sum() < t.n_points  # the set-up is a partial view
    ids, pix = detect_target(img, t)
    assert t.min_points <= len(ids) < t.n_points and set(ids) <= set(np.flatnonzero(inside))
    assert _rms(pix - truth[ids]) < 0.15
    # the world points follow the ids
    res = ImageResult("a.png", "a", 5.0, "found", pix, t.board, "charuco", SIZE, ids, t)
    pts = detection_points([res], t)
    assert np.array_equal(pts.points_w[:, :2], t.points_mm()[ids]) and np.all(pts.points_w[:, 2] == 5.0)


def test_too_little_of_a_charuco_board_is_not_found():
    t = parse_target("charuco:7x5:15:11:DICT_5X5_100")
    img = render_target(CAM, _pose(t, shift_mm=(-150.0, 0.0)), t, SIZE, **FAST)  # all but a sliver outside
    assert detect_target(img, t) is None


def test_circle_bias_is_the_centre_of_the_mapped_circle():
    h = np.array([[3.0, 0.4, 100.0], [-0.2, 2.6, 80.0], [0.004, -0.003, 1.0]])
    centres = np.array([[10.0, 5.0], [40.0, 30.0]])
    bias = circle_bias(h, centres, 4.0)
    for c, b in zip(centres, bias):
        t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
        p = np.column_stack([c[0] + 4 * np.cos(t), c[1] + 4 * np.sin(t), np.ones_like(t)]) @ h.T
        (eu, ev), _, _ = cv2.fitEllipse((p[:, :2] / p[:, 2:]).astype(np.float32))
        q = h @ [*c, 1.0]
        assert np.allclose([eu, ev], q[:2] / q[2] + b, atol=2e-3)
        assert np.hypot(*b) > 0.1  # large enough here for the test to mean something


@pytest.mark.parametrize("spec", ["circles:7x5:15", "acircles:4x7:10:5"])
def test_circle_grids_ids_and_the_bias_correction(spec):
    t = parse_target(spec)
    pose = _pose(t, angle_deg=40.0)
    img = render_target(CAM, pose, t, SIZE, noise_gray=0.0, **FAST)
    truth = target_pixels(CAM, pose, t)
    ids, pix = detect_target(img, t)
    _, raw = detect_target(img, t, bias_correction=False)
    assert ids.tolist() == list(range(t.n_points))
    after, before = _rms(pix - truth), _rms(raw - truth)
    # measured: circles 0.064 -> 0.008 px, acircles 0.044 -> 0.008 px
    assert after < 0.015 and before > 3 * after, (before, after)


@pytest.mark.parametrize("roll", [np.pi, np.pi / 2 + 0.1])
def test_a_turned_symmetric_grid_keeps_its_handedness(roll):
    t = parse_target("circles:5x5:15")  # square: any of four turns
    pose = _pose(t, angle_deg=20.0, roll=roll)
    img = render_target(CAM, pose, t, SIZE, **FAST)
    ids, pix = detect_target(img, t)
    truth = target_pixels(CAM, pose, t)
    # the order found may be a turn of the truth's, never a mirror: the nearest true point of each,
    # turned back, is the same turn for all
    nearest = np.argmin(np.linalg.norm(pix[:, None] - truth[None], axis=2), axis=1)
    grid = nearest.reshape(5, 5)
    assert any(np.array_equal(np.rot90(grid, k), np.arange(25).reshape(5, 5)) for k in range(4))
    assert np.min(np.linalg.norm(pix - truth[nearest], axis=1)) < 0.1


# --- the command line -----------------------------------------------------------------------------


@pytest.mark.parametrize("spec", ["charuco:7x5:15:11:DICT_5X5_100", "circles:7x5:15"])
def test_simulate_detect_calibrate(tmp_path, spec, capsys, monkeypatch):
    from tiltcal.images.image_files import write_image
    from tiltcal.sim import render

    target = parse_target(spec)
    # simulate --images: its truth.json names the target and each image's true points (renderer stubbed)
    with monkeypatch.context() as m:
        m.setattr(render, "render_target", lambda intr, pose, board, size, **kw: np.zeros(size[::-1], np.uint8))
        sim = tmp_path / "sim"
        assert main(["simulate", "--images", "-o", str(sim), "--views", "3", "--board", spec, "--seed", "3"]) == 0
    truth = json.loads((sim / "truth.json").read_text())
    assert truth["board"]["target"] == target.spec
    assert len(truth["images"][0]["points_px"]) == target.n_points
    # detect -> calibrate on the same capture, rendered (the tests' quicker rendering)
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for shot in render.capture(CAM, target, SIZE, n_views=3, seed=3, **FAST):
        write_image(imgs / shot.name, shot.image)
    pts, cam = tmp_path / "points.csv", tmp_path / "cam.json"
    images = sorted(str(p) for p in imgs.glob("view*.png"))
    assert main(["detect", *images, "--board", spec, "-o", str(pts)]) == 0
    side = json.loads((tmp_path / "points.csv.detect.json").read_text())
    assert side["target"] == target.spec and side["board"] == [7, 5] and side["square_mm"] == 15.0
    assert all(im["status"] == "found" for im in side["images"])
    args = ["calibrate", str(pts), "--pixel-size", "0.01", "0.01", "--image-size", "640", "480", "-o", str(cam)]
    assert main(args) == 0
    f = json.loads(cam.read_text())["focal_length_mm"]
    assert abs(f / paper_camera().focal_length_mm - 1) < 0.01, f


def test_detect_refuses_two_square_sizes(tmp_path, capsys):
    args = ["detect", "x.png", "--board", "checkerboard:9x6:10", "--square-mm", "12", "-o", str(tmp_path / "p.csv")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--square-mm is 12" in err and "Traceback" not in err
