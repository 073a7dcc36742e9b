"""Detection statuses, their messages, and the points assembled from rendered images."""

from pathlib import Path

import numpy as np
import pytest

from tiltcal.base.errors import InputError
from tiltcal.images.detect import ImageResult, detect_images, detection_points, summarise_failures
from tiltcal.images.image_files import write_image
from tiltcal.images.targets import Board
from tiltcal.model.camera import project
from tiltcal.sim.render import capture
from tiltcal.sim.simulate import paper_camera

# one worker runs this module (pytest -n 2 --dist loadgroup): its module fixtures are made once, not per worker
pytestmark = pytest.mark.xdist_group("detect")

BOARD = Board(9, 6, 10.0)
SIZE = (BOARD.cols, BOARD.rows)


@pytest.fixture(scope="module")
def shots():
    return capture(paper_camera(), BOARD, kind="2.5d", n_views=1, seed=0, depths_mm=(0.0, 30.0), supersample=2)


@pytest.fixture
def bad_files(tmp_path):
    text = tmp_path / "x.png"
    text.write_text("not an image\n")
    blank = tmp_path / "blank.png"
    write_image(blank, np.full((120, 160), 128, np.uint8))
    return {"missing": tmp_path / "nope.png", "unreadable": text, "not found": blank}


def test_each_failure_has_its_status_and_message(bad_files):
    results = detect_images([str(p) for p in bad_files.values()], SIZE)
    assert [r.status for r in results] == list(bad_files)
    assert [r.message for r in results] == [
        f"{bad_files['missing']}: no such file",
        f"{bad_files['unreadable']}: not a readable image",
        f"{bad_files['not found']}: the 9x6 board was not found",
    ]
    assert all(r.corners is None for r in results)


def test_summary_when_no_image_can_be_read(bad_files):
    unreadable = detect_images([str(bad_files["missing"]), str(bad_files["unreadable"])], SIZE)
    assert summarise_failures(unreadable) == "none of the 2 images could be read (1 missing)"
    assert summarise_failures(unreadable[1:]) == "the image could not be read"
    with pytest.raises(InputError, match=r"^none of the 2 images could be read \(1 missing\)$"):
        detection_points(unreadable, SIZE, 10.0)


def test_summary_when_the_board_is_found_nowhere(bad_files):
    results = detect_images([str(p) for p in bad_files.values()], SIZE)
    assert summarise_failures(results) == "the 9x6 board was found in none of the 3 images (2 could not be read)"
    assert summarise_failures(results[2:]) == "the 9x6 board was not found in the image"
    assert summarise_failures([]) == "no images to detect the board in"


def test_no_summary_when_the_board_was_found_once(bad_files):
    found = ImageResult("a.png", "a", 0.0, "found", np.zeros((54, 2)), SIZE)
    assert found.message == "a.png: the 9x6 board was found"
    results = detect_images([str(p) for p in bad_files.values()], SIZE)
    assert summarise_failures([*results, found]) is None


def test_detection_points_match_the_rendered_truth(tmp_path, shots, bad_files):
    cam = paper_camera()
    names = []
    for s in shots:
        write_image(tmp_path / s.name, s.image)
        names.append(str(tmp_path / s.name))
    manifest = tmp_path / "manifest.csv"
    manifest.write_text("image,view,z_mm\n" + "".join(f"{s.name},{s.view},{s.z_mm}\n" for s in shots))
    # images of the board's own view, then a failure and a lone image (its own view, z = 0) after it
    lone = tmp_path / "lone.png"
    write_image(lone, shots[0].image)
    results = detect_images([*names, str(bad_files["not found"]), str(lone)], SIZE, manifest=manifest)
    assert [r.status for r in results] == ["found"] * len(shots) + ["not found", "found"]

    pts = detection_points(results, SIZE, BOARD.square_mm)
    n = BOARD.cols * BOARD.rows
    assert pts.view_ids == ("view00", "lone")
    assert pts.view.tolist() == [0] * (n * len(shots)) + [1] * n
    truth_w = np.vstack([BOARD.corners(s.z_mm) for s in shots] + [BOARD.corners(0.0)])
    assert np.array_equal(pts.points_w, truth_w)
    truth_px = np.vstack([project(cam, s.pose, BOARD.corners(s.z_mm)) for s in [*shots, shots[0]]])
    assert np.abs(pts.pixels - truth_px).max() < 0.1


def test_detection_points_refuse_corners_of_another_board():
    found = ImageResult("a.png", "a", 0.0, "found", np.zeros((54, 2)), SIZE)
    with pytest.raises(ValueError, match="7x6 board"):
        detection_points([found], (7, 6), 10.0)


def test_images_with_one_name_in_two_folders_are_two_views(tmp_path):
    from tiltcal.images.image_files import write_image
    from tiltcal.images.targets import Board
    from tiltcal.sim.render import capture
    from tiltcal.sim.simulate import paper_camera

    shots = capture(paper_camera(), Board(9, 6, 10.0), n_views=2, seed=0, supersample=2, edge_supersample=None)
    paths = []
    for folder, shot in zip(("a", "b"), shots):
        (tmp_path / folder).mkdir()
        paths.append(tmp_path / folder / "img.png")
        write_image(paths[-1], shot.image)
    results = detect_images([str(p) for p in paths], SIZE)
    pts = detection_points(results, SIZE, 10.0)
    assert pts.view_ids == tuple(str(p) for p in paths) and len(pts.pixels) == 2 * 54


def test_the_documented_detection_script_runs(tmp_path, monkeypatch):
    """docs/images.md, "Detection from Python", as printed, on a small rendered 2.5-D capture."""
    import re

    from tiltcal.images.image_files import write_image
    from tiltcal.images.targets import Board
    from tiltcal.sim.render import capture
    from tiltcal.sim.simulate import paper_camera

    page = (Path(__file__).resolve().parents[2] / "docs" / "images.md").read_text(encoding="utf-8")
    code = re.search(r"## Detection from Python\n.*?```python\n(.*?)\n```", page, re.S).group(1)
    folder = tmp_path / "capture"
    folder.mkdir()
    shots = capture(
        paper_camera(), Board(9, 6, 10.0), kind="2.5d", n_views=3, seed=2, depths_mm=(0.0, 30.0), supersample=2,
        edge_supersample=None,
    )
    rows = ["image,view,z_mm"]
    for s in shots:
        write_image(folder / s.name, s.image)
        rows.append(f"{s.name},{s.view},{s.z_mm}")
    (folder / "manifest.csv").write_text("\n".join(rows) + "\n")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(code, scope)  # noqa: S102 (the documentation's own code)
    assert scope["cal"].rms_px < 0.1 and len(scope["pts"].view_ids) == 3
    assert (tmp_path / "camera.json").exists() and (tmp_path / "camera.yml").exists()
