"""BLAS threads: the small linear algebra of a calibration runs on one thread.

A calibration's linear algebra is thousands of tiny products and solves (6 x 6 pose blocks, 13 x 13
chunk products): a BLAS thread pool only adds its start-up and synchronisation to each (measured at
200 planar views: 0.22 s with OpenBLAS's two threads, 0.12 s with one). :func:`single_threaded_blas`
limits every loaded BLAS (NumPy's and OpenCV's OpenBLAS) to one thread for the duration of a
calibration, with ``threadpoolctl``; the cores stay for the work that scales (``batch`` and the
experiments run calibrations in parallel). The limit is process-wide while it lasts.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["single_threaded_blas"]


@functools.cache
def _controller(with_opencv: bool):
    """The BLAS libraries loaded in this process, found once per state of OpenCV (a search takes 0.5 ms).

    OpenCV is not imported for it (30 ms): a calibration that never calls OpenCV need not limit its BLAS.
    """
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run the block with one BLAS thread, then restore the previous limits."""
    with _controller("cv2" in sys.modules).limit(limits=1, user_api="blas"):
        yield
