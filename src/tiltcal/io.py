"""File formats: the points CSV and the CSV manifests (atomic writing is :mod:`tiltcal.atomic`).

Points CSV: comma-separated, UTF-8 (a byte-order mark, as Excel writes, is accepted). A header
names the six columns ``view,X,Y,Z,u,v``, each exactly once and in any order; other columns are
ignored (their values are never read), then one row per point, one line each, with as many fields
as the header (or one more, if it is empty: a trailing comma). ``view`` is any label (text or
number) of at most ``MAX_LABEL_CHARS`` characters: rows with the same label share one camera pose,
numbered in the order of first appearance. ``X, Y, Z`` are world mm, ``u, v`` pixels (docs/model.md
section 2), written as plain decimal numbers (``-12``, ``0.5``, ``1e-3``; spaces around them are
allowed, ``1_0``, ``inf``, ``nan``, ``0x10`` and non-ASCII digits are not). Blank lines and lines
whose first character is ``#`` are skipped. A header separated by ``;`` or tabs is refused with a
hint (such a file is not misread as one column).

Limits, so that any input costs memory in proportion to its data: a line holds at most
``MAX_LINE_CHARS`` characters, its line end included (a quoted field may not run on to the next
line), a view label at most ``MAX_LABEL_CHARS``, and the file is parsed in chunks of at most
``CHUNK_ROWS`` rows and about ``CHUNK_CHARS`` characters; a file has no size limit. A CSV may be a regular
file or a pipe (``<(command)``, ``/dev/stdin`` fed by a pipe), read until its writer closes it; a
folder or a device (``/dev/zero``) is refused before it is opened. A manifest is read whole, at
most ``MAX_MANIFEST_BYTES``.
"""

from __future__ import annotations

import csv
import io
import itertools
import operator
import os
import stat
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TextIO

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
    "read_input_bytes",
    "check_input_file",
    "shorten",
    "make_output_dir",
    "COLUMNS",
    "MAX_LABEL_CHARS",
    "MAX_LINE_CHARS",
]

COLUMNS = ("view", "X", "Y", "Z", "u", "v")


def one_line(message: str) -> str:
    """The message with control characters escaped: a reason is always one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(message))


def shorten(text, limit: int = 40) -> str:
    """``str(text)`` cut to ``limit`` characters and an ellipsis: a user's label or value fit for a message."""
    s = str(text)
    return s if len(s) <= limit else s[:limit] + "…"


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
CHUNK_CHARS = 1 << 22
MAX_LINE_CHARS = 65_536
LINE_BATCH = 64
MAX_LABEL_CHARS = 256
MAX_MANIFEST_BYTES = 16 << 20
# what float() accepts beyond plain decimals is made of other characters: '_', letters, non-ASCII
_NOT_DECIMAL = str.maketrans("", "", "0123456789+-.eE \t")
_FILE_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a pipe"),
    (stat.S_ISSOCK, "a socket"),
)


def check_input_file(path: Path, *, pipes: bool = False) -> None:
    """Refuse, without opening it, a path that is not a regular file (nor, with ``pipes``, a pipe).

    ``os.stat`` never blocks, so a FIFO or a device (``/dev/zero``) is refused before anything reads it.

    Raises
    ------
    InputError
        ``<path>: cannot read: <reason>`` (missing, unreadable, a folder, a device...).
    """
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        raise InputError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if stat.S_ISREG(mode) or (pipes and stat.S_ISFIFO(mode)):
        return
    kind = next((name for test, name in _FILE_KINDS if test(mode)), "a special file")
    raise InputError(f"{path}: cannot read: {kind}, not a file")


