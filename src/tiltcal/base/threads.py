"""BLAS threads: the small linear algebra of a calibration runs on one thread.

A calibration's linear algebra is thousands of tiny products and solves (6 x 6 pose blocks, 13 x 13
chunk products): a BLAS thread pool only adds its start-up and synchronisation to each (measured at
200 planar views: 0.22 s with OpenBLAS's two threads, 0.12 s with one). :func:`single_threaded_blas`
limits every loaded BLAS (NumPy's and OpenCV's OpenBLAS) to one thread for the duration of a
calibration, with ``threadpoolctl``; the cores stay for the work that scales (``batch`` and the
experiments run calibrations in parallel). The limit is process-wide: concurrent calibrations share
it, and the previous limits return when the last one ends.
"""

from __future__ import annotations

import functools
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["single_threaded_blas"]


@functools.cache
def _controller(with_opencv: bool):
    """The BLAS libraries loaded in this process, found once per state of OpenCV (a search takes 0.5 ms).

    OpenCV is not imported for it (30 ms): a calibration that never calls OpenCV need not limit its BLAS.
    """
    from threadpoolctl import ThreadpoolController  # deferred: start-up time

    return ThreadpoolController()


_LOCK = threading.Lock()
_ACTIVE: list = []  # [count of blocks running, the limiter of the first]: one process-wide BLAS setting


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run the block with one BLAS thread; the limits before the first of any concurrent blocks come back
    when the last one ends (calibrations in several threads share the process's BLAS setting)."""
    with _LOCK:
        if not _ACTIVE:
            limiter = _controller("cv2" in sys.modules).limit(limits=1, user_api="blas")
            _ACTIVE[:] = [0, limiter]
        _ACTIVE[0] += 1
    try:
        yield
    finally:
        with _LOCK:
            _ACTIVE[0] -= 1
            if not _ACTIVE[0]:
                _ACTIVE.pop().restore_original_limits()
                _ACTIVE.clear()
