"""detect and undistort on hostile input: odd and huge images, noisy codecs, outputs that would destroy data."""

import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from tiltcal.base.errors import InputError
from tiltcal.cli.main import main
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.images import detect
from tiltcal.images.detect import DETECTORS, detect_corners, detect_images, summarise_failures
from tiltcal.images.image_files import header_size
from tiltcal.images.targets import parse_target
from tiltcal.images.undistort import read_source
from tiltcal.sim.simulate import paper_dataset
from tiltcal.solve.pipeline import calibrate

BOARD = ["--board", "9x6", "--square-mm", "10"]


def board_image(width=640, height=480, square=40, origin=(100, 80)):
    """A crisp 9x6 board (10 x 7 squares) and its inner corners (OpenCV's pixel centres)."""
    img = np.full((height, width), 190, np.uint8)
    x0, y0 = origin
    for j in range(7):
        for i in range(10):
            img[y0 + j * square : y0 + (j + 1) * square, x0 + i * square : x0 + (i + 1) * square] = (
                40 if (i + j) % 2 == 0 else 215
            )
    j, i = np.mgrid[0:6, 0:9]
    corners = np.column_stack([x0 + (i.ravel() + 1) * square - 0.5, y0 + (j.ravel() + 1) * square - 0.5])
    return img, corners


def png_chunk(kind: bytes, body: bytes, crc: int | None = None) -> bytes:
    crc = zlib.crc32(kind + body) if crc is None else crc
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc & 0xFFFFFFFF)


def png_header(width: int, height: int) -> bytes:
    """A PNG's signature and IHDR claiming ``width x height`` (8-bit grey), and no pixels."""
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))


def jpeg_header(width: int, height: int) -> bytes:
    """A JPEG's start, an APP0 segment and a baseline frame header claiming ``width x height``."""
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00"
    sof0 = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, height, width, 1) + b"\x01\x11\x00"
    return b"\xff\xd8" + app0 + sof0


def stderr_lines(capfd) -> list[str]:
    return capfd.readouterr().err.splitlines()


# 1. any size, depth and channel count: a status per image, never a traceback


ODD = {
    "1x1.png": np.zeros((1, 1), np.uint8),
    "2x2.png": np.zeros((2, 2), np.uint8),
    "10x10.png": np.full((10, 10), 200, np.uint8),
    "1x5000.png": np.full((1, 5000), 90, np.uint8),
    "5000x1.png": np.full((5000, 1), 90, np.uint8),
    "15x15.png": np.full((15, 15), 90, np.uint8),
    "gray16.png": np.full((120, 160), 40000, np.uint16),
    "rgba.png": np.full((120, 160, 4), 128, np.uint8),
    "bgr16.tif": np.full((120, 160, 3), 30000, np.uint16),
}


@pytest.mark.parametrize("detector", DETECTORS)
def test_every_image_gets_a_status_whatever_its_size(tmp_path, capfd, detector):
    paths = []
    for name, img in ODD.items():
        assert cv2.imwrite(str(tmp_path / name), img)
        paths.append(str(tmp_path / name))
    board, truth = board_image()
    cv2.imwrite(str(tmp_path / "board.png"), board)
    out = tmp_path / "p.csv"
    args = ["detect", *paths, str(tmp_path / "board.png"), *BOARD, "--detector", detector, "-o", str(out)]
    assert main(args) == 0
    err = stderr_lines(capfd)
    assert err == [f"tiltcal: {p}: the 9x6 board was not found" for p in paths]
    sidecar = json.loads((tmp_path / "p.csv.detect.json").read_text())
    assert [i["status"] for i in sidecar["images"]] == ["not found"] * len(ODD) + ["found"]


@pytest.mark.parametrize("detector", DETECTORS)
@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (10, 10), (1, 5000), (5000, 1), (15, 40), (20, 300_000)])
def test_too_small_to_hold_a_board_is_not_found(detector, shape):
    assert detect_corners(np.full(shape, 128, np.uint8), (9, 6), detector) is None


def test_boards_opencv_cannot_search_are_refused():
    assert parse_target("3x3", 10.0).board == (3, 3)
    for spec in ("2x2", "9x2", "1001x6", "65536x65536"):
        with pytest.raises(InputError, match=r"3 to 1000 inner corners"):
            parse_target(spec, 10.0)


