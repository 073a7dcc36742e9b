"""File formats: the points CSV (input) and atomic file writing (output).

Points CSV: a header naming the six columns ``view,X,Y,Z,u,v`` (in any order, nothing else),
then one row per point. ``view`` is any label (text or number): rows with the same label share one
camera pose, numbered in the order of first appearance. ``X, Y, Z`` are world mm, ``u, v`` pixels
(SPEC.md section 2). Blank lines and lines starting with ``#`` are skipped.
"""

from __future__ import annotations

import csv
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
            labels: dict[str, int] = {}
            view_idx: list[int] = []
            values: list[tuple[float, ...]] = []
            for row in rows:
                line = rows.line_num + 1
                if len(row) != 6:
                    raise InputError(f"{p}: row {len(values) + 1} (line {line}) has {len(row)} fields, expected 6")
                label = row[col[0]].strip()
                if not label:
                    raise InputError(f"{p}: row {len(values) + 1} has an empty view label")
                try:
                    nums = tuple(float(row[c]) for c in col[1:])
                except ValueError:
                    bad = next(row[c] for c in col[1:] if not _is_float(row[c]))
                    raise InputError(f"{p}: row {len(values) + 1}: {bad.strip()!r} is not a number") from None
                if not all(np.isfinite(nums)):
                    raise InputError(f"{p}: row {len(values) + 1}: NaN or infinite value")
                view_idx.append(labels.setdefault(label, len(labels)))
                values.append(nums)
        except UnicodeDecodeError:
            raise InputError(f"{p}: not a UTF-8 text file") from None
        except csv.Error as exc:
            raise InputError(f"{p}: malformed CSV: {exc}") from None
    if not values:
        raise InputError(f"{p}: no data rows after the header")
    arr = np.array(values, float)
    if np.all(arr == arr[0]):
        raise InputError(f"{p}: all points are identical")
    return PointSet(
        tuple(labels), np.array(view_idx, int), np.ascontiguousarray(arr[:, :3]), np.ascontiguousarray(arr[:, 3:])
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
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent if str(p.parent) else ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    write_atomic(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")
