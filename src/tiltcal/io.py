"""File formats: the points CSV (input) and atomic file writing (output).

Points CSV: a header naming the six columns ``view,X,Y,Z,u,v`` (in any order, nothing else),
then one row per point. ``view`` is any label (text or number): rows with the same label share one
camera pose, numbered in the order of first appearance. ``X, Y, Z`` are world mm, ``u, v`` pixels
(SPEC.md section 2). Blank lines and lines whose first character is ``#`` are skipped.
"""

from __future__ import annotations

import csv
import errno
import itertools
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


def one_line(message: str) -> str:
    """The message with control characters escaped: a reason is always one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(message))


class InputError(ValueError):
    """Bad input, with a one-line reason fit for the user (user text in it is escaped)."""

    def __init__(self, message: str):
        super().__init__(one_line(message))


@dataclass(frozen=True)
class PointSet:
    """Points read from a CSV: ``view`` indexes ``view_ids`` (order of first appearance)."""

    view_ids: tuple[str, ...]
    view: np.ndarray
    points_w: np.ndarray
    pixels: np.ndarray


CHUNK_ROWS = 65_536


def read_points_csv(path: str | os.PathLike) -> PointSet:
    """Read and validate a points CSV. Raises :class:`InputError` with the file and the data row.

    The file is parsed in chunks of ``CHUNK_ROWS`` rows straight into arrays, so a large file is
    never held as text and as numbers at once (a 1,000,000-row file peaks near the size of its
    arrays; ``benchmarks/bench_io.py``).
    """
    p = Path(path)
    try:
        fh = open(p, newline="", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    numbers, labels = [], []
    with fh:
        try:
            rows = csv.reader(line for line in fh if line[:1] != "#" and not line.isspace())
            header = next(rows, None)
            if header is None:
                raise InputError(f"{p}: empty file (expected the header {','.join(COLUMNS)})")
            names = [h.strip() for h in header]
            if sorted(names) != sorted(COLUMNS):
                raise InputError(f"{p}: header must name the columns {','.join(COLUMNS)}, got {','.join(names)}")
            col = [names.index(c) for c in COLUMNS]
            done = 0
            while chunk := list(itertools.islice(rows, CHUNK_ROWS)):
                arr, lab = _parse_chunk(p, chunk, col, done)
                numbers.append(arr)
                labels.append(lab)
                done += len(chunk)
        except UnicodeDecodeError:
            raise InputError(f"{p}: not a UTF-8 text file") from None
        except csv.Error as exc:
            raise InputError(f"{p}: malformed CSV: {exc}") from None
    if not numbers:
        raise InputError(f"{p}: no data rows after the header")
    arr = np.concatenate(numbers) if len(numbers) > 1 else numbers[0]
    labels_raw = np.concatenate(labels) if len(labels) > 1 else labels[0]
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


def _parse_chunk(p: Path, chunk: list[list[str]], col: list[int], offset: int):
    """Numbers (n, 5) and stripped labels (n,) of a chunk of rows; errors name the data row."""
    lengths = np.fromiter(map(len, chunk), int, len(chunk))
    if np.any(lengths != 6):
        i = int(np.flatnonzero(lengths != 6)[0])
        raise InputError(f"{p}: data row {offset + i + 1} has {lengths[i]} fields, expected 6")
    fields = list(zip(*chunk))
    try:
        arr = np.column_stack([np.array(fields[c], dtype=float) for c in col[1:]])
    except ValueError:
        for i, row in enumerate(chunk):
            bad = [row[c] for c in col[1:] if not _is_float(row[c])]
            if bad:
                raise InputError(f"{p}: data row {offset + i + 1}: {bad[0].strip()!r} is not a number") from None
        raise InputError(f"{p}: data row {offset + 1}...: a value is not a number") from None
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise InputError(f"{p}: data row {offset + int(np.flatnonzero(~finite)[0]) + 1}: NaN or infinite value")
    lab = np.char.strip(np.array(fields[col[0]], dtype=str))
    if np.any(lab == ""):
        raise InputError(f"{p}: data row {offset + int(np.flatnonzero(lab == '')[0]) + 1} has an empty view label")
    return arr, lab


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


def read_manifest_rows(path, columns: tuple[str, ...]) -> list[dict[str, str]]:
    """Rows of a CSV manifest whose header names exactly ``columns`` (any order), values stripped."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read the manifest: {exc}") from None
    reader = csv.DictReader(text.splitlines())
    if reader.fieldnames is None or sorted(h.strip() for h in reader.fieldnames) != sorted(columns):
        raise InputError(f"{p}: the manifest header must be {','.join(columns)}")
    try:
        return [{k.strip(): (v or "").strip() for k, v in row.items() if k} for row in reader]
    except csv.Error as exc:
        raise InputError(f"{p}: malformed manifest: {exc}") from None


def make_output_dir(path) -> Path:
    """Create an output folder (and its parents); a one-line :class:`InputError` if it cannot be."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the output folder: {exc.strerror or exc}") from None
    return out


def file_mode() -> int:
    """``0666`` less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def finite_or_null(obj):
    """``obj`` with every non-finite float replaced by None (JSON ``null``): JSON has no NaN."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_null(v) for v in obj]
    return obj


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as JSON, atomically; NaN and infinities become ``null`` (strict JSON)."""
    write_atomic(path, json.dumps(finite_or_null(obj), indent=2, allow_nan=False) + "\n")
