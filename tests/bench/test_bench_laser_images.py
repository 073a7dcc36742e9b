"""A miniature run of benchmarks/bench_laser_images.py: one capture of 3 views, rendered, detected and fitted."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))

import bench_laser_images  # noqa: E402


def test_laser_images_benchmark_one_capture():
    res = bench_laser_images.run([0], views=3)
    assert res["seeds"] == 1 and not res["failed"]
    rows, det = res["rows"], res["detect"]
    two, joint, cv = (rows[m] for m in bench_laser_images.METHODS)
    for fit in (two, joint):  # the sheet within 5 sigma of the truth, the profile's calibration error as predicted
        assert fit["normal_deg"] < 5 * fit["normal_sigma_deg"] and fit["distance_mm"] < 5 * fit["distance_sigma_mm"]
        assert 0.3 < fit["systematic_um"] / fit["systematic_sigma_um"] < 3
        # the laser pixels' noise estimated from the fit's residuals is their true scatter about the line
        assert 0.7 < fit["noise_px"] / det["laser_rms_px"] < 1.3
    # OpenCV's sheet: the same laser pixels and plane fit, a camera from worse corners: within a few sigma
    assert abs(cv["distance_mm"] - two["distance_mm"]) < 4 * two["distance_sigma_mm"]
    assert abs(cv["normal_deg"] - two["normal_deg"]) < 4 * two["normal_sigma_deg"]
    assert det["corners tiltcal"] < 0.5 * det["corners sb"]
    assert "| tiltcal joint |" in bench_laser_images.report(res)