def read_input_bytes(path: str | os.PathLike, limit: int, what: str, *, pipes: bool = False) -> bytes:
    """The bytes of an input file of at most ``limit`` bytes (never more are read).

    Parameters
    ----------
    path : str or os.PathLike
        The file; a folder or a device is refused before it is opened (:func:`check_input_file`).
    limit : int
        The largest size accepted, bytes.
    what : str
        What the file should be, for the message (``"a calibration file"``).
    pipes : bool
        Whether a pipe is accepted (read until its writer closes it); otherwise it is refused unopened.

    Returns
    -------
    bytes
        The whole file.

    Raises
    ------
    InputError
        One line naming the file: missing, unreadable, not a file, or larger than ``limit``.
    """
    p = Path(path)
    check_input_file(p, pipes=pipes)
    try:
        with open(p, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise InputError(f"{p}: larger than {limit >> 20} MiB, too large for {what}")
    return data


def read_points_csv(path: str | os.PathLike) -> PointSet:
    """Read and validate a points CSV. Raises :class:`InputError` with the file and the data row.

    The header must name each of ``view,X,Y,Z,u,v`` exactly once, in any order; further columns
    are allowed and ignored (a duplicated name among the six is an error naming it), and every data
    row must have as many fields as the header, or one more that is empty (a trailing comma). A
    UTF-8 byte-order mark is skipped. A header separated by ``;`` or tabs is refused with a
    one-line hint to save the file with commas. Numbers are plain ASCII decimals; a view label has
    at most ``MAX_LABEL_CHARS`` characters; a line at most ``MAX_LINE_CHARS`` (the module docstring).

    The file is parsed in chunks (at most ``CHUNK_ROWS`` rows, about ``CHUNK_CHARS`` characters) straight
    into arrays, the labels as integers, so a large file is never held as text and as numbers at
    once (a 1,000,000-row file peaks near the size of its arrays; ``benchmarks/bench_io.py``), and
    no input, however hostile, costs more than a small multiple of its size.

    Parameters
    ----------
    path : str or os.PathLike
        The points CSV: a regular file or a pipe.

    Returns
    -------
    PointSet
        The view labels, view indices, world points (mm) and pixels, in file order.
    """
    p = Path(path)
    view_ids: dict[str, int] = {}
    numbers, views, col, width, done = [], [], None, 0, 0
    with _open_csv(p) as fh:
        try:
            for lines in _line_chunks(p, fh):
                rows = _split_rows(p, lines, 0 if col is None else done + 1)
                if col is None:
                    header = rows.pop(0)
                    col, width = _header_columns(p, header), len(header)
                if rows:
                    arr, view = _parse_chunk(p, rows, col, width, done, view_ids)
                    numbers.append(arr)
                    views.append(view)
                    done += len(rows)
        except UnicodeDecodeError:
            raise InputError(f"{p}: not a UTF-8 text file") from None
        except csv.Error as exc:
            raise InputError(f"{p}: malformed CSV: {exc}") from None
        except OSError as exc:
            raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if col is None:
        raise InputError(f"{p}: empty file (expected the header {','.join(COLUMNS)})")
    if not numbers:
        raise InputError(f"{p}: no data rows after the header")
    arr = np.concatenate(numbers) if len(numbers) > 1 else numbers[0]
    view = np.concatenate(views) if len(views) > 1 else views[0]
    if np.all(arr == arr[0]):
        raise InputError(f"{p}: all points are identical")
    return PointSet(tuple(view_ids), view, np.ascontiguousarray(arr[:, :3]), np.ascontiguousarray(arr[:, 3:]))


def _open_csv(p: Path) -> TextIO:
    """The CSV opened for reading as UTF-8 text (a byte-order mark skipped); a pipe is accepted."""
    check_input_file(p, pipes=True)
    try:
        return open(p, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None


def _line_chunks(p: Path, fh: TextIO):
    """The lines of ``fh`` in lists of at most ``CHUNK_ROWS`` lines and about ``CHUNK_CHARS`` characters.

    Blank lines and ``#`` comments are left out. A line (its line end included) longer than
    ``MAX_LINE_CHARS`` is an error naming its line number in the file, read no further than the
    limit. Lines are read ``LINE_BATCH`` at a time: a Python step per batch, not per line.
    """
    read = iter(partial(fh.readline, MAX_LINE_CHARS + 1), "")
    chunk, size, n = [], 0, 0
    while batch := list(itertools.islice(read, min(LINE_BATCH, CHUNK_ROWS - len(chunk)))):
        if max(map(len, batch)) > MAX_LINE_CHARS:
            k = next(k for k, line in enumerate(batch) if len(line) > MAX_LINE_CHARS)
            raise InputError(f"{p}: line {n + k + 1} is longer than {MAX_LINE_CHARS} characters")
        n += len(batch)
        size += sum(map(len, batch))
        chunk += [line for line in batch if line[:1] != "#" and not line.isspace()]
        if len(chunk) >= CHUNK_ROWS or size >= CHUNK_CHARS:
            yield chunk
            chunk, size = [], 0
    if chunk:
        yield chunk


def _row_name(n: int) -> str:
    return "the header" if n == 0 else f"data row {n}"


def _split_rows(p: Path, lines: list[str], first: int) -> list[list[str]]:
    """The fields of each line; ``first`` is the data row of ``lines[0]`` (0: the header).

    A quoted field left open at the end of its line is an error (a row is one line): it would
    swallow the lines after it. An empty line appended to ``lines`` detects it even on the last one.
    """
    rows = list(csv.reader(itertools.chain(lines, [""])))
    if len(rows) == len(lines) + 1:
        rows.pop()
        return rows
    reader = csv.reader(itertools.chain(lines, [""]))
    k = next(k for k, _ in enumerate(reader) if reader.line_num != k + 1)
    raise InputError(f"{p}: {_row_name(first + k)}: a quoted field is not closed on its line")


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
        got, lack = shorten(",".join(names), 80), ",".join(missing)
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


def _parse_chunk(p: Path, rows: list[list[str]], col: list[int], width: int, offset: int, view_ids: dict):
    """Numbers (n, 5) and view indices (n,) of a chunk of rows; errors name the data row.

    ``col`` are the field indices of ``COLUMNS``, ``width`` the header's number of fields and
    ``offset`` the number of data rows before the chunk; new labels are added to ``view_ids``.
    """
    _check_widths(p, rows, width, offset)
    fields = [list(map(operator.itemgetter(c), rows)) for c in col]  # columns in the order of COLUMNS
    return _numbers(p, fields[1:], offset), _view_indices(p, fields[0], offset, view_ids)


def _check_widths(p: Path, rows: list[list[str]], width: int, offset: int) -> None:
    """Every row has ``width`` fields, or one more that is blank (a trailing comma)."""
    lengths = np.fromiter(map(len, rows), int, len(rows))
    for i in np.flatnonzero(lengths != width):
        if not (lengths[i] == width + 1 and rows[i][-1].strip() == ""):
            raise InputError(f"{p}: data row {offset + i + 1} has {lengths[i]} fields, expected {width}")


def _numbers(p: Path, columns: list[list[str]], offset: int) -> np.ndarray:
    """The (n, 5) finite numbers of the five numeric columns; plain ASCII decimals only."""
    try:
        arr = np.column_stack([np.array(f, dtype=float) for f in columns])
        plain = not any("".join(f).translate(_NOT_DECIMAL) for f in columns)
    except ValueError:
        plain = False
    if not plain:
        i, s = next((i, s) for i, values in enumerate(zip(*columns)) for s in values if not _is_decimal(s))
        raise InputError(f"{p}: data row {offset + i + 1}: {shorten(s.strip())!r} is not a number")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise InputError(f"{p}: data row {offset + int(np.flatnonzero(~finite)[0]) + 1}: NaN or infinite value")
    return arr


def _is_decimal(s: str) -> bool:
    """Whether ``s`` is a plain decimal number (``float`` would also take ``1_0``, ``inf``, ``١``...)."""
    if s.translate(_NOT_DECIMAL):
        return False
    try:
        float(s)
        return True
    except ValueError:
        return False


def _view_indices(p: Path, labels: list[str], offset: int, view_ids: dict[str, int]) -> np.ndarray:
    """Each row's view index; a label seen first here is added to ``view_ids`` (label -> index)."""
    labels = list(map(str.strip, labels))
    if max(map(len, labels)) > MAX_LABEL_CHARS:
        i = next(i for i, s in enumerate(labels) if len(s) > MAX_LABEL_CHARS)
        raise InputError(
            f"{p}: data row {offset + i + 1}: the view label has {len(labels[i])} characters, at most {MAX_LABEL_CHARS}"
        )
    if "" in labels:
        raise InputError(f"{p}: data row {offset + labels.index('') + 1} has an empty view label")
    for label in dict.fromkeys(labels):
        view_ids.setdefault(label, len(view_ids))
    return np.fromiter(map(view_ids.__getitem__, labels), np.intp, len(labels))


def _label_field(label) -> str:
    """A view label as a CSV field that reads back as itself (quoted if it has , or " or starts with #)."""
    s = str(label)
    return '"' + s.replace('"', '""') + '"' if s[:1] == "#" or "," in s or '"' in s else s


def write_points_csv(path: str | os.PathLike, view_ids, view, points_w, pixels) -> None:
    """Write a points CSV (atomically) in the format :func:`read_points_csv` reads."""
    lines = [",".join(COLUMNS)]
    labels = [_label_field(v) for v in view_ids]
    for v, pw, px in zip(view, np.asarray(points_w), np.asarray(pixels)):
        lines.append(f"{labels[v]},{pw[0]:.10g},{pw[1]:.10g},{pw[2]:.10g},{px[0]:.12g},{px[1]:.12g}")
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

    The file is UTF-8 (a byte-order mark, as Excel writes, is skipped), a regular file or a pipe of
    at most ``MAX_MANIFEST_BYTES``. The first of ``columns`` names a file relative to the manifest's
    folder: a path listed twice is an error naming both rows (numbered from 1 like the rows returned).
    """
    p = Path(path)
    try:
        text = read_input_bytes(p, MAX_MANIFEST_BYTES, "a manifest", pipes=True).decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{p}: cannot read the manifest: not a UTF-8 text file") from None
    reader = csv.DictReader(text.splitlines())
    if reader.fieldnames is None or sorted(h.strip() for h in reader.fieldnames) != sorted(columns):
        raise InputError(f"{p}: the manifest header must be {','.join(columns)}")
    try:
        rows = [{k.strip(): (v or "").strip() for k, v in row.items() if k} for row in reader]
    except csv.Error as exc:
        raise InputError(f"{p}: malformed manifest: {exc}") from None
    _refuse_repeated_files(p, rows, columns[0])
    return rows


def _refuse_repeated_files(p: Path, rows: list[dict[str, str]], column: str) -> None:
    """Each non-empty ``column`` (a path relative to the manifest's folder) names a different file."""
    seen: dict[str, int] = {}
    for i, row in enumerate(rows, start=1):
        if row[column]:
            first = seen.setdefault(os.path.normpath(os.path.join(p.parent, row[column])), i)
            if first != i:
                raise InputError(f"{p}: manifest rows {first} and {i} both list {shorten(row[column])!r}")


def make_output_dir(path) -> Path:
    """Create an output folder (and its parents); a one-line :class:`InputError` if it cannot be.

    A command that may still fail afterwards should use :func:`tiltcal.atomic.output_dir` (or
    :func:`tiltcal.atomic.output_files`) instead: it removes the folder again if it created it and
    the command leaves it empty.
    """
    from .atomic import create_folder, os_error_text

    try:
        create_folder(path)
    except OSError as exc:
        raise InputError(os_error_text(exc)) from None
    return Path(path)
