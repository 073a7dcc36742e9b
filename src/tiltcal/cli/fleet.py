"""``tiltcal batch`` and ``tiltcal experiment``: many cameras, many trials."""

from __future__ import annotations

import sys
from pathlib import Path

from tiltcal.base.atomic import check_outputs, output_files, write_text
from tiltcal.base.errors import InputError
from tiltcal.base.files import rows_to_csv, rows_to_markdown
from tiltcal.base.parallel import require_cluster
from tiltcal.cli.parser import EXIT_USAGE, calibration_options, progress_of
from tiltcal.fleet.batch import plan_batch, run_batch
from tiltcal.report import figures
from tiltcal.sim import experiments as ex

_EXPERIMENT_FILES = {
    "noise-sweep": ("noise_sweep.csv", "noise_sweep.png"),
    "rac-vs-grac": ("table.md", "table.csv"),
    "cod": ("cod.png", "cod_comparison.csv", "cod_comparison.md"),
}


def experiment_command(args) -> int:
    names = _EXPERIMENT_FILES[args.experiment]
    data = args.experiment == "rac-vs-grac" and args.data is not None
    inputs = sorted((Path(args.data) / "zhang_msr").rglob("*")) if data else []
    check_outputs([Path(args.output) / n for n in names], inputs, folders="created")
    if getattr(args, "workers", None) or getattr(args, "scheduler", None):
        require_cluster()
    if args.experiment == "noise-sweep":
        try:
            levels = ex.parse_levels(args.levels)
        except ValueError as exc:
            raise InputError(str(exc)) from None
    # the folder exists during the run (it cannot be made: an error now, not after the run) and
    # the files appear together at its end: an interrupted run leaves the folder as it was
    with output_files(args.output, names) as stage:
        if args.experiment == "noise-sweep":
            rows = ex.noise_sweep(levels, args.trials, args.seed, args.workers, args.scheduler, progress_of(args))
            write_text(stage / "noise_sweep.csv", rows_to_csv(rows))
            figures.plot_noise_sweep(rows, stage / "noise_sweep.png")
            summary = f"wrote {Path(args.output) / 'noise_sweep.csv'} and noise_sweep.png: "
            summary += f"{len(levels)} levels x {args.trials} trials"
        elif args.experiment == "rac-vs-grac":
            summary, csv_text = ex.table1_report(args.data, args.seed)
            write_text(stage / "table.md", summary)
            write_text(stage / "table.csv", csv_text)
        else:
            study = ex.cod_study(
                trials=args.trials,
                seed=args.seed,
                workers=args.workers,
                scheduler=args.scheduler,
                progress=progress_of(args),
            )
            figures.plot_cod_study(study, stage / "cod.png")
            write_text(stage / "cod_comparison.csv", rows_to_csv(study["comparison"]))
            md = rows_to_markdown(study["comparison"])
            write_text(stage / "cod_comparison.md", md + "\n")
            summary = f"{md}\nwrote {Path(args.output) / 'cod.png'}"
    print(summary)
    return 0


def batch_command(args) -> int:
    if not args.inputs and not args.manifest:
        raise InputError("no input files (give CSV files or --manifest)")
    if args.workers or args.scheduler:
        require_cluster()
    cams = plan_batch(args.inputs, args.pixel_size, args.image_size, args.manifest)
    manifest = [args.manifest] if args.manifest else []
    rows = run_batch(
        cams, args.output, calibration_options(args), args.workers, args.scheduler, progress_of(args), inputs=manifest
    )
    ok = sum(r["status"] == "ok" for r in rows)
    for r in rows:
        if r["status"] == "error":
            where = "" if r["error"].startswith(r["file"]) else f"{r['file']}: "
            print(f"tiltcal: {where}{r['error']}", file=sys.stderr)
    unfinished = [r for r in rows if r["status"] == "unfinished"]
    if unfinished:  # the cluster failed: one line for all its cameras (their rows hold the reason)
        reason = unfinished[0]["error"]
        print(f"tiltcal: error: {len(unfinished)} of {len(rows)} cameras unfinished: {reason}", file=sys.stderr)
    print(f"{ok} of {len(rows)} cameras calibrated; wrote {args.output}/summary.csv")
    return EXIT_USAGE if unfinished else 0 if ok == len(rows) else 1
