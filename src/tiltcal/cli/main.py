"""Command-line interface: parses arguments and calls the library; nothing else.

Every failure the user can cause prints one line ``tiltcal: error: ...`` on stderr and exits 2;
Ctrl-C and SIGTERM print one line and exit 130 and 143 (:func:`main`).
"""

from __future__ import annotations

import signal
import sys
import warnings
from importlib import import_module
from typing import NoReturn

from tiltcal import __version__
from tiltcal.base.errors import CalibrationError, ClusterError, InputError, one_line
from tiltcal.cli.signals import Terminated, drop_stdout, exit_process, named_streams, signals_raise, stopped

# each command's module, imported when it runs: a command loads only the libraries it uses
COMMANDS = {
    "calibrate": ("calibrate", "calibrate_command"),
    "demo": ("calibrate", "demo_command"),
    "simulate": ("simulate", "simulate_command"),
    "experiment": ("fleet", "experiment_command"),
    "batch": ("fleet", "batch_command"),
    "detect": ("images", "detect_command"),
    "export": ("files", "export_command"),
    "undistort": ("images", "undistort_command"),
    "report": ("files", "report_command"),
    "import-opencv": ("files", "import_opencv_command"),
    "compare": ("files", "compare_command"),
    "laser": ("laser", "laser_command"),
    "rig": ("rig", "rig_command"),
}


def _run(argv: list[str] | None) -> int:
    # deferred: start-up time (``tiltcal --version`` imports no NumPy; the parser's choices do)
    import numpy as np

    from tiltcal.base.atomic import os_error_text
    from tiltcal.cli.parser import EXIT_USAGE, build_parser

    args = build_parser().parse_args(argv)  # --version and --help end here

    module, name = COMMANDS[args.command]
    command = getattr(import_module(f"tiltcal.cli.{module}"), name)
    try:
        # numeric warnings of degenerate data are not for the user's terminal: errors are reported
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            return command(args)
    except (InputError, CalibrationError, ClusterError) as exc:
        print(f"tiltcal: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"tiltcal: error: {one_line(os_error_text(exc))}", file=sys.stderr)
        return EXIT_USAGE
    except np.linalg.LinAlgError as exc:
        print(f"tiltcal: error: the data is degenerate ({one_line(exc)})", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:  # what a number of views the solver cannot hold asks for (issue 10 makes it linear)
        print("tiltcal: error: out of memory: the input is too large for this machine", file=sys.stderr)
        return EXIT_USAGE


def entry() -> NoReturn:
    """The ``tiltcal`` command and ``python -m tiltcal``: :func:`main`, then the process ends with its code
    (:func:`~tiltcal.cli.signals.exit_process`)."""
    exit_process(main(exiting=True))


def main(argv: list[str] | None = None, exiting: bool = False) -> int:
    """Run one command; its exit code.

    0 success, 1 some items failed (batch, undistort), 2 an error (one line on stderr), 128 + N
    when stopped by signal N: 130 for Ctrl-C (SIGINT), 143 for SIGTERM, 129 for SIGHUP, after one
    line on stderr. Errors and signals unwind the command, so its temporary files are removed and
    an output folder it created and left empty is removed again (:mod:`tiltcal.base.atomic`). ``exiting``: the
    process ends with the code (:func:`entry`), so once stopped the stop signals stay ignored.
    """
    with named_streams():  # a closed pipe only stops the printing (`tiltcal --version | true`, `2>&1 | head`)
        try:
            code = _stopped_or_run(argv, exiting)
            if exiting and code >= 128:  # stopped: what stdout still buffers is dropped, not waited for (a full pipe)
                drop_stdout()
            return code
        except _OutputFailed as failed:  # standard output itself failed (`> /dev/full`): said once, exit 2
            if failed.code == 0:
                from tiltcal.base.atomic import os_error_text  # deferred: start-up time (`tiltcal --version`)

                print(f"tiltcal: error: {one_line(os_error_text(failed.error))}", file=sys.stderr)
            return failed.code or 2


class _OutputFailed(Exception):
    """Standard output could not take what the command printed (``error``), after the command ended with ``code``."""

    def __init__(self, error: OSError, code: int):
        super().__init__(error)
        self.error, self.code = error, code


def _stopped_or_run(argv: list[str] | None, exiting: bool) -> int:
    try:
        with signals_raise(exiting):  # the final flush too: a blocked pipe's reader may be stopped while it waits
            code = 0
            try:
                if (sys.argv[1:] if argv is None else argv) == ["--version"]:  # no parser: its choices import NumPy
                    try:
                        print(f"tiltcal {__version__}")
                    except OSError:  # the stream keeps it: _flush says it
                        pass
                else:
                    code = _run(argv)
            except SystemExit as exc:  # argparse: --help (0) or a usage error (2), printed but not yet flushed
                code = exc.code if isinstance(exc.code, int) else 2
                _flush(code)
                raise
            _flush(code)
            return code
    except KeyboardInterrupt:
        return stopped(signal.SIGINT)
    except Terminated as exc:
        return stopped(exc.signum)


def _flush(code: int) -> None:
    """What stdout still buffers, written before the code says it was: :class:`_OutputFailed` if it cannot be, or
    if a write failed before (argparse's help swallows its write errors)."""
    try:
        print(end="", flush=True)
    except OSError as exc:
        raise _OutputFailed(exc, code) from None
    failed = getattr(sys.stdout, "failed", None)
    if failed is not None:
        raise _OutputFailed(failed, code)
