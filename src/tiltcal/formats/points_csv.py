"""The points CSV (``view,X,Y,Z,u,v``): reading at memory cost in proportion to its data, and writing.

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
line), a view label at most ``MAX_LABEL_CHARS``, and the file is parsed in chunks of about
``CHUNK_CHARS`` characters (and at most ``CHUNK_ROWS`` rows where it is parsed row by row, see
:func:`read_points_csv`); a file has no size limit. A CSV may be a regular file or a pipe
(``<(command)``, ``/dev/stdin`` fed by a pipe), read until its writer closes it; a folder or a
device (``/dev/zero``) is refused before it is opened.
"""

from __future__ import annotations

import codecs
import csv
import io
import itertools
import operator
import os
import stat
from functools import partial
from pathlib import Path
from typing import TextIO

import numpy as np

from tiltcal.base.atomic import write_text
from tiltcal.base.errors import InputError, shorten
from tiltcal.base.files import DECIMAL_CHARS, check_input_file, is_decimal
from tiltcal.model.points import MAX_LABEL_CHARS, PointSet, first_appearance

__all__ = ["read_points_csv", "write_points_csv", "COLUMNS", "MAX_LINE_CHARS"]

COLUMNS = ("view", "X", "Y", "Z", "u", "v")


_NOT_DECIMAL = str.maketrans("", "", DECIMAL_CHARS)
_DECIMAL_BYTES = DECIMAL_CHARS.encode()
CHUNK_ROWS = 65_536
CHUNK_CHARS = 1 << 22
FAST_BATCH_ROWS = 4096  # rows whose numbers are parsed at once: arrays of a few 100 kB, in the CPU's cache
MAX_LINE_CHARS = 65_536
LINE_BATCH = 64


