"""Run every benchmark and write benchmarks/RESULTS.md (``make bench``)."""

import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

import bench_accuracy  # noqa: E402
import bench_cod  # noqa: E402
import bench_coverage  # noqa: E402
import bench_experiments  # noqa: E402
import bench_images  # noqa: E402
import bench_io  # noqa: E402
import bench_laser  # noqa: E402
import bench_models  # noqa: E402
import bench_outliers  # noqa: E402
import bench_rig  # noqa: E402
import bench_selection  # noqa: E402
import bench_sigma  # noqa: E402
import bench_speed  # noqa: E402
import bench_trust  # noqa: E402


def main():
    parts = [
        f"# Benchmark results\n\n{time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}; `make bench`.\n"
    ]
    parts.append("## Accuracy against the Cramér-Rao bound\n\n" + bench_accuracy.report(bench_accuracy.main()))
    parts.append("## Are the sigmas true?\n\n" + bench_sigma.report(bench_sigma.main(300)))
    parts.append("## Coverage over a panel of truths\n\n" + bench_coverage.report(bench_coverage.main(50)))
    parts.append("## Trust: good captures refused, wrong answers let through\n\n"
                 + bench_trust.report(bench_trust.main(20, rendered_seeds=5)))
    speed = bench_speed.main()
    bench_speed.plot(speed, HERE.parent / "docs" / "figures" / "speed.png")
    parts.append("## Speed against OpenCV\n\n" + bench_speed.report(speed))
    parts.append("## Centre-of-distortion search\n\n" + bench_cod.report(bench_cod.main()))
    parts.append("## From rendered images: corners, calibration, sigmas\n\n" + bench_images.report(bench_images.main()))
    parts.append("## Hypothesis selection\n\n" + bench_selection.report(bench_selection.main()))
    outliers = bench_outliers.main()
    bench_outliers.plot(outliers, HERE.parent / "docs" / "figures" / "outliers.png")
    parts.append("## Gross outliers against OpenCV\n\n" + bench_outliers.report(outliers))
    models = bench_models.main()
    bench_models.plot(models, HERE.parent / "docs" / "figures" / "models.png")
    parts.append("## Lens models\n\n" + bench_models.report(models))
    parts.append("## Reading a 1,000,000-row CSV\n\n" + bench_io.report(bench_io.main()))
    parts.append("## Experiments and fleets (1 and 2 workers)\n\n" + bench_experiments.report(bench_experiments.main()))
    parts.append("## Laser triangulation against OpenCV\n\n" + bench_laser.report(bench_laser.run(range(1000))))
    parts.append("## A stereo PIV rig against OpenCV\n\n" + bench_rig.report(bench_rig.run(50)))
    text = "\n\n".join(parts) + "\n"
    (HERE / "RESULTS.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
