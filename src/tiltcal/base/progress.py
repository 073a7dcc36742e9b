"""Progress bars of long work, on stderr (tqdm): shown on a terminal, silent otherwise or when asked."""

from __future__ import annotations

import sys


class Progress:
    """A one-line progress bar of ``total`` steps on ``stream`` (stderr).

    ``enabled=None`` shows it only when the stream is a terminal (never in a pipe, a log or CI);
    ``False`` (the CLI's ``--quiet``) never, ``True`` always.
    """

    def __init__(self, total: int, label: str, stream=None, enabled: bool | None = None):
        stream = stream or sys.stderr
        shown = stream is not None and (stream.isatty() if enabled is None else enabled)  # None: stderr closed
        from tqdm import tqdm  # deferred: start-up time (a calibration from a CSV shows no bar)

        class Bar(tqdm):
            monitor_interval = 0  # no monitor thread: a process with one thread can fork (report's figures)

        self._bar = Bar(total=total, desc=label, file=stream, disable=not shown, leave=True, dynamic_ncols=True)

    def advance(self, n: int = 1) -> None:
        self._bar.update(n)
        if self._bar.total is not None and self._bar.n >= self._bar.total:
            self._bar.close()

    def stop(self) -> None:
        """End the bar's line (also a run that failed early), so that a message after it has its own line."""
        self._bar.close()