# 2. memory: a large image is searched shrunk and refined at full resolution


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="ru_maxrss in kB and RLIMIT_AS are Linux's")
def test_a_large_image_is_searched_in_bounded_memory(tmp_path):
    """144 megapixels: the sector-based detector on the whole image would need about 30 GB."""
    img, truth = board_image(12000, 12000, square=1000, origin=(700, 2100))
    cv2.imwrite(str(tmp_path / "big.png"), img)
    del img
    code = f"""
import resource
resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))  # a regression fails, not the machine
from tiltcal.images.detect import detect_images
r = detect_images([{str(tmp_path / "big.png")!r}], (9, 6))[0]
print(r.status, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
print(r.corners.tolist())
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    first, corners = proc.stdout.splitlines()
    status, peak_kb = first.split()
    assert status == "found"
    assert int(peak_kb) < 2 * 1024 * 1024, f"peak RSS {int(peak_kb) // 1024} MB"
    assert np.abs(np.array(json.loads(corners)) - truth).max() < 0.05


def test_refined_corners_of_a_shrunk_search_are_full_resolution(monkeypatch):
    img, truth = board_image(1280, 960, square=80, origin=(200, 160))
    img = cv2.GaussianBlur(img, (0, 0), 1.5)
    full = detect_corners(img, (9, 6))
    monkeypatch.setattr(detect, "MAX_SEARCH_PIXELS", 200_000)  # searched at a quarter of the size
    for method in DETECTORS:
        shrunk = detect_corners(img, (9, 6), method)
        assert np.abs(shrunk - truth).max() < 0.05 and np.abs(full - truth).max() < 0.05


def test_images_above_the_pixel_limit_are_refused_before_decoding(tmp_path):
    png, jpg = tmp_path / "huge.png", tmp_path / "huge.jpg"
    png.write_bytes(png_header(20000, 20000))  # 400 megapixels (and no pixel data: it is never decoded)
    jpg.write_bytes(jpeg_header(20000, 12501))
    results = detect_images([str(png), str(jpg)], (9, 6))
    assert [r.status for r in results] == ["too large", "too large"]
    assert results[0].message == f"{png}: too large (more than 250 megapixels)"
    assert summarise_failures(results) == "none of the 2 images could be read (2 too large)"


def test_other_formats_are_checked_after_decoding(tmp_path, monkeypatch):
    cv2.imwrite(str(tmp_path / "a.tif"), np.zeros((40, 40), np.uint8))
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((40, 40), np.uint8))
    monkeypatch.setattr(detect, "MAX_PIXELS", 1000)
    results = detect_images([str(tmp_path / "a.tif"), str(tmp_path / "a.png")], (9, 6))
    assert [r.status for r in results] == ["too large", "too large"]


def test_header_size_of_png_and_jpeg(tmp_path):
    img = np.zeros((30, 50, 3), np.uint8)
    for name, params in [
        ("a.png", []),
        ("a.jpg", []),
        ("p.jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]),
    ]:
        cv2.imwrite(str(tmp_path / name), img, params)
        assert header_size(tmp_path / name) == (50, 30), name
    (tmp_path / "fill.jpg").write_bytes(b"\xff\xd8\xff" + jpeg_header(50, 30)[2:])  # a fill byte before APP0
    assert header_size(tmp_path / "fill.jpg") == (50, 30)
    cv2.imwrite(str(tmp_path / "a.bmp"), img)
    (tmp_path / "short.jpg").write_bytes(b"\xff\xd8\xff\xe0\x00")
    for name in ("a.bmp", "short.jpg", "missing.png"):
        assert header_size(tmp_path / name) is None


# 3. only tiltcal's own lines on stderr


@pytest.fixture
def noisy_images(tmp_path):
    """Images that make libpng and libjpeg print to fd 2: a bad CRC in an ancillary chunk, truncations."""
    img = np.full((480, 640), 128, np.uint8)
    ok, png = cv2.imencode(".png", img)
    png = png.tobytes()
    bad_crc = tmp_path / "crc.png"
    bad_crc.write_bytes(png[:33] + png_chunk(b"tEXt", b"Comment\x00hi", crc=1234) + png[33:])
    short_png = tmp_path / "short.png"
    short_png.write_bytes(png[: len(png) // 2])
    ok, jpg = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (480, 640), dtype=np.uint8))
    short_jpg = tmp_path / "short.jpg"
    short_jpg.write_bytes(jpg.tobytes()[: len(jpg) // 2])
    return [str(bad_crc), str(short_png), str(short_jpg)]


def test_detect_prints_only_its_own_lines(tmp_path, capfd, noisy_images):
    assert main(["detect", *noisy_images, *BOARD, "-o", str(tmp_path / "p.csv")]) == 2
    err = stderr_lines(capfd)
    assert err == [
        f"tiltcal: {noisy_images[0]}: the 9x6 board was not found",
        f"tiltcal: {noisy_images[1]}: not a readable image",
        f"tiltcal: {noisy_images[2]}: the 9x6 board was not found",
        "tiltcal: error: the 9x6 board was found in none of the 3 images (1 could not be read)",
    ]


def test_the_muted_descriptor_is_restored(capfd, noisy_images):
    assert detect.read_image(noisy_images[0]) is not None
    os.write(2, b"after\n")
    assert capfd.readouterr().err == "after\n"


@pytest.fixture(scope="module")
def camera(tmp_path_factory):
    data = paper_dataset(noise_px=0.1, seed=5)
    path = tmp_path_factory.mktemp("cam") / "cam.json"
    cal = calibrate(data.points_w, data.pixels, data.view, (0.01, 0.01), data.image_size)
    CalibrationFile.from_calibration(cal).save(path)
    return str(path)


def test_undistort_prints_only_its_own_lines(tmp_path, capfd, camera, noisy_images):
    assert main(["undistort", camera, *noisy_images, "-o", str(tmp_path / "und")]) == 1
    err = stderr_lines(capfd)
    assert err == [f"tiltcal: {noisy_images[1]}: not a readable image"]
    assert sorted(p.name for p in (tmp_path / "und").iterdir()) == ["camera_matrix.yml", "crc.png", "short.jpg"]


# 4. detect's outputs: checked before anything is written, both or neither


@pytest.fixture
def capture(tmp_path):
    """Two board images (and the manifest of a 2.5-D capture of them) in tmp_path / "imgs"."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    img, _ = board_image()
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(folder / name), img)
    (folder / "manifest.csv").write_text("image,view,z_mm\na.png,v,0\nb.png,v,10\n")
    return folder


