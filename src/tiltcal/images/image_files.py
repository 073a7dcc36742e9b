"""Image files: sizes from their headers, reading and writing without a word from the codecs on stderr.

libpng and libjpeg print their warnings (``libpng warning: iCCP: ...``, ``Premature end of JPEG
file``) straight to the process's standard error, past OpenCV's logging: :func:`read_image` mutes
both, so a bad image is reported once, by tiltcal.
"""

from __future__ import annotations

import errno
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from tiltcal.base.atomic import write_with

__all__ = ["header_size", "read_image", "write_image", "quiet_cv2", "muted_stderr"]


def _png_size(head: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG's IHDR chunk (the 24 bytes after the signature), or None."""
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_size(fh) -> tuple[int, int] | None:
    """``(width, height)`` from a JPEG's frame header (SOFn), skipping the segments before it, or None."""
    if fh.read(2) != b"\xff\xd8":
        return None
    for _ in range(1000):  # a real file has a few dozen segments before its frame header
        if fh.read(1) != b"\xff":
            return None
        kind = fh.read(1)
        for _ in range(16):  # fill bytes may precede a marker
            if kind != b"\xff":
                break
            kind = fh.read(1)
        if not kind or kind[0] in (0xDA, 0xFF):  # the end, the start of scan, or too many fill bytes
            return None
        if kind[0] == 0x01 or 0xD0 <= kind[0] <= 0xD7:  # markers without a segment
            continue
        length = int.from_bytes(fh.read(2), "big")
        if kind[0] in _JPEG_SOF:
            body = fh.read(5)
            h, w = int.from_bytes(body[1:3], "big"), int.from_bytes(body[3:5], "big")
            return (w, h) if len(body) == 5 and w and h else None
        if length < 2:
            return None
        fh.seek(length - 2, os.SEEK_CUR)
    return None


def header_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """An image's ``(width, height)`` from its file header, without decoding it: PNG and JPEG, else None.

    JPEG's stored size: an EXIF orientation may swap the two when OpenCV decodes it.
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
            if head[:2] != b"\xff\xd8":
                return _png_size(head)
            fh.seek(0)
            return _jpeg_size(fh)
    except OSError:
        return None


def quiet_cv2():
    """OpenCV with its own log lines off (a bad image is reported once, by tiltcal)."""
    import cv2  # deferred: start-up time

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    return cv2


@contextmanager
def muted_stderr() -> Iterator[None]:
    """File descriptor 2 on the null device for the block (``sys.stderr`` is flushed first).

    For the image codecs only: libpng and libjpeg print their warnings straight to it. It is the
    process's descriptor, so whatever another thread writes to it meanwhile is lost as well;
    tiltcal reads and writes images from one thread. Without a descriptor 2 nothing is muted.
    """
    print(end="", file=sys.stderr, flush=True)  # (stderr is None when closed at start)
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def read_image(path: str | os.PathLike, unchanged: bool = False) -> np.ndarray | None:
    """``cv2.imread`` without a word on stderr: 8-bit grey, or with ``unchanged`` as stored; None if unreadable."""
    cv2 = quiet_cv2()
    with muted_stderr():
        return cv2.imread(str(path), cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_GRAYSCALE)



def write_image(path, image: np.ndarray) -> None:
    """Write an image atomically; the format follows ``path``'s extension (``cv2.imwrite``).

    Nothing reaches stderr but tiltcal's own messages (OpenCV's log and libpng's warnings are muted).

    Raises
    ------
    OSError
        Naming ``path``: it has no extension, OpenCV writes no images of that extension, or the
        writer failed (a depth or channel count the format does not hold, a full disk...).
    """
    cv2 = quiet_cv2()
    suffix = Path(path).suffix
    if not suffix:
        raise OSError(errno.EINVAL, "an image file name needs an extension (.png, .jpg, ...)", str(path))
    if not cv2.haveImageWriter(f"image{suffix}"):
        raise OSError(errno.EINVAL, f"OpenCV writes no {suffix} images", str(path))

    def write(tmp: str) -> None:
        try:
            with muted_stderr():
                ok = cv2.imwrite(tmp, image)
        except cv2.error:
            ok = False
        if not ok:
            raise OSError(errno.EIO, "cannot write the image")

    write_with(path, write)

