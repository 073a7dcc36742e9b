"""The pixel aspect (tiltcal.solve.pixel_aspect): a wrong pitch ratio is named, or estimated."""

import numpy as np
import pytest

from tiltcal.base.errors import CalibrationError
from tiltcal.formats.calibration_file import CalibrationFile
from tiltcal.model.camera import Intrinsics
from tiltcal.sim.simulate import planar_dataset
from tiltcal.solve.pipeline import calibrate

PLAIN = Intrinsics(8.4, (320.0, 240.0), -2e-3, 1e-5, 0.0, 0.0, (0.01, 0.01))
TILTED = Intrinsics(8.4, (320.0, 240.0), -2e-3, 1e-5, np.radians(3.0), np.radians(-4.0), (0.01, 0.01))


@pytest.mark.parametrize("cam", [PLAIN, TILTED], ids=["plain", "tilted"])
def test_a_pitch_typed_0_3_percent_off_is_named_not_taken_for_a_tilt(cam):
    d = planar_dataset(cam, n_views=12, noise_px=0.1, seed=0)
    right = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size)
    assert right.pixel_aspect.z < 3.5 and not right.pixel_aspect.estimated
    assert not [w for w in right.warnings if w["code"] == "pixel-aspect"]
    with pytest.raises(CalibrationError, match=r"the data say the pixel pitch ratio sx/sy is 1\.000\d \+- .*, not the "
                       r"1\.0030 given \(\d+ sigma.*estimate the ratio \(--free-aspect, which takes the lens for one "
                       r"without decentering"):
        calibrate(d.points_w, d.pixels, d.view, (0.01003, 0.01), d.image_size)
    free = calibrate(d.points_w, d.pixels, d.view, (0.01003, 0.01), d.image_size, free_aspect=True)
    aspect = free.pixel_aspect
    assert aspect.estimated and aspect.given == pytest.approx(1.003) and abs(aspect.ratio - 1.0) < 4 * aspect.sigma
    assert free.intrinsics.pixel_size_mm[0] == pytest.approx(0.01 * aspect.ratio)
    assert free.model.has("tilt") == (cam.rho != 0)
    assert np.all(np.abs(free.errors(cam)) < 4 * free.intrinsic_sigma)
    extra = aspect.extra  # the ratio's variance, carried into every sigma
    assert extra[0, 0] > 0 and np.linalg.matrix_rank(extra) == 1  # g g^T var(e)
    (w,) = [w for w in free.warnings if w["code"] == "pixel-aspect"]
    assert w["message"].startswith("the pixel pitch ratio sx/sy is estimated: 1.000")
    record = CalibrationFile.from_calibration(free).to_dict()["pixel_aspect"]
    assert record["estimated"] is True and record["given_ratio"] == pytest.approx(1.003)


def test_few_poses_are_judged_only_far_off():
    """Below 5 poses errors correlated within views cannot be sized and fit a ratio: refused only beyond 20 sigma."""
    d = planar_dataset(PLAIN, n_views=3, noise_px=0.1, seed=0)
    cal = calibrate(d.points_w, d.pixels, d.view, (0.01, 0.01), d.image_size)
    assert cal.pixel_aspect.few_poses and cal.pixel_aspect.limit_z == 20 and not cal.pixel_aspect.wrong


def test_the_command_line_estimates_the_ratio(tmp_path, capsys):
    import json

    from tiltcal.cli.main import main
    from tiltcal.formats.points_csv import write_points_csv

    d = planar_dataset(PLAIN, n_views=12, noise_px=0.1, seed=1)
    csv = tmp_path / "p.csv"
    write_points_csv(csv, [str(v) for v in range(12)], d.view, d.points_w, d.pixels)
    common = [str(csv), "--pixel-size", "0.01003", "0.01", "--image-size", "640", "480"]
    assert main(["calibrate", *common, "-o", str(tmp_path / "a.json")]) == 2
    assert "--free-aspect" in capsys.readouterr().err and not (tmp_path / "a.json").exists()
    assert main(["calibrate", *common, "--free-aspect", "-o", str(tmp_path / "b.json")]) == 0
    doc = json.loads((tmp_path / "b.json").read_text())
    assert doc["pixel_aspect"]["estimated"] is True and abs(doc["pixel_aspect"]["ratio"] - 1) < 5e-4
    (row,) = [line for line in capsys.readouterr().out.splitlines() if line.strip().startswith("pitch ratio")]
    ratio, sigma = (float(x) for x in row.split()[2:4])  # the table says the ratio it estimated
    assert ratio == pytest.approx(doc["pixel_aspect"]["ratio"], rel=1e-7) and row.endswith("estimated (1.003 given)")
    assert sigma == pytest.approx(doc["pixel_aspect"]["sigma"], rel=1e-2)


@pytest.mark.parametrize("p1, p2", [(8e-4, 0.0), (0.0, 8e-4)])
def test_a_lens_decentered_along_one_axis_is_not_taken_for_a_wrong_pitch(p1, p2):
    """Measured without decentering, its ratio was 16-41 sigma off, refused with every model; the evidence's
    decentering explains the data at the ratio given (a wrong pitch gives the verdict "both")."""
    from dataclasses import replace as replaced

    from tiltcal.sim.simulate import multiview_dataset, paper_camera

    cam = replaced(paper_camera(), sigma=0.0, p1=p1, p2=p2)
    data = multiview_dataset(cam, 11, 0.1, seed=0, corners=13)
    cal = calibrate(data.points_w, data.pixels, data.view, cam.pixel_size_mm, data.image_size)
    assert cal.tilt_evidence.verdict == "decentering" and cal.pixel_aspect.decentered and not cal.pixel_aspect.wrong
    sigma = dict(zip(cal.model.parameter_names, cal.intrinsic_sigma))
    assert all(abs(cal.intrinsics.value(n) - cam.value(n)) < 4 * sigma[n] for n in ("lambda", "u0", "v0"))
    (w,) = [w for w in cal.warnings if w["code"] == "pixel-aspect"]
    assert "or the lens is decentered" in w["message"] and "--free-aspect" not in w["message"]
    with pytest.raises(CalibrationError, match="pixel pitch ratio"):  # typed 0.3 % off, the same lens: refused
        calibrate(data.points_w, data.pixels, data.view, (0.01003, 0.01), data.image_size)


@pytest.mark.parametrize("geometry", ["2.5-D", "planar"])
def test_free_aspect_on_a_lens_decentered_along_one_axis_keeps_the_ratio_the_decentering_explains(geometry):
    """--free-aspect estimated the ratio without decentering: a phantom tilt, u0 28-40 sigma off, exit 0."""
    from dataclasses import replace as replaced

    from tiltcal.sim.simulate import multiview_dataset, paper_camera, planar_dataset

    cam = replaced(paper_camera(), sigma=0.0, rho=0.0, p1=0.0, p2=8e-4)
    d = multiview_dataset(cam, 11, 0.1, seed=0, corners=13) if geometry == "2.5-D" else planar_dataset(cam, 15, 0.1, 0)
    cal = calibrate(d.points_w, d.pixels, d.view, cam.pixel_size_mm, d.image_size, free_aspect=True)
    assert cal.tilt_evidence.verdict == "decentering" and cal.model.has("tangential") and not cal.model.has("tilt")
    assert cal.pixel_aspect.decentered and not cal.pixel_aspect.estimated
    sigma = dict(zip(cal.model.parameter_names, cal.intrinsic_sigma))
    assert all(abs(cal.intrinsics.value(n) - cam.value(n)) < 4 * sigma[n] for n in ("lambda", "u0", "v0"))