def read_points_csv(path: str | os.PathLike) -> PointSet:
    """Read and validate a points CSV. Raises :class:`InputError` with the file and the data row.

    The header must name each of ``view,X,Y,Z,u,v`` exactly once, in any order; further columns
    are allowed and ignored (a duplicated name among the six is an error naming it), and every data
    row must have as many fields as the header, or one more that is empty (a trailing comma). A
    UTF-8 byte-order mark is skipped. A header separated by ``;`` or tabs is refused with a
    one-line hint to save the file with commas. Numbers are plain ASCII decimals; a view label has
    at most ``MAX_LABEL_CHARS`` characters; a line at most ``MAX_LINE_CHARS`` (the module docstring).

    A regular file is parsed in pieces of about ``CHUNK_CHARS`` bytes, each at once with numpy
    (:func:`_fast_chunk`: a 1,000,000-row file in well under a second, ``benchmarks/bench_io.py``); a
    piece that is not plain (quotes, comments, non-ASCII...) is parsed row by row. At the first
    problem, or for a pipe, the file is read from its start row by row (:func:`_read_rows`), whose
    messages name the line or the data row. Either way rows go straight into arrays, the labels as
    integers, so a large file is never held as text and as numbers at once, and no input, however
    hostile, costs more than a small multiple of its size.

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
    with _open_csv(p) as fh:
        points = _read_fast(p, fh) or _read_rows(p, fh)
    return points.point_set()


def _open_csv(p: Path) -> io.FileIO:
    """The CSV opened for reading bytes, unbuffered; a folder or a device is refused unopened, a pipe is accepted."""
    check_input_file(p, pipes=True)
    try:
        return open(p, "rb", buffering=0)
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None


class _Points:
    """The rows read so far, kept as arrays in chunks: the header's columns, the view labels, the numbers.

    Parameters
    ----------
    p : Path
        The file, for messages.
    """

    def __init__(self, p: Path):
        self.p = p
        self.col: list[int] | None = None  # field index of each of COLUMNS, once the header is read
        self.width = 0
        self.done = 0  # data rows read
        self.view_ids: dict[str, int] = {}
        self.points_w: list[np.ndarray] = []
        self.pixels: list[np.ndarray] = []
        self.views: list[np.ndarray] = []

    def add_stream(self, fh: TextIO) -> None:
        """Read the lines of ``fh`` (text) row by row: :func:`_split_rows`, :func:`_parse_chunk`."""
        for lines in _line_chunks(self.p, fh):
            rows = _split_rows(self.p, lines, 0 if self.col is None else self.done + 1)
            if self.col is None:
                header = rows.pop(0)
                self.col, self.width = _header_columns(self.p, header), len(header)
            if rows:
                self.add(*_parse_chunk(self.p, rows, self.col, self.width, self.done, self.view_ids))

    def add_header(self, chunk: bytes) -> bytes:
        """Read the lines of ``chunk`` row by row up to the header (comments, the header); return the bytes after it."""
        used = 0
        for line in io.StringIO(chunk.decode("utf-8"), newline=""):
            used += len(line.encode("utf-8"))
            self.add_stream(io.StringIO(line, newline=""))
            if self.col is not None:
                break
        return chunk[used:]

    def add_bytes(self, chunk: bytes) -> None:
        """Read whole lines after the header: at once if they are plain (:func:`_fast_chunk`), else row by row."""
        parsed = _fast_chunk(chunk, self.col, self.width)
        if parsed is None:
            self.add_stream(io.StringIO(chunk.decode("utf-8"), newline=""))
            return
        numbers, codes, labels = parsed
        ids = [self.view_ids.setdefault(label, len(self.view_ids)) for label in labels]
        self.add(numbers, np.array(ids, np.intp)[codes])

    def add(self, numbers: np.ndarray, view: np.ndarray) -> None:
        """Keep a chunk's (n, 5) numbers (``X, Y, Z, u, v``) and (n,) view indices."""
        self.points_w.append(numbers[:, :3].copy())
        self.pixels.append(numbers[:, 3:].copy())
        self.views.append(view)
        self.done += len(view)

    def point_set(self) -> PointSet:
        """The rows as one :class:`PointSet`; an error if there are none or all the points are identical."""
        if self.col is None:
            raise InputError(f"{self.p}: empty file (expected the header {','.join(COLUMNS)})")
        if not self.views:
            raise InputError(f"{self.p}: no data rows after the header")
        points_w, pixels, view = _joined(self.points_w), _joined(self.pixels), _joined(self.views)
        if np.all(points_w == points_w[0]) and np.all(pixels == pixels[0]):
            raise InputError(f"{self.p}: all points are identical")
        return PointSet(tuple(self.view_ids), view, points_w, pixels)


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    """The parts concatenated, the list emptied (so that memory peaks at the parts and the result)."""
    out = np.concatenate(parts)
    parts.clear()
    return out


def _read_rows(p: Path, fh: io.FileIO) -> _Points:
    """All rows of ``fh`` (at its start) read row by row, the reference reader whose errors name the line or data row.

    ``fh`` is read as by ``open(p, newline="", encoding="utf-8-sig")`` (and closed): decoded 8 KiB at a time.
    """
    points = _Points(p)
    with io.TextIOWrapper(io.BufferedReader(fh), encoding="utf-8-sig", newline="") as text:
        try:
            points.add_stream(text)
        except UnicodeDecodeError:
            raise InputError(f"{p}: not a UTF-8 text file") from None
        except csv.Error as exc:
            raise InputError(f"{p}: malformed CSV: {exc}") from None
        except OSError as exc:
            raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    return points


class _NotFast(Exception):
    """The fast reader gives up: the file is read again, row by row."""


def _read_fast(p: Path, fh: io.FileIO) -> _Points | None:
    """All rows of a regular file, read in pieces of ``CHUNK_CHARS`` bytes; None for a pipe (unread) or at a problem.

    At a problem (a bad row, or anything the pieces cannot show, such as a line too long) ``fh`` is
    rewound for :func:`_read_rows`, which tells which.
    """
    if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
        return None
    points = _Points(p)
    try:
        for chunk in _byte_chunks(fh):
            if points.col is None:
                chunk = points.add_header(chunk)
            if chunk:
                points.add_bytes(chunk)
    except (_NotFast, InputError, UnicodeDecodeError, csv.Error, OSError):
        fh.seek(0)
        return None
    return points


