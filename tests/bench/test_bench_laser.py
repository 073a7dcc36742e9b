"""A miniature run of benchmarks/bench_laser.py: three seeds, the methods' figures consistent with each other."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))

import bench_laser  # noqa: E402


def test_laser_benchmark_compares_the_methods():
    res = bench_laser.run(range(3))
    assert res["seeds"] == 3 and not res["failed"]
    rows = res["rows"]
    two, joint, cv, floor = (rows[m] for m in bench_laser.METHODS)
    # the same camera model and the same plane fit: OpenCV's sheet is tiltcal's two-step one
    assert abs(cv["normal_deg"] - two["normal_deg"]) < 0.01 * two["normal_sigma_deg"]
    assert abs(cv["distance_mm"] - two["distance_mm"]) < 0.01 * two["distance_sigma_mm"]
    assert cv["undistort_px"] < bench_laser.UNDISTORT_TOL_PX
    # the calibration dominates the profile: the noise floor is far below every calibrated camera
    assert floor["profile_um"] < 0.2 * min(two["profile_um"], joint["profile_um"], cv["profile_um"])
    assert floor["profile_um"] < 1.2 * floor["profile_sigma_um"]
    assert joint["profile_um"] < cv["profile_um"]
    for m in ("tiltcal two-step", "tiltcal joint"):
        assert 0.3 < rows[m]["normal_ratio"] < 3 and 0.3 < rows[m]["distance_ratio"] < 3 and 0.2 < rows[m]["chi2"] < 15
        assert 0.5 < rows[m]["profile_sigma_um"] / rows[m]["profile_um"] < 2
    assert rows["CRB joint"]["profile_sigma_um"] < rows["CRB two-step"]["profile_sigma_um"]
    assert cv["normal_ratio"] > 5  # the plane fit's scatter alone is no sigma for the sheet
    assert "| tiltcal joint |" in bench_laser.report(res)
