"""File formats: the points CSV and the CSV manifests (atomic writing is :mod:`tiltcal.atomic`).

Points CSV: comma-separated, UTF-8 (a byte-order mark, as Excel writes, is accepted). A header
names the six columns ``view,X,Y,Z,u,v``, each exactly once and in any order; other columns are
ignored (their values are never read), then one row per point with as many fields as the header.
``view`` is any label (text or number): rows with the same label share one camera pose, numbered in
the order of first appearance. ``X, Y, Z`` are world mm, ``u, v`` pixels (docs/model.md section 2).
Blank lines and lines whose first character is ``#`` are skipped. A header separated by ``;`` or
tabs is refused with a hint (such a file is not misread as one column).
"""

from __future__ import annotations

import csv
import io
import itertools
import operator
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import write_text

__all__ = [
    "InputError",
    "PointSet",
    "read_points_csv",
    "write_points_csv",
    "rows_to_csv",
    "rows_to_markdown",
    "label_indices",
    "read_manifest_rows",
    "make_output_dir",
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

    The header must name each of ``view,X,Y,Z,u,v`` exactly once, in any order; further columns
    are allowed and ignored (a duplicated name among the six is an error naming it), and every data
    row must have as many fields as the header. A UTF-8 byte-order mark is skipped. A header
    separated by ``;`` or tabs is refused with a one-line hint to save the file with commas.

    The file is parsed in chunks of ``CHUNK_ROWS`` rows straight into arrays, so a large file is
    never held as text and as numbers at once (a 1,000,000-row file peaks near the size of its
    arrays; ``benchmarks/bench_io.py``).

    Parameters
    ----------
    path : str or os.PathLike
        The points CSV.

    Returns
    -------
    PointSet
        The view labels, view indices, world points (mm) and pixels, in file order.
    """
    p = Path(path)
    try:
        fh = open(p, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    numbers, labels = [], []
    with fh:
        try:
            rows = csv.reader(line for line in fh if line[:1] != "#" and not line.isspace())
            header = next(rows, None)
            if header is None:
                raise InputError(f"{p}: empty file (expected the header {','.join(COLUMNS)})")
            col = _header_columns(p, header)
            done = 0
            while chunk := list(itertools.islice(rows, CHUNK_ROWS)):
                arr, lab = _parse_chunk(p, chunk, col, len(header), done)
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
    view, view_ids = label_indices(np.concatenate(labels) if len(labels) > 1 else labels[0])
    if np.all(arr == arr[0]):
        raise InputError(f"{p}: all points are identical")
    return PointSet(view_ids, view, np.ascontiguousarray(arr[:, :3]), np.ascontiguousarray(arr[:, 3:]))


def _header_columns(p: Path, header: list[str]) -> list[int]:
    """Field index of each of ``COLUMNS`` in the header row; other columns are ignored."""
    names = [h.strip() for h in header]
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        text = ",".join(header)
        seps = [(text.count(sep), name) for sep, name in ((";", "';'"), ("\t", "tabs")) if sep in text]
        if seps:
            raise InputError(
                f"{p}: the header is separated by {max(seps)[1]} - tiltcal reads comma-separated files "
                f"({','.join(COLUMNS)}); save it as CSV with commas"
            )
        got, lack = ",".join(names), ",".join(missing)
        raise InputError(f"{p}: header must name the columns {','.join(COLUMNS)}, got {got} (missing {lack})")
    for c in COLUMNS:
        if names.count(c) > 1:
            raise InputError(f"{p}: the column {c!r} appears {names.count(c)} times in the header")
    return [names.index(c) for c in COLUMNS]


def label_indices(labels) -> tuple[np.ndarray, tuple[str, ...]]:
    """View labels (any values, (N,)) to indices ``0..V-1`` in order of first appearance, and the labels.

    Integers already numbered ``0..V-1`` (every number used) keep their numbers.
    """
    v = np.asarray(labels)
    if v.ndim != 1:
        raise ValueError(f"view labels must be a 1-D array, got shape {v.shape}")
    if v.dtype.kind in "iu" and len(v) and v.min() >= 0 and np.all(np.bincount(v) > 0):
        return v.astype(int), tuple(str(i) for i in range(int(v.max()) + 1))
    uniq, first, inverse = np.unique(v, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[inverse.ravel()], tuple(str(u) for u in uniq[order])


def _parse_chunk(p: Path, chunk: list[list[str]], col: list[int], width: int, offset: int):
    """Numbers (n, 5) and stripped labels (n,) of a chunk of rows; errors name the data row.

    ``col`` are the field indices of ``COLUMNS``, ``width`` the header's number of fields (every
    row must have it) and ``offset`` the number of data rows before the chunk.
    """
    lengths = np.fromiter(map(len, chunk), int, len(chunk))
    if np.any(lengths != width):
        i = int(np.flatnonzero(lengths != width)[0])
        raise InputError(f"{p}: data row {offset + i + 1} has {lengths[i]} fields, expected {width}")
    fields = [list(map(operator.itemgetter(c), chunk)) for c in col]  # columns in the order of COLUMNS
    try:
        arr = np.column_stack([np.array(f, dtype=float) for f in fields[1:]])
    except ValueError:
        for i, row in enumerate(chunk):
            bad = [row[c] for c in col[1:] if not _is_float(row[c])]
            if bad:
                raise InputError(f"{p}: data row {offset + i + 1}: {bad[0].strip()!r} is not a number") from None
        raise InputError(f"{p}: data row {offset + 1}...: a value is not a number") from None
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise InputError(f"{p}: data row {offset + int(np.flatnonzero(~finite)[0]) + 1}: NaN or infinite value")
    lab = np.char.strip(np.array(fields[0], dtype=str))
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
    write_text(path, "\n".join(lines) + "\n")


def rows_to_csv(rows: list[dict], columns=None) -> str:
    """CSV text of ``rows`` (dicts) with the header ``columns`` (default: the first row's keys).

    Keys a row lacks are written empty; the one CSV writer of tables (summaries, experiment tables).
    """
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns or rows[0]), restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def rows_to_markdown(rows: list[dict]) -> str:
    """A Markdown table of ``rows`` (dicts with the same keys); floats to 4 significant digits."""
    keys = list(rows[0])
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    return "\n".join(lines + ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows])


def read_manifest_rows(path, columns: tuple[str, ...]) -> list[dict[str, str]]:
    """Rows of a CSV manifest whose header names exactly ``columns`` (any order), values stripped.

    The file is UTF-8; a byte-order mark (as Excel writes) is skipped.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else "not a UTF-8 text file"
        raise InputError(f"{p}: cannot read the manifest: {reason}") from None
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