def _byte_chunks(fh: io.FileIO):
    """The bytes of ``fh`` (a UTF-8 byte-order mark skipped) in pieces ending at a ``\\n``, the last at the file's end.

    The pieces are of about ``CHUNK_CHARS`` bytes. Raises ``_NotFast`` if ``4 * MAX_LINE_CHARS`` bytes hold
    no ``\\n`` (a line too long for any encoding of its characters, or lines ended by ``\\r``).
    """
    rest = fh.read(len(codecs.BOM_UTF8)).removeprefix(codecs.BOM_UTF8)
    while data := fh.read(CHUNK_CHARS):
        data = rest + data
        cut = data.rfind(b"\n") + 1
        if not cut and len(data) > 4 * MAX_LINE_CHARS:
            raise _NotFast
        if cut:
            yield data[:cut]
        rest = data[cut:]
    if rest:
        yield rest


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
            if chunk:  # not after lines that were all comments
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
        i, s = next((i, s) for i, values in enumerate(zip(*columns)) for s in values if not is_decimal(s))
        raise InputError(f"{p}: data row {offset + i + 1}: {shorten(s.strip())!r} is not a number")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise InputError(f"{p}: data row {offset + int(np.flatnonzero(~finite)[0]) + 1}: NaN or infinite value")
    return arr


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


# --- the fast reader: a plain piece of rows parsed at once with numpy ------------------------------
# A number is read from the 16 bytes that end where its digits end, as two little-endian 64-bit
# words (a window), with SWAR arithmetic: bit tricks on all 8 bytes of a word at once. Its digits
# (without the '.') make an integer M; when M <= 2**53 and it has at most 22 decimals (or a power of
# ten up to 22), M and the power are exact doubles and one division (or product) rounds correctly:
# the value float() gives. Any other field is read by float() (after the checks of is_decimal).

_PAD = 16  # spaces before a piece: the window of its first number stays inside the buffer
_PAD_END = 16  # spaces after: the two 8-byte words of its last label
_WORD = np.uint64
_EACH = 0x0101010101010101  # a 1 in every byte of a word
_TOP = _WORD(0x8080808080808080)  # the top bit of every byte
_ZERO = _WORD(ord("0") * _EACH)  # a digit XOR '0' is its value 0..9
_DOT = ord(".") ^ ord("0")
_TAIL = [((1 << 8 * k) - 1) << 8 * (16 - k) for k in range(17)]  # the last k bytes of a window (128 bits)
_TAIL_LO = np.array([m & (2**64 - 1) for m in _TAIL], dtype=np.uint64)
_TAIL_HI = np.array([m >> 64 for m in _TAIL], dtype=np.uint64)
_HEAD = np.array([(1 << 8 * k) - 1 for k in range(9)], dtype=np.uint64)  # the first k bytes of a word
_POW10 = np.array([float(10**k) for k in range(23)])  # exact doubles
_FRACTION = np.array([10**16] + [10**k for k in range(17)], dtype=np.uint64)  # 10**16 > any value, then 10**k
_MAX_EXACT = _WORD(2**53)
_AFTER_DOT = np.array([[0x0F0E0D0C0B0A0908], [0x0706050403020100]], dtype=np.uint64)  # k -> bytes after k


