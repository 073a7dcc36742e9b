"""File formats: the points CSV (input) and atomic file writing (output).

Points CSV: a header naming the six columns ``view,X,Y,Z,u,v`` (in any order, nothing else),
then one row per point. ``view`` is any label (text or number): rows with the same label share one
camera pose, numbered in the order of first appearance. ``X, Y, Z`` are world mm, ``u, v`` pixels
(SPEC.md section 2). Blank lines and lines starting with ``#`` are skipped.
"""

from __future__ import annotations

import csv
import errno
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "InputError",
    "PointSet",
    "read_points_csv",
    "write_points_csv",
    "write_atomic",
    "write_json_atomic",
    "COLUMNS",
]

COLUMNS = ("view", "X", "Y", "Z", "u", "v")


class InputError(ValueError):
    """Bad input, with a one-line reason fit for the user."""


@dataclass(frozen=True)
class PointSet:
    """Points read from a CSV: ``view`` indexes ``view_ids`` (order of first appearance)."""

    view_ids: tuple[str, ...]
    view: np.ndarray
    points_w: np.ndarray
    pixels: np.ndarray


def read_points_csv(path: str | os.PathLike) -> PointSet:
    """Read and validate a points CSV. Raises :class:`InputError` with the file and line."""
    p = Path(path)
    try:
        fh = open(p, newline="", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    with fh:
        try:
            rows = csv.reader(line for line in fh if line.strip() and not line.lstrip().startswith("#"))
            header = next(rows, None)
            if header is None:
                raise InputError(f"{p}: empty file (expected the header {','.join(COLUMNS)})")
            names = [h.strip() for h in header]
            if sorted(names) != sorted(COLUMNS):
                raise InputError(f"{p}: header must name the columns {','.join(COLUMNS)}, got {','.join(names)}")
            col = [names.index(c) for c in COLUMNS]
            table = list(rows)
        except UnicodeDecodeError:
            raise InputError(f"{p}: not a UTF-8 text file") from None
        except csv.Error as exc:
            raise InputError(f"{p}: malformed CSV: {exc}") from None
    if not table:
        raise InputError(f"{p}: no data rows after the header")
    lengths = np.fromiter(map(len, table), int, len(table))
    if np.any(lengths != 6):
        i = int(np.flatnonzero(lengths != 6)[0])
        raise InputError(f"{p}: data row {i + 1} has {lengths[i]} fields, expected 6")
    fields = list(zip(*table))
    try:
        arr = np.column_stack([np.array(fields[c], dtype=float) for c in col[1:]])
    except ValueError:
        for i, row in enumerate(table):
            bad = [row[c] for c in col[1:] if not _is_float(row[c])]
            if bad:
                raise InputError(f"{p}: data row {i + 1}: {bad[0].strip()!r} is not a number") from None
        raise
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise InputError(f"{p}: data row {int(np.flatnonzero(~finite)[0]) + 1}: NaN or infinite value")
    labels_raw = np.char.strip(np.array(fields[col[0]], dtype=str))
    if np.any(labels_raw == ""):
        raise InputError(f"{p}: data row {int(np.flatnonzero(labels_raw == '')[0]) + 1} has an empty view label")
    uniq, first, inverse = np.unique(labels_raw, return_index=True, return_inverse=True)
    order = np.argsort(first)  # views numbered in the order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    if np.all(arr == arr[0]):
        raise InputError(f"{p}: all points are identical")
    return PointSet(
        tuple(str(u) for u in uniq[order]),
        rank[inverse.ravel()],
        np.ascontiguousarray(arr[:, :3]),
        np.ascontiguousarray(arr[:, 3:]),
    )


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_points_csv(path: str | os.PathLike, view_ids, view, points_w, pixels) -> None:
    """Write a points CSV (atomically) in the format :func:`read_points_csv` reads."""
    lines = [",".join(COLUMNS)]
    for v, pw, px in zip(view, np.asarray(points_w), np.asarray(pixels)):
        lines.append(f"{view_ids[v]},{pw[0]:.10g},{pw[1]:.10g},{pw[2]:.10g},{px[0]:.12g},{px[1]:.12g}")
    write_atomic(path, "\n".join(lines) + "\n")


def write_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it over ``path``."""
    p = Path(path)
    if not p.parent.is_dir():
        raise FileNotFoundError(errno.ENOENT, "the output directory does not exist", str(p))
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent if str(p.parent) else ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, file_mode())  # mkstemp makes 0600; a result file is as readable as any other
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def file_mode() -> int:
    """``0666`` less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    write_atomic(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")