def files_under(folder) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.mark.parametrize(
    "output, reason",
    [
        ("out", "is a folder"),
        ("nowhere/p.csv", "the output folder"),
        ("imgs/a.png", "is one of the inputs"),  # an image on the command line
        ("imgs/b.png", "is one of the inputs"),  # an image of the manifest
        ("imgs/manifest.csv", "is one of the inputs"),
        ("imgs/c", "is one of the inputs"),  # its sidecar would be the image c.detect.json
    ],
)
def test_detect_refuses_an_output_before_writing_anything(tmp_path, capfd, capture, output, reason):
    (tmp_path / "out").mkdir()
    cv2.imwrite(str(capture / "c.detect.json.png"), board_image()[0])
    (capture / "c.detect.json.png").rename(capture / "c.detect.json")
    listing = files_under(tmp_path)
    before = {p: (tmp_path / p).read_bytes() for p in listing if (tmp_path / p).is_file()}
    images = [str(capture / "a.png"), str(capture / "c.detect.json")]
    args = ["detect", *images, *BOARD, "--manifest", str(capture / "manifest.csv"), "-o", str(tmp_path / output)]
    assert main(args) == 2
    err = stderr_lines(capfd)
    assert len(err) == 1 and err[0].startswith("tiltcal: error: ") and reason in err[0], err
    assert files_under(tmp_path) == listing
    assert {p: (tmp_path / p).read_bytes() for p in before} == before