def _fast_chunk(chunk: bytes, col: list[int], width: int) -> tuple[np.ndarray, np.ndarray, list[str]] | None:
    """The numbers and labels of a plain piece of rows, or None if it is not plain.

    Parameters
    ----------
    chunk : bytes
        Whole lines after the header.
    col : list of int
        The field index of each of ``COLUMNS``.
    width : int
        The header's number of fields.

    Returns
    -------
    tuple or None
        The (n, 5) ``X, Y, Z, u, v`` and the labels (:func:`_label_codes`), in file order. None (read the piece
        row by row) unless it is ASCII without quotes, control characters or ``#`` comments, every
        line ends with ``\\n`` or ``\\r\\n`` and has ``width`` fields and every label 1 to
        ``MAX_LABEL_CHARS`` characters, without spaces around them.

    Raises
    ------
    _NotFast
        A number is not a plain decimal, or not finite.
    """
    if b'"' in chunk or not chunk.endswith(b"\n"):
        return None
    if b"\r" in chunk:
        if chunk.count(b"\r") != chunk.count(b"\r\n"):
            return None
        chunk = chunk.replace(b"\r\n", b"\n")
    buf = b"".join((b" " * _PAD, chunk, b" " * _PAD_END))
    a = np.frombuffer(buf, np.uint8)
    seps = _separators(a, chunk.count(b"\n"), width)
    if seps is None:
        return None
    starts = np.empty_like(seps)  # each field's start: after the separator before it
    np.add(seps.ravel()[:-1], 1, out=starts.reshape(-1)[1:])
    starts[0, 0] = _PAD
    label_start, label_end = starts[:, col[0]], seps[:, col[0]]
    n = label_end - label_start
    if n.min() < 1 or n.max() > MAX_LABEL_CHARS or np.any(a[label_start] == 32) or np.any(a[label_end - 1] == 32):
        return None
    words = np.ndarray((len(buf) - 7,), dtype="<u8", buffer=buf, strides=(1,))  # the 8 bytes at every offset
    numeric = sorted(col[1:])  # in file order: the fields' starts increase
    numbers = np.empty((len(seps), 5))
    for rows in range(0, len(seps), FAST_BATCH_ROWS):  # a batch's arrays stay small (in cache)
        batch = slice(rows, rows + FAST_BATCH_ROWS)
        values = _numbers_at(buf, words, starts[batch, numeric].ravel(), seps[batch, numeric].ravel())
        numbers[batch] = values.reshape(-1, 5)
    return (numbers[:, [numeric.index(c) for c in col[1:]]], *_label_codes(buf, words, label_start, n))


def _separators(a: np.ndarray, lines: int, width: int) -> np.ndarray | None:
    """The (lines, width) offsets of the ``,`` or ``\\n`` that ends each field of ``a`` (bytes), or None if not plain.

    Plain: ASCII, no control character but ``\\n``, ``width`` fields on every line, no ``#`` comment and
    no line near ``MAX_LINE_CHARS`` (counting its line end as ``\\r\\n``).
    """
    if a.max() >= 128 or np.count_nonzero(a < 32) != lines:
        return None
    seps = np.flatnonzero((a == ord(",")) | (a == ord("\n")))
    if len(seps) != lines * width:
        return None
    seps = seps.reshape(lines, width)
    line_end = seps[:, -1]
    line_start = np.concatenate(([_PAD], line_end[:-1] + 1))
    if not np.all(a[line_end] == ord("\n")) or np.any(a[line_start] == ord("#")):
        return None
    return seps if np.max(line_end - line_start) + 2 <= MAX_LINE_CHARS else None


