"""Atomic file writing: every output file of tiltcal is written here and nowhere else.

A file is written to a temporary file beside its destination and renamed over it, so a reader (or
a kill, or a full disk) never sees half a file, and the temporary file is removed on every error.
The result gets the mode ``open()`` would give a new file (``0666`` less the umask).
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["atomic_path", "write_text", "write_json", "write_with", "finite_or_null", "file_mode"]


def file_mode() -> int:
    """``0666`` less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """A temporary path beside ``path`` (same suffix) that becomes ``path`` when the block succeeds.

    The block writes the temporary file by name (``cv2.imwrite``, ``savefig``, ``cv2.FileStorage``...).
    On any exception, ``KeyboardInterrupt`` included, the temporary file is removed and ``path`` is
    untouched. Raises ``FileNotFoundError`` naming ``path`` when its folder does not exist.
    """
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(errno.ENOENT, "the output folder does not exist", str(p))
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=f".tmp{p.suffix}", dir=folder)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(p)) from None
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, file_mode())  # mkstemp makes 0600; a result is as readable as any other file
        os.replace(tmp, p)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        # name the destination, never the temporary file, in the message the user sees
        raise OSError(exc.errno, exc.strerror or str(exc), str(p)) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_with(path: str | os.PathLike, writer: Callable[[str], object]) -> None:
    """``writer(tmp)`` writes the file by name; the result replaces ``path`` atomically."""
    with atomic_path(path) as tmp:
        writer(tmp)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)


def finite_or_null(obj):
    """``obj`` with every non-finite float replaced by None (JSON ``null``): JSON has no NaN."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_null(v) for v in obj]
    return obj


def write_json(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as indented JSON, atomically; NaN and infinities become ``null`` (strict JSON)."""
    write_text(path, json.dumps(finite_or_null(obj), indent=2, allow_nan=False) + "\n")