@pytest.mark.parametrize("failing", ["tiltcal.cli.images.write_points_csv", "tiltcal.cli.images.write_json"])
def test_detect_writes_the_points_and_the_sidecar_or_neither(tmp_path, capfd, capture, monkeypatch, failing):
    out, sidecar = tmp_path / "p.csv", tmp_path / "p.csv.detect.json"
    assert main(["detect", str(capture / "a.png"), *BOARD, "-o", str(out)]) == 0
    old = out.read_bytes(), sidecar.read_bytes()

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device", str(out))

    module, name = failing.rsplit(".", 1)
    monkeypatch.setattr(sys.modules[module], name, fail)
    assert main(["detect", str(capture / "a.png"), str(capture / "b.png"), *BOARD, "-o", str(out)]) == 2
    assert (out.read_bytes(), sidecar.read_bytes()) == old
    assert files_under(tmp_path) == ["imgs", "imgs/a.png", "imgs/b.png", "imgs/manifest.csv", "p.csv", sidecar.name]
    assert stderr_lines(capfd)[-1] == f"tiltcal: error: {out}: No space left on device"


# 5. no usable image: the lines of the images, then one error line


def test_no_usable_image_is_one_error_line_after_the_image_lines(tmp_path, capfd):
    (tmp_path / "text.png").write_text("not an image")
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((100, 100), 128, np.uint8))
    images = [str(tmp_path / n) for n in ("nope.png", "text.png", "blank.png")]
    assert main(["detect", *images, *BOARD, "-o", str(tmp_path / "p.csv")]) == 2
    err = stderr_lines(capfd)
    assert err[:3] == [
        f"tiltcal: {images[0]}: no such file",
        f"tiltcal: {images[1]}: not a readable image",
        f"tiltcal: {images[2]}: the 9x6 board was not found",
    ]
    assert err[3:] == ["tiltcal: error: the 9x6 board was found in none of the 3 images (2 could not be read)"]
    assert files_under(tmp_path) == ["blank.png", "text.png"]


# 6. undistort never destroys data and goes on after an image it cannot write


def test_undistort_refuses_to_overwrite_its_inputs(tmp_path, capfd, camera):
    folder = tmp_path / "photos"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), np.full((480, 640), 90, np.uint8))
    (tmp_path / "link").symlink_to(folder)
    original = (folder / "a.png").read_bytes()
    for out in (folder, tmp_path / "link"):
        assert main(["undistort", camera, str(folder / "a.png"), "--output", str(out)]) == 2
        err = stderr_lines(capfd)
        assert len(err) == 1 and "would replace the input" in err[0], err
    assert (folder / "a.png").read_bytes() == original and files_under(folder) == ["a.png"]


def test_undistort_refuses_two_images_of_one_name_and_leaves_no_folder(tmp_path, capfd, camera):
    for sub in ("x", "y"):
        (tmp_path / sub).mkdir()
        cv2.imwrite(str(tmp_path / sub / "a.png"), np.full((480, 640), 90, np.uint8))
    out = tmp_path / "new" / "und"
    assert main(["undistort", camera, str(tmp_path / "x/a.png"), str(tmp_path / "y/a.png"), "-o", str(out)]) == 2
    assert stderr_lines(capfd) == [
        f"tiltcal: error: {tmp_path / 'x/a.png'} and {tmp_path / 'y/a.png'} would both be written to {out / 'a.png'}; "
        "undistort them into separate folders"
    ]
    assert not (tmp_path / "new").exists()


def test_undistort_goes_on_after_an_image_it_cannot_write(tmp_path, capfd, camera):
    img = np.full((480, 640), 90, np.uint8)
    names = ["no_extension", "odd.xyz", "good.png"]
    for name in names:  # OpenCV reads a PNG whatever its name, but writes by extension
        (tmp_path / name).write_bytes(cv2.imencode(".png", img)[1].tobytes())
    out = tmp_path / "und"
    assert main(["undistort", camera, *(str(tmp_path / n) for n in names), "-o", str(out)]) == 1
    captured = capfd.readouterr()
    assert captured.err.splitlines() == [
        f"tiltcal: {out / 'no_extension'}: cannot write: an image file name needs an extension (.png, .jpg, ...)",
        f"tiltcal: {out / 'odd.xyz'}: cannot write: OpenCV writes no .xyz images",
    ]
    assert "undistorted 1 of 3 images" in captured.out and files_under(out) == ["camera_matrix.yml", "good.png"]