def _label_codes(buf: bytes, words: np.ndarray, start: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """The labels ``buf[start:start + n]`` as codes (n,) into the distinct labels, in order of first appearance.

    Labels of at most 16 bytes are compared as 8-byte words by numpy; longer ones (at most ``n`` times
    16 bytes would be too much memory for a file of short labels and one long) as Python bytes.
    """
    if n.max() > 16:
        texts = [buf[s : s + k] for s, k in zip(start.tolist(), n.tolist())]
        index: dict[bytes, int] = {}
        codes = np.fromiter((index.setdefault(t, len(index)) for t in texts), np.intp, len(texts))
        return codes, [t.decode("ascii") for t in index]
    k = 1 if n.max() <= 8 else 2
    keys = np.empty((len(start), k), "<u8")  # little-endian: in memory, the labels' bytes in order
    for j in range(k):
        keys[:, j] = words[start + 8 * j] & _HEAD[np.clip(n - 8 * j, 0, 8)]
    codes, distinct = first_appearance(keys[:, 0] if k == 1 else keys.view("S16").ravel())
    labels = distinct.view(f"S{distinct.itemsize}")  # NUL-padded bytes
    return codes, [label.decode("ascii") for label in labels]


def _numbers_at(buf: bytes, words: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The values of the fields ``buf[starts:ends]`` (``starts`` increasing), plain decimals as for :func:`is_decimal`.

    Raises ``_NotFast`` for a field that is not one, or not finite.
    """
    a = np.frombuffer(buf, np.uint8)
    mantissa_end, exponent, exact = ends, np.zeros(len(ends), np.intp), np.ones(len(ends), bool)
    span = starts[0], ends[-1]
    if buf.find(b"e", *span) >= 0 or buf.find(b"E", *span) >= 0:
        mantissa_end, exponent, exact = _exponents(a, words, starts, ends)
    digits, decimals, negative, plain = _mantissas(a, words, starts, mantissa_end)
    power = exponent - decimals
    exact &= plain & (digits <= _MAX_EXACT) & (np.abs(power) < len(_POW10))
    power[~exact] = 0
    values = digits.astype(np.float64)
    if power.max() > 0:
        values *= _POW10[np.maximum(power, 0)]
    values /= _POW10[np.maximum(-power, 0)]
    np.negative(values, out=values, where=negative)
    inexact = np.flatnonzero(~exact)
    if len(inexact):
        values[inexact] = _float_values(buf, starts[inexact], ends[inexact])
    return values


def _float_values(buf: bytes, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """float() of each field ``buf[starts:ends]``, which must be a plain decimal (:func:`is_decimal`) and finite.

    Raises ``_NotFast`` otherwise.
    """
    texts = [buf[s:e] for s, e in zip(starts.tolist(), ends.tolist())]
    try:
        values = np.array(texts, dtype=np.float64)  # float() of each
    except ValueError:
        raise _NotFast from None
    if b"".join(texts).translate(None, _DECIMAL_BYTES) or not np.all(np.isfinite(values)):
        raise _NotFast
    return values


def _mantissas(a: np.ndarray, words: np.ndarray, start: np.ndarray, end: np.ndarray):
    """The mantissas ``a[start:end]``, of the form ``[+-]digits[.digits]`` with at most 16 characters after the sign.

    Returns the digits as one integer (uint64), the number of decimals, whether negative, and whether
    the mantissa has that form (if not, the other values are meaningless).
    """
    first = a[start]
    negative = first == ord("-")
    n = end - start
    n -= negative | (first == ord("+"))
    win = _windows(words, end, n)
    dot = _bytes_equal(win, _DOT)
    dot >>= _WORD(7)  # a 1 in the byte of each '.'
    win ^= dot * _WORD(_DOT)  # a '.' read as a 0 digit
    bad = _non_digits(win)
    dots = _top_byte((dot[0] + dot[1]) * _WORD(_EACH))  # the sum of the bytes
    # a 1 in byte k of a word brings byte 7 - k of the factor to the top: the number of bytes after the '.'
    dot *= _AFTER_DOT
    decimals = _top_byte(dot[0] + dot[1])
    plain = ((bad[0] | bad[1]) == 0) & (dots <= 1) & (n > dots) & (n <= 16)
    value = _digits_value(win)  # 10 I 10**d + F for I.F with d decimals: I 10**d + F is (value - F) / 10 + F
    fraction = value % _FRACTION[np.minimum(dots * (decimals + 1), 17)]  # without a '.', F is the value
    value -= fraction
    value //= _WORD(10)
    value += fraction
    return value, decimals, negative, plain


def _top_byte(v: np.ndarray) -> np.ndarray:
    """The top byte of each word, as intp."""
    return (v >> _WORD(56)).astype(np.intp)


def _exponents(a: np.ndarray, words: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """Where the mantissa of each field ``a[starts:ends]`` ends (at its ``e`` or ``E``, else its end), and its exponent.

    Returns the mantissa ends, the exponents (0 if none) and whether the exponent was read:
    ``[+-]digits`` with at most 16 digits, one ``e`` or ``E`` in the field (else float() reads it).
    """
    at = np.flatnonzero((a[starts[0] : ends[-1]] | 0x20) == ord("e")) + starts[0]
    field = np.searchsorted(starts, at, side="right") - 1
    inside = (field >= 0) & (at < ends[field])
    at, field = at[inside], field[inside]
    mantissa_end, exponent, exact = ends.copy(), np.zeros(len(ends), np.intp), np.ones(len(ends), bool)
    mantissa_end[field] = at
    exact[field[1:][field[1:] == field[:-1]]] = False  # two in one field
    end, sign = ends[field], a[at + 1]
    negative = sign == ord("-")
    n = end - at - 1 - (negative | (sign == ord("+")))
    win = _windows(words, end, n)
    exact[field] &= (n >= 1) & (n <= 16) & np.all(_non_digits(win) == 0, axis=0)
    value = _digits_value(win).astype(np.intp)
    exponent[field] = np.where(negative, -value, value)
    return mantissa_end, exponent, exact


def _windows(words: np.ndarray, end: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The 16 bytes before each ``end`` as (2, N) words, XOR ``'0'`` (digits become 0..9), but the last ``n`` zero."""
    n = np.minimum(n, 16)
    win = np.empty((2, len(end)), np.uint64)
    win[0] = words[end - 16]
    win[1] = words[end - 8]
    win ^= _ZERO
    win[0] &= _TAIL_LO[n]
    win[1] &= _TAIL_HI[n]
    return win


def _bytes_equal(v: np.ndarray, byte: int) -> np.ndarray:
    """The top bit of each byte of the words ``v`` (bytes below 0x80) that equals ``byte``."""
    y = v ^ _WORD(byte * _EACH)
    y += _WORD(0x7F * _EACH)  # no carry: the top bit is set unless the byte was 0
    np.invert(y, out=y)
    y &= _TOP
    return y


def _non_digits(v: np.ndarray) -> np.ndarray:
    """The top bit of each byte of the words ``v`` (bytes below 0x80) that is not a digit value 0..9."""
    y = v + _WORD(0x76 * _EACH)
    y &= _TOP
    return y


def _digits_value(win: np.ndarray) -> np.ndarray:
    """The number that the (2, N) windows of digit values 0..9 write, first byte first (``win`` is overwritten)."""
    pairs = win >> _WORD(8)
    win *= _WORD(10)
    win += pairs  # 10 a + b in every other byte
    quads = win & _WORD(0x000000FF000000FF)
    quads *= _WORD(100 + (10**6 << 32))
    win >>= _WORD(16)
    win &= _WORD(0x000000FF000000FF)
    win *= _WORD(1 + (10**4 << 32))
    win += quads
    win >>= _WORD(32)  # each word's 8 digits
    value = win[0] * _WORD(10**8)
    value += win[1]
    return value


def _label_field(label) -> str:
    """A view label as a CSV field that reads back as itself (quoted if it has , or " or starts with #)."""
    s = str(label)
    return '"' + s.replace('"', '""') + '"' if s[:1] == "#" or "," in s or '"' in s else s


def write_points_csv(path: str | os.PathLike, view_ids, view, points_w, pixels) -> None:
    """Write a points CSV (atomically) in the format :func:`read_points_csv` reads.

    Parameters
    ----------
    path : the file to write (replaced whole, or left as it was on failure).
    view_ids : (V,) the view labels, as the CSV's ``view`` column spells them.
    view : (N,) int array, each point's view as an index into ``view_ids``.
    points_w : (N, 3) target points, mm. pixels : (N, 2) their pixels.
    """
    lines = [",".join(COLUMNS)]
    labels = [_label_field(v) for v in view_ids]
    for v, pw, px in zip(view, np.asarray(points_w), np.asarray(pixels)):
        lines.append(f"{labels[v]},{pw[0]:.10g},{pw[1]:.10g},{pw[2]:.10g},{px[0]:.12g},{px[1]:.12g}")
    write_text(path, "\n".join(lines) + "\n")