def test_undistort_knows_a_wrong_size_from_the_header(tmp_path):
    (tmp_path / "huge.png").write_bytes(png_header(20000, 20000))
    assert read_source(tmp_path / "huge.png", (640, 480)) == "20000x20000, but the camera is 640x480"
    assert read_source(tmp_path / "nope.png", (640, 480)) == "no such file"
    cv2.imwrite(str(tmp_path / "rgba16.png"), np.full((480, 640, 4), 1000, np.uint16))
    img = read_source(tmp_path / "rgba16.png", (640, 480))
    assert img.shape == (480, 640, 4) and img.dtype == np.uint16


def test_one_image_given_twice_is_refused(tmp_path, capsys):
    from tiltcal.cli.main import main

    img = tmp_path / "a.png"
    img.write_bytes(b"x")
    out = tmp_path / "p.csv"
    args = ["detect", str(img), str(tmp_path / "." / "a.png"), "--board", "9x6", "--square-mm", "10", "-o", str(out)]
    assert main(args) == 2
    assert "given twice" in capsys.readouterr().err and not out.exists()


# --- undistort's output camera and folder (issue 21) ---------------------------------------------


def _gray_png(path):
    path.write_bytes(cv2.imencode(".png", np.full((480, 640), 90, np.uint8))[1].tobytes())  # any name
    return str(path)


@pytest.mark.parametrize(
    "size, reason",
    [(("32767", "2"), "under 32767 px"), (("20000", "20000"), "400 megapixels, more than 250")],
)
def test_undistort_refuses_a_size_remap_or_memory_cannot_hold(tmp_path, capfd, camera, size, reason):
    img, out = _gray_png(tmp_path / "a.png"), tmp_path / "und"
    assert main(["undistort", camera, img, "--size", *size, "-o", str(out)]) == 2
    err = stderr_lines(capfd)
    assert len(err) == 1 and reason in err[0] and not out.exists()


def test_alpha_is_refused_where_the_border_folds_over(tmp_path, capfd, camera):
    """An extreme tilt folds the image's border: alpha 0 would write a mirrored image with exit 0."""
    doc = json.loads(Path(camera).read_text())
    doc["tilt_deg"] = {"rho": 42.5, "sigma": 85.0}
    folded = tmp_path / "folded.json"
    folded.write_text(json.dumps(doc))
    img, out = _gray_png(tmp_path / "a.png"), tmp_path / "und"
    assert main(["undistort", str(folded), img, "--alpha", "0", "-o", str(out)]) == 2
    err = stderr_lines(capfd)
    assert len(err) == 1 and str(folded) in err[0] and "--alpha 1" in err[0] and not out.exists()


def test_an_interrupted_undistort_leaves_the_folder_as_it_was(tmp_path, monkeypatch, camera):
    images = [_gray_png(tmp_path / f"{i}.png") for i in range(3)]
    out = tmp_path / "und"
    out.mkdir()
    (out / "old.png").write_bytes(b"kept")
    calls = []

    def undistort_then_stop(img, maps):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C after the first image was written
        return img

    monkeypatch.setattr("tiltcal.cli.images.undistort_image", undistort_then_stop)
    assert main(["undistort", camera, *images, "-o", str(out)]) == 130
    assert files_under(out) == ["old.png"] and (out / "old.png").read_bytes() == b"kept"


def test_an_image_named_like_the_camera_file_is_refused_saying_so(tmp_path, capfd, camera):
    (tmp_path / "odd").mkdir()
    img = _gray_png(tmp_path / "odd" / "camera_matrix.yml")
    assert main(["undistort", camera, img, "-o", str(tmp_path / "und")]) == 2
    err = stderr_lines(capfd)
    assert len(err) == 1 and "would replace" in err[0] and "camera_matrix.yml" in err[0]


def test_an_error_after_a_progress_bar_starts_on_its_own_line(tmp_path, capsys):
    """The bar is closed before the error (or a signal's line) is printed, not overwritten by it."""
    from tiltcal.images.detect import detect_images

    for name, width in (("a.png", 640), ("b.png", 700)):
        cv2.imwrite(str(tmp_path / name), board_image(width)[0])
    with pytest.raises(InputError, match="one camera, one size"):
        detect_images([str(tmp_path / "a.png"), str(tmp_path / "b.png")], (9, 6), progress=True, strict=True)
    err = capsys.readouterr().err
    assert "detect" in err and err.endswith("\n")

